"""Our estimator: the ANTspin bearing, ranged by the phase across the hopping channels.

The reader hops over many carriers (50 in the FCC band). A tag's phase on carrier f is
``4 pi f d / c + theta_reader(f) + theta_tag`` (Shen Eq. 2): the reader's offset depends
on the channel, the tag's on the tag. For a target T and a reference R read near their
peaks in the same spin, the per-channel difference

    phi_T(f) - phi_R(f) = 4 pi f (d_T - d_R) / c + (theta_T - theta_R)

cancels the reader's offsets; its slope across the band is 4 pi (d_T - d_R) / c. Carriers
500 kHz apart change it by 0.021 rad per metre of d_T - d_R, so it unwraps without
ambiguity up to ~300 m (`phase_slope_range`). This is multi-frequency phase ranging
(Zhou & Griffin, "Accurate phase-based ranging measurements for backscatter RFID tags",
IEEE AWPL 11, 2012; Wang's Eq. 13 with two carriers is its two-point case). Every
reference of the spin gives one range; their median is the distance and their spread
its uncertainty. Where the reads carry no phase or too few channels, it falls back to
the two-reference path loss of Shen Eq. 14 and flags ``phase_unavailable``.

Bearing: Shen §5.2 peak (Eq. 5–7), with the Eq. 9 time correction taken from every
reference of the spin (the turntable's latency and the antenna's squint belong to the
spin, not to one tag array), median of their offsets. Its uncertainty comes from the
parabola's least-squares covariance (delta method on t* = -b / 2a) and the spread of the
reference offsets.

Position: the generalised Eq. 15 on the tag's plane per spin, or for a tag without a
plane a weighted least-squares fit of x, y, z to every spin's bearing and distance
(two antenna positions: four equations, three unknowns). Every position carries a
covariance, propagated from the bearing and distance variances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .. import geometry as geo
from ..capture import Capture
from ..estimate import Estimates, SpinEstimate, TagEstimate
from ..pathloss import distance_from_references
from ..reads import Reads
from ..scene import Antenna, Plane, Tag
from .base import Method, PeakOptions, SpinView, new_estimate, spin_views
from .paper import _Peak, choose_reference_pair, reference_distance, spin_peaks, theoretical_peak_time

SPEED_OF_LIGHT_M_S = 299_792_458.0


def channel_phasors(phase_rad: np.ndarray, channel_mhz: np.ndarray) -> dict[float, complex]:
    """Mean unit phasor of the reads on each carrier (NaNs dropped)."""
    ok = ~np.isnan(phase_rad) & ~np.isnan(channel_mhz)
    carriers, which = np.unique(channel_mhz[ok], return_inverse=True)
    sums = np.zeros(carriers.size, dtype=complex)
    np.add.at(sums, which, np.exp(1j * phase_rad[ok]))
    counts = np.bincount(which, minlength=carriers.size)
    return {float(f): complex(z / n) for f, z, n in zip(carriers, sums, counts, strict=True)}


def phase_slope_range(target: dict[float, complex], reference: dict[float, complex],
                      reference_distance_m: float, min_channels: int = 5
                      ) -> tuple[float, float] | None:
    """d_T from the slope of phi_T(f) - phi_R(f) over the carriers both were read on.

    Returns (distance, standard error from the line fit), or None with fewer than
    ``min_channels`` common carriers. The difference is unwrapped in frequency order,
    which is safe while adjacent carriers are closer than c / (4 |d_T - d_R|)."""
    common = sorted(set(target) & set(reference))
    if len(common) < min_channels:
        return None
    f_hz = np.array(common) * 1e6
    diff = np.unwrap(np.angle([target[f] * np.conj(reference[f]) for f in common]))
    x = f_hz - f_hz.mean()
    slope = float(np.dot(x, diff - diff.mean()) / np.dot(x, x))
    resid = diff - diff.mean() - slope * x
    dof = max(len(common) - 2, 1)
    slope_se = math.sqrt(float(np.dot(resid, resid)) / dof / float(np.dot(x, x)))
    k = SPEED_OF_LIGHT_M_S / (4 * math.pi)
    return reference_distance_m + slope * k, slope_se * k


def vertex_time_variance(fit) -> float:
    """Variance of the parabola's vertex t* = -b / 2a: the delta method on the covariance
    of the Eq. 5–7 least squares, with the noise taken from the raw reads' residuals."""
    a, b, c = fit.coeffs
    order = np.argsort(fit.t_s[fit.kept], kind="stable")
    t = fit.t_s[fit.kept][order] - fit.t_ref_s
    y = fit.rssi_dbm[fit.kept][order]
    design = np.column_stack([t * t, t, np.ones_like(t)])
    resid = y - design @ np.array([a, b, c])
    sigma2 = float(np.dot(resid, resid)) / max(t.size - 3, 1)
    cov = sigma2 * np.linalg.inv(design.T @ design)
    grad = np.array([b / (2 * a * a), -1 / (2 * a), 0.0])
    return float(grad @ cov @ grad)


