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
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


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
        errors = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(studio.url(), wait_until="domcontentloaded")
        pg.add_style_tag(content=browser.HIDE_NOTICES)
        pg.wait_for_selector("canvas", timeout=30_000)
        pg.get_by_text("ANTspin studio").first.wait_for(timeout=30_000)
        canvas = pg.locator("canvas").first
        deadline, wood, colours = time.monotonic() + 45, 0.0, 0
        while time.monotonic() < deadline:
            px = browser.png_pixels(canvas.screenshot())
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
