"""Known answers for the pieces of the ``fused`` estimator (antspin.methods.fused): the
whole-lobe bearing fit and its width calibration (antspin.lobe), the turntable timing from
the references (antspin.timing), the per-carrier phase offsets and the phase range
(antspin.phase_ranging), path loss with the elevation pattern (antspin.pathloss), the method
end to end on simulated captures, and the Cramér-Rao bound (antspin.sim.bound) as a floor."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

import antspin
from antspin.lobe import LobeShape, calibrate_shape, fit_lobe, pattern_db
from antspin.methods import get_method
from antspin.pathloss import PatternPathLoss, fit_pattern_pathloss
from antspin.pattern import cos_exponent
from antspin.phase_ranging import (
    ROUND_TRIP_RAD_PER_HZ_M,
    CarrierOffsets,
    CarrierPhases,
    calibrate_carriers,
    carrier_phases,
    phase_range,
    unambiguous_range_m,
)
from antspin.robust import excess_sd, excess_sd_mode, excess_sd_predictive
from antspin.rotation import wrap_pi
from antspin.sim import load_scene, simulate
from antspin.sim.bound import rms_bound_m
from antspin.timing import fit_timing

ROOT = Path(__file__).resolve().parents[1]
PAPER_2D = ROOT / "assets" / "scenes" / "paper-2d.json"

#: The simulator's nominal panel: 70° one-way half-power beamwidth, so q ~ 6.9 two-way.
SHAPE_70 = LobeShape.from_one_way_hpbw(math.radians(70.0), "scene")


def _wrap(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def _circ_sd(x) -> float:
    """Circular standard deviation of angles (rad)."""
    r = abs(np.mean(np.exp(1j * np.asarray(x))))
    return math.sqrt(-2.0 * math.log(r))


# ---------------------------------------------------------------------------- lobe


def synthetic_lobe(rng, phi, q, reads=400, amplitude=-52.0, noise_db=0.4, carriers=20, offset_sd_db=1.5,
                   half_span_deg=60.0):
    """Reads of one tag: RSSI = A + a_c + P(psi - phi) + noise, psi within ±half_span of phi
    (in time order, as a spin reads them), one offset a_c per carrier."""
    psi = np.sort(phi + np.radians(rng.uniform(-half_span_deg, half_span_deg, reads)))
    freqs = 902.75 + 0.5 * np.sort(rng.choice(50, carriers, replace=False))
    offsets = rng.normal(0.0, offset_sd_db, carriers)
    which = rng.integers(0, carriers, reads)
    rssi = amplitude + offsets[which] + pattern_db(psi - phi, q) + rng.normal(0.0, noise_db, reads)
    return psi, rssi, freqs[which], offsets


def test_lobe_fit_recovers_the_centre_with_carrier_offsets_and_noise():
    rng = np.random.default_rng(12)
    phi = math.radians(73.0)
    psi, rssi, ch, offsets = synthetic_lobe(rng, phi, SHAPE_70.q)
    for guess_off_deg in (0.0, 5.0, -5.0):
        fit = fit_lobe(psi, rssi, ch, phi + math.radians(guess_off_deg), SHAPE_70)
        assert fit is not None
        assert abs(math.degrees(fit.phi_rad - phi)) < 0.3, guess_off_deg
        assert math.isfinite(fit.se_rad) and 0.0 < fit.se_rad < math.radians(0.3)
        # the error is what the standard error says it is (well within 4 sigma)
        assert abs(fit.phi_rad - phi) < 4.0 * fit.se_rad + math.radians(0.05)
        # the residual scale is the read noise, not the carriers' spread (1.5 dB)
        assert fit.sigma_db < 0.8
        assert len(fit.carrier_offsets_db) == 20
    # the carrier offsets are found (up to the common level the amplitude takes)
    got = np.array([fit.carrier_offsets_db[float(f)] for f in np.unique(ch)])
    assert np.corrcoef(got, offsets)[0, 1] > 0.95
    assert fit.amplitude_dbm == pytest.approx(-52.0 + offsets.mean(), abs=0.25)


def test_lobe_fit_needs_reads_in_the_lobe():
    rng = np.random.default_rng(3)
    psi, rssi, ch, _ = synthetic_lobe(rng, 0.0, SHAPE_70.q, reads=4)
    assert fit_lobe(psi, rssi, ch, 0.0, SHAPE_70) is None


def test_calibrate_shape_recovers_the_two_way_beamwidth_from_wrong_prior():
    rng = np.random.default_rng(5)
    true_hpbw = math.radians(50.0)  # two-way half-power width
    q = cos_exponent(true_hpbw)
    truth = LobeShape(q)
    assert math.degrees(truth.two_way_hpbw_rad) == pytest.approx(50.0)
    lobes = []
    for phi_deg in (20.0, 110.0, 200.0, 290.0):
        phi = math.radians(phi_deg)
        psi, rssi, ch, _ = synthetic_lobe(rng, phi, q, reads=300)
        lobes.append((psi, rssi, ch, phi + math.radians(2.0)))
    prior = LobeShape(cos_exponent(math.radians(80.0)), "default")  # 30° too wide
    got = calibrate_shape(lobes, prior)
    assert got.source == "references" and got.references == 4
    assert abs(math.degrees(got.two_way_hpbw_rad) - 50.0) < 3.0
    # and from a prior too narrow
    got = calibrate_shape(lobes[:3], LobeShape(cos_exponent(math.radians(35.0)), "default"))
    assert got.references == 3
    assert abs(math.degrees(got.two_way_hpbw_rad) - 50.0) < 3.0


# ---------------------------------------------------------------------------- timing


def test_fit_timing_recovers_offset_and_speed_error_from_four_references():
    delta, eps = math.radians(2.0), 0.008
    p = np.array([0.4, 1.9, 3.6, 5.3])  # progress at each reference's lobe centre (rad)
    resid = delta + eps * (p - p.mean())
    se = np.full(4, math.radians(0.3))
    timing = fit_timing(p, resid, se, encoder=False)
    assert timing.references == 4 and "4 references" in timing.source
    assert timing.progress_mean_rad == pytest.approx(p.mean())
    assert math.degrees(timing.offset_rad) == pytest.approx(2.0, abs=0.02)
    # the zero-mean speed prior (sd 1 %) shrinks eps by ~2 % here; nothing more
    assert timing.speed_error_frac == pytest.approx(eps, abs=3e-4)
    cov = np.array(timing.covariance)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the correction puts a lobe centre back on its bearing, with an error it states
    phi = 1.0
    bearing, se_b = timing.bearing(phi - resid[2], p[2])
    assert bearing == pytest.approx(phi, abs=math.radians(0.05))
    assert 0.0 < se_b < math.radians(0.5)


def test_fit_timing_with_an_encoder_or_one_reference_solves_the_offset_only():
    delta, eps = math.radians(2.0), 0.008
    p = np.array([0.4, 1.9, 3.6, 5.3])
    resid = delta + eps * (p - p.mean())
    se = np.full(4, math.radians(0.3))
    enc = fit_timing(p, resid, se, encoder=True)
    assert enc.speed_error_frac == 0.0
    assert "encoder" in enc.source
    assert math.degrees(enc.offset_rad) == pytest.approx(2.0, abs=1e-9)  # the residuals' mean
    one = fit_timing(p[:1], resid[:1], se[:1], encoder=False)
    assert one.speed_error_frac == 0.0 and one.references == 1
    assert "Eq. 9" in one.source
    assert one.offset_rad == pytest.approx(resid[0])
    none = fit_timing(np.empty(0), np.empty(0), np.empty(0), encoder=False)
    assert none.source.startswith("none") and none.offset_rad == 0.0


# ---------------------------------------------------------------------------- phase


#: 20 carriers of the FCC plan (902.75-927.25 MHz, 0.5 MHz apart), the reader's offset on
#: each, and the per-read phase noise.
_RNG = np.random.default_rng(2024)
CARRIERS_MHZ = 902.75 + 0.5 * np.sort(_RNG.choice(50, 20, replace=False))
READER_OFFSETS = _RNG.uniform(0.0, 2 * np.pi, CARRIERS_MHZ.size)
PHASE_NOISE_RAD = 0.05
READS_PER_CARRIER = 10


def tag_reads(rng, distance_m, jump_one_per_carrier=True):
    """A tag's phase reads on every carrier (Shen Eq. 2 plus noise), wrapped to [0, 2 pi) as a
    reader reports them; one read in ten per carrier turned by pi (10 % of the reads).
    Returns the phases, the carriers (MHz), the number of jumps and the true phase per carrier."""
    tag_constant = rng.uniform(0.0, 2 * np.pi)
    true = ROUND_TRIP_RAD_PER_HZ_M * CARRIERS_MHZ * 1e6 * distance_m + READER_OFFSETS + tag_constant
    ch = np.repeat(CARRIERS_MHZ, READS_PER_CARRIER)
    ph = np.repeat(true, READS_PER_CARRIER) + rng.normal(0.0, PHASE_NOISE_RAD, ch.size)
    jumped = np.zeros(ch.size, dtype=bool)
    if jump_one_per_carrier:
        jumped[np.arange(CARRIERS_MHZ.size) * READS_PER_CARRIER + rng.integers(0, READS_PER_CARRIER,
                                                                                 CARRIERS_MHZ.size)] = True
    ph = np.mod(ph + np.pi * jumped, 2 * np.pi)
    order = rng.permutation(ch.size)  # reads come in hop order, not sorted
    return ph[order], ch[order], int(jumped.sum()), true


def test_carrier_phases_undo_pi_jumps_and_calibration_recovers_reader_offsets():
    rng = np.random.default_rng(7)
    d_ref = 1.2
    ph, ch, jumps, true = tag_reads(rng, d_ref)
    assert jumps == 20  # 10 % of 200 reads
    cp = carrier_phases(ph, ch)
    assert cp.carriers == 20
    np.testing.assert_allclose(cp.f_hz, CARRIERS_MHZ * 1e6)
    assert cp.jumps == jumps
    assert np.all(cp.reads == READS_PER_CARRIER)
    # every carrier's phase is the true one: the jumps were undone, not averaged in
    assert np.max(np.abs(_wrap(cp.phase_rad - true))) < 0.06
    assert np.all(cp.sd_rad < 0.05)  # a jump left in would spread its carrier by pi / sqrt(10)

    offsets = calibrate_carriers([(cp, d_ref)])
    assert offsets is not None and not offsets.common
    np.testing.assert_allclose(offsets.f_hz, CARRIERS_MHZ * 1e6)
    diff = _wrap(offsets.offset_rad - READER_OFFSETS)
    assert _circ_sd(diff) < 0.1  # equal up to one common constant (the tag's)
    assert _circ_sd(_wrap(READER_OFFSETS - READER_OFFSETS[::-1])) > 1.0  # which is not trivial
    assert np.all(offsets.references == 1)


def test_phase_range_on_calibrated_carriers_and_rejects_a_multipath_carrier():
    rng = np.random.default_rng(8)
    d_ref, d_target = 1.2, 1.7
    ph, ch, _, _ = tag_reads(rng, d_ref)
    offsets = calibrate_carriers([(carrier_phases(ph, ch), d_ref)])
    ph, ch, _, _ = tag_reads(rng, d_target)
    target = carrier_phases(ph, ch)
    got = phase_range(target, offsets)
    assert got is not None
    assert got.distance_m == pytest.approx(d_target, abs=0.02)
    assert got.carriers == 20 and got.rejected == []
    # 0.016 rad per carrier mean (and as much in each offset) over 23 MHz: ~1.7 cm
    assert 0.0 < got.se_m < 0.04
    assert got.spread_mhz == pytest.approx(CARRIERS_MHZ.max() - CARRIERS_MHZ.min())

    # multipath bends one carrier 1.5 rad off the line
    j = 7
    bent = target.phase_rad.copy()
    bent[j] += 1.5
    bad = CarrierPhases(target.f_hz, bent, target.sd_rad, target.reads, target.jumps)
    got = phase_range(bad, offsets)
    assert got is not None
    assert [round(f, 3) for f in got.rejected] == [round(float(CARRIERS_MHZ[j]), 3)]
    assert got.carriers == 19
    assert got.distance_m == pytest.approx(d_target, abs=0.02)

    # without the calibration (one common offset assumed) the random offsets scramble the line
    from antspin.phase_ranging import CarrierOffsets

    plain = phase_range(target, CarrierOffsets.assume_common())
    assert plain is None or abs(plain.distance_m - d_target) > 0.05


# ---------------------------------------------------------------------------- path loss


def test_pattern_pathloss_does_not_take_a_bottom_layer_tag_for_a_far_one():
    q, p0, n = SHAPE_70.q, -18.0, 4.0
    d_ref = np.array([0.8, 1.0, 1.3, 1.8, 2.2])
    el0 = pattern_db(np.zeros(d_ref.size), q)  # references at boresight elevation: 0 dB
    amp = p0 - 10 * n * np.log10(d_ref) + el0
    pl = fit_pattern_pathloss(amp, d_ref, el0, ["A"] * d_ref.size, q)
    assert isinstance(pl, PatternPathLoss)
    assert pl.exponent == pytest.approx(n) and pl.p0_dbm["A"] == pytest.approx(p0)
    assert pl.q == q and pl.references == 5 and "fitted" in pl.source

    d, el = 1.5, math.radians(-30.0)
    a = p0 - 10 * n * math.log10(d) + float(pattern_db(np.array(el), q))
    assert pl.predict_dbm("A", d, el) == pytest.approx(a)
    plain = 10 ** ((pl.p0_dbm["A"] - a) / (10 * pl.exponent))  # Eq. 1 without the pattern
    assert plain > 1.15 * d
    solved = brentq(lambda x: pl.predict_dbm("A", x, el) - a, 0.1, 10.0)
    assert solved == pytest.approx(d, rel=0.01)


# ---------------------------------------------------------------------------- end to end


def _truth_bearing(scene, antenna_id: str, epc: str) -> float:
    v = scene.tag(epc).position_m - scene.antenna(antenna_id).position_m
    return math.atan2(v[1], v[0])


def test_systematic_error_from_few_references_is_never_zero_and_finds_a_real_excess():
    """Chung et al.'s mode: residuals exactly as wide as their sds give tau^2 = s^2 /
    (sqrt(n) - 1), where the moments say 0; a real excess is found on many sources."""
    s = np.full(4, 0.5)
    r = np.array([0.5, -0.5, 0.5, -0.5])
    assert excess_sd(r, s, 4)[0] == 0.0
    assert excess_sd_mode(r, s) == pytest.approx(0.5 / math.sqrt(math.sqrt(4) - 1), rel=0.01)
    sd, widen = excess_sd_predictive(r, s, 4)[0], excess_sd(r, s, 4)[1]
    assert sd > 0.4 and widen == pytest.approx(3.182 / 1.96, rel=1e-3)
    rng = np.random.default_rng(7)
    formal = rng.uniform(0.5, 1.5, 400)
    resid = rng.normal(0.0, np.sqrt(formal ** 2 + 2.0 ** 2))
    assert excess_sd_mode(resid, formal) == pytest.approx(2.0, rel=0.1)


def test_fused_recovers_squint_and_speed_error_of_the_turntable():
    """A 4° squint and a table 0.6 % fast (no start latency, a symmetric pattern, so the
    offset has a closed form): beta - phi = squint + eps * progress, which the references
    measure; the targets' bearings then come out right."""
    scene, params = load_scene(PAPER_2D)
    params = dataclasses.replace(params, antenna_squint_az_deg=4.0, turntable_speed_error_frac=0.006,
                                 turntable_speed_error_sigma_frac=0.0, turntable_latency_s=0.0,
                                 turntable_latency_sigma_s=0.0, antenna_asymmetry_frac=0.0)
    cap = simulate(scene, params, seed=0)
    spin = cap.scene.spins[0]
    truth = cap.scene.extra["simulation_truth"]["spins"][spin.id]
    assert truth["speed_error_frac"] == pytest.approx(0.006)
    method = get_method("fused")
    est = method.locate(cap)
    cal = method._state.calibration[spin.id]
    timing = cal.timing
    assert timing.references == len(cal.references) >= 2
    assert "speed error" in timing.source
    eps = truth["speed_error_frac"]
    assert abs(timing.speed_error_frac - eps) < 0.003
    expected = math.radians(params.antenna_squint_az_deg) + eps * timing.progress_mean_rad
    assert abs(math.degrees(timing.offset_rad - expected)) < 0.3

    corrected, nominal = [], []
    for t in est.tags:
        beta = _truth_bearing(cap.scene, spin.antenna, t.epc)
        corrected.append(abs(float(wrap_pi(t.spins[spin.id].bearing_rad - beta))))
        nominal.append(abs(float(wrap_pi(method._state.lobes[spin.id][t.epc].fit.phi_rad - beta))))
    assert len(corrected) == len(cap.scene.targets)
    assert math.degrees(np.mean(corrected)) < 1.0
    assert math.degrees(np.mean(nominal)) > 3.0  # what no timing correction would leave


