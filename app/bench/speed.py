"""Benchmarks: ``make bench`` (``antspin bench [throughput|viewer|accuracy|all]``).

Throughput: write, load and locate a 1,000-tag x 500-read capture (reads/s per method) and
simulate 1,000 tags in one spin, kept in ``reports/bench-throughput.md``. Viewer: Rerun
logging time of that capture and the live read-to-log latency, ``reports/bench-viewer.md``.
Every time is also given as a ratio ("x floor") against a floor measured in the same run on
the same data (e.g. ``pandas.read_csv`` of the same reads.csv), so a slower machine moves
the seconds but hardly the ratios. The tests time nothing; this is where speed is measured.
Accuracy: `app.accuracy`, kept in ``reports/accuracy.md``.
The README quotes throughput and viewer with the machine they were measured on.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from antspin.capture import Capture, read_capture, write_capture
from antspin.methods import METHODS, get_method
from antspin.reads import Reads
from antspin.scene import Antenna, Plane, Scene, Spin, Tag

REPORTS = Path(__file__).resolve().parent.parent / "reports"


def throughput_capture(n_tags: int = 1000, reads_per_tag: int = 500, seed: int = 0) -> Capture:
    """A large capture for timing only: tags on two shelf faces, each read ``reads_per_tag``
    times across its lobe (cos^q pattern, 1 dB noise, 0.5 dB steps, 50 hopping channels).
    Its accuracy means nothing; the physics lives in ``antspin.sim``."""
    rng = np.random.default_rng(seed)
    planes = [Plane("front", np.array([0, 0.75, 0]), np.array([0, -1.0, 0])),
              Plane("back", np.array([0, -0.75, 0]), np.array([0, 1.0, 0]))]
    tags = []
    for k, (plane, y) in enumerate((("front", 0.75), ("back", -0.75))):
        tags += [Tag(f"AA{2 * k:022X}", "reference", np.array([-0.7, y, 1.0]), plane),
                 Tag(f"AA{2 * k + 1:022X}", "reference", np.array([0.7, y, 0.1]), plane)]
    for i in range(n_tags):
        plane, y = planes[i % 2].id, (0.75 if i % 2 == 0 else -0.75)
        tags.append(Tag(f"E2{i:022X}", "target",
                        np.array([rng.uniform(-0.7, 0.7), y, rng.uniform(0.1, 0.9)]), plane))
    antenna = Antenna("A", np.array([0.0, 0.0, 1.3]))
    spin = Spin("A1", "A", 0.0, 120.0, 0.0, 2 * math.pi)
    scene = Scene([antenna], [spin], tags, planes)

    q = math.log(0.5) / math.log(math.cos(math.radians(35)))
    pos = np.array([t.position_m for t in tags]) - antenna.position_m
    az = np.arctan2(pos[:, 1], pos[:, 0])
    d = np.linalg.norm(pos, axis=1)
    off = rng.uniform(-math.radians(60), math.radians(60), (len(tags), reads_per_tag))
    t = ((az[:, None] + off) % (2 * math.pi)) / spin.rate_rad_s
    rssi = (-25 - 40 * np.log10(d)[:, None] + 20 * q * np.log10(np.cos(off))
            + rng.normal(0, 1.0, off.shape))
    chan = 902.75 + 0.5 * rng.integers(0, 50, off.shape)
    phase = (4 * math.pi * chan * 1e6 * d[:, None] / 299_792_458.0) % (2 * math.pi)
    order = np.argsort(t.ravel(), kind="stable")
    epc = np.repeat(np.arange(len(tags), dtype=np.int32), reads_per_tag)
    reads = Reads(t.ravel()[order], np.zeros(order.size, dtype=np.int32), epc[order],
                  (np.round(rssi * 2) / 2).ravel()[order], phase.ravel()[order],
                  np.full(order.size, np.nan), chan.ravel()[order], ("A",),
                  tuple(tg.epc for tg in tags))
    return Capture(scene, reads)


def one_spin_scene(n_tags: int = 1000, seed: int = 0) -> Scene:
    """``n_tags`` targets scattered 0.5-4 m around one antenna that turns once in 120 s: the
    simulator's throughput scene (its reads come from ``antspin.sim.simulate``)."""
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(0.5, 4.0, n_tags), rng.uniform(0, 2 * np.pi, n_tags)
    z = rng.uniform(0.1, 2.0, n_tags)
    tags = [Tag(epc=f"E2{k:022X}", role="target",
                position_m=np.array([r[k] * np.cos(a[k]), r[k] * np.sin(a[k]), z[k]]))
            for k in range(n_tags)]
    return Scene(antennas=[Antenna("A", np.array([0.0, 0.0, 1.3]))],
                 spins=[Spin("A1", "A", 1.0, 121.0, 0.0, 2 * np.pi, 1)], tags=tags)


def csv_floor(folder: Path, repeat: int = 3) -> float:
    """The floor for loading, locating and logging a capture: seconds (best of ``repeat``)
    for plain ``pandas.read_csv`` of its reads.csv, i.e. parsing every read once, nothing else."""
    return _best_of(lambda: pd.read_csv(folder / "reads.csv"), repeat)


