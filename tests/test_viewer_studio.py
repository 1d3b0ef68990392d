"""The Viser studio, driven through its API and Viser's scene graph (no browser): what it
draws, a programmatic click on a tag, editing with gizmos, a live spin, export, shutdown."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import synthetic

pytest.importorskip("viser")

from viser_page import Page, until  # noqa: E402

from antspin.capture import write_capture  # noqa: E402
from antspin.scene import Shelf  # noqa: E402
from app.viewer import sinks  # noqa: E402
from app.viewer.studio import Studio  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "assets" / "scenes"


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory) -> Path:
    scene = synthetic.scene_2d()
    scene = dataclasses.replace(scene, shelves=[
        Shelf("S1", np.array([0.0, 0.88, 0.445]), np.array([1.5, 0.26, 0.89]), 0.0, (0.0, 0.3, 0.6, 0.89))])
    folder = tmp_path_factory.mktemp("caps") / "synthetic-2d"
    write_capture(folder, synthetic.capture(scene))
    return folder


@pytest.fixture()
def studio(capture_dir):
    st = Studio(port=sinks.free_port(), data=[capture_dir.parent], work=capture_dir.parent.parent / "work")
    yield st
    st.stop()


@pytest.fixture()
def page(studio):
    """The studio's page, without a browser: GUI changes and clicks go over its WebSocket."""
    before = len(studio.server.get_clients())
    with Page(studio.port) as pg:
        until(lambda: len(studio.server.get_clients()) > before, "the page to count as connected")
        yield pg


def _click(page: Page, studio: Studio, node: str, epc: str) -> None:
    """A click on one tag of a batched tag node, as the browser sends it; then its callback ran."""
    page.click(node, studio.picks[node].index(epc))
    until(lambda: studio.selected == epc, f"the click on {epc} to select it")
    with studio.lock:  # select() holds it until the panel is drawn
        pass


def test_listens_on_loopback_only(studio):
    assert sinks.listening(studio.port) == ["127.0.0.1"]
    assert studio.url() == f"http://127.0.0.1:{studio.port}/"


def test_capture_scene_graph(studio, capture_dir):
    est = studio.load_capture(capture_dir)
    scene = studio.scene
    get = studio.server.scene.get_handle_by_name
    for name in ("/shelves/S1", "/antennas/A", "/antennas/A/rotor", "/antennas/A/rotor/panel/beam",
                 "/tags/references", "/tags/truth", "/tags/located", "/rays", "/errors"):
        assert get(name) is not None, name
    assert tuple(get("/antennas/A").position) == pytest.approx(tuple(scene.antennas[0].position_m))
    located = [t for t in est.tags if t.located]
    positions = np.asarray(get("/tags/located").batched_positions)
    assert positions.shape == (len(located), 3)
    np.testing.assert_allclose(positions, [t.position_m for t in located], atol=1e-5)
    assert len(get("/tags/truth").batched_positions) == len(scene.targets)
    assert len(get("/tags/references").batched_positions) == len(scene.references)
    n_rays = sum(s.bearing_rad is not None for t in est.tags for s in t.spins.values())
    assert len(get("/rays").points) == n_rays
    assert "located" in studio.g_summary.content


def test_click_a_tag_shows_its_trace(studio, capture_dir, page):
    est = studio.load_capture(capture_dir)
    tag = est.tags[4]
    _click(page, studio, "/tags/located", tag.epc)
    assert studio.selected == tag.epc
    assert tag.epc in studio.g_tag.content and "bearing" in studio.g_tag.content
    plot = studio.g_plot
    assert plot.visible
    labels = [s["label"] for s in plot.series]
    # the default method, fused, draws the antenna pattern it fitted; the paper its window and parabola
    assert labels[:1] == ["t (s)"] and {"reads", "pattern fit", "peak"} <= set(labels)
    x = np.asarray(plot.data[0])
    assert np.all(np.diff(x) >= 0) and len(plot.data) == len(plot.series)
    peak = np.asarray(plot.data[labels.index("peak")])
    assert np.nanmax(peak) == pytest.approx(tag.spins["A1"].peak_rssi_dbm)
    # the antenna turns to where it saw the tag
    w, _, _, z = studio.nodes["/antennas/A/rotor"].wxyz
    az = 2 * math.atan2(z, w)
    off = (az - tag.spins["A1"].bearing_rad + math.pi) % (2 * math.pi) - math.pi
    assert off == pytest.approx(0, abs=1e-6)
    # a reference tag is clickable too (its raw reads)
    ref = studio.scene.references[0]
    _click(page, studio, "/tags/references", ref.epc)
    assert studio.selected == ref.epc and ref.epc in studio.g_tag.content


