"""Accuracy benchmark: every method on every scene over many seeds, and the §6.4 sweeps.

    antspin bench accuracy [--seeds N] [--out reports/]     (part of `make bench`)

Writes ``reports/accuracy.md`` (our figures beside the papers') and PNG plots: error CDFs
like Shen Fig. 16–17 and the sweeps of Fig. 18–20 and §6.4.5; its randomised section
(`stress`) also writes ``reports/stress.md``.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from antspin.capture import Capture
from antspin.estimate import Estimates
from antspin.methods import METHODS, get_method
from antspin.rotation import wrap_pi
from antspin.scene import Scene, Spin, Tag
from antspin.sim import SimParams, load_scene, simulate

from . import REPORTS, SCENES

#: What the papers report (None: not reported). Bearing errors of Shen are given as
#: "0.0674" without a unit; radians (3.9 deg) is the only reading consistent with Fig. 16a.
PAPER = {
    ("paper-2d", "paper"): dict(mean=0.0934, p90=None, max=0.263, bearing_deg=math.degrees(0.0674),
                                distance=0.0437, source="Shen §6.2 (~150 cases)"),
    ("paper-3d", "paper"): dict(mean=0.1301, p90=0.20, max=0.319, bearing_deg=math.degrees(0.0717),
                                distance=0.0657, source="Shen §6.3, method 3 (~100 cases)"),
    ("wang-room", "wang"): dict(mean=0.23, p90=0.37, max=None, bearing_deg=4.0, distance=None,
                                source="Wang §II, §IV (3 tags x 100)"),
}


@dataclasses.dataclass
class Errors:
    """Errors of one method on many runs: positions of located targets, per-spin bearing
    and distance errors, and how many targets were not located."""

    position_m: list[float] = dataclasses.field(default_factory=list)
    bearing_deg: list[float] = dataclasses.field(default_factory=list)
    distance_m: list[float] = dataclasses.field(default_factory=list)
    failed: int = 0
    total: int = 0
    # located tags with a covariance: squared Mahalanobis distance of the error, and its dof
    mahalanobis2: list[float] = dataclasses.field(default_factory=list)
    dof: list[int] = dataclasses.field(default_factory=list)

    def add(self, capture: Capture, est: Estimates) -> None:
        scene = capture.scene
        for t in est.tags:
            if t.truth_m is None:
                continue
            self.total += 1
            if t.located:
                self.position_m.append(t.error_m)
                if t.covariance_m2 is not None:
                    e = t.position_m - t.truth_m
                    self.mahalanobis2.append(float(e @ np.linalg.pinv(t.covariance_m2, rcond=1e-6) @ e))
                    self.dof.append(2 if t.plane is not None else 3)
            else:
                self.failed += 1
            for sid, s in t.spins.items():
                antenna = scene.antenna(scene.spin(sid).antenna)
                d = t.truth_m - antenna.position_m
                if s.bearing_rad is not None:
                    true = math.atan2(d[1], d[0])
                    self.bearing_deg.append(abs(math.degrees(wrap_pi(s.bearing_rad - true))))
                if s.distance_m is not None:
                    centre = antenna.phase_centre_m(math.atan2(d[1], d[0]))
                    self.distance_m.append(abs(s.distance_m - float(np.linalg.norm(t.truth_m - centre))))


def stats(x: list[float]) -> dict[str, float]:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return dict(mean=math.nan, median=math.nan, p90=math.nan, max=math.nan)
    return dict(mean=a.mean(), median=float(np.median(a)), p90=float(np.percentile(a, 90)), max=a.max())


def run(scene: Scene, params: SimParams, methods: list[str], seeds: range,
        options: dict[str, dict] | None = None) -> dict[str, Errors]:
    out = {m: Errors() for m in methods}
    for seed in seeds:
        capture = simulate(scene, params, seed=seed)
        for m in methods:
            out[m].add(capture, get_method(m, **(options or {}).get(m, {})).locate(capture))
    return out


# ---------------------------------------------------------------------------- §6.4 scene edits


def _plane_axes(scene: Scene, plane_id: str) -> tuple[np.ndarray, np.ndarray]:
    n = scene.plane(plane_id).normal
    along = np.cross(n, [0.0, 0.0, 1.0])
    return along / np.linalg.norm(along), n


def with_spacing(scene: Scene, pitch_m: float) -> Scene:
    """Fig. 18: each array's targets re-laid at ``pitch_m``, same grid shape and centre."""
    tags = [t for t in scene.tags if t.is_reference or t.plane is None]
    for plane in scene.planes:
        mine = [t for t in scene.targets if t.plane == plane.id]
        if not mine:
            continue
        along, _ = _plane_axes(scene, plane.id)
        pos = np.array([t.position_m for t in mine])
        centre = pos.mean(axis=0)
        u = np.round((pos - centre) @ along / 1e-3) * 1e-3
        cols, rows = np.unique(u).size, np.unique(np.round(pos[:, 2], 3)).size
        for k, t in enumerate(mine):
            i, j = k % cols, k // cols
            p = centre + (i - (cols - 1) / 2) * pitch_m * along
            p[2] = centre[2] + (j - (rows - 1) / 2) * pitch_m
            tags.append(dataclasses.replace(t, position_m=p))
    return dataclasses.replace(scene, tags=tags)


