"""The studio in a real browser: headless Chromium (SwiftShader WebGL2) loads it from
127.0.0.1 and draws the scene on a non-blank canvas; a tag clicked in the panel's API shows
its trace in the page. Skips, saying why, where Chromium or Playwright is missing."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import synthetic

pytest.importorskip("viser")

from app.viewer import browser  # noqa: E402

REASON = browser.why_not()
# one Chromium at a time: two software renderers on a 2-core machine starve each other
pytestmark = [pytest.mark.skipif(REASON is not None, reason=REASON or ""),
              pytest.mark.xdist_group("chromium")]


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    from antspin.capture import write_capture
    from antspin.scene import Shelf
    from app.viewer import sinks
    from app.viewer.studio import Studio

    scene = dataclasses.replace(synthetic.scene_2d(), shelves=[
        Shelf("S1", np.array([0.0, 0.88, 0.445]), np.array([1.5, 0.26, 0.89]), 0.0, (0.0, 0.3, 0.6, 0.89)),
        Shelf("S2", np.array([0.0, -0.88, 0.445]), np.array([1.5, 0.26, 0.89]), 0.0, (0.0, 0.3, 0.6, 0.89))])
    folder = write_capture(tmp_path_factory.mktemp("cap") / "browser-2d", synthetic.capture(scene))
    st = Studio(port=sinks.free_port())
    st.load_capture(folder)
    yield st
    st.stop()


def test_studio_renders_the_scene_in_chromium(studio):
    with browser.page(1280, 760) as pg:
        errors = browser.open_studio(pg, studio.url())
        deadline, wood, colours = time.monotonic() + 45, 0.0, 0
        while time.monotonic() < deadline:
            px = browser.canvas_pixels(pg)
            wood, colours = browser.wood_fraction(px), browser.distinct_colours(px)
            if wood > 0.01 and colours > 200:
                break
            time.sleep(1.0)
        assert colours > 200, f"canvas looks blank ({colours} colours)"
        assert wood > 0.01, f"no shelf on the canvas (wood {wood:.4f})"
        # Selecting a tag fills the inspector panel in the page.
        epc = studio.estimates.tags[2].epc
        studio.on_pick("/tags/located", studio.picks["/tags/located"].index(epc))
        pg.get_by_text(epc).first.wait_for(timeout=20_000)
        assert pg.locator(".uplot").count() >= 1
        assert not errors, errors


@pytest.fixture()
def demo(tmp_path):
    """The studio as `antspin studio` starts it: the project's samples and scenes, a work folder."""
    from app.viewer import sinks
    from app.viewer.studio import Studio

    st = Studio(port=sinks.free_port(), work=tmp_path / "work")
    yield st
    st.stop()


_field, _choose, _summary_says = browser.field, browser.choose, browser.wait_for_summary


