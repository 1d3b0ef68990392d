"""What the simulator reports: quantisation, hopping, determinism, scenes and captures."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from antspin.capture import read_capture, scene_from_json
from antspin.sim import SimParams, load_scene, simulate, simulate_to, stream

SCENES = Path(__file__).resolve().parents[1] / "assets" / "scenes"
FCC_MHZ = 902.75 + 0.5 * np.arange(50)


@pytest.fixture(scope="module")
def paper2d():
    scene, params = load_scene(SCENES / "paper-2d.json")
    return scene, params, simulate(scene, params, seed=11)


def test_quantisation_of_rssi_and_phase(paper2d):
    r = paper2d[2].reads
    assert len(r) > 10_000
    assert np.array_equal(r.rssi_dbm * 2, np.round(r.rssi_dbm * 2))        # 0.5 dB steps
    code = r.phase_rad / (2 * np.pi / 4096)                                 # 12 bits
    assert np.allclose(code, np.round(code), atol=1e-9)
    assert r.phase_rad.min() >= 0 and r.phase_rad.max() < 2 * np.pi
    assert np.allclose(r.doppler_hz * 16, np.round(r.doppler_hz * 16))      # 1/16 Hz
    assert np.all(np.isfinite(r.rssi_dbm)) and r.rssi_dbm.max() < 0


def test_reads_are_sorted_inside_their_spins_and_coded_by_scene(paper2d):
    scene, _, cap = paper2d
    r = cap.reads
    assert np.all(np.diff(r.t_s) >= 0)
    spin = scene.spins[0]
    assert r.t_s.min() >= spin.t_start_s and r.t_s.max() <= spin.t_end_s
    assert r.antenna_ids == ("A",) and r.epcs == tuple(t.epc for t in scene.tags)
    src = cap.scene.source
    assert src["simulated"] is True and src["seed"] == 11 and "antspin" in src["software"]
    # ground truth stays in the scene; the recorded spin is the nominal one
    assert cap.scene.spins == scene.spins
    assert all(t.position_m is not None for t in cap.scene.targets)


def test_channels_follow_the_fcc_plan_with_short_dwells(paper2d):
    r = paper2d[2].reads
    assert np.all(np.isin(np.round(r.channel_mhz, 3), FCC_MHZ))
    assert np.unique(r.channel_mhz).size == 50
    change = np.flatnonzero(np.diff(r.channel_mhz) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(r)]]) - 1
    dwell = r.t_s[ends] - r.t_s[starts]
    assert dwell.max() <= 0.4                                   # FCC 15.247: <= 0.4 s
    seq = r.channel_mhz[starts]
    assert np.mean(np.diff(seq) > 0) < 0.8                      # pseudo-random, not a sweep
    # each channel used about equally
    counts = np.unique(seq, return_counts=True)[1]
    assert counts.max() - counts.min() <= 2


def test_phase_jumps_at_channel_changes_but_not_within(paper2d):
    r = paper2d[2].reads
    k = 0  # one tag, arm 0: phase is constant within a channel dwell (noise 0.1 rad)
    m = r.epc == k
    ph, ch = r.phase_rad[m], r.channel_mhz[m]
    d = np.angle(np.exp(1j * np.diff(ph)))
    same = np.diff(ch) == 0
    assert np.median(np.abs(d[same])) < 0.2
    assert np.median(np.abs(d[~same])) > 0.5


def test_determinism_by_seed():
    scene, params = load_scene(SCENES / "paper-3d.json")
    a = simulate(scene, params, seed=7).reads
    b = simulate(scene, params, seed=7).reads
    c = simulate(scene, params, seed=8).reads
    for k in ("t_s", "antenna", "epc", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz"):
        assert np.array_equal(getattr(a, k), getattr(b, k))
    assert len(a) != len(c) or not np.array_equal(a.rssi_dbm, c.rssi_dbm)
    assert not np.array_equal(a.t_s[:100], c.t_s[:100])


def test_stream_batches_concatenate_to_simulate():
    scene, params = load_scene(SCENES / "wang-room.json")
    whole = simulate(scene, params, seed=3).reads
    fractions = []
    for batch_s in (0.1, 2.5):
        batches = list(stream(scene, params, seed=3, batch_s=batch_s,
                              progress=fractions.append))
        assert all(len(b) for b in batches)
        assert all(np.ptp(b.t_s) < batch_s + 1e-9 for b in batches)
        t = np.concatenate([b.t_s for b in batches])
        rssi = np.concatenate([b.rssi_dbm for b in batches])
        assert np.array_equal(t, whole.t_s) and np.array_equal(rssi, whole.rssi_dbm)
    assert fractions[-1] == 1.0 and all(np.diff(fractions[:len(fractions) // 2]) > 0)


def test_both_spins_of_paper_3d_read_the_block():
    scene, params = load_scene(SCENES / "paper-3d.json")
    r = simulate(scene, params, seed=1).reads
    for code, spin in enumerate(scene.spins):
        m = r.antenna == code
        assert r.antenna_ids[code] == spin.antenna
        assert r.t_s[m].min() >= spin.t_start_s and r.t_s[m].max() <= spin.t_end_s
        assert np.unique(r.epc[m]).size == len(scene.tags)


def test_wang_room_hops_two_carriers():
    scene, params = load_scene(SCENES / "wang-room.json")
    assert params.channels_mhz == (840.125, 844.875)
    r = simulate(scene, params, seed=1).reads
    assert set(np.unique(r.channel_mhz)) == {840.125, 844.875}
    per_tag = np.bincount(r.epc, minlength=3)
    assert per_tag.min() > 1000                  # Wang: "more than 1000 values"
    # each tag's strongest reads point at it (true azimuth within a beamwidth)
    spin = scene.spins[0]
    for k, tag in enumerate(scene.tags):
        m = r.epc == k
        top = m & (r.rssi_dbm >= np.max(r.rssi_dbm[m]) - 1.0)
        az = np.degrees(spin.start_azimuth_rad + (r.t_s[top] - spin.t_start_s) * spin.rate_rad_s)
        d = tag.position_m - scene.antennas[0].position_m
        truth = math.degrees(math.atan2(d[1], d[0]))
        err = np.angle(np.exp(1j * np.radians(np.median(az) - truth)), deg=True)
        assert abs(err) < 22.5


@pytest.mark.parametrize("name", ["paper-2d", "paper-3d", "courier-room", "wang-room"])
def test_scene_files_load_and_simulate(name):
    scene, params = load_scene(SCENES / f"{name}.json")
    doc = json.loads((SCENES / f"{name}.json").read_text())
    assert doc["format"] == "antspin-capture" and doc["version"] == 1 and "reads" not in doc
    assert scene.targets and all(t.position_m is not None for t in scene.targets)
    for t in scene.tags:  # every tag in its plane
        if t.plane is not None:
            pl = scene.plane(t.plane)
            assert abs(np.dot(t.position_m - pl.point_m, pl.normal)) < 1e-9
    if name != "wang-room":
        planes = {t.plane for t in scene.targets}
        for p in planes:  # two references per plane (or for all, in 3-D)
            assert len([r for r in scene.references if r.plane == p]) >= 2
    cap = simulate(scene, params, seed=0)
    assert np.unique(cap.reads.epc).size == len(scene.tags)


def test_simulate_to_writes_a_capture_that_reads_back(tmp_path):
    scene, params = load_scene(SCENES / "paper-2d.json")
    params = params.replace(motion_report_hz=10.0)
    seen = []
    folder = simulate_to(tmp_path / "cap", scene, params, seed=5, progress=seen.append)
    back = read_capture(folder)
    assert back.warnings == []
    mem = simulate(scene, params, seed=5)
    assert len(back.reads) == len(mem.reads)
    assert np.allclose(back.reads.t_s, mem.reads.t_s, atol=1e-6)
    assert np.array_equal(back.reads.rssi_dbm, mem.reads.rssi_dbm)
    assert np.allclose(back.reads.phase_rad, mem.reads.phase_rad, atol=1e-6)
    assert np.allclose(back.reads.channel_mhz, mem.reads.channel_mhz)
    assert back.scene.source["simulated"] is True and back.scene.source["seed"] == 5
    assert "A" in back.motion and back.motion["A"][0].size == 1201
    assert seen[-1] == 1.0
    # the capture re-simulates to the same reads from its own capture.json
    again_scene, again_params = load_scene(folder)
    assert again_params == params
    again = simulate(again_scene, again_params, seed=5).reads
    assert np.array_equal(again.rssi_dbm, mem.reads.rssi_dbm)


def test_params_dict_round_trip_and_tolerance():
    p = SimParams(tx_power_dbm=27.0, channels_mhz=(915.25,),
                  reflectors=({"type": "plane", "point": [0, 1, 0], "normal": [0, -1, 0]},))
    assert SimParams.from_dict(p.to_dict()) == p
    json.dumps(p.to_dict())
    warnings = []
    q = SimParams.from_dict({"tx_power_dbm": 25, "no_such_knob": 1}, warnings)
    assert q.tx_power_dbm == 25.0 and isinstance(q.tx_power_dbm, float)
    assert warnings and "no_such_knob" in warnings[0]
    assert SimParams.from_dict(None) == SimParams()


def test_scene_simulation_block_is_kept_by_scene_from_json():
    doc = json.loads((SCENES / "wang-room.json").read_text())
    scene = scene_from_json(doc)
    assert scene.extra["simulation"]["hop_order"] == "sequential"
    assert scene.tags[0].extra["sim"]["axis"]


def test_bad_inputs_fail_clearly():
    scene, params = load_scene(SCENES / "paper-2d.json")
    with pytest.raises(ValueError, match="unknown shelf"):
        simulate(scene, params.replace(reflectors=({"type": "shelf", "shelf": "nope"},)))
    with pytest.raises(ValueError, match="hop_order"):
        simulate(scene, params.replace(hop_order="zigzag"))
    with pytest.raises(ValueError, match="batch_s"):
        next(stream(scene, params, batch_s=0))


def test_thousand_tags_one_spin_reads_most_tags():
    """The scene `make bench` times (``antspin bench throughput``); here only what it yields."""
    from app.bench.captures import one_spin_scene

    scene = one_spin_scene(1000)
    cap = simulate(scene, SimParams(), seed=1)
    assert np.unique(cap.reads.epc).size > 900
    spin = scene.spins[0]
    assert np.all((cap.reads.t_s >= spin.t_start_s) & (cap.reads.t_s <= spin.t_end_s))
    assert np.all(np.diff(cap.reads.t_s) >= 0)
