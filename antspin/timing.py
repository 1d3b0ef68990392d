"""The turntable's timing from the reference tags: start offset and speed error.

Shen et al. correct one offset per spin (Eq. 9: the reference's theoretical minus
observed peak time), which takes up the turntable's start latency and the antenna's
squint. A turntable whose speed is off by a fraction eps also turns eps x progress too far
(or too little) by the time it faces a tag, so a tag's bearing error grows along the spin.
With every reference of a spin at a known bearing, the lobe centre phi_r each shows (in
the spin's nominal azimuth) gives

    beta_r - phi_r = delta + eps (p_r - p_bar)          (p_r: progress at the centre)

a straight line in the progress, solved by weighted least squares for delta and eps;
eps gets a zero-mean prior (a stepper or servo table keeps its rate to a percent or
better), so two references close together cannot tip it far. With encoder reports the
rotation is measured, so only delta (the squint) is solved; with one reference only delta
too (Eq. 9's correction), and without any none. `SpinTiming.source` says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Prior sd of a turntable's speed error: a stepper or servo table at its set rate.
SPEED_PRIOR_FRAC = 0.01
#: Floor of a reference lobe's bearing standard error (rad): what one lobe fit can
#: promise however many reads it has (fading leaves a fraction of a degree).
REFERENCE_SE_FLOOR_RAD = math.radians(0.3)


@dataclass(frozen=True)
class SpinTiming:
    """bearing = phi + offset + speed_error x (progress - progress_mean), all radians,
    with the 2x2 covariance of (offset, speed_error)."""

    offset_rad: float = 0.0
    speed_error_frac: float = 0.0
    progress_mean_rad: float = 0.0
    covariance: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    references: int = 0
    source: str = "none"

    def bearing(self, phi_rad: float, progress_rad: float) -> tuple[float, float]:
        """The corrected bearing of a lobe centre ``phi_rad`` seen at ``progress_rad``,
        and the standard error the correction adds."""
        g = np.array([1.0, progress_rad - self.progress_mean_rad])
        var = float(g @ np.array(self.covariance) @ g)
        return (phi_rad + self.offset_rad + self.speed_error_frac * (progress_rad - self.progress_mean_rad),
                math.sqrt(max(var, 0.0)))


def fit_timing(progress_rad: np.ndarray, residual_rad: np.ndarray, se_rad: np.ndarray,
               encoder: bool, speed_prior_frac: float = SPEED_PRIOR_FRAC) -> SpinTiming:
    """Solve the module docstring's line from the references of one spin.

    ``residual_rad``: beta_r - phi_r per reference (wrapped), ``se_rad`` their lobe fits'
    standard errors (floored at `REFERENCE_SE_FLOOR_RAD`); ``encoder``: the rotation is
    measured, so no speed error is solved. The covariance is scaled up by the residuals'
    chi-square per degree of freedom when they scatter more than their errors say."""
    p = np.asarray(progress_rad, dtype=float)
    r = np.asarray(residual_rad, dtype=float)
    se = np.maximum(np.asarray(se_rad, dtype=float), REFERENCE_SE_FLOOR_RAD)
    k = r.size
    if k == 0:
        return SpinTiming(source="none: no reference lobe in the spin; nominal timing")
    w = 1.0 / se ** 2
    if k == 1 or encoder:
        offset = float(np.sum(w * r) / np.sum(w))
        var = 1.0 / float(np.sum(w))
        chi2 = float(np.sum(w * (r - offset) ** 2))
        if k > 1:
            var *= max(1.0, chi2 / (k - 1))
        source = (f"offset from the encoder and {k} reference(s) (squint)" if encoder
                  else "offset from 1 reference (Shen Eq. 9)")
        return SpinTiming(offset, 0.0, 0.0, ((var, 0.0), (0.0, 0.0)), k, source)
    pm = float(np.sum(w * p) / np.sum(w))
    X = np.column_stack([np.ones(k), p - pm])
    info = X.T @ (w[:, None] * X) + np.diag([0.0, 1.0 / speed_prior_frac ** 2])
    cov = np.linalg.inv(info)
    beta = cov @ (X.T @ (w * r))
    chi2 = float(np.sum(w * (r - X @ beta) ** 2))
    if k > 2:
        cov = cov * max(1.0, chi2 / (k - 2))
    return SpinTiming(float(beta[0]), float(beta[1]), pm, tuple(map(tuple, cov)), k,
                      f"offset and speed error from {k} references")


__all__ = ["REFERENCE_SE_FLOOR_RAD", "SPEED_PRIOR_FRAC", "SpinTiming", "fit_timing"]
