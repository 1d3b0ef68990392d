"""What one live spin of the suite's fast paper-2d scene (a turn in 5 s) may give: the same
physics simulated offline over a dozen seeds, and the bound one more draw stays under."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from antspin.methods import get_method
from antspin.robust import student_t_quantile
from antspin.sim import load_scene, simulate
from app.bench import SCENES

SPEED = 72.0  # deg/s


def fast_scene(speed_deg_s: float = SPEED):
    scene, params = load_scene(SCENES / "paper-2d.json")
    spin = dataclasses.replace(scene.spins[0], t_start_s=0.0, t_end_s=360.0 / speed_deg_s)
    return dataclasses.replace(scene, spins=[spin]), params


@functools.cache
def offline_errors(n: int = 12) -> tuple[int, np.ndarray]:
    """The fewest located and the median errors of the same scene simulated offline, seeds 0..n-1."""
    scene, params = fast_scene()
    runs = [get_method("paper").locate(simulate(scene, params, seed=s)).summary() for s in range(n)]
    return min(r["located"] for r in runs), np.array([r["median_error_m"] for r in runs])


def within_noise_m(errors: np.ndarray, false_alarm: float = 1e-3) -> float:
    """The largest median error one more draw of the same physics gives but for a false
    alarm of ``false_alarm``: the prediction bound of a log-normal fitted to ``errors`` (a
    spin's error is positive and skewed: medians of 0.12-0.47 m over 24 seeds of this
    scene), Student's t on n - 1 degrees of freedom times the log's sd widened by sqrt(1 +
    1/n) (the mean and the sd both estimated from the n draws). (The mean error under mean +
    2 sd of six seeds, as this test first had it, failed 3 of those 24 offline spins.)"""
    logs = np.log(np.asarray(errors, dtype=float))
    assert np.all(np.isfinite(logs)), errors
    t = student_t_quantile(1.0 - false_alarm, logs.size - 1)
    return float(np.exp(logs.mean() + t * logs.std(ddof=1) * np.sqrt(1 + 1 / logs.size)))