@pytest.fixture(scope="module")
def nominal():
    scene, params = load_scene(PAPER_2D)
    cap = simulate(scene, params, seed=0)
    return cap, params, get_method("fused").locate(cap)


def test_fused_locates_every_target_with_covariance_and_quality(nominal):
    cap, _, est = nominal
    assert est.method == "fused"
    assert len(est.tags) == len(cap.scene.targets) and all(t.located for t in est.tags)
    for t in est.tags:
        assert t.covariance_m2 is not None and np.shape(t.covariance_m2) == (3, 3)
        assert np.all(np.isfinite(t.covariance_m2))
        assert np.all(np.linalg.eigvalsh(t.covariance_m2) > -1e-12)  # positive semi-definite
        assert t.quality is not None and 0.0 <= t.quality <= 1.0
    paper = get_method("paper").locate(cap)
    fused_mean = np.mean([t.error_m for t in est.tags])
    paper_mean = np.mean([t.error_m for t in paper.tags if t.located])
    assert fused_mean < 0.4 * paper_mean
    doc = est.to_json()
    located = [d for d in doc["tags"] if d["position"] is not None]
    assert located and all("quality" in d and 0.0 <= d["quality"] <= 1.0 for d in located)


def test_crb_is_a_floor_under_the_fused_error(nominal):
    cap, params, est = nominal
    rms = math.sqrt(np.mean([t.error_m ** 2 for t in est.tags]))
    bounds = [rms_bound_m(cap, params, tag) for tag in cap.scene.targets]
    assert all(b is not None and math.isfinite(b) and b > 0 for b in bounds)
    assert all(b < rms for b in bounds)
    assert math.sqrt(np.mean(np.square(bounds))) < rms


