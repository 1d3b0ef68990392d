"""Stress benchmark: every method on worlds drawn from the randomised physics family.

    antspin bench stress [--seeds N] [--out reports/]      (also a section of accuracy.md)

For every scene of ``assets/scenes`` and seeds 0..N-1, one world is drawn
(`antspin.sim.family.draw_world`), simulated and located by every method; the same seeds
are also run in the scene's nominal world, so each figure has its nominal twin beside it.
A target *has a read lobe* when, in some spin, at least ``LOBE_MIN_READS`` of its reads
came while the true boresight was within ``LOBE_HALF_WIDTH_DEG`` of it: that is the
denominator of the located share (a tag the reader never saw facing it cannot be asked
of any method). Exceptions are counted, not raised: a crash is a result.
"""

from __future__ import annotations

import dataclasses
import math
import time
import traceback
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from antspin.capture import Capture
from antspin.methods import METHODS, get_method
from antspin.rotation import wrap_pi
from antspin.scene import Scene
from antspin.sim import SimParams, load_scene, simulate
from antspin.sim.bound import rms_bound_m
from antspin.sim.family import draw_world
from antspin.sim.turntable import TrueRotation

from . import REPORTS, SCENES
from .accuracy import Errors, _cm, _deg, stats

#: Methods that range against reference tags: on a scene without any they cannot locate.
NEEDS_REFERENCES = ("paper", "paper-3d-aoa", "paper-3d-sphere", "multichannel")
LOBE_HALF_WIDTH_DEG = 30.0
LOBE_MIN_READS = 5
#: Shen et al. 2019 §6.2: mean bearing error 0.0674 (rad) in their lab.
SHEN_BEARING_DEG = math.degrees(0.0674)


def lobe_read(capture: Capture) -> set[str]:
    """EPCs of the targets read at least LOBE_MIN_READS times with the true boresight
    within LOBE_HALF_WIDTH_DEG of them, in some spin (uses the simulation's truth)."""
    scene, reads = capture.scene, capture.reads
    truth = scene.extra.get("simulation_truth", {}).get("spins", {})
    out: set[str] = set()
    groups = reads.group_by_tag_antenna()
    for spin in scene.spins:
        t = truth.get(spin.id, {})
        rot = TrueRotation(spin, t.get("start_latency_s", 0.0), t.get("speed_error_frac", 0.0))
        antenna = scene.antenna(spin.antenna)
        for target in scene.targets:
            idx = groups.get((target.epc, spin.antenna))
            if idx is None or target.position_m is None or target.epc in out:
                continue
            ts = reads.t_s[idx]
            ts = ts[(ts >= spin.t_start_s) & (ts <= spin.t_end_s)]
            d = target.position_m - antenna.position_m
            off = wrap_pi(rot.azimuth_rad(ts) - math.atan2(d[1], d[0]))
            if np.count_nonzero(np.abs(off) <= math.radians(LOBE_HALF_WIDTH_DEG)) >= LOBE_MIN_READS:
                out.add(target.epc)
    return out


@dataclasses.dataclass
class StressErrors(Errors):
    """`Errors` plus the located share among targets with a read lobe, and crashes."""

    lobe_total: int = 0
    lobe_located: int = 0
    crashes: list[str] = dataclasses.field(default_factory=list)
    per_world_bearing: list[float] = dataclasses.field(default_factory=list)  # mean deg per world
    # per located target: its error, whether it carries a flag, its CRB (RMS m; NaN: unbounded)
    flagged: list[tuple[float, bool]] = dataclasses.field(default_factory=list)
    bound_m: list[tuple[float, float]] = dataclasses.field(default_factory=list)  # (error, bound)
    captures: int = 0
    warned: int = 0  # captures with a warning about the whole capture (not a tag's flag)

    def add_flags_and_bounds(self, est, bounds: dict[str, float]) -> None:
        self.captures += 1
        self.warned += bool(est.warnings)
        for t in est.tags:
            if t.located and t.error_m is not None:
                self.flagged.append((t.error_m, bool(t.flags)))
                self.bound_m.append((t.error_m, bounds.get(t.epc, math.nan)))

    def flag_scores(self) -> dict[str, float]:
        """Of the located targets: the flagged share; of those whose error exceeds 3x the
        median, the share flagged (recall); of the unflagged, the share exceeding it."""
        if not self.flagged:
            return dict(flagged=math.nan, recall=math.nan, missed=math.nan, bad=0)
        e = np.array([x for x, _ in self.flagged])
        f = np.array([y for _, y in self.flagged])
        bad = e > 3 * np.median(e)
        return dict(flagged=float(f.mean()), recall=float(f[bad].mean()) if bad.any() else math.nan,
                    missed=float(bad[~f].mean()) if (~f).any() else math.nan, bad=int(bad.sum()))

    def efficiency(self) -> tuple[float, float, float]:
        """(RMS error, RMS bound, bound / error) over the located targets with a bound."""
        pairs = np.array([(e, b) for e, b in self.bound_m if math.isfinite(b)])
        if pairs.size == 0:
            return math.nan, math.nan, math.nan
        err, bound = math.sqrt(float(np.mean(pairs[:, 0] ** 2))), math.sqrt(float(np.mean(pairs[:, 1] ** 2)))
        return err, bound, bound / err

    def add_lobes(self, est, lobes: set[str]) -> None:
        for t in est.tags:
            if t.epc in lobes:
                self.lobe_total += 1
                self.lobe_located += int(t.located)

    @property
    def lobe_share(self) -> float:
        return self.lobe_located / self.lobe_total if self.lobe_total else math.nan

    def coverage95(self) -> float:
        if not self.mahalanobis2:
            return math.nan
        d2, dof = np.array(self.mahalanobis2), np.array(self.dof)
        return float(np.mean(d2 <= chi2.ppf(0.95, dof)))