def with_distance(scene: Scene, distance_m: float) -> Scene:
    """Fig. 19: every tag array (plane, its tags and shelf) moved to ``distance_m`` from the
    spin axis of the first antenna, along the plane's normal."""
    axis = scene.antennas[0].position_m
    shift = {}
    planes = []
    for p in scene.planes:
        now = abs(float(np.dot(p.point_m - axis, p.normal)))
        delta = -p.normal * (distance_m - now) * np.sign(np.dot(p.point_m - axis, -p.normal))
        delta[2] = 0.0
        shift[p.id] = delta
        planes.append(dataclasses.replace(p, point_m=p.point_m + delta))
    tags = [dataclasses.replace(t, position_m=t.position_m + shift[t.plane])
            if t.plane in shift and t.position_m is not None else t for t in scene.tags]
    shelves = []
    for s in scene.shelves:  # a shelf follows the plane nearest to it
        near = min(scene.planes, key=lambda p: abs(float(np.dot(s.center_m - p.point_m, p.normal))))
        shelves.append(dataclasses.replace(s, center_m=s.center_m + shift[near.id]))
    return dataclasses.replace(scene, planes=planes, tags=tags, shelves=shelves)


def with_corner_references(scene: Scene, margin_m: float = 0.1) -> tuple[Scene, list[str]]:
    """Fig. 20: four references per array at the corners of its target grid (+ margin).
    Returns the scene and the corner names ('bottom-left', ...), EPCs ending in 1..4."""
    names = ["bottom-left", "bottom-right", "top-left", "top-right"]
    tags = [t for t in scene.tags if not t.is_reference]
    for n, plane in enumerate(scene.planes):
        mine = [t for t in scene.targets if t.plane == plane.id]
        along, _ = _plane_axes(scene, plane.id)
        pos = np.array([t.position_m for t in mine])
        centre = pos.mean(axis=0)
        u = (pos - centre) @ along
        for k, (su, sz) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1))):
            p = centre + (su * (np.abs(u).max() + margin_m)) * along
            p[2] = (pos[:, 2].min() - margin_m) if sz < 0 else (pos[:, 2].max() + margin_m)
            tags.append(Tag(f"E2801160600002FE{n:04X}{k + 1:04X}", "reference", p, plane.id))
    return dataclasses.replace(scene, tags=tags), names


def with_speed(scene: Scene, deg_s: float) -> Scene:
    spins = [dataclasses.replace(s, t_end_s=s.t_start_s + math.degrees(s.sweep_rad) / deg_s)
             for s in scene.spins]
    # later spins start after the earlier ones end
    fixed: list[Spin] = []
    for s in spins:
        if fixed and s.t_start_s < fixed[-1].t_end_s:
            d = fixed[-1].t_end_s + 2.0 - s.t_start_s
            s = dataclasses.replace(s, t_start_s=s.t_start_s + d, t_end_s=s.t_end_s + d)
        fixed.append(s)
    return dataclasses.replace(scene, spins=fixed)