def test_the_solve_starts_in_the_deepest_height_valley_not_the_nearest():
    """A range bent by multipath leaves valleys in z at 0.30, 0.70 and 1.10 m, the deepest at
    0.30 m; the bearing-and-range start puts the tag at 1.0 m, where a local solve settles in
    the shallow valley at 1.10 m. The scan starts the solve in the deepest."""
    from scipy.optimize import least_squares

    from antspin.methods.fused import FusedMethod

    def residuals(p):
        z = p[2]
        valleys = 100.0 * (z - 0.30) * (z - 0.70) * (z - 1.10)
        return np.array([valleys, (z - 0.30) / 0.5, p[0] - 0.1, p[1] - 0.75])

    x0 = np.array([0.1, 0.75, 1.0])
    local = least_squares(residuals, x0, bounds=([-1, -1, 0.0], [1, 1, 1.8]), loss="soft_l1", f_scale=2.0)
    assert local.x[2] > 0.9  # the trap is real
    valleys = FusedMethod._height_valleys(residuals, x0, 0.0, 1.8)
    assert abs(valleys[0] - 0.30) <= 0.02
    # every valley, least cost first: the next is where a second solve starts (`height_ambiguous`)
    assert np.allclose(valleys, [0.30, 0.70, 1.10], atol=0.02)