def test_layers_toggle(studio, capture_dir, page):
    studio.load_capture(capture_dir)
    node = studio.server.scene.get_handle_by_name
    page.set("Beam", False)
    until(lambda: node("/antennas/A/rotor/panel/beam").visible is False, "the beam to hide")
    page.set("Truth", False)
    until(lambda: node("/tags/truth").visible is False, "the truth labels to hide")
    assert node("/antennas/A/rotor/panel/beam").visible is False and studio.layers["truth"] is False
    page.set("Truth", True)
    until(lambda: node("/tags/truth").visible is True, "the truth labels to show again")


def test_method_choice_and_export(studio, capture_dir, page):
    studio.load_capture(capture_dir)
    page.set("Method", "wang")
    until(lambda: studio.estimates.method == "wang", "the capture located again by wang")
    page.set("Save to", "est-wang.json")  # a name alone goes to the work folder
    out = studio.folders.work.path / "est-wang.json"
    out.unlink(missing_ok=True)
    page.press("Save JSON")
    until(out.exists, "Save JSON to write the file")
    doc = json.loads(out.read_text())
    assert doc["format"] == "antspin-estimates" and doc["method"] == "wang"
    assert len(doc["tags"]) == len(studio.scene.targets)
    csv = studio.export("work/est-wang.csv", "csv", overwrite=True).read_text().splitlines()
    assert csv[0].startswith("epc,x_m") and len(csv) == 1 + len(studio.scene.targets)


def test_gizmos_move_a_reference_and_rerun(studio, page):
    est0 = studio.load_scene(SCENES / "paper-2d.json", seed=2)
    page.set("Move antennas & references", True)

    def kinds() -> set[str]:
        return {n.split("/")[0] for n in list(studio.gizmos)}

    # the server adds them one by one (antennas first): wait for both kinds, not the first gizmo
    until(lambda: {"antenna", "ref"} <= kinds(), "the antennas' and the references' gizmos to appear")
    ref = studio.scene.references[0]
    new = ref.position_m + [0.0, 0.0, -0.3]
    page.drag(f"/gizmos/ref/{ref.epc}", new)  # as a drag in the browser
    until(lambda: np.allclose(studio.scene.tag(ref.epc).position_m, new), "the reference to move")
    page.press("Re-run on the edited scene")
    until(lambda: studio.estimates is not est0 and not studio.spinning
          and np.allclose(studio.capture.scene.tag(ref.epc).position_m, new),
          "the edited scene to be simulated again")
    assert studio.estimates.summary()["located"] > 0
    a = studio.scene.antennas[0]
    studio.move_antenna(a.id, a.position_m + [0.1, 0.0, 0.0])
    assert tuple(studio.server.scene.get_handle_by_name(f"/antennas/{a.id}").position) == pytest.approx(
        tuple(a.position_m + [0.1, 0.0, 0.0]))
    est2 = studio.run_again()
    assert est2.summary()["located"] > 0


@pytest.mark.realtime  # the antenna turns on the wall clock while the test watches
def test_live_spin_turns_the_antenna(studio):
    studio.load_scene(SCENES / "paper-2d.json", seed=1, locate=False)
    s = studio.scene.spins[0]
    seconds = 40.0
    studio.scene = dataclasses.replace(studio.scene, spins=[dataclasses.replace(
        s, t_end_s=s.t_start_s + seconds, sweep_rad=s.sweep_rad * seconds / s.duration_s)])
    seen = []
    rotor = studio.nodes["/antennas/A/rotor"]
    studio.spin(live=True, speed=math.inf)
    deadline = time.monotonic() + 60
    while studio.spinning and time.monotonic() < deadline:
        seen.append(tuple(rotor.wxyz))
        time.sleep(0.02)
    assert not studio.spinning
    assert len(set(seen)) > 3  # it turned while we watched
    est = studio.estimates
    assert est is not None and est.summary()["located"] > 0
    assert studio.server.scene.get_handle_by_name("/tags/located") is not None


def test_stops_cleanly(capture_dir):
    st = Studio(port=sinks.free_port())
    port = st.port
    st.load_capture(capture_dir)
    assert sinks.listening(port)
    st.stop()
    time.sleep(0.2)
    assert not sinks.listening(port)


