"""What both viewers draw, computed once with numpy: no Rerun or Viser in here.

- `beam_lobe`: the antenna's one-way power pattern cos^q(az) cos^q(el) as a surface
  (radius proportional to the linear gain; q from the beamwidth, default 70 deg).
- `antenna_track`: each antenna's boresight azimuth over the capture clock.
- `quality` / `QUALITY`: the colour class of a located tag (by error where ground truth
  is known, by flags where not); `IMPLAUSIBLE` / `implausible_label`: the outline colour
  and words of a tag located where no tag can be.
- `reveal_time_s`: when the beam has passed a tag (its estimate appears then).
- `bearing_rays`: each tag's bearing from each spin, as line segments.
- `traces`: each tag's RSSI trace in each spin with the §5.2 fit, ready to plot (in
  `traces.py`, re-exported here).
- `tag_report`: the numbers and flags of one tag, as Markdown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from antspin.capture import Capture
from antspin.estimate import Estimates, SpinEstimate, TagEstimate
from antspin.pattern import cos_exponent
from antspin.plausibility import LABELS as IMPLAUSIBLE_LABELS
from antspin.plausibility import implausible_text
from antspin.scene import Antenna, Scene

from .traces import Trace, raw_traces, reference_traces, spin_read_index, spin_trace, traces  # noqa: F401 - re-exported

DEFAULT_BEAMWIDTH_DEG = 70.0

# Error classes (metres) and colours.
GOOD_M = 0.10
FAIR_M = 0.25
QUALITY = {
    "good": ((46, 204, 113), f"error < {GOOD_M * 100:.0f} cm"),
    "fair": ((241, 196, 15), f"error {GOOD_M * 100:.0f}-{FAIR_M * 100:.0f} cm"),
    "poor": ((231, 76, 60), f"error > {FAIR_M * 100:.0f} cm"),
    "ok": ((26, 188, 156), "located, no ground truth, no flags (or quality >= 0.5)"),
    "flagged": ((230, 126, 34), "located with flags, no ground truth (or quality 0.1-0.5)"),
    "doubtful": ((192, 57, 43), "located, no ground truth, quality < 0.1: do not trust it"),
    "failed": ((160, 60, 60), "not located"),
    # Not a class `quality` returns: an implausible tag keeps its quality colour and is
    # outlined in this one.
    "implausible": ((255, 0, 255), "implausible: below the floor, outside the scene or a clamped "
                                   "height (drawn where estimated)"),
}
#: Quality scores (`TagEstimate.quality`, 0-1) at which a tag without ground truth is drawn
#: ok, flagged or doubtful
QUALITY_OK, QUALITY_DOUBTFUL = 0.5, 0.1
#: The outline colour of a located tag whose position is implausible
#: (`antspin.estimate.TagEstimate.implausible`; the flags are `antspin.estimate.IMPLAUSIBLE`).
IMPLAUSIBLE = QUALITY["implausible"][0]
#: Half the edge of the outline box drawn around an implausible tag (a tag's point is 3.2 cm).
IMPLAUSIBLE_HALF_M = 0.06
REFERENCE = (120, 130, 255)
TRUTH = (235, 235, 235)
BEAM = (64, 170, 255)
RAY = (110, 190, 255)
ERROR_LINE = (255, 110, 110)
READ_FLASH = (255, 230, 90)

# Trace colours.
TRACE = {
    "rssi": (140, 140, 150),
    "kept": (90, 170, 255),
    "denoised": (255, 165, 40),
    "fit": (255, 70, 170),
    "peak": (255, 60, 60),
    "corrected": (60, 220, 120),
    "window": (120, 120, 130),
    "zone": (0, 200, 220),
    "theta_max": (255, 230, 60),
}


def beamwidth_rad(antenna: Antenna) -> float:
    return antenna.beamwidth_rad or math.radians(DEFAULT_BEAMWIDTH_DEG)


def beam_lobe(beamwidth: float, length_m: float, n_off: int = 28, n_roll: int = 48
              ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of the lobe r = L cos^q(az) cos^q(el), boresight +x, apex at 0.

    Directions are swept by their angle off boresight (0..90 deg) and roll about it; the
    radius is the linear one-way power gain, so the lobe is half as long at +-beamwidth/2.
    """
    q = cos_exponent(beamwidth)
    off = np.linspace(0, math.pi / 2, n_off) ** 1.0
    roll = np.linspace(0, 2 * math.pi, n_roll, endpoint=False)
    o, r = np.meshgrid(off, roll, indexing="ij")
    d = np.stack([np.cos(o), np.sin(o) * np.cos(r), np.sin(o) * np.sin(r)], axis=-1)
    az = np.arctan2(d[..., 1], d[..., 0])
    el = np.arcsin(np.clip(d[..., 2], -1, 1))
    gain = (np.clip(np.cos(az), 0, 1) ** q) * (np.clip(np.cos(el), 0, 1) ** q)
    v = (d * (length_m * gain)[..., None]).reshape(-1, 3)
    faces = []
    for i in range(n_off - 1):
        for j in range(n_roll):
            a, b = i * n_roll + j, i * n_roll + (j + 1) % n_roll
            c, e = a + n_roll, b + n_roll
            faces += [[a, c, b], [b, c, e]]
    return v.astype(np.float32), np.array(faces, dtype=np.uint32)