def test_a_demo_by_clicks_open_spin_switch_method_export(demo):
    """The demo flow as a visitor clicks it: no click undoes another, none shows an error."""
    with browser.page(1400, 860) as pg:
        errors = browser.open_studio(pg, demo.url())
        # 1. a sample from the Open list loads at once; Open path afterwards opens the same
        _choose(pg, "Open", "captures/paper-2d-sample")
        _summary_says(demo, "located")
        assert demo.source == "capture" and demo.source_path.name == "paper-2d-sample"
        before = demo.estimates
        pg.get_by_role("button", name="Open path").click()
        # the summary already says "located": wait for the re-open itself to finish (it locates
        # again), or it runs on into the next step's load and overwrites it
        deadline = time.monotonic() + 60
        while (demo.estimates is before or demo.estimates is None) and time.monotonic() < deadline:
            time.sleep(0.1)
        summary = _summary_says(demo, "located")
        assert "⚠" not in summary and demo.source_path.name == "paper-2d-sample"
        # 2. a capture's capture.json typed in Path opens the recorded reads, not a simulation
        demo.load_scene(demo.folders.find("scenes/paper-2d.json"), locate=False)
        # the server sets Path to what it opened; wait for that to reach the page, or it can
        # land after our typing (on a loaded machine) and Open path opens the scene again
        from playwright.sync_api import expect

        expect(_field(pg, "Path")).to_have_value(demo.g_path.value, timeout=20_000)
        _field(pg, "Path").fill("captures/paper-3d-sample/capture.json")
        # and for the typed path to reach the server before Open path reads it
        deadline = time.monotonic() + 20
        while demo.g_path.value != "captures/paper-3d-sample/capture.json" and time.monotonic() < deadline:
            time.sleep(0.05)
        pg.get_by_role("button", name="Open path").click()
        summary = _summary_says(demo, "paper-3d-sample")
        assert "capture" in summary and "simulated" not in summary and demo.recorded is not None
        assert demo.g_open_list.value == "captures/paper-3d-sample"
        # 3. a path outside the data folders: one message, saying what to do
        _field(pg, "Path").fill("/etc/passwd")
        pg.get_by_role("button", name="Open path").click()
        assert "Pick from the Open list" in _summary_says(demo, "cannot open")
        # 4. spin: the recorded capture is replayed as it turned
        _choose(pg, "Open", "captures/paper-2d-sample")
        _summary_says(demo, "located")
        demo.g_speed.value = 60
        pg.get_by_role("button", name="Spin ▶").click()
        deadline = time.monotonic() + 20
        while not demo.spinning and time.monotonic() < deadline:
            time.sleep(0.05)
        summary = _summary_says(demo, "located", timeout_s=120)
        assert "⚠" not in summary and len(demo.estimates.tags) == len(demo.scene.targets)
        assert "/reads" not in demo.nodes  # no read flashes left behind
        # 5. a tag clicked shows its trace; switching method relocates it
        epc = demo.estimates.tags[0].epc
        demo.on_pick("/tags/located", demo.picks["/tags/located"].index(epc))
        pg.get_by_text(epc).first.wait_for(timeout=20_000)
        _choose(pg, "Method", "multichannel")
        summary = _summary_says(demo, "method **multichannel**")
        assert demo.selected == epc and "⚠" not in summary
        # 6. export: saved to the work folder; a second save asks before it overwrites
        pg.get_by_text("Export", exact=True).click()
        pg.get_by_role("button", name="Save JSON").click()
        saved = demo.folders.work.path / "estimates.json"
        _summary_says(demo, "saved work/estimates.json")
        before = saved.read_bytes()
        _choose(pg, "Method", "paper")
        _summary_says(demo, "method **paper**")
        pg.get_by_role("button", name="Save JSON").click()
        pg.get_by_role("button", name="Cancel").click()
        _summary_says(demo, "not saved")
        assert saved.read_bytes() == before
        pg.get_by_role("button", name="Save JSON").click()
        pg.get_by_role("button", name="Overwrite").click()
        _summary_says(demo, "saved work/estimates.json")
        assert saved.read_bytes() != before and b'"method": "paper"' in saved.read_bytes()
        # 7. Download hands the file to the browser in one click
        with pg.expect_download(timeout=30_000) as dl:
            pg.get_by_role("button", name="Download CSV").click()
        assert dl.value.suggested_filename == "paper-2d-sample-paper.csv"
        assert open(dl.value.path(), encoding="utf-8").readline().startswith("epc,x_m")
        assert not errors, errors


def test_plan_panel_in_chromium_forecast_and_a_moved_reference_change_the_map(demo):
    from pathlib import Path

    scenes = Path(__file__).resolve().parents[1] / "assets" / "scenes"
    demo.load_scene(scenes / "dense-shelf.json", seed=1, locate=False)

    def forecast_done(previous, timeout_s: float = 300.0) -> None:
        deadline = time.monotonic() + timeout_s
        while (demo.plan is previous or demo.forecasting) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert demo.plan is not previous and not demo.forecasting, "the forecast did not finish"

    with browser.page(1280, 760) as pg:
        errors = browser.open_studio(pg, demo.url())
        pg.get_by_text("Plan", exact=True).first.click()  # the folder opens
        browser.press(pg, "Forecast this layout")
        forecast_done(None)
        pg.get_by_text("Predicted error", exact=False).first.wait_for(timeout=30_000)
        time.sleep(2.0)
        before_px = browser.canvas_pixels(pg)
        before = np.array(demo.server.scene.get_handle_by_name("/plan/map").batched_colors)
        ref = demo.scene.references[0]
        first = demo.plan
        demo.move_reference(ref.epc, ref.position_m + np.array([0.0, 0.0, 0.2]))  # what a gizmo drag calls
        forecast_done(first)
        time.sleep(2.0)
        after_px = browser.canvas_pixels(pg)
        after = np.array(demo.server.scene.get_handle_by_name("/plan/map").batched_colors)
        assert not np.array_equal(before, after)  # the map was redrawn with the new forecast
        changed = (np.abs(before_px.astype(int) - after_px.astype(int)).sum(axis=-1) > 30).mean()
        assert changed > 1e-4, f"the canvas did not change ({changed:.6f} of its pixels)"
        # the moved layout leaves as a scene file, which opens with the reference where it was put
        with pg.expect_download(timeout=30_000) as dl:
            pg.get_by_role("button", name="Download the scene").click()
        assert dl.value.suggested_filename == "dense-shelf-layout.json"
        from antspin.sim import load_scene

        got, params = load_scene(dl.value.path())
        assert np.allclose(got.tag(ref.epc).position_m, ref.position_m + [0.0, 0.0, 0.2])
        assert params.tag_coupling_db == demo.params.tag_coupling_db  # its simulation kept
        assert not errors, errors