@pytest.mark.realtime  # a 5 s spin on real time: how many tags it reads depends on the clock
def test_a_device_spin_runs_through_the_session_and_is_recorded(studio, tmp_path):
    # the simulator as a device reader ("sim"), a timed table: the code path of antspin spin
    from antspin.capture import read_capture

    studio.load_scene(SCENES / "paper-2d.json", seed=1, locate=False)
    s = studio.scene.spins[0]
    five_s = dataclasses.replace(s, t_end_s=s.t_start_s + 5.0)
    studio.scene = dataclasses.replace(studio.scene, spins=[five_s])
    rotor = studio.nodes["/antennas/A/rotor"]
    seen = []
    studio.spin_devices("sim", "timed:72", tmp_path / "live")
    deadline = time.monotonic() + 60
    while studio.spinning and time.monotonic() < deadline:
        seen.append(tuple(rotor.wxyz))
        time.sleep(0.02)
    assert not studio.spinning and len(set(seen)) > 3
    assert studio.device_result.ended["how"] == "completed"
    cap = read_capture(tmp_path / "live")
    assert len(cap.reads) == studio.device_result.reads > 0
    assert studio.estimates.summary()["located"] >= 30


def test_loading_b_after_a_spin_of_a_leaves_nothing_of_a(studio, capture_dir):
    """Load A, select a tag, spin, stop mid-spin, load B: the scene graph, the selection,
    the tag panel, the overlays, the Open list and the camera are B's alone."""
    studio.load_capture(capture_dir)
    a_epcs = {t.epc for t in studio.scene.tags}
    studio.select(studio.estimates.tags[0].epc)
    assert "/selection/estimate" in studio.nodes
    a_eye = tuple(studio.server.initial_camera.position)
    studio.load_scene(SCENES / "paper-2d.json", seed=1, locate=False)
    studio.spin(live=True, speed=20.0)
    deadline = time.monotonic() + 60
    while "/reads" not in studio.nodes and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "/reads" in studio.nodes, "no read flashes were drawn while spinning"
    studio.stop_spin(wait=True)
    assert not studio.spinning and "/reads" not in studio.nodes  # Stop clears the read flashes
    studio.show_gizmos(True)
    studio.g_edit.value = True

    b_path = ROOT / "captures" / "paper-3d-sample"
    studio.load_capture(b_path)
    b = studio.scene
    b_epcs = {t.epc for t in b.tags}
    assert a_epcs - b_epcs, "A and B must differ for this test to mean anything"
    names = set(studio.server.scene._handle_from_node_name)
    assert not [n for n in names if n.startswith(("/reads", "/selection", "/gizmos"))]
    antennas = {n.split("/")[2] for n in names if n.startswith("/antennas/")}
    assert antennas == {a.id for a in b.antennas}
    shelves = {n.split("/")[2] for n in names if n.startswith("/shelves/")}
    assert shelves == {s.id for s in b.shelves}
    picked = {e for epcs in studio.picks.values() for e in epcs}
    assert picked <= b_epcs and not (picked & (a_epcs - b_epcs))
    assert studio.selected is None and not studio.g_plot.visible
    assert "Click a tag" in studio.g_tag.content
    assert not studio.gizmos and studio.g_edit.value is False
    assert studio.g_open_list.value == "captures/paper-3d-sample" or studio.g_open_list.value.endswith(
        "paper-3d-sample")
    eye, target = tuple(studio.server.initial_camera.position), tuple(studio.server.initial_camera.look_at)
    assert eye != a_eye
    from app.viewer import model

    want_eye, want_target = model.camera_pose(b, zoom=1.15)
    assert eye == pytest.approx(tuple(want_eye)) and target == pytest.approx(tuple(want_target))


def test_implausible_tags_are_boxed_where_estimated_and_counted(studio):
    studio.load_capture(ROOT / "captures" / "paper-3d-sample")
    studio.method = "paper-3d-aoa"
    est = studio.relocate()
    bad = est.implausible_tags
    below = [t for t in bad if "below_floor" in t.flags]
    assert bad and below, "the sample no longer has implausible tags with paper-3d-aoa"
    outline = studio.server.scene.get_handle_by_name("/tags/implausible/outline")
    assert len(outline.points) == 12 * len(bad) + len(below)  # a box each, a line up to the floor
    centres = np.asarray(outline.points).reshape(len(outline.points), 2, 3)[: 12 * len(bad)].reshape(
        len(bad), 24, 3).mean(axis=1)
    np.testing.assert_allclose(centres, [t.position_m for t in bad], atol=1e-4)  # not moved
    located = np.asarray(studio.server.scene.get_handle_by_name("/tags/located").batched_positions)
    assert min(located[:, 2]) < 0  # drawn below the floor, where they were estimated
    assert f"{len(bad)} implausible" in studio.g_summary.content
    studio.method = "paper"
    studio.relocate()
    assert ("/tags/implausible" in studio.nodes) == bool(studio.estimates.implausible_tags)


