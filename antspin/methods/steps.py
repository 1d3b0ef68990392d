"""Steps more than one method uses, each written once: a method module imports what it needs.

Per spin: §5.2 on every tag the spin read (`spin_peaks`), the tag's flags from it
(`raise_peak_flags`) and the generalised Eq. 15 from one spin's bearing and distance
(`fix_on_plane`, the default 2-D placement of `Method.locate_2d`).

Reference tags (Shen et al. 2019): T_R1 of Eq. 9 (`theoretical_peak_time`), d_r of Eq. 11
(`reference_distance`), the §6.4.4 pair (`choose_reference_pair`), and the distance from
references with its fallbacks (`range_from_references`: Eq. 11–14 on a pair,
`two_reference_range`, then Eq. 1), against every usable reference peak of the capture
(`ReferenceBook`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import geometry as geo
from ..capture import Capture
from ..estimate import SpinEstimate, TagEstimate
from ..pathloss import (
    EXPONENT_RANGE,
    FREE_SPACE_EXPONENT,
    distance_from_anchors,
    distance_from_pair,
    fit_log_distance,
)
from ..peaks import PeakParams, fit_peaks
from ..rotation import Rotation, wrap_pi
from ..scene import Antenna, Plane, Tag

if TYPE_CHECKING:  # base imports this module (for fix_on_plane)
    from .base import SpinView

# ---------------------------------------------------------------------------- per spin


@dataclass
class SpinPeak:
    """A tag's §5.2 peak in one spin, before geometry: its estimate so far (peak time and
    RSSI, fit, flags) and the observed T_Tag (None: no peak)."""

    est: SpinEstimate
    t_s: float | None


def spin_peaks(view: SpinView, capture: Capture, params: PeakParams) -> dict[str, SpinPeak]:
    """§5.2 (`antspin.peaks.fit_peaks`, Eq. 5–7) on every tag read in one spin, by EPC."""
    reads, out = capture.reads, {}
    tags = [(reads.t_s[idx], reads.rssi_dbm[idx]) for idx in view.reads.values()]
    fits = fit_peaks(tags, view.spin, params)
    for epc, fit in zip(view.reads, fits, strict=True):
        est = SpinEstimate(spin=view.spin.id, peak_t_s=fit.peak_t_s, peak_rssi_dbm=fit.peak_rssi_dbm,
                           fit=fit)
        if fit.flag:
            est.flags.append(fit.flag)
            est.details["reason"] = fit.reason
        for flag, reason in fit.notes:
            est.flags.append(flag)
            est.details[flag] = reason
        out[epc] = SpinPeak(est, fit.peak_t_s)
    return out


def raise_peak_flags(tag: TagEstimate, est: SpinEstimate) -> bool:
    """Copy one spin's §5.2 outcome onto the tag: each rescue the peak fit used and, when
    it found no peak, why. True when the spin has a peak."""
    for flag, reason in (est.fit.notes if est.fit is not None else ()):
        tag.flag(flag, f"spin {est.spin}: {reason}")
    if est.peak_t_s is None:
        tag.flag(est.flags[0], f"spin {est.spin}: {est.details.get('reason')}")
        return False
    return True


def fix_on_plane(tag: TagEstimate, est: SpinEstimate, antenna: Antenna, plane: Plane,
                 branch: str) -> np.ndarray | None:
    """One spin's 2-D position (generalised Eq. 15) from its bearing and distance, raising
    the tag's flags when the ray misses the plane or the distance falls short of it."""
    origin = antenna.phase_centre_m(est.bearing_rad)
    fix = geo.locate_on_plane(origin, est.bearing_rad, est.distance_m, plane, branch)
    est.details["theta_deg"] = math.degrees(fix.theta_rad)
    if fix.position_m is None:
        tag.flag("bearing_misses_plane", f"spin {est.spin}: {fix.reason}")
    elif fix.short:
        tag.flag("distance_short", f"spin {est.spin}: {fix.reason}")
    return fix.position_m


# ---------------------------------------------------------------------------- reference tags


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


def reference_distance(antenna: Antenna, ref: Tag) -> float:
    """d_r of Eq. 11: from the antenna's phase centre (when facing the reference) to it."""
    d = ref.position_m - antenna.position_m
    centre = antenna.phase_centre_m(math.atan2(d[1], d[0]))
    return float(np.linalg.norm(ref.position_m - centre))


