"""``antspin plan SCENE``: the deployment planner's summary and heat maps (`antspin.planner`).

    antspin plan paper-2d [--worlds 2] [--seed 0] [--method fused] [--out DIR] [--json FILE]
                          [--no-alternatives] [--no-antennas] [--verify 3]

Prints the predicted error of the scene's layout, the targets at risk and why, the layouts
searched (reference placements; the antennas' height, distance and sweep) by their quick
forecast, and the best few verified on the same worlds; writes a PNG heat map of the
predicted error per plane (a top view for targets on no plane) into ``--out``.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

# numpy and the engine load inside the command: `antspin --help` imports this module.


def _cm(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.1f}"


def _change(x: float, ref: float) -> str:
    """``x`` against ``ref`` in percent, or a dash when either is not a number."""
    if not (math.isfinite(x) and math.isfinite(ref)) or ref <= 0:
        return "–"
    return f"{100 * (x / ref - 1):+.0f} %"


def summary(p) -> str:
    """The plan as text: forecast, coverage, risks, layouts."""
    from antspin.planner import rank
    from app.viewer.model import tag_names

    cur, names = p.current, tag_names(p.scene)
    bounds = [t.bound_m for t in cur.targets if t.bound_m is not None]
    rms_bound = math.sqrt(sum(b * b for b in bounds) / len(bounds)) if bounds else None
    margins = [c.margin_db for t in cur.targets for c in t.coverage.values() if math.isfinite(c.margin_db)]
    spans = [c.read_span_deg for t in cur.targets for c in t.coverage.values() if c.reads]
    powered = sum(1 for t in cur.targets if t.coverage and all(c.reads and c.margin_db >= 0
                                                              for c in t.coverage.values()))
    worlds = f"{p.worlds} randomised world" + ("s" if p.worlds != 1 else "")
    lines = [f"{p.scene.extra.get('name', 'scene')}: `{p.method}` over {worlds}, the "
             f"nominal world for coverage and the bound; {p.seconds:.1f} s",
             f"Predicted error: mean {_cm(cur.mean_m)} cm (± {_cm(cur.spread_m)} cm, its standard error "
             f"over the worlds), p90 {_cm(cur.p90_m)} cm; Cramér–Rao bound {_cm(rms_bound)} cm RMS "
             "(nominal world, no multipath)"]
    if margins:
        lines.append(f"Coverage: {powered}/{len(cur.targets)} targets powered in every spin (margin "
                     f"{min(margins):+.1f} to {max(margins):+.1f} dB at boresight), read during "
                     f"{min(spans, default=0):.0f}–{max(spans, default=0):.0f}° of a spin (back lobe "
                     "included)")
    risky = [t for t in cur.targets if t.risks]
    lines.append(f"At risk: {len(risky)} of {len(cur.targets)} targets" + (":" if risky else ""))
    for t in sorted(risky, key=lambda t: -t.mean_m if math.isfinite(t.mean_m) else -math.inf):
        where = ", ".join(f"{100 * v:.0f}" for v in t.position_m)
        lines.append(f"  {names.get(t.epc, t.epc)} ({where}) cm, predicted {_cm(t.mean_m)} cm: "
                     + "; ".join(t.risks))
    for r in cur.risks:
        lines.append(f"Layout: {r}")
    if p.screened:
        lines.append(f"Searched {len(p.screened)} other layouts by the quick forecast (the layout model: "
                     "expected noise floor and the nominal world's multipath, times this forecast's ratio to "
                     "it); the best, mean cm:")
        for lay in p.screened[:6]:
            lines.append(f"  {lay.name:38s} {_cm(lay.mean_m):>6s}  {_change(lay.mean_m, cur.mean_m)}")
        lines += [f"  {line}" for line in _paper_findings(p)]
    if p.alternatives:
        lines.append("Verified by Monte Carlo on the same worlds (mean / p90 cm, change of the mean; quick):")
        for lay in sorted([cur, *p.alternatives], key=rank):
            mark = "  <- best" if lay is p.best else ""
            tail = "" if lay is cur else f"  {_change(lay.mean_m, cur.mean_m)}  (quick {_cm(lay.quick_m)})"
            if lay.located < 1:
                tail += f"  (located {100 * lay.located:.0f} %)"
            lines.append(f"  {lay.name:38s} {_cm(lay.mean_m):>6s} / {_cm(lay.p90_m):>6s}{tail}{mark}")
            for r in lay.risks if lay is not cur else []:
                lines.append(f"      {r}")
        best = p.best
        if best is cur:
            lines.append("Recommended: keep this layout: none verified better.")
        else:
            lines.append(f"Recommended: {best.name} ({best.description}):")
            lines += [f"  {line}" for line in _moves(p.scene, best)]
        gain, sd = cur.mean_m - best.mean_m, cur.gain_sd_m(best)
        if best is not cur and not math.isfinite(sd):
            lines.append("One world: the forecast's own noise is unknown; run with --worlds 2 or more before "
                         "moving tags.")
        elif best is not cur and gain < 2 * sd:
            lines.append(f"The best layout's gain ({_cm(gain)} cm) is within twice its standard error over "
                         f"the same worlds ({_cm(sd)} cm): run with more --worlds before moving tags.")
        elif best is not cur:
            lines.append(f"The gain, {_cm(gain)} cm, is over twice its standard error over the same worlds "
                         f"({_cm(sd)} cm).")
    return "\n".join(lines)


def _paper_findings(p) -> list[str]:
    """Shen §6.4's two findings, as the quick forecasts of this scene say: diagonal references
    against an adjacent pair at one height, and the U-shape of the error with the antenna's
    distance to its targets."""
    by_name = {lay.name: lay for lay in p.screened}
    out = []
    diagonal = [by_name[n] for n in ("diagonal /", "diagonal \\", "body diagonal") if n in by_name]
    level = [by_name[n] for n in ("bottom pair", "top pair", "bottom four", "top four") if n in by_name]
    if diagonal and level:
        d, a = min(diagonal, key=lambda x: x.mean_m), min(level, key=lambda x: x.mean_m)
        verdict = "agrees with Shen §6.4" if d.mean_m < a.mean_m else "does not agree with Shen §6.4 here"
        out.append(f"Diagonal references {_cm(d.mean_m)} cm ({d.name}) against one height {_cm(a.mean_m)} cm "
                   f"({a.name}): {verdict}.")
    sweep = [(0.0, p.current.mean_m)]
    for lay in p.screened:  # "antennas 50 cm closer" (the search), "25 cm farther" (antenna_layouts)
        move = re.fullmatch(r"(?:antennas )?(\d+) cm (closer|farther)", lay.name)
        if move:
            d = float(move[1]) / 100
            sweep.append((d if move[2] == "closer" else -d, lay.mean_m))
    if len(sweep) >= 3:
        sweep.sort()
        best = min(sweep, key=lambda x: x[1])
        curve = ", ".join(f"{100 * d:+.0f}: {_cm(e)}" for d, e in sweep)
        shape = ("a U-shape, best " + (f"{abs(100 * best[0]):.0f} cm {'closer' if best[0] > 0 else 'farther'}"
                                       if best[0] else "where it is")
                 if sweep[0][1] > best[1] < sweep[-1][1] else "no U-shape within the range searched")
        out.append(f"Error against the antennas' distance (cm closer: cm error): {curve}; {shape}.")
    return out


def _moves(scene, layout) -> list[str]:
    """What to move to get ``layout`` from ``scene``: each reference or antenna, from where to
    where (cm)."""
    def cm(v) -> str:
        return "(" + ", ".join(f"{100 * float(c):.0f}" for c in v) + ") cm"

    out = []
    before = {t.epc: t for t in scene.references}
    for r in layout.references:
        old = before.get(r.epc)
        if old is None:
            out.append(f"add reference {r.epc} at {cm(r.position_m)}"
                       + (f" on plane {r.plane}" if r.plane else ""))
        elif not (old.position_m == r.position_m).all():
            out.append(f"reference {r.epc}: {cm(old.position_m)} -> {cm(r.position_m)}")
    kept = {r.epc for r in layout.references}
    out += [f"remove reference {epc}" for epc in before if epc not in kept]
    for a in layout.antennas:
        old = scene.antenna(a.id)
        if not (old.position_m == a.position_m).all():
            out.append(f"antenna {a.id}: {cm(old.position_m)} -> {cm(a.position_m)}")
    for s in layout.scene.spins:
        old = next((o for o in scene.spins if o.id == s.id), None)
        if old is not None and (old.sweep_rad, old.start_azimuth_rad) != (s.sweep_rad, s.start_azimuth_rad):
            out.append(f"spin {s.id}: sweep {math.degrees(s.sweep_rad):.0f}° from "
                       f"{math.degrees(s.start_azimuth_rad):.0f}° in the same time (was "
                       f"{math.degrees(old.sweep_rad):.0f}°)")
    return out


def heat_maps(p, out: Path, stem: str) -> list[Path]:
    """A PNG per plane of the predicted mean error at each target (contours between them),
    the references marked; one top view for targets on no plane."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.patches
    import matplotlib.pyplot as plt

    from antspin.planner import REFERENCE_INSET_M, _face_extent

    out.mkdir(parents=True, exist_ok=True)
    groups: dict[str | None, list] = {}
    for t in p.current.targets:
        groups.setdefault(t.plane, []).append(t)
    files = []
    for pid, targets in groups.items():
        if pid is not None:
            along, up = p.scene.plane(pid).frame()
            xy = np.array([[t.position_m @ along, t.position_m @ up] for t in targets])
            refs = np.array([[r.position_m @ along, r.position_m @ up] for r in p.current.references
                             if r.plane == pid]).reshape(-1, 2)
            labels, title = ("along the plane (m)", "height (m)"), f"plane {pid}"
        else:
            xy = np.array([t.position_m[:2] for t in targets])
            refs = np.array([r.position_m[:2] for r in p.current.references
                             if r.plane is None]).reshape(-1, 2)
            labels, title = ("x (m)", "y (m)"), "top view"
        err = np.array([100 * t.mean_m for t in targets])
        fig, ax = plt.subplots(figsize=(7, 4.6), dpi=110)
        ok = np.isfinite(err)
        vmax = float(np.nanpercentile(err, 95)) if ok.any() else 1.0
        shown = ax.scatter(xy[ok, 0], xy[ok, 1], c=err[ok], cmap="RdYlGn_r", vmin=0, vmax=vmax, s=36,
                           edgecolors="black", linewidths=0.5, zorder=3)
        if ok.sum() >= 3 and np.linalg.matrix_rank(xy[ok] - xy[ok].mean(axis=0)) == 2:
            shown = ax.tricontourf(xy[ok, 0], xy[ok, 1], err[ok], levels=12, cmap="RdYlGn_r", vmin=0,
                                   vmax=vmax)
        if (~ok).any():
            ax.scatter(xy[~ok, 0], xy[~ok, 1], marker="x", color="black", s=40, zorder=3, label="not located")
        if refs.size:
            ax.scatter(refs[:, 0], refs[:, 1], marker="*", s=160, color="#3060ff", edgecolors="white",
                       zorder=4, label="reference")
        fig.colorbar(shown, ax=ax, label="predicted error (cm)")
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{stem}, {title}: predicted mean error of `{p.method}` over {p.worlds} randomised "
                     f"world{'s' if p.worlds != 1 else ''}", fontsize=9)
        if pid is not None and p.scene.shelves:
            face = _face_extent(p.scene, pid)
            if face is not None:
                (u0, u1, v0, v1), *_ = face
                d = REFERENCE_INSET_M
                ax.add_patch(matplotlib.patches.Rectangle((u0 - d, v0 - d), u1 - u0 + 2 * d, v1 - v0 + 2 * d,
                                                          fill=False, edgecolor="grey", linestyle="--",
                                                          label="shelf face"))
        ax.margins(0.08)
        if refs.size or (~ok).any() or pid is not None:
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, fontsize=8, frameon=False)
        fig.tight_layout()
        path = out / f"plan-{stem}-{pid or 'top'}.png"
        fig.savefig(path)
        plt.close(fig)
        files.append(path)
    return files


