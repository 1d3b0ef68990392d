"""Each equation of both papers against a case computed by hand."""

import math

import numpy as np
import pytest

from antspin import geometry as geo
from antspin.methods.paper import corrected_rotation_angle, rotation_angle
from antspin.methods.wang import (
    choose_frequency_pair,
    dual_frequency_range,
    max_rss_bearing,
    phase_range,
    zone_bearing,
)
from antspin.pathloss import alpha_ratio, distance_from_references, path_loss_exponent
from antspin.peaks import (
    fit_quadratic,
    intercept_window,
    main_block,
    quadratic_vertex,
    unwrap_full_turn,
    wavelet_denoise,
)
from antspin.scene import Plane, Spin

C = 299_792_458.0


def test_eq5_7_least_squares_parabola_recovers_coefficients():
    t = np.linspace(-3, 3, 13)
    a, b, c = fit_quadratic(t, -0.5 * t**2 + 0.4 * t - 50.0)
    assert (a, b, c) == pytest.approx((-0.5, 0.4, -50.0), abs=1e-9)


def test_eq5_7_vertex_by_hand():
    # P = -0.5 t^2 + 0.4 t - 50: t* = 0.4, P* = -50 + 0.16/2 = -49.92
    assert quadratic_vertex(-0.5, 0.4, -50.0) == pytest.approx((0.4, -49.92))


def test_eq5_7_least_squares_is_least_squares():
    rng = np.random.default_rng(3)
    t = np.linspace(-2, 2, 40)
    y = 1.0 - t**2 + rng.normal(0, 0.1, t.size)
    assert fit_quadratic(t, y) == pytest.approx(tuple(np.polyfit(t, y, 2)), abs=1e-9)


def test_eq8_rotation_angle():
    # 30 s into a 120 s turn: a quarter turn
    assert rotation_angle(32.0, 2.0, 122.0) == pytest.approx(math.pi / 2)
    assert rotation_angle(32.0, 2.0, 62.0, math.pi) == pytest.approx(math.pi / 2)


def test_eq9_reference_correction():
    # the reference should peak at 40 s but peaked at 42 s: everything is 2 s late
    phi = corrected_rotation_angle(32.0, 2.0, 122.0, t_r1_s=40.0, t_r2_s=42.0)
    assert phi == pytest.approx(2 * math.pi * 28.0 / 120.0)


def test_eq11_14_two_reference_distance():
    # n = 4 (backscatter, free space), P0 = -40 dBm at 1 m
    rssi = lambda d: -40.0 - 40.0 * math.log10(d)  # noqa: E731
    assert alpha_ratio(rssi(1.5), rssi(1.0), rssi(2.0)) == pytest.approx(
        math.log10(1.5) / math.log10(0.5))
    assert distance_from_references(rssi(1.5), rssi(1.0), rssi(2.0), 1.0, 2.0) == pytest.approx(1.5)
    # beyond both references too, and with the references swapped
    assert distance_from_references(rssi(3.0), rssi(2.0), rssi(1.0), 2.0, 1.0) == pytest.approx(3.0)
    assert path_loss_exponent(rssi(1.0), rssi(2.0), 1.0, 2.0) == pytest.approx(4.0)


def test_eq15_by_hand():
    # theta 30 deg, L 0.75 m, d 1.2 m, H 1.3 m: X = 0.4330, W = 0.8660, Z = 1.3 - sqrt(0.69)
    x, y, z = geo.position_2d(math.radians(30), 0.75, 1.2, 1.3)
    assert (x, y, z) == pytest.approx((0.75 * math.tan(math.radians(30)), 0.75, 1.3 - math.sqrt(0.69)))
    assert geo.position_2d(math.radians(30), 0.75, 1.2, 1.3, "above")[2] == pytest.approx(
        1.3 + math.sqrt(0.69))


def test_relative_incident_angle_signs_on_both_sides():
    origin = np.array([0.0, 0.0, 1.3])
    front = Plane("front", np.array([0, 0.75, 0]), np.array([0, -1.0, 0]))
    back = Plane("back", np.array([0, -0.75, 0]), np.array([0, 1.0, 0]))
    assert geo.relative_incident_angle(math.radians(60), origin, front) == pytest.approx(math.radians(30))
    assert geo.relative_incident_angle(math.radians(120), origin, front) == pytest.approx(math.radians(-30))
    assert geo.relative_incident_angle(math.radians(240), origin, back) == pytest.approx(math.radians(30))
    # facing away from the plane: |theta| > 90 deg, and the ray misses it
    assert abs(geo.relative_incident_angle(math.radians(270), origin, front)) > math.pi / 2
    fix = geo.locate_on_plane(origin, math.radians(270), 1.0, front)
    assert fix.position_m is None and "never meets" in fix.reason


