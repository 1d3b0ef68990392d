"""Our estimator: the ANTspin bearing, ranged by the phase across the hopping channels.

The reader hops over many carriers (50 in the FCC band). A tag's phase on carrier f is
``4 pi f d / c + theta_reader(f) + theta_tag`` (Shen Eq. 2): the reader's offset depends
on the channel, the tag's on the tag. For a target T and a reference R read near their
peaks in the same spin, the per-channel difference

    phi_T(f) - phi_R(f) = 4 pi f (d_T - d_R) / c + (theta_T - theta_R)

cancels the reader's offsets; its slope across the band is 4 pi (d_T - d_R) / c
(`phase_slope_ranges`). Real readers report a phase that may be off by pi on any read
(Impinj, "Low Level User Data Support": "PI radians of ambiguity"; ~7 % of a real R420's
reads, shared/facts/real-reader-data.md), so every phase is doubled first: 2 phi is
blind to pi (`SpinPhasors`), and the slope of 2 (phi_T - phi_R) is found by a
coherent search over d_T - d_R (the peak of |sum_f w(f) exp(-j 8 pi f delta / c)|,
which needs no unwrapping and lets inconsistent carriers count less), then refined by a
line fit. Carriers 500 kHz apart make the doubled difference ambiguous only every 75 m.
Every tag of a spin is ranged against each reference in one search.
This is multi-frequency phase ranging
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

Uncertainty that the fits cannot see (fading, ripple, an asymmetric lobe, multipath on
the phase) is measured on the references of the same capture (`ReferenceCalibration`):
each reference is located as if it were a target, its bearing corrected by the other
references and its range taken against each of them, and the scatter of those residuals
beyond what their own fits explain is added to every target's variance.

Position: the generalised Eq. 15 on the tag's plane per spin, or for a tag without a
plane a weighted least-squares fit of x, y, z to every spin's bearing and distance
(two antenna positions: four equations, three unknowns). Every position carries a
covariance, propagated from the bearing and distance variances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import geometry as geo
from ..capture import Capture
from ..estimate import SpinEstimate, TagEstimate
from ..phase_ranging import SPEED_OF_LIGHT_M_S
from ..reads import Reads
from ..robust import correlation_inflation, excess_sd, masked_correlation_inflation
from ..rotation import wrap_pi
from ..scene import Antenna, Plane, Scene, Tag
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

#: Half-width of the part of the main lobe whose reads give a tag's phases: about the
#: two-way beam's half-power half-width, where the tag is read well.
PHASE_LOBE_DEG = 30.0


@dataclass(frozen=True)
class SpinPhasors:
    """Every tag's doubled phasors in one spin on the carriers any of them was read on: per
    tag and carrier the mean of exp(2 j phi) over its reads (NaNs dropped), the doubled
    phase, which a reader's pi ambiguity leaves unchanged (its magnitude, 1 when the reads
    agree, says how consistent the carrier's reads were). ``z`` (tags x carriers, 0 where a
    tag has none), ``have`` its mask, the carriers (MHz) and each tag's row by EPC."""

    z: np.ndarray
    have: np.ndarray
    carriers_mhz: np.ndarray
    row: dict[str, int]

    @classmethod
    def of(cls, reads: Reads, kept: dict[str, np.ndarray]) -> SpinPhasors:
        """``kept``: each tag's read indices (`MultichannelMethod._kept`)."""
        epcs = list(kept)
        idx = np.concatenate([kept[e] for e in epcs]) if epcs else np.zeros(0, dtype=np.intp)
        who = np.repeat(np.arange(len(epcs)), [kept[e].size for e in epcs])
        ph, ch = reads.phase_rad[idx], reads.channel_mhz[idx]
        ok = ~np.isnan(ph) & ~np.isnan(ch)
        carriers, col = np.unique(ch[ok], return_inverse=True)
        flat = who[ok] * carriers.size + col
        size = len(epcs) * carriers.size
        sums = np.bincount(flat, weights=np.cos(2 * ph[ok]), minlength=size) \
            + 1j * np.bincount(flat, weights=np.sin(2 * ph[ok]), minlength=size)
        counts = np.bincount(flat, minlength=size)
        have = (counts > 0).reshape(len(epcs), carriers.size)
        z = np.where(have, sums.reshape(have.shape) / np.maximum(counts.reshape(have.shape), 1), 0)
        return cls(z, have, carriers, {e: i for i, e in enumerate(epcs)})

    def channels(self, epc: str) -> int:
        return int(self.have[self.row[epc]].sum()) if epc in self.row else 0


