"""`antspin.ripple`: the phase a causal channel's RSSI ripple implies, on channels whose
phase is known."""

from __future__ import annotations

import numpy as np
import pytest

from antspin.phase_ranging import ROUND_TRIP_RAD_PER_HZ_M
from antspin.ripple import ripple_phase_rad

F_HZ = 902.75e6 + 0.5e6 * np.arange(50)


def _channel(echoes: list[tuple[float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """A line of sight and echoes (relative amplitude, excess delay s, phase): the two-way
    RSSI (dB, about its level) and the phase the echoes add as a reader reports it."""
    h = 1 + sum(a * np.exp(1j * (phi - 2 * np.pi * F_HZ * tau)) for a, tau, phi in echoes)
    return 20 * np.log10(np.abs(h * h)), -np.angle(h * h)


def _range_error_m(phase_rad: np.ndarray) -> float:
    """What a phase-slope range makes of ``phase_rad`` on top of the line of sight's."""
    return float(np.polyfit(F_HZ, np.unwrap(phase_rad), 1)[0] / ROUND_TRIP_RAD_PER_HZ_M)


@pytest.mark.parametrize("tau_s, left", [(10e-9, 0.75), (20e-9, 0.45), (30e-9, 0.15)])
def test_one_echo_leaves_a_fraction_of_its_range_error(tau_s, left):
    """An echo 14 dB down (|rho| 0.2), over every phase it may arrive with: its ripple
    predicts the phase it adds, and most of the range error it gives the phase slope goes
    (RMS over the phases, ``left`` of it at most: a 10 ns echo turns its ripple through a
    quarter period over the band, which the level takes half of); the tag's gain (a
    constant) changes nothing."""
    noise = np.full(F_HZ.size, 0.05)
    before, after = [], []
    for phi in np.linspace(0, 2 * np.pi, 24, endpoint=False):
        rssi, phase = _channel([(0.2, tau_s, phi)])
        extra = ripple_phase_rad(F_HZ, rssi - 45.0, noise)
        assert np.allclose(extra, ripple_phase_rad(F_HZ, rssi + 3.0, noise))
        before.append(_range_error_m(phase))
        after.append(_range_error_m(phase - extra))
    rms_before, rms_after = np.sqrt(np.mean(np.square(before))), np.sqrt(np.mean(np.square(after)))
    assert rms_before > 0.2
    assert rms_after < left * rms_before


@pytest.mark.parametrize("tau_s", [60e-9, 100e-9, 150e-9])
def test_a_late_echo_is_not_taken_for_early_ones(tau_s):
    """An echo delayed past the band's resolution ripples the RSSI fast and tilts the phase
    little: over every phase of it (14 dB down), taking its ripple's phase out moves the
    range by a few centimetres at most (a grid that stopped at 40 ns took a 60 ns echo for
    shorter ones and moved the range by up to 1.4 m)."""
    before, after = [], []
    for phi in np.linspace(0, 2 * np.pi, 24, endpoint=False):
        rssi, phase = _channel([(0.2, tau_s, phi)])
        before.append(_range_error_m(phase))
        after.append(_range_error_m(phase - ripple_phase_rad(F_HZ, rssi, np.full(F_HZ.size, 0.05))))
    rms_before, rms_after = np.sqrt(np.mean(np.square(before))), np.sqrt(np.mean(np.square(after)))
    assert rms_after < rms_before + 0.05


def test_several_echoes_in_noise_leave_less_range_error_on_average():
    """Diffuse paths (8, 14-20 dB down in all, delays of an exponential 20 ns profile) with
    0.3 dB of read noise on each carrier: over 200 channels the range error's RMS drops."""
    rng = np.random.default_rng(5)
    before, after = [], []
    for _ in range(200):
        k = rng.uniform(14, 20)
        power = rng.exponential(1.0, 8)
        amp = np.sqrt(power / power.sum() * 10 ** (-k / 10))
        echoes = list(zip(amp, rng.exponential(20e-9, 8), rng.uniform(0, 2 * np.pi, 8), strict=True))
        rssi, phase = _channel(echoes)
        rssi = rssi + rng.normal(0, 0.3, F_HZ.size)
        before.append(_range_error_m(phase))
        after.append(_range_error_m(phase - ripple_phase_rad(F_HZ, rssi, np.full(F_HZ.size, 0.3))))
    rms_before, rms_after = np.sqrt(np.mean(np.square(before))), np.sqrt(np.mean(np.square(after)))
    assert rms_after < 0.8 * rms_before


def test_noise_alone_and_too_few_carriers_add_no_phase():
    """Ripple no wider than the noise, or what changes carrier to carrier only (a detuned
    tag's spread, white across the band), is not taken for reflections; nor are 5 carriers."""
    rng = np.random.default_rng(2)
    quiet = ripple_phase_rad(F_HZ, rng.normal(0, 0.3, F_HZ.size), np.full(F_HZ.size, 0.3))
    white = ripple_phase_rad(F_HZ, rng.normal(0, 1.0, F_HZ.size), np.full(F_HZ.size, 0.1))
    assert abs(_range_error_m(quiet)) < 0.02 and abs(_range_error_m(white)) < 0.02
    assert not ripple_phase_rad(F_HZ[:5], np.array([0.0, 1, 2, 1, 0]), np.full(5, 0.1)).any()


def test_fused_phase_ranges_lose_most_of_the_diffuse_multipaths_error():
    """In two randomised worlds of the 3-D lab (diffuse paths 12-24 dB down, 10-40 ns delay
    spread), the targets' phase ranges miss their true distances by less with the ripple's
    phase taken out than without."""
    from antspin.methods import get_method
    from antspin.sim import load_scene, simulate
    from antspin.sim.family import draw_world
    from app.bench import SCENES

    scene, nominal = load_scene(SCENES / "paper-3d.json")

    def rms_range_error_m(**options) -> float:
        errors = []
        for seed in (0, 2):
            capture = simulate(scene, draw_world(nominal, seed, scene).params, seed=seed)
            truth = {t.epc: t.position_m for t in capture.scene.targets}
            for tag in get_method("fused", **options).locate(capture).tags:
                for sid, e in tag.spins.items():
                    if "phase_range_m" in e.details and tag.epc in truth:
                        antenna = capture.scene.antenna(capture.scene.spin(sid).antenna)
                        centre = antenna.phase_centre_m(e.bearing_rad)
                        errors.append(e.details["phase_range_m"] - np.linalg.norm(truth[tag.epc] - centre))
        return float(np.sqrt(np.mean(np.square(errors))))

    without, with_ripple = rms_range_error_m(ripple_phase=False), rms_range_error_m()
    assert with_ripple < 0.75 * without


def test_a_clicked_tag_says_how_far_its_ripple_moved_its_phase_range():
    """Each ranged spin keeps how far the ripple's phase moved its range
    (`phase_ripple_shift_m`, about the slope of what was taken out), and the tag panel says
    it where it is a centimetre or more; with ``ripple_phase`` off there is none."""
    from pathlib import Path

    import antspin
    from app.viewer.model import tag_report

    capture = antspin.read_capture(Path(__file__).resolve().parents[1] / "captures" / "paper-2d-sample")
    est = antspin.locate(capture)
    shifts = {t.epc: s.details["phase_ripple_shift_m"] for t in est.tags for s in t.spins.values()
              if "phase_ripple_shift_m" in s.details}
    assert len(shifts) >= len(est.tags) // 2  # (a tag whose ripple is within its noise has none)
    moved = next(t for t in est.tags if abs(shifts.get(t.epc, 0.0)) >= 0.01)
    assert f"moved it {100 * shifts[moved.epc]:+.0f} cm" in tag_report(moved, "fused")
    off = antspin.locate(capture, ripple_phase=False)
    assert not any("phase_ripple_shift_m" in s.details for t in off.tags for s in t.spins.values())