def test_generalised_eq15_vertical_plane_is_eq15():
    origin = np.array([0.0, 0.0, 1.3])
    front = Plane("front", np.array([0, 0.75, 0]), np.array([0, -1.0, 0]))
    fix = geo.locate_on_plane(origin, math.radians(60), 1.2, front)
    x, y, z = geo.position_2d(math.radians(30), 0.75, 1.2, 1.3)
    assert fix.position_m == pytest.approx([x, y, z])
    assert not fix.short


def test_generalised_eq15_rotated_plane_and_short_distance():
    origin = np.array([1.0, 2.0, 1.0])
    # a wall through (3, 2) facing the antenna along -x
    wall = Plane("w", np.array([3.0, 0, 0]), np.array([-1.0, 0, 0]))
    tag = np.array([3.0, 2.5, 0.4])
    d = float(np.linalg.norm(tag - origin))
    bearing = math.atan2(0.5, 2.0)
    assert geo.locate_on_plane(origin, bearing, d, wall).position_m == pytest.approx(tag)
    short = geo.locate_on_plane(origin, bearing, 1.5, wall)
    assert short.short and short.position_m[2] == pytest.approx(1.0)


def test_generalised_eq15_horizontal_plane():
    # tags lying on a table at z = 0.5, antenna at 1.3: rho = sqrt(1 - 0.64) = 0.6
    table = Plane("table", np.array([0, 0, 0.5]), np.array([0, 0, 1.0]))
    fix = geo.locate_on_plane(np.array([0.0, 0.0, 1.3]), math.radians(45), 1.0, table)
    assert fix.position_m == pytest.approx([0.6 / math.sqrt(2), 0.6 / math.sqrt(2), 0.5])


def test_eq16_17_sphere_loop_by_hand():
    # tag at (0.3, 0.5, H - 0.4), B at y = 1.5: d1 = sqrt(0.5), d2 = sqrt(1.25)
    y, r = geo.sphere_loop(math.sqrt(0.5), math.sqrt(1.25), 1.5)
    assert (y, r) == pytest.approx((0.5, 0.5))


def test_eq18_by_hand():
    x = geo.eq18_x(math.sqrt(0.5), math.sqrt(1.25), 0.5, math.atan(0.3 / 0.5), math.atan(0.3 / 1.0))
    assert x == pytest.approx(0.3)
    assert geo.z_on_loop(0.3, 0.5) == (pytest.approx(-0.4), False)
    assert geo.z_on_loop(0.3, 0.5, "above")[0] == pytest.approx(0.4)


def test_aoa_bearings_cross():
    a, b = np.array([0.0, 0.0, 1.3]), np.array([0.0, 1.5, 1.3])
    xy = geo.intersect_bearings(a, math.atan2(0.5, 0.3), b, math.atan2(-1.0, 0.3))
    assert xy == pytest.approx([0.3, 0.5])
    assert geo.intersect_bearings(a, math.pi / 2, b, -math.pi / 2) is None  # in line


def test_wang_zone_and_max_rss():
    assert zone_bearing(math.radians(50), math.radians(110)) == pytest.approx(math.radians(80))
    theta = np.radians([60, 70, 75, 78, 80, 100, 120])
    rssi = np.array([-60, -55, -50, -48, -48, -52, -40.0])  # -40 is outside theta_e +- 15
    assert max_rss_bearing(theta, rssi, math.radians(80)) == pytest.approx(math.radians(79))


def test_wang_eq10_13_dual_frequency_range():
    f0, f1, r = 840.125e6, 844.875e6, 3.0
    ph0, ph1 = (4 * math.pi * f0 * r / C) % (2 * math.pi), (4 * math.pi * f1 * r / C) % (2 * math.pi)
    assert dual_frequency_range(ph0, ph1, f0, f1) == pytest.approx(3.0, abs=1e-9)
    # Eq. 10 alone is ambiguous beyond lambda/2 = 17.8 cm
    assert phase_range(ph0, f0) < 0.18
    # unambiguous range c / (2 df) = 31.5 m for the paper's pair
    assert C / (2 * (f1 - f0)) == pytest.approx(31.56, abs=0.01)


def test_wang_frequency_pair_widest_within_range():
    chans = np.array([902.75, 910.25, 915.25, 927.25])
    assert choose_frequency_pair(chans, 6.0) == (902.75, 927.25)
    assert choose_frequency_pair(chans, 10.0) == (902.75, 915.25)  # df <= 14.99 MHz
    assert choose_frequency_pair(np.array([915.25]), 6.0) is None


def test_segmentation_keeps_largest_block():
    t = np.array([0.0, 0.2, 0.4, 5.0, 5.1, 5.2, 5.3, 5.4, 12.0])
    assert main_block(t, 1.0).tolist() == [False] * 3 + [True] * 5 + [False]


def test_window_centres_on_tied_maxima():
    t = np.arange(10.0)
    rssi = np.array([-60, -58, -55, -50, -50, -50, -55, -58, -60, -62.0])
    kept, (lo, hi) = intercept_window(t, rssi, 2.0)
    assert (lo, hi) == (2.0, 6.0) and kept.sum() == 5