def phase_slope_ranges(phasors: SpinPhasors, targets: list[str], reference: str, reference_distance_m: float,
                       min_channels: int = 5, max_offset_m: float = 10.0
                       ) -> dict[str, tuple[float, float]]:
    """d_T of many targets from the slope of 2 (phi_T(f) - phi_R(f)) over the carriers each
    shares with one reference R of the same spin (`SpinPhasors`), all in one coherent
    search over a matrix of carriers.

    The offset delta = d_T - d_R maximises |sum_f w(f) exp(-j 8 pi f delta / c)| over
    |delta| <= ``max_offset_m`` with d_T at least 5 cm (w the per-carrier products,
    normalised; 10 cm steps: the peak is ~3 m wide over the FCC band, and 5 cm off it the
    phases left bend by under 0.05 rad across the band, which the line fit takes up);
    the phases left after removing it are fitted by a line, whose slope refines delta and
    whose residuals give its standard error (inflated for correlated neighbouring
    carriers: multipath bends the phase smoothly across the band). By EPC, (distance,
    standard error) of the targets with ``min_channels`` carriers in common with R."""
    if reference not in phasors.row:
        return {}
    rows = [phasors.row[e] for e in targets if e in phasors.row]
    names = [e for e in targets if e in phasors.row]
    ref = phasors.z[phasors.row[reference]]
    common = phasors.have[rows] & phasors.have[phasors.row[reference]][None, :]
    n = common.sum(axis=1)
    use = n >= min_channels
    common, n = common[use], n[use]
    names = [e for e, u in zip(names, use, strict=True) if u]
    if not names:
        return {}
    w = np.where(common, phasors.z[np.array(rows)[use]] * np.conj(ref)[None, :], 0)
    w = np.where(common, w / np.maximum(np.abs(w), 1e-12), 0)
    f_hz = phasors.carriers_mhz * 1e6
    x = np.where(common, f_hz[None, :] - (np.sum(np.where(common, f_hz, 0), axis=1) / n)[:, None], 0.0)
    k = 8 * math.pi / SPEED_OF_LIGHT_M_S  # rad per (Hz m) of the doubled difference
    grid = np.arange(max(-max_offset_m, 0.05 - reference_distance_m), max_offset_m + 1e-9, 0.1)
    # |sum_f w exp(-j k x delta)| on the grid; measured from one frequency for all rows (the
    # modulus does not depend on where f is measured from)
    steer = np.exp(-1j * k * np.outer(grid, f_hz - f_hz.mean()))
    delta = grid[np.argmax(np.abs(steer @ w.T), axis=0)]
    resid = np.where(common, np.angle(w * np.exp(-1j * k * delta[:, None] * x)), 0.0)
    centre = np.angle(np.sum(np.where(common, np.exp(1j * resid), 0), axis=1) / n)
    resid = np.where(common, np.angle(np.exp(1j * (resid - centre[:, None]))), 0.0)
    xx = np.sum(x * x, axis=1)
    slope = np.sum(x * resid, axis=1) / xx
    line = np.where(common, resid - slope[:, None] * x, 0.0)
    dof = np.maximum(n - 2, 1)
    slope_se = np.sqrt(np.sum(line * line, axis=1) / dof / xx * masked_correlation_inflation(line, common))
    d = reference_distance_m + delta + slope / k
    return {e: (float(d[i]), float(slope_se[i] / k)) for i, e in enumerate(names)}


def vertex_time_variance(fit) -> float:
    """Variance of the parabola's vertex t* = -b / 2a: the delta method on the covariance
    of the Eq. 5–7 least squares, with the noise taken from the raw reads' residuals. A
    peak taken as the middle of the lobe's top (`antspin.peaks.lobe_centre`, no parabola)
    is uniform over that region: its width squared over 12."""
    if fit.coeffs is None:
        return (fit.window_s[1] - fit.window_s[0]) ** 2 / 12.0
    a, b, c = fit.coeffs
    order = np.argsort(fit.t_s[fit.kept], kind="stable")
    t = fit.t_s[fit.kept][order] - fit.t_ref_s
    y = fit.rssi_dbm[fit.kept][order]
    design = np.column_stack([t * t, t, np.ones_like(t)])
    resid = y - design @ np.array([a, b, c])
    sigma2 = float(np.dot(resid, resid)) / max(t.size - 3, 1)
    cov = sigma2 * np.linalg.inv(design.T @ design)
    grad = np.array([b / (2 * a * a), -1 / (2 * a), 0.0])
    return float(grad @ cov @ grad) * correlation_inflation(resid) + flatness_variance(fit, t, a)


