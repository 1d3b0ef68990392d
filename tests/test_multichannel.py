"""Our estimator: phase slope across the hopping channels, referenced to known tags."""

import math

import numpy as np
import pytest
import synthetic as S

from antspin.methods import get_method
from antspin.methods.multichannel import SpinPhasors, phase_slope_ranges
from antspin.reads import Reads
from antspin.robust import correlation_inflation

C = 299_792_458.0
FCC = tuple(902.75 + 0.5 * k for k in range(50))


def _table(phase_rad, channel_mhz, who, n_tags):
    """`SpinPhasors` of reads with tag codes ``who`` (tags "T0", "T1", ...)."""
    n = phase_rad.size
    reads = Reads(np.arange(n, dtype=float), np.zeros(n, dtype=np.int32), who.astype(np.int32), np.zeros(n),
                  phase_rad, np.zeros(n), channel_mhz, ("A",), tuple(f"T{i}" for i in range(n_tags)))
    return SpinPhasors.of(reads, {f"T{i}": np.flatnonzero(who == i) for i in range(n_tags)})


def test_phase_slope_range_cancels_per_channel_offsets():
    rng = np.random.default_rng(5)
    f = np.array(FCC)
    reader = rng.uniform(0, 2 * np.pi, f.size)  # the reader's own offset on each channel

    def ranged(target, reference, carriers=f.size):
        """(d_T, tag offset), (d_R, tag offset): T's range against R, or None."""
        (d_t, o_t), (d_r, o_r) = target, reference
        ph = np.concatenate([(4 * np.pi * f[:carriers] * 1e6 * d_t / C + reader[:carriers] + o_t),
                             (4 * np.pi * f * 1e6 * d_r / C + reader + o_r)]) % (2 * np.pi)
        who = np.r_[np.zeros(carriers, int), np.ones(f.size, int)]
        got = phase_slope_ranges(_table(ph, np.r_[f[:carriers], f], who, 2), ["T0"], "T1", d_r)
        return got.get("T0")

    d, se = ranged((1.37, 2.0), (0.91, 5.1))
    assert d == pytest.approx(1.37, abs=1e-9) and se < 1e-6
    # a farther tag than the reference, and a nearer one, both unwrap
    assert ranged((3.2, 0.3), (0.91, 5.1))[0] == pytest.approx(3.2)
    assert ranged((0.5, 0.3), (2.9, 1.0))[0] == pytest.approx(0.5)
    # too few common carriers
    assert ranged((1.0, 0.0), (0.9, 0.0), carriers=4) is None


def _channel_phasors(phase_rad, channel_mhz):
    """The doubled phasors of one tag, as they were computed before every tag of a spin was
    taken at once (the oracle of `SpinPhasors`)."""
    ok = ~np.isnan(phase_rad) & ~np.isnan(channel_mhz)
    carriers, which = np.unique(channel_mhz[ok], return_inverse=True)
    sums = np.zeros(carriers.size, dtype=complex)
    np.add.at(sums, which, np.exp(2j * phase_rad[ok]))
    counts = np.bincount(which, minlength=carriers.size)
    return {float(f): complex(z / n) for f, z, n in zip(carriers, sums, counts, strict=True)}


def _phase_slope_range(target, reference, reference_distance_m, min_channels=5, max_offset_m=10.0):
    """One target's range against one reference, as it was computed before every tag of a
    spin was ranged at once (the oracle of `phase_slope_ranges`)."""
    common = sorted(set(target) & set(reference))
    if len(common) < min_channels:
        return None
    f_hz = np.array(common) * 1e6
    x = f_hz - f_hz.mean()
    w = np.array([target[f] * np.conj(reference[f]) for f in common])
    w = w / np.maximum(np.abs(w), 1e-12)
    k = 8 * math.pi / C
    step = 0.1
    grid = np.arange(max(-max_offset_m, 0.05 - reference_distance_m), max_offset_m + 1e-9, step)
    turns = np.vstack([w * np.exp(-1j * k * grid[0] * x),
                       np.broadcast_to(np.exp(-1j * k * step * x), (grid.size - 1, x.size))])
    delta = float(grid[int(np.argmax(np.abs(np.cumprod(turns, axis=0).sum(axis=1))))])
    resid = np.angle(w * np.exp(-1j * k * delta * x))
    resid = np.angle(np.exp(1j * (resid - np.angle(np.mean(np.exp(1j * resid))))))
    slope = float(np.dot(x, resid) / np.dot(x, x))
    line = resid - slope * x
    slope_se = math.sqrt(float(np.dot(line, line)) / max(len(common) - 2, 1) / float(np.dot(x, x))
                         * correlation_inflation(line))
    return reference_distance_m + delta + slope / k, slope_se / k