def test_full_turn_unwrap_joins_start_and_end():
    spin = Spin("S", "A", 0.0, 120.0, 0.0, 2 * math.pi)
    t = np.array([0.5, 1.0, 2.0, 60.0, 118.0, 119.0])
    t_u, turn = unwrap_full_turn(t, spin)
    assert turn == 120.0 and t_u.tolist() == [120.5, 121.0, 122.0, 60.0, 118.0, 119.0]
    half = Spin("H", "A", 0.0, 60.0, 0.0, math.pi)
    assert unwrap_full_turn(t[:4], half)[1] == 0.0


def test_wavelet_denoise_noise_free_unchanged_noisy_smoothed():
    t = np.linspace(-1, 1, 64)
    clean = -50 - 10 * t**2
    assert wavelet_denoise(clean) == pytest.approx(clean, abs=0.05)
    noisy = clean + np.random.default_rng(0).normal(0, 1.0, t.size)
    assert np.std(wavelet_denoise(noisy) - clean) < 0.7 * np.std(noisy - clean)
    gentle = wavelet_denoise(noisy, rule="minimax")
    assert np.std(gentle - clean) < np.std(noisy - clean)
    assert np.std(gentle - noisy) < np.std(wavelet_denoise(noisy) - noisy)  # removes less
    with pytest.raises(ValueError, match="threshold rule"):
        wavelet_denoise(noisy, rule="sure")


def test_read_all_round_is_cut_opposite_the_peak():
    from antspin.peaks import fit_peak

    spin = Spin("S", "A", 0.0, 120.0, 0.0, 2 * math.pi)
    t = np.arange(0.0, 120.0, 0.1)
    t = np.delete(t, [800])  # the largest gap, 0.2 s, right at the peak (t = 80 s)
    off = 2 * math.pi * (t - 80.0) / 120.0
    rssi = -50 + np.maximum(35 * np.log10(np.maximum(np.cos(off), 1e-6)), -25)
    t_u, turn = unwrap_full_turn(t, spin, rssi, gap_s=5 / 3)
    assert turn == 120.0 and np.ptp(t_u[np.abs(rssi - rssi.max()) < 3]) < 40  # whole, not split
    fit = fit_peak(t, rssi, spin)
    assert fit.peak_t_s == pytest.approx(80.0, abs=0.05)


def test_block_gap_scales_with_the_tags_own_read_rate():
    from antspin.peaks import PeakParams, block_gap_s

    spin = Spin("S", "A", 0.0, 60.0, 0.0, 2 * math.pi)  # 6 deg/s: 5 deg is 0.83 s
    p = PeakParams()
    assert block_gap_s(spin, p) == pytest.approx(1.0)  # the floor in time
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.exponential(1 / 6.0, 400))  # 6 reads/s, Poisson
    gap = block_gap_s(spin, p, t)
    assert gap == pytest.approx(15 * np.median(np.diff(t)))
    assert main_block(t, gap).all()  # no gap of a Poisson stream splits it
    assert not main_block(np.append(t, t[-1] + 10 * gap), gap).all()


def test_eq18_beyond_the_antennas():
    # A at y=0, B at y=1 (the local frame); a tag at (x=0.8, y=1.5, z=-0.4): beyond B
    tag = np.array([0.8, 1.5, -0.4])
    d1, d2 = float(np.linalg.norm(tag)), float(np.linalg.norm(tag - [0, 1.0, 0]))
    y, r = geo.sphere_loop(d1, d2, 1.0)
    a1, a2 = math.atan2(0.8, 1.5), math.atan2(0.8, 1.0 - 1.5)
    assert y == pytest.approx(1.5)
    assert geo.eq18_x(d1, d2, r, a1, a2, y, 1.0) == pytest.approx(0.8)
    # the paper's unsigned form is right only between the antennas
    assert geo.eq18_x(d1, d2, r, a1, a2) != pytest.approx(0.8)


def test_coarse_timestamps_fail_cleanly():
    from antspin.peaks import fit_peak

    spin = Spin("S", "A", 0.0, 120.0, 0.0, 2 * math.pi)
    fit = fit_peak(np.array([50.0, 50, 50, 51, 51, 51]), np.array([-50.0, -49, -50, -49, -48, -49]), spin)
    assert fit.flag == "fit_failed" and "distinct" in fit.reason


def test_motion_reports_extend_past_their_ends():
    from antspin.rotation import Rotation

    spin = Spin("S", "A", 0.0, 120.0, 0.0, 2 * math.pi)  # 3 deg/s ccw
    t = np.arange(0.0, 120.5, 0.5)
    rot = Rotation.from_motion(spin, t, np.radians(3.0 * t))
    nominal = Rotation.nominal(spin)
    for ts in (-0.7, 60.0, 121.0):
        assert rot.azimuth_rad(ts) == pytest.approx(nominal.azimuth_rad(ts))
    for p in (-0.03, 1.0, 2 * math.pi + 0.05):
        assert rot.time_at_progress(p) == pytest.approx(nominal.time_at_progress(p))