def flatness_variance(fit, t: np.ndarray, a: float) -> float:
    """Where the parabola is flat, a smooth ripple of delta dB (the denoised curve minus
    the parabola: fading and multipath the wavelet keeps) can move its top anywhere within
    +-sqrt(delta / |a|) of the vertex; uniform there, its variance is delta / (3 |a|)."""
    if fit.denoised_dbm.size != t.size:
        return 0.0
    ripple = fit.denoised_dbm - fit.curve(t + fit.t_ref_s)
    return float(np.sqrt(np.mean(ripple * ripple))) / (3 * abs(a))


@dataclass(frozen=True)
class ReferenceCalibration:
    """Systematic error measured on the capture's references (leave one out): the
    variance of their bearing and range residuals beyond their formal variances,
    ``sigma_sys^2 = max(0, mean(r^2 - s^2))`` (a random-effects estimate), widened for
    the few references it rests on: a new tag's error is then Student-t with k - 1
    degrees of freedom for k references, so sigma_sys is scaled by t_{k-1}(0.975) / 1.96
    (1.6 for four references, 6.5 for two); and how many residuals each rests on."""

    bearing_sd_rad: float = 0.0
    range_sd_m: float = 0.0
    bearings: int = 0
    ranges: int = 0

    @staticmethod
    def excess_sd(resid: list[float], formal: list[float], sources: int) -> float:
        """`antspin.robust.excess_sd`, widened."""
        sd, widen = excess_sd(resid, formal, sources)
        return sd * widen


@dataclass(frozen=True)
class MultichannelOptions(MethodOptions):
    """``peaks``, ``branch``: as `MethodOptions`. ``min_channels``:
    common carriers needed for a phase range. ``max_distance_m``: as for `paper`."""

    min_channels: int = 5
    max_distance_m: float = 20.0


@dataclass
class MultichannelState:
    """What `MultichannelMethod.prepare` computes once per capture, by spin id: §5.2 on
    every tag (then by EPC), the Eq. 9 offset (median, its standard error; NaN: no
    reference peak) and the per-carrier phasors (filled as tags are ranged); the
    reference peaks for the path-loss fallback (`ReferenceBook`), the calibration on the
    references, and the reads and scene they come from."""

    peaks: dict[str, dict[str, SpinPeak]]
    corrections: dict[str, tuple[float, float]]
    #: by spin: every tag's phasors (`SpinPhasors`), and by reference EPC every tag's phase
    #: range against it (`phase_slope_ranges`)
    phasors: dict[str, SpinPhasors]
    ranges: dict[str, dict[str, dict[str, tuple[float, float]]]]
    book: ReferenceBook
    calibration: ReferenceCalibration
    reads: Reads
    scene: Scene
    references: list[Tag]