def _best_of(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_with_floor(fn, floor_fn, repeat: int) -> tuple[float, float]:
    """Best of ``repeat`` for ``fn`` and for its floor, run in turn so both see the same load."""
    best = fl = math.inf
    for _ in range(repeat):
        fl = min(fl, _best_of(floor_fn, 1))
        best = min(best, _best_of(fn, 1))
    return best, fl


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python " \
           f"{platform.python_version()}, numpy {np.__version__}"


def bench_throughput(repeat: int = 3) -> str:
    cap = throughput_capture()
    n = len(cap.reads)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "cap"
        dt = _best_of(lambda: write_capture(folder, cap), 1)
        table = pd.read_csv(folder / "reads.csv")
        floor = _best_of(lambda: table.to_csv(Path(tmp) / "floor.csv", index=False), 1)
        rows.append(("write capture", dt, n, floor))
        read_csv = partial(pd.read_csv, folder / "reads.csv")
        dt, floor = _best_with_floor(lambda: read_capture(folder), read_csv, repeat)
        rows.append(("load capture", dt, n, floor))
        loaded = read_capture(folder)
        for name in METHODS:
            method = get_method(name)
            dt, floor = _best_with_floor(lambda m=method: m.locate(loaded), read_csv, repeat)
            rows.append((f"locate `{name}`", dt, n, floor))
    big = throughput_capture(n_tags=2000)
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_capture(Path(tmp) / "big", big)
        dt, floor = _best_with_floor(lambda: read_capture(folder), partial(pd.read_csv, folder / "reads.csv"),
                                     repeat)
        rows.append((f"load capture, {len(big.reads):,} reads", dt, len(big.reads), floor))
    lines = [f"### Throughput: {len(cap.scene.targets)} tags x 500 reads = {n:,} reads",
             "", f"Machine: {machine()}. Best of {repeat} (writes: best of 1).", "",
             "| step | seconds | reads/s | floor s | x floor |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {step} | {dt:.3f} | {k / dt:,.0f} | {fl:.3f} | {dt / fl:.1f} |" for step, dt, k, fl in rows]
    lines += ["", "Floors, timed in turn with each step on the same reads:", "",
              "- write: pandas `DataFrame.to_csv` of the same table (reads.csv as `pandas.read_csv` "
              "gives it back);",
              "- load and locate: plain `pandas.read_csv` of the same reads.csv (every read parsed once, "
              "nothing checked)."]
    return "\n".join(lines) + "\n\n" + bench_simulate(repeat)


def bench_simulate(repeat: int = 3) -> str:
    """Markdown: `antspin.sim.simulate` of `one_spin_scene`, against a toy model's floor."""
    from antspin.sim import SimParams, simulate

    scene = one_spin_scene()
    n_tags = len(scene.tags)
    cap = simulate(scene, SimParams(), seed=1)
    n = len(cap.reads)
    per_tag = max(1, round(n / n_tags))
    # throughput_capture adds 4 references to its n_tags targets
    dt, floor = _best_with_floor(lambda: simulate(scene, SimParams(), seed=1),
                                 lambda: throughput_capture(n_tags=n_tags - 4, reads_per_tag=per_tag), repeat)
    return "\n".join([
        f"### Simulation: {n_tags:,} tags, one 120 s spin (`antspin.sim.simulate`, default SimParams)",
        "", f"Best of {repeat}; {n:,} reads of {np.unique(cap.reads.epc).size:,} tags.", "",
        "| step | seconds | reads/s | floor s | x floor |", "|---|---:|---:|---:|---:|",
        f"| simulate | {dt:.3f} | {n / dt:,.0f} | {floor:.3f} | {dt / floor:.1f} |", "",
        f"Floor: the vectorised numpy toy model of `throughput_capture` (path loss, cos^q lobe, noise, "
        f"0.5 dB steps, hopping phase, time sort) drawing {n_tags:,} tags x {per_tag} reads, as many "
        "as the simulation gives "
        "(the simulator also runs every tag's link on its MAC grid, multipath and the Gen2 inventory, "
        "so the ratio is large by design: watch it change, not its size).",
    ])


def run(what: str = "all", repeat: int = 3, seeds: int = 10, sweep_seeds: int = 5,
        out: Path = REPORTS) -> None:
    out.mkdir(parents=True, exist_ok=True)
    if what in ("throughput", "all"):
        text = bench_throughput(repeat)
        print(text)
        (out / "bench-throughput.md").write_text(text + "\n", encoding="utf-8")
        print(f"\nwritten to {out / 'bench-throughput.md'}\n")
    if what in ("viewer", "all"):
        from .viewer.live import bench_live
        from .viewer.rerun_view import bench_rerun

        text = bench_rerun() + "\n\n" + bench_live(seconds=70.0, speed=2.0)
        print(text)
        (out / "bench-viewer.md").write_text(text + "\n", encoding="utf-8")
        print(f"\nwritten to {out / 'bench-viewer.md'}\n")
    if what in ("accuracy", "all"):
        from .accuracy import bench_accuracy

        print(bench_accuracy(seeds, sweep_seeds, out))
        print(f"written to {out / 'accuracy.md'} and {out / 'stress.md'}")
    if what == "stress":
        from .stress import bench_stress

        print(bench_stress(seeds, out))
        print(f"written to {out / 'stress.md'}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", nargs="?", default="all",
                   choices=["throughput", "viewer", "accuracy", "stress", "all"])
    p.add_argument("--repeat", type=int, default=3, help="throughput: best of N (default 3)")
    p.add_argument("--seeds", type=int, default=10,
                   help="accuracy, stress: seeds (worlds) per scene (default 10)")
    p.add_argument("--sweep-seeds", type=int, default=5, help="accuracy: seeds per sweep point")
    p.add_argument("--out", type=Path, default=REPORTS, help="report folder (default reports/)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.bench", description=__doc__)
    add_arguments(p)
    a = p.parse_args(argv)
    run(a.what, a.repeat, a.seeds, a.sweep_seeds, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
