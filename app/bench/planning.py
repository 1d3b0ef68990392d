"""The planner against what it forecasts: ``antspin bench plan`` (``reports/plan.md``).

For each bundled scene with references, `antspin.planner.evaluate` forecasts `fused`'s mean
error from ``worlds`` randomised worlds (seeds 100...), as `antspin plan` does by default; the
same layout is then simulated and located in ``seeds`` other worlds (seeds 0..., those of
`antspin bench stress`) and the forecast set beside the mean measured there.

Then the search (`antspin.planner.plan`): for the layouts it verifies, the change from the
current layout its quick forecast predicted against the change measured in other worlds;
and how long a quick forecast takes, and a drag in the studio until its map is redrawn, on
a 100-tag shelf.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from antspin.capture import scene_to_json
from antspin.planner import evaluate, plan, quick, same_antennas
from antspin.scene import Tag
from antspin.sim import load_scene

from . import SCENES

#: The forecast's worlds start here, away from the measured ones (0...).
FORECAST_SEED = 100


def _scenes_with_references():
    """(name, scene, params) of every bundled scene with references: the planner needs them."""
    for path in sorted(SCENES.glob("*.json")):
        scene, params = load_scene(path)
        if scene.references:
            yield path.stem, scene, params


def bench_plan(seeds: int = 10, worlds: int = 2) -> str:
    rows = ["## The planner's forecast against the error measured (`antspin bench plan`)", "",
            f"*Forecast*: `fused`'s mean error over {worlds} randomised worlds (seeds {FORECAST_SEED}...), "
            "± its standard error, as `antspin plan` gives it; *measured*: the same layout in "
            f"{seeds} other worlds (seeds 0..{seeds - 1}, `antspin bench stress`'s), ± its standard error. "
            "*Off*: forecast / measured - 1 (the issue asks for ±30 %).", "",
            "| scene | targets | forecast cm | measured cm | off | within 2 standard errors | seconds |",
            "|---|---:|---:|---:|---:|---|---:|"]
    for name, scene, params in _scenes_with_references():
        t0 = time.perf_counter()
        forecast = evaluate(scene, params, worlds=worlds, seed=FORECAST_SEED)
        seconds = time.perf_counter() - t0
        measured = evaluate(scene, params, worlds=seeds, seed=0)
        off = forecast.mean_m / measured.mean_m - 1
        both = math.hypot(forecast.spread_m, measured.spread_m)
        ok = "yes" if abs(forecast.mean_m - measured.mean_m) <= 2 * both else "no"
        cells = [name, str(len(scene.targets)),
                 f"{100 * forecast.mean_m:.1f} ± {100 * forecast.spread_m:.1f}",
                 f"{100 * measured.mean_m:.1f} ± {100 * measured.spread_m:.1f}", f"{100 * off:+.0f} %", ok,
                 f"{seconds:.1f}"]
        rows.append("| " + " | ".join(cells) + " |")
    rows += ["", "*Seconds*: the forecast alone (`antspin plan --no-alternatives`'s work), on this machine."]
    rows += ["", *search_rows(seeds=min(seeds, 6), worlds=worlds), "", *speed_rows()]
    return "\n".join(rows)


def search_rows(seeds: int = 6, worlds: int = 2) -> list[str]:
    """The layouts `plan` verifies: the change its quick forecast predicted (`quick`), the change
    its Monte Carlo verification gave, and the change measured in ``seeds`` other worlds (the
    current layout measured in the same ones)."""
    rows = ["## The search: quick forecasts against the measured change", "",
            f"`antspin plan` (its defaults: {worlds} worlds, seeds {FORECAST_SEED}...) searches reference "
            "placements and the antennas' height, distance and sweep by the quick forecast, then verifies "
            f"the best 3 by Monte Carlo. Each verified layout was then measured in {seeds} other worlds "
            f"(seeds 0..{seeds - 1}), the current layout in the same ones. *Change*: against the current "
            "layout; *agrees*: the measured change has the quick forecast's sign.", "",
            "| scene | layout | quick change | verified change | measured change | agrees | plan seconds |",
            "|---|---|---:|---:|---:|---|---:|"]
    agree, total = 0, 0
    for name, scene, params in _scenes_with_references():
        t0 = time.perf_counter()
        p = plan(scene, params, worlds=worlds, seed=FORECAST_SEED)
        seconds = time.perf_counter() - t0
        base = evaluate(scene, params, worlds=seeds, seed=0)
        for lay in p.alternatives:
            got = evaluate(lay.scene, params, worlds=seeds, seed=0,
                           like=base if same_antennas(lay.scene, scene) else None)
            q, v, m = (x / ref - 1 for x, ref in ((lay.quick_m, p.current.mean_m),
                                                   (lay.mean_m, p.current.mean_m), (got.mean_m, base.mean_m)))
            ok = (q < 0) == (m < 0)
            agree, total = agree + ok, total + 1
            rows.append(f"| {name} | {lay.name} | {100 * q:+.0f} % | {100 * v:+.0f} % | "
                        f"{100 * m:+.0f} % | {'yes' if ok else 'no'} | {seconds:.1f} |")
    rows += ["", f"The quick forecast had the measured change's sign for {agree} of {total} verified "
             "layouts."]
    return rows


def hundred_tag_shelf():
    """paper-2d's front shelf with a 10 x 10 grid of targets over its face, its two references."""
    scene, params = load_scene(SCENES / "paper-2d.json")
    front = scene.plane("front")
    refs = [t for t in scene.references if t.plane == "front"]
    xs, zs = np.linspace(-0.6, 0.6, 10), np.linspace(0.08, 0.82, 10)
    targets = [Tag(f"E2801160600002050000{k:04X}", "target", np.array([x, 0.75, z]), "front")
               for k, (z, x) in enumerate((z, x) for z in zs for x in xs)]
    return dataclasses.replace(scene, tags=refs + targets, planes=[front]), params


