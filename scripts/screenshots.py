"""Screenshots of both viewers on the paper-2d demo, for the docs (``make screenshots``).

    python scripts/screenshots.py [--out docs/img] [--seed 1] [--time 97]
    python scripts/screenshots.py --rrd FILE.rrd --png OUT.png [--time S] [--size 1600x900]

1. Rerun: the demo capture logged to a .rrd with the default layout (side panels hidden),
   opened in an offscreen Rerun viewer (``rerun --headless``, Vulkan via Mesa's lavapipe),
   time cursor set mid-spin (the beam on the second shelf, the first one located), saved
   as ``rerun-paper-2d.png``.
2. Studio: the same scene in the Viser studio, opened in headless Chromium (Playwright,
   SwiftShader WebGL2) with one tag selected: ``studio-paper-2d.png``; and during a live
   spin: ``studio-live.png``; and the demo flow, clicked through step by step
   (``studio-demo-*.png``, `demo_flow_shots`).

``--rrd``: a screenshot of any .rrd (``antspin view ... --save``), once it has loaded; the time
cursor at ``--time`` (default: the end of the recording). ``rerun --headless --screenshot-to
OUT.png FILE.rrd`` does not wait: it shoots 10 frames after the viewer starts, and a .rrd the
size of the demo's is not loaded by then ("Data source finished without loading a recording").

Needs: rerun-sdk, viser, playwright, Chromium (/usr/bin/chromium) and mesa-vulkan-drivers
(``--rrd``: rerun-sdk and mesa-vulkan-drivers only). Every server listens on 127.0.0.1 only.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from antspin.methods import DEFAULT_METHOD, get_method  # noqa: E402
from antspin.sim import load_scene, simulate  # noqa: E402
from app.viewer import browser, model, sinks  # noqa: E402
from app.viewer import rerun_view as rv  # noqa: E402

SCENE = ROOT / "assets" / "scenes" / "paper-2d.json"


def demo(seed: int):
    scene, params = load_scene(SCENE)
    capture = simulate(scene, params, seed=seed)
    return scene, params, capture, get_method(DEFAULT_METHOD).locate(capture)


def showcase_tag(capture, estimates, before_s: float):
    """A representative tag for the trace panel: located by ``before_s``, the median error
    among those, on the first shelf the beam passed (not hand-picked for a small error)."""
    cands = [t for t in estimates.tags if t.located and t.error_m is not None
             and model.reveal_time_s(capture, t) < before_s]
    cands.sort(key=lambda t: t.error_m)
    return cands[len(cands) // 2] if cands else model.worst_tag(estimates)


def rerun_shot(capture, estimates, tag, t_s: float, out: Path, size=(1600, 900)) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "demo.rrd"
        rv.save_rrd(rrd, capture, estimates, tag_epc=tag.epc, panels=False)
        return rrd_shot(rrd, t_s, out, size)


def rrd_shot(rrd: Path, t_s: float | None, out: Path, size=(1600, 900), timeout_s: float = 120.0) -> Path:
    """A headless Rerun viewer's screenshot of ``rrd`` with the time cursor at ``t_s`` (None:
    the end of its timeline), taken once the recording has loaded."""
    from rerun.experimental import ViewerClient

    with tempfile.TemporaryDirectory() as tmp:
        with sinks.headless_viewer(*size, log=Path(tmp) / "viewer.log") as viewer:
            client = ViewerClient.connect(viewer.url)
            client.open(str(Path(rrd).resolve()))
            deadline, end = time.monotonic() + timeout_s, None
            while end is None:  # wait until the recording is loaded
                state = client.get_state()
                ends = [tl.end for r in state.recordings for tl in r.timelines
                        if tl.name == rv.TIMELINE and tl.end]
                if ends:
                    end = max(ends)
                elif time.monotonic() > deadline:
                    raise RuntimeError(f"the Rerun viewer did not load {rrd} in {timeout_s:.0f} s "
                                       f"(its log: {(Path(tmp) / 'viewer.log').read_text()[-2000:]})")
                else:
                    time.sleep(0.3)
            t_s = end / 1e9 if t_s is None else t_s  # the timeline's range is in nanoseconds
            client.set_time(rv.TIMELINE, duration=float(t_s), play_state="paused")
            time.sleep(6.0)  # let the notices fade and the software renderer settle
            client.save_screenshot(str(out))
    return out


def studio_shots(scene_path: Path, seed: int, out_dir: Path, tag_epc: str | None, size=(1600, 900),
                 live_at_s: float = 88.0) -> list[Path]:
    from app.viewer.studio import Studio

    outs = []
    studio = Studio(port=sinks.free_port())
    try:
        est = studio.load_scene(scene_path, seed=seed)
        epc = tag_epc or model.worst_tag(est).epc
        studio.select(epc)
        with browser.page(*size) as pg:
            pg.goto(studio.url(), wait_until="domcontentloaded")
            pg.add_style_tag(content=browser.HIDE_NOTICES)
            pg.wait_for_selector("canvas", timeout=30_000)
            _settle(pg)
            outs.append(out_dir / "studio-paper-2d.png")
            pg.screenshot(path=str(outs[-1]))
            # A live spin, paused while the beam sweeps the second shelf (the software renderer
            # is slow, so the spin is stopped there and the page given time to catch up).
            studio.load_scene(scene_path, seed=seed, locate=False)
            spins = studio.scene.spins
            t0, t1 = min(s.t_start_s for s in spins), max(s.t_end_s for s in spins)
            target = (live_at_s - t0) / (t1 - t0)
            studio.spin(live=True, speed=10.0)
            deadline = time.monotonic() + 120
            while studio.spinning and studio.progress < target and time.monotonic() < deadline:
                time.sleep(0.02)
            studio.stop_spin()
            located = [t for t in (studio.estimates.tags if studio.estimates else []) if t.located]
            studio.select(located[-1].epc if located else (tag_epc or epc))  # the latest located
            _settle(pg)
            time.sleep(3.0)
            outs.append(out_dir / "studio-live.png")
            pg.screenshot(path=str(outs[-1]))
    finally:
        studio.stop()
    return outs


def demo_flow_shots(out_dir: Path, size=(1600, 900)) -> list[Path]:
    """The studio as a visitor at a demo clicks through it, a picture per step:
    ``studio-demo-1-open.png`` (a sample chosen in Open), ``-2-tag`` (a tag clicked),
    ``-3-spin`` (Spin: the recording replayed, mid-spin), ``-4-method`` (the method
    switched), ``-5-export`` (Save JSON asking before it overwrites). Every step is a click
    in the page except the tag (picking on a software-rendered canvas is not reliable:
    the same callback a click fires is called). Raises if any step shows an error."""
    from app.viewer.studio import Studio

    outs: list[Path] = []
    with tempfile.TemporaryDirectory() as tmp, \
            Studio(port=sinks.free_port(), work=Path(tmp) / "work") as studio, browser.page(*size) as pg:
        def shot(name: str) -> None:
            if "⚠" in studio.g_summary.content:
                raise RuntimeError(f"{name}: the studio shows an error: {studio.g_summary.content}")
            pg.mouse.move(size[0] // 2, size[1] - 20)  # off the controls: no tooltip over the panel
            time.sleep(2.0)
            outs.append(out_dir / f"studio-demo-{name}.png")
            pg.screenshot(path=str(outs[-1]))

        pg.goto(studio.url(), wait_until="domcontentloaded")
        pg.add_style_tag(content=browser.HIDE_NOTICES)
        pg.get_by_text("ANTspin studio").first.wait_for(timeout=30_000)
        browser.choose(pg, "Open", "captures/paper-2d-sample")
        browser.wait_for_summary(studio, "located")
        _settle(pg)
        shot("1-open")
        epc = model.worst_tag(studio.estimates).epc
        studio.on_pick("/tags/located", studio.picks["/tags/located"].index(epc))
        pg.get_by_text(epc).first.wait_for(timeout=20_000)
        shot("2-tag")
        studio.g_speed.value = 8
        browser.press(pg, "Spin ▶")
        deadline = time.monotonic() + 120
        while (not studio.spinning or studio.progress < 0.6) and time.monotonic() < deadline:
            time.sleep(0.05)
        outs.append(out_dir / "studio-demo-3-spin.png")  # while it turns
        pg.mouse.move(size[0] // 2, size[1] - 20)
        pg.screenshot(path=str(outs[-1]))
        browser.wait_for_summary(studio, "located", timeout_s=180)  # the replay's end
        browser.choose(pg, "Method", "paper")
        browser.wait_for_summary(studio, "method **paper**")
        studio.select(epc)
        shot("4-method")
        pg.get_by_text("Export", exact=True).click()
        browser.press(pg, "Save JSON")
        browser.wait_for_summary(studio, "saved")
        browser.press(pg, "Save JSON")
        pg.get_by_role("button", name="Overwrite").wait_for(timeout=20_000)
        shot("5-export")
        browser.press(pg, "Overwrite")
        browser.wait_for_summary(studio, "saved")
    return outs


def plan_shot(out_dir: Path, size=(1600, 900)) -> list[Path]:
    """The studio's Plan panel on the dense shelf: the forecast run from the page, its map on
    the shelf face and the ranked layouts in the panel (``studio-plan.png``)."""
    from app.viewer.studio import Studio

    with tempfile.TemporaryDirectory() as tmp, \
            Studio(port=sinks.free_port(), work=Path(tmp) / "work") as studio, browser.page(*size) as pg:
        studio.load_scene(SCENE.parent / "dense-shelf.json", seed=1, locate=False)
        pg.goto(studio.url(), wait_until="domcontentloaded")
        pg.add_style_tag(content=browser.HIDE_NOTICES)
        pg.get_by_text("ANTspin studio").first.wait_for(timeout=30_000)
        for folder in ("Data", "Method"):  # folded, so the forecast and the layouts show under Plan
            pg.get_by_text(folder, exact=True).first.click()
        pg.get_by_text("Plan", exact=True).first.click()
        browser.press(pg, "Forecast this layout")
        deadline = time.monotonic() + 300
        while (studio.plan is None or studio.forecasting) and time.monotonic() < deadline:
            time.sleep(0.2)
        if studio.plan is None:
            raise RuntimeError(f"the forecast did not finish: {studio.g_plan_text.content}")
        # from beside the antenna, facing the shelf: the map is on the faces it looks at
        import numpy as np

        c = np.mean([t.position_m for t in studio.scene.targets], axis=0)
        a = studio.scene.antennas[0].position_m
        back = np.r_[(a - c)[:2], 0.0]
        side = np.array([-back[1], back[0], 0.0])
        eye, target = c + 1.3 * back - 0.8 * side + np.array([0.0, 0.0, 0.3]), c  # the mast out of the way
        for client in studio.server.get_clients().values():
            client.camera.position, client.camera.look_at = tuple(eye), tuple(target)
        _settle(pg)
        pg.mouse.move(size[0] // 2, size[1] - 20)
        time.sleep(2.0)
        out = out_dir / "studio-plan.png"
        pg.screenshot(path=str(out))
    return [out]


def device_shots(out_dir: Path, seed: int, speed_deg_s: float = 24.0, size=(1600, 900)) -> list[Path]:
    """A live spin through the LLRP and GRBL emulators: recorded by `SpinSession` and logged
    to Rerun as it came (shot mid-spin), and the same in the studio while it turns."""
    import dataclasses
    import queue

    from antspin.capture import Capture
    from antspin.devices import open_reader, open_rotator
    from antspin.devices.session import SpinSession
    from antspin.emulators.grbl import GrblEmulator
    from antspin.emulators.llrp import LlrpEmulator
    from antspin.emulators.world import EmulatedWorld
    from antspin.reads import Reads
    from app.viewer.live import LiveSpin, log_live
    from app.viewer.studio import Studio

    scene, params = load_scene(SCENE)
    spin = dataclasses.replace(scene.spins[0], t_start_s=0.0, t_end_s=360.0 / speed_deg_s)
    scene = dataclasses.replace(scene, spins=[spin])
    outs = []
    with tempfile.TemporaryDirectory() as tmp:
        world = EmulatedWorld(scene, params, seed=seed)
        with LlrpEmulator(world) as llrp, GrblEmulator(world) as grbl:
            batches: queue.Queue = queue.Queue()
            timeline: list = []
            session = SpinSession(open_reader(llrp.address, (1,)), {"A": open_rotator(grbl.address)}, scene,
                                  Path(tmp) / "cap")
            session.run(on_batch=batches.put, on_timeline=timeline.append)
        batches.put(None)
        rrd = Path(tmp) / "live.rrd"
        rec = rv.new_recording()
        rec.save(str(rrd), default_blueprint=rv.blueprint(Capture(timeline[0], Reads.empty()), None, None,
                                                          panels=False))
        log_live(rec, LiveSpin(timeline[0], None, speed=float("inf"), source=iter(batches.get, None)),
                 flush_every_s=float("inf"))  # a file: one chunk per entity
        rec.flush()
        t = timeline[0].spins[0]
        outs.append(rrd_shot(rrd, t.t_start_s + 0.62 * t.duration_s, out_dir / "rerun-live-llrp.png", size))
        why = browser.why_not()
        if why:
            print(f"skipping the studio's live device shot: {why}", file=sys.stderr)
            return outs
        world = EmulatedWorld(scene, params, seed=seed)
        studio = Studio(port=sinks.free_port())
        try:
            with LlrpEmulator(world) as llrp, GrblEmulator(world) as grbl, browser.page(*size) as pg:
                studio.load_scene(SCENE, seed=seed, locate=False)
                studio.scene = scene
                pg.goto(studio.url(), wait_until="domcontentloaded")
                pg.add_style_tag(content=browser.HIDE_NOTICES)
                pg.wait_for_selector("canvas", timeout=30_000)
                _settle(pg)
                studio.spin_devices(llrp.address, grbl.address, Path(tmp) / "studio-cap")
                deadline = time.monotonic() + 120
                while studio.spinning and studio.progress < 0.62 and time.monotonic() < deadline:
                    time.sleep(0.02)
                outs.append(out_dir / "studio-live-llrp.png")
                time.sleep(1.0)
                pg.screenshot(path=str(outs[-1]))
                studio.stop_spin()
        finally:
            studio.stop()
    return outs


def _settle(pg, timeout_s: float = 40.0) -> None:
    """Wait until the canvas shows the shelves (the software renderer is slow to start)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        px = browser.canvas_pixels(pg)
        if browser.wood_fraction(px) > 0.01:
            break
        time.sleep(1.0)
    time.sleep(2.0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "img")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--time", type=float, help="Rerun time cursor, seconds (default 97; with --rrd the end)")
    p.add_argument("--only", choices=["rerun", "studio", "devices", "plan"],
                   help="make one set of screenshots only (devices: a live spin through the emulators)")
    p.add_argument("--rrd", type=Path, help="only a screenshot of this .rrd (with --png)")
    p.add_argument("--png", type=Path, help="with --rrd: where the screenshot goes")
    p.add_argument("--size", default="1600x900", help="with --rrd: window size WxH (default 1600x900)")
    args = p.parse_args(argv)
    if args.rrd is not None or args.png is not None:
        if args.rrd is None or args.png is None:
            p.error("--rrd and --png go together")
        if not args.rrd.is_file():
            p.error(f"no such .rrd: {args.rrd}")
        w, h = (int(v) for v in args.size.lower().split("x"))
        made = [rrd_shot(args.rrd, args.time, args.png, (w, h))]
    else:
        made = screenshots(args)
    for path in made:
        px = browser.png_pixels(path.read_bytes())
        print(f"{path}  {px.shape[1]}x{px.shape[0]}, {browser.distinct_colours(px)} colours, "
              f"shelf {100 * browser.wood_fraction(px):.1f} %")
    return 0