def cmd_plan(args: argparse.Namespace) -> int:
    from antspin.planner import plan
    from antspin.sim import load_scene

    from .cli import scene_path

    path = scene_path(args.scene)
    scene, params = load_scene(path)
    scene.extra.setdefault("name", path.stem)
    p = plan(scene, params, worlds=args.worlds, seed=args.seed, method=args.method,
             alternatives=not args.no_alternatives, antennas=not args.no_antennas, verify=args.verify)
    print(summary(p))
    for f in heat_maps(p, args.out, path.stem):
        print(f"heat map: {f}")
    if args.json:
        import json

        text = json.dumps(p.to_json(), indent=1, allow_nan=False) + "\n"
        Path(args.json).write_text(text, encoding="utf-8")
        print(f"plan written to {args.json}")
    return 0


def register(sub) -> None:
    from antspin.methods import DEFAULT_METHOD, METHODS

    pl = sub.add_parser("plan", help="predict a layout's accuracy and rank reference placements",
                        description="Predict the error of a scene's layout before the hardware is set "
                        "up, say which targets are at risk and why, and rank other reference layouts.")
    pl.add_argument("scene", help="scene file, or a name from assets/scenes (e.g. paper-2d)")
    pl.add_argument("--worlds", type=int, default=2, help="randomised worlds per layout (default 2)")
    pl.add_argument("--seed", type=int, default=0, help="first world's seed (default 0)")
    pl.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS),
                    help=f"the method to forecast (default: {DEFAULT_METHOD})")
    pl.add_argument("--out", type=Path, default=Path("."), help="folder for the heat maps (default .)")
    pl.add_argument("--json", metavar="FILE", help="also write the plan as JSON (every layout, every target)")
    pl.add_argument("--no-alternatives", action="store_true", help="forecast the scene's layout only")
    pl.add_argument("--no-antennas", action="store_true",
                    help="search reference placements only, not the antennas' height, distance and sweep")
    pl.add_argument("--verify", type=int, default=3, metavar="N",
                    help="verify the best N searched layouts by Monte Carlo (default 3; each about as long "
                    "as the forecast)")
    pl.set_defaults(func=cmd_plan)