# ---------------------------------------------------------------------------- report


def _cm(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.1f}"


def _deg(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.2f}"


def sweep(base: Scene, params: SimParams, edit: Callable[[Scene, float], Scene], values,
          seeds: range, method: str = "paper", options: dict | None = None) -> list[dict]:
    rows = []
    for v in values:
        e = run(edit(base, v), params, [method], seeds, {method: options or {}})[method]
        rows.append(dict(value=v, **stats(e.position_m), failed=e.failed, total=e.total))
    return rows


def _plots(out: Path, cdfs: dict[str, dict[str, Errors]], sweeps: dict[str, list[dict]],
           randomised: dict[str, dict[str, Errors]] | None = None) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for scene_name, by_method in cdfs.items():
        fig, ax = plt.subplots(figsize=(6.4, 4))
        # the 3-D variants are `paper` itself on 2-D tags: drawn only where they differ
        shown = {m: e for m, e in by_method.items()
                 if not (m.startswith("paper-3d") and e.position_m == by_method["paper"].position_m)}
        for m, e in shown.items():
            x = np.sort(np.asarray(e.position_m)) * 100
            if x.size:
                line, = ax.step(x, np.arange(1, x.size + 1) / max(e.total, 1), where="post", label=m)
                r = (randomised or {}).get(scene_name, {}).get(m)
                xr = np.sort(np.asarray(r.position_m)) * 100 if r is not None else np.empty(0)
                if xr.size:
                    ax.step(xr, np.arange(1, xr.size + 1) / max(r.total, 1), where="post", ls="--",
                            color=line.get_color(), label=f"{m}, randomised")
        for (s, m), ref in PAPER.items():
            if s == scene_name:
                ax.axvline(ref["mean"] * 100, ls="--", c="k", lw=0.8, label=f"{m}: mean in its paper")
        both = [*shown.values(), *(randomised or {}).get(scene_name, {}).values()]
        p90s = [np.percentile(e.position_m, 90) * 100 for e in both if e.position_m]
        ax.set(xlabel="position error (cm)", ylabel="fraction of targets (not located: never)",
               title=f"{scene_name}: error CDF, nominal (solid) and randomised (dashed)", ylim=(0, 1),
               xlim=(0, min(300, 1.15 * max(p90s))) if p90s else (0, 100))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        f = out / f"cdf-{scene_name}.png"
        fig.tight_layout()
        fig.savefig(f, dpi=110)
        plt.close(fig)
        files.append(f.name)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    labels = {"spacing": ("tag spacing (cm)", "Fig. 18"),
              "distance": ("antenna-shelf distance (cm)", "Fig. 19"),
              "references": ("reference pair", "Fig. 20"), "speed": ("rotation speed (deg/s)", "§6.4.5")}
    # What the paper's text says of each trend (its figures are not in the text we have).
    paper_points = {"spacing": ([5, 25, 30], [14.24, 7.0, 7.0]), "speed": ([3, 4, 6], [9.34, 9.34, 9.34])}
    for ax, (key, rows) in zip(axes.ravel(), sweeps.items(), strict=False):
        xl, fig_name = labels[key]
        y = [100 * r["mean"] for r in rows]
        med = [100 * r["median"] for r in rows]
        if key == "references":
            ax.bar(range(len(rows)), np.nan_to_num(y), label="mean")
            ax.plot(range(len(rows)), med, "ko", label="median")
            for i, r in enumerate(rows):
                ax.text(i, 1, f"{r['total'] - r['failed']}/{r['total']}", ha="center", fontsize=7,
                        color="white" if math.isfinite(y[i]) and y[i] > 5 else "k")
            ax.set_xticks(range(len(rows)), [r["value"].replace(" + ", "\n+ ") for r in rows],
                          fontsize=7)
        else:
            x = [r["value"] * (100 if key != "speed" else 1) for r in rows]
            ax.plot(x, y, "o-", label="mean (ours)")
            ax.plot(x, med, "s--", ms=4, label="median (ours)")
            if key in paper_points:
                ax.plot(*paper_points[key], "k^", label="paper (text)")
        ax.set(xlabel=xl, ylabel="position error (cm)", title=f"{fig_name}: {key}", ylim=(0, None))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "sweeps.png", dpi=110)
    plt.close(fig)
    return [*files, "sweeps.png"]


