"""The speed-ups change nothing: every method's estimates of the sample captures equal those
recorded before them (tests/data/estimates-before-speedups.json, written by the code of
8b3ac0c with full-precision floats; `fused`'s re-recorded when its systematic error took
Chung et al.'s prior, `antspin.robust.excess_sd_mode`, a change of method, not of speed).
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