def run_world(scene: Scene, params: SimParams, seed: int, methods: list[str],
              out: dict[str, StressErrors]) -> None:
    capture = simulate(scene, params, seed=seed)
    lobes = lobe_read(capture)
    bounds = {}
    for t in capture.scene.targets:
        b = rms_bound_m(capture, params, t) if t.position_m is not None else None
        bounds[t.epc] = math.nan if b is None else b
    for m in methods:
        try:
            est = get_method(m).locate(capture)
        except Exception:  # a crash is a result to report, not a reason to stop
            out[m].crashes.append(f"seed {seed}: {traceback.format_exc(limit=2).strip().splitlines()[-1]}")
            continue
        before = len(out[m].bearing_deg)
        out[m].add(capture, est)
        out[m].add_lobes(est, lobes)
        out[m].add_flags_and_bounds(est, bounds)
        if len(out[m].bearing_deg) > before:
            out[m].per_world_bearing.append(float(np.mean(out[m].bearing_deg[before:])))


def run_stress(seeds: int = 10, scenes: list[str] | None = None, methods: list[str] | None = None,
               nominal_too: bool = True) -> dict[tuple[str, str], dict[str, StressErrors]]:
    """{(scene, method): {"nominal": ..., "randomised": ...}} over seeds 0..seeds-1."""
    methods = methods or list(METHODS)
    names = scenes or sorted(p.stem for p in SCENES.glob("*.json"))
    result: dict[tuple[str, str], dict[str, StressErrors]] = {}
    for name in names:
        scene, nominal = load_scene(SCENES / f"{name}.json")
        per = {w: {m: StressErrors() for m in methods} for w in ("nominal", "randomised")}
        for seed in range(seeds):
            if nominal_too:
                run_world(scene, nominal, seed, methods, per["nominal"])
            run_world(scene, draw_world(nominal, seed, scene).params, seed, methods, per["randomised"])
        for m in methods:
            result[(name, m)] = {w: per[w][m] for w in per}
    return result


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.1f} %"