def test_what_holds_for_every_tag_is_a_capture_warning_not_a_flag_on_each(nominal):
    """A reference whose position in the scene is 40 cm off: its neighbours locate it far from
    where the scene says, which says nothing about one target more than another, so the
    capture is warned (in the estimates document too) and no tag is flagged for it."""
    cap, _, est = nominal
    assert est.warnings == {} and "warnings" not in est.to_json()
    ref = cap.scene.references[0]
    moved = dataclasses.replace(ref, position_m=ref.position_m + np.array([0.4, 0.0, 0.0]))
    scene = dataclasses.replace(cap.scene, tags=[moved if t.epc == ref.epc else t for t in cap.scene.tags])
    bad = get_method("fused").locate(dataclasses.replace(cap, scene=scene))
    assert "check their positions" in bad.warnings["references_disagree"]
    assert bad.to_json()["warnings"] == bad.warnings
    assert all(t.located for t in bad.tags)
    assert not any("references_disagree" in t.flags for t in bad.tags)


def test_the_covariance_widens_the_moment_estimate_by_students_t_the_weights_take_the_mode():
    """Residuals wider than their sds: the weights' sd is the penalised mode, the
    covariance's the moment estimate times t_{k-1}(0.975) / 1.96; where the moments give 0
    the mode is widened instead, so no covariance claims the fits see every error."""
    s = np.full(4, 0.5)
    wide_r = np.array([1.5, -1.5, 1.5, -1.5])
    tau, wide = excess_sd_predictive(wide_r, s, 4)
    assert tau == pytest.approx(excess_sd_mode(wide_r, s))
    assert wide == pytest.approx(math.sqrt(1.5 ** 2 - 0.5 ** 2) * 3.182 / 1.96, rel=1e-3)
    narrow = np.array([0.5, -0.5, 0.5, -0.5])
    tau, wide = excess_sd_predictive(narrow, s, 4)
    assert tau > 0 and wide == pytest.approx(tau * 3.182 / 1.96, rel=1e-3)
    assert excess_sd_predictive(narrow[:1], s[:1], 1) == (0.0, 0.0)


