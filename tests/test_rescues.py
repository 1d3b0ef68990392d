"""Rescues of the §5.2 peak fit and of Eq. 11–14's two references, each on a case built to
need it, and each giving the plain paper step's answer wherever that step succeeds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import synthetic as S

from antspin.capture import Capture
from antspin.methods import get_method
from antspin.pathloss import distance_from_anchors, fit_log_distance
from antspin.peaks import PeakParams, fit_peak
from antspin.scene import Spin

SPIN = Spin("S", "A", 0.0, 120.0, 0.0, 2 * math.pi)  # 3 deg/s
PLAIN = PeakParams(rescue=False)


def lobe(centre_s: float = 60.0, half_deg: float = 60.0, rate_hz: float = 10.0, top_dbm: float = -50.0):
    """Reads of one tag across an ideal two-way cos^q lobe (70 deg one-way), noise-free."""
    t = np.arange(centre_s - half_deg / 3, centre_s + half_deg / 3, 1 / rate_hz)
    off = np.radians(3.0 * (t - centre_s))
    return t, top_dbm + 20 * S.Q * np.log10(np.cos(off))


def test_a_clean_lobe_is_the_paper_step_exactly():
    t, rssi = lobe()
    plain, rescued = fit_peak(t, rssi, SPIN, PLAIN), fit_peak(t, rssi, SPIN)
    assert plain.flag is None and rescued.notes == ()
    assert rescued.peak_t_s == plain.peak_t_s and rescued.coeffs == plain.coeffs
    assert plain.peak_t_s == pytest.approx(60.0, abs=0.05)


def test_vertex_outside_the_window_is_refit_on_the_vertex():
    # one stray read 10 dB up on the flank, 25 deg from boresight: the paper's window
    # centres on it and its parabola peaks outside the reads
    t, rssi = lobe()
    k = int(np.argmin(np.abs(t - (60.0 + 25 / 3))))
    rssi[k] += 10.0
    plain = fit_peak(t, rssi, SPIN, PLAIN)
    assert plain.flag == "no_peak" and "outside the reads" in plain.reason
    fit = fit_peak(t, rssi, SPIN)
    assert fit.flag is None and [n[0] for n in fit.notes] == ["peak_refit"]
    assert "re-centred on the vertex" in fit.notes[0][1] or "towards the vertex" in fit.notes[0][1]
    assert fit.peak_t_s == pytest.approx(60.0, abs=0.3)  # within 1 deg


def notched_lobe():
    """A flat-topped lobe (level within +-20 deg, then the cos^q flanks) with a 1.5 dB
    multipath dip +-5 deg wide at boresight: over the paper's +-15 deg it is convex."""
    t, _ = lobe()
    off = np.abs(3.0 * (t - 60.0))
    flank = 20 * S.Q * np.log10(np.cos(np.radians(np.maximum(off - 20.0, 0.0))))
    return t, -50.0 + flank - 1.5 * np.clip(1 - off / 5.0, 0, None)


def test_upward_parabola_is_refit_in_a_wider_window():
    t, rssi = notched_lobe()
    plain = fit_peak(t, rssi, SPIN, PLAIN)
    assert plain.flag == "no_peak" and "opens upward" in plain.reason
    fit = fit_peak(t, rssi, SPIN)
    assert fit.flag is None and fit.notes[0][0] == "peak_refit" and "widened" in fit.notes[0][1]
    assert fit.peak_t_s == pytest.approx(60.0, abs=1.0)  # the notch is symmetric


def test_no_refit_left_falls_back_to_the_denoised_lobe_centre():
    t, rssi = notched_lobe()
    fit = fit_peak(t, rssi, SPIN, PeakParams(max_refits=0))
    assert fit.flag is None and fit.notes[0][0] == "peak_fallback"
    assert "opens upward" in fit.notes[0][1]
    assert fit.peak_t_s == pytest.approx(60.0, abs=1.0)


def test_a_lobe_cut_off_by_the_sweep_gets_no_made_up_centre():
    half = Spin("H", "A", 0.0, 60.0, 0.0, math.pi)  # 180 deg; the tag's lobe peaks past its end
    t, rssi = lobe(centre_s=65.0)
    keep = t <= 60.0
    fit = fit_peak(t[keep], rssi[keep], half)
    assert fit.peak_t_s is None and fit.flag == "no_peak" and "centre was not read" in fit.reason


def test_a_back_lobe_with_more_reads_loses_to_the_main_lobe():
    # main lobe at 30 s; behind the antenna (90 s) a back lobe 18 dB down is read three
    # times as often (only this tag is powered there, so it gets the reader to itself)
    t1, r1 = lobe(centre_s=30.0, half_deg=45.0)
    t2, r2 = lobe(centre_s=90.0, half_deg=45.0, rate_hz=30.0, top_dbm=-68.0)
    t, rssi = np.concatenate([t1, t2]), np.concatenate([r1, r2])
    plain = fit_peak(t, rssi, SPIN, PLAIN)
    assert plain.peak_t_s == pytest.approx(90.0, abs=0.1)  # the paper keeps the largest block
    fit = fit_peak(t, rssi, SPIN)
    assert fit.peak_t_s == pytest.approx(30.0, abs=0.1)
    assert fit.notes[0][0] == "double_lobe" and "over the larger" in fit.notes[0][1]


