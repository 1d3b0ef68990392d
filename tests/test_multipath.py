"""`antspin.multipath`: the range shift of the scene's image paths, the shared Gamma fitted on
the references, and `fused`'s references' carrier offsets corrected with it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from antspin import multipath as mp
from antspin.methods import get_method
from antspin.phase_ranging import SPEED_OF_LIGHT_M_S
from antspin.scene import Antenna, Room, Scene, Shelf
from antspin.sim import load_scene, simulate

SCENES = Path(__file__).resolve().parents[1] / "assets" / "scenes"

F_HZ = np.arange(902.75e6, 927.3e6, 0.5e6)


def _antenna(tilt_deg: float = 0.0) -> Antenna:
    return Antenna("A", np.array([0.0, 0.0, 1.3]), tilt_rad=math.radians(tilt_deg))


def test_one_weak_image_shifts_the_range_by_its_excess_times_re_u():
    """Small Gamma, narrow band: the slope of -2 arg(1 + u) reads Delta Re(u / (1 + u)) too
    long (the group delay of a two-ray channel)."""
    excess, rel, gamma = np.array([[0.9]]), np.array([[0.5]]), -0.2
    f = np.linspace(914.9e6, 915.1e6, 9)
    u = gamma * 0.5 * np.exp(-2j * math.pi * 915e6 * 0.9 / SPEED_OF_LIGHT_M_S)
    got = mp.apparent_shift_m(excess, rel, gamma, f)[0]
    assert got == pytest.approx(0.9 * (u / (1 + u)).real, rel=1e-3)
    assert mp.apparent_shift_m(excess, rel, 0.0, F_HZ)[0] == 0.0


def test_image_paths_match_the_simulators_floor():
    """The floor's image path, as the simulator's channel (an independent implementation of
    the image method, with the tag's dipole pattern and its own elevation pattern) has it: the
    same range shift to a centimetre for the median tag, a quarter of the largest shift at worst."""
    from antspin.phase_ranging import ROUND_TRIP_RAD_PER_HZ_M
    from antspin.sim.channel import one_way_channel
    from antspin.sim.simulate import _Engine

    scene, params = load_scene(SCENES / "courier-room.json")
    eng = _Engine(scene, params, 0)
    floor = [r for r in eng.reflectors if r.id == "floor"]
    f, x = eng.hop.channels_hz, eng.spins[0]
    mine = [r for r in mp.scene_reflectors(scene) if r.id == "floor"]
    shifts = []
    for k in range(0, len(eng.tags.code), 3):
        pos = eng.tags.pos_m[k]
        az = math.atan2(pos[1] - x.antenna.position_m[1], pos[0] - x.antenna.position_m[0])
        c = x.antenna.phase_centre_m(az)
        args = (c[None], np.array([az]), x.antenna.tilt_rad, x.pattern, pos[None], eng.tags.axis[k][None],
                0.0, params.tag_pattern, f)
        extra = np.unwrap(-np.angle((one_way_channel(*args, floor) / one_way_channel(*args, [])) ** 2))
        xf = f - f.mean()
        truth = (extra - extra.mean()) @ xf / (xf @ xf) / ROUND_TRIP_RAD_PER_HZ_M
        excess, rel = mp.image_paths(x.antenna, c, pos, 6.7, mine, scene)
        shifts.append((truth, mp.apparent_shift_m(excess, rel, floor[0].gamma.real, f)[0]))
    s = np.array(shifts)
    worst = np.max(np.abs(s[:, 0]))
    assert worst > 0.08  # the floor matters here
    assert np.median(np.abs(s[:, 0] - s[:, 1])) < 0.01
    assert np.max(np.abs(s[:, 0] - s[:, 1])) < worst / 4


def test_a_wall_behind_a_shelf_reflects_nothing_the_floor_does():
    room = Room(np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 3.0]))
    shelf = Shelf("S", np.array([0.0, 1.8, 0.9]), np.array([2.4, 0.4, 1.8]))
    scene = Scene([_antenna()], [], [], shelves=[shelf], room=room)
    refl = mp.scene_reflectors(scene)
    ids = [r.id for r in refl]
    assert ids[:2] == ["floor", "ceiling"] and "S.front" in ids
    excess, rel = mp.image_paths(scene.antennas[0], scene.antennas[0].position_m, np.array([0.3, 1.6, 0.5]),
                                 6.7, refl, scene)
    by = dict(zip(ids, rel[0], strict=True))
    assert by["wall-y+"] == 0.0  # its specular point is behind the shelf
    assert by["S.front"] == 0.0  # the tag is on that face: no image apart from it
    assert by["floor"] > 0.1 and by["ceiling"] > 0.0
    assert np.all(excess[0][rel[0] > 0] > 0)
    # a tag inside an open rack: the rack hides neither its floor nor its walls
    _, rel = mp.image_paths(scene.antennas[0], scene.antennas[0].position_m, np.array([0.3, 1.8, 0.5]),
                            6.7, refl, scene)
    by = dict(zip(ids, rel[0], strict=True))
    assert by["floor"] > 0.1 and by["wall-y+"] > 0.0
    assert by["S.front"] == 0.0  # an open rack's face is no surface to the tags inside it
    # antennas beside the rack, in front of none of its faces: no face is taken for a mirror
    beside = Scene([Antenna("B", np.array([0.0, 1.8, 1.3]))], [], [], shelves=[shelf], room=room)
    assert "S.front" not in [r.id for r in mp.scene_reflectors(beside)]
    # an antenna off the shelf's middle, but still in front of its long face: that face
    for x in (0.0, 1.0, 1.1):
        aisle = Scene([Antenna("C", np.array([x, 1.0, 1.3]))], [], [], shelves=[shelf], room=room)
        front = next(r for r in mp.scene_reflectors(aisle) if r.id == "S.front")
        assert np.allclose(front.normal, [0.0, -1.0, 0.0]) and front.point_m[1] == pytest.approx(1.6), x


def test_fit_gamma_recovers_the_shared_coefficient_and_declines_noise():
    rng = np.random.default_rng(3)
    n = 8
    shifts = np.outer(rng.normal(0, 0.2, n), mp.GAMMA_GRID)  # linear in Gamma
    model = shifts - (shifts.sum(axis=0) - shifts) / (n - 1)  # own shift minus the others' mean
    truth = int(np.argmin(np.abs(mp.GAMMA_GRID + 0.4)))
    res = model[:, truth] + rng.normal(0, 0.005, n)
    fit = mp.fit_gamma(res, model)
    assert fit is not None and fit.gamma == pytest.approx(-0.4, abs=0.05)
    assert fit.rms_after_m < fit.rms_before_m / 3
    assert mp.fit_gamma(res[:2], model[:2]) is None  # two references: one difference
    bad = res.copy()
    bad[2] = np.nan  # a reference without a range is left out, not taken for Gamma = -0.9
    assert mp.fit_gamma(bad, model).gamma == pytest.approx(-0.4, abs=0.05)


def test_fit_gamma_keeps_its_false_alarms_to_the_tests_level():
    """Gamma = 0 and residuals that are differences between references (they sum to zero):
    the F test on n - 2 degrees of freedom finds a Gamma in about 5 % of draws, not more."""
    rng = np.random.default_rng(11)
    hits = 0
    for n in (3, 4, 6):
        for _ in range(300):
            shifts = np.outer(rng.normal(0, 0.2, n), mp.GAMMA_GRID)
            model = shifts - (shifts.sum(axis=0) - shifts) / (n - 1)
            e = rng.normal(0, 0.05, n)
            hits += mp.fit_gamma(e - (e.sum() - e) / (n - 1), model) is not None
    assert hits / 900 < 0.075


def _fused_errors(cap, **options):
    """`fused`'s position errors (m) of the located targets of a simulated capture, and the
    method (its `_state` kept for the test to look into)."""
    truth = {t.epc: t.position_m for t in cap.scene.targets}
    m = get_method("fused", **options)
    est = m.locate(cap)
    return np.array([np.linalg.norm(t.position_m - truth[t.epc]) for t in est.tags if t.located]), m


def test_fused_corrects_the_references_for_the_courier_rooms_floor_and_ceiling():
    """Eight references at 0.15 and 1.45 m by the floor and under a ceiling: their own image
    paths had bent the carrier offsets every target is ranged against. Corrected, the
    references range among themselves to a few cm and the targets are placed better."""
    scene, params = load_scene(SCENES / "courier-room.json")
    cap = simulate(scene, params, seed=0)
    errors = {}
    for on in (False, True):
        err, m = _fused_errors(cap, multipath=on)
        errors[on] = err.mean()
        fit = m._state.calibration["A1"].multipath
        if on:
            assert fit is not None and -0.8 <= fit.gamma <= -0.2 and fit.references == 8
            assert fit.rms_after_m < fit.rms_before_m / 2
        else:
            assert fit is None
    assert errors[True] < 0.85 * errors[False]


def test_a_clicked_tag_says_its_references_were_freed_of_image_paths():
    """The paper-2d sample's four references fit a Gamma when their phases keep their ripple's
    (with it taken out, `antspin.ripple`, the image paths' share of their ranges is too small
    for the F test): the tag panel (`tag_report`, the studio's and Rerun's) shows it beside
    the phase range."""
    import antspin
    from app.viewer.model import tag_report

    sample = Path(__file__).resolve().parents[1] / "captures" / "paper-2d-sample"
    est = antspin.locate(antspin.read_capture(sample), ripple_phase=False)
    tag = next(t for t in est.tags if t.located)
    gamma = tag.spins["A1"].details["multipath_gamma"]
    text = tag_report(tag, "fused")
    assert "phase range" in text and f"image paths taken out (Γ {gamma:+.2f})" in text


def _synthetic_lobe_centre(antenna, tag, q, reflectors, scene, gamma, half_rad):
    """The lobe fitter's centre for reads that follow the pattern plus the image paths' extra
    two-way gain, every degree of the window on every carrier (an oracle for `lobe_bias_rad`)."""
    from antspin.lobe import LobeShape, fit_lobes, pattern_db

    phi = math.atan2(tag[1] - antenna.position_m[1], tag[0] - antenna.position_m[0])
    psi = phi + np.radians(np.arange(-60.0, 60.1, 1.0))
    extra = np.zeros((psi.size, F_HZ.size))
    for i, p in enumerate(psi):  # one boresight at a time: the image paths' gains as the antenna turns
        bore = np.array([math.cos(p), math.sin(p), 0.0])
        excess, spread, to_tag, to_image = mp._images(antenna.position_m, tag[None], reflectors, scene)
        g0 = max(float(to_tag[0] @ bore), 0.0) ** (q / 4)
        g1 = np.clip(to_image[0] @ bore, 0.0, 1.0) ** (q / 4)
        turn = np.exp(-2j * math.pi * np.outer(excess[0], F_HZ) / SPEED_OF_LIGHT_M_S)
        u = gamma * (g1 * spread[0] / g0) @ turn
        extra[i] = 40 * np.log10(np.abs(1 + u))
    rssi = -50.0 + pattern_db(psi - phi, q)[:, None] + extra
    fit = fit_lobes([(np.repeat(psi, F_HZ.size), rssi.ravel(), np.tile(F_HZ / 1e6, psi.size), phi)],
                    [LobeShape(q)], half_windows_rad=[half_rad])[0]
    return fit.phi_rad - phi


def test_a_side_wall_moves_the_lobe_as_the_fitter_sees_it_and_the_floor_does_not():
    """`lobe_bias_rad` against the lobe fitter itself on reads built from the same image paths:
    a wall beside the tag lifts one side of its lobe and moves the centre by about what the
    fit finds; the floor's image lies below the tag, in its azimuth, and moves nothing."""
    antenna, q, half = _antenna(), 6.7, math.radians(45.0)
    room = Room(np.array([-3.0, -3.0, 0.0]), np.array([1.2, 3.0, 3.0]))
    scene = Scene([antenna], [], [], room=room)
    tag = np.array([0.6, 1.6, 0.9])
    every = mp.scene_reflectors(scene)
    floor = [r for r in every if r.id == "floor"]
    wall = [r for r in every if r.id == "wall-x+"]
    assert mp.lobe_bias_rad(antenna, antenna.position_m, tag, q, floor, scene, -0.3, F_HZ, half) == \
        pytest.approx(0.0, abs=1e-9)
    for gamma in (-0.3, 0.3):
        got = mp.lobe_bias_rad(antenna, antenna.position_m, tag, q, wall, scene, gamma, F_HZ, half)
        fitted = _synthetic_lobe_centre(antenna, tag, q, wall, scene, gamma, half)
        assert abs(fitted) > math.radians(0.5)  # the wall does move it
        assert got == pytest.approx(fitted, rel=0.1), (math.degrees(got), math.degrees(fitted))
    # where the position is known to a decimetre the image's phase is not: the RMS shift over it
    phases = np.exp(1j * np.linspace(0, 2 * math.pi, 36, endpoint=False))
    each = [mp.lobe_bias_rad(antenna, antenna.position_m, tag, q, wall, scene, 0.1 * z, F_HZ, half)
            for z in phases]
    rms = mp.lobe_bend_rms_rad(antenna, antenna.position_m, tag, q, wall, scene, 0.1, F_HZ, half)
    assert rms == pytest.approx(math.sqrt(np.mean(np.square(each))), rel=0.05)
    assert mp.lobe_bend_rms_rad(antenna, antenna.position_m, tag, q, floor, scene, 0.3, F_HZ, half) == 0.0


def test_fused_counts_the_side_shelves_bend_in_the_bearings_sd():
    """The courier room: the shelves beside a low tag lift one side of its lobe (its bearing
    is ~6 degrees off while the references, in the corners, see nothing of it). With the bend
    the scene's reflectors may cause in its sd, those bearings' errors lie within two sds;
    without, most do not."""
    from antspin.rotation import wrap_pi

    scene, params = load_scene(SCENES / "courier-room.json")
    capture = simulate(scene, params, seed=0)

    def bent_z(gamma):
        est = get_method("fused", reflector_gamma=gamma).locate(capture)
        z, bends = [], []
        for t in est.tags:
            truth = capture.scene.tag(t.epc)
            if truth.role != "target":
                continue
            for e in t.spins.values():
                d = truth.position_m - capture.scene.antennas[0].position_m
                err = math.degrees(float(wrap_pi(e.bearing_rad - math.atan2(d[1], d[0]))))
                bends.append(e.details.get("lobe_bend_deg", 0.0))
                z.append(abs(err) / e.details["bearing_sd_deg"])
        return np.array(z), np.array(bends), est

    z, bends, est = bent_z(0.3)
    bent = np.abs(bends) > 3.0
    assert bent.sum() >= 8
    assert np.mean(z[bent] < 2.0) >= 0.9
    # most of the room's tags are bent: one warning on the capture, not a flag on each
    assert "lobes_reflected" in est.warnings and not any("lobe_reflected" in t.flags for t in est.tags)
    z0, bends0, _ = bent_z(0.0)
    assert np.all(bends0 == 0.0) and np.mean(z0[bent] < 2.0) < 0.5


def test_shift_at_a_position_is_the_image_paths_slope_and_the_prior_is_the_floors():
    """`shift_at_m` is `apparent_shift_m` of `image_paths` at one position; with nothing
    measured only the floor gets a Gamma (concrete's, ITU-R P.2040), the walls none."""
    scene, _ = load_scene(SCENES / "courier-room.json")
    refl = mp.scene_reflectors(scene)
    gamma = mp.prior_gamma(refl)
    assert [g for r, g in zip(refl, gamma, strict=True) if r.id == "floor"] == [mp.FLOOR_GAMMA_PRIOR]
    assert np.count_nonzero(gamma) == 1
    ant = scene.antennas[0]
    tag = np.array([1.2, 0.4, 0.5])
    c = ant.phase_centre_m(math.atan2(tag[1], tag[0]))
    excess, rel = mp.image_paths(ant, c, tag, 6.7, refl, scene)
    want = mp.apparent_shift_m(excess, rel, gamma, F_HZ)[0]
    assert mp.shift_at_m(ant, c, tag, 6.7, refl, scene, gamma, F_HZ)[0] == pytest.approx(want, abs=1e-12)
    assert abs(want) > 1e-3  # the floor reaches this tag
    assert mp.shift_at_m(ant, c, tag, 6.7, refl, scene, 0 * gamma, F_HZ)[0] == 0.0
    # rows at once, as a solve's finite differences ask: each row as alone
    rows = tag + np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [0.2, -0.1, -0.2]])
    one_by_one = [mp.shift_at_m(ant, c, r, 6.7, refl, scene, gamma, F_HZ)[0] for r in rows]
    together = mp.shift_at_m(ant, c, rows, 6.7, refl, scene, gamma, F_HZ)
    assert np.allclose(together, one_by_one, rtol=0, atol=1e-12)


