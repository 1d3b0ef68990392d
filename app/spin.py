"""``antspin spin`` (a live spin on devices) and ``antspin emulate`` (devices to try it on).

    antspin spin --reader llrp://HOST[:PORT] | iot://HOST | m100:/dev/ttyUSB0 | sim
                 --rotator [ANTENNA=]timed:DEG_PER_S[?relay=/dev/ttyUSB2]
                           | grbl:/dev/ttyACM0 | pelco:/dev/ttyUSB1
                 --scene SCENE --out CAPTURE [--method M] [--view] [--tx-power DBM]
    antspin emulate llrp|iot|m100 [grbl|pelco|relay] --scene SCENE [--port N] [--seed N]

Exit status of ``spin``: 0 when every spin completed, 1 when one ended early (a device
fault, Ctrl-C: the capture holds everything read, and says how it ended), 2 when nothing
could be started.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from pathlib import Path

from antspin.devices import READER_SCHEMES, ROTATOR_SCHEMES, DeviceError
from antspin.methods import DEFAULT_METHOD


def register(sub) -> None:
    sp = sub.add_parser("spin", help="a live spin on a reader and a rotator (or the simulator)",
                        description="Connect, check the reference tags, rotate and inventory, record a "
                        "capture, locate the tags and print them.")
    sp.add_argument("--reader", required=True, metavar="ADDR", help="; ".join(READER_SCHEMES))
    sp.add_argument("--rotator", action="append", required=True, metavar="[ANTENNA=]ADDR",
                    help=f"{'; '.join(ROTATOR_SCHEMES)} (once, or once per antenna as A=grbl:...)")
    sp.add_argument("--scene", required=True, help="scene file or name: antennas, spins, tags")
    sp.add_argument("--out", required=True, type=Path, help="capture folder to write")
    sp.add_argument("--method", default=DEFAULT_METHOD,
                    help=f"localization method (default: {DEFAULT_METHOD})")
    sp.add_argument("--tx-power", type=float, metavar="DBM", help="reader transmit power")
    sp.add_argument("--speed", type=float, metavar="DEG_PER_S",
                    help="turn at this speed (default: the scene's spins'; a timed table: its own)")
    sp.add_argument("--no-reference-check", action="store_true",
                    help="rotate without first checking that the reference tags are read")
    sp.add_argument("--seed", type=int, default=1, help="--reader sim: simulator seed (default 1)")
    sp.add_argument("--view", action="store_true", help="show the spin live in Rerun as it turns")
    sp.set_defaults(func=cmd_spin)

    em = sub.add_parser("emulate", help="emulated devices that speak the real protocols",
                        description="Start emulated devices (fed by the simulator's physics for a scene) "
                        "and print where they listen, to point `antspin spin` at.")
    em.add_argument("devices", nargs="+", choices=["llrp", "iot", "m100", "grbl", "pelco", "relay"],
                    help="a reader (llrp, iot, m100) and/or a rotator (grbl, pelco, relay: a timed "
                    "table switched by a USB relay, the default with a reader alone)")
    em.add_argument("--scene", required=True, help="scene file or name")
    em.add_argument("--port", type=int, default=0, help="TCP port of a networked reader (default: free)")
    em.add_argument("--seed", type=int, default=1, help="simulator seed (default 1)")
    em.set_defaults(func=cmd_emulate)


# ---------------------------------------------------------------------------- spin


def _rotators(specs: list[str], scene, world, say) -> dict:
    from antspin.devices import open_rotator

    by_antenna: dict[str, str] = {}
    for spec in specs:
        name, sep, address = spec.partition("=")
        if sep and ":" not in name:
            if name not in {a.id for a in scene.antennas}:
                raise DeviceError(f"--rotator {spec}: no antenna {name!r} in the scene "
                                  f"({', '.join(a.id for a in scene.antennas)})")
            by_antenna[name] = address
        else:
            by_antenna.update({a.id: spec for a in scene.antennas if a.id not in by_antenna})
    out, made = {}, {}
    for antenna_id, address in by_antenna.items():
        if address in made:  # one device turning several antennas in turn
            out[antenna_id] = made[address]
            continue
        switch, prompt = None, None
        if address.startswith("timed:"):
            switch, prompt = _timed_switch(address, antenna_id, world, say)
            address = address.split("?")[0]
        made[address] = out[antenna_id] = open_rotator(address, switch=switch, prompt=prompt)
    return out


def _timed_switch(address: str, antenna_id: str, world, say):
    """How a timed table is switched: a USB relay, the simulated world's table, or the user."""
    from urllib.parse import parse_qs

    query = parse_qs(address.partition("?")[2])
    if "relay" in query:
        from antspin.devices.relay import LcusRelay

        return LcusRelay(query["relay"][0]), None
    if world is not None:
        motion = world.motions[antenna_id]

        def switch(on: bool) -> None:
            if on:
                sweep, rate, direction = world.spin_motion(antenna_id)
                motion.turn(world.now_s(), sweep, rate, direction)
            else:
                motion.halt(world.now_s())

        return switch, None

    def prompt(text: str) -> None:
        say(f"{text}: press Enter the moment you switch it on")
        input()

    return None, prompt


