"""The expected error of a layout, without simulating a capture of it: a noise floor and a
multipath bias.

`antspin.sim.bound` bounds a tag from the reads a simulated capture holds. The planner
needs an error for a layout nobody has simulated yet, fast enough to follow an antenna or
a reference dragged in the studio (a 100-tag shelf in well under a second). Three parts:

1. **Expected reads instead of drawn ones.** On a grid of boresight azimuths, each tag's
   expected read count is the simulator's own inventory model (`antspin.sim.inventory`,
   `antspin.sim.simulate`) without its dice: the probability it is powered (logistic
   around its chip sensitivity, averaged over carriers: the reader hops over them), the
   Gen2 aggregate rate shared among the tags powered at that azimuth and the antennas
   spinning at that time, and the probability its reply is decoded. Tags take the
   family's typical gain and sensitivity, with the coupling loss of close neighbours.
2. **The calibration the estimator draws from the references**, as nuisance parameters
   estimated from the references first (a two-stage bound: the calibration's covariance
   adds to each target's through its leverage):

   - timing: with two references or more in a spin, its start offset and speed error
     (``bearing error = delta + epsilon * angle turned``; `antspin.timing`): the target's
     bearing variance gains ``g^T C g``, ``g = [1, angle turned]``, C the inverse of the
     references' bearing information on (delta, epsilon) plus the estimator's prior on
     epsilon (``antspin.timing.SPEED_PRIOR_FRAC``). With one, the offset alone, and
     the speed error's spread (``turntable_speed_error_sigma_frac``) acts over the angle
     between them; with none, the start latency's spread as well.
   - phase: each carrier's offset is calibrated on the references, whose distances are
     known, so a target's range from the phase slope inherits the references' phase
     information (``1 / I_refs`` added to its variance); no references, no phase range.
   - path loss: A and n fitted to the references' boresight RSSI by least squares (the
     tags' gain spread, twice over for the two-way link, as the noise), extrapolated to
     the target's distance; references all at one distance give no range from RSSI.

3. **The multipath bias of the noiseless capture.** The noise averages down with reads;
   the world's reflections do not. From the same grid, with and without the reflectors:
   the lobe's ripple (two-way RSSI in dB, minus the free-space pattern) moves a least-squares
   fit of the pattern by ``-sum w s (r - mean r) / sum w s^2`` (one Gauss-Newton step from
   the truth; ``s`` the pattern's centred slope, ``w`` the expected reads); each carrier's
   phase error at the peak moves the phase-slope range by its slope against frequency.
   The calibration takes the references' own biases with it: the timing fit of their
   bearing biases is subtracted from every target's, and so are their phase errors per
   carrier (that is why where the references are matters). The (bearing, range) biases
   of every spin map to a position bias through the same weighted least squares.

The per-read information is `antspin.sim.bound`'s: the RSSI slope of the two-way pattern
for the bearing, the carriers' spread for the phase range. The error is
``sqrt(|bias|^2 + trace(CRB))``; it has the nominal world's reflectors only, so the planner
scales it by the ratio its Monte Carlo over randomised worlds measures
(`antspin.planner.quick`). References: Kay, "Fundamentals of Statistical Signal
Processing: Estimation Theory", 1993, ch. 3 (the CRB, nuisance parameters); Van Trees,
"Detection, Estimation and Modulation Theory I", 1968; least squares under a
misspecified model, linearised at the truth: White, "Consequences and detection of
misspecified nonlinear regression models", JASA 76(374), 1981.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Scene, Spin, Tag
from ..timing import SPEED_PRIOR_FRAC
from .antenna import ReaderPattern
from .bound import _K, LOBE_HALF_WIDTH_RAD, _plane_basis
from .channel import build_reflectors, forward_power_dbm, one_way_channel, received_power_dbm
from .inventory import Gen2Timing, logistic_probability
from .params import SimParams
from .simulate import _default_axis, coupling_loss_db

#: Boresight azimuth step of the expected-read grid.
GRID_STEP_RAD = math.radians(1.0)
#: Carriers of the hop plan the power is averaged over (evenly spaced in the plan).
CARRIERS = 5
#: The two-way RSSI path-loss exponent of free space (10 n log10 d, n = 2 each way).
TWO_WAY_EXPONENT = 4.0
#: References closer in log10-distance than this cannot fit the path-loss exponent.
SAME_DISTANCE_LOG10 = 0.02


@dataclass
class SpinTerms:
    """One spin's expected terms for every tag (``K`` placed tags, in the scene's order):
    information on the bearing (1/rad^2) and on the phase range (1/m^2, before the
    calibration), expected reads in the main lobe, the angle turned when the boresight
    passes the tag (rad), the multipath bias of its bearing (rad), its phase error per
    carrier at the peak (K, F rad) and the carriers (F, Hz)."""

    bearing: np.ndarray
    phase: np.ndarray
    reads: np.ndarray
    turned_rad: np.ndarray
    bearing_rad: np.ndarray
    distance_m: np.ndarray
    bearing_bias_rad: np.ndarray
    phase_error_rad: np.ndarray
    carriers_hz: np.ndarray
    spin_reads: np.ndarray      # expected reads over the whole spin
    read_span_deg: np.ndarray   # degrees of the spin where a read is more likely than not
    margin_db: np.ndarray       # forward margin at boresight, median carrier


@dataclass
class LayoutError:
    """A target's expected error in a layout: the covariance of the noise floor (3x3, m^2),
    the multipath bias (3, m) and the RMS of both (m); None where the layout does not bound it."""

    covariance: np.ndarray | None
    bias_m: np.ndarray
    rms_m: float | None

    @property
    def bound_m(self) -> float | None:
        return None if self.covariance is None else math.sqrt(max(float(np.trace(self.covariance)), 0.0))


def _two_way_db(h: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20 * np.log10(np.maximum(np.abs(h) ** 2, 1e-300))


def _active_spins(scene: Scene, t_s: np.ndarray) -> np.ndarray:
    """How many spins are running at each of ``t_s`` (the reader multiplexes its ports)."""
    n = np.zeros_like(t_s)
    for s in scene.spins:
        n += (t_s >= s.t_start_s) & (t_s <= s.t_end_s)
    return np.maximum(n, 1.0)


def spin_terms(scene: Scene, params: SimParams, spin: Spin, pos_m: np.ndarray, axis: np.ndarray,
               gain_dbi: np.ndarray, sens_dbm: np.ndarray, reflectors, counted: np.ndarray | None = None,
               step_rad: float = GRID_STEP_RAD) -> SpinTerms:
    """The expected reads of every tag in ``spin`` on a grid of boresights, the information
    they carry and their multipath bias (module docstring, 1 and 3). ``counted``: the tags
    that share the read rate (default all; candidate positions of a reference do not)."""
    p = params
    antenna = scene.antenna(spin.antenna)
    pattern = ReaderPattern.for_antenna(antenna, p)
    n_grid = max(int(math.ceil(spin.sweep_rad / step_rad)), 8)
    turned = (np.arange(n_grid) + 0.5) / n_grid * spin.sweep_rad
    az = spin.start_azimuth_rad + spin.direction * turned
    t_s = spin.t_start_s + (turned / spin.sweep_rad) * spin.duration_s
    plan = np.sort(np.asarray(p.channel_plan_hz, dtype=float))
    freq = plan[np.unique(np.linspace(0, plan.size - 1, min(CARRIERS, plan.size)).round().astype(int))]

    def channel(with_reflectors, azimuth):
        centre = antenna.phase_centre_m(azimuth)
        return one_way_channel(centre[:, None, None, :], azimuth[:, None, None], antenna.tilt_rad, pattern,
                               pos_m[None, None], axis[None, None], gain_dbi[None, None], p.tag_pattern,
                               freq[None, :, None], reflectors if with_reflectors else [])  # (J, F, K)

    h = channel(True, az)
    p_on = logistic_probability(forward_power_dbm(h, p) - sens_dbm, p.tag_power_ramp_db)
    p_dec = logistic_probability(received_power_dbm(h, p) - p.rx_sensitivity_dbm, p.rx_ramp_db)
    n_on = (p_on if counted is None else p_on[:, :, counted]).sum(axis=2)  # (J, F)
    rate = Gen2Timing.from_params(p).aggregate_rate_hz(n_on) / np.maximum(n_on, 1.0)
    listening = 1.0 - min(max(p.hop_gap_s, 0.0), p.hop_dwell_s) / p.hop_dwell_s  # no reads in a hop's gap
    per_read = listening * p.read_rate_scale * rate / _active_spins(scene, t_s)[:, None]
    reads = (np.mean(p_on * p_dec * per_read[:, :, None], axis=1) * (spin.duration_s / n_grid)).T  # (K, J)

    v = pos_m - antenna.position_m
    bearing = np.arctan2(v[:, 1], v[:, 0])
    distance = np.linalg.norm(v, axis=1)
    off = (az[None, :] - bearing[:, None] + math.pi) % (2 * math.pi) - math.pi
    w = np.where(np.abs(off) <= LOBE_HALF_WIDTH_RAD, reads, 0.0)
    n_lobe = w.sum(axis=1)
    free = channel(False, az)
    d_az = 1e-4
    slope = ((_two_way_db(channel(False, az + d_az)) - _two_way_db(channel(False, az - d_az)))
             / (2 * d_az)).mean(axis=1).T  # dB/rad, (K, J)
    centred = slope - ((w * slope).sum(axis=1) / np.maximum(n_lobe, 1e-12))[:, None]
    sigma_r2 = p.rssi_read_sigma_db ** 2 + p.fading_sigma_db ** 2 + p.rssi_step_db ** 2 / 12
    curvature = (w * centred ** 2).sum(axis=1)
    i_bearing = curvature / sigma_r2
    i_phase = _K ** 2 * n_lobe * float(np.var(plan)) / p.phase_read_sigma_rad ** 2
    # the ripple each carrier's offset does not absorb, and the Gauss-Newton step it causes
    ripple = (_two_way_db(h) - _two_way_db(free)).mean(axis=1).T  # (K, J)
    with np.errstate(invalid="ignore", divide="ignore"):
        bias = np.where(curvature > 0, -(w * centred * ripple).sum(axis=1) / curvature, 0.0)
    # each carrier's round-trip phase error over the lobe, as the reads see it
    ratio = (free * free) / np.where(h == 0, 1.0, h * h)  # exp(+j error): phase = -angle(h^2)
    ratio = ratio / np.maximum(np.abs(ratio), 1e-300)
    phase_error = np.angle(np.einsum("kj,jfk->kf", w, ratio))
    at = np.mod(spin.direction * (bearing - spin.start_azimuth_rad), 2 * math.pi)
    # coverage: the reads of the whole spin, the degrees where a read is more likely than
    # not, the median carrier's forward margin where the boresight passes the tag
    p_read = np.mean(p_on * p_dec, axis=1).T  # (K, J)
    nearest = np.argmin(np.abs(off), axis=1)
    margin = np.median(forward_power_dbm(h, p)[nearest, :, np.arange(len(pos_m))], axis=1) - sens_dbm
    span_deg = np.degrees(spin.sweep_rad / n_grid) * (p_read > 0.5).sum(axis=1)
    return SpinTerms(i_bearing, i_phase, n_lobe, at, bearing, distance, bias, phase_error, freq,
                     reads.sum(axis=1), span_deg, margin)


def _timing_design(turned_rad: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(turned_rad), turned_rad])


def _calibrated(s: SpinTerms, refs: np.ndarray, params: SimParams, rate_rad_s: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each tag's bearing and range information in one spin once the calibration from the
    references ``refs`` (boolean, K) is paid for, and its bearing and range biases once the
    references' own are taken with it (module docstring, 2 and 3)."""
    seen = refs & (s.bearing > 0)
    n_seen = int(seen.sum())
    var_b = 1.0 / np.maximum(s.bearing, 1e-300)
    eps_sd = params.turntable_speed_error_sigma_frac
    g = _timing_design(s.turned_rad)
    bias_b = s.bearing_bias_rad.copy()
    if n_seen >= 2:  # offset and speed error, the speed under the estimator's prior (`antspin.timing`)
        fisher = (g[seen] * s.bearing[seen, None]).T @ g[seen] + np.diag([0.0, 1.0 / SPEED_PRIOR_FRAC ** 2])
        cov = np.linalg.inv(fisher)
        var_b = var_b + np.einsum("ki,ij,kj->k", g, cov, g)
        fit = cov @ (g[seen] * s.bearing[seen, None]).T @ s.bearing_bias_rad[seen]  # their biases, fitted
        bias_b = bias_b - g @ fit
    elif n_seen == 1:
        r = np.flatnonzero(seen)[0]
        var_b = var_b + 1.0 / s.bearing[r] + (eps_sd * (s.turned_rad - s.turned_rad[r])) ** 2
        bias_b = bias_b - s.bearing_bias_rad[r]
    else:
        var_b = var_b + (params.turntable_latency_sigma_s * rate_rad_s) ** 2 + (eps_sd * s.turned_rad) ** 2
    # phase: each carrier's offset from the references, their errors included
    i_ref_phase = float(s.phase[seen].sum())
    var_d = np.full(s.phase.shape, np.inf)
    bias_d = np.zeros_like(s.phase)
    if i_ref_phase > 0:
        with np.errstate(divide="ignore"):
            var_d = 1.0 / s.phase + 1.0 / i_ref_phase
        wr = s.phase[seen] / i_ref_phase
        ref_error = np.angle(np.einsum("r,rf->f", wr, np.exp(1j * s.phase_error_rad[seen])))
        resid = np.unwrap(np.angle(np.exp(1j * (s.phase_error_rad - ref_error[None]))), axis=1)
        f = s.carriers_hz - s.carriers_hz.mean()
        if f.size >= 2 and np.any(f != 0):
            bias_d = (resid * f).sum(axis=1) / (_K * (f ** 2).sum())
    # path loss: RSSI = A - 10 n log10 d, fitted on the references' boresight reads
    sigma_rssi = 2 * max(params.tag_gain_sigma_db, 0.1)
    i_rssi = np.zeros_like(var_d)
    x = np.log10(s.distance_m)
    if n_seen >= 2 and np.ptp(x[seen]) > SAME_DISTANCE_LOG10:
        design = np.column_stack([np.ones(n_seen), -10 * x[seen]])
        cov = sigma_rssi ** 2 * np.linalg.inv(design.T @ design)
        xk = np.column_stack([np.ones_like(x), -10 * x])
        var_rssi = sigma_rssi ** 2 + np.einsum("ki,ij,kj->k", xk, cov, xk)
        slope_db_m = 10 * TWO_WAY_EXPONENT / (s.distance_m * math.log(10))
        i_rssi = np.where(s.reads > 0, slope_db_m ** 2 / var_rssi, 0.0)
    with np.errstate(divide="ignore"):
        i_b = np.where(s.bearing > 0, 1.0 / var_b, 0.0)
        i_phase = np.where(np.isfinite(var_d) & (s.phase > 0), 1.0 / var_d, 0.0)
    i_d = i_phase + i_rssi
    with np.errstate(invalid="ignore"):
        bias_d = np.where(i_d > 0, bias_d * i_phase / np.where(i_d > 0, i_d, 1.0), 0.0)  # RSSI: unbiased
    return i_b, i_d, bias_b, bias_d


