"""A seeded regression test per bundled scene: the simulator bench's accuracy may not get
worse than `reports/accuracy.md` says it is.

For every scene of ``assets/scenes`` and its default methods (`paper` and ours,
`fused`, where the scene has references; `wang` and `fused` on wang-room: the README's
"Accuracy" table), the scene is simulated in its own (nominal) world with fixed seeds and
located by the function ``antspin bench accuracy`` uses (``app.bench.accuracy.run``), one
seed at a time. Against that method's rows of the report's nominal tables it asserts:

- **located** >= the report's located share of the test's targets, less 1;
- **mean position, distance and bearing error** ("Position error (cm)", "Distance error
  (cm)", "Bearing error (deg)") <= the report's mean + band, each over every value of
  every seed as the report computes it, where band = max(2 SE, 5 % of the report's mean
  + 0.5 cm, or + 0.05 deg for bearings). SE is the standard error of the mean over the
  test's seeds: the sample sd of the per-seed means over sqrt(number of seeds). A band
  narrower than 2 SE would fail a change that only redraws the random numbers.

The report averages seeds 0-9. To stay fast (15-20 s of one core of the 2-core machine
the reports were made on; 30 s with it loaded by other work), the two slow scenes run
seeds 0-4; the others run 0-9 and reproduce the report's rows exactly. With the
committed code (test's mean / report's mean + band):

| scene | method | seeds | position cm | distance cm | bearing deg |
|---|---|---|---:|---:|---:|
| courier-room | `paper` | 0-4 | 72.0 / 71.6 + 12.9 | 49.3 / 48.3 + 9.3 | 3.49 / 3.38 + 0.22 |
| courier-room | `fused` | 0-4 | 28.9 / 28.3 + 3.6 | 12.4 / 12.2 + 2.0 | 2.99 / 3.01 + 0.20 |
| dense-shelf | `paper` | 0-9 | 69.4 / 69.4 + 26.3 | 59.1 / 59.1 + 24.3 | 4.09 / 4.09 + 0.43 |
| dense-shelf | `fused` | 0-9 | 19.0 / 19.0 + 4.3 | 14.8 / 14.8 + 3.5 | 0.34 / 0.34 + 0.07 |
| paper-2d | `paper` | 0-4 | 20.6 / 22.9 + 5.0 | 15.3 / 17.2 + 3.6 | 1.38 / 1.35 + 0.17 |
| paper-2d | `fused` | 0-4 | 5.7 / 5.7 + 0.8 | 4.0 / 4.1 + 0.7 | 0.20 / 0.19 + 0.06 |
| paper-3d | `paper` | 0-9 | 48.9 / 48.9 + 6.2 | 29.6 / 29.6 + 3.5 | 1.18 / 1.18 + 0.16 |
| paper-3d | `fused` | 0-9 | 7.1 / 7.1 + 0.9 | 4.6 / 4.6 + 0.7 | 0.15 / 0.15 + 0.06 |
| wang-room | `wang` | 0-9 | 71.5 / 71.5 + 19.8 | 28.2 / 28.2 + 4.5 | 9.50 / 9.50 + 3.07 |
| wang-room | `fused` | 0-9 | 27.4 / 27.4 + 2.6 | 21.8 / 21.8 + 1.6 | 2.08 / 2.08 + 0.56 |

What it caught when `multichannel` was ours (checked by patching the methods in a
throw-away pytest plugin): +5 cm on every spin's distance failed courier-room and
paper-2d; 5 cm added to every located position along x failed paper-2d and paper-3d,
along z paper-3d. `fused`'s bands are as narrow (0.8-0.9 cm on paper-2d and paper-3d). The `paper` rows, whose
seed-to-seed spread is 5-26 cm, and wang-room (3 tags a seed) catch only regressions
several times larger.

When a change is meant to move these figures, ``make bench`` rewrites the report and so
the figures this test holds the code to.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from antspin.sim import load_scene
from app.bench.accuracy import SCENES, run

REPORT = Path(__file__).resolve().parents[1] / "reports" / "accuracy.md"

#: methods per scene (the README's accuracy table); seeds per scene (the report's are 0-9)
METHODS = {"wang-room": ("wang", "fused")}
DEFAULT_METHODS = ("paper", "fused")
SEEDS = {"courier-room": 5, "paper-2d": 5}
DEFAULT_SEEDS = 10

#: report table -> (attribute of `Errors`, scale to the table's unit, unit, band floor:
#: a fraction of the report value and an absolute part)
METRICS = {
    "Position error (cm)": ("position_m", 100.0, "cm", 0.05, 0.5),
    "Distance error (cm)": ("distance_m", 100.0, "cm", 0.05, 0.5),
    "Bearing error (deg)": ("bearing_deg", 1.0, "deg", 0.05, 0.05),
}


def scene_names() -> list[str]:
    return sorted(p.stem for p in SCENES.glob("*.json"))


def report_rows(text: str, table: str) -> dict[tuple[str, str], tuple[int, int, float]]:
    """(scene, method) -> (located, total, mean) of one table of the report."""
    section = text.split(f"## {table}", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for m in re.finditer(r"^\| ([\w-]+) \| `([\w-]+)` \| (\d+)/(\d+) \| ([\d.]+|–) \|", section, re.M):
        rows[(m[1], m[2])] = (int(m[3]), int(m[4]), math.nan if m[5] == "–" else float(m[5]))
    return rows


def regressions(scene_name: str, report: str) -> list[str]:
    """What got worse than the report on ``scene_name``: one line per failed check."""
    scene, params = load_scene(SCENES / f"{scene_name}.json")
    methods = list(METHODS.get(scene_name, DEFAULT_METHODS))
    seeds = range(SEEDS.get(scene_name, DEFAULT_SEEDS))
    per_seed = [run(scene, params, methods, range(s, s + 1)) for s in seeds]  # one Errors per seed
    failures = []
    for m in methods:
        errors = [e[m] for e in per_seed]
        located, total, _ = report_rows(report, "Position error (cm)")[(scene_name, m)]
        got_located, got_total = sum(e.total - e.failed for e in errors), sum(e.total for e in errors)
        floor = math.floor(got_total * located / total) - 1
        if got_located < floor:
            failures.append(f"{m}: {got_located}/{got_total} located, the report's share gives {floor}")
        for table, (attr, scale, unit, frac, absolute) in METRICS.items():
            want = report_rows(report, table)[(scene_name, m)][2]
            every = [scale * x for e in errors for x in getattr(e, attr)]
            means = np.array([scale * np.mean(getattr(e, attr)) if getattr(e, attr) else math.nan
                              for e in errors])
            if not every or not np.all(np.isfinite(means)):
                failures.append(f"{m}: {table}: a seed has no value")
                continue
            got = float(np.mean(every))  # as the report: over every value of every seed
            two_se = 2 * float(means.std(ddof=1)) / math.sqrt(means.size)
            band = max(two_se, frac * want + absolute)
            if got > want + band:
                failures.append(f"{m}: {table}: mean {got:.2f} {unit} over seeds 0-{len(seeds) - 1} > "
                                f"report {want:.2f} + band {band:.2f}")
    return failures


def test_the_report_has_a_row_for_every_scene_and_default_method():
    report = REPORT.read_text(encoding="utf-8")
    for table in METRICS:
        rows = report_rows(report, table)
        for scene in scene_names():
            for method in METHODS.get(scene, DEFAULT_METHODS):
                assert math.isfinite(rows.get((scene, method), (0, 0, math.nan))[2]), (table, scene, method)


@pytest.mark.parametrize("scene_name", scene_names())
def test_accuracy_no_worse_than_the_report(scene_name):
    failures = regressions(scene_name, REPORT.read_text(encoding="utf-8"))
    assert not failures, (f"{scene_name} is less accurate than reports/accuracy.md says (if the "
                          "change is meant, `make bench` rewrites the report): " + "; ".join(failures))
