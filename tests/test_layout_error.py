"""The layout model (`antspin.sim.layout_error`): its noise floor against the bound of
simulated captures, its multipath bias against a fit to the noiseless lobe, and the
calibration that carries the references' errors to every target."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from shelves import front_shelf

from antspin.scene import Tag
from antspin.sim import simulate
from antspin.sim.bound import rms_bound_m
from antspin.sim.channel import build_reflectors, one_way_channel
from antspin.sim.layout_error import _K, LayoutModel, SpinTerms, _calibrated, layout_errors, spin_terms
from antspin.sim.simulate import _default_axis


def test_the_expected_floor_matches_the_bound_of_simulated_captures():
    """Expected reads instead of drawn ones: the floor is the capture's bound, plus the
    calibration's share (the references' noise), so a little above it, never below by much."""
    scene, params = front_shelf()
    errors = layout_errors(scene, params)
    ratios = []
    for seed in (0, 1):
        cap = simulate(scene, params, seed=seed)
        for t in scene.targets:
            ratios.append(errors[t.epc].bound_m / rms_bound_m(cap, params, cap.scene.tag(t.epc)))
    assert 0.95 < float(np.median(ratios)) < 1.35, np.median(ratios)
    assert all(e.rms_m >= e.bound_m for e in errors.values())


def test_no_reflector_no_bias_and_a_side_wall_biases_the_bearing_as_a_fit_to_the_noiseless_lobe():
    """The Gauss-Newton step of the model (module docstring, 3) against the vertex of a
    least-squares fit of the free-space pattern, with an offset per carrier, to the
    noiseless lobe of the world with a wall beside the antenna."""
    scene, params = front_shelf(6)
    bare = params.replace(floor_gamma=0.0, reflectors=[])
    terms = LayoutModel(scene, bare).spins[0][1]
    assert np.allclose(terms.bearing_bias_rad, 0.0, atol=1e-9)
    wall = params.replace(floor_gamma=0.0, reflectors=[{"type": "plane", "point": [0.9, 0.0, 0.0],
                                                        "normal": [-1.0, 0.0, 0.0], "gamma": 0.5}])
    model = LayoutModel(scene, wall)
    terms = model.spins[0][1]
    antenna = scene.antennas[0]
    from antspin.sim.antenna import ReaderPattern

    pattern = ReaderPattern.for_antenna(antenna, wall)
    freq = terms.carriers_hz
    k = next(i for i, t in enumerate(model.tags) if t.role != "reference" and t.position_m[0] > 0.1)
    q, ax = model.tags[k].position_m, _default_axis(scene, model.tags[k])
    phi = terms.bearing_rad[k]
    az = phi + np.radians(np.arange(-60.0, 60.5, 1.0))

    def rssi(reflectors, azimuth):
        h = one_way_channel(antenna.phase_centre_m(azimuth)[:, None, :], azimuth[:, None], antenna.tilt_rad,
                            pattern, q[None, None], ax[None, None], wall.tag_gain_dbi, wall.tag_pattern,
                            freq[None, :], reflectors)
        return 20 * np.log10(np.abs(h) ** 2)  # (J, F)

    seen = rssi(build_reflectors(wall, scene), az)
    def residual(x):
        model_db = rssi([], az - (x[0] - phi)) + x[1:][None, :]
        return (model_db - seen).ravel()

    fit = least_squares(residual, np.r_[phi, np.zeros(freq.size)])
    vertex_bias = fit.x[0] - phi
    # one step from the truth, weighted by the expected reads, against the converged uniform fit
    assert abs(vertex_bias) > math.radians(0.2)  # a wall that matters
    assert terms.bearing_bias_rad[k] == pytest.approx(vertex_bias, rel=0.25)  # 3.8° against 3.2°


def _terms(turned_rad, bias_rad, phase_error_rad, carriers_hz, distance_m, bearing_info=1e4):
    n = len(turned_rad)
    return SpinTerms(bearing=np.full(n, bearing_info), phase=np.full(n, 1e6), reads=np.full(n, 100.0),
                     turned_rad=np.asarray(turned_rad, dtype=float), bearing_rad=np.zeros(n),
                     distance_m=np.asarray(distance_m, dtype=float), bearing_bias_rad=np.asarray(bias_rad),
                     phase_error_rad=np.asarray(phase_error_rad), carriers_hz=np.asarray(carriers_hz),
                     spin_reads=np.full(n, 200.0), read_span_deg=np.full(n, 90.0), margin_db=np.full(n, 10.0))


def test_the_timing_calibration_takes_an_offset_and_a_speed_error_away_and_one_reference_only_the_offset():
    scene, params = front_shelf(2)
    turned = np.radians([40.0, 120.0, 60.0, 90.0, 200.0])
    delta, eps = math.radians(1.5), 0.01
    bias = delta + eps * turned  # what a late start and a fast turntable do to every bearing
    f = np.linspace(902e6, 928e6, 5)
    # references read sharply enough that the estimator's prior on the speed does not matter
    s = _terms(turned, bias, np.zeros((5, 5)), f, np.full(5, 1.0), bearing_info=1e12)
    two = np.array([True, True, False, False, False])
    _, _, b, _ = _calibrated(s, two, params, 0.3)
    assert np.allclose(b[2:], 0.0, atol=1e-8)
    one = np.array([True, False, False, False, False])
    _, _, b, _ = _calibrated(s, one, params, 0.3)
    assert np.allclose(b[2:], eps * (turned[2:] - turned[0]), atol=1e-12)
    # and the references' noise is paid for: more variance than the target's own
    s = _terms(turned, bias, np.zeros((5, 5)), f, np.full(5, 1.0))
    i_b, _, _, _ = _calibrated(s, two, params, 0.3)
    assert np.all(i_b[2:] < s.bearing[2:])
    # two references at one bearing cannot see the speed: the prior bounds it, no blow-up
    same = _terms(np.radians([40.0, 40.0001, 60.0, 90.0, 200.0]), bias, np.zeros((5, 5)), f, np.full(5, 1.0))
    i_b, _, _, _ = _calibrated(same, two, params, 0.3)
    from antspin.timing import SPEED_PRIOR_FRAC

    worst = 1 / same.bearing + 1 / (2 * same.bearing[0]) + (SPEED_PRIOR_FRAC * (same.turned_rad - 0.7)) ** 2
    assert np.all(1 / i_b[2:] <= 1.01 * worst[2:])


def test_the_phase_calibration_cancels_a_shared_carrier_error_and_keeps_a_targets_own():
    scene, params = front_shelf(2)
    f = np.linspace(902e6, 928e6, 5)
    shared = np.array([0.3, -1.2, 2.0, 0.4, -0.7])  # each carrier's own error, at every tag
    extra_m = 0.04  # one target's phase behaves as if 4 cm farther
    err = np.tile(shared, (4, 1))
    err[3] = np.angle(np.exp(1j * (shared + _K * f * extra_m)))
    s = _terms(np.radians([40.0, 120.0, 60.0, 90.0]), np.zeros(4), err, f, np.full(4, 1.0))
    refs = np.array([True, True, False, False])
    _, i_d, _, b_d = _calibrated(s, refs, params, 0.3)
    assert b_d[2] == pytest.approx(0.0, abs=1e-9)
    assert b_d[3] == pytest.approx(extra_m, rel=1e-6)
    assert np.all(i_d[2:] < s.phase[2:])


def test_references_at_one_height_mid_face_are_forecast_worse_than_at_the_corners():
    """Shen §6.4's diagonal finding, from the layout model alone: every placement of the
    pair on the face's 3 x 3 grid, from one model."""
    scene, params = front_shelf()
    from antspin.planner import _reference_candidates

    cand = _reference_candidates(scene)["front"][0]
    bare = dataclasses.replace(scene, tags=[t for t in scene.tags if t.role != "reference"])
    model = LayoutModel(bare, params, cand, ["front"] * len(cand))
    n = len(model.tags)

    def mean(cells):
        e = model.errors([n + c for c in cells])
        return float(np.mean([x.rms_m for x in e.values()]))

    diagonal, mid_level = mean([0, 8]), mean([3, 5])  # bottom-left/top-right; left/right
    assert diagonal < mid_level
    # the prebuilt model agrees with one built for the layout itself
    placed = [Tag(r.epc, "reference", cand[c], "front")
              for r, c in zip(scene.references, [0, 8], strict=True)]
    own = dataclasses.replace(scene, tags=placed + list(scene.targets))
    assert diagonal == pytest.approx(float(np.mean([x.rms_m for x in layout_errors(own, params).values()])),
                                     rel=0.1)


def test_coverage_of_the_model_is_the_simulators():
    scene, params = front_shelf(6)
    model = LayoutModel(scene, params)
    s = model.spins[0][1]
    cap = simulate(scene, params, seed=0)
    groups = cap.reads.group_by_tag_antenna()
    for k in model.targets:
        drawn = len(groups[(model.tags[k].epc, scene.spins[0].antenna)])
        assert s.spin_reads[k] == pytest.approx(drawn, rel=0.3)
    assert np.all(s.margin_db[model.targets] > 0)
    far = spin_terms(scene, params, scene.spins[0], np.array([[9.0, 0.75, 0.45]]), np.array([[1.0, 0, 0]]),
                     np.array([params.tag_gain_dbi]), np.array([params.tag_sensitivity_dbm]), [])
    assert far.margin_db[0] < 0 and far.spin_reads[0] < 1
