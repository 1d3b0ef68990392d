"""Headless Chromium via Playwright, for the browser test and the screenshots.

WebGL2 comes from SwiftShader (no GPU needed). Nothing is fetched from the network: the
studio's client is served by Viser from this machine, and Chromium is started with its
background networking, updates and sync switched off, in a fresh profile.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--disable-default-apps", "--disable-extensions"]
# Viser shows a notice when WebGL runs in software; it would cover part of a screenshot.
HIDE_NOTICES = ".mantine-Notifications-root, .mantine-Notification-root { display: none !important; }"


def chromium_path() -> str | None:
    env = os.environ.get("ANTSPIN_CHROMIUM")
    if env:
        return env if Path(env).exists() else None
    return next((p for p in CHROMIUM_CANDIDATES if Path(p).exists()), None)


def why_not() -> str | None:
    """Why a browser cannot run here (None when it can)."""
    try:
        import playwright  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright)"
    if chromium_path() is None:
        return "Chromium not found (apt-get install chromium, or set ANTSPIN_CHROMIUM)"
    return None


@contextmanager
def page(width: int = 1600, height: int = 900, scale: float = 1.0):
    """A fresh headless Chromium page (its own throw-away profile)."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="antspin-chromium-")
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                profile, executable_path=chromium_path(), headless=True, args=ARGS,
                viewport={"width": width, "height": height}, device_scale_factor=scale)
            try:
                pg = ctx.pages[0] if ctx.pages else ctx.new_page()
                yield pg
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def png_pixels(png: bytes) -> np.ndarray:
    """(h, w, 3) uint8 pixels of a PNG."""
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def canvas_pixels(pg, timeout_ms: int = 60_000) -> np.ndarray:
    """The first canvas's pixels, from a page screenshot clipped to it: an element screenshot
    first waits for the element to hold still over two animation frames, which a software
    renderer on a loaded machine may not draw within Playwright's timeout."""
    canvas = pg.locator("canvas").first
    box = canvas.bounding_box(timeout=timeout_ms)
    return png_pixels(pg.screenshot(clip=box, timeout=timeout_ms))


def wood_fraction(pixels: np.ndarray) -> float:
    """Share of pixels in the shelves' wood tones (the scene is really drawn, not just the UI)."""
    r, g, b = (pixels[..., k].astype(int) for k in range(3))
    wood = (r > 120) & (r - b > 35) & (g > 80) & (r > g) & (g > b)
    return float(wood.mean())


def distinct_colours(pixels: np.ndarray) -> int:
    flat = (pixels[..., 0].astype(np.int64) << 16) | (pixels[..., 1].astype(np.int64) << 8) | pixels[..., 2]
    return int(np.unique(flat).size)


# ---------------------------------------------------------------------- clicking the studio


def open_studio(pg, url: str, timeout_ms: int = 30_000) -> list[str]:
    """Load the studio in ``pg`` until its panel shows; returns the list the page's script
    errors are collected in (a test asserts it stays empty)."""
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(url, wait_until="domcontentloaded")
    pg.add_style_tag(content=HIDE_NOTICES)
    pg.wait_for_selector("canvas", timeout=timeout_ms)
    pg.get_by_text("ANTspin studio").first.wait_for(timeout=timeout_ms)
    return errors


def field(pg, label: str):
    """The input in a GUI row labelled ``label`` (with a hint, Viser's input loses the
    label's id, so Playwright's get_by_label cannot find it)."""
    import re

    row = pg.locator("label", has_text=re.compile(f"^{re.escape(label)}$")).first
    return row.locator("xpath=ancestor::div[.//input][1]//input").first


def choose(pg, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown labelled ``label``, as a user clicks it."""
    pg.get_by_label(label, exact=True).click()
    pg.get_by_role("option", name=option, exact=True).click()


def press(pg, button: str) -> None:
    pg.get_by_role("button", name=button, exact=True).click()


def wait_for_summary(studio, text: str, timeout_s: float = 60.0) -> str:
    """The studio's summary once it says ``text`` and no spin is running."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in studio.g_summary.content and not studio.spinning:
            return studio.g_summary.content
        time.sleep(0.2)
    raise TimeoutError(f"the summary never said {text!r}: {studio.g_summary.content!r}")