@dataclass(frozen=True)
class MultichannelOptions(PeakOptions):
    """``peaks``, ``branch``: as `PeakOptions`. ``min_channels``:
    common carriers needed for a phase range. ``max_distance_m``: as for `paper`."""

    min_channels: int = 5
    max_distance_m: float = 20.0


class MultichannelMethod(Method):
    name = "multichannel"
    summary = "ours: ANTspin bearing (all references) + phase slope across the hopping channels"
    reference = "this project; multi-frequency phase ranging after Zhou & Griffin, IEEE AWPL 2012"
    Options = MultichannelOptions

    # -------------------------------------------------------------------- per spin

    def _spin_correction(self, view: SpinView, peaks: dict[str, _Peak], refs: list[Tag]
                         ) -> tuple[float, float]:
        """Eq. 9 offset from every reference peak of the spin: median and its spread (s)."""
        offsets = [theoretical_peak_time(view.rotation, view.antenna, r, peaks[r.epc].t_s) - peaks[r.epc].t_s
                   for r in refs if r.epc in peaks and peaks[r.epc].t_s is not None]
        if not offsets:
            return 0.0, math.nan
        spread = float(np.std(offsets) / math.sqrt(len(offsets))) if len(offsets) > 1 else 0.0
        return float(np.median(offsets)), spread

    @staticmethod
    def _phasors(reads: Reads, view: SpinView, epc: str, peak: _Peak,
                 cache: dict[str, dict[float, complex]]) -> dict[float, complex]:
        """Per-carrier phasors of the reads in a tag's §5.2 window, once per tag and spin."""
        if epc not in cache:
            idx = view.reads[epc]
            kept = idx[peak.est.fit.kept] if peak.est.fit is not None else idx[:0]
            cache[epc] = channel_phasors(reads.phase_rad[kept], reads.channel_mhz[kept])
        return cache[epc]

    def _observe(self, tag: TagEstimate, target: Tag, view: SpinView, peaks: dict[str, _Peak],
                 correction: tuple[float, float], capture: Capture,
                 phasors: dict[str, dict[float, complex]], serving: list[Tag]) -> None:
        mine = peaks.get(target.epc)
        if mine is None:
            return
        est, spin = mine.est, view.spin
        tag.spins[spin.id] = est
        if mine.t_s is None:
            tag.flag(est.flags[0], f"spin {spin.id}: {est.details.get('reason')}")
            return
        offset_s, offset_se_s = correction
        if math.isnan(offset_se_s):
            tag.flag("no_time_correction", f"spin {spin.id}: no reference peak")
            offset_se_s = 0.0
        t_tag = mine.t_s + offset_s
        est.bearing_rad = float(view.rotation.azimuth_rad(t_tag))
        rate = spin.rate_rad_s
        var_t = vertex_time_variance(est.fit) + offset_se_s**2
        est.details.update(time_correction_s=offset_s, bearing_sd_deg=math.degrees(rate * math.sqrt(var_t)))
        refs = [r for r in serving if r.epc in peaks and peaks[r.epc].t_s is not None]
        mine_ph = self._phasors(capture.reads, view, target.epc, mine, phasors)
        ranges = []
        for r in refs:
            got = phase_slope_range(mine_ph, self._phasors(capture.reads, view, r.epc, peaks[r.epc], phasors),
                                    reference_distance(view.antenna, r), self.options.min_channels)
            if got is not None:
                ranges.append(got)
        if ranges:
            d = np.array([g[0] for g in ranges])
            se = np.array([g[1] for g in ranges])
            distance = float(np.median(d))
            sd = float(max(np.std(d) if d.size > 1 else 0.0, np.median(se)))
            est.details.update(ranging="phase", references=[r.epc for r in refs], channels=len(mine_ph))
        else:
            cand = [(r, reference_distance(view.antenna, r)) for r in refs]
            pair = choose_reference_pair(cand)
            tag.flag("phase_unavailable", f"spin {spin.id}: {len(mine_ph)} carriers with phase; "
                     "ranged by path loss (Eq. 14)")
            if pair is None:
                tag.flag("reference_missing", f"spin {spin.id}: {len(refs)} usable reference peak(s)")
                return
            (r1, d1), (r2, d2) = cand[pair[0]], cand[pair[1]]
            p1, p2 = peaks[r1.epc].est.peak_rssi_dbm, peaks[r2.epc].est.peak_rssi_dbm
            if abs(p1 - p2) < 1e-9:
                tag.flag("reference_degenerate", f"spin {spin.id}: equal reference peaks")
                return
            distance = float(distance_from_references(est.peak_rssi_dbm, p1, p2, d1, d2))
            # 3 dB of RSSI error (per-tag spread, multipath) is ~19 % of the distance at n = 4
            sd = 0.19 * distance
            est.details.update(ranging="path-loss", references=[r1.epc, r2.epc])
        if not 0 < distance <= self.options.max_distance_m:
            tag.flag("distance_implausible", f"spin {spin.id}: {distance:.3g} m")
            return
        est.distance_m = distance
        est.details["distance_sd_m"] = sd

    # -------------------------------------------------------------------- geometry

    @staticmethod
    def _sd(est: SpinEstimate) -> tuple[float, float]:
        return (math.radians(max(est.details.get("bearing_sd_deg", 0.5), 0.05)),
                max(est.details.get("distance_sd_m", 0.05), 0.005))

    def _plane_fix(self, tag: TagEstimate, est: SpinEstimate, antenna: Antenna, plane: Plane
                   ) -> tuple[np.ndarray, np.ndarray] | None:
        """Eq. 15 (generalised) and its covariance from the bearing and distance variances."""
        def solve(b, d):
            return geo.locate_on_plane(antenna.phase_centre_m(b), b, d, plane, self.options.branch)

        fix = solve(est.bearing_rad, est.distance_m)
        if fix.position_m is None:
            tag.flag("bearing_misses_plane", f"spin {est.spin}: {fix.reason}")
            return None
        if fix.short:
            tag.flag("distance_short", f"spin {est.spin}: {fix.reason}")
        sb, sd = self._sd(est)
        cols = []
        for db, dd in ((1e-4, 0.0), (0.0, 1e-4)):
            moved = solve(est.bearing_rad + db, est.distance_m + dd).position_m
            cols.append(np.zeros(3) if moved is None else (moved - fix.position_m) / 1e-4)
        jac = np.column_stack(cols)
        return fix.position_m, jac @ np.diag([sb * sb, sd * sd]) @ jac.T

    def locate_2d(self, tag: TagEstimate, plane: Plane, views: dict[str, SpinView]) -> None:
        fixes = [self._plane_fix(tag, e, views[sid].antenna, plane) for sid, e in tag.spins.items()
                 if e.bearing_rad is not None and e.distance_m is not None]
        fixes = [f for f in fixes if f is not None]
        if not fixes:
            return
        if len(fixes) == 1:
            tag.position_m, tag.covariance_m2 = fixes[0]
            return
        # inverse-covariance weighting (regularised: a 2-D fix is flat along the normal)
        info = [np.linalg.inv(c + 1e-8 * np.eye(3)) for _, c in fixes]
        cov = np.linalg.inv(sum(info))
        tag.position_m = cov @ sum(i @ p for i, (p, _) in zip(info, fixes, strict=True))
        tag.covariance_m2 = cov

    def locate_3d(self, tag: TagEstimate, views: dict[str, SpinView]) -> None:
        """Weighted least squares of x, y, z against every spin's bearing and distance."""
        obs = [(views[sid].antenna, e) for sid, e in tag.spins.items()
               if e.bearing_rad is not None and e.distance_m is not None]
        if len({a.id for a, _ in obs}) < 2:
            tag.flag("needs_two_antennas", f"usable spins from {len({a.id for a, _ in obs})} antenna "
                     "position(s)")
            return

        def residuals(p):
            out = []
            for ant, e in obs:
                sb, sd = self._sd(e)
                v = p - ant.phase_centre_m(e.bearing_rad)
                out.append(float(geo.wrap_pi(math.atan2(v[1], v[0]) - e.bearing_rad)) / sb)
                out.append((float(np.linalg.norm(v)) - e.distance_m) / sd)
            return np.array(out)

        # start from Eq. 16-18 (the spheres' loop and the bearings), which also places tags
        # in line with both antennas; keep to the branch (the problem is mirror-symmetric
        # in the antennas' height)
        (a1, e1), (a2, e2) = sorted(obs, key=lambda o: -o[1].peak_rssi_dbm)[:2]
        frame = geo.PairFrame.between(a1.position_m, a2.position_m)
        y, r = geo.sphere_loop(e1.distance_m, e2.distance_m, frame.baseline_m)
        x = geo.eq18_x(e1.distance_m, e2.distance_m, r, frame.angle_from_baseline(e1.bearing_rad, False),
                       frame.angle_from_baseline(e2.bearing_rad, True), y, frame.baseline_m)
        dz, _ = geo.z_on_loop(x, r, self.options.branch)
        start = frame.to_world(x, y, dz if abs(dz) > 1e-3 else (-1e-3 if self.options.branch == "below"
                                                                 else 1e-3))
        height = min(a.position_m[2] for a, _ in obs) if self.options.branch == "below" else max(
            a.position_m[2] for a, _ in obs)
        lo = np.array([-np.inf, -np.inf, -np.inf if self.options.branch == "below" else height])
        hi = np.array([np.inf, np.inf, height if self.options.branch == "below" else np.inf])
        sol = least_squares(residuals, np.clip(start, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), method="trf")
        tag.position_m = sol.x
        try:
            tag.covariance_m2 = np.linalg.inv(sol.jac.T @ sol.jac)
        except np.linalg.LinAlgError:
            tag.covariance_m2 = None

    # -------------------------------------------------------------------- all tags

    def locate(self, capture: Capture) -> Estimates:
        scene = capture.scene
        views = {v.spin.id: v for v in spin_views(capture)}
        peaks = {sid: spin_peaks(v, capture, self.options.peaks) for sid, v in views.items()}
        corrections = {sid: self._spin_correction(v, peaks[sid], scene.references)
                       for sid, v in views.items()}
        phasors: dict[str, dict] = {sid: {} for sid in views}
        tags, references = [], scene.references
        for target in scene.targets:
            tag = new_estimate(target)
            serving = scene.references_for(target, references)
            for sid, view in views.items():
                self._observe(tag, target, view, peaks[sid], corrections[sid], capture, phasors[sid],
                              serving)
            self.place(tag, target, capture, views)
            tags.append(tag)
        return Estimates(self.name, tags, [], self.options_dict())
