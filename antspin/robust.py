"""Robust statistics the estimators share: a noise scale that outliers do not move, Huber
weights for iteratively reweighted least squares, and the variance inflation of serially
correlated residuals."""

from __future__ import annotations

import math

import numpy as np

#: Huber's tuning constant: 95 % efficiency at the normal (Huber, "Robust Statistics", 1981).
HUBER_K = 1.345


def mad_sigma(resid: np.ndarray, floor: float = 1e-9) -> float:
    """Normal-consistent median absolute deviation of ``resid`` about its median."""
    r = np.asarray(resid, dtype=float)
    if r.size == 0:
        return floor
    return max(1.4826 * float(np.median(np.abs(r - np.median(r)))), floor)


def huber_weights(resid: np.ndarray, sigma: float, k: float = HUBER_K) -> np.ndarray:
    """IRLS weights of Huber's loss: 1 inside ``k sigma``, ``k sigma / |r|`` beyond."""
    a = np.abs(np.asarray(resid, dtype=float)) / np.maximum(sigma, 1e-12)  # sigma may be per row
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))


def correlation_inflation(resid: np.ndarray) -> float:
    """How much serially correlated residuals inflate a least-squares variance: slow
    fading and multipath ripple make neighbouring reads err together, so n reads carry
    the information of n (1 - rho) / (1 + rho) independent ones (AR(1), rho the lag-1
    autocorrelation of the residuals in time order; e.g. Bayley & Hammersley, JRSS Suppl.
    8(2), 1946, on the effective number of observations)."""
    resid = np.asarray(resid, dtype=float)
    if resid.size < 3:
        return 1.0
    rho = float(np.dot(resid[1:], resid[:-1]) / max(float(np.dot(resid, resid)), 1e-12))
    rho = min(max(rho, 0.0), 0.95)
    return (1 + rho) / (1 - rho)