def test_a_reference_moved_during_the_first_forecast_is_forecast_where_it_went(studio):
    """The first Monte Carlo is of the layout before the move: it becomes the base, is not
    drawn as the layout's, and the moved layout is forecast after it."""
    studio.load_scene(SCENES / "dense-shelf.json", seed=1, locate=False)
    studio.forecast(alternatives=False, wait=False)
    ref = studio.scene.references[0]
    target = ref.position_m + [0.0, 0.0, 0.15]
    studio.move_reference(ref.epc, target)  # while the first forecast runs
    until(lambda: studio.plan is not None and not studio.forecasting, "the forecasts", timeout_s=300)
    assert np.allclose(next(r for r in studio.plan.current.references if r.epc == ref.epc).position_m, target)
    assert studio._drawn_version == studio.layout_version and not studio.quick_shown


def test_plan_panel_forecasts_maps_follows_a_drag_and_applies_the_best_layout(studio, page):
    studio.load_scene(SCENES / "dense-shelf.json", seed=1, locate=False)
    page.press("Forecast this layout")
    until(lambda: studio.plan is not None and not studio.forecasting, "the forecast", timeout_s=240)
    first = studio.plan
    node = studio.server.scene.get_handle_by_name("/plan/map")
    assert studio.picks["/plan/map"] == [t.epc for t in first.current.targets]
    colors = np.array(node.batched_colors)
    assert len(colors) == len(studio.scene.targets) and len({tuple(c) for c in colors}) > 3
    assert "**Predicted error**" in studio.g_plan_text.content and "recommended" in studio.g_plan_text.content
    assert first.alternatives and not studio.g_plan_apply.disabled  # dense-shelf's pair is not the best
    # a reference dragged: the layout alone is forecast again, and the map follows
    page.set("Move antennas & references", True)
    until(lambda: any(k.startswith("ref/") for k in studio.gizmos), "the references' gizmos")
    ref = studio.scene.references[0]
    page.drag(f"/gizmos/ref/{ref.epc}", ref.position_m + [0.0, 0.0, 0.2])
    target = ref.position_m + [0.0, 0.0, 0.2]

    def forecast_of_the_drag_end() -> bool:
        p = studio.plan
        return p is not first and not studio.forecasting and np.allclose(
            next(r for r in p.current.references if r.epc == ref.epc).position_m, target)

    # at once, the quick forecast of the moved layout (the layout model, scaled by the first's ratio)
    until(lambda: studio.quick_plan is not None and np.allclose(
        next(r for r in studio.quick_plan.references if r.epc == ref.epc).position_m, target),
        "the quick forecast of the drag", timeout_s=120)
    quick = studio.quick_plan
    assert quick.kind == "quick" and [t.epc for t in quick.targets] == [t.epc for t in first.current.targets]
    assert [t.mean_m for t in quick.targets] != pytest.approx([t.mean_m for t in first.current.targets])
    until(forecast_of_the_drag_end, "the forecast of where the drag ended", timeout_s=300)
    assert not studio.quick_shown  # the Monte Carlo replaced it
    assert not np.array_equal(np.array(studio.server.scene.get_handle_by_name("/plan/map").batched_colors),
                              colors)
    # apply: the first forecast's best layout, for the references
    studio.plan = first
    best = first.best
    page.press("Apply the recommended layout")
    until(lambda: not studio.forecasting and studio.plan is not first, "the applied layout's forecast",
          timeout_s=240)
    got = {r.epc: r.position_m for r in studio.scene.references}
    assert {r.epc for r in best.references} == set(got)
    assert all(np.allclose(got[r.epc], r.position_m) for r in best.references)


def test_the_summary_shows_what_holds_for_the_whole_capture(studio):
    """Wang's room has no reference: `fused` says in the summary, once, that nothing measured
    its systematic error, beside the located count."""
    studio.load_capture(Path(__file__).resolve().parents[1] / "captures" / "wang-room-sample")
    text = studio.g_summary.content
    assert "3 located" in text and text.count("⚠ errors_unmeasured") == 1