def test_doubled_phases_range_only_up_to_their_first_alias():
    """c / (4 g): two carriers 4.75 MHz apart repeat every 15.8 m, so a tag at 3 m is not
    also ranged at 18.8 m; a 500 kHz hop raster reaches 150 m; one carrier has no slope."""
    assert unambiguous_range_m(np.array([840.125e6, 844.875e6])) == pytest.approx(15.78, abs=0.01)
    assert unambiguous_range_m(902.75e6 + 0.5e6 * np.arange(50)) == pytest.approx(149.9, abs=0.1)
    assert unambiguous_range_m(np.array([915e6])) == math.inf
    # a tag at 3.02 m whose alias, 18.80 m, falls on the search's 5 cm grid and the tag not:
    # past the first alias the search would have taken the alias
    f = np.array([840.125e6, 844.875e6])
    d = 18.80 - unambiguous_range_m(f)
    phase = np.mod(ROUND_TRIP_RAD_PER_HZ_M * f * d + 0.7, 2 * np.pi)
    tag = CarrierPhases(f, phase, np.full(2, 0.01), np.full(2, 100))
    got = phase_range(tag, CarrierOffsets.assume_common(), max_distance_m=20.0, min_carriers=2)
    assert got is not None and got.distance_m == pytest.approx(d, abs=0.01)