def median_rows(x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """The median of each row of ``x`` (over ``mask``, where each row has one value at
    least): np.median's numbers, by one sort, without its general machinery."""
    if mask is None:
        s = np.sort(x, axis=-1)
        n = x.shape[-1]
        return 0.5 * (s[..., (n - 1) // 2] + s[..., n // 2])
    s = np.sort(np.where(mask, x, np.inf), axis=1)
    n = mask.sum(axis=1)
    b = np.arange(x.shape[0])
    return 0.5 * (s[b, (n - 1) // 2] + s[b, n // 2])


def median(x: np.ndarray) -> float:
    """`median_rows` of one short array of finite values."""
    return float(median_rows(np.asarray(x, dtype=float)[None, :])[0])


def masked_mad_sigma(x: np.ndarray, mask: np.ndarray, floor: float = 1e-9) -> np.ndarray:
    """`mad_sigma` of each row of ``x`` over its ``mask``."""
    med = median_rows(x, mask)
    return np.maximum(1.4826 * median_rows(np.abs(x - med[:, None]), mask), floor)


def masked_correlation_inflation(resid: np.ndarray, mask: np.ndarray, demean: bool = False) -> np.ndarray:
    """`correlation_inflation` of each row's masked residuals, in order (less their mean
    with ``demean``)."""
    n = mask.sum(axis=1)
    order = np.argsort(~mask, axis=1, kind="stable")  # each row's masked entries first, in order
    r = np.take_along_axis(np.where(mask, resid, 0.0), order, axis=1)
    first = np.arange(resid.shape[1])[None, :] < n[:, None]
    if demean:
        r = np.where(first, r - (r.sum(axis=1) / np.maximum(n, 1))[:, None], 0.0)
    rho = np.sum(r[:, 1:] * r[:, :-1], axis=1) / np.maximum(np.sum(r * r, axis=1), 1e-12)
    rho = np.clip(rho, 0.0, 0.95)
    return np.where(n < 3, 1.0, (1 + rho) / (1 - rho))


def _whole_df(df) -> int:
    """``df`` as a whole number >= 1 (3.0 will do), else ValueError."""
    if isinstance(df, float) and df.is_integer():
        df = int(df)
    if not isinstance(df, int | np.integer) or isinstance(df, bool) or df < 1:
        raise ValueError(f"degrees of freedom must be a whole number >= 1, not {df!r}")
    return int(df)


def student_t_cdf(t: float, df: int) -> float:
    """P(T <= t) of Student's t with a whole number ``df`` of degrees of freedom, from its
    finite series in theta = atan(t / sqrt(df)) (Abramowitz & Stegun 26.7.3-4): exact, and
    without scipy.special, whose import costs a quarter of a second a process."""
    df = _whole_df(df)
    theta = math.atan(abs(t) / math.sqrt(df))
    s, c2 = math.sin(theta), math.cos(theta) ** 2
    if df % 2:  # odd: (2/pi) (theta + sin cos (1 + (2/3) cos^2 + (2 4)/(3 5) cos^4 + ...))
        term, total = 1.0, 1.0 if df > 1 else 0.0
        for k in range(1, (df - 1) // 2):
            term *= c2 * (2 * k) / (2 * k + 1)
            total += term
        inside = 2.0 / math.pi * (theta + s * math.cos(theta) * total)
    else:  # even: sin (1 + (1/2) cos^2 + (1 3)/(2 4) cos^4 + ...)
        term, total = 1.0, 1.0
        for k in range(1, df // 2):
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        inside = s * total
    return 0.5 + math.copysign(0.5 * inside, t)


def student_t_quantile(p: float, df: int) -> float:
    """The ``p`` quantile of Student's t with ``df`` (whole) degrees of freedom: `student_t_cdf`
    inverted by Newton's method on its density, kept inside a bracket (to 1e-14)."""
    df = _whole_df(df)
    if not 0.0 < p < 1.0:
        raise ValueError(f"a quantile needs 0 < p < 1, not {p}")
    if p < 0.5:  # (accurate to about 1e-16 / p relative: the tails of 0.975-like levels are exact)
        return -student_t_quantile(1.0 - p, df)
    log_norm = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    lo, hi, t = 0.0, math.inf, 1.0
    for _ in range(200):
        f = student_t_cdf(t, df) - p
        if f > 0:
            hi = t
        else:
            lo = t
        step = f / math.exp(log_norm - (df + 1) / 2 * math.log1p(t * t / df))
        new = t - step
        if not lo < new < hi:  # Newton left the bracket: bisect (or double, unbounded above)
            new = 2 * lo + 1 if math.isinf(hi) else (lo + hi) / 2
        if abs(new - t) <= 1e-14 * max(1.0, abs(t)):
            return new
        t = new
    return t


def excess_sd(resid, formal, sources: int) -> tuple[float, float]:
    """Error the fits cannot see, from residuals with known formal sds: the random-effects
    sd, ``sqrt(max(0, mean(r^2 - s^2)))`` (moments), and the factor that widens it for a new
    unit when it rests on ``sources`` independent ones: Student-t with ``sources - 1``
    degrees of freedom, t_{k-1}(0.975) / 1.96 (1.6 for four, 6.5 for two). (0, 1) with
    fewer than two sources."""
    if len(resid) == 0 or sources < 2:
        return 0.0, 1.0
    r, f = np.asarray(resid, dtype=float), np.asarray(formal, dtype=float)
    widen = student_t_quantile(0.975, sources - 1) / 1.959963984540054  # t_{k-1} over the normal quantile
    return math.sqrt(max(0.0, float(np.mean(r * r - f * f)))), widen


def excess_sd_predictive(resid, formal, sources: int) -> tuple[float, float]:
    """The error the fits cannot see, twice: ``tau``, the penalised mode of `excess_sd_mode`,
    for a solve's weights (never 0, so a fit is never trusted to see every error); and
    ``wide``, for a new unit's covariance: the moment estimate (``tau`` where the moments
    give 0) times t_{k-1}(0.975) / 1.96 (`excess_sd`). Student's t is the predictive of a
    variance estimated by moments from ``sources`` units; the prior already keeps the
    mode wide when they are few, so widening the mode counted that uncertainty twice (on
    four references the 95 % ellipses held 99 % of the errors). (0, 0) with fewer than
    two sources."""
    if len(resid) == 0 or sources < 2:
        return 0.0, 0.0
    moments, widen = excess_sd(resid, formal, sources)
    tau = excess_sd_mode(np.asarray(resid, dtype=float), np.asarray(formal, dtype=float))
    return tau, (moments if moments > 0 else tau) * widen


def excess_sd_mode(resid: np.ndarray, formal: np.ndarray) -> float:
    """The random-effects sd ``tau`` of residuals ``r_i ~ N(0, s_i^2 + tau^2)``: the mode of
    its likelihood times a Gamma(2, 0) prior on ``tau`` (Chung et al., "A nondegenerate
    penalized likelihood estimator for variance parameters in multilevel models",
    Psychometrika 78(4), 2013). With few sources the plain estimate is 0 as often as not,
    and 0 says the fits see every error; the prior keeps ``tau`` off that boundary (for
    residuals exactly as wide as their sds, ``tau^2 = s^2 / (sqrt(n) - 1)``) and costs
    nothing where the data fix ``tau`` well."""
    r, f = np.asarray(resid, dtype=float), np.asarray(formal, dtype=float)
    scale = max(float(np.sqrt(np.mean(r * r))), float(np.median(f)), 1e-12)
    tau = scale * np.logspace(-3, 1, 801)
    v = f[None, :] ** 2 + tau[:, None] ** 2
    loglik = -0.5 * np.sum(np.log(v) + r[None, :] ** 2 / v, axis=1) + np.log(tau)
    return float(tau[int(np.argmax(loglik))])


__all__ = ["HUBER_K", "correlation_inflation", "excess_sd", "excess_sd_mode", "excess_sd_predictive",
           "student_t_cdf", "student_t_quantile",
           "huber_weights", "mad_sigma", "masked_correlation_inflation", "masked_mad_sigma", "median",
           "median_rows"]