#: Channel effects removed one by one (``antspin bench accuracy`` ablation): where the
#: error of the paper method comes from. Each row keeps the changes of the rows above.
ABLATION = [
    ("all effects (default)", {}),
    ("no per-tag gain/sensitivity spread", dict(tag_gain_sigma_db=0.0, tag_sensitivity_sigma_db=0.0)),
    ("no floor reflection", dict(floor_gamma=0.0)),
    ("no other reflectors (shelves, walls)", dict(reflectors=())),
    ("no per-read noise", dict(rssi_read_sigma_db=0.0, phase_read_sigma_rad=0.0)),
    ("no squint, no turntable latency/speed error",
     dict(antenna_squint_az_deg=0.0, antenna_asymmetry_frac=0.0, turntable_latency_s=0.0,
          turntable_latency_sigma_s=0.0, turntable_speed_error_sigma_frac=0.0)),
]


def ablation(scene_name: str, seeds: range, method: str = "paper") -> list[str]:
    scene, params = load_scene(SCENES / f"{scene_name}.json")
    lines = [f"### {scene_name}, method `{method}`", "",
             "| channel | located | mean cm | p90 cm | bearing mean deg | distance mean cm |",
             "|---|---:|---:|---:|---:|---:|"]
    changes: dict = {}
    for label, change in ABLATION:
        changes.update(change)
        e = run(scene, dataclasses.replace(params, **changes), [method], seeds)[method]
        s = stats(e.position_m)
        lines.append(f"| {label} | {e.total - e.failed}/{e.total} | {_cm(s['mean'])} | {_cm(s['p90'])} | "
                     f"{_deg(stats(e.bearing_deg)['mean'])} | {_cm(stats(e.distance_m)['mean'])} |")
    return lines + [""]


