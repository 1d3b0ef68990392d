"""The speed-ups change nothing: every method's estimates of the sample captures equal those
recorded before them (tests/data/estimates-before-speedups.json, written by the code of
8b3ac0c with full-precision floats; `fused`'s re-recorded when its systematic error took
Chung et al.'s prior, `antspin.robust.excess_sd_mode`, and when its solve began at the best
height of a scan, `FusedMethod._height_valleys`; its flags when the covariance took the moment
estimate, `antspin.robust.excess_sd_predictive`; its wang-room estimates when it took Wang §IV's
case, `FusedMethod.locate_3d`; its paper-2d-sample estimates when its references lost the
phase of the scene's image paths, `FusedMethod._multipath`; its wang-room flags when the walls'
bend of a lobe entered the bearing's sd, `FusedMethod._bent_bearings`; its paper-2d and
paper-3d samples' when a tag's carrier phases lost the phase its RSSI ripple implies,
`antspin.ripple`; its paper-3d and paper-2d-world samples' when a target's own image paths
left its ranges and the floor's prior Gamma its references', `antspin.multipath.shift_at_m`:
changes of method, not of speed).
Closed-form steps must agree to 1e-9; the iterative solves (scipy's least_squares stops at
a relative tolerance of 1e-8) to 1e-6."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import antspin

ROOT = Path(__file__).resolve().parents[1]
BEFORE = json.loads((ROOT / "tests" / "data" / "estimates-before-speedups.json").read_text())
#: per method: tolerance on positions (m), bearings (rad), distances (m), peak times (s)
TOLERANCE = {"paper": 1e-9, "wang": 1e-9, "multichannel": 1e-6, "fused": 1e-6}
SAMPLES = sorted({key.split("/")[1] for key in BEFORE})


def _close(a, b, tol: float) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.all((np.isnan(a) & np.isnan(b)) | (np.abs(a - b) <= tol * np.maximum(1.0, np.abs(b)))))


@pytest.mark.parametrize("sample", SAMPLES)
def test_every_method_gives_the_estimates_recorded_before_the_speedups(sample):
    capture = antspin.read_capture(ROOT / "captures" / sample)
    for method, tol in TOLERANCE.items():
        before = BEFORE[f"{method}/{sample}"]
        now = {t.epc: t for t in antspin.locate(capture, method=method).tags}
        assert sorted(now) == sorted(before), method
        for epc, old in before.items():
            tag = now[epc]
            where = f"{method} {sample} {epc}"
            assert sorted(tag.flags) == old["flags"], where
            assert _close(tag.position_m, old["position_m"], tol), where
            assert sorted(tag.spins) == sorted(old["spins"]), where
            for sid, (bearing, distance, peak_t) in old["spins"].items():
                e = tag.spins[sid]
                assert _close(e.bearing_rad, bearing, tol), f"{where} {sid} bearing"
                assert _close(e.distance_m, distance, tol), f"{where} {sid} distance"
                assert _close(e.peak_t_s, peak_t, tol), f"{where} {sid} peak time"


def _unwrap_one_tag(t, spin, rssi, gap_s):
    """`unwrap_full_turn` as it was written before it was batched, one tag at a time: the oracle."""
    from antspin.peaks import running_median5
    from antspin.rotation import wrap_pi

    turn = spin.duration_s
    gaps = np.append(np.diff(t), (t[0] + turn) - t[-1])
    y = rssi if t.size < 5 else running_median5(np.pad(rssi, 2, mode="edge"))
    phase = 2 * np.pi * (t[y == y.max()] - spin.t_start_s) / turn
    centre = spin.t_start_s + turn * (np.angle(np.mean(np.exp(1j * phase))) % (2 * np.pi)) / (2 * np.pi)
    far = np.abs(wrap_pi(2 * np.pi * (t + gaps / 2 - centre) / turn)) > np.pi / 2
    if not np.any(far & (gaps >= gap_s)):
        cut = centre + turn / 2 if centre + turn / 2 < spin.t_end_s else centre - turn / 2
        return np.where(t < cut, t + turn, t), (turn if np.any(t < cut) else 0.0)
    k = int(np.argmax(np.where(far, gaps, -np.inf)))
    if k == gaps.size - 1:
        return t, 0.0
    shifted = t.copy()
    shifted[: k + 1] += turn
    return shifted, turn


def test_the_batched_unwrap_cuts_every_tag_where_one_at_a_time_did():
    from antspin.peaks import unwrap_full_turns
    from antspin.scene import Spin

    rng = np.random.default_rng(11)
    spin = Spin("S", "A", 1.0, 121.0, 0.0, 2 * np.pi)
    cases = []
    for _ in range(2000):
        n = int(rng.integers(2, 60))
        centre, width = rng.uniform(1, 121), rng.uniform(2, 120)  # lobes across the start, read all round
        t = np.sort((centre + rng.uniform(-width / 2, width / 2, n) - 1) % 120 + 1)
        rssi = np.round(-60 + 10 * np.cos((t - centre) / 120 * 2 * np.pi) + rng.normal(0, 1, n),
                        int(rng.integers(0, 2)))  # whole dB: ties at the top
        cases.append((t, rssi, float(rng.choice([0.5, 2.0, 5.0, np.inf]))))
    got = unwrap_full_turns([(t, r) for t, r, _ in cases], spin, [g for *_, g in cases])
    for (t, r, g), (t_u, turn) in zip(cases, got, strict=True):
        want_t, want_turn = _unwrap_one_tag(t, spin, r, g)
        assert turn == want_turn and np.array_equal(t_u, want_t)


def test_lobe_batches_fitted_side_by_side_give_the_fits_of_one_at_a_time(monkeypatch):
    """`fit_lobes` fits its padded batches on threads: 24 lobes in batches small enough to
    make several, each fit bit for bit what one thread gives."""
    import dataclasses
    import math

    from antspin import lobe
    from antspin.lobe import LobeShape, fit_lobes

    rng = np.random.default_rng(3)
    shape = LobeShape.from_one_way_hpbw(math.radians(70.0), "scene")
    problems = []
    for k in range(24):
        phi = rng.uniform(-1.0, 1.0)
        psi = np.sort(phi + np.radians(rng.uniform(-60.0, 60.0, 300 + 10 * k)))
        ch = 902.75 + 0.5 * rng.integers(0, 50, psi.size)
        rssi = -50.0 + lobe.pattern_db(psi - phi, shape.q) + rng.normal(0.0, 0.5, psi.size)
        problems.append((psi, rssi, ch, phi + 0.05))
    monkeypatch.setattr(lobe, "_BATCH_ELEMENTS", 200_000)  # a few lobes a batch
    threaded = fit_lobes(problems, [shape] * len(problems))
    monkeypatch.setattr(lobe, "_MAX_THREADS", 1)
    serial = fit_lobes(problems, [shape] * len(problems))
    assert all(f is not None for f in serial)
    assert [dataclasses.asdict(f) for f in threaded] == [dataclasses.asdict(f) for f in serial]


def test_phase_ranges_of_many_targets_at_once_are_each_targets_own():
    """`phase_ranges_many` searches every (target, calibration) row on the union of the
    targets' carriers: each target's ranges equal `phase_ranges` of it alone, its carriers
    a different subset of the band, a fade weight on some, a calibration missing carriers."""
    from antspin.phase_ranging import (
        ROUND_TRIP_RAD_PER_HZ_M,
        CarrierOffsets,
        CarrierPhases,
        phase_ranges,
        phase_ranges_many,
    )

    rng = np.random.default_rng(11)
    band = 902.75e6 + 0.5e6 * np.arange(50)
    theta = rng.uniform(0.0, 2 * np.pi, band.size)
    calibrations = [CarrierOffsets(band, theta, np.full(band.size, 0.02), np.ones(band.size, dtype=int)),
                    CarrierOffsets(band[::2], theta[::2], np.full(25, 0.03), np.ones(25, dtype=int))]
    targets, weights = [], []
    for k in range(12):
        f = np.sort(rng.choice(band, rng.integers(6, 40), replace=False))
        d = rng.uniform(0.5, 4.0)
        true = ROUND_TRIP_RAD_PER_HZ_M * f * d + theta[np.searchsorted(band, f)] + 1.3
        phase = np.mod(true + rng.normal(0, 0.1, f.size), 2 * np.pi)
        targets.append(CarrierPhases(f, phase, np.full(f.size, 0.05), np.full(f.size, 8)))
        weights.append(None if k % 3 else rng.uniform(0.1, 1.0, f.size))
    together = phase_ranges_many(targets, calibrations, carrier_weights=weights)
    for target, w, got in zip(targets, weights, together, strict=True):
        alone = phase_ranges(target, calibrations, carrier_weight=w)
        assert [g is None for g in got] == [a is None for a in alone]
        for g, a in zip(got, alone, strict=True):
            if a is not None:
                assert g.distance_m == pytest.approx(a.distance_m, abs=1e-9)
                assert g.se_m == pytest.approx(a.se_m, rel=1e-9)
                assert (g.carriers, g.rejected, g.spread_mhz) == (a.carriers, a.rejected, a.spread_mhz)
    assert sum(a is not None for got in together for a in got) >= 20


def test_the_solves_analytic_jacobian_is_the_residuals_derivative(monkeypatch):
    """`fused` hands scipy the Jacobian of its residuals: at every solve's start on a sample
    capture it agrees with central differences of the residuals (bearing, phase range,
    RSSI with the elevation pattern, the plane)."""
    import scipy.optimize

    real = scipy.optimize.least_squares
    checked = []

    def spy(fun, x0, jac, **kw):
        h = 1e-6
        numeric = np.column_stack([(fun(x0 + h * e) - fun(x0 - h * e)) / (2 * h) for e in np.eye(3)])
        checked.append(float(np.max(np.abs(jac(x0) - numeric) / np.maximum(1.0, np.abs(numeric)))))
        return real(fun, x0, jac=jac, **kw)

    monkeypatch.setattr(scipy.optimize, "least_squares", spy)
    antspin.locate(antspin.read_capture(ROOT / "captures" / "paper-3d-sample"), method="fused")
    assert len(checked) >= 20 and max(checked) < 1e-4


@pytest.mark.parametrize("n_tags", [300, 70_000])  # 16-bit keys (a radix sort) and wider ones
def test_grouping_by_tag_and_antenna_keeps_each_groups_time_order(n_tags):
    from antspin.reads import Reads

    rng = np.random.default_rng(4)
    n = 200_000
    epc, antenna = rng.integers(0, n_tags, n).astype(np.int32), rng.integers(0, 2, n).astype(np.int32)
    zeros = np.zeros(n)
    reads = Reads(np.sort(rng.uniform(0, 100, n)), antenna, epc, zeros, zeros, zeros, zeros, ("A", "B"),
                  tuple(f"T{i}" for i in range(n_tags)))
    groups = reads.group_by_tag_antenna()
    assert sum(g.size for g in groups.values()) == n
    for (e, a), idx in list(groups.items())[:: max(1, len(groups) // 500)]:
        want = np.flatnonzero((epc == int(e[1:])) & (antenna == ("A", "B").index(a)))
        assert np.array_equal(idx, want), (e, a)


def test_the_estimates_text_is_what_finite_then_json_gave():
    """`json_text` sends a tag's line through json's C encoder alone where it can: the same
    text, byte for byte, as every line through `_finite` first (the way before), numpy
    scalars, NaN and infinity in a spin's details included."""
    import json

    from antspin.estimate import _finite

    est = antspin.locate(antspin.read_capture(ROOT / "captures" / "paper-2d-sample"), method="paper")
    spins = [s for t in est.tags for s in t.spins.values()]
    spins[0].details.update(odd_int=np.int64(7), odd_float=np.float32(0.25), odd_bool=np.bool_(True),
                            odd_list=[np.float64(1.5), np.nan], odd_inf=float("inf"))
    spins[1].details.update(plain=np.float64(2.0) / 3)

    def before(doc) -> str:
        lines = []
        for key, value in _finite(doc).items():
            if key in ("tags", "references") and value:
                body = ",\n".join("  " + json.dumps(t, allow_nan=False) for t in value)
                lines.append(f" {json.dumps(key)}: [\n{body}\n ]")
            else:
                lines.append(f" {json.dumps(key)}: {json.dumps(value, allow_nan=False)}")
        return "{\n" + ",\n".join(lines) + "\n}\n"

    text = est.json_text()
    assert text == before(est._document())
    doc = json.loads(text)
    assert doc["tags"][0]["spins"][spins[0].spin]["odd_list"] == [1.5, None]
