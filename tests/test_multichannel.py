"""Our estimator: phase slope across the hopping channels, referenced to known tags."""

import math

import numpy as np
import pytest
import synthetic as S

from antspin.methods import get_method
from antspin.methods.multichannel import channel_phasors, phase_slope_range

C = 299_792_458.0
FCC = tuple(902.75 + 0.5 * k for k in range(50))


def test_phase_slope_range_cancels_per_channel_offsets():
    rng = np.random.default_rng(5)
    f = np.array(FCC)
    reader = rng.uniform(0, 2 * np.pi, f.size)  # the reader's own offset on each channel

    def phasors(d, tag_offset):
        ph = (4 * np.pi * f * 1e6 * d / C + reader + tag_offset) % (2 * np.pi)
        return channel_phasors(ph, f)

    d, se = phase_slope_range(phasors(1.37, 2.0), phasors(0.91, 5.1), 0.91)
    assert d == pytest.approx(1.37, abs=1e-9) and se < 1e-6
    # a farther tag than the reference, and a nearer one, both unwrap
    assert phase_slope_range(phasors(3.2, 0.3), phasors(0.91, 5.1), 0.91)[0] == pytest.approx(3.2)
    assert phase_slope_range(phasors(0.5, 0.3), phasors(2.9, 1.0), 2.9)[0] == pytest.approx(0.5)
    # too few common carriers
    few = {k: v for k, v in list(phasors(1.0, 0.0).items())[:4]}
    assert phase_slope_range(few, phasors(0.9, 0.0), 0.9) is None


@pytest.mark.parametrize("scene", [S.scene_2d(side_tags=True), S.scene_3d()], ids=["2d", "3d"])
def test_noise_free_under_1cm_by_phase(scene):
    est = get_method("multichannel").locate(S.capture(scene, channels_mhz=FCC))
    assert len(est.tags) == len(scene.targets)
    for t in est.tags:
        assert t.error_m < 0.01, (t.epc, t.error_m, t.flags)
        assert all(s.details["ranging"] == "phase" for s in t.spins.values())
        cov = t.covariance_m2
        assert cov is not None and np.all(np.linalg.eigvalsh((cov + cov.T) / 2) > -1e-12)


def test_few_channels_falls_back_to_path_loss_and_says_so():
    est = get_method("multichannel").locate(S.capture(S.scene_2d()))  # 3 carriers only
    for t in est.tags:
        assert "phase_unavailable" in t.flags and t.error_m < 0.01
        assert t.spins["A1"].details["ranging"] == "path-loss"


def test_time_correction_uses_every_reference_of_the_spin():
    scene = S.scene_2d()
    late_s = 2.0
    est = get_method("multichannel").locate(S.capture(scene, channels_mhz=FCC, true_start_offset_s=late_s))
    for t in est.tags:
        assert t.spins["A1"].details["time_correction_s"] == pytest.approx(-late_s, abs=0.05)
        assert t.error_m < 0.01


def test_uncertainty_is_reported_in_degrees_and_metres():
    est = get_method("multichannel").locate(S.capture(S.scene_2d(), channels_mhz=FCC))
    s = est.tags[0].spins["A1"]
    assert s.details["bearing_sd_deg"] >= 0 and s.details["distance_sd_m"] >= 0
    doc = est.to_json()["tags"][0]
    assert len(doc["covariance_m2"]) == 3 and math.isfinite(doc["covariance_m2"][0][0])