def cmd_spin(args: argparse.Namespace) -> int:
    from antspin.devices import open_reader
    from antspin.devices.session import SpinSession, port_of
    from antspin.sim import load_scene

    from .cli import format_table, scene_path

    scene, params = load_scene(scene_path(args.scene))
    used = {s.antenna for s in scene.spins}
    ports = tuple(sorted(port_of(scene, a) for a in scene.antennas if a.id in used))
    world = None
    if args.reader == "sim":
        from antspin.emulators.world import EmulatedWorld

        world = EmulatedWorld(scene, params, seed=args.seed)
    options = {} if args.tx_power is None else {"tx_power_dbm": args.tx_power}

    def say(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    try:
        reader = open_reader(args.reader, ports, world=world, **options)
        rotators = _rotators(args.rotator, scene, world, say)
        session = SpinSession(reader, rotators, scene, args.out, speed_deg_s=args.speed,
                              check_references=not args.no_reference_check)
    except DeviceError as e:
        print(f"antspin: error: {e}", file=sys.stderr)
        return 2
    bar = _progress_bar()
    viewer = _LiveView(args.method) if args.view else None
    try:
        result = session.run(on_batch=viewer.batch if viewer else None, on_progress=bar.update,
                             on_message=say, on_timeline=viewer.start if viewer else None)
    except DeviceError as e:
        bar.close()
        print(f"antspin: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        bar.close()
        print("antspin: interrupted before the spin started; nothing was recorded", file=sys.stderr)
        return 2
    bar.close()
    if viewer is not None:
        viewer.finish()
    return _report(result, args, format_table)


def _report(result, args, format_table) -> int:
    from antspin.capture import read_capture
    from antspin.methods import get_method

    how = result.ended.get("how", "completed")
    print(f"{result.folder}: {result.reads} reads; the spin {how}"
          + (f": {result.ended['message']}" if result.ended.get("message") else ""))
    if result.unchecked_references:
        print(f"(not checked before rotating, being behind the antenna: "
              f"{', '.join(result.unchecked_references)})", file=sys.stderr)
    if result.reads:
        capture = read_capture(result.folder)
        print()
        print(format_table(get_method(args.method).locate(capture)))
    return 0 if how == "completed" else 1


class _progress_bar:
    """angle, reads/s and tags seen on one line of stderr (tqdm), while a spin runs."""

    def __init__(self):
        self._bar, self._spin = None, None

    def update(self, p) -> None:
        from tqdm import tqdm

        if self._bar is None or self._spin != p.spin:
            if self._bar is not None:
                self._bar.close()
            self._spin = p.spin
            self._bar = tqdm(total=100, desc=f"spin {p.spin}", unit="%", file=sys.stderr, leave=True,
                             bar_format="{desc} {bar} {percentage:3.0f}% {postfix}",
                             disable=not sys.stderr.isatty())
        self._bar.n = round(100 * p.fraction)
        self._bar.set_postfix_str(f"{p.angle_deg % 360:5.1f} deg, {p.reads_per_s:5.0f} reads/s, "
                                  f"{p.tags_seen} tags", refresh=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class _LiveView:
    """--view: the live Rerun viewer (`app.viewer.live`) fed with the session's batches."""

    def __init__(self, method: str):
        import queue

        self.method = method
        self._q: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None

    def start(self, timeline) -> None:
        self._thread = threading.Thread(target=self._show, args=(timeline,), daemon=True,
                                        name="antspin-live-view")
        self._thread.start()

    def batch(self, reads) -> None:
        self._q.put(reads)

    def _batches(self):
        while True:
            item = self._q.get()
            if item is None:
                return
            yield item

    def _show(self, timeline) -> None:
        from .viewer.cli import show_live

        show_live(timeline, self._batches(), self.method)

    def finish(self) -> None:
        self._q.put(None)
        if self._thread is not None:
            self._thread.join(timeout=30.0)


# ---------------------------------------------------------------------------- emulate


def cmd_emulate(args: argparse.Namespace) -> int:
    from antspin.emulators.world import EmulatedWorld
    from antspin.sim import load_scene

    from .cli import scene_path

    path = scene_path(args.scene)
    scene, params = load_scene(path)
    world = EmulatedWorld(scene, params, seed=args.seed)
    readers = [d for d in args.devices if d in ("llrp", "iot", "m100")]
    rotators = [d for d in args.devices if d in ("grbl", "pelco", "relay")]
    if readers and not rotators:  # the paper's timed table, switched on by a USB relay
        rotators = ["relay"]
    if len(readers) > 1 or len(rotators) > 1:
        print("antspin: error: emulate at most one reader and one rotator", file=sys.stderr)
        return 2
    started = []
    try:
        for kind in readers + rotators:
            started.append(_emulator(kind, world, args))
        for e in started:
            e.start()
    except (DeviceError, OSError) as e:
        for s in started:
            s.stop()
        print(f"antspin: error: {e}", file=sys.stderr)
        return 2
    for kind, e in zip(readers + rotators, started, strict=True):
        print(f"{kind:6s} {e.address}", flush=True)
    reader = next((e.address for k, e in zip(readers + rotators, started, strict=True) if k in readers), None)
    rotator = next((e.address for k, e in zip(readers + rotators, started, strict=True) if k in rotators),
                   None)
    speed = math.degrees(scene.spins[0].rate_rad_s) if scene.spins else 3.0
    if rotator and rotator.startswith("relay:"):
        rotator = f"timed:{speed:g}?relay={rotator[len('relay:'):]}"
    if reader:
        print(f"\ntry: antspin spin --reader {reader} --rotator {rotator or f'timed:{speed:g}'} "
              f"--scene {path} --out /tmp/live-capture", flush=True)
    print("(Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        for e in started:
            e.stop()
    return 0


def _emulator(kind: str, world, args):
    if kind == "llrp":
        from antspin.emulators.llrp import LlrpEmulator

        return LlrpEmulator(world, port=args.port)
    if kind == "iot":
        from antspin.emulators.iot import IotEmulator

        return IotEmulator(world, port=args.port)
    if kind == "m100":
        from antspin.emulators.m100 import M100Emulator

        return M100Emulator(world)
    if kind == "grbl":
        from antspin.emulators.grbl import GrblEmulator

        return GrblEmulator(world)
    if kind == "pelco":
        from antspin.emulators.pelco import PelcoEmulator

        return PelcoEmulator(world)
    from antspin.emulators.relay import RelayEmulator

    return RelayEmulator(world)
