"""The ``antspin`` command line.

    antspin locate CAPTURE [--method NAME] [--json FILE|-] [--csv FILE]
    antspin simulate SCENE --seed N --out CAPTURE [--set NAME=VALUE ...]
    antspin view CAPTURE|SCENE [--save F.rrd | --serve | --connect]    (app/viewer)
    antspin studio [--port N]                                         (app/viewer)
    antspin bench [throughput|viewer|accuracy|stress|plan|all]        (app/bench)
    antspin spin --reader ADDR --rotator ADDR --scene SCENE --out CAPTURE   (app/spin.py)
    antspin emulate llrp|iot|m100 [grbl|pelco|relay] --scene SCENE           (app/spin.py)
    antspin plan SCENE [--worlds N] [--out DIR]                        (app/plan.py)
    antspin methods

Exit status: 0 when the capture was read (even if some tags could not be located),
2 with a one-line error when it could not be read or the arguments are wrong.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from antspin import __version__
from antspin.capture.errors import CaptureError
from antspin.methods import DEFAULT_METHOD, METHODS

if TYPE_CHECKING:
    from antspin.estimate import Estimates

# The engine is imported by the commands that need it: `--help` and `methods` load neither
# numpy nor pandas.


def _cm(x: float | None) -> str:
    return "" if x is None or not math.isfinite(x) else f"{100 * x:.1f}"


def _deg(rad: float | None) -> str:
    return "" if rad is None or not math.isfinite(rad) else f"{math.degrees(rad) % 360:.1f}"


def format_table(est: Estimates) -> str:
    """A readable table: one row per target tag, positions and errors in centimetres; a
    bearing and a distance column per spin (``A1 bearing deg``, ``A1 dist cm``, then the
    next spin's), so every cell holds one value and the columns line up however many spins
    there are. Each column is as wide as its widest cell."""
    from app.viewer.model import summary_line, warning_lines

    spins = list(dict.fromkeys(sid for t in est.tags for sid in t.spins))
    header = ["EPC", "plane", "x cm", "y cm", "z cm", *(f"{sid} bearing deg" for sid in spins),
              *(f"{sid} dist cm" for sid in spins), "err cm", "flags"]
    rows = []
    for t in est.tags:
        pos = t.position_m if t.position_m is not None else [None] * 3
        per = [t.spins.get(sid) for sid in spins]
        rows.append([t.epc, t.plane or "-", *(_cm(v) for v in pos),
                     *(_deg(s.bearing_rad) if s is not None else "" for s in per),
                     *(_cm(s.distance_m) if s is not None else "" for s in per),
                     _cm(t.error_m), ",".join(t.flags)])
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    numeric = set(range(2, len(header) - 1))  # x, y, z, bearings, distances, error: right-aligned

    def line(cells):
        return "  ".join(c.rjust(w) if i in numeric else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    out = [line(header), line(["-" * w for w in widths])] + [line(r) for r in rows]
    out += ["", summary_line(est, sep="; ", max_error=True)]
    out += [f"  warning: {w}" for w in warning_lines(est)]
    failed = [t for t in est.tags if not t.located]
    for t in failed:
        out.append(f"  {t.epc}: " + "; ".join(t.reasons[f] for f in t.flags))
    for t in est.implausible_tags:  # located, but where no tag can be: say why
        why = "; ".join(f"{f}: {t.reasons[f]}" for f in t.implausible_flags)
        out.append(f"  {t.epc} implausible: {why}")
    return "\n".join(out)


def cmd_locate(args: argparse.Namespace) -> int:
    from antspin.capture import read_capture
    from antspin.methods import get_method

    capture = read_capture(args.capture)
    for w in capture.warnings:
        print(f"warning: {w}", file=sys.stderr)
    est = get_method(args.method).locate(capture)
    if args.json == "-":
        sys.stdout.write(est.json_text())
    else:
        print(f"{capture.path}: {len(capture.reads)} reads, {len(capture.scene.spins)} spin(s), "
              f"method {est.method}\n")
        print(format_table(est))
        if args.json:
            est.write_json(args.json)
            print(f"\nestimates written to {args.json}")
    if args.csv:
        est.write_csv(args.csv)
        print(f"estimates written to {args.csv}", file=sys.stderr if args.json == "-" else sys.stdout)
    return 0


ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "assets" / "scenes"


def scene_path(name: str | Path) -> Path:
    """A scene file by path, or by name from assets/scenes (``paper-2d``)."""
    p = Path(name)
    if p.exists():
        return p
    named = SCENES / f"{name}.json"
    if named.exists():
        return named
    known = ", ".join(sorted(f.stem for f in SCENES.glob("*.json")))
    raise ValueError(f"no scene {str(name)!r} (a path, or one of: {known})")


def _progress_bar(label: str):
    """A one-line progress bar on stderr (only when stderr is a terminal)."""
    tty = sys.stderr.isatty()

    def show(fraction: float) -> None:
        if tty:
            n = int(30 * fraction)
            sys.stderr.write(f"\r{label} [{'#' * n}{'.' * (30 - n)}] {100 * fraction:5.1f}%")
            sys.stderr.flush()
            if fraction >= 1.0:
                sys.stderr.write("\n")

    return show


def _overrides(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"--set takes NAME=VALUE, not {pair!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def cmd_simulate(args: argparse.Namespace) -> int:
    from antspin.capture import read_capture
    from antspin.sim import SimParams, load_scene, simulate_to

    scene, params = load_scene(scene_path(args.scene))
    if args.set:
        fields = set(SimParams.__dataclass_fields__)
        extra = _overrides(args.set)
        unknown = sorted(set(extra) - fields)
        if unknown:
            raise ValueError(f"unknown simulation parameter(s) {unknown}; see docs/simulator.md")
        params = SimParams.from_dict({**params.to_dict(), **extra})
    out = simulate_to(args.out, scene, params, seed=args.seed,
                      progress=_progress_bar(f"simulating {Path(args.scene).stem}"))
    capture = read_capture(out)
    print(f"{out}: {len(capture.reads)} reads of {len(capture.scene.tags)} tags in "
          f"{len(capture.scene.spins)} spin(s), seed {args.seed}")
    print(f"locate with: antspin locate {out}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from datetime import datetime

    from antspin.capture import write_capture
    from antspin.importers import hop_table, read_itemtest, read_sllurp_csv
    from antspin.sim import load_scene

    scene, _ = load_scene(scene_path(args.scene))
    start = None
    if args.start:
        try:
            start = datetime.fromisoformat(args.start).timestamp()
        except ValueError:
            raise ValueError(f"--start {args.start!r} is not an ISO 8601 time") from None
    if args.format == "itemtest":
        capture = read_itemtest(args.file, scene, start)
    else:
        table = hop_table(args.hop_table) if args.hop_table else None
        capture = read_sllurp_csv(args.file, scene, start, table)
    for w in capture.warnings:
        print(f"warning: {w}", file=sys.stderr)
    source = {**capture.scene.source, "reader": f"imported from {args.format} ({args.file.name})",
              "simulated": False}
    capture.scene = dataclasses.replace(capture.scene, source=source)
    write_capture(args.out, capture)
    print(f"{args.out}: {len(capture.reads)} reads of {len(set(capture.reads.epcs))} tags imported; "
          f"locate with: antspin locate {args.out}")
    return 0


def cmd_methods(args: argparse.Namespace) -> int:
    for name in METHODS:
        print(f"{name:18s} {METHODS.summary(name)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="antspin", description="Locate UHF RFID tags with one "
                                "spinning reader antenna.")
    p.add_argument("--version", action="version", version=f"antspin {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    loc = sub.add_parser("locate", help="locate the tags of a capture")
    loc.add_argument("capture", type=Path, help="capture folder (capture.json + reads.csv)")
    loc.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS),
                     help=f"localization method (default: {DEFAULT_METHOD})")
    loc.add_argument("--json", metavar="FILE|-", help="write estimates JSON (- for stdout)")
    loc.add_argument("--csv", metavar="FILE", help="write estimates CSV")
    loc.set_defaults(func=cmd_locate)

    sim = sub.add_parser("simulate", help="simulate a spin of a scene into a capture")
    sim.add_argument("scene", help="scene file, or a name from assets/scenes (e.g. paper-2d)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--out", type=Path, required=True, help="capture folder to write")
    sim.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="override a simulation parameter (repeatable)")
    sim.set_defaults(func=cmd_simulate)

    ben = sub.add_parser("bench", help="benchmarks: throughput and accuracy (reports/)")
    from . import bench

    bench.add_arguments(ben)
    ben.set_defaults(func=lambda a: bench.run(a.what, a.repeat, a.seeds, a.sweep_seeds, a.out) or 0)

    from .viewer.cli import register as register_viewers

    register_viewers(sub)

    from .spin import register as register_spin

    register_spin(sub)

    imp = sub.add_parser("import", help="a capture from an ItemTest export or a sllurp CSV log",
                         description="Turn reads exported by other tools into a capture of a scene.")
    imp.add_argument("format", choices=["itemtest", "sllurp"], help="what wrote the file")
    imp.add_argument("file", type=Path, help="the export")
    imp.add_argument("--scene", required=True, help="scene file or name: antennas, spins, tags")
    imp.add_argument("--out", required=True, type=Path, help="capture folder to write")
    imp.add_argument("--start", metavar="ISO", help="when the first spin started (default: the first read)")
    imp.add_argument("--hop-table", metavar="FIRST:STEP:COUNT",
                     help="sllurp: the reader's hop table in MHz, for channel_index (e.g. 902.75:0.5:50)")
    imp.set_defaults(func=cmd_import)

    from .plan import register as register_plan

    register_plan(sub)

    met = sub.add_parser("methods", help="list the localization methods")
    met.set_defaults(func=cmd_methods)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # `antspin locate ... | head`: the reader left; so do we, quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except CaptureError as e:
        print(f"antspin: error: {e}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as e:
        print(f"antspin: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
