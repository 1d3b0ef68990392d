"""The range a phase slope reads too long or too short because of the room's specular reflectors.

A phase range is the slope of phase against carrier frequency: the group delay of the whole
channel, not of the line of sight. One specular reflector adds an image path (the image
method: the tag mirrored in the reflector's plane) and the one-way channel becomes

    h(f) = h_0(f) (1 + sum_k u_k(f)),   u_k = Gamma_k a_k (d_0 / d_k) exp(-j 2 pi f (d_k - d_0) / c)

with ``a_k`` the reader pattern's amplitude towards the image over that towards the tag.
The reader reports ``-arg h^2`` (Shen Eq. 2 plus the reflectors), so the slope over the
carriers read shifts the range by the line fitted through ``-2 arg(1 + sum u_k)``
(`apparent_shift_m`). Two-ray ground reflection: Rappaport, "Wireless Communications",
2nd ed., §4.6; its effect on backscatter phase ranging: Zhou & Griffin, IEEE AWPL 11, 2012,
§III (multipath is the dominant error of the slope).

The reflectors are what the scene declares (`scene_reflectors`): the floor (the room's
floor, else z = 0), the room's ceiling and walls, and each shelf's face towards the
antennas. Their reflection coefficient is not known: one real coefficient shared by all
is fitted on the references (`fit_gamma`), whose distances are known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .phase_ranging import ROUND_TRIP_RAD_PER_HZ_M, SPEED_OF_LIGHT_M_S
from .robust import student_t_quantile
from .scene import Antenna, Scene

#: Largest |Gamma| fitted: concrete and plaster reflect 0.3-0.6 at UHF (ITU-R P.2040).
GAMMA_MAX = 0.9
#: The floor's Gamma where the references cannot measure it: concrete at normal incidence,
#: ITU-R P.2040-1 Table 3 (relative permittivity 5.31 at 1 GHz), (1 - sqrt 5.31) / (1 + sqrt 5.31),
#: real and negative (a denser medium turns the wave by pi). Floors spread about it by some
#: 0.15 (wood to wet concrete, 0.2-0.6), which the ranges' sd does not count yet.
FLOOR_GAMMA_PRIOR = -0.39


@dataclass(frozen=True)
class SceneReflector:
    """A plane mirror: a point on it, its unit normal, and for a finite face its two in-plane
    unit axes with half sizes (``inf`` for an unbounded plane)."""

    id: str
    point_m: np.ndarray
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    half_u_m: float = math.inf
    half_v_m: float = math.inf
    #: the scene shelf whose face it is: no mirror for a tag inside that shelf (an open rack)
    shelf: str | None = None


def _plane(rid: str, point, normal) -> SceneReflector:
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    u = np.cross([0.0, 0.0, 1.0], n) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = u / np.linalg.norm(u)
    return SceneReflector(rid, np.asarray(point, dtype=float), n, u, np.cross(n, u))


def scene_reflectors(scene: Scene) -> list[SceneReflector]:
    """The floor (the room's, else z = 0), the room's ceiling and four walls where it has one,
    and each shelf's vertical face towards the mean antenna position, where that position is
    in front of it. A face mirrors nothing for a tag inside its shelf (an open rack, `_images`)."""
    out = []
    if scene.room is not None:
        lo, hi = np.asarray(scene.room.min_m, dtype=float), np.asarray(scene.room.max_m, dtype=float)
        out.append(_plane("floor", lo, [0, 0, 1]))
        out.append(_plane("ceiling", hi, [0, 0, -1]))
        for axis in (0, 1):
            e = np.eye(3)[axis]
            out.append(_plane(f"wall-{'xy'[axis]}-", lo, e))
            out.append(_plane(f"wall-{'xy'[axis]}+", hi, -e))
    else:
        out.append(_plane("floor", [0.0, 0.0, 0.0], [0, 0, 1]))
    if scene.antennas:
        centre = np.mean([a.position_m for a in scene.antennas], axis=0)
        for s in scene.shelves:
            c, size = np.asarray(s.center_m, dtype=float), np.asarray(s.size_m, dtype=float)
            ex = np.array([math.cos(s.yaw_rad), math.sin(s.yaw_rad), 0.0])
            ey = np.array([-math.sin(s.yaw_rad), math.cos(s.yaw_rad), 0.0])
            faces = [(ex, size[0] / 2, ey, size[1]), (-ex, size[0] / 2, ey, size[1]),
                     (ey, size[1] / 2, ex, size[0]), (-ey, size[1] / 2, ex, size[0])]
            # the face the antennas stand farthest in front of (its plane, not the shelf's centre)
            n, half, u, width = max(faces, key=lambda f: float(np.dot(f[0][:2], (centre - c)[:2])) - f[1])
            if float(np.dot(n[:2], (centre - c)[:2])) <= half:
                continue  # the antennas stand inside the shelf's footprint: in front of no face
            out.append(SceneReflector(f"{s.id}.front", c + n * half, n, u, np.array([0.0, 0.0, 1.0]),
                                      width / 2, size[2] / 2, s.id))
    return out


def _images(centre_m: np.ndarray, tag_m: np.ndarray, reflectors: list[SceneReflector], scene: Scene | None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per tag (rows of ``tag_m``) and reflector: the image path's excess length (m), its
    spreading ``d_0 / d_k`` (0 where the path does not exist: the specular point off a
    finite face, antenna and tag on opposite sides, a leg across one of ``scene``'s
    shelves), and the unit directions from ``centre_m`` to the tag (n, 3) and to each
    image (n, k, 3)."""
    v0 = tag_m - centre_m
    d0 = np.linalg.norm(v0, axis=1)
    boxes = _boxes(scene) if scene is not None else []
    box_of = {sh.id: box for sh, box in zip(scene.shelves, boxes, strict=True)} if boxes else {}
    excess = np.zeros((tag_m.shape[0], len(reflectors)))
    spread = np.zeros_like(excess)
    towards = np.zeros((tag_m.shape[0], len(reflectors), 3))
    for k, r in enumerate(reflectors):
        hq = (tag_m - r.point_m) @ r.normal
        hp = float((centre_m - r.point_m) @ r.normal)
        image = tag_m - 2 * hq[:, None] * r.normal
        v1 = image - centre_m
        d1 = np.linalg.norm(v1, axis=1)
        ok = (hq * hp > 0) & (np.abs(hq) > 1e-3)
        # the specular point: where the antenna-to-image line crosses the plane
        s = abs(hp) / np.maximum(abs(hp) + np.abs(hq), 1e-12)
        spec = centre_m + s[:, None] * v1
        if math.isfinite(r.half_u_m):
            on = spec - r.point_m
            ok &= (np.abs(on @ r.u) <= r.half_u_m) & (np.abs(on @ r.v) <= r.half_v_m)
        if boxes:
            ok &= ~_blocked(np.broadcast_to(centre_m, spec.shape), spec, boxes, tag_m)
            ok &= ~_blocked(spec, tag_m, boxes, tag_m)
        if r.shelf in box_of:
            c, rot, half = box_of[r.shelf]
            ok &= ~np.all(np.abs((tag_m - c) @ rot.T) < half, axis=1)
        excess[:, k] = d1 - d0
        spread[:, k] = np.where(ok, d0 / d1, 0.0)
        towards[:, k] = v1 / d1[:, None]
    return excess, spread, v0 / d0[:, None], towards


def _boresight(azimuth_rad: np.ndarray, tilt_rad: float) -> np.ndarray:
    az = np.asarray(azimuth_rad, dtype=float)
    return np.stack([np.cos(az) * math.cos(tilt_rad), np.sin(az) * math.cos(tilt_rad),
                     np.full(az.shape, math.sin(tilt_rad))], axis=-1)


def image_paths(antenna: Antenna, centre_m: np.ndarray, tag_m: np.ndarray, q: float,
                reflectors: list[SceneReflector], scene: Scene | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Per reflector, the image path's excess length ``d_k - d_0`` (m) and its amplitude
    relative to the line of sight for Gamma = 1 (``a_k d_0 / d_k``; 0 where the specular
    point is off a finite face, antenna and tag are on opposite sides, or a leg of the path
    crosses one of ``scene``'s shelves: a wall behind a shelf of parcels reflects nothing
    the antenna sees), with the antenna turned to the tag (its lobe's peak). Tags (n, 3)."""
    tag_m = np.atleast_2d(np.asarray(tag_m, dtype=float))
    excess, spread, to_tag, to_image = _images(centre_m, tag_m, reflectors, scene)
    bore = _boresight(np.arctan2(to_tag[:, 1], to_tag[:, 0]), antenna.tilt_rad)
    g0 = _pattern_amplitude_rows(to_tag, bore, q)
    rel = np.zeros_like(excess)
    for k in range(len(reflectors)):
        g1 = _pattern_amplitude_rows(to_image[:, k], bore, q)
        # a tag outside the main lobe (g0 ~ 0) is not read on its peak: no ratio to take
        rel[:, k] = np.where(g0 > 1e-3, g1 / np.maximum(g0, 1e-3) * spread[:, k], 0.0)
    return excess, rel


def _lobe_paths(antenna: Antenna, centre_m: np.ndarray, tag_m: np.ndarray, q: float,
                reflectors: list[SceneReflector], scene: Scene | None, f_hz: np.ndarray,
                half_window_rad: float, step_rad: float):
    """Per vertical reflector, ``u_k(psi, f)`` for Gamma = 1 over the lobe's window (k, psi,
    f), and the lobe model's d/d phi over the window (psi), for one tag (``tag_m``, or its
    first row); None where no image path is there. A horizontal mirror's image lies in the
    tag's azimuth: it lifts both sides of the lobe alike and is left out."""
    reflectors = [r for r in reflectors if abs(float(r.normal[2])) < 0.99]
    if not reflectors:
        return None
    tag = np.atleast_2d(np.asarray(tag_m, dtype=float))
    excess, spread, to_tag, to_image = _images(centre_m, tag, reflectors, scene)
    if not np.any(spread):
        return None
    phi = math.atan2(to_tag[0, 1], to_tag[0, 0])
    x = np.arange(-half_window_rad, half_window_rad + 1e-12, step_rad)
    bore = _boresight(phi + x, antenna.tilt_rad)  # (psi, 3)
    g0 = np.maximum(np.clip(bore @ to_tag[0], 0.0, 1.0) ** (q / 4.0), 1e-3)
    g1 = np.clip(bore @ to_image[0].T, 0.0, 1.0) ** (q / 4.0)  # (psi, k)
    beta = 2 * math.pi * np.asarray(f_hz, dtype=float) / SPEED_OF_LIGHT_M_S
    phasor = spread[0][:, None] * np.exp(-1j * excess[0][:, None] * beta[None, :])  # (k, f)
    u = (g1 / g0[:, None]).T[:, :, None] * phasor[:, None, :]  # (k, psi, f)
    slope = 10.0 * q / math.log(10.0) * np.tan(x)  # d pattern(psi - phi) / d phi
    return u, slope - slope.mean()


def _centre_shift(extra_db: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """The lobe fit's Gauss-Newton step for an extra gain (..., psi, f) in dB: each carrier's
    offset, and A, take its mean over the window."""
    extra = extra_db - extra_db.mean(axis=-2, keepdims=True)
    return extra.mean(axis=-1) @ slope / max(float(slope @ slope), 1e-30)


def lobe_bias_rad(antenna: Antenna, centre_m: np.ndarray, tag_m: np.ndarray, q: float,
                  reflectors: list[SceneReflector], scene: Scene | None, gamma: complex, f_hz: np.ndarray,
                  half_window_rad: float, step_rad: float = math.radians(1.0)) -> float:
    """How far the image paths move the centre of a tag's lobe (rad, + counter-clockwise).

    As the antenna turns through the lobe (boresight psi), each image keeps its direction
    while the antenna's gain towards it and towards the tag change: the two-way RSSI gains
    ``40 lg |1 + u(psi, f)|``, ``u = sum_k Gamma a_k(psi) (d_0 / d_k) exp(-j 2 pi f (d_k - d_0) / c)``,
    and a reflection on one side lifts that side of the lobe. The shift is the Gauss-Newton
    step of the lobe fit (`antspin.lobe`) for that extra gain over the fitted window, with
    what the carriers' offsets and the boresight RSSI absorb taken out (reads spread evenly
    over the window and the carriers ``f_hz``). Image method: Rappaport, "Wireless
    Communications", 2nd ed., §4.6."""
    got = _lobe_paths(antenna, centre_m, tag_m, q, reflectors, scene, f_hz, half_window_rad, step_rad)
    if got is None:
        return 0.0
    u, slope = got
    extra = 40.0 * np.log10(np.maximum(np.abs(1.0 + gamma * u.sum(axis=0)), 1e-3))
    return float(_centre_shift(extra, slope))


def lobe_bend_rms_rad(antenna: Antenna, centre_m: np.ndarray, tag_m: np.ndarray, q: float,
                      reflectors: list[SceneReflector], scene: Scene | None, gamma: float, f_hz: np.ndarray,
                      half_window_rad: float, step_rad: float = math.radians(1.0)) -> float:
    """`lobe_bias_rad`'s RMS over the phase of each image path against the direct one.

    That phase turns by 2 pi every wavelength of excess path, a few centimetres of the tag's
    position: where the position is known to a decimetre it is unknown, and the shift with
    it (its sign included). To first order in ``u`` the gain is ``(40 / ln 10) Re u``, so
    each reflector's shift is ``A_k cos(theta_k + ...)``, ``A_k^2`` the sum of the squared
    shifts of ``Re u_k`` and ``Im u_k``; over independent uniform phases the mean square is
    ``sum A_k^2 / 2``."""
    got = _lobe_paths(antenna, centre_m, tag_m, q, reflectors, scene, f_hz, half_window_rad, step_rad)
    if got is None:
        return 0.0
    u, slope = got
    db = 40.0 / math.log(10.0) * abs(gamma)
    a2 = _centre_shift(db * u.real, slope) ** 2 + _centre_shift(db * u.imag, slope) ** 2
    return float(math.sqrt(float(np.sum(a2)) / 2.0))


def _boxes(scene: Scene, shrink_m: float = 0.02) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each shelf as (centre, rotation rows ex ey ez, half sizes less ``shrink_m``): a tag on
    a shelf's face is not inside it, and a path that only grazes it is not blocked."""
    out = []
    for s in scene.shelves:
        c, yaw = np.asarray(s.center_m, dtype=float), s.yaw_rad
        cy, sy = math.cos(yaw), math.sin(yaw)
        rot = np.array([[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]])
        out.append((c, rot, np.maximum(np.asarray(s.size_m, dtype=float) / 2 - shrink_m, 0.0)))
    return out


def _blocked(a_m: np.ndarray, b_m: np.ndarray, boxes, tag_m: np.ndarray) -> np.ndarray:
    """Per row, whether the segment a -> b crosses a shelf (slab test; rows (n, 3)). A shelf
    the row's tag is inside (an open rack) blocks nothing of its paths: its line of sight
    crosses it too."""
    hit = np.zeros(a_m.shape[0], dtype=bool)
    for c, rot, half in boxes:
        within = np.all(np.abs((tag_m - c) @ rot.T) < half, axis=1)
        if within.all():
            continue  # every row's tag is inside it: it blocks none of their paths
        a, d = (a_m - c) @ rot.T, (b_m - a_m) @ rot.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - a) / d, (half - a) / d
        lo = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
        hi = np.where(np.isnan(t2), np.inf, np.maximum(t1, t2))
        inside = (np.abs(d) > 1e-12) | (np.abs(a) <= half)  # parallel to a slab: inside it or never
        enter = np.max(np.maximum(lo, 0.0), axis=1)
        leave = np.min(np.minimum(hi, 1.0), axis=1)
        hit |= np.all(inside, axis=1) & (enter < leave) & ~within
    return hit


def _pattern_amplitude_rows(direction: np.ndarray, boresight: np.ndarray, q: float) -> np.ndarray:
    """One-way amplitude of the two-way ``cos^q`` power pattern (`antspin.lobe.pattern_db`):
    ``cos(x)^(q/4)``, x off boresight, nothing behind the panel; per row."""
    c = np.clip(np.sum(direction * boresight, axis=1), 0.0, 1.0)
    return c ** (q / 4.0)


def extra_phase_rad(excess_m: np.ndarray, rel: np.ndarray, gamma: float | np.ndarray,
                    f_hz: np.ndarray) -> np.ndarray:
    """The phase the image paths add to what the reader reports, ``-2 arg(1 + sum_k gamma
    rel_k exp(-j 2 pi f excess_k / c))`` (rad, unwrapped along ``f_hz``), per tag (rows of
    ``excess_m``, ``rel``); ``gamma`` one for all reflectors or one each."""
    beta = 2 * math.pi * np.asarray(f_hz, dtype=float) / SPEED_OF_LIGHT_M_S
    u = np.einsum("nk,nkf->nf", rel * gamma, np.exp(-1j * excess_m[:, :, None] * beta[None, None, :]))
    return np.unwrap(-2 * np.angle(1 + u), axis=1)


def apparent_shift_m(excess_m: np.ndarray, rel: np.ndarray, gamma: float | np.ndarray,
                     f_hz: np.ndarray) -> np.ndarray:
    """The range shift (m) the line fitted through `extra_phase_rad` over carriers ``f_hz``
    reads, per tag."""
    f = np.asarray(f_hz, dtype=float)
    extra = extra_phase_rad(excess_m, rel, gamma, f)
    x = f - f.mean()
    slope = (extra - extra.mean(axis=1, keepdims=True)) @ x / max(float(x @ x), 1e-30)
    return slope / ROUND_TRIP_RAD_PER_HZ_M


def prior_gamma(reflectors: list[SceneReflector]) -> np.ndarray:
    """Each reflector's Gamma with nothing measured: `FLOOR_GAMMA_PRIOR` for the floor, 0 for
    the rest (walls, ceilings and shelf faces differ too much to assume one)."""
    return np.array([FLOOR_GAMMA_PRIOR if r.id == "floor" else 0.0 for r in reflectors])


def shift_at_m(antenna: Antenna, centre_m: np.ndarray, tag_m: np.ndarray, q: float,
               reflectors: list[SceneReflector], scene: Scene | None, gamma: np.ndarray,
               f_hz: np.ndarray) -> np.ndarray:
    """The range a tag at each row of ``tag_m`` (n, 3) reads too long (m, (n,)) from the
    image paths (`image_paths`, `apparent_shift_m`), each reflector at its ``gamma``: what a
    solve subtracts from its phase range at the positions it tries (rows, so that a finite
    difference's six are one call). The shift turns with the image path's phase, a
    wavelength of excess path, so it is only worth taking out where the position is known
    to a few centimetres: inside the solve, not at a first guess."""
    tag_m = np.atleast_2d(np.asarray(tag_m, dtype=float))
    excess, rel = image_paths(antenna, centre_m, tag_m, q, reflectors, scene)
    if not np.any(rel):
        return np.zeros(tag_m.shape[0])
    return apparent_shift_m(excess, rel, gamma, f_hz)


@dataclass(frozen=True)
class GammaFit:
    """The reflection coefficient shared by the scene's reflectors, fitted on the references'
    leave-one-out range residuals: the rms before and after, and how many references."""

    gamma: float
    rms_before_m: float
    rms_after_m: float
    references: int


#: The grid of shared reflection coefficients searched (real: a phase of 0 or pi).
GAMMA_GRID = np.round(np.arange(-GAMMA_MAX, GAMMA_MAX + 1e-9, 0.05), 2)


def fit_gamma(residual_m: np.ndarray, model_m: np.ndarray, confidence: float = 0.95) -> GammaFit | None:
    """The shared Gamma that best explains the references' leave-one-out range residuals.

    ``residual_m[i]``: reference i ranged against the others' carrier offsets (combined as a
    target's ranges are), minus its known distance; ``model_m[i, g]``: that residual as the
    image paths at ``GAMMA_GRID[g]`` predict it, its own `apparent_shift_m` minus the same
    combination of the others' (their offsets carry theirs). Least squares over the grid;
    None unless the fit beats Gamma = 0 by an F test at ``confidence``: one parameter, and
    n - 2 residual degrees of freedom, since residuals and model alike are differences
    between references and sum to about zero. References with a residual or a model that
    is not finite are left out; fewer than three left: None (two give one difference)."""
    r = np.asarray(residual_m, dtype=float).reshape(-1)
    m = np.asarray(model_m, dtype=float).reshape(r.size, GAMMA_GRID.size)
    ok = np.isfinite(r) & np.all(np.isfinite(m), axis=1)
    r, m = r[ok], m[ok]
    n = r.size
    if n < 3:
        return None
    if confidence >= 1.0:  # no F is large enough
        return None
    cost = np.sum((r[:, None] - m) ** 2, axis=0)
    best = int(np.argmin(cost))
    cost0 = float(np.sum(r * r))
    c1 = max(float(cost[best]), 1e-12)
    # F(1, n - 2)'s quantile is the square of t(n - 2)'s two-sided one
    if (cost0 - c1) / (c1 / (n - 2)) < student_t_quantile((1 + confidence) / 2, n - 2) ** 2:
        return None
    return GammaFit(float(GAMMA_GRID[best]), math.sqrt(cost0 / n), math.sqrt(c1 / n), n)
