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
    alternatives: list[LayoutPlan]
    seconds: float

    @property
    def best(self) -> LayoutPlan:
        return min([self.current, *self.alternatives], key=rank)

    def to_json(self) -> dict:
        """The plan as plain data (metres, dB, degrees), for tools: every layout with its
        forecast, references, antennas and risks, and each target of the current one."""
        def num(x):
            return None if x is None or not math.isfinite(x) else round(float(x), 4)

        def vec(v):
            return None if v is None else [round(float(c), 4) for c in v]

        def layout(lay: LayoutPlan, targets: bool) -> dict:
            doc = {"name": lay.name, "description": lay.description, "mean_error_m": num(lay.mean_m),
                   "p90_error_m": num(lay.p90_m), "standard_error_m": num(lay.spread_m), "risks": lay.risks,
                   "references": [{"epc": r.epc, "plane": r.plane, "position_m": vec(r.position_m)}
                                  for r in lay.references],
                   "antennas": [{"id": a.id, "position_m": vec(a.position_m)} for a in lay.antennas]}
            if targets:
                doc["targets"] = [{
                    "epc": t.epc, "plane": t.plane, "position_m": vec(t.position_m),
                    "mean_error_m": num(t.mean_m), "p90_error_m": num(t.p90_m), "located": num(t.located),
                    "bound_m": num(t.bound_m), "risks": t.risks,
                    "coverage": {sid: {"reads": c.reads, "read_span_deg": num(c.read_span_deg),
                                       "margin_db": num(c.margin_db)} for sid, c in t.coverage.items()},
                } for t in lay.targets]
            return doc

        return {"format": "antspin-plan", "version": 1, "method": self.method, "worlds": self.worlds,
                "seconds": num(self.seconds), "current": layout(self.current, True),
                "alternatives": [layout(lay, False) for lay in self.alternatives],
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

    placed = [t for t in scene.targets if t.position_m is not None]  # a recorded capture may not say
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
        if got:
            world_means.append(float(np.mean([e for _, e in got])))
    targets = []
    for tag in placed:
        e = np.array(errors[tag.epc])
        targets.append(TargetPlan(tag.epc, tag.position_m, tag.plane,
                                  float(e.mean()) if e.size else math.nan,
                                  float(np.percentile(e, 90)) if e.size else math.nan,
                                  e.size / max(worlds, 1), bounds.get(tag.epc), cov.get(tag.epc, {})))
    all_e = np.array([e for v in errors.values() for e in v])
    located = all_e.size / max(len(placed) * worlds, 1)
    layout = LayoutPlan(name, description, scene, targets,
                        float(all_e.mean()) if all_e.size else math.nan,
                        float(np.percentile(all_e, 90)) if all_e.size else math.nan,
                        float(np.std(world_means, ddof=1) / math.sqrt(len(world_means)))
                        if len(world_means) > 1 else math.nan, located=located)
    risks(scene, layout)
    return layout


def risks(scene: Scene, layout: LayoutPlan) -> None:
    """Fill in ``layout``'s risks and each target's (module docstring, 3)."""
    pos = np.array([t.position_m for t in layout.targets], dtype=float).reshape(-1, 3)
    located = [t.mean_m for t in layout.targets if math.isfinite(t.mean_m)]
    median = float(np.median(located)) if located else math.nan
    for k, t in enumerate(layout.targets):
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


def _plane_frame(scene: Scene, plane_id: str) -> tuple[np.ndarray, np.ndarray]:
    n = np.asarray(scene.plane(plane_id).normal, dtype=float)
    n = n / np.linalg.norm(n)
    along = np.cross([0.0, 0.0, 1.0], n)
    along = along / np.linalg.norm(along) if np.linalg.norm(along) > 1e-9 else np.array([1.0, 0.0, 0.0])
    return along, np.cross(n, along)


def _face_extent(scene: Scene, plane_id: str):
    """Where a reference can go on a plane: the face of the shelf that lies on it, inset by
    ``REFERENCE_INSET_M``, else the targets' extent widened by one pitch. ((u0, u1, v0, v1),
    the plane's offset, its along and up axes), or None with fewer than two targets on it."""
    along, up = _plane_frame(scene, plane_id)
    plane = scene.plane(plane_id)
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
    out = []
    for name, what, keys in kinds:
        moved, extra, gone, taken = {}, [], set(), {t.epc for t in scene.tags}
        for pid in groups:
            own = [r for r in scene.references if r.plane == pid]
            for i, key in enumerate(keys):
                at = corners[pid][key].copy()
                if i < len(own):
                    moved[own[i].epc] = at
                else:
                    extra.append(Tag(_new_epc(own[0].epc, i, taken), "reference", at, pid))
            gone |= {r.epc for r in own[len(keys):]}
        # in the scene's own order: the simulator draws each tag's gain in turn, so the
        # targets keep theirs and the layouts differ only where the references are
        tags = [dataclasses.replace(t, position_m=moved[t.epc]) if t.epc in moved else t
                for t in scene.tags if t.epc not in gone]
        out.append((name, what, dataclasses.replace(scene, tags=tags + extra)))
    return out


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


def antenna_layouts(scene: Scene, step_m: float = ANTENNA_STEP_M) -> list[tuple[str, str, Scene]]:
    """The antennas moved (module docstring, 4): ``step_m`` lower and higher, and, where an
    antenna's targets lie to one side of it, ``step_m`` closer to them and farther away
    (the U-shape of Shen §6.4). Every antenna moves at once, each towards its own targets."""
    pts = np.array([t.position_m for t in scene.targets if t.position_m is not None]).reshape(-1, 3)
    if not len(pts) or not scene.antennas:
        return []
    towards = {}
    ants = np.array([a.position_m for a in scene.antennas])
    nearest = np.argmin(np.linalg.norm(pts[:, None, :2] - ants[None, :, :2], axis=2), axis=1)
    for k, a in enumerate(scene.antennas):
        own = pts[nearest == k] if np.any(nearest == k) else pts  # the targets nearest to it
        d = own[:, :2].mean(axis=0) - a.position_m[:2]
        towards[a.id] = np.r_[d / np.linalg.norm(d), 0.0] if np.linalg.norm(d) > 0.3 else None

    def moved(name: str, what: str, offset) -> tuple[str, str, Scene] | None:
        ants = []
        for a in scene.antennas:
            off = offset(a)
            if off is None:
                return None
            p = a.position_m + off
            if p[2] < 0.2 or np.min(np.linalg.norm(pts[:, :2] - p[:2], axis=1)) < 0.3:
                return None  # on the floor, or in the shelf
            ants.append(dataclasses.replace(a, position_m=p))
        return name, what, dataclasses.replace(scene, antennas=ants)

    step = f"{100 * step_m:.0f} cm"
    out = [moved(f"{step} lower", f"the antennas {step} lower", lambda a: np.array([0.0, 0.0, -step_m])),
           moved(f"{step} higher", f"the antennas {step} higher", lambda a: np.array([0.0, 0.0, step_m])),
           moved(f"{step} closer", f"the antennas {step} closer to their targets",
                 lambda a: None if towards[a.id] is None else step_m * towards[a.id]),
           moved(f"{step} farther", f"the antennas {step} farther from their targets",
                 lambda a: None if towards[a.id] is None else -step_m * towards[a.id])]
    return [o for o in out if o is not None]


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


def rank(layout: LayoutPlan) -> tuple[float, float]:
    """How layouts are ranked: first by the share of targets located (a layout that loses
    the hard ones must not look better for it), then by the mean error."""
    return (-round(layout.located, 3), layout.mean_m if math.isfinite(layout.mean_m) else math.inf)


def plan(scene: Scene, params, worlds: int = 2, seed: int = 0, method: str = "fused",
         alternatives: bool = True, antennas: bool = False) -> Plan:
    """The scene's forecast and, with ``alternatives``, every `reference_layouts` one on the
    same worlds, best first; with ``antennas`` the `antenna_layouts` too (their coverage and
    bound are their own: the antennas move)."""
    t0 = time.perf_counter()
    current = evaluate(scene, params, worlds, seed, method)
    alts = []
    if alternatives:
        for name, what, other in reference_layouts(scene):
            alts.append(evaluate(other, params, worlds, seed, method, name, what, like=current))
    if antennas:
        for name, what, other in antenna_layouts(scene):
            alts.append(evaluate(other, params, worlds, seed, method, name, what))
    alts.sort(key=rank)
    return Plan(scene, method, worlds, current, alts, time.perf_counter() - t0)


__all__ = ["Coverage", "LayoutPlan", "Plan", "TargetPlan", "antenna_layouts", "coverage", "evaluate", "plan",
           "reference_layouts", "risks"]