class MultichannelMethod(Method[MultichannelState]):
    name = "multichannel"
    summary = built_in_summary("multichannel")
    reference = "this project; multi-frequency phase ranging after Zhou & Griffin, IEEE AWPL 2012"
    Options = MultichannelOptions
    options: MultichannelOptions

    # -------------------------------------------------------------------- per capture

    def prepare(self, capture: Capture, views: dict[str, SpinView]) -> MultichannelState:
        """§5.2 on every tag of every spin, each spin's Eq. 9 offset, the reference book and
        the calibration on the references (`MultichannelState`)."""
        scene = capture.scene
        references = scene.references
        peaks = {sid: spin_peaks(v, capture, self.options.peaks) for sid, v in views.items()}
        corrections = {sid: self._spin_correction(v, peaks[sid], references) for sid, v in views.items()}
        phasors = {sid: SpinPhasors.of(capture.reads, {e: self._kept(v, e, p) for e, p in peaks[sid].items()})
                   for sid, v in views.items()}
        ranges: dict[str, dict[str, dict[str, tuple[float, float]]]] = {sid: {} for sid in views}
        book = ReferenceBook.build(views, peaks, references)
        state = MultichannelState(peaks, corrections, phasors, ranges, book, ReferenceCalibration(),
                                  capture.reads, scene, references)
        state.calibration = self._calibrate(views, references, state)
        return state

    def _ranges(self, state: MultichannelState, view: SpinView, reference: Tag
                ) -> dict[str, tuple[float, float]]:
        """Every tag's phase range in ``view``'s spin against ``reference`` (by EPC), once."""
        sid = view.spin.id
        if reference.epc not in state.ranges[sid]:
            state.ranges[sid][reference.epc] = phase_slope_ranges(
                state.phasors[sid], list(state.peaks[sid]), reference.epc,
                reference_distance(view.antenna, reference), self.options.min_channels)
        return state.ranges[sid][reference.epc]

    def _spin_correction(self, view: SpinView, peaks: dict[str, SpinPeak], refs: list[Tag]
                         ) -> tuple[float, float]:
        """Eq. 9 offset from every reference peak of the spin: median and its spread (s)."""
        offsets = [theoretical_peak_time(view.rotation, view.antenna, r, peaks[r.epc].t_s) - peaks[r.epc].t_s
                   for r in refs if r.epc in peaks and peaks[r.epc].t_s is not None]
        if not offsets:
            return 0.0, math.nan
        spread = float(np.std(offsets) / math.sqrt(len(offsets))) if len(offsets) > 1 else 0.0
        return float(np.median(offsets)), spread

    def _calibrate(self, views: dict[str, SpinView], references: list[Tag], state: MultichannelState
                   ) -> ReferenceCalibration:
        """Locate every reference as a target, against the capture's other references."""
        peaks = state.peaks
        b_res, b_sd, r_res, r_sd, ranged = [], [], [], [], set()
        for sid, view in views.items():
            refs = [r for r in references if r.epc in peaks[sid] and peaks[sid][r.epc].t_s is not None]
            if len(refs) < 2:
                continue
            rate = view.spin.rate_rad_s
            offsets = {r.epc: theoretical_peak_time(view.rotation, view.antenna, r, peaks[sid][r.epc].t_s)
                       - peaks[sid][r.epc].t_s for r in refs}
            for r in refs:
                peak = peaks[sid][r.epc]
                others = [o for e, o in offsets.items() if e != r.epc]
                se = float(np.std(others) / math.sqrt(len(others))) if len(others) > 1 else 0.0
                bearing = float(view.rotation.azimuth_rad(peak.t_s + float(np.median(others))))
                d = r.position_m - view.antenna.position_m
                b_res.append(float(wrap_pi(bearing - math.atan2(d[1], d[0]))))
                b_sd.append(rate * math.sqrt(vertex_time_variance(peak.est.fit) + se * se))
                for o in refs:
                    if o.epc == r.epc:
                        continue
                    got = self._ranges(state, view, o).get(r.epc)
                    if got is not None:
                        r_res.append(got[0] - reference_distance(view.antenna, r))
                        r_sd.append(got[1])
                        ranged.add((sid, r.epc))
        return ReferenceCalibration(ReferenceCalibration.excess_sd(b_res, b_sd, len(b_res)),
                                    ReferenceCalibration.excess_sd(r_res, r_sd, len(ranged)),
                                    len(b_res), len(r_res))

    @staticmethod
    def _kept(view: SpinView, epc: str, peak: SpinPeak) -> np.ndarray:
        """The reads whose phases range a tag in one spin: those of its main lobe within
        ``PHASE_LOBE_DEG`` of the peak when the antenna turns on its axis (``arm_m`` 0: the
        distance, so the phase, does not change as it turns, and more carriers are common to
        target and reference), else those of its §5.2 window."""
        idx, fit = view.reads[epc], peak.est.fit
        if fit is None:
            return idx[:0]
        if view.antenna.arm_m == 0 and peak.t_s is not None:
            lo, hi = fit.window_s  # unwrapped, and holds the peak
            t_peak = peak.t_s if lo - 1e-9 <= peak.t_s <= hi + 1e-9 else peak.t_s + fit.turn_s
            near = np.abs(fit.t_s - t_peak) <= math.radians(PHASE_LOBE_DEG) / view.spin.rate_rad_s
            return idx[fit.block & near]
        return idx[fit.kept]

    # -------------------------------------------------------------------- per spin

    def observe(self, tag: TagEstimate, target: Tag, view: SpinView, state: MultichannelState
                ) -> SpinEstimate:
        """Bearing (§5.2 peak, Eq. 9 offset of every reference) and phase-slope range of one
        target in one spin, each with its standard deviation; path loss where no phase
        range is plausible."""
        sid = view.spin.id
        peaks, calibration = state.peaks[sid], state.calibration
        mine = peaks[target.epc]
        est, spin = mine.est, view.spin
        if not raise_peak_flags(tag, est):
            return est
        offset_s, offset_se_s = state.corrections[sid]
        if math.isnan(offset_se_s):
            tag.flag("no_time_correction", f"spin {spin.id}: no reference peak")
            offset_se_s = 0.0
        t_tag = mine.t_s + offset_s
        est.bearing_rad = float(view.rotation.azimuth_rad(t_tag))
        rate = spin.rate_rad_s
        var_t = vertex_time_variance(est.fit) + offset_se_s**2
        bearing_sd = math.hypot(rate * math.sqrt(var_t), calibration.bearing_sd_rad)
        est.details.update(time_correction_s=offset_s, bearing_sd_deg=math.degrees(bearing_sd))
        serving = state.scene.references_for(target, state.references)
        refs = [r for r in serving if r.epc in peaks and peaks[r.epc].t_s is not None]
        channels = state.phasors[sid].channels(target.epc)
        ranges = []
        for r in refs:
            got = self._ranges(state, view, r).get(target.epc)
            if got is not None and 0 < got[0] <= self.options.max_distance_m:
                ranges.append(got)
        if ranges:
            d = np.array([g[0] for g in ranges])
            se = np.array([g[1] for g in ranges])
            distance = float(np.median(d))
            sd = math.hypot(float(max(np.std(d) if d.size > 1 else 0.0, np.median(se))),
                            calibration.range_sd_m)
            est.details.update(ranging="phase", references=[r.epc for r in refs], channels=channels)
        else:
            tag.flag("phase_unavailable", f"spin {spin.id}: {channels} carriers with phase, no "
                     f"plausible phase range against {len(refs)} reference(s); ranged by path loss")
            got = range_from_references(est.peak_rssi_dbm, spin.id, serving, state.book,
                                        self.options.max_distance_m, plane=target.plane)
            for flag, reason in got.notes:
                tag.flag(flag, reason)
            if got.failure is not None:
                tag.flag(*got.failure)
                return est
            distance = got.distance_m
            # 3 dB of RSSI error (per-tag spread, multipath) is ~19 % of the distance at n = 4
            sd = 0.19 * distance
            est.details.update(ranging="path-loss", **got.details)
        if not 0 < distance <= self.options.max_distance_m:
            tag.flag("distance_implausible", f"spin {spin.id}: {distance:.3g} m")
            return est
        est.distance_m = distance
        est.details["distance_sd_m"] = sd
        return est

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
        """Eq. 15 (generalised) per spin with its covariance (`_plane_fix`); several spins
        combined by inverse-covariance weighting."""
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
                out.append(float(wrap_pi(math.atan2(v[1], v[0]) - e.bearing_rad)) / sb)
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
        from scipy.optimize import least_squares  # imported here: it costs half a second to load

        sol = least_squares(residuals, np.clip(start, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), method="trf")
        tag.position_m = sol.x
        if sol.active_mask[2] != 0:  # the fit wanted the other side of the antennas' height
            below = self.options.branch == "below"
            tag.flag("height_clamped", f"z held at the {self.options.branch} branch's bound, the "
                     f"{'lowest' if below else 'highest'} antenna's height {100 * height:.1f} cm: the "
                     f"bearings and distances put the tag {'above' if below else 'below'} it")
        # measurements that disagree beyond their sds widen the covariance (Birge ratio)
        dof = sol.fun.size - 3
        birge = max(1.0, 2 * float(sol.cost) / dof) if dof > 0 else 1.0
        try:
            tag.covariance_m2 = np.linalg.inv(sol.jac.T @ sol.jac) * birge
        except np.linalg.LinAlgError:
            tag.covariance_m2 = None
