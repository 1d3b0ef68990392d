"""Benchmarks: ``make bench`` (``antspin bench [throughput|viewer|accuracy|stress|plan|all]``).

- ``throughput`` (`speed`): write, load and locate a 1,000-tag x 500-read capture (reads/s
  per method) and simulate 1,000 tags in one spin, ``reports/bench-throughput.md``;
- ``viewer`` (`viewers`): Rerun logging time of that capture and the live read-to-log
  latency, ``reports/bench-viewer.md``;
- ``accuracy`` (`accuracy`): every method on every scene over many seeds, the §6.4 sweeps,
  the ablation and the randomised worlds, ``reports/accuracy.md`` + plots and
  ``reports/stress.md``;
- ``stress`` (`stress`): the randomised worlds alone, ``reports/stress.md``;
- ``plan`` (`planning`): the deployment planner's forecast against the error measured in
  other worlds, ``reports/plan.md``.

`captures` builds the synthetic captures that are timed. Every time is also given as a
ratio ("x floor") against a floor measured in the same run on the same data (e.g.
``pandas.read_csv`` of the same reads.csv), so a slower machine moves the seconds but
hardly the ratios. The tests time nothing; this is where speed is measured. The README
quotes throughput and viewer with the machine they were measured on.

This package imports the engine and the viewers; neither imports it. Its modules are
imported when their bench runs, so ``antspin --help`` loads none of them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "assets" / "scenes"
REPORTS = ROOT / "reports"

WHAT = ("throughput", "viewer", "accuracy", "stress", "plan", "all")


def run(what: str = "all", repeat: int = 3, seeds: int = 10, sweep_seeds: int = 5,
        out: Path = REPORTS) -> None:
    out.mkdir(parents=True, exist_ok=True)
    if what in ("throughput", "all"):
        from .speed import bench_throughput

        text = bench_throughput(repeat)
        print(text)
        (out / "bench-throughput.md").write_text(text + "\n", encoding="utf-8")
        print(f"\nwritten to {out / 'bench-throughput.md'}\n")
    if what in ("viewer", "all"):
        from .viewers import bench_live, bench_rerun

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
    if what in ("plan", "all"):
        from .planning import bench_plan

        text = bench_plan(seeds)
        print(text)
        (out / "plan.md").write_text(text + "\n", encoding="utf-8")
        print(f"\nwritten to {out / 'plan.md'}\n")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", nargs="?", default="all", choices=list(WHAT))
    p.add_argument("--repeat", type=int, default=3, help="throughput: best of N (default 3)")
    p.add_argument("--seeds", type=int, default=10,
                   help="accuracy, stress: seeds (worlds) per scene (default 10)")
    p.add_argument("--sweep-seeds", type=int, default=5, help="accuracy: seeds per sweep point")
    p.add_argument("--out", type=Path, default=REPORTS, help="report folder (default reports/)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    a = p.parse_args(argv)
    run(a.what, a.repeat, a.seeds, a.sweep_seeds, a.out)
    return 0