def beam_outline(beamwidth: float, length_m: float, n: int = 64) -> list[np.ndarray]:
    """The lobe's outline in its horizontal cut, the boresight, and the -3 dB edges
    (+-beamwidth/2, where the lobe is half as long)."""
    q = cos_exponent(beamwidth)
    a = np.linspace(-math.pi / 2, math.pi / 2, n)
    r = length_m * np.cos(a) ** q
    horiz = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], axis=1)
    h = beamwidth / 2
    edges = [np.array([[0, 0, 0], [0.5 * length_m * math.cos(h), s * 0.5 * length_m * math.sin(h), 0]])
             for s in (-1, 1)]
    return [horiz, np.array([[0, 0, 0], [length_m, 0, 0]], dtype=float), *edges]


def lobe_length_m(scene: Scene) -> float:
    """Reaching about as far as the tags: 0.9 x the median antenna-to-tag distance (0.5..3 m)."""
    d = [np.linalg.norm(t.position_m - a.position_m) for a in scene.antennas for t in scene.tags
         if t.position_m is not None]
    return float(np.clip(0.9 * np.median(d), 0.5, 3.0)) if d else 1.0


def capture_span_s(capture: Capture) -> tuple[float, float]:
    spins = capture.scene.spins
    lo = min([s.t_start_s for s in spins] + ([float(capture.reads.t_s[0])] if len(capture.reads) else []))
    hi = max([s.t_end_s for s in spins] + ([float(capture.reads.t_s[-1])] if len(capture.reads) else []))
    return lo, hi