def test_fused_takes_a_targets_own_floor_path_out_where_two_antennas_range_it():
    """Paper-3d's block sits 0.4-1.1 m below two antennas, over a floor reflecting 0.4 (the
    nominal world) and no phase noise: a target's own floor path had read its ranges up to
    15 cm short and lifted it (the four references cannot fit Gamma, so the floor's prior
    is used). Taken out at every position the solve tries, both antennas' ranges agree again."""
    import dataclasses

    scene, params = load_scene(SCENES / "paper-3d.json")
    cap = simulate(scene, dataclasses.replace(params, phase_read_sigma_rad=0.0), seed=5)
    err = {}
    for on in (False, True):
        err[on], m = _fused_errors(cap, target_images=on)
        cal = m._state.calibration["A1"]
        assert cal.multipath is None  # not significant on four references
        assert (cal.image_gamma is not None) == on
    assert err[False].size == err[True].size == 20
    lifted = err[False] > 0.09  # the targets the floor had lifted by a decimetre or more
    assert lifted.sum() >= 4
    assert np.all(err[True][lifted] < 0.55 * err[False][lifted])
    assert err[True].mean() < 0.7 * err[False].mean()
    # the rest within a few cm of where they were (a near tie of two heights is placed
    # between them, `FusedMethod._with_rival`, a few cm from either)
    assert np.all(err[True][~lifted] < err[False][~lifted] + 0.03)


