"""``antspin view`` (Rerun) and ``antspin studio`` (Viser): argument parsing and entry points.

    antspin view CAPTURE|SCENE.json [--method NAME] [--tag EPC]
                 [--save FILE.rrd | --serve [--web-port N] [--grpc-port N] | --connect [ADDR]]
                 [--seed N] [--speed X]
    antspin studio [--port N] [--host 127.0.0.1] [--capture DIR | --scene FILE] [--method NAME]
                   [--data DIR ...] [--work DIR] [--token [SECRET]]

``app/cli.py`` calls `register(subparsers)`. Rerun and Viser are imported inside the
commands, so the engine's command line works without them installed.

``view`` output, as Rerun's own tools do it: ``--save`` writes a .rrd; ``--serve`` hosts
the web viewer (HTTP + gRPC, both on 127.0.0.1) and prints its address; ``--connect``
sends to a running viewer (default ``rerun+http://127.0.0.1:9876/proxy``; a bare port
number works too); with none of them a native viewer is spawned when a display exists,
else the recording is saved to ``NAME.rrd`` and the command says where. A scene file
(``assets/scenes/*.json``) is spun live: simulated, streamed to the viewer as the reads
arrive, each tag located as soon as the beam has passed it; at 8x real time in a viewer,
as fast as possible into a file (``--speed`` sets it). SIGTERM stops ``view`` (and
``studio``) as Ctrl-C does: the recording is flushed and disconnected, then the ``rerun``
server it started is stopped (a native viewer's window stays open).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
from pathlib import Path

from antspin.methods import DEFAULT_METHOD

DEFAULT_CONNECT = "rerun+http://127.0.0.1:9876/proxy"
LIVE_SPEED = 8.0  # x real time: a live spin shown in a viewer


def _methods() -> list[str]:
    from antspin.methods import METHODS

    return list(METHODS)


def register(subparsers) -> None:
    """Add ``view`` and ``studio`` to an argparse subparsers object."""
    view = subparsers.add_parser(
        "view", help="show a capture (or spin a scene live) in the Rerun viewer",
        description="Show a capture and its estimates in Rerun, or spin a scene file live.")
    view.add_argument("capture", type=Path,
                      help="capture folder, or a scene .json to spin live (simulated)")
    view.add_argument("--method", default=DEFAULT_METHOD, choices=_methods(),
                      help=f"localization method (default: {DEFAULT_METHOD})")
    view.add_argument("--tag", metavar="EPC",
                      help="whose trace the default layout shows (default: the worst-located tag)")
    out = view.add_mutually_exclusive_group()
    out.add_argument("--save", metavar="FILE.rrd", type=Path, help="write a .rrd file instead of viewing")
    out.add_argument("--serve", action="store_true", help="host the web viewer on 127.0.0.1 and wait")
    out.add_argument("--connect", nargs="?", const=DEFAULT_CONNECT, metavar="ADDR",
                     help=f"send to a running viewer (default {DEFAULT_CONNECT}; a port number works)")
    view.add_argument("--web-port", type=int,
                      help="with --serve: HTTP port of the web viewer (default 9090, else a free one)")
    view.add_argument("--grpc-port", type=int, help="with --serve: gRPC port (default 9876, else free)")
    view.add_argument("--live", action="store_true",
                      help="replay a capture as if live (reads streamed, tags located as the beam passes)")
    view.add_argument("--seed", type=int, default=1, help="live spin: simulator seed (default 1)")
    view.add_argument("--speed", type=float, default=None,
                      help=f"live spin: x real time, 0 = as fast as possible (default {LIVE_SPEED:g} in a "
                           "viewer; as fast as possible to a file: --save, or no display)")
    view.set_defaults(func=cmd_view)

    studio = subparsers.add_parser(
        "studio", help="the interactive studio (web app, Viser)",
        description="Place antennas and reference tags, spin, and inspect every tag (web app).")
    studio.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080)")
    studio.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1: this machine only)")
    src = studio.add_mutually_exclusive_group()
    src.add_argument("--capture", type=Path, help="open this capture folder")
    src.add_argument("--scene", type=Path, help="open this scene file (default: assets/scenes/paper-2d.json)")
    studio.add_argument("--method", default=DEFAULT_METHOD, choices=_methods())
    studio.add_argument("--data", type=Path, action="append", metavar="DIR",
                        help="a folder the studio may open and save in (repeatable; default: the "
                             "project's captures/ and assets/scenes/)")
    studio.add_argument("--work", type=Path, metavar="DIR",
                        help="where saves and recordings go (default ./antspin-work)")
    studio.add_argument("--token", nargs="?", const=True, default=None, metavar="SECRET",
                        help="require a token in the URL (always on beyond 127.0.0.1; without "
                             "SECRET one is made for this launch)")
    studio.set_defaults(func=cmd_studio)


def _need(module: str, package: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        print(f"antspin: error: this command needs {package} (pip install '{package}')", file=sys.stderr)
        return False
    return True


def _connect_url(addr: str) -> str:
    if addr.isdigit():
        return f"rerun+http://127.0.0.1:{addr}/proxy"
    return addr


def live_speed(speed: float | None, to_file: bool) -> float:
    """x real time of a live spin: ``--speed`` when given (0: as fast as possible, ``inf``);
    else `LIVE_SPEED` for a viewer, and as fast as possible into a file (nobody watches)."""
    if speed is None:
        return math.inf if to_file else LIVE_SPEED
    return speed if speed > 0 else math.inf


def _is_scene_file(path: Path) -> bool:
    return path.is_file() and path.suffix == ".json"


def cmd_view(args: argparse.Namespace) -> int:
    if not _need("rerun", "rerun-sdk[catalog]"):
        return 2
    from . import sinks

    # SIGTERM (and SIGHUP) end it as Ctrl-C does: the recording is flushed and disconnected,
    # then the server we started is stopped, and its ports are free when we exit.
    with sinks.interrupt_on_signals() as signalled:
        try:
            return _view(args, signalled)
        except KeyboardInterrupt:
            return 130


def _view(args: argparse.Namespace, signalled: threading.Event) -> int:
    import rerun as rr  # noqa: F401

    from antspin.capture import Capture, read_capture
    from antspin.methods import get_method
    from antspin.reads import Reads

    from . import rerun_view as rv
    from . import sinks

    simulate = _is_scene_file(args.capture)
    live = simulate or args.live
    if simulate:
        from antspin.sim import load_scene

        scene, params = load_scene(args.capture)
        capture, estimates = Capture(scene, Reads.empty()), None
        name = args.capture.stem
    else:
        capture = read_capture(args.capture)
        for w in capture.warnings:
            print(f"warning: {w}", file=sys.stderr)
        estimates = None if live else get_method(args.method).locate(capture)
        name = capture.path.name if capture.path else "capture"
    blueprint = rv.blueprint(Capture(capture.scene, Reads.empty()) if live else capture, estimates, args.tag)
    rec = rv.new_recording()
    server = None
    to_file = bool(args.save) or not (args.serve or args.connect or sinks.has_display())
    try:
        if args.save:
            rec.save(str(args.save), default_blueprint=blueprint)
            where = f"saved {args.save}  (open it with: rerun {args.save})"
        elif args.serve:
            server = sinks.serve_web(args.grpc_port, args.web_port)
            rec.connect_grpc(server.url, default_blueprint=blueprint)
            print(f"Rerun web viewer: {server.web_url}", flush=True)
            where = f"serving at {server.web_url} (Ctrl-C to stop)"
        elif args.connect:
            rec.connect_grpc(_connect_url(args.connect), default_blueprint=blueprint)
            where = f"sent to {_connect_url(args.connect)}"
        elif not to_file:
            viewer = sinks.spawn_native()  # detached: its window stays open after we exit
            rec.connect_grpc(viewer.url, default_blueprint=blueprint)
            where = f"sent to the Rerun viewer (pid {viewer.proc.pid}, {viewer.url})"
        else:
            out = Path.cwd() / f"{name}.rrd"
            rec.save(str(out), default_blueprint=blueprint)
            where = (f"no display: saved {out}\n  view it with `rerun {out}` on a machine with a display, "
                     f"or `antspin view {args.capture} --serve` for the web viewer")
        if live:
            from .live import LiveSpin, log_live, replay

            speed = live_speed(args.speed, to_file)
            if simulate:
                spin = LiveSpin(scene, params, seed=args.seed, method=args.method, speed=speed)
            else:
                spin = replay(capture, args.method, speed)
            verb = "spinning" if simulate else "replaying"
            pace = f"at {speed:g}x" if math.isfinite(speed) else "as fast as possible"
            print(f"{verb} {args.capture.name} live {pace} ...", flush=True)
            # To a file: each series in one chunk at the end, not a chunk per 0.1 s batch.
            stats = log_live(rec, spin, flush_every_s=math.inf if to_file else 0.0)
            s = stats.summary()
            latency = "" if to_file else (f"; read-to-log latency median {s['latency_p50_ms']:.0f} ms, "
                                          f"max {s['latency_max_ms']:.0f} ms")
            print(f"{s['reads']:,} reads, {s['located']} tags located ({s['located_live']} while the antenna "
                  f"turned){latency}")
        else:
            timings = rv.log_capture(rec, capture, estimates)
            from .model import summary_line

            print(f"{name}: {len(capture.reads):,} reads, method {estimates.method}: "
                  f"{summary_line(estimates)} (logged in {timings['total']:.2f} s)")
        rec.flush()
        print(where, flush=True)
        if server is not None:
            with sinks.stop_on_signals() as stop:  # Ctrl-C: the way to end --serve, not an error
                while server.alive() and not stop.is_set() and not signalled.is_set():
                    stop.wait(0.5)
                sinks.close(rec, server)  # flush and disconnect, then stop the server
                server = rec = None
    finally:
        if rec is not None:
            sinks.close(rec, server)
    return 0


def cmd_studio(args: argparse.Namespace) -> int:
    if not _need("viser", "viser"):
        return 2
    from .studio import serve

    return serve(args.host, args.port, capture=str(args.capture) if args.capture else None,
                 scene=str(args.scene) if args.scene else None, method=args.method, data=args.data,
                 work=args.work, token=args.token)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m app.viewer.cli view ...``) until app/cli.py registers us."""
    p = argparse.ArgumentParser(prog="antspin")
    sub = p.add_subparsers(dest="command", required=True)
    register(sub)
    args = p.parse_args(argv)
    from antspin.capture import CaptureError

    try:
        return args.func(args)
    except (CaptureError, OSError, ValueError) as e:
        print(f"antspin: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())


def show_live(timeline, batches, method: str = DEFAULT_METHOD) -> None:
    """Show a live spin from devices in Rerun as it turns: ``timeline`` is the scene with
    its spins on the capture clock, ``batches`` the reads as they are recorded. A native
    viewer where there is a display, else the web viewer on 127.0.0.1 (address printed)."""
    if not _need("rerun", "rerun-sdk[catalog]"):
        for _ in batches:  # keep draining, so the spin is never held up
            pass
        return
    from antspin.capture import Capture
    from antspin.reads import Reads

    from . import rerun_view as rv
    from . import sinks
    from .live import LiveSpin, log_live

    blueprint = rv.blueprint(Capture(timeline, Reads.empty()), None, None)
    rec = rv.new_recording()
    server = None
    try:
        if sinks.has_display():
            viewer = sinks.spawn_native()  # detached: its window stays open after the spin
            rec.connect_grpc(viewer.url, default_blueprint=blueprint)
        else:
            server = sinks.serve_web(None, None)  # ours: stopped when the spin is shown
            rec.connect_grpc(server.url, default_blueprint=blueprint)
            print(f"Rerun web viewer: {server.web_url}", file=sys.stderr, flush=True)
        spin = LiveSpin(timeline, None, method=method, speed=float("inf"), source=batches)
        log_live(rec, spin)
    finally:
        sinks.close(rec, server)  # flush and disconnect, then stop the server