def test_a_weaker_second_lobe_leaves_the_paper_step_alone():
    t1, r1 = lobe(centre_s=30.0, half_deg=45.0)
    t2, r2 = lobe(centre_s=90.0, half_deg=30.0, top_dbm=-68.0)  # fewer reads, 18 dB down
    t, rssi = np.concatenate([t1, t2]), np.concatenate([r1, r2])
    plain, fit = fit_peak(t, rssi, SPIN, PLAIN), fit_peak(t, rssi, SPIN)
    assert fit.notes == () and fit.peak_t_s == plain.peak_t_s


def test_rescues_change_nothing_where_the_paper_step_succeeds_on_simulated_spins():
    from antspin.sim import load_scene, simulate
    from app.bench import SCENES

    scene, params = load_scene(SCENES / "paper-2d.json")
    cap = simulate(scene, params, seed=3)
    groups = cap.reads.group_by_tag_antenna()
    spin = cap.scene.spins[0]
    compared = 0
    for idx in groups.values():
        t, rssi = cap.reads.t_s[idx], cap.reads.rssi_dbm[idx]
        plain, fit = fit_peak(t, rssi, spin, PLAIN), fit_peak(t, rssi, spin)
        if plain.flag is None and not any(n[0] == "double_lobe" for n in fit.notes):
            assert fit.peak_t_s == plain.peak_t_s and fit.peak_rssi_dbm == plain.peak_rssi_dbm
            compared += 1
    assert compared >= 40


# ---------------------------------------------------------------------------- references


def test_eq1_fitted_exponent_and_anchored_distance():
    d = np.array([0.8, 1.0, 1.6, 0.9, 2.0])
    group = ["A", "A", "A", "B", "B"]
    rssi = np.where(np.array(group) == "A", -30.0, -36.0) - 35.0 * np.log10(d)  # n = 3.5
    assert fit_log_distance(rssi, d, group) == pytest.approx(3.5)
    assert fit_log_distance(rssi[[0, 3]], d[[0, 3]], ["A", "B"]) is None  # one per antenna
    assert distance_from_anchors(-30.0 - 35.0 * math.log10(1.3), rssi[:2], d[:2], 3.5) == pytest.approx(1.3)


def without_reads_of(cap: Capture, epcs: set[str]) -> Capture:
    keep = ~np.isin(cap.reads.epc, [cap.reads.epcs.index(e) for e in epcs])
    return dataclasses.replace(cap, reads=cap.reads.take(keep))


def test_one_reference_never_read_its_array_ranges_with_the_others():
    scene = S.scene_2d()
    lost = next(r.epc for r in scene.references if r.plane == "front")
    cap = without_reads_of(S.capture(scene), {lost})
    plain = get_method("paper", fallback=False).locate(cap)
    est = get_method("paper").locate(cap)
    for p, t in zip(plain.tags, est.tags, strict=True):
        if t.plane == "front":
            assert not p.located and "reference_missing" in p.flags
            assert t.located and t.error_m < 0.01 and "reference_substituted" in t.flags
            assert "plane back" in t.reasons["reference_substituted"]
        else:  # the paper's own step succeeds there: the same answer
            assert np.array_equal(p.position_m, t.position_m) and not t.flags


def test_an_antenna_with_one_reference_ranges_with_the_fitted_exponent():
    scene = S.scene_3d()  # references 0-3 at the block's corners, read by both antennas
    cap = S.capture(scene)
    # antenna B (spin B1) reads only reference 0; A reads all four
    b = cap.reads.antenna == cap.reads.antenna_ids.index("B")
    gone = b & np.isin(cap.reads.epc, [cap.reads.epcs.index(r.epc) for r in scene.references[1:]])
    cap = dataclasses.replace(cap, reads=cap.reads.take(~gone))
    est = get_method("paper").locate(cap)
    for t in est.tags:
        assert t.located and t.error_m < 0.02
        assert "pathloss_fitted" in t.flags and "n = 4.00" in t.reasons["pathloss_fitted"]
        assert t.spins["B1"].details["path_loss_exponent"] == pytest.approx(4.0)


def test_no_pair_anywhere_ranges_with_free_space_and_says_so():
    scene = S.scene_2d()
    keep = next(r.epc for r in scene.references if r.plane == "front")
    cap = without_reads_of(S.capture(scene), {r.epc for r in scene.references} - {keep})
    est = get_method("paper").locate(cap)
    assert all(t.located and "pathloss_free_space" in t.flags for t in est.tags)
    assert all(t.error_m < 0.01 for t in est.tags)  # the ideal spins follow n = 4 exactly
    assert "free space" in est.tags[0].reasons["pathloss_free_space"]
