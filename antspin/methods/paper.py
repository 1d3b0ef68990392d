"""ANTspin: Shen, Zhang, Pang, Xu, Li, Xue, "ANTspin: Efficient Absolute Localization
Method of RFID Tags via Spinning Antenna", Sensors 19(10):2194, 2019.

Per tag and spin (`PaperMethod.observe`): §5.2 peak (`antspin.peaks.fit_peak`, Eq. 5–7);
rotation angle Eq. 8 corrected by the reference tags, Eq. 9 (`corrected_peak_time`);
distance from two references, Eq. 11–14 (`steps.range_from_references`). Then 2-D,
Eq. 15 (`Method.locate_2d`) for tags on a known plane, or 3-D from two antenna positions
by one of §5.6's three ideas (`PaperMethod.locate_3d`): ``aoa`` (1), ``sphere`` (2) or
``eq18`` (3, Eq. 16–18, the paper's default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import geometry as geo
from ..capture import Capture
from ..estimate import SpinEstimate, TagEstimate
from ..scene import Plane, Scene, Tag
from . import built_in_summary
from .base import Method, MethodOptions, SpinView
from .steps import (
    ReferenceBook,
    SpinPeak,
    raise_peak_flags,
    range_from_references,
    reference_distance,
    spin_peaks,
    theoretical_peak_time,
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


def corrected_peak_time(t_tag_s: float, offsets_s: list[float]) -> float:
    """Eq. 9 in time: T_Tag + (T_R1 - T_R2), the offset averaged over the references
    ("with two references use both"). Its rotation angle (Eq. 8 of this time) is Eq. 9."""
    return t_tag_s + (float(np.mean(offsets_s)) if offsets_s else 0.0)


@dataclass(frozen=True)
class PaperOptions(MethodOptions):
    """``peaks``, ``branch``: as `MethodOptions`. ``correct_time``: apply Eq. 9. ``variant_3d``: §5.6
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
class PaperState:
    """What `PaperMethod.prepare` computes once per capture: §5.2 on every tag of every
    spin (by spin id, then EPC), the reference peaks (`ReferenceBook`), and the scene
    with its references, to find those serving each target."""

    peaks: dict[str, dict[str, SpinPeak]]
    book: ReferenceBook
    scene: Scene
    references: list[Tag]
    # Eq. 9's offsets by spin and the references used: the same for every target they serve
    time_offsets: dict[tuple[str, tuple[str, ...]], list[float]] = field(default_factory=dict)

    def serving(self, target: Tag) -> list[Tag]:
        """The references of ``target``'s array (`antspin.scene.Scene.references_for`)."""
        return self.scene.references_for(target, self.references)


class PaperMethod(Method[PaperState]):
    name = "paper"
    summary = built_in_summary("paper")
    reference = "Shen et al., Sensors 19(10):2194, 2019"
    Options = PaperOptions
    options: PaperOptions
    reports_references = True

    # -------------------------------------------------------------------- per spin

    def prepare(self, capture: Capture, views: dict[str, SpinView]) -> PaperState:
        """§5.2 on every tag of every spin (`spin_peaks`) and the reference peaks Eq. 9 and
        Eq. 11–14 use (`ReferenceBook`)."""
        peaks = {sid: spin_peaks(v, capture, self.options.peaks) for sid, v in views.items()}
        scene = capture.scene
        references = scene.references
        return PaperState(peaks, ReferenceBook.build(views, peaks, references, self.options.references),
                          scene, references)

    def observe(self, tag: TagEstimate, target: Tag, view: SpinView, state: PaperState) -> SpinEstimate:
        """Bearing (Eq. 8–9) and distance (Eq. 11–14) of one target in one spin."""
        mine = state.peaks[view.spin.id][target.epc]
        est, spin = mine.est, view.spin
        if not raise_peak_flags(tag, est):
            return est
        serving = state.serving(target)
        t_tag = mine.t_s
        if self.options.correct_time:
            t_tag = self._correct_time(tag, est, view, state.book, serving, state.time_offsets)
        est.bearing_rad = float(view.rotation.azimuth_rad(t_tag))
        got = range_from_references(est.peak_rssi_dbm, spin.id, serving, state.book,
                                    self.options.max_distance_m, self.options.fallback, target.plane)
        est.details.update(got.details)
        for flag, reason in got.notes:
            tag.flag(flag, reason)
        if got.failure is not None:
            tag.flag(*got.failure)
        est.distance_m = got.distance_m
        return est

    def observe_reference(self, ref: Tag, view: SpinView, state: PaperState) -> SpinEstimate:
        """A reference's own peak, its bearing uncorrected (Eq. 8) and its known distance
        (d_r), for the viewers."""
        est = state.peaks[view.spin.id][ref.epc].est
        if est.peak_t_s is not None:
            est.bearing_rad = float(view.rotation.azimuth_rad(est.peak_t_s))
            est.distance_m = reference_distance(view.antenna, ref)
        return est

    @staticmethod
    def _correct_time(tag: TagEstimate, est: SpinEstimate, view: SpinView, book: ReferenceBook,
                      serving: list[Tag], cache: dict | None = None) -> float:
        """Eq. 9 with the tag's own references read in the spin or, when none was, with any
        reference the spin read (the offset is the turntable's, not the tag array's).
        ``cache``: offsets already found, by spin and references."""
        wanted = {r.epc for r in serving}
        refs = [p for p in book.by_spin.get(view.spin.id, []) if p.tag.epc in wanted] \
            or book.by_spin.get(view.spin.id, [])
        if not refs:
            tag.flag("no_time_correction", f"spin {view.spin.id}: no reference peak")
            return est.peak_t_s
        key = (view.spin.id, tuple(p.tag.epc for p in refs))
        offsets = None if cache is None else cache.get(key)
        if offsets is None:
            offsets = [theoretical_peak_time(view.rotation, view.antenna, p.tag, p.t_s) - p.t_s for p in refs]
            if cache is not None:
                cache[key] = offsets
        est.details.update(time_correction_s=float(np.mean(offsets)),
                           time_references=[p.tag.epc for p in refs])
        return corrected_peak_time(est.peak_t_s, offsets)

    # -------------------------------------------------------------------- geometry
    # 2-D: Eq. 15 per spin, their mean (`Method.locate_2d`)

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


class PaperAoA3D(PaperMethod):
    name = "paper-3d-aoa"
    summary = built_in_summary("paper-3d-aoa")

    def __init__(self, **options):
        super().__init__(**{"variant_3d": "aoa", **options})


class PaperSphere3D(PaperMethod):
    name = "paper-3d-sphere"
    summary = built_in_summary("paper-3d-sphere")

    def __init__(self, **options):
        super().__init__(**{"variant_3d": "sphere", **options})


__all__ = ["PaperAoA3D", "PaperMethod", "PaperOptions", "PaperSphere3D", "PaperState", "corrected_peak_time",
           "corrected_rotation_angle", "rotation_angle"]