def test_every_tags_range_at_once_is_each_ones_range():
    """`phase_slope_ranges` of many tags (noisy phases, pi jumps, each read on its own subset of
    carriers) against one reference equals the ranges one pair at a time gave before."""
    rng = np.random.default_rng(11)
    f = np.array(FCC)
    reader = rng.uniform(0, 2 * np.pi, f.size)
    distances = [0.91, *rng.uniform(0.3, 4.0, 12)]  # the reference first
    ph, ch, who = [], [], []
    for i, d in enumerate(distances):
        carriers = f[rng.random(f.size) < (1.0 if i == 0 else 0.3 + 0.05 * i)]
        for c in np.repeat(carriers, 3):
            k = list(FCC).index(c)
            jump = np.pi if rng.random() < 0.07 else 0.0
            ph.append((4 * np.pi * c * 1e6 * d / C + reader[k] + i + jump + rng.normal(0, 0.1)) % (2 * np.pi))
            ch.append(c)
            who.append(i)
    ph, ch, who = np.array(ph), np.array(ch), np.array(who)
    table = _table(ph, ch, who, len(distances))
    got = phase_slope_ranges(table, list(table.row), "T0", 0.91)
    ref = _channel_phasors(ph[who == 0], ch[who == 0])
    for i in range(len(distances)):
        epc = f"T{i}"
        one = _phase_slope_range(_channel_phasors(ph[who == i], ch[who == i]), ref, 0.91)
        assert (epc in got) == (one is not None), epc
        if one is not None:
            assert got[epc] == pytest.approx(one, rel=1e-9, abs=1e-12), epc
    assert len(got) >= 8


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


def test_uncertainty_is_reported_in_degrees_and_metres_and_is_of_the_errors_size():
    """On the simulated bookshelf (nominal world, seed 1): every spin of every target gets a
    finite, positive bearing and distance standard deviation; the errors divided by them
    are of order 1 (RMS 0.46 for bearings and 1.11 for distances at this seed; a zero sd
    or one 10x too wide or too narrow fails), and the 95 % ellipses hold at least 85 % of
    the position errors (95 % at this seed; 99.0 % over seeds 0-9 in reports/accuracy.md,
    "Are the covariances honest?")."""
    from scipy.stats import chi2

    from antspin.rotation import wrap_pi
    from antspin.sim import load_scene, simulate

    scene, params = load_scene("assets/scenes/paper-2d.json")
    est = get_method("multichannel").locate(simulate(scene, params, seed=1))
    assert len(est.tags) == len(scene.targets) and all(t.located for t in est.tags)
    bearing_z, distance_z, d2 = [], [], []
    for t in est.tags:
        for sid, s in t.spins.items():
            sd_deg, sd_m = s.details["bearing_sd_deg"], s.details["distance_sd_m"]
            assert 0 < sd_deg < 30 and 0 < sd_m < 1, (t.epc, sd_deg, sd_m)
            antenna = scene.antenna(scene.spin(sid).antenna)
            d = t.truth_m - antenna.position_m
            true = math.atan2(d[1], d[0])
            bearing_z.append(math.degrees(wrap_pi(s.bearing_rad - true)) / sd_deg)
            truth_m = float(np.linalg.norm(t.truth_m - antenna.phase_centre_m(true)))
            distance_z.append((s.distance_m - truth_m) / sd_m)
        cov = t.covariance_m2
        assert cov.shape == (3, 3) and np.allclose(cov, cov.T)
        assert np.linalg.eigvalsh(cov)[-1] > 0 and np.all(np.linalg.eigvalsh(cov) > -1e-12)
        e = t.position_m - t.truth_m
        d2.append(float(e @ np.linalg.pinv(cov, rcond=1e-6) @ e))
    rms = [float(np.sqrt(np.mean(np.square(z)))) for z in (bearing_z, distance_z)]
    assert 0.2 < rms[0] < 2.0 and 0.5 < rms[1] < 2.5, rms
    inside = float(np.mean(np.array(d2) <= chi2.ppf(0.95, 2)))  # tags on their plane: 2 dof
    assert inside >= 0.85, inside
    doc = est.to_json()["tags"][0]
    assert np.allclose(doc["covariance_m2"], est.tags[0].covariance_m2, rtol=0, atol=1e-6)
