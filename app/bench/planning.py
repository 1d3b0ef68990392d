"""The planner against what it forecasts: ``antspin bench plan`` (``reports/plan.md``).

For each bundled scene with references, `antspin.planner.evaluate` forecasts `fused`'s mean
error from ``worlds`` randomised worlds (seeds 100...), as `antspin plan` does by default; the
same layout is then simulated and located in ``seeds`` other worlds (seeds 0..., those of
`antspin bench stress`) and the forecast set beside the mean measured there.
"""

from __future__ import annotations

import math
import time

from antspin.planner import evaluate
from antspin.sim import load_scene

from . import SCENES

#: The forecast's worlds start here, away from the measured ones (0...).
FORECAST_SEED = 100


def bench_plan(seeds: int = 10, worlds: int = 2) -> str:
    rows = ["## The planner's forecast against the error measured (`antspin bench plan`)", "",
            f"*Forecast*: `fused`'s mean error over {worlds} randomised worlds (seeds {FORECAST_SEED}...), "
            "± its standard error, as `antspin plan` gives it; *measured*: the same layout in "
            f"{seeds} other worlds (seeds 0..{seeds - 1}, `antspin bench stress`'s), ± its standard error. "
            "*Off*: forecast / measured - 1 (the issue asks for ±30 %).", "",
            "| scene | targets | forecast cm | measured cm | off | within 2 standard errors | seconds |",
            "|---|---:|---:|---:|---:|---|---:|"]
    for path in sorted(SCENES.glob("*.json")):
        scene, params = load_scene(path)
        if not scene.references:
            continue
        t0 = time.perf_counter()
        forecast = evaluate(scene, params, worlds=worlds, seed=FORECAST_SEED)
        seconds = time.perf_counter() - t0
        measured = evaluate(scene, params, worlds=seeds, seed=0)
        off = forecast.mean_m / measured.mean_m - 1
        both = math.hypot(forecast.spread_m, measured.spread_m)
        ok = "yes" if abs(forecast.mean_m - measured.mean_m) <= 2 * both else "no"
        cells = [path.stem, str(len(scene.targets)),
                 f"{100 * forecast.mean_m:.1f} ± {100 * forecast.spread_m:.1f}",
                 f"{100 * measured.mean_m:.1f} ± {100 * measured.spread_m:.1f}", f"{100 * off:+.0f} %", ok,
                 f"{seconds:.1f}"]
        rows.append("| " + " | ".join(cells) + " |")
    rows += ["", "*Seconds*: the forecast alone (`antspin plan --no-alternatives`'s work), on this machine."]
    return "\n".join(rows)


__all__ = ["FORECAST_SEED", "bench_plan"]