def test_without_references_from_one_antenna_fused_takes_wangs_case():
    """Wang's room: no reference, one antenna, two carriers. Ranged by the dual-frequency
    phase slope with one offset assumed for all carriers, each tag is put at the antenna's
    height as Wang §IV does, and says so (``height_clamped``: not measured). Nothing measures
    its systematic error, so it gives no ellipse rather than one that would hold a fifth of
    the errors (the formal one did on wang-room), and warns the capture why."""
    cap = antspin.read_capture(ROOT / "captures" / "wang-room-sample")
    assert not cap.scene.references and len({a.id for a in cap.scene.antennas}) == 1
    est = get_method("fused").locate(cap)
    wang = get_method("wang").locate(cap)
    z = cap.scene.antennas[0].position_m[2]
    assert all(t.located for t in est.tags)
    for t in est.tags:
        assert {"height_clamped", "phase_uncalibrated"} <= set(t.flags)
        assert "Wang §IV" in t.reasons["height_clamped"]
        assert t.position_m[2] == pytest.approx(z, abs=0.01)
        assert t.covariance_m2 is None and t.quality is None
    assert "errors_unmeasured" in est.warnings
    mean = np.mean([t.error_m for t in est.tags])
    assert mean < np.mean([t.error_m for t in wang.tags if t.located])



def test_the_estimates_text_is_the_document_a_tag_a_line(nominal):
    """`json_text` (what ``antspin locate --json`` writes) parses back to `to_json`, keys in
    order, warnings and a non-ASCII reason included, one line per tag."""
    import json

    _, _, est = nominal
    est = dataclasses.replace(est, warnings={"references_disagree": "scatter 4.1° — check"})
    text = est.json_text()
    assert json.loads(text) == est.to_json()
    assert list(json.loads(text)) == list(est.to_json())
    lines = text.splitlines()
    assert sum(line.lstrip().startswith('{"epc"') for line in lines) == len(est.tags)
    empty = dataclasses.replace(est, tags=[], references=[], warnings={})
    assert json.loads(empty.json_text()) == empty.to_json()


def test_one_reference_a_spin_measures_no_systematic_error():
    """One reference per spin gives Eq. 9's offset but no leave-one-out residual: nothing
    measures the errors the fits cannot see, so no covariance, and the capture says why."""
    scene, params = load_scene(PAPER_2D)
    keep = scene.references[0].epc
    scene = dataclasses.replace(scene, tags=[t for t in scene.tags if not t.is_reference or t.epc == keep])
    est = get_method("fused").locate(simulate(scene, params, seed=0))
    assert "errors_unmeasured" in est.warnings
    located = [t for t in est.tags if t.located]
    assert located and all(t.covariance_m2 is None and t.quality is None for t in located)