def bench_accuracy(seeds: int = 10, sweep_seeds: int = 5, out: Path = REPORTS) -> str:
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    methods = list(METHODS)
    lines = ["# Accuracy", "",
             f"Each scene simulated with seeds 0..{seeds - 1} (`antspin bench accuracy`); errors over all "
             "targets of all runs. Position: located targets ('located' counts them). Bearing: per "
             "spin, against the true azimuth from the spin axis. Distance: per spin, against the true "
             "distance from the antenna. The *paper* columns are what the method's own paper reports "
             "for that setting (– where it reports nothing). Why ours differ: README, 'Accuracy'.", ""]
    cdfs: dict[str, dict[str, Errors]] = {}
    rows: list[tuple[str, str, Errors]] = []
    for path in sorted(SCENES.glob("*.json")):
        scene, params = load_scene(path)
        res = run(scene, params, methods, range(seeds))
        cdfs[path.stem] = res
        rows += [(path.stem, m, e) for m, e in res.items()]
    tables = (
        ("Position error (cm)", "position_m", _cm, ("mean", "p90", "max")),
        ("Bearing error (deg)", "bearing_deg", _deg, ("bearing_deg",)),
        ("Distance error (cm)", "distance_m", _cm, ("distance",)),
    )
    for title, attr, fmt, paper_keys in tables:
        paper_cols = [f"paper {k if k in ('mean', 'p90', 'max') else 'mean'}" for k in paper_keys]
        lines += [f"## {title}", "", "| scene | method | located | mean | median | p90 | max | "
                  + " | ".join(paper_cols) + " |", "|---|---|---:|" + "---:|" * (4 + len(paper_cols))]
        for scene_name, m, e in rows:
            st = stats(getattr(e, attr))
            ref = PAPER.get((scene_name, m), {})
            paper = [fmt(ref.get(k)) for k in paper_keys]
            lines.append(f"| {scene_name} | `{m}` | {e.total - e.failed}/{e.total} | "
                         + " | ".join(fmt(st[k]) for k in ("mean", "median", "p90", "max")) + " | "
                         + " | ".join(paper) + " |")
        lines.append("")
    lines += ["## Are the covariances honest?", "",
              "For methods that report a covariance: the share of errors inside the 95 % ellipse "
              "(chi-square, 2 dof on a plane, 3 in 3-D) and the median squared Mahalanobis distance "
              "against the chi-square median.", "",
              "| scene | method | tags | inside 95 % | median d² | chi² median |",
              "|---|---|---:|---:|---:|---:|"]
    for scene_name, m, e in rows:
        if e.mahalanobis2:
            d2, dof = np.array(e.mahalanobis2), np.array(e.dof)
            inside = float(np.mean(d2 <= chi2.ppf(0.95, dof)))
            lines.append(f"| {scene_name} | `{m}` | {d2.size} | {100 * inside:.1f} % | {np.median(d2):.2f} | "
                         f"{np.median(chi2.median(dof)):.2f} |")
    lines += ["", "Sources of the paper figures: " + "; ".join(
        f"{s} / `{m}`: {r['source']}" for (s, m), r in PAPER.items()) + ".", ""]
    base, params = load_scene(SCENES / "paper-2d.json")
    ss = range(sweep_seeds)
    sweeps = {
        "spacing": sweep(base, params, with_spacing, [0.05, 0.10, 0.15, 0.20, 0.25, 0.30], ss),
        "distance": sweep(base, params, with_distance, [0.45, 0.60, 0.75, 0.90, 1.05, 1.20, 1.50], ss),
    }
    corners, names = with_corner_references(base)
    refs = sorted({r.epc[-4:] for r in corners.references})
    ref_rows = []
    for i, j in itertools.combinations(range(4), 2):
        allowed = tuple(r.epc for r in corners.references if r.epc[-4:] in (refs[i], refs[j]))
        # the paper's own two references: no fallback to the others (that is the study)
        options = {"paper": {"references": allowed, "fallback": False}}
        e = run(corners, params, ["paper"], ss, options)["paper"]
        ref_rows.append(dict(value=f"{names[i]} + {names[j]}", **stats(e.position_m), failed=e.failed,
                             total=e.total))
    sweeps["references"] = ref_rows
    sweeps["speed"] = sweep(base, params, with_speed, [3.0, 4.0, 6.0], ss)
    lines += [f"## §6.4 sweeps (paper-2d, method `paper`, seeds 0..{sweep_seeds - 1})", ""]
    for key, rows in sweeps.items():
        lines += [f"### {key}", "", "| value | located | mean cm | median cm | p90 cm | max cm |",
                  "|---|---:|---:|---:|---:|---:|"]
        for r in rows:
            v = r["value"]
            if key in ("spacing", "distance"):
                v = f"{100 * v:.0f} cm"
            elif key == "speed":
                v = f"{v:g} deg/s"
            lines.append(f"| {v} | {r['total'] - r['failed']}/{r['total']} | {_cm(r['mean'])} | "
                         f"{_cm(r['median'])} | {_cm(r['p90'])} | {_cm(r['max'])} |")
        lines.append("")
    lines += [f"## Where the error comes from (ablation, seeds 0..{sweep_seeds - 1})", "",
              "The simulator's channel effects switched off one at a time, cumulatively.", ""]
    for name in ("paper-2d", "paper-3d"):
        lines += ablation(name, ss)
    from .stress import run_stress, stress_markdown, write_stress

    stress = run_stress(seeds)
    lines += [stress_markdown(stress, seeds)]
    write_stress(stress, seeds, out)
    randomised = {}
    for (scene_name, m), per in stress.items():
        randomised.setdefault(scene_name, {})[m] = per["randomised"]
    files = _plots(out, cdfs, sweeps, randomised)
    lines += ["## Plots", ""] + [f"![{f}]({f})" for f in files]
    lines += ["", f"_{time.perf_counter() - t0:.0f} s to run._"]
    text = "\n".join(lines) + "\n"
    (out / "accuracy.md").write_text(text, encoding="utf-8")
    return text
