"""Deployment planner: the accuracy a layout will give, and what to move, before anyone drills.

For a scene (antennas, spins, reference tags, where the targets will be), `plan` answers
"what error will I get here, which tags are at risk and why, and which reference layout
does better?" from the same physics the benches judge the estimators on:

1. `coverage`: per target and spin, from one spin simulated in the scene's own world: the
   reads it gets, the degrees of the spin it is read over, and its forward-link margin at
   boresight (power at the chip minus its sensitivity: `antspin.sim.channel`'s link budget,
   multipath included).
2. `evaluate`: per target, the error of a method (``fused`` by default) over ``worlds``
   worlds drawn from the randomised family (`antspin.sim.family`), so the forecast is not the
   flattering nominal world; beside it, the Cramér-Rao bound of the nominal world
   (`antspin.sim.bound`), the floor no estimator beats.
3. `risks`: plain-language reasons a target or a reference layout is at risk.
4. `reference_layouts`: other placements of the reference tags among candidate positions
   (the corners of the shelf face each plane lies on: a diagonal pair, adjacent pairs, all
   four), and `antenna_layouts`: the antennas lower, higher, closer and farther; each
   evaluated as in 2 on the same worlds (common random numbers: the layouts differ by the
   layout, not by the draw); `plan` ranks them.

Shen et al. found that a diagonal reference pair beats an adjacent one and that the error
has a U-shape in the antenna's distance (§6.4); the planner measures both in the scene at
hand instead of assuming them. The predictions are Monte Carlo means over a few worlds: their
own spread is reported (``spread_m``) so a difference smaller than it is not taken for a gain.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .plausibility import shelf_corners
from .scene import Scene, Tag

#: A target whose forward margin is below this is "weak": slow fading from people moving
#: by is 2-4 dB (docs/simulator.md, "Randomised physics").
WEAK_MARGIN_DB = 3.0
#: Incidence beyond this from the plane's normal is grazing: the tag sees the antenna edge-on.
GRAZING_DEG = 60.0
#: Nearer neighbours than this detune each other (coupling; our §6.4 spacing sweep: 5 cm
#: pitch gives 2.7x the error of 10 cm, reports/accuracy.md).
CROWDED_M = 0.05
#: How far inside a shelf face's edges a candidate reference goes (it is stuck on the face).
REFERENCE_INSET_M = 0.05
#: How far `antenna_layouts` moves the antennas.
ANTENNA_STEP_M = 0.25
#: The grid `antenna_search` moves them on, up and closer (negative: down and farther).
ANTENNA_SEARCH_M = (-0.5, -0.25, 0.0, 0.25, 0.5)
#: How many of the screened layouts `plan` verifies by Monte Carlo.
VERIFY = 3
#: Outside the beam's half-power width in elevation with less margin than this, a target
#: is at the edge of the coverage (Shen §6.4.2: "low data quality"): twice the weak margin.
EDGE_MARGIN_DB = 2 * WEAK_MARGIN_DB
#: A spinning antenna sees a tag's height only through its range: d / |dz| cm of height per
#: cm of range. Beyond this (the tag within 19° of the antenna's height) the height is at risk.
HEIGHT_GAIN_MAX = 3.0
#: A target farther than this times the layout's median distance is "far".
FAR_FACTOR = 1.5
#: References closer in height than this cannot tell a height from a range.
SAME_HEIGHT_M = 0.10


@dataclass
class Coverage:
    """One target in one spin of the nominal world."""

    reads: int
    read_span_deg: float
    margin_db: float


@dataclass
class TargetPlan:
    """One target's forecast: the mean and p90 of its error over the worlds where it was
    located, how often it was, the nominal Cramér-Rao bound, its coverage per spin, and the
    risks found."""

    epc: str
    position_m: np.ndarray
    plane: str | None
    mean_m: float
    p90_m: float
    located: float
    bound_m: float | None
    coverage: dict[str, Coverage] = field(default_factory=dict)
    risks: list[str] = field(default_factory=list)
    model_m: float | None = None  # the layout model's expected error (`antspin.sim.layout_error`)


@dataclass
class LayoutPlan:
    """A layout (the scene's own, or another reference placement) and its forecast."""

    name: str
    description: str
    scene: Scene  # the layout itself
    targets: list[TargetPlan]
    mean_m: float
    p90_m: float
    spread_m: float  # standard error of the mean over the worlds: the forecast's own noise
    located: float = 1.0  # the share of (target, world) pairs located
    risks: list[str] = field(default_factory=list)
    kind: str = "monte-carlo"  # or "quick": the layout model scaled by a Monte Carlo (`quick`)
    quick_m: float | None = None  # a verified layout: what the quick screen forecast for it
    world_means_m: list[float] = field(default_factory=list)  # a Monte Carlo's mean per world, in order
    reference_coverage: dict[str, dict[str, Coverage]] = field(default_factory=dict)  # the layout model's

    def gain_sd_m(self, other: LayoutPlan) -> float:
        """The standard error of ``other.mean_m - self.mean_m`` from the worlds both were
        forecast in (the same worlds: common random numbers, so paired); NaN with fewer than two."""
        n = min(len(self.world_means_m), len(other.world_means_m))
        d = np.array(other.world_means_m[:n]) - np.array(self.world_means_m[:n])
        d = d[np.isfinite(d)]
        return float(np.std(d, ddof=1) / math.sqrt(d.size)) if d.size > 1 else math.nan

    @property
    def references(self) -> list[Tag]:
        return self.scene.references

    @property
    def antennas(self) -> list:
        return self.scene.antennas


@dataclass
class Plan:
    scene: Scene
    method: str
    worlds: int
    current: LayoutPlan
    alternatives: list[LayoutPlan]  # forecast by Monte Carlo, as the current layout is
    seconds: float
    screened: list[LayoutPlan] = field(default_factory=list)  # every layout searched, quick, best first

    @property
    def best(self) -> LayoutPlan:
        return min([self.current, *self.alternatives], key=rank)

    def to_json(self) -> dict:
        """The plan as plain data (metres, dB, degrees), for tools: every layout with its
        forecast, references, antennas, spins and risks, and each target of the current one;
        ``alternatives`` are the verified layouts (Monte Carlo), ``screened`` every one searched
        (quick forecasts, `quick`)."""
        def num(x):
            return None if x is None or not math.isfinite(x) else round(float(x), 4)

        def vec(v):
            return None if v is None else [round(float(c), 4) for c in v]

        def layout(lay: LayoutPlan, targets: bool) -> dict:
            doc = {"name": lay.name, "description": lay.description, "mean_error_m": num(lay.mean_m),
                   "p90_error_m": num(lay.p90_m), "standard_error_m": num(lay.spread_m), "risks": lay.risks,
                   "references": [{"epc": r.epc, "plane": r.plane, "position_m": vec(r.position_m)}
                                  for r in lay.references],
                   "antennas": [{"id": a.id, "position_m": vec(a.position_m)} for a in lay.antennas],
                   "spins": [{"id": s.id, "antenna": s.antenna,
                              "start_azimuth_deg": num(math.degrees(s.start_azimuth_rad)),
                              "sweep_deg": num(math.degrees(s.sweep_rad))} for s in lay.scene.spins],
                   "forecast": lay.kind}
            if lay.quick_m is not None:
                doc["quick_error_m"] = num(lay.quick_m)
            if targets:
                doc["targets"] = [{
                    "epc": t.epc, "plane": t.plane, "position_m": vec(t.position_m),
                    "mean_error_m": num(t.mean_m), "p90_error_m": num(t.p90_m), "located": num(t.located),
                    "bound_m": num(t.bound_m), "model_m": num(t.model_m), "risks": t.risks,
                    "coverage": {sid: {"reads": c.reads, "read_span_deg": num(c.read_span_deg),
                                       "margin_db": num(c.margin_db)} for sid, c in t.coverage.items()},
                } for t in lay.targets]
            return doc

        return {"format": "antspin-plan", "version": 1, "method": self.method, "worlds": self.worlds,
                "seconds": num(self.seconds), "current": layout(self.current, True),
                "alternatives": [layout(lay, False) for lay in self.alternatives],
                "screened": [layout(lay, False) for lay in self.screened],
                "recommended": self.best.name}


# ---------------------------------------------------------------------------- coverage


def coverage(scene: Scene, params, capture, seed: int = 0) -> dict[str, dict[str, Coverage]]:
    """Per target EPC and spin id: reads, degrees read, forward margin (module docstring, 1)."""
    from .sim.channel import forward_power_dbm, one_way_channel
    from .sim.simulate import _Engine

    engine = _Engine(scene, params, seed)  # the capture's own tags (gains, sensitivities)
    groups = capture.reads.group_by_tag_antenna()
    codes = {scene.tags[c].epc: k for k, c in enumerate(engine.tags.code)}
    out: dict[str, dict[str, Coverage]] = {}
    for x in engine.spins:
        spin, ant = x.spin, x.antenna
        rot = capture.rotation(spin)
        for tag in scene.targets:
            k = codes.get(tag.epc)
            if k is None:
                continue
            q = engine.tags.pos_m[k]
            az = math.atan2(q[1] - ant.position_m[1], q[0] - ant.position_m[0])
            centre = ant.phase_centre_m(az)
            h = one_way_channel(centre[None], np.array([az]), ant.tilt_rad, x.pattern, q[None],
                                engine.tags.axis[k][None], engine.tags.gain_dbi[k], params.tag_pattern,
                                engine.hop.channels_hz, engine.reflectors)
            # the median carrier: one faded carrier does not leave a tag unpowered
            margin = float(np.median(forward_power_dbm(h, params))) - float(engine.tags.sens_dbm[k])
            idx = groups.get((tag.epc, spin.antenna))
            n, span = 0, 0.0
            if idx is not None:
                t = capture.reads.t_s[idx]
                t = t[(t >= spin.t_start_s) & (t <= spin.t_end_s)]
                n = int(t.size)
                if n:
                    deg = np.degrees(np.asarray(rot.progress_rad(t), dtype=float))
                    span = float(np.unique(np.floor(np.mod(deg, 360.0))).size)  # one-degree bins read
            out.setdefault(tag.epc, {})[spin.id] = Coverage(n, span, margin)
    return out


# ---------------------------------------------------------------------------- forecast


def evaluate(scene: Scene, params, worlds: int = 2, seed: int = 0, method: str = "fused",
             name: str = "current", description: str = "the scene as given",
             like: LayoutPlan | None = None) -> LayoutPlan:
    """The forecast of one layout (module docstring, 1-3): the nominal world for coverage and
    the bound, ``worlds`` randomised worlds (seeds ``seed``...) for the error. ``like``: a
    layout of the same targets and antennas whose coverage and bounds are taken as they are
    (the references move neither)."""
    from .methods import get_method
    from .sim import simulate
    from .sim.bound import rms_bound_m
    from .sim.family import draw_world
    from .sim.layout_error import LayoutModel

    placed = [t for t in scene.targets if t.position_m is not None]  # a recorded capture may not say
    layout_model = LayoutModel(scene, params)
    model = layout_model.errors()
    if like is None:
        nominal_capture = simulate(scene, params, seed=seed)
        cov = coverage(scene, params, nominal_capture, seed)
        bounds = {t.epc: rms_bound_m(nominal_capture, params, nominal_capture.scene.tag(t.epc))
                  for t in placed}
    else:
        cov = {t.epc: t.coverage for t in like.targets}
        bounds = {t.epc: t.bound_m for t in like.targets}
    errors: dict[str, list[float]] = {t.epc: [] for t in placed}
    world_means = []
    for k in range(worlds):
        world = draw_world(params, seed + k, scene).params  # the same worlds for every layout
        est = get_method(method).locate(simulate(scene, world, seed=seed + k))
        got = [(t.epc, float(t.error_m)) for t in est.tags
               if t.located and t.error_m is not None and t.epc in errors]
        for epc, e in got:
            errors[epc].append(e)
        world_means.append(float(np.mean([e for _, e in got])) if got else math.nan)
    targets = []
    for tag in placed:
        e = np.array(errors[tag.epc])
        targets.append(TargetPlan(tag.epc, tag.position_m, tag.plane,
                                  float(e.mean()) if e.size else math.nan,
                                  float(np.percentile(e, 90)) if e.size else math.nan,
                                  e.size / max(worlds, 1), bounds.get(tag.epc), cov.get(tag.epc, {}),
                                  model_m=model[tag.epc].rms_m if tag.epc in model else None))
    all_e = np.array([e for v in errors.values() for e in v])
    located = all_e.size / max(len(placed) * worlds, 1)
    seen = np.array([m for m in world_means if math.isfinite(m)])
    layout = LayoutPlan(name, description, scene, targets,
                        float(all_e.mean()) if all_e.size else math.nan,
                        float(np.percentile(all_e, 90)) if all_e.size else math.nan,
                        float(np.std(seen, ddof=1) / math.sqrt(seen.size)) if seen.size > 1 else math.nan,
                        located=located, world_means_m=world_means,
                        reference_coverage=model_coverage(layout_model, references=True))
    risks(scene, layout, params)
    return layout


def risks(scene: Scene, layout: LayoutPlan, params=None) -> None:
    """Fill in ``layout``'s risks and each target's (module docstring, 3). With ``params``,
    also the two sides of Shen's U-shape (§6.4.2): a target outside the beam's half-power
    width in elevation (too close: at the edge of the coverage), or much farther than the
    layout's others (too far: each degree of bearing error costs more there)."""
    from .sim.antenna import ReaderPattern

    pos = np.array([t.position_m for t in layout.targets], dtype=float).reshape(-1, 3)
    located = [t.mean_m for t in layout.targets if math.isfinite(t.mean_m)]
    median = float(np.median(located)) if located else math.nan
    ants = layout.antennas
    reach = (np.min(np.linalg.norm(pos[:, None, :] - np.array([a.position_m for a in ants])[None], axis=2),
                    axis=1) if len(pos) and ants else np.zeros(len(pos)))
    typical = float(np.median(reach)) if len(reach) else math.nan
    spin_antenna = {s.id: s.antenna for s in layout.scene.spins}
    for k, t in enumerate(layout.targets):
        if params is not None:
            for a in ants:
                margin = min((c.margin_db for sid, c in t.coverage.items() if spin_antenna.get(sid) == a.id),
                             default=math.inf)
                v = t.position_m - a.position_m
                el = math.degrees(math.atan2(v[2], math.hypot(v[0], v[1])) - a.tilt_rad)
                half = math.degrees(ReaderPattern.for_antenna(a, params).hpbw_el_rad) / 2
                if abs(el) > half and margin < EDGE_MARGIN_DB:
                    t.risks.append(f"at the beam's edge: {abs(el):.0f}° {'above' if el > 0 else 'below'} "
                                   f"antenna {a.id}'s boresight (half-power {half:.0f}°), {margin:+.1f} dB "
                                   "margin (too close: the near side of Shen's U-shape, §6.4.2)")
            n = np.asarray(scene.plane(t.plane).normal, dtype=float) if t.plane is not None else None
            flat = n is not None and abs(n[2]) > 0.9 * float(np.linalg.norm(n))  # its plane gives the height
            if ants and not flat:  # one antenna turning about a vertical axis sees height only through range
                a = ants[int(np.argmin([np.linalg.norm(t.position_m - x.position_m) for x in ants]))]
                v = t.position_m - a.position_m
                gain = float(np.linalg.norm(v)) / max(abs(float(v[2])), 1e-6)
                if gain > HEIGHT_GAIN_MAX:
                    where = "above" if v[2] > 0 else "below"
                    t.risks.append(f"height from range: {abs(100 * v[2]):.0f} cm {where} antenna {a.id}, "
                                   f"1 cm of range error is {gain:.1f} cm of height here (move the antenna "
                                   "higher or lower than its targets)")
            if len(reach) >= 4 and reach[k] > FAR_FACTOR * typical:
                t.risks.append(f"far: {reach[k]:.1f} m from the nearest antenna, over {FAR_FACTOR:g}x the "
                               f"layout's median {typical:.1f} m; each degree of bearing error is "
                               f"{100 * reach[k] * math.pi / 180:.1f} cm here (the far side of the U-shape)")
        for sid, c in t.coverage.items():
            if c.reads == 0 or c.margin_db < 0:
                t.risks.append(f"outside the powered zone of spin {sid}: {c.margin_db:+.1f} dB at "
                               f"boresight, {c.reads} reads")
            elif c.margin_db < WEAK_MARGIN_DB:
                t.risks.append(f"weakly powered in spin {sid}: {c.margin_db:+.1f} dB margin, less than "
                               f"the {WEAK_MARGIN_DB:.0f} dB a person walking by fades")
        if t.plane is not None:
            normal = np.asarray(scene.plane(t.plane).normal, dtype=float)
            normal = normal / np.linalg.norm(normal)
            for ant in scene.antennas:
                d = ant.position_m - t.position_m
                angle = math.degrees(math.acos(min(1.0, abs(float(normal @ d)) / np.linalg.norm(d))))
                if angle > GRAZING_DEG:
                    t.risks.append(f"grazing: antenna {ant.id} is {angle:.0f}° off the plane's normal")
        if len(pos) > 1:
            gaps = np.linalg.norm(pos - pos[k], axis=1)
            gaps[k] = np.inf
            if gaps.min() < CROWDED_M:
                t.risks.append(f"crowded: a neighbour {100 * gaps.min():.0f} cm away detunes it")
        if not math.isfinite(t.mean_m):
            t.risks.append("not located in any world")
        elif math.isfinite(median) and t.mean_m > 2 * median:
            t.risks.append(f"predicted {100 * t.mean_m:.0f} cm, over twice the layout's median "
                           f"{100 * median:.0f} cm")
    refs = layout.references
    for spin in layout.scene.spins:
        if len(refs) < 2 or not layout.reference_coverage:
            break
        seen = sum(1 for c in layout.reference_coverage.values()
                   if spin.id in c and c[spin.id].reads > 0 and c[spin.id].margin_db >= 0)
        if seen < 2:
            layout.risks.append(f"spin {spin.id} reads {seen} of the {len(refs)} references: its timing is "
                                + ("corrected by one offset alone" if seen else "not corrected"))
    if not refs:
        layout.risks.append("no reference tags: no timing correction, no path loss, no phase "
                            "calibration (`wang` locates without them: --method wang)")
    alone, level = [], []
    for plane_id in sorted({r.plane for r in refs}, key=str):
        on = [r for r in refs if r.plane == plane_id and r.position_m is not None]
        if len(on) == 1:
            alone.append(plane_id)
        elif len(on) >= 2 and np.ptp([r.position_m[2] for r in on]) < SAME_HEIGHT_M:
            level.append(plane_id)

    def where(planes: list) -> str:
        named = [p for p in planes if p is not None]
        words = [("on plane " if len(named) == 1 else "on planes ") + ", ".join(named)] if named else []
        return " and ".join(words + (["off the planes"] if None in planes else []))

    if alone:
        layout.risks.append(f"one reference {where(alone)}: the timing is corrected by its offset alone")
    if level:
        layout.risks.append(f"the references {where(level)} are at one height: an RSSI path loss fitted to "
                            "them cannot tell the elevation pattern from range (`paper`, Shen §6.4); phase "
                            "ranging does not need them apart")


# ---------------------------------------------------------------------------- layouts


def _face_extent(scene: Scene, plane_id: str):
    """Where a reference can go on a plane: the face of the shelf that lies on it, inset by
    ``REFERENCE_INSET_M``, else the targets' extent widened by one pitch. ((u0, u1, v0, v1),
    the plane's offset, its along and up axes), or None with fewer than two targets on it."""
    plane = scene.plane(plane_id)
    along, up = plane.frame()
    n = np.asarray(plane.normal, dtype=float) / np.linalg.norm(plane.normal)
    base = float(np.asarray(plane.point_m, dtype=float) @ n) * n
    pts = np.array([t.position_m for t in scene.targets if t.plane == plane_id and t.position_m is not None])
    if len(pts) < 2:
        return None
    for shelf in scene.shelves:
        box = shelf_corners(shelf)
        on = np.abs((box - plane.point_m) @ n) < 0.02  # the shelf's corners that lie on the plane
        if on.sum() == 4:
            u, v = box[on] @ along, box[on] @ up
            d = REFERENCE_INSET_M
            return (u.min() + d, u.max() - d, v.min() + d, v.max() - d), base, along, up
    u, v = pts @ along, pts @ up
    columns = np.unique(np.round(u, 3))
    pitch = float(np.median(np.diff(columns))) if columns.size > 1 else 0.1
    rows = np.unique(np.round(v, 3))
    rise = float(np.median(np.diff(rows))) if rows.size > 1 else pitch  # one row: as high as it is wide
    return (u.min() - pitch, u.max() + pitch, v.min() - rise / 2, v.max() + rise / 2), base, along, up


def reference_layouts(scene: Scene) -> list[tuple[str, str, Scene]]:
    """Other placements of the scene's references (module docstring, 4). On each plane that
    holds references, at the corners of where a reference can go (`_face_extent`): both
    diagonals, the bottom and top pairs, and all four corners, the same kind of layout on
    every plane. References on no plane (a 3-D scene) go to the corners of the box the
    targets are in (`_box_corners`): a body diagonal, alternate corners, the bottom and top
    four, all eight. The EPCs are the scene's own; a corner more than it has gets a new one."""
    planes = sorted({r.plane for r in scene.references if r.plane is not None})
    loose = [r for r in scene.references if r.plane is None]
    corners: dict[str | None, dict[str, np.ndarray]] = {}
    for pid in list(planes):
        extent = _face_extent(scene, pid)
        if extent is None:  # too few targets to say where the face is: its references stay
            planes.remove(pid)
            continue
        (lo_u, hi_u, lo_v, hi_v), base, along, up = extent
        at = {"bl": (lo_u, lo_v), "br": (hi_u, lo_v), "tl": (lo_u, hi_v), "tr": (hi_u, hi_v)}
        corners[pid] = {key: base + cu * along + cv * up for key, (cu, cv) in at.items()}
    if planes:
        kinds = [("diagonal /", "bottom-left and top-right", ["bl", "tr"]),
                 ("diagonal \\", "top-left and bottom-right", ["tl", "br"]),
                 ("bottom pair", "both bottom corners (adjacent, one height)", ["bl", "br"]),
                 ("top pair", "both top corners (adjacent, one height)", ["tl", "tr"]),
                 ("four corners", "all four corners", ["bl", "br", "tl", "tr"])]
        groups = planes
    elif loose:
        box = _box_corners(scene)
        if box is None:
            return []
        corners[None] = box
        kinds = [("body diagonal", "two opposite corners of the targets' box", ["---", "+++"]),
                 ("alternate corners", "four corners, no two on an edge", ["---", "++-", "+-+", "-++"]),
                 ("bottom four", "the four bottom corners (one height)", ["---", "+--", "-+-", "++-"]),
                 ("top four", "the four top corners (one height)", ["--+", "+-+", "-++", "+++"]),
                 ("eight corners", "every corner of the targets' box", sorted(box))]
        groups = [None]
    else:
        return []
    return [(name, what, with_references(scene, {pid: [corners[pid][key] for key in keys] for pid in groups}))
            for name, what, keys in kinds]


def with_references(scene: Scene, placed: dict[str | None, list[np.ndarray]]) -> Scene:
    """``scene`` with the references of each plane (None: off the planes) at ``placed[plane]``:
    its own references move there in order, a position more than it has gets a new EPC, a
    reference more than the positions goes; planes not in ``placed`` keep theirs."""
    moved, extra, gone, taken = {}, [], set(), {t.epc for t in scene.tags}
    for pid, positions in placed.items():
        own = [r for r in scene.references if r.plane == pid]
        for i, at in enumerate(positions):
            if i < len(own):
                moved[own[i].epc] = np.array(at, dtype=float)
            else:
                like = own[0].epc if own else (scene.tags[0].epc if scene.tags else "E2000000000000000000")
                extra.append(Tag(_new_epc(like, i, taken), "reference", np.array(at, dtype=float), pid))
        gone |= {r.epc for r in own[len(positions):]}
    # in the scene's own order: the simulator draws each tag's gain in turn, so the targets
    # keep theirs and the layouts differ only where the references are
    tags = [dataclasses.replace(t, position_m=moved[t.epc]) if t.epc in moved else t
            for t in scene.tags if t.epc not in gone]
    return dataclasses.replace(scene, tags=tags + extra)


def _box_corners(scene: Scene) -> dict[str, np.ndarray] | None:
    """The eight corners (keys like ``"+-+"``: the sign of x, y, z) of the box references can
    go in: the shelf that holds most targets, inset by ``REFERENCE_INSET_M``, else the targets'
    own bounding box; None without two targets."""
    pts = np.array([t.position_m for t in scene.targets if t.position_m is not None]).reshape(-1, 3)
    if len(pts) < 2:
        return None
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    best = 0
    for shelf in scene.shelves:
        half = 0.5 * np.asarray(shelf.size_m, dtype=float)
        inside = int(np.all(np.abs(pts - shelf.center_m) <= half + 1e-6, axis=1).sum())
        if inside > best and abs(shelf.yaw_rad) < 1e-9:  # an axis-aligned rack
            best = inside
            lo, hi = shelf.center_m - half + REFERENCE_INSET_M, shelf.center_m + half - REFERENCE_INSET_M
    ends = (lo, hi)
    return {f"{sx}{sy}{sz}": np.array([ends[sx == "+"][0], ends[sy == "+"][1], ends[sz == "+"][2]])
            for sx in "-+" for sy in "-+" for sz in "-+"}


def _antenna_frame(scene: Scene):
    """The targets (n, 3) and, per antenna id, the unit horizontal direction to its own
    targets (the ones nearest to it), None where they are all around it."""
    pts = np.array([t.position_m for t in scene.targets if t.position_m is not None]).reshape(-1, 3)
    if not len(pts) or not scene.antennas:
        return pts, {}
    towards = {}
    ants = np.array([a.position_m for a in scene.antennas])
    nearest = np.argmin(np.linalg.norm(pts[:, None, :2] - ants[None, :, :2], axis=2), axis=1)
    for k, a in enumerate(scene.antennas):
        own = pts[nearest == k] if np.any(nearest == k) else pts
        d = own[:, :2].mean(axis=0) - a.position_m[:2]
        towards[a.id] = np.r_[d / np.linalg.norm(d), 0.0] if np.linalg.norm(d) > 0.3 else None
    return pts, towards


def moved_antennas(scene: Scene, up_m: float = 0.0, closer_m: float = 0.0, left_m: float = 0.0
                   ) -> Scene | None:
    """Every antenna ``up_m`` higher, ``closer_m`` closer to its own targets and ``left_m`` to
    the left as it faces them (negative: lower, farther, right); None if one would be on the
    floor (under 20 cm), inside the targets (within 30 cm of one), or has no side to move to."""
    pts, towards = _antenna_frame(scene)
    if not towards:
        return None
    ants = []
    for a in scene.antennas:
        if (closer_m or left_m) and towards[a.id] is None:
            return None
        p = a.position_m + np.array([0.0, 0.0, up_m])
        if closer_m or left_m:
            p = p + closer_m * towards[a.id] + left_m * np.cross([0.0, 0.0, 1.0], towards[a.id])
        if p[2] < 0.2 or np.min(np.linalg.norm(pts[:, :2] - p[:2], axis=1)) < 0.3:
            return None
        ants.append(dataclasses.replace(a, position_m=p))
    return dataclasses.replace(scene, antennas=ants)


def half_sweeps(scene: Scene, margin_rad: float = math.radians(10.0)) -> Scene | None:
    """Every spin turned into a 180° sweep centred on the scene's tags as its antenna sees
    them (each antenna must read every tag: 3-D needs two), in the same time (so twice the
    reads per degree); None where they span more than 180° less ``margin_rad`` on each side,
    or a spin already sweeps 180° or less."""
    pts = np.array([t.position_m for t in scene.tags if t.position_m is not None]).reshape(-1, 3)
    spins = []
    for spin in scene.spins:
        if spin.sweep_rad <= math.pi + 1e-9 or not len(pts):
            return None
        ant = scene.antenna(spin.antenna)
        bearings = np.arctan2(pts[:, 1] - ant.position_m[1], pts[:, 0] - ant.position_m[0])
        centre = math.atan2(np.sin(bearings).mean(), np.cos(bearings).mean())
        off = (bearings - centre + math.pi) % (2 * math.pi) - math.pi
        if np.max(np.abs(off)) > math.pi / 2 - margin_rad:
            return None
        start = centre - spin.direction * math.pi / 2
        spins.append(dataclasses.replace(spin, start_azimuth_rad=start, sweep_rad=math.pi))
    return dataclasses.replace(scene, spins=spins)


def antenna_layouts(scene: Scene, step_m: float = ANTENNA_STEP_M) -> list[tuple[str, str, Scene]]:
    """The antennas moved (module docstring, 4): ``step_m`` lower and higher, and, where an
    antenna's targets lie to one side of it, ``step_m`` closer to them and farther away
    (the U-shape of Shen §6.4). Every antenna moves at once, each towards its own targets."""
    step = f"{100 * step_m:.0f} cm"
    out = [(f"{step} lower", f"the antennas {step} lower", moved_antennas(scene, up_m=-step_m)),
           (f"{step} higher", f"the antennas {step} higher", moved_antennas(scene, up_m=step_m)),
           (f"{step} closer", f"the antennas {step} closer to their targets",
            moved_antennas(scene, closer_m=step_m)),
           (f"{step} farther", f"the antennas {step} farther from their targets",
            moved_antennas(scene, closer_m=-step_m))]
    return [o for o in out if o[2] is not None]


def antenna_search(scene: Scene, params, base: LayoutPlan, steps_m=ANTENNA_SEARCH_M) -> list[LayoutPlan]:
    """The antennas on a grid of heights and distances to their targets (``steps_m`` each
    way, every antenna at once), sideways along the shelf by the same steps, and the 180°
    sweep (`half_sweeps`) where the layout is one-sided, here and at the grid's best; each
    quick-forecast (`quick`), best first."""
    def name(up: float, closer: float, left: float = 0.0) -> str:
        words = [f"{abs(100 * up):.0f} cm {'higher' if up > 0 else 'lower'}"] if up else []
        words += [f"{abs(100 * closer):.0f} cm {'closer' if closer > 0 else 'farther'}"] if closer else []
        words += [f"{abs(100 * left):.0f} cm {'left' if left > 0 else 'right'}"] if left else []
        return ", ".join(words)

    out = []
    moves = [(up, closer, 0.0) for up in steps_m for closer in steps_m]
    moves += [(0.0, 0.0, left) for left in steps_m]
    for up, closer, left in moves:
        if not (up or closer or left):
            continue
        other = moved_antennas(scene, up, closer, left)
        if other is not None:
            label = name(up, closer, left)
            out.append(quick(base, other, params, f"antennas {label}", f"the antennas {label} (than now)"))
    out.sort(key=rank)
    for where, what in [(scene, "here"), *((o.scene, o.name) for o in out[:1])]:
        half = half_sweeps(where)
        if half is not None:
            label = "180° sweep" + ("" if what == "here" else f", {what}")
            out.append(quick(base, half, params, label, f"a 180° sweep centred on the tags in the same spin "
                             f"time ({what})"))
    out.sort(key=rank)
    return out


def _new_epc(like: str, i: int, taken: set[str]) -> str:
    """An EPC not in ``taken`` (which it joins), in the style of ``like`` (same length, hex)."""
    n = int(like, 16) if like and all(c in "0123456789abcdefABCDEF" for c in like) else 0
    width = len(like)
    k = 1
    while True:
        epc = f"{(n + 0xF00 + i * 0x10 + k) % (16 ** width):0{width}X}"
        if epc not in taken:
            taken.add(epc)
            return epc
        k += 1


# ---------------------------------------------------------------------------- quick forecast and search


def model_coverage(model, references=None) -> dict[str, dict[str, Coverage]]:
    """Per target EPC and spin id, the coverage of a `antspin.sim.layout_error.LayoutModel`
    (expected reads, degrees read, forward margin): `coverage` without a simulation. With
    ``references``, of the references instead: True for the model's own, or indices as
    `LayoutModel.errors` takes them (keyed by position index for candidates)."""
    out: dict[str, dict[str, Coverage]] = {}
    if references is None:
        which = model.targets
    elif references is True:
        which = [k for k in range(len(model.tags)) if model.own_references[k]]
    else:
        which = list(references)
    for k in which:
        key = model.tags[k].epc if k < len(model.tags) else f"candidate {k - len(model.tags)}"
        out[key] = {spin.id: Coverage(int(round(float(s.spin_reads[k]))), float(s.read_span_deg[k]),
                                      float(s.margin_db[k])) for spin, s in model.spins}
    return out


def quick(base: LayoutPlan, scene: Scene, params, name: str = "current",
          description: str = "the scene as given", model=None, references=None) -> LayoutPlan:
    """A forecast in milliseconds, for a drag in the studio and to screen a search: each
    target's error in ``scene`` from the layout model (`antspin.sim.layout_error`: the
    expected noise floor and the nominal world's multipath bias, calibration included),
    times the ratio ``base`` (a Monte Carlo forecast of the same targets) measured between
    its own error and the model's. So a layout unchanged forecasts exactly ``base``, and a
    change moves each target by what the physics says it moves; a target ``base`` has no
    ratio for takes the median ratio. ``model``/``references``: a prebuilt
    `LayoutModel` and the references chosen in it (`reference_search`)."""
    from .sim.layout_error import LayoutModel

    model = model if model is not None else LayoutModel(scene, params)
    errors = model.errors(references)
    cov = model_coverage(model)
    ratios = {t.epc: t.mean_m / t.model_m for t in base.targets
              if t.model_m and math.isfinite(t.mean_m) and math.isfinite(t.model_m)}
    typical = float(np.median(list(ratios.values()))) if ratios else 1.0
    old = {t.epc: t for t in base.targets}
    targets = []
    for tag in (t for t in scene.targets if t.position_m is not None):
        e = errors.get(tag.epc)
        was = old.get(tag.epc)
        rms = e.rms_m if e is not None else None
        never = was is not None and not math.isfinite(was.mean_m)  # not located in any world: still not
        mean = ratios.get(tag.epc, typical) * rms if rms is not None and not never else math.nan
        tail = (was.p90_m / was.mean_m if was is not None and was.mean_m > 0 and math.isfinite(was.p90_m)
                else 1.0)
        located = was.located if was is not None else 1.0
        targets.append(TargetPlan(tag.epc, tag.position_m, tag.plane, mean, tail * mean,
                                  located if math.isfinite(mean) else 0.0,
                                  e.bound_m if e is not None else None, cov.get(tag.epc, {}), model_m=rms))
    means = np.array([t.mean_m for t in targets])
    weights = np.array([t.located for t in targets])  # as `evaluate` averages every (target, world) error
    ok = np.isfinite(means) & (weights > 0)
    scale = base.p90_m / base.mean_m if base.mean_m > 0 and math.isfinite(base.p90_m) else 1.0
    mean = float(np.average(means[ok], weights=weights[ok])) if ok.any() else math.nan
    located = float(np.mean([t.located for t in targets])) if targets else 0.0
    layout = LayoutPlan(name, description, scene, targets, mean, scale * mean, math.nan, located=located,
                        kind="quick", reference_coverage=model_coverage(
                            model, True if references is None else references))
    risks(scene, layout, params)
    return layout


def _reference_candidates(scene: Scene):
    """Where references could go, per group of the scene's references (module docstring, 4):
    on a plane, a 3 x 3 grid over its face (`_face_extent`: corners, edge middles, centre);
    off the planes, the rack's eight corners (`_box_corners`). {group: (positions (C, 3), how
    many the scene has there)}."""
    out = {}
    for pid in sorted({r.plane for r in scene.references if r.plane is not None}):
        extent = _face_extent(scene, pid)
        if extent is None:
            continue
        (u0, u1, v0, v1), base, along, up = extent
        grid = [base + cu * along + cv * up
                for cv in (v0, (v0 + v1) / 2, v1) for cu in (u0, (u0 + u1) / 2, u1)]
        out[pid] = (np.array(grid), sum(r.plane == pid for r in scene.references))
    loose = [r for r in scene.references if r.plane is None]
    if loose:
        box = _box_corners(scene)
        if box is not None:
            out[None] = (np.array([box[k] for k in sorted(box)]), len(loose))
    return out


def reference_search(scene: Scene, params, base: LayoutPlan, limit: int = 400) -> list[LayoutPlan]:
    """Every placement of the scene's references among `_reference_candidates` (as many on
    each plane as it has now, the same choice of grid cells on every plane), quick-forecast
    (`quick`) from one layout model, best first. At most ``limit`` placements."""
    import itertools

    from .sim.layout_error import LayoutModel

    cand = _reference_candidates(scene)
    if not cand:
        return []
    groups = sorted(cand, key=str)
    sizes = {len(cand[g][0]) for g in groups}
    if len(sizes) != 1:
        return []
    n_cells = sizes.pop()
    counts = {cand[g][1] for g in groups}
    if len(counts) != 1:
        return []
    count = counts.pop()
    choices = list(itertools.islice(itertools.combinations(range(n_cells), count), limit))
    positions = np.vstack([cand[g][0] for g in groups])
    planes = [g for g in groups for _ in range(n_cells)]
    # the scene's tags, and every candidate; the chosen ones become the references. The
    # scene's own references stay as tags sharing the read rate (as many as are chosen)
    model = LayoutModel(scene, params, positions, planes)
    out = []
    kept = [k for k, t in enumerate(model.tags) if t.role == "reference" and t.plane not in cand]
    for choice in choices:  # a plane not searched keeps its references
        idx = kept + [len(model.tags) + gi * n_cells + c for gi in range(len(groups)) for c in choice]
        placed = {g: [cand[g][0][c] for c in choice] for g in groups}
        where = ", ".join(_cell_name(c, n_cells) for c in choice)
        other = with_references(scene, placed)
        out.append(quick(base, other, params, f"references at {where}",
                         f"the references at the face's {where}", model=model, references=idx))
    out.sort(key=rank)
    return out


def _cell_name(cell: int, n_cells: int) -> str:
    """A candidate's name: a cell of a face's 3 x 3 grid, or a rack corner (`_box_corners`'
    keys, sorted: the signs of x, y, z)."""
    if n_cells == 9:
        return ("bottom-left", "bottom", "bottom-right", "left", "centre", "right", "top-left", "top",
                "top-right")[cell]
    sx, sy, sz = sorted(f"{x}{y}{z}" for x in "-+" for y in "-+" for z in "-+")[cell]
    return f"({'−' if sx == '-' else '+'}x {'−' if sy == '-' else '+'}y {'bottom' if sz == '-' else 'top'})"


def rank(layout: LayoutPlan) -> tuple[float, float]:
    """How layouts are ranked: first by the share of targets located (a layout that loses
    the hard ones must not look better for it), then by the mean error."""
    return (-round(layout.located, 3), layout.mean_m if math.isfinite(layout.mean_m) else math.inf)


def _layout_key(scene: Scene) -> tuple:
    """What tells two layouts apart: the references, antennas and spins, to the millimetre
    and milliradian."""
    refs = tuple(sorted((str(r.plane), *np.round(r.position_m, 3)) for r in scene.references))
    ants = tuple(tuple(np.round(x.position_m, 3)) for x in scene.antennas)
    spins = tuple((round(s.start_azimuth_rad, 3), round(s.sweep_rad, 3)) for s in scene.spins)
    return refs, ants, spins


def same_antennas(a: Scene, b: Scene) -> bool:
    """Whether layout ``a`` keeps ``b``'s antennas and spins (only its references moved): its
    nominal capture, coverage and bound are then ``b``'s (`evaluate`'s ``like``)."""
    return a.antennas is b.antennas and a.spins is b.spins


def plan(scene: Scene, params, worlds: int = 2, seed: int = 0, method: str = "fused",
         alternatives: bool = True, antennas: bool = True, verify: int = VERIFY) -> Plan:
    """The scene's forecast (`evaluate`) and, with ``alternatives``, a search: the named
    `reference_layouts`, every `reference_search` placement and, with ``antennas``, the
    `antenna_layouts` and the `antenna_search` grid, all quick-forecast from the current
    layout's Monte Carlo (`quick`); the best ``verify`` of them that differ are then
    forecast by Monte Carlo on the same worlds (`evaluate`) and ranked with the current
    layout. The screened ones stay in ``Plan.screened``, best first."""
    t0 = time.perf_counter()
    current = evaluate(scene, params, worlds, seed, method)
    screened: list[LayoutPlan] = []
    verified: list[LayoutPlan] = []
    if alternatives:
        layouts = reference_layouts(scene) + (antenna_layouts(scene) if antennas else [])
        named = [quick(current, other, params, name, what) for name, what, other in layouts]
        searched = reference_search(scene, params, current) + (antenna_search(scene, params, current)
                                                                if antennas else [])
        seen = {_layout_key(scene)}
        for lay in named + searched:  # a layout found twice keeps its name
            key = _layout_key(lay.scene)
            if key not in seen:
                seen.add(key)
                screened.append(lay)
        screened.sort(key=rank)
        for lay in screened[:verify]:
            mc = evaluate(lay.scene, params, worlds, seed, method, lay.name, lay.description,
                          like=current if same_antennas(lay.scene, scene) else None)
            mc.quick_m = lay.mean_m
            verified.append(mc)
    verified.sort(key=rank)
    return Plan(scene, method, worlds, current, verified, time.perf_counter() - t0, screened)


__all__ = ["Coverage", "LayoutPlan", "Plan", "TargetPlan", "antenna_layouts", "antenna_search", "coverage",
           "evaluate", "half_sweeps", "model_coverage", "moved_antennas", "plan", "quick",
           "reference_layouts", "reference_search", "risks", "same_antennas", "with_references"]
