"""ANTspin: Shen, Zhang, Pang, Xu, Li, Xue, "ANTspin: Efficient Absolute Localization
Method of RFID Tags via Spinning Antenna", Sensors 19(10):2194, 2019.

Per tag and spin: §5.2 peak (`antspin.peaks.fit_peak`, Eq. 5–7); rotation angle Eq. 8
corrected by the reference tags, Eq. 9 (`corrected_peak_time`); distance from two
references, Eq. 11–14 (`antspin.pathloss`); then 2-D, Eq. 15 (`locate_2d`) for tags on a
known plane, or 3-D from two antenna positions by one of §5.6's three ideas
(`locate_3d`): ``aoa`` (1), ``sphere`` (2) or ``eq18`` (3, Eq. 16–18, the paper's default).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .. import geometry as geo
from ..capture import Capture
from ..estimate import Estimates, SpinEstimate, TagEstimate
from ..pathloss import (
    distance_from_anchors,
    distance_from_references,
    fit_log_distance,
    path_loss_exponent,
)
from ..peaks import PeakParams, fit_peak
from ..rotation import Rotation, wrap_pi
from ..scene import Antenna, Plane, Tag
from .base import (
    Method,
    PeakOptions,
    SpinView,
    fix_on_plane,
    new_estimate,
    raise_peak_flags,
    spin_views,
)


def rotation_angle(t_tag_s: float, t_start_s: float, t_end_s: float,
                   sweep_rad: float = 2 * math.pi) -> float:
    """Eq. 8: phi = 2 pi (T_Tag - T_S) / (T_E - T_S), the angle turned at the peak
    (``sweep_rad`` replaces 2 pi for a 180-degree spin)."""
    return sweep_rad * (t_tag_s - t_start_s) / (t_end_s - t_start_s)


def corrected_rotation_angle(t_tag_s: float, t_start_s: float, t_end_s: float, t_r1_s: float,
                             t_r2_s: float, sweep_rad: float = 2 * math.pi) -> float:
    """Eq. 9: phi = 2 pi [(T_Tag - T_S) + (T_R1 - T_R2)] / (T_E - T_S), with T_R1 the time
    the antenna should face a reference tag (from its known position) and T_R2 the time
    its RSSI peak was observed."""
    return sweep_rad * ((t_tag_s - t_start_s) + (t_r1_s - t_r2_s)) / (t_end_s - t_start_s)


def theoretical_peak_time(rotation: Rotation, antenna: Antenna, ref: Tag, observed_t_s: float
                          ) -> float:
    """T_R1 of Eq. 9: when the boresight points from the spin axis at the reference.

    Of the times the antenna faces it, the one nearest the observed peak T_R2 (a 360-degree
    spin faces every direction once; the reference's peak may sit across its start)."""
    d = ref.position_m - antenna.position_m
    azimuth = math.atan2(d[1], d[0])
    observed = float(rotation.progress_rad(observed_t_s))
    target = observed + float(wrap_pi(rotation.progress_of_azimuth(azimuth) - observed))
    return float(rotation.time_at_progress(target))


def corrected_peak_time(t_tag_s: float, offsets_s: list[float]) -> float:
    """Eq. 9 in time: T_Tag + (T_R1 - T_R2), the offset averaged over the references
    ("with two references use both"). Its rotation angle (Eq. 8 of this time) is Eq. 9."""
    return t_tag_s + (float(np.mean(offsets_s)) if offsets_s else 0.0)


def reference_distance(antenna: Antenna, ref: Tag) -> float:
    """d_r of Eq. 11: from the antenna's phase centre (when facing the reference) to it."""
    d = ref.position_m - antenna.position_m
    centre = antenna.phase_centre_m(math.atan2(d[1], d[0]))
    return float(np.linalg.norm(ref.position_m - centre))


def choose_reference_pair(candidates: list[tuple[Tag, float]]) -> tuple[int, int] | None:
    """Which two references to use: the pair farthest apart in log distance from the
    antenna (§6.4.4: diagonal corners, "the difference of data between the two reference
    tags is the largest", give the smallest error). Candidates are (tag, distance)."""
    best, best_spread = None, 0.0
    for i, j in itertools.combinations(range(len(candidates)), 2):
        spread = abs(math.log(candidates[i][1] / candidates[j][1]))
        if spread > best_spread:
            best, best_spread = (i, j), spread
    return best


@dataclass(frozen=True)
class PaperOptions(PeakOptions):
    """``peaks``, ``branch``: as `PeakOptions`. ``correct_time``: apply Eq. 9. ``variant_3d``: §5.6
    idea 'aoa' (1), 'sphere' (2) or 'eq18' (3). ``references``: EPCs the references are
    chosen from (default: all that serve the tag), e.g. to force one pair.
    ``max_distance_m``: Eq. 14 is exponential in alpha, so references with nearly equal
    peaks can give any distance; one beyond this is rejected (20 m: a passive tag at 4 W
    EIRP and -18 dBm sensitivity powers up to ~16 m in free space). ``fallback``: where the
    spin has no usable pair of the tag's own references, range against other references
    of the antenna, then with a fitted or the free-space exponent (`range_from_references`);
    False keeps the paper's two references only (the §6.4.4 pair study needs that)."""

    correct_time: bool = True
    variant_3d: str = "eq18"
    references: tuple[str, ...] | None = None
    max_distance_m: float = 20.0
    fallback: bool = True

    def __post_init__(self):
        super().__post_init__()
        if self.variant_3d not in ("aoa", "sphere", "eq18"):
            raise ValueError(f"variant_3d must be 'aoa', 'sphere' or 'eq18', not {self.variant_3d!r}")


@dataclass
class _Peak:
    """A tag's peak in one spin, before geometry."""

    est: SpinEstimate
    t_s: float | None  # observed T_Tag (None: no peak)


def spin_peaks(view: SpinView, capture: Capture, params: PeakParams) -> dict[str, _Peak]:
    """§5.2 (`antspin.peaks.fit_peak`) on every tag read in one spin, by EPC."""
    reads, out = capture.reads, {}
    for epc, idx in view.reads.items():
        fit = fit_peak(reads.t_s[idx], reads.rssi_dbm[idx], view.spin, params)
        est = SpinEstimate(spin=view.spin.id, peak_t_s=fit.peak_t_s, peak_rssi_dbm=fit.peak_rssi_dbm,
                           fit=fit)
        if fit.flag:
            est.flags.append(fit.flag)
            est.details["reason"] = fit.reason
        for flag, reason in fit.notes:
            est.flags.append(flag)
            est.details[flag] = reason
        out[epc] = _Peak(est, fit.peak_t_s)
    return out


#: Free-space exponent of monostatic backscatter in RSSI terms: n = 2 each way.
FREE_SPACE_EXPONENT = 4.0
#: Exponents Eq. 1 can have in RSSI terms (twice the one-way exponent): measured one-way
#: exponents run from 1.6-1.8 in line of sight in buildings to 4-6 obstructed (Rappaport,
#: Wireless Communications, 2nd ed., Table 4.2), so 3.2-12 here; the range is kept loose
#: below. Outside it the pair's RSSI does not fall with distance as a path loss does
#: (multipath on one reference, a detuned tag) and Eq. 14 extrapolates nonsense.
EXPONENT_RANGE = (2.0, 12.0)


@dataclass(frozen=True)
class RefPeak:
    """A reference tag's peak in one spin: what Eq. 9 and Eq. 11–14 need of it."""

    tag: Tag
    spin: str
    antenna: str
    t_s: float
    rssi_dbm: float
    distance_m: float


@dataclass
class ReferenceBook:
    """Every usable reference peak of a capture by spin, and Eq. 1's exponent fitted to all
    of them (`antspin.pathloss.fit_log_distance`; None when not identifiable)."""

    by_spin: dict[str, list[RefPeak]]
    exponent: float | None

    @classmethod
    def build(cls, views: dict[str, SpinView], peaks: dict[str, dict[str, _Peak]],
              references: list[Tag], allowed: tuple[str, ...] | None = None) -> ReferenceBook:
        by_spin = {sid: [RefPeak(r, sid, v.antenna.id, peaks[sid][r.epc].t_s,
                                 peaks[sid][r.epc].est.peak_rssi_dbm, reference_distance(v.antenna, r))
                         for r in references
                         if r.epc in peaks[sid] and peaks[sid][r.epc].t_s is not None
                         and (allowed is None or r.epc in allowed)]
                   for sid, v in views.items()}
        every = [p for ps in by_spin.values() for p in ps]
        n = fit_log_distance([p.rssi_dbm for p in every], [p.distance_m for p in every],
                             [p.antenna for p in every])
        return cls(by_spin, n if n is not None and EXPONENT_RANGE[0] <= n <= EXPONENT_RANGE[1] else None)

    def of_antenna(self, spin_id: str) -> list[RefPeak]:
        """The spin's reference peaks, then those of the antenna's other spins (one per tag)."""
        mine = list(self.by_spin.get(spin_id, []))
        antenna = next((p.antenna for ps in self.by_spin.values() for p in ps if p.spin == spin_id), None)
        seen = {p.tag.epc for p in mine}
        for sid, ps in self.by_spin.items():
            for p in ps:
                if sid != spin_id and p.antenna == antenna and p.tag.epc not in seen:
                    mine.append(p)
                    seen.add(p.tag.epc)
        return mine


@dataclass
class Ranging:
    """A distance from references, or None with the flag saying why; ``notes`` are the
    fallbacks used (flag, reason)."""

    distance_m: float | None
    details: dict
    notes: list[tuple[str, str]]
    failure: tuple[str, str] | None = None


def _eq14(rssi_dbm: float, pool: list[RefPeak], max_distance_m: float
          ) -> tuple[float | None, dict, tuple[str, str] | None]:
    """Eq. 11–14 on the pair of ``pool`` farthest apart in log distance (§6.4.4)."""
    pair = choose_reference_pair([(p.tag, p.distance_m) for p in pool])
    if pair is None:
        return None, {}, ("reference_missing", f"{len(pool)} usable reference peak(s)")
    r1, r2 = pool[pair[0]], pool[pair[1]]
    if abs(r1.rssi_dbm - r2.rssi_dbm) < 1e-9 or abs(math.log(r1.distance_m / r2.distance_m)) < 1e-6:
        return None, {}, ("reference_degenerate", f"references {r1.tag.epc}, {r2.tag.epc} give equal "
                          f"peaks ({r1.rssi_dbm:.2f} dBm) or distances ({r1.distance_m:.3f} m)")
    n = float(path_loss_exponent(r1.rssi_dbm, r2.rssi_dbm, r1.distance_m, r2.distance_m))
    details = dict(references=[r1.tag.epc, r2.tag.epc], path_loss_exponent=n)
    if not EXPONENT_RANGE[0] <= n <= EXPONENT_RANGE[1]:
        return None, details, ("reference_inconsistent", f"references {r1.tag.epc} ({r1.rssi_dbm:.1f} dBm, "
                               f"{r1.distance_m:.2f} m) and {r2.tag.epc} ({r2.rssi_dbm:.1f} dBm, "
                               f"{r2.distance_m:.2f} m) give a path-loss exponent n = {n:.2f}")
    distance = float(distance_from_references(rssi_dbm, r1.rssi_dbm, r2.rssi_dbm, r1.distance_m,
                                              r2.distance_m))
    if not 0 < distance <= max_distance_m:
        return None, details, ("distance_implausible", f"Eq. 14 gives {distance:.3g} m from references "
                               f"{r1.tag.epc} ({r1.rssi_dbm:.1f} dBm, {r1.distance_m:.2f} m) and "
                               f"{r2.tag.epc} ({r2.rssi_dbm:.1f} dBm, {r2.distance_m:.2f} m)")
    return distance, details, None


def _where(p: RefPeak, spin_id: str, plane: str | None) -> str:
    parts = []
    if p.tag.plane != plane:
        parts.append(f"plane {p.tag.plane}" if p.tag.plane else "no plane")
    if p.spin != spin_id:
        parts.append(f"spin {p.spin}")
    return f"{p.tag.epc}" + (f" ({', '.join(parts)})" if parts else "")


def range_from_references(rssi_dbm: float, spin_id: str, serving: list[Tag], book: ReferenceBook,
                          max_distance_m: float, fallback: bool = True, plane: str | None = None
                          ) -> Ranging:
    """A target's distance in one spin from reference peaks, in the order:

    1. the paper (Eq. 11–14) with two of the spin's references that serve the target;
    2. Eq. 11–14 with the antenna's other references: other planes' in this spin, then
       those of its other spins (same position, same link budget) - ``reference_substituted``;
    3. Eq. 1 with the exponent fitted to every reference peak of the capture and P0 from
       the antenna's references (`distance_from_anchors`) - ``pathloss_fitted``;
    4. Eq. 1 with the free-space exponent n = 4 (2 each way) and one reference -
       ``pathloss_free_space``.

    Each fallback is noted with the reason the step before failed."""
    wanted = {r.epc for r in serving}
    own = [p for p in book.by_spin.get(spin_id, []) if p.tag.epc in wanted]
    distance, details, failure = _eq14(rssi_dbm, own, max_distance_m)
    if distance is not None or not fallback:
        return Ranging(distance, details, [], failure and (failure[0], f"spin {spin_id}: {failure[1]}"
                                                          f" among {sorted(wanted)}"))
    why = f"spin {spin_id}: {failure[1]} among the tag's own references {sorted(wanted)}"
    pool = book.of_antenna(spin_id)
    if len(pool) > len(own):
        d2, det2, fail2 = _eq14(rssi_dbm, pool, max_distance_m)
        if d2 is not None:
            used = " and ".join(_where(p, spin_id, plane) for p in pool if p.tag.epc in det2["references"])
            return Ranging(d2, det2, [("reference_substituted", f"{why}; used {used}")])
        why += f"; the antenna's other references: {fail2[1]}"
    if not pool:
        return Ranging(None, {}, [], ("reference_missing", f"{why}; no reference of this antenna "
                                                           "was read"))
    n, flag = book.exponent, "pathloss_fitted"
    if n is None:
        n, flag = FREE_SPACE_EXPONENT, "pathloss_free_space"
    d = distance_from_anchors(rssi_dbm, [p.rssi_dbm for p in pool], [p.distance_m for p in pool], n)
    anchors = ", ".join(_where(p, spin_id, plane) for p in pool)
    if not 0 < d <= max_distance_m:
        return Ranging(None, {}, [], ("distance_implausible", f"{why}; Eq. 1 with n = {n:.2f} gives "
                                                              f"{d:.3g} m"))
    source = ("fitted to every reference peak of the capture" if flag == "pathloss_fitted"
              else "free space (no two references at distinct distances to fit it)")
    return Ranging(d, dict(references=[p.tag.epc for p in pool], path_loss_exponent=n),
                   [(flag, f"{why}; Eq. 1 with n = {n:.2f} ({source}), P0 from {anchors}")])


class PaperMethod(Method):
    name = "paper"
    summary = "Shen et al. 2019 (ANTspin): RSSI peak + reference path loss; 3-D by Eq. 16-18"
    reference = "Shen et al., Sensors 19(10):2194, 2019"
    Options = PaperOptions

    # -------------------------------------------------------------------- per spin

    def _peaks(self, view: SpinView, capture: Capture) -> dict[str, _Peak]:
        return spin_peaks(view, capture, self.options.peaks)

    def _observe(self, tag: TagEstimate, target: Tag, view: SpinView, peaks: dict[str, _Peak],
                 book: ReferenceBook, serving: list[Tag]) -> SpinEstimate | None:
        """Bearing (Eq. 8–9) and distance (Eq. 11–14) of one target in one spin."""
        mine = peaks.get(target.epc)
        if mine is None:
            return None
        est, spin = mine.est, view.spin
        tag.spins[spin.id] = est
        if not raise_peak_flags(tag, est):
            return None
        t_tag = mine.t_s
        if self.options.correct_time:
            t_tag = self._correct_time(tag, est, view, book, serving)
        est.bearing_rad = float(view.rotation.azimuth_rad(t_tag))
        got = range_from_references(est.peak_rssi_dbm, spin.id, serving, book,
                                    self.options.max_distance_m, self.options.fallback, target.plane)
        est.details.update(got.details)
        for flag, reason in got.notes:
            tag.flag(flag, reason)
        if got.failure is not None:
            tag.flag(*got.failure)
        est.distance_m = got.distance_m
        return est

    @staticmethod
    def _correct_time(tag: TagEstimate, est: SpinEstimate, view: SpinView, book: ReferenceBook,
                      serving: list[Tag]) -> float:
        """Eq. 9 with the tag's own references read in the spin or, when none was, with any
        reference the spin read (the offset is the turntable's, not the tag array's)."""
        wanted = {r.epc for r in serving}
        refs = [p for p in book.by_spin.get(view.spin.id, []) if p.tag.epc in wanted] \
            or book.by_spin.get(view.spin.id, [])
        if not refs:
            tag.flag("no_time_correction", f"spin {view.spin.id}: no reference peak")
            return est.peak_t_s
        offsets = [theoretical_peak_time(view.rotation, view.antenna, p.tag, p.t_s) - p.t_s for p in refs]
        est.details.update(time_correction_s=float(np.mean(offsets)),
                           time_references=[p.tag.epc for p in refs])
        return corrected_peak_time(est.peak_t_s, offsets)

    # -------------------------------------------------------------------- geometry

    def locate_2d(self, tag: TagEstimate, plane: Plane, views: dict[str, SpinView]) -> None:
        """Eq. 15 (generalised) from every spin with a bearing and a distance; mean."""
        fixes = [fix_on_plane(tag, est, views[sid].antenna, plane, self.options.branch)
                 for sid, est in tag.spins.items()
                 if est.bearing_rad is not None and est.distance_m is not None]
        fixes = [f for f in fixes if f is not None]
        if fixes:
            tag.position_m = np.mean(fixes, axis=0)

    def locate_3d(self, tag: TagEstimate, views: dict[str, SpinView]) -> None:
        """§5.6 from the two antenna positions that saw the tag best (highest peak)."""
        best: dict[str, SpinEstimate] = {}
        for sid, est in tag.spins.items():
            if est.bearing_rad is None or est.distance_m is None:
                continue
            ant = views[sid].antenna.id
            if ant not in best or est.peak_rssi_dbm > best[ant].peak_rssi_dbm:
                best[ant] = est
        if len(best) < 2:
            tag.flag("needs_two_antennas", f"usable spins from {len(best)} antenna position(s)")
            return
        ea, eb = sorted(best.values(), key=lambda e: -e.peak_rssi_dbm)[:2]
        ant_a, ant_b = views[ea.spin].antenna, views[eb.spin].antenna
        pa, pb = ant_a.phase_centre_m(ea.bearing_rad), ant_b.phase_centre_m(eb.bearing_rad)
        variant, branch = self.options.variant_3d, self.options.branch
        if variant == "aoa":  # idea 1: bearings cross in x-y; distances give z
            xy = geo.intersect_bearings(pa, ea.bearing_rad, pb, eb.bearing_rad)
            if xy is None:
                tag.flag("rays_parallel", f"spins {ea.spin}, {eb.spin}")
                return
            zs = [geo.height_from_distance(xy, p, e.distance_m, branch) for p, e in
                  ((pa, ea), (pb, eb))]
            short = [f"spin {e.spin}: distance {e.distance_m:.3f} m is shorter than the horizontal "
                     f"reach {float(np.linalg.norm(xy - p[:2])):.3f} m to the bearings' crossing, so its "
                     f"height is the antenna's, {p[2]:.3f} m"
                     for (_, s), p, e in zip(zs, (pa, pb), (ea, eb), strict=True) if s]
            if short:
                tag.flag("distance_short", "; ".join(short) + "; z is the mean of both spins' heights")
            tag.position_m = np.array([xy[0], xy[1], np.mean([z for z, _ in zs])])
            return
        frame = geo.PairFrame.between(pa, pb)
        y_loop, r_loop = geo.sphere_loop(ea.distance_m, eb.distance_m, frame.baseline_m)
        if variant == "sphere":  # idea 2: the spheres' loop is a plane; then 2-D per antenna
            loop = Plane("loop", frame.to_world(0.0, y_loop, 0.0), frame.y_axis)
            fixes = [geo.locate_on_plane(p, e.bearing_rad, e.distance_m, loop, branch)
                     for p, e in ((pa, ea), (pb, eb))]
            good = [f.position_m for f in fixes if f.position_m is not None]
            if not good:
                tag.flag("bearing_misses_plane", fixes[0].reason)
                return
            short = [e.spin for f, e in zip(fixes, (ea, eb), strict=True) if f.short]
            if short:
                tag.flag("distance_short", f"spin(s) {', '.join(short)}: the distance is shorter than "
                         "the reach to the loop; that fix is at the antenna's height")
            tag.position_m = np.mean(good, axis=0)
            return
        # idea 3, Eq. 16-18: y from the loop, x from both bearings, z back from the loop
        a1 = frame.angle_from_baseline(ea.bearing_rad, at_b=False)
        a2 = frame.angle_from_baseline(eb.bearing_rad, at_b=True)
        x = geo.eq18_x(ea.distance_m, eb.distance_m, r_loop, a1, a2, y_loop, frame.baseline_m)
        dz, short = geo.z_on_loop(x, r_loop, branch)
        if short:
            tag.flag("distance_short", f"Eq. 18 gives |x| = {abs(x):.3f} m beyond the loop's "
                     f"radius {r_loop:.3f} m; z set to the antenna height")
        tag.position_m = frame.to_world(x, y_loop, dz)

    # -------------------------------------------------------------------- all tags

    def estimate(self, capture: Capture) -> Estimates:
        scene = capture.scene
        views = {v.spin.id: v for v in spin_views(capture)}
        peaks = {sid: self._peaks(v, capture) for sid, v in views.items()}
        tags, references = [], scene.references
        book = ReferenceBook.build(views, peaks, references, self.options.references)
        for target in scene.targets:
            tag = new_estimate(target)
            serving = scene.references_for(target, references)
            for sid, view in views.items():
                self._observe(tag, target, view, peaks[sid], book, serving)
            self.place(tag, target, capture, views)
            tags.append(tag)
        references = []
        for ref in scene.references:
            est = new_estimate(ref)
            for sid, view in views.items():
                if ref.epc in peaks[sid]:
                    p = peaks[sid][ref.epc].est
                    if p.peak_t_s is not None:
                        p.bearing_rad = float(view.rotation.azimuth_rad(p.peak_t_s))
                        p.distance_m = reference_distance(view.antenna, ref)
                    est.spins[sid] = p
            references.append(est)
        return Estimates(self.name, tags, references, self.options_dict())


class PaperAoA3D(PaperMethod):
    name = "paper-3d-aoa"
    summary = "ANTspin with §5.6 idea 1: bearings cross in x-y, distance gives z"

    def __init__(self, **options):
        super().__init__(**{"variant_3d": "aoa", **options})


class PaperSphere3D(PaperMethod):
    name = "paper-3d-sphere"
    summary = "ANTspin with §5.6 idea 2: two distance spheres meet in a loop, then 2-D"

    def __init__(self, **options):
        super().__init__(**{"variant_3d": "sphere", **options})


__all__ = ["PaperAoA3D", "PaperMethod", "PaperOptions", "PaperSphere3D", "choose_reference_pair",
           "corrected_peak_time", "corrected_rotation_angle", "reference_distance",
           "rotation_angle", "theoretical_peak_time"]