def screenshots(args) -> list[Path]:
    """The docs' pictures (``make screenshots``)."""
    args.out.mkdir(parents=True, exist_ok=True)
    args.time = 97.0 if args.time is None else args.time
    scene, params, capture, est = demo(args.seed)
    tag = showcase_tag(capture, est, args.time)
    made = []
    if args.only in (None, "rerun"):
        made.append(rerun_shot(capture, est, tag, args.time, args.out / "rerun-paper-2d.png"))
        # our estimator in 3-D: both antennas' rays and each tag's 2-sigma ellipsoid
        scene3, params3 = load_scene(SCENE.parent / "paper-3d.json")
        cap3 = simulate(scene3, params3, seed=args.seed)
        est3 = get_method("fused").locate(cap3)
        made.append(rerun_shot(cap3, est3, showcase_tag(cap3, est3, 1e9), scene3.spins[-1].t_end_s,
                               args.out / "rerun-paper-3d-fused.png"))
    if args.only in (None, "studio"):
        why = browser.why_not()
        if why:
            print(f"skipping the studio screenshots: {why}", file=sys.stderr)
        else:
            made += studio_shots(SCENE, args.seed, args.out, tag.epc)
            made += demo_flow_shots(args.out)
            made += plan_shot(args.out)
    if args.only == "plan":
        made += plan_shot(args.out)
    if args.only in (None, "devices"):
        made += device_shots(args.out, args.seed)
    return made


if __name__ == "__main__":
    raise SystemExit(main())