class LayoutModel:
    """The per-spin terms (`spin_terms`) of a scene's placed tags and of candidate reference
    positions, computed once; `errors` for any choice of references among them, so a search
    over reference layouts costs one channel evaluation (module docstring).

    ``candidates_m`` (C, 3) on ``candidate_planes`` (C,) are positions where a reference
    could go; they do not share the read rate unless chosen (the layout's own tags do).
    """

    def __init__(self, scene: Scene, params: SimParams, candidates_m: np.ndarray | None = None,
                 candidate_planes: list[str | None] | None = None, step_rad: float = GRID_STEP_RAD):
        p = params
        self.scene, self.params = scene, params
        self.tags = [t for t in scene.tags if t.position_m is not None]
        n_own = len(self.tags)
        cand = np.asarray(candidates_m if candidates_m is not None else np.zeros((0, 3)), dtype=float)
        cand = cand.reshape(-1, 3)
        planes = list(candidate_planes) if candidate_planes is not None else [None] * len(cand)
        own = np.array([t.position_m for t in self.tags], dtype=float).reshape(-1, 3)
        self.pos_m = np.vstack([own, cand])
        axis = np.array([_default_axis(scene, t) for t in self.tags]
                        + [_default_axis(scene, Tag("candidate", "reference", c, pl))
                           for c, pl in zip(cand, planes, strict=True)]).reshape(-1, 3)
        gain = np.full(len(self.pos_m), p.tag_gain_dbi)
        if p.tag_coupling_db > 0 and len(self.pos_m) > 1:
            gain = gain - coupling_loss_db(self.pos_m, p)  # candidates: as if among the tags
        sens = np.full(len(self.pos_m), p.tag_sensitivity_dbm)
        counted = np.arange(len(self.pos_m)) < n_own
        reflectors = build_reflectors(p, scene)
        self.own_references = np.array([t.role == "reference" for t in self.tags] + [False] * len(cand))
        self.targets = [k for k, t in enumerate(self.tags) if t.role != "reference"]
        self.spins = [(spin, spin_terms(scene, p, spin, self.pos_m, axis, gain, sens, reflectors, counted,
                                        step_rad)) for spin in scene.spins]

    def errors(self, references: np.ndarray | None = None) -> dict[str, LayoutError]:
        """Every target's expected error, by EPC, with ``references`` (indices into the
        scene's placed tags followed by the candidates; default the scene's own)."""
        refs = self.own_references.copy()
        if references is not None:
            refs[:] = False
            refs[np.asarray(references, dtype=int)] = True
        n = len(self.pos_m)
        info = np.zeros((n, 3, 3))
        pull = np.zeros((n, 3))  # sum of information x Jacobian x bias
        for spin, s in self.spins:
            i_b, i_d, b_b, b_d = _calibrated(s, refs, self.params, spin.rate_rad_s)
            v = self.pos_m - self.scene.antenna(spin.antenna).position_m
            rho2 = np.maximum(v[:, 0] ** 2 + v[:, 1] ** 2, 1e-12)
            g_b = np.column_stack([-v[:, 1] / rho2, v[:, 0] / rho2, np.zeros(n)])
            g_d = v / s.distance_m[:, None]
            info += (i_b[:, None, None] * g_b[:, :, None] * g_b[:, None, :]
                     + i_d[:, None, None] * g_d[:, :, None] * g_d[:, None, :])
            pull += (i_b * b_b)[:, None] * g_b + (i_d * b_d)[:, None] * g_d
        out: dict[str, LayoutError] = {}
        for k in self.targets:
            tag = self.tags[k]
            basis = _plane_basis(self.scene.plane(tag.plane)) if tag.plane is not None else np.eye(3)
            sub = basis.T @ info[k] @ basis
            if np.linalg.cond(sub) > 1e12:
                out[tag.epc] = LayoutError(None, np.full(3, np.nan), None)
                continue
            cov = basis @ np.linalg.inv(sub) @ basis.T
            bias = cov @ pull[k]
            rms = math.sqrt(float(bias @ bias) + max(float(np.trace(cov)), 0.0))
            out[tag.epc] = LayoutError(cov, bias, rms)
        return out


def layout_errors(scene: Scene, params: SimParams, step_rad: float = GRID_STEP_RAD) -> dict[str, LayoutError]:
    """The expected error of every target of ``scene`` with its own references, by EPC."""
    return LayoutModel(scene, params, step_rad=step_rad).errors()


__all__ = ["LayoutError", "LayoutModel", "SpinTerms", "layout_errors", "spin_terms"]