def stress_markdown(result: dict[tuple[str, str], dict[str, StressErrors]], seeds: int,
                    heading: str = "##") -> str:
    lines = [f"{heading} Randomised physics (`antspin bench stress`, {seeds} worlds per scene)", "",
             "Each seed draws one world from the family of `antspin.sim.family` (measured antenna "
             "patterns with skirt and back lobe, squint, diffuse multipath, slow fading, |Γ| of floor "
             "and walls, tag spread and coupling, 0.5/1 dB RSSI steps, phase noise and π jumps, "
             "turntable latency and speed error, sparse to dense read rates; ranges and sources in "
             "`docs/simulator.md`) and simulates the scene in it; *nominal* is the same scene and "
             "seeds in the scene's own world. *lobe read*: targets read at least "
             f"{LOBE_MIN_READS} times within ±{LOBE_HALF_WIDTH_DEG:g}° of the true boresight in some "
             "spin; *located* counts those located. Positions: located targets; bearing and "
             "distance: per spin.", ""]
    crashes = [(s, m, c) for (s, m), per in result.items() for w in per.values() for c in w.crashes]
    lines += [f"Crashes: {len(crashes)}." + ("" if not crashes else " " + "; ".join(
        f"{s} `{m}` {c}" for s, m, c in crashes[:10])), ""]
    lines += ["| scene | method | located / lobe read | nominal | position mean / median / p90 cm | "
              "nominal | bearing mean / median / p90 deg | nominal | distance mean / median / p90 cm | "
              "nominal | inside 95 % ellipse | nominal |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def triple(x, fmt):
        s = stats(x)
        return " / ".join(fmt(s[k]) for k in ("mean", "median", "p90"))

    def mean(x, fmt):
        return fmt(stats(x)["mean"])

    unreferenced = {name for name in {s for s, _ in result}
                    if not load_scene(SCENES / f"{name}.json")[0].references}
    for (s, m), per in result.items():
        r, n = per["randomised"], per["nominal"]
        located = f"{r.lobe_located}/{r.lobe_total} ({_pct(r.lobe_share)})"
        if s in unreferenced and m in NEEDS_REFERENCES:
            located = f"no references ({r.lobe_located}/{r.lobe_total})"
        lines.append(
            f"| {s} | `{m}` | {located} | {_pct(n.lobe_share)} | "
            f"{triple(r.position_m, _cm)} | {mean(n.position_m, _cm)} | "
            f"{triple(r.bearing_deg, _deg)} | {mean(n.bearing_deg, _deg)} | "
            f"{triple(r.distance_m, _cm)} | {mean(n.distance_m, _cm)} | "
            f"{_pct(r.coverage95())} | {_pct(n.coverage95())} |")
    lines += ["", f"{heading}# Flags and the bound", "",
              "*Flags*: of the located targets, the share carrying any flag; *recall*: of those whose "
              "error exceeds 3× the scene's median, the share flagged (aim ≥ 80 %); *missed*: of the "
              "unflagged, the share whose error exceeds it (aim < 5 %). *Warned*: the captures with a "
              "warning that holds for all their tags (references that disagree, a wide median ellipse, no "
              "two references to measure the systematic error; "
              "`Estimates.warnings`), which no tag's flags count. *Bound*: the Cramér–Rao bound "
              "of each target's position under the simulator's noise model (`antspin.sim.bound`: an "
              "idealised receiver, no multipath), RMS over the located targets, beside the RMS error "
              "achieved; *efficiency* = bound / error (1 is the best an unbiased estimator can do).", "",
              "| scene | method | world | flags | recall | missed | warned | RMS error cm | RMS bound cm | "
              "efficiency |",
              "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for (s, m), per in result.items():
        for w in ("nominal", "randomised"):
            e = per[w]
            fs = e.flag_scores()
            err, bound, eff = e.efficiency()
            lines.append(f"| {s} | `{m}` | {w} | {_pct(fs['flagged'])} | {_pct(fs['recall'])} "
                         f"({fs['bad']}) | {_pct(fs['missed'])} | {e.warned}/{e.captures} | {_cm(err)} | "
                         f"{_cm(bound)} | "
                         f"{'–' if not math.isfinite(eff) else f'{eff:.2f}'} |")
    bearing = {w: stats(result[("paper-2d", "paper")][w].bearing_deg)
               for w in ("nominal", "randomised")} if ("paper-2d", "paper") in result else None
    if bearing:
        r = np.asarray(result[("paper-2d", "paper")]["randomised"].bearing_deg)
        lines += ["", f"Bearing of `paper` on paper-2d: {bearing['randomised']['mean']:.2f}° mean in the "
                  f"randomised worlds (per world: {_world_spread(result, 'paper-2d', 'paper')}) against "
                  f"{bearing['nominal']['mean']:.2f}° nominal and {SHEN_BEARING_DEG:.2f}° measured by "
                  f"Shen et al. (§6.2); {100 * np.mean(r <= SHEN_BEARING_DEG):.0f} % of the randomised "
                  "spins are within Shen's mean."]
    return "\n".join(lines) + "\n"


def _world_spread(result, scene: str, method: str) -> str:
    per_world = result[(scene, method)]["randomised"].per_world_bearing
    if not per_world:
        return "–"
    return f"{min(per_world):.2f}–{max(per_world):.2f}°"


def write_stress(result, seeds: int, out: Path, seconds: float | None = None) -> str:
    text = "# Stress: randomised physics\n\n" + stress_markdown(result, seeds)
    if seconds is not None:
        text += f"\n_{seconds:.0f} s to run._\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "stress.md").write_text(text, encoding="utf-8")
    return text


def bench_stress(seeds: int = 10, out: Path = REPORTS) -> str:
    t0 = time.perf_counter()
    result = run_stress(seeds)
    return write_stress(result, seeds, out, time.perf_counter() - t0)