def choose_reference_pair(distances_m: Sequence[float]) -> tuple[int, int] | None:
    """Which two references to use, by index into their distances from the antenna: the
    pair farthest apart in log distance (§6.4.4: diagonal corners, "the difference of data
    between the two reference tags is the largest", give the smallest error). None when
    no two distances differ."""
    best, best_spread = None, 0.0
    for i, j in itertools.combinations(range(len(distances_m)), 2):
        spread = abs(math.log(distances_m[i] / distances_m[j]))
        if spread > best_spread:
            best, best_spread = (i, j), spread
    return best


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
    def build(cls, views: dict[str, SpinView], peaks: dict[str, dict[str, SpinPeak]],
              references: list[Tag], allowed: tuple[str, ...] | None = None) -> ReferenceBook:
        """From each spin's `spin_peaks`; ``allowed``: the EPCs references may be chosen
        from (None: all)."""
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


def two_reference_range(rssi_dbm: float, pool: list[RefPeak], max_distance_m: float
                        ) -> tuple[float | None, dict, tuple[str, str] | None]:
    """Eq. 11–14 (`antspin.pathloss.distance_from_pair`, with its guards) on the pair of
    ``pool`` farthest apart in log distance (§6.4.4). Returns the distance (None when
    the pair gives none), the details to keep on the spin, and the failure's flag and
    reason naming the references."""
    pair = choose_reference_pair([p.distance_m for p in pool])
    if pair is None:
        return None, {}, ("reference_missing", f"{len(pool)} usable reference peak(s)")
    r1, r2 = pool[pair[0]], pool[pair[1]]
    got = distance_from_pair(rssi_dbm, r1.rssi_dbm, r2.rssi_dbm, r1.distance_m, r2.distance_m,
                             max_distance_m)
    if got.failure == "reference_degenerate":
        return None, {}, ("reference_degenerate", f"references {r1.tag.epc}, {r2.tag.epc} give equal "
                          f"peaks ({r1.rssi_dbm:.2f} dBm) or distances ({r1.distance_m:.3f} m)")
    details = dict(references=[r1.tag.epc, r2.tag.epc], path_loss_exponent=got.exponent)
    if got.failure == "reference_inconsistent":
        return None, details, ("reference_inconsistent", f"references {r1.tag.epc} ({r1.rssi_dbm:.1f} dBm, "
                               f"{r1.distance_m:.2f} m) and {r2.tag.epc} ({r2.rssi_dbm:.1f} dBm, "
                               f"{r2.distance_m:.2f} m) give a path-loss exponent n = {got.exponent:.2f}")
    if got.failure == "distance_implausible":
        return None, details, ("distance_implausible", f"Eq. 14 gives {got.eq14_m:.3g} m from references "
                               f"{r1.tag.epc} ({r1.rssi_dbm:.1f} dBm, {r1.distance_m:.2f} m) and "
                               f"{r2.tag.epc} ({r2.rssi_dbm:.1f} dBm, {r2.distance_m:.2f} m)")
    return got.distance_m, details, None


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

    Each fallback is noted with the reason the step before failed. ``fallback`` False
    stops after 1 (the paper alone); ``plane`` is the target's, to name other planes'
    references in the notes."""
    wanted = {r.epc for r in serving}
    own = [p for p in book.by_spin.get(spin_id, []) if p.tag.epc in wanted]
    distance, details, failure = two_reference_range(rssi_dbm, own, max_distance_m)
    if distance is not None or not fallback:
        return Ranging(distance, details, [], failure and (failure[0], f"spin {spin_id}: {failure[1]}"
                                                          f" among {sorted(wanted)}"))
    why = f"spin {spin_id}: {failure[1]} among the tag's own references {sorted(wanted)}"
    pool = book.of_antenna(spin_id)
    if len(pool) > len(own):
        d2, det2, fail2 = two_reference_range(rssi_dbm, pool, max_distance_m)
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


__all__ = ["RefPeak", "ReferenceBook", "Ranging", "SpinPeak", "choose_reference_pair", "fix_on_plane",
           "range_from_references", "raise_peak_flags", "reference_distance", "spin_peaks",
           "theoretical_peak_time", "two_reference_range"]