def speed_rows(repeats: int = 5) -> list[str]:
    """A quick forecast of the 100-tag shelf with a reference moved, and a reference dragged in
    the studio until the quick map is drawn (median of ``repeats``)."""
    from app.viewer import sinks
    from app.viewer.studio import Studio

    scene, params = hundred_tag_shelf()
    base = evaluate(scene, params, worlds=1, seed=FORECAST_SEED)
    ref = scene.references[0]
    moved = dataclasses.replace(scene, tags=[dataclasses.replace(t, position_m=t.position_m + [0.0, 0.0, 0.2])
                                             if t.epc == ref.epc else t for t in scene.tags])
    quick_s = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        quick(base, moved, params)
        quick_s.append(time.perf_counter() - t0)
    studio = Studio(port=sinks.free_port())
    drag_s = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "hundred.json"
            doc = scene_to_json(scene)
            doc["simulation"] = scene.extra.get("simulation", {})
            path.write_text(json.dumps(doc), encoding="utf-8")
            studio.load_scene(path, locate=False)
        studio.forecast(alternatives=False, wait=True)
        for k in range(repeats):
            before = studio._drawn_version
            t0 = time.perf_counter()
            studio.move_reference(ref.epc, ref.position_m + [0.0, 0.0, 0.05 * (k + 1)])
            while studio._drawn_version == before or not studio.quick_shown:
                time.sleep(0.002)
            drag_s.append(time.perf_counter() - t0)
            studio.forecast(alternatives=False, wait=True)  # the Monte Carlo settles before the next drag
    finally:
        studio.stop()
    return ["## Speed of the quick forecast (a 100-tag shelf)", "",
            "paper-2d's front shelf with 100 targets on a 10 x 10 grid; median of "
            f"{repeats} (the issue asks for under a second, drag to map).", "",
            "| step | seconds |", "|---|---:|",
            f"| `quick`: the layout model and its forecast, a reference moved | {np.median(quick_s):.3f} |",
            f"| the studio: a reference moved until the quick map is drawn | {np.median(drag_s):.3f} |"]


__all__ = ["FORECAST_SEED", "bench_plan", "hundred_tag_shelf", "search_rows", "speed_rows"]
