"""Physics of the simulator: link budget, pattern, multipath, powering, Doppler, turntable."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from antspin.scene import Antenna, Scene, Spin, Tag
from antspin.sim import SimParams, load_scene, simulate
from antspin.sim.antenna import ReaderPattern, cos_exponent
from antspin.sim.channel import (
    build_reflectors,
    free_space_rssi_dbm,
    one_way_channel,
    round_trip_phase_rad,
)
from antspin.sim.inventory import Gen2Timing, logistic_probability
from antspin.sim.params import C_M_S
from antspin.sim.turntable import TrueRotation

SCENES = Path(__file__).resolve().parents[1] / "assets" / "scenes"

# A clean laboratory: no floor, no static spread, no squint, no turntable error.
CLEAN = SimParams(floor_gamma=0.0, tag_gain_sigma_db=0.0, tag_sensitivity_sigma_db=0.0,
                  antenna_squint_az_deg=0.0, antenna_asymmetry_frac=0.0,
                  turntable_latency_s=0.0, turntable_latency_sigma_s=0.0,
                  turntable_speed_error_sigma_frac=0.0)
VERTICAL = {"sim": {"axis": [0.0, 0.0, 1.0]}}  # broadside to every horizontal direction


def one_antenna_scene(tags_xyz, sweep_deg=360.0, duration_s=120.0, start_deg=0.0,
                      arm_m=0.0, height_m=1.0) -> Scene:
    tags = [Tag(epc=f"E200{k:020X}", role="target", position_m=np.array(p, dtype=float),
                extra=dict(VERTICAL)) for k, p in enumerate(tags_xyz)]
    return Scene(antennas=[Antenna("A", np.array([0.0, 0.0, height_m]), arm_m=arm_m)],
                 spins=[Spin("A1", "A", 1.0, 1.0 + duration_s, math.radians(start_deg),
                             math.radians(sweep_deg), 1)],
                 tags=tags)


# ---------------------------------------------------------------------------- link budget


def test_free_space_rssi_falls_12_db_per_doubling():
    d = np.array([0.5, 1.0, 2.0, 4.0, 8.0])
    rssi = free_space_rssi_dbm(d, SimParams())
    assert np.allclose(np.diff(rssi), -40 * math.log10(2), atol=1e-9)  # 12.04 dB
    # Friis both ways at 1 m, 915 MHz: 30 - 2 - 6 - 8 + 2 (9 + 2) - 2 * 31.7 dB
    fspl_1m = 20 * math.log10(4 * math.pi * 915e6 / C_M_S)
    assert rssi[1] == pytest.approx(30 - 2 - 6 - 8 + 22 - 2 * fspl_1m, abs=1e-6)


def test_simulated_reads_fall_12_db_per_doubling_within_1_db():
    # Antenna looking along +x (1 deg sweep), tags on boresight at 1, 2 and 4 m.
    scene = one_antenna_scene([(1.0, 0.0, 1.0), (2.0, 0.0, 1.0), (4.0, 0.0, 1.0)],
                              sweep_deg=1.0, duration_s=20.0, start_deg=-0.5)
    cap = simulate(scene, CLEAN, seed=4)
    med = [np.median(cap.reads.rssi_dbm[cap.reads.epc == k]) for k in range(3)]
    assert all(np.sum(cap.reads.epc == k) > 500 for k in range(3))
    for a, b in zip(med, med[1:], strict=False):
        assert b - a == pytest.approx(-12.04, abs=1.0)


def test_phase_is_round_trip_4_pi_f_d_over_c():
    pattern = ReaderPattern.for_antenna(None, CLEAN)
    d = np.linspace(0.5, 3.0, 11)
    tag = np.stack([d, 0 * d, 0 * d], axis=-1)
    f = 910.25e6
    h = one_way_channel(np.zeros(3), 0.0, 0.0, pattern, tag, np.array([0.0, 0.0, 1.0]), 2.0,
                        "dipole", f, [])
    expected = np.mod(4 * np.pi * f * d / C_M_S, 2 * np.pi)
    err = np.angle(np.exp(1j * (round_trip_phase_rad(h) - expected)))
    assert np.max(np.abs(err)) < 1e-9


# ---------------------------------------------------------------------------- antenna pattern


@pytest.mark.parametrize("hpbw_deg", [65.0, 70.0])
def test_pattern_is_3_db_down_at_half_beamwidth_one_way(hpbw_deg):
    bw = math.radians(hpbw_deg)
    pat = ReaderPattern(gain_dbi=9.0, hpbw_az_rad=bw, hpbw_el_rad=math.radians(60.0))
    g0 = float(pat.gain_offsets_lin(0.0, 0.0))
    assert 10 * math.log10(g0) == pytest.approx(9.0)
    for phi in (bw / 2, -bw / 2):
        assert 10 * math.log10(pat.gain_offsets_lin(phi, 0.0) / g0) == pytest.approx(-3.01, abs=0.01)
    for eps in (math.radians(30), -math.radians(30)):
        assert 10 * math.log10(pat.gain_offsets_lin(0.0, eps) / g0) == pytest.approx(-3.01, abs=0.01)
    # back-lobe floor and monotonic main lobe
    assert 10 * math.log10(pat.gain_offsets_lin(math.pi, 0.0) / g0) == pytest.approx(-22.0)
    phis = np.linspace(0, math.pi / 2, 50)
    assert np.all(np.diff(pat.gain_offsets_lin(phis, 0.0)) <= 1e-12)
    assert cos_exponent(bw) == pytest.approx(math.log(0.5) / math.log(math.cos(bw / 2)))


def test_pattern_squint_asymmetry_and_tilt():
    pat = ReaderPattern(9.0, math.radians(70), math.radians(70), squint_az_rad=math.radians(4),
                        asymmetry_frac=0.1)
    phis = np.radians(np.linspace(-20, 20, 4001))
    assert math.degrees(phis[np.argmax(pat.gain_offsets_lin(phis, 0.0))]) == pytest.approx(4, abs=0.02)
    left = pat.gain_offsets_lin(math.radians(4 + 30), 0.0)
    right = pat.gain_offsets_lin(math.radians(4 - 30), 0.0)
    assert left > right  # the left half-beam is wider
    # tilt: a boresight 20 deg down sees best a direction 20 deg down
    flat = ReaderPattern(9.0, math.radians(70), math.radians(70))
    down = np.array([math.cos(math.radians(-20)), 0.0, math.sin(math.radians(-20))])
    assert flat.gain_lin(down, 0.0, math.radians(-20)) == pytest.approx(10 ** 0.9)
    assert flat.gain_lin(down, 0.0, 0.0) < 10 ** 0.9 * 0.85  # cos(20 deg)^3.47 = 0.81


def test_scene_antenna_hints_are_used():
    a = Antenna("A", np.zeros(3), gain_dbi=12.0, beamwidth_rad=math.radians(45))
    pat = ReaderPattern.for_antenna(a, SimParams())
    assert pat.gain_dbi == 12.0 and pat.hpbw_az_rad == pytest.approx(math.radians(45))
    pat = ReaderPattern.for_antenna(a, SimParams(use_scene_antenna_hints=False))
    assert pat.gain_dbi == 9.0


# ---------------------------------------------------------------------------- multipath


def test_wall_reflection_makes_rssi_frequency_selective():
    # Fixed geometry (1 deg sweep): a tag 3 m in front of the antenna, a wall 1 m behind it.
    # The wall path is 2 m longer, so its phase 2 pi f dd / c swings ~1 rad over the band
    # and the coherent sum ripples from channel to channel; without the wall it is flat.
    scene = one_antenna_scene([(3.0, 0.0, 1.0)], sweep_deg=1.0, duration_s=60.0,
                              start_deg=-0.5)
    wall = {"type": "plane", "point": [4.0, 0.0, 0.0], "normal": [-1.0, 0.0, 0.0],
            "gamma": 0.6}
    spreads = {}
    for reflectors in ((), (wall,)):
        params = CLEAN.replace(reflectors=reflectors, rssi_read_sigma_db=0.0)
        r = simulate(scene, params, seed=2).reads
        per_channel = [np.median(r.rssi_dbm[r.channel_mhz == c]) for c in np.unique(r.channel_mhz)]
        assert len(per_channel) == 50
        spreads[len(reflectors)] = np.ptp(per_channel)
    assert spreads[0] <= 0.5      # 40 lg(f) over 902-928 MHz is 0.5 dB
    assert spreads[1] > 3.0


def test_image_source_geometry_and_bounded_reflectors():
    params = SimParams(floor_gamma=0.0, reflectors=(
        {"type": "rect", "center": [0.0, 2.0, 1.0], "normal": [0.0, -1.0, 0.0],
         "u": [1.0, 0.0, 0.0], "size": [1.0, 1.0], "gamma": 1.0, "gamma_phase_deg": 0.0},))
    refl = build_reflectors(params)
    pat = ReaderPattern(0.0, math.radians(179), math.radians(179), front_to_back_db=0.0)
    tag = np.array([0.0, 1.0, 1.0])
    p = np.array([0.0, 0.0, 1.0])
    h = one_way_channel(p, math.pi / 2, 0.0, pat, tag, np.array([0.0, 0.0, 1.0]), 0.0,
                        "isotropic", 915e6, refl)
    h_los = one_way_channel(p, math.pi / 2, 0.0, pat, tag, np.array([0.0, 0.0, 1.0]), 0.0,
                            "isotropic", 915e6, [])
    lam = C_M_S / 915e6
    k = 2 * math.pi / lam
    # image of the tag at y = 3: path 3 m, amplitude lambda / (4 pi 3)
    expected = h_los + lam / (4 * math.pi * 3.0) * np.exp(-1j * k * 3.0)
    assert abs(h - expected) < 1e-9 * abs(h_los)
    # a tag whose specular point misses the rectangle gets no reflection
    tag2 = np.array([3.0, 1.0, 1.0])
    h2 = one_way_channel(p, 0.0, 0.0, pat, tag2, np.array([0.0, 0.0, 1.0]), 0.0,
                         "isotropic", 915e6, refl)
    h2_los = one_way_channel(p, 0.0, 0.0, pat, tag2, np.array([0.0, 0.0, 1.0]), 0.0,
                             "isotropic", 915e6, [])
    assert h2 == pytest.approx(h2_los)


# ---------------------------------------------------------------------------- powering


def zone_width_deg(cap) -> float:
    """Angular extent of the reads of tag 0 (1-degree bins with at least one read)."""
    r = cap.reads
    spin = cap.scene.spins[0]
    az = np.degrees((r.t_s[r.epc == 0] - spin.t_start_s) * spin.rate_rad_s) % 360
    return float(np.count_nonzero(np.histogram(az, bins=360, range=(0, 360))[0]))


def test_interrogation_zone_grows_with_transmit_power():
    scene = one_antenna_scene([(0.0, 3.0, 1.0)])
    widths = [zone_width_deg(simulate(scene, CLEAN.replace(tx_power_dbm=p), seed=5))
              for p in (22.0, 26.0, 30.0)]
    assert 20 < widths[0] < widths[1] < widths[2] < 200
    assert widths[2] - widths[0] > 20


def test_tag_is_silent_below_its_chip_sensitivity():
    # 12 m away at 20 dBm: the forward link cannot reach -18 dBm; nothing is read.
    scene = one_antenna_scene([(0.0, 12.0, 1.0)])
    assert len(simulate(scene, CLEAN.replace(tx_power_dbm=20.0), seed=1).reads) == 0
    p = logistic_probability(np.array([-10.0, -0.75, 0.0, 0.75, 10.0]), 1.5)
    assert p[0] < 1e-5 and p[-1] > 1 - 1e-5
    assert p[1] == pytest.approx(0.1) and p[2] == pytest.approx(0.5) and p[3] == pytest.approx(0.9)


def test_read_spread_at_one_angle_matches_the_measured_0_3_to_0_9_db():
    scene = one_antenna_scene([(1.5, 0.0, 1.0)], sweep_deg=1.0, duration_s=20.0,
                              start_deg=-0.5)
    r = simulate(scene, CLEAN, seed=8).reads
    channels, counts = np.unique(r.channel_mhz, return_counts=True)
    on_channel = r.rssi_dbm[r.channel_mhz == channels[np.argmax(counts)]]
    assert on_channel.size > 50
    assert 0.3 <= np.std(on_channel) <= 0.9


# ---------------------------------------------------------------------------- inventory


def test_gen2_rate_single_tag_and_many():
    g = Gen2Timing.from_params(SimParams())
    rates = g.aggregate_rate_hz(np.array([1.0, 10.0, 1000.0]))
    assert 150 < rates[0] < 300            # one tag alone, Miller 4
    assert 150 < rates[2] < 220            # ~1/e slot efficiency
    fast = Gen2Timing.from_params(SimParams(gen2_miller=1, gen2_blf_hz=640e3,
                                            gen2_tari_s=6.25e-6)).aggregate_rate_hz(1000.0)
    assert fast > 3 * rates[2]             # FM0 at 640 kHz is the high-throughput mode


def test_reads_per_tag_on_paper_2d_are_in_the_papers_range():
    scene, params = load_scene(SCENES / "paper-2d.json")
    cap = simulate(scene, params, seed=0)
    counts = np.bincount(cap.reads.epc, minlength=len(cap.reads.epcs))
    # Shen §6.1: "about 500" per tag per rotation at 3 deg/s; §6.4.5: 200-500 at 3-6 deg/s
    assert 200 <= counts.mean() <= 500
    assert np.percentile(counts, 10) >= 150          # every tag is read well
    assert counts.max() <= 900


# ---------------------------------------------------------------------------- turntable


def test_turntable_latency_and_speed_error():
    spin = Spin("A1", "A", 10.0, 130.0, 0.0, 2 * math.pi, 1)
    rot = TrueRotation(spin, latency_s=0.8, speed_error_frac=0.01)
    assert rot.azimuth_rad(10.0) == 0.0
    assert rot.azimuth_rad(10.8) == pytest.approx(0.0, abs=1e-12)
    assert rot.azimuth_rad(40.8) == pytest.approx(math.radians(90 * 1.01))
    assert rot.azimuth_rad(1000.0) == pytest.approx(2 * math.pi)   # stops after the sweep
    cw = TrueRotation(Spin("B1", "A", 0.0, 60.0, math.pi, math.pi, -1), 0.0, 0.0)
    assert cw.azimuth_rad(30.0) == pytest.approx(math.pi / 2)


def test_latency_shifts_the_rssi_peak_but_not_the_recorded_spin():
    scene = one_antenna_scene([(0.0, 1.5, 1.0)])
    peaks = []
    for latency in (0.0, 4.0):
        cap = simulate(scene, CLEAN.replace(turntable_latency_s=latency), seed=6)
        assert cap.scene.spins[0].t_start_s == 1.0 and cap.scene.spins[0].t_end_s == 121.0
        r = cap.reads
        t, rssi = r.t_s, r.rssi_dbm
        near = rssi >= np.max(rssi) - 3.0
        peaks.append(np.average(t[near], weights=10 ** (rssi[near] / 10)))
        truth = cap.scene.extra["simulation_truth"]["spins"]["A1"]
        assert truth["start_latency_s"] == pytest.approx(latency)
    assert peaks[1] - peaks[0] == pytest.approx(4.0, abs=1.0)


def test_motion_reports_follow_the_true_table():
    scene = one_antenna_scene([(0.0, 1.5, 1.0)])
    params = SimParams(motion_report_hz=10.0, turntable_latency_sigma_s=0.0,
                       turntable_speed_error_sigma_frac=0.0, turntable_latency_s=1.0)
    cap = simulate(scene, params, seed=1)
    t, az = cap.motion["A"]
    assert t.size == 1201
    rot = cap.rotation(cap.scene.spins[0])
    assert rot.has_motion
    # 1 s latency at 3 deg/s: the encoder shows the table 3 deg behind nominal at mid-spin
    lag = math.degrees((61.0 - 1.0) * (2 * math.pi / 120) - rot.progress_rad(61.0))
    assert lag == pytest.approx(3.0, abs=0.11)


def test_doppler_follows_the_arm_velocity():
    # 30 cm arm turning 360 deg in 4 s: v = 0.47 m/s, f_D max = 2 v f / c ~ 2.9 Hz.
    scene = one_antenna_scene([(0.0, 2.0, 1.0)], duration_s=4.0, arm_m=0.3)
    # an omnidirectional antenna (front-to-back 0 dB) so that the tag is read all round
    params = CLEAN.replace(doppler_sigma_hz=0.0, phase_read_sigma_rad=0.0,
                           antenna_front_to_back_db=0.0)
    r = simulate(scene, params, seed=3).reads
    v = 0.3 * 2 * math.pi / 4.0
    f_max = 2 * v * 915e6 / C_M_S
    assert np.max(np.abs(r.doppler_hz)) == pytest.approx(f_max, rel=0.1)
    # approaching (positive) while the arm swings from -x towards the tag at +y: az ~ 0 deg
    az = np.degrees((r.t_s - 1.0) * 2 * math.pi / 4.0) % 360
    assert np.median(r.doppler_hz[(az > 340) | (az < 20)]) > 0.8 * f_max
    assert np.median(r.doppler_hz[(az > 160) & (az < 200)]) < -0.8 * f_max