def test_one_range_is_not_corrected_for_the_targets_own_image_paths():
    """With one antenna a corrected range fits several heights (the shift turns every few
    centimetres), so the paper-2d sample's targets keep their own image paths (counted in
    the systematic error); with two, the tag panel says how far they read each range."""
    import dataclasses

    import antspin
    from app.viewer.model import tag_report

    sample = Path(__file__).resolve().parents[1] / "captures" / "paper-2d-sample"
    est = antspin.locate(antspin.read_capture(sample))
    assert not any("phase_image_shift_m" in s.details for t in est.tags for s in t.spins.values())
    scene, params = load_scene(SCENES / "paper-3d.json")
    est = antspin.locate(simulate(scene, dataclasses.replace(params, phase_read_sigma_rad=0.0), seed=5))
    shifts = [(t, s.details["phase_image_shift_m"]) for t in est.tags if t.role == "target"
              for s in t.spins.values() if "phase_image_shift_m" in s.details]
    assert len(shifts) == 40
    tag, shift = max(shifts, key=lambda x: abs(x[1]))
    assert abs(shift) > 0.05
    text = tag_report(tag, "fused")
    assert f"its own image paths read it {100 * shift:+.0f} cm, taken out" in text
    assert "references' floor path taken out (Γ -0.39 assumed" in text  # four references fit no Γ