def antenna_track(capture: Capture, antenna_id: str, dt_s: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Times and boresight azimuths (rad, unwrapped) of one antenna over its spins.

    Sampled every ``dt_s`` inside each spin, with one sample at the capture's start so the
    antenna points at its first spin's start azimuth before that spin begins.
    """
    spins = sorted((s for s in capture.scene.spins if s.antenna == antenna_id), key=lambda s: s.t_start_s)
    if not spins:
        return np.zeros(1), np.zeros(1)
    lo, _ = capture_span_s(capture)
    ts, azs = [], []
    for s in spins:
        rot = capture.rotation(s)
        n = max(2, int(math.ceil(s.duration_s / dt_s)) + 1)
        t = np.linspace(s.t_start_s, s.t_end_s, n)
        ts.append(t)
        azs.append(np.asarray(rot.azimuth_rad(t), dtype=float))
    t = np.concatenate(ts)
    az = np.concatenate(azs)
    if lo < t[0]:
        t, az = np.concatenate([[lo], t]), np.concatenate([[az[0]], az])
    return t, az


def yaw_quaternions(az_rad: np.ndarray) -> np.ndarray:
    """(n, 4) xyzw quaternions of rotations by ``az_rad`` about +z."""
    half = np.asarray(az_rad, dtype=float) / 2
    return np.stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)], axis=1)


# ---------------------------------------------------------------------------- tags


def quality(tag: TagEstimate) -> str:
    """The colour class of a tag: good/fair/poor by error, ok/flagged without truth, failed."""
    if not tag.located:
        return "failed"
    err = tag.error_m
    if err is not None:
        return "good" if err < GOOD_M else ("fair" if err < FAIR_M else "poor")
    if tag.quality is not None:  # the method scored itself (fused): trust the score
        if tag.quality >= QUALITY_OK:
            return "ok"
        return "flagged" if tag.quality >= QUALITY_DOUBTFUL else "doubtful"
    return "flagged" if tag.flags else "ok"


#: Standard deviations along each principal axis that hold 95 % of a Gaussian error:
#: sqrt(chi-square 95 % quantile) with 2 degrees of freedom (a tag on its plane), 3 in 3-D.
SIGMAS_95 = {2: 2.4477, 3: 2.7955}


def ellipsoids_95(tags: list[TagEstimate], min_half_m: float = 0.002) -> tuple[np.ndarray, np.ndarray]:
    """Each tag's 95 % error ellipsoid (tags with a covariance): half-sizes along the
    principal axes (at least ``min_half_m``, so a flat 2-D covariance shows as a disc) and
    the axes as rotation matrices (columns, right-handed), (n, 3) and (n, 3, 3)."""
    cov = np.array([t.covariance_m2 for t in tags], dtype=float).reshape(-1, 3, 3)
    values, vectors = np.linalg.eigh((cov + np.swapaxes(cov, 1, 2)) / 2)
    sig = np.array([SIGMAS_95[2 if t.plane is not None else 3] for t in tags])[:, None]
    half = np.maximum(sig * np.sqrt(np.clip(values, 0.0, None)), min_half_m)
    flip = np.linalg.det(vectors) < 0
    vectors[flip, :, 0] *= -1
    return half, vectors


def quality_color(tag: TagEstimate) -> tuple[int, int, int]:
    return QUALITY[quality(tag)][0]


def implausible_label(tag: TagEstimate) -> str:
    """What is wrong with a located tag's position, in words ('below floor, height clamped'),
    '' when nothing is: the label of its `IMPLAUSIBLE` outline."""
    return ", ".join(IMPLAUSIBLE_LABELS[f] for f in tag.implausible_flags) if tag.implausible else ""


def short_epc(epc: str) -> str:
    return epc[-4:]


def tag_names(scene: Scene) -> dict[str, str]:
    """Short display names: the last 4 hex digits of the EPC, longer where two tags of the same
    role on the same plane share them (the full EPC is in each tag's panel)."""
    groups: dict[tuple, list[str]] = {}
    for t in scene.tags:
        groups.setdefault((t.role, t.plane), []).append(t.epc)
    names = {}
    for epcs in groups.values():
        for n in range(4, 33):
            cut = {e: e[-n:] for e in epcs}
            if len(set(cut.values())) == len(cut):
                break
        names.update(cut)
    return names


def _spin_reveal_s(capture: Capture, est: SpinEstimate) -> float:
    """When the beam has passed the tag in this spin: the end of its §5.2 window (the fit's
    data is then complete), else 15 deg past its peak, else the spin's end."""
    spin = capture.scene.spin(est.spin)
    fit = est.fit
    if fit is not None and all(math.isfinite(w) for w in fit.window_s):
        lo, t = fit.window_s  # unwrapped times: a window wholly past t_end is one turn on
        if spin.is_full_turn and lo > spin.t_end_s:
            t -= spin.duration_s
    elif est.peak_t_s is not None:
        t = est.peak_t_s + math.radians(15.0) / spin.rate_rad_s
    else:
        t = spin.t_end_s
    return float(min(max(t, spin.t_start_s), spin.t_end_s))


def reveal_time_s(capture: Capture, tag: TagEstimate) -> float:
    """When the beam has passed the tag in every spin that saw it (its estimate appears then)."""
    times = [_spin_reveal_s(capture, s) for s in tag.spins.values()]
    if not times:
        return capture_span_s(capture)[1]
    return float(max(times))


@dataclass
class Rays:
    """Bearing rays: horizontal from the antenna's phase centre along the bearing, as far as
    the estimate (the bearing gives the direction; the distance then gives the height)."""

    spin: list[str] = field(default_factory=list)
    epc: list[str] = field(default_factory=list)
    strips: list[np.ndarray] = field(default_factory=list)  # (2, 3): origin, end
    reveal_s: list[float] = field(default_factory=list)


def bearing_rays(capture: Capture, estimates: Estimates, include_references: bool = True) -> Rays:
    scene = capture.scene
    rays = Rays()
    tags = list(estimates.tags) + (list(estimates.references) if include_references else [])
    for tag in tags:
        reveal = reveal_time_s(capture, tag)
        for sid, est in tag.spins.items():
            if est.bearing_rad is None:
                continue
            spin = scene.spin(sid)
            ant = scene.antenna(spin.antenna)
            origin = ant.phase_centre_m(est.bearing_rad)
            u = np.array([math.cos(est.bearing_rad), math.sin(est.bearing_rad), 0.0])
            if tag.position_m is not None:
                reach = max(float(np.dot(tag.position_m - origin, u)), 0.05)
            else:
                reach = est.distance_m or lobe_length_m(scene)
            rays.spin.append(sid)
            rays.epc.append(tag.epc)
            rays.strips.append(np.stack([origin, origin + reach * u]))
            rays.reveal_s.append(reveal)
    return rays


# ---------------------------------------------------------------------------- words


def _cm(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.1f} cm"


def _vec_cm(v) -> str:
    return "–" if v is None else "(" + ", ".join(f"{100 * float(c):.1f}" for c in v) + ") cm"


def tag_report(tag: TagEstimate, method: str = "", pending: bool = False) -> str:
    """The numbers and flags of one tag, as Markdown (shown beside its trace). ``pending``:
    the spin is still running (or was stopped) and this tag is not located yet."""
    q = quality(tag)
    state = "**not located yet**" if pending else f"**{q}** ({QUALITY[q][1]})"
    if tag.role == "reference" and not tag.spins:
        state = "reference (known position)"
    lines = [f"### {tag.epc}", "",
             f"**{tag.role}**{' on plane ' + tag.plane if tag.plane else ''}"
             f"{' · method ' + method if method else ''} · {state}", "",
             f"- estimate: {_vec_cm(tag.position_m)}", f"- truth: {_vec_cm(tag.truth_m)}",
             f"- error: {_cm(tag.error_m)}"]
    if tag.quality is not None:
        lines.append(f"- quality: {tag.quality:.2f} (the method's own score, 0-1)")
    if tag.covariance_m2 is not None:
        half, _ = ellipsoids_95([tag])
        axes = " × ".join(f"{200 * h:.0f}" for h in sorted(half[0], reverse=True))
        lines.append(f"- 95 % ellipsoid: {axes} cm")
    for code in tag.flags:
        lines.append(f"- ⚠ `{code}`: {tag.reasons.get(code, '')}")
    for sid, s in tag.spins.items():
        parts = []
        if s.bearing_rad is not None:
            sd = s.details.get("bearing_sd_deg")
            parts.append(f"bearing {math.degrees(s.bearing_rad) % 360:.1f}°"
                         + (f" ± {sd:.1f}°" if sd else ""))
        if s.distance_m is not None:
            parts.append(f"distance {_cm(s.distance_m)}")
        if s.peak_t_s is not None:
            parts.append(f"peak {s.peak_t_s:.2f} s")
        if s.peak_rssi_dbm is not None:
            parts.append(f"{s.peak_rssi_dbm:.1f} dBm")
        d = s.details
        if "time_correction_s" in d:
            parts.append(f"Eq. 9 correction {d['time_correction_s']:+.2f} s")
        if "references" in d:
            parts.append("refs " + ", ".join(short_epc(e) for e in d["references"]))
        if "path_loss_exponent" in d:
            parts.append(f"n = {d['path_loss_exponent']:.2f}")
        if "phase_range_m" in d:  # fused
            rejected = len(d.get("phase_rejected_mhz", ()))
            parts.append(f"phase range {_cm(d['phase_range_m'])} ± {_cm(d.get('phase_range_sd_m'))} over "
                         f"{d.get('phase_carriers', '?')} carriers"
                         + (f" ({rejected} off the line)" if rejected else ""))
            ripple_m = d.get("phase_ripple_shift_m", 0.0)
            if abs(ripple_m) >= 0.01:
                parts.append(f"taking out the RSSI ripple's multipath moved it {100 * ripple_m:+.0f} cm")
            image_m = d.get("phase_image_shift_m", 0.0)
            if abs(image_m) >= 0.01:
                parts.append(f"its own image paths read it {100 * image_m:+.0f} cm, taken out")
        if d.get("lobe_bend_deg", 0.0) >= 0.5:  # fused: the scene's reflectors may bend the lobe
            parts.append(f"reflectors may bend the lobe {d['lobe_bend_deg']:.1f}° (in the bearing's ±)")
        if "multipath_gamma" in d:
            parts.append(f"references' image paths taken out (Γ {d['multipath_gamma']:+.2f})")
        elif "multipath_gamma_assumed" in d:
            parts.append(f"references' floor path taken out (Γ {d['multipath_gamma_assumed']:+.2f} assumed, "
                         "concrete's: the references could not fit it)")
        if "theta_e_deg" in d:
            parts.append(f"θ_in {d['theta_in_deg'] % 360:.1f}°, θ_out {d['theta_out_deg'] % 360:.1f}°, "
                         f"θ_e {d['theta_e_deg'] % 360:.1f}°")
        if s.fit is not None:
            parts.append(f"{int(s.fit.kept.sum())}/{s.fit.t_s.size} reads fitted")
        if s.flags:
            parts.append("flags " + ", ".join(s.flags))
        lines.append(f"- spin **{sid}**: " + "; ".join(parts))
    return "\n".join(lines)


def summary_line(estimates: Estimates, sep: str = " · ", max_error: bool = False) -> str:
    """'38 located, 2 not located, 3 implausible (below floor) · error mean ...' (the viewers;
    ``antspin locate``'s footer is the same with ``sep="; "`` and the max error)."""
    s = estimates.summary()
    out = f"{s['located']} located, {s['failed']} not located"
    if implausible := implausible_text(estimates):
        out += f", {implausible}"
    if "mean_error_m" in s:
        out += (f"{sep}error mean {100 * s['mean_error_m']:.1f} cm, "
                f"median {100 * s['median_error_m']:.1f} cm, p90 {100 * s['p90_error_m']:.1f} cm")
        if max_error:
            out += f", max {100 * s['max_error_m']:.1f} cm"
    return out


def warning_lines(estimates: Estimates) -> list[str]:
    """The capture's warnings (`Estimates.warnings`), one 'code: reason' line each."""
    return [f"{code}: {why}" for code, why in estimates.warnings.items()]


def worst_tag(estimates: Estimates) -> TagEstimate | None:
    """The tag a reviewer looks at first: the largest error, else the first flagged, else the first."""
    if not estimates.tags:
        return None
    with_err = [t for t in estimates.tags if t.error_m is not None]
    if with_err:
        return max(with_err, key=lambda t: t.error_m)
    flagged = [t for t in estimates.tags if t.flags]
    return (flagged or estimates.tags)[0]


def tag_normals(scene: Scene, tags: list, positions: np.ndarray) -> np.ndarray:
    """Which way each of ``tags`` at (n, 3) ``positions`` faces: its plane's normal, else
    towards the nearest antenna (horizontally). (n, 3)."""
    planes = {p.id: np.asarray(p.normal, dtype=float) for p in scene.planes}
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    out = np.tile([1.0, 0.0, 0.0], (len(tags), 1))
    free = np.array([t.plane not in planes for t in tags], dtype=bool)
    for k, t in enumerate(tags):
        if not free[k]:
            out[k] = planes[t.plane]
    if free.any() and scene.antennas:
        ants = np.array([a.position_m for a in scene.antennas], dtype=float)
        d = ants[None, :, :] - pos[free][:, None, :]
        d = d[np.arange(d.shape[0]), np.argmin(np.linalg.norm(d, axis=2), axis=1)]
        d[:, 2] = 0
        n = np.linalg.norm(d, axis=1)
        out[free] = np.where((n > 1e-9)[:, None], d / np.maximum(n, 1e-12)[:, None], out[free])
    return out


def scene_bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    pts = [a.position_m for a in scene.antennas]
    pts += [t.position_m for t in scene.tags if t.position_m is not None]
    for s in scene.shelves:
        r = 0.5 * math.hypot(s.size_m[0], s.size_m[1])
        pts += [s.center_m - [r, r, s.size_m[2] / 2], s.center_m + [r, r, s.size_m[2] / 2]]
    p = np.array(pts, dtype=float) if pts else np.zeros((1, 3))
    lo, hi = p.min(axis=0), p.max(axis=0)
    lo[2] = min(lo[2], 0.0)
    return lo, hi


def camera_pose(scene: Scene, zoom: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A 3/4 view from above that frames the whole scene: (eye, look-at target).

    Where the tags lie on vertical planes (shelf faces) the camera looks along them, from a
    little off their common axis, so the faces towards the antenna are seen obliquely."""
    lo, hi = scene_bounds(scene)
    centre = (lo + hi) / 2
    centre[2] = 0.35 * (lo[2] + hi[2])
    size = float(np.linalg.norm(hi - lo))
    normals = np.array([p.normal for p in scene.planes if p.is_vertical]).reshape(-1, 3)
    if normals.size:
        axis = np.abs(normals[:, :2]).mean(axis=0)  # the planes face along this (x, y)
        along = np.array([axis[1], -axis[0]]) / max(np.linalg.norm(axis), 1e-9)
        if along.sum() < 0:
            along = -along
        side = np.array([-along[1], along[0]])  # towards a plane, to see into the aisle
        horiz = 1.0 * along - 0.12 * side
        direction = np.array([horiz[0], horiz[1], 0.72])
    else:
        direction = np.array([1.25, -0.95, 0.95])
    direction /= np.linalg.norm(direction)
    return centre + direction * (0.62 * size + 1.0) / zoom, centre
