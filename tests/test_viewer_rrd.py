"""The .rrd files `antspin view --save` writes: a live spin saved as fast as it can be
simulated and as compactly as the capture itself, and the README's screenshot command
working on them."""

from __future__ import annotations

import argparse
import collections
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rerun")
pytest.importorskip("rerun.chunk")

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "assets" / "scenes" / "paper-2d.json"


def _parser():
    from app.viewer.cli import register

    p = argparse.ArgumentParser(prog="antspin")
    register(p.add_subparsers(dest="command", required=True))
    return p


def test_live_speed_defaults(capsys):
    from app.viewer.cli import LIVE_SPEED, live_speed

    assert _parser().parse_args(["view", str(SCENE)]).speed is None
    assert live_speed(None, to_file=True) == math.inf  # nobody watches a file being written
    assert live_speed(None, to_file=False) == LIVE_SPEED == 8.0
    assert live_speed(2.0, to_file=True) == 2.0 and live_speed(0.0, to_file=False) == math.inf
    with pytest.raises(SystemExit):
        _parser().parse_args(["view", "--help"])
    assert "as fast as possible to a file" in " ".join(capsys.readouterr().out.split())


def test_saved_live_spin_is_unpaced_and_about_the_size_of_its_capture(tmp_path, monkeypatch, capsys):
    """`antspin view SCENE.json --save X.rrd`: the spin is simulated as fast as possible, and
    the .rrd holds each entity in a chunk or two, not one chunk per entity and 0.1 s batch.

    The bound: 1.5x what `antspin view CAPTURE --save` writes for the same reads (every
    read's time, RSSI, colour and phase, plus the fitted traces), room for what a live
    spin adds (a rotor sample and a lit-tags row per batch). It was 2x the capture's
    reads.csv while numbers were written with six decimals (1.62 MB; that recording is
    2.15 MB), the same bytes; the reads.csv is shorter now. Logged one batch at a time the
    live .rrd was 28 MB (~19,000 chunks of ~1.4 kB of header each)."""
    from rerun.chunk import RrdReader

    from antspin.capture import write_capture
    from antspin.sim import load_scene, simulate
    from app.viewer import live

    scene, params = load_scene(SCENE)
    capture = simulate(scene, params, seed=1)  # the seed `view` uses by default
    offline = _parser().parse_args(["view", str(write_capture(tmp_path / "cap", capture)), "--save",
                                    str(tmp_path / "offline.rrd")])
    assert offline.func(offline) == 0
    offline_bytes = (tmp_path / "offline.rrd").stat().st_size
    speeds = []
    real = live.LiveSpin

    def spy(*a, **k):
        speeds.append(k["speed"])
        return real(*a, **k)

    monkeypatch.setattr(live, "LiveSpin", spy)
    out = tmp_path / "live.rrd"
    args = _parser().parse_args(["view", str(SCENE), "--save", str(out)])
    assert args.func(args) == 0
    assert speeds == [math.inf]
    assert "as fast as possible" in capsys.readouterr().out
    size = out.stat().st_size
    assert size < 1.5 * offline_bytes, f".rrd {size:,} B, the capture's own {offline_bytes:,} B"
    chunks = collections.Counter()
    rows = collections.Counter()
    for c in RrdReader(out).stream():
        chunks[c.entity_path] += 1
        if not c.is_static and c.entity_path.endswith("/reads") and c.entity_path.startswith("/traces/"):
            rows["reads"] += c.num_rows
        if not c.is_static and c.entity_path == "/world/antennas/A/rotor":
            rows["rotor"] += c.num_rows
    assert sum(chunks.values()) < 3 * len(chunks)  # a chunk or two per entity
    assert rows["reads"] == len(capture.reads)  # every read is there
    assert rows["rotor"] > scene.spins[0].duration_s / 0.2  # the antenna turns batch by batch


def _vulkan() -> bool:
    return bool(os.environ.get("DISPLAY")) or any(Path("/usr/share/vulkan/icd.d").glob("*.json"))


@pytest.mark.skipif(not _vulkan(), reason="no Vulkan driver (mesa-vulkan-drivers) for a headless viewer")
def test_readme_screenshot_command_on_the_demos_rrd(tmp_path):
    """README: ``python scripts/screenshots.py --rrd x.rrd --png x.png`` on what
    ``antspin view CAPTURE --save x.rrd`` wrote (the demo's .rrd): a picture of the scene
    with the shelves drawn, not Rerun's "Data source finished without loading a recording"
    that ``rerun --headless --screenshot-to`` shows when it shoots before the file has loaded."""
    from app.viewer import browser

    rrd, png = tmp_path / "x.rrd", tmp_path / "x.png"
    args = _parser().parse_args(["view", str(ROOT / "captures" / "paper-2d-sample"), "--save", str(rrd)])
    assert args.func(args) == 0
    env = {**os.environ, "WGPU_BACKEND": os.environ.get("WGPU_BACKEND", "vulkan")}
    run = subprocess.run([sys.executable, "scripts/screenshots.py", "--rrd", str(rrd), "--png", str(png)],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    px = browser.png_pixels(png.read_bytes())
    assert px.shape[:2] == (900, 1600)
    assert browser.wood_fraction(px) > 0.01  # the shelves are drawn: the recording loaded
    assert browser.distinct_colours(px) > 1000
