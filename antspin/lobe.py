"""Bearing from the whole main lobe: the antenna's two-way pattern fitted to every read.

The §5.2 parabola (Shen Eq. 5–7) sees ±15° of the lobe, where the two-way pattern drops
by under 1 dB: as much as slow fading and multipath ripple, which then move its vertex.
Here the model is the physical one. A tag read at boresight azimuth psi while it sits at
bearing phi returns (two-way, in dB)

    RSSI = A + a_c + P(psi - phi),     P(x) = 10 q log10 cos x          (two-way power)

over the main lobe, ``q`` set by the two-way half-power beamwidth (cos(HPBW/2)^q = 1/2;
a panel's main lobe is cos^q-like within its first nulls: Balanis, "Antenna Theory",
3rd ed., §2.5 and §6.8). ``A`` is the boresight RSSI, ``a_c`` one offset per carrier:
frequency-selective multipath raises or lowers a carrier's RSSI by about as much as the
per-antenna spread a real R420 shows over all channels (1.3 dB median,
shared/facts/real-reader-data.md), so the offsets are shrunk towards zero with that prior
(ridge; a carrier read once then costs one read, not the fit). The reads are weighted by
Huber's loss (IRLS), so a faded read or a stray reflection counts less. The pattern's
width is not assumed: `calibrate_shape` fits ``q`` to the reference tags of the capture,
whose bearing is known up to the spin's common offset (which the fit is blind to).

`fit_lobe` profiles the linear parameters (A, a_c) out of the fit and searches phi
(variable projection: Golub & Pereyra, SIAM J. Numer. Anal. 10(2), 1973); phi's standard
error is the Gauss-Newton one with the nuisance parameters projected out, inflated for
serially correlated residuals.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .pattern import cos_exponent
from .robust import huber_weights, masked_correlation_inflation, masked_mad_sigma

#: Prior spread of one carrier's RSSI offset (dB): the real R420's RSSI spread over all
#: channels of one static tag (median 1.33 dB, shared/facts/real-reader-data.md).
CARRIER_OFFSET_SD_DB = 1.3
#: The part of the lobe fitted: down to this far below its top (two-way dB), where a
#: panel's pattern is still its main lobe (first side lobes sit 8-20 dB down).
FIT_DEPTH_DB = 12.0
_MIN_HALF_WINDOW = math.radians(20.0)
_MAX_HALF_WINDOW = math.radians(60.0)
_EDGE = math.radians(85.0)
_COS_EDGE = math.cos(_EDGE)


def pattern_db(x_rad: np.ndarray, q: float) -> np.ndarray:
    """Two-way power pattern 10 q log10 cos x (dB), x from the lobe's centre."""
    return _pattern_in_place(np.array(x_rad, dtype=float), q)


def _pattern_in_place(x: np.ndarray, q) -> np.ndarray:
    """`pattern_db` written over ``x`` (a float array of the caller's own), without temporaries."""
    np.abs(x, out=x)
    np.minimum(x, _EDGE, out=x)
    np.cos(x, out=x)
    np.log10(x, out=x)
    x *= 10.0 * np.asarray(q, dtype=float)
    return x


def pattern_slope_db(x_rad: np.ndarray, q: float) -> np.ndarray:
    """d pattern_db / dx (dB per radian)."""
    x = np.clip(x_rad, -_EDGE, _EDGE)
    return -10.0 * q / math.log(10.0) * np.tan(x)


@dataclass(frozen=True)
class LobeShape:
    """The two-way main lobe: its cos exponent ``q`` and where the value came from
    ('references': fitted to this capture's; 'scene': the antenna's beamwidth; 'default')."""

    q: float
    source: str = "default"
    references: int = 0

    @classmethod
    def from_one_way_hpbw(cls, hpbw_rad: float, source: str) -> LobeShape:
        """Two-way power is the one-way pattern squared: twice the one-way exponent."""
        return cls(2.0 * cos_exponent(hpbw_rad), source)

    @property
    def two_way_hpbw_rad(self) -> float:
        return 2.0 * math.acos(0.5 ** (1.0 / self.q))

    @property
    def half_window_rad(self) -> float:
        """Half-width of the fitted part of the lobe: where it is FIT_DEPTH_DB down."""
        x = math.acos(10 ** (-FIT_DEPTH_DB / (10.0 * self.q)))
        return min(max(x, _MIN_HALF_WINDOW), _MAX_HALF_WINDOW)


@dataclass
class LobeFit:
    """A tag's main lobe in one spin: centre ``phi_rad`` (in the spin's nominal azimuth,
    unwrapped like the reads) with its standard error, boresight RSSI ``amplitude_dbm``
    (carrier offsets averaging zero), the offsets by carrier (MHz), the robust residual
    scale, how far the reads reach on each side of the centre, and the mean residual on
    the right skirt minus the left (an asymmetric or shadowed lobe)."""

    phi_rad: float
    se_rad: float
    amplitude_dbm: float
    sigma_db: float
    reads: int
    left_rad: float
    right_rad: float
    asymmetry_db: float
    carrier_offsets_db: dict[float, float] = field(default_factory=dict)
    cost: float = 0.0

    @property
    def coverage_rad(self) -> float:
        """The shorter of the two sides the reads cover."""
        return min(self.left_rad, self.right_rad)


#: One lobe problem: (azimuths, RSSI, carriers, guess), as `fit_lobe` takes them.
LobeReads = tuple[np.ndarray, np.ndarray, np.ndarray, float]
#: Elements per temporary (problems x centres x reads) of one batch: ~30 MB of float64.
_BATCH_ELEMENTS = 4_000_000
#: at most this many batches fitted at once (each holds a few arrays of _BATCH_ELEMENTS)
_MAX_THREADS = 4


class _Lobes:
    """Many lobes' reads near their centres, padded to one length (``valid`` marks the
    real reads) and coded by carrier within each lobe, for profiling all at once."""

    def __init__(self, az: list[np.ndarray], r: list[np.ndarray], ch: list[np.ndarray]):
        b, n = len(az), max(a.size for a in az)
        self.valid = np.arange(n)[None, :] < np.array([a.size for a in az])[:, None]
        self.az = np.zeros((b, n))
        self.r = np.zeros((b, n))
        self.code = np.zeros((b, n), dtype=np.intp)
        self.carriers = []
        for i in range(b):
            m = az[i].size
            self.az[i, :m], self.r[i, :m] = az[i], r[i]
            ci = np.where(np.isnan(ch[i]), -1.0, ch[i])
            carriers, self.code[i, :m] = np.unique(ci, return_inverse=True)
            self.carriers.append(carriers)
        self.width = max(c.size for c in self.carriers)
        self.cos_az, self.sin_az = np.cos(self.az), np.sin(self.az)
        self.one_hot = (self.code[:, :, None] == np.arange(self.width)) & self.valid[:, :, None]

    def carrier_index(self, centres: int) -> np.ndarray:
        """Flat index of each (lobe, centre, read) into (lobes x centres x carriers)."""
        b = self.az.shape[0]
        return (np.arange(b * centres).reshape(b, centres, 1) * self.width + self.code[:, None, :]).ravel()

    def by_carrier(self, x: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Sums of ``x`` (lobes x centres x reads) over each lobe's carriers: (lobes x centres x carriers)."""
        b, p, _ = x.shape
        return np.bincount(idx, weights=x.ravel(), minlength=b * p * self.width).reshape(b, p, self.width)

    def profile(self, phis: np.ndarray, q: np.ndarray, w: np.ndarray, lam: np.ndarray,
                residuals: bool = False) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
        """For every lobe and candidate centre (``phis``: lobes x centres): the weighted cost
        with A and the carrier offsets solved (two alternations of the ridge-regularised
        normal equations), the residuals (``residuals``, else None), A and the offsets.

        The alternations are linear in the reads, so each is done on the per-carrier sums
        ``S_c = sum w R`` (R: the reads less the pattern), and the cost is expanded in them:
        one pass over the reads per centre instead of six."""
        level = np.sum(self.r * w, axis=1) / np.maximum(w.sum(axis=1), 1e-300)  # (absorbed by A)
        # the pattern, cos(az - phi) expanded: reads lie within 90 degrees of every centre, where
        # clipping the angle at _EDGE is clipping its cosine at cos(_EDGE)
        R = self.cos_az[:, None, :] * np.cos(phis)[:, :, None]
        R += self.sin_az[:, None, :] * np.sin(phis)[:, :, None]
        np.maximum(R, _COS_EDGE, out=R)
        np.log10(R, out=R)
        R *= 10.0 * q[:, None, None]
        np.subtract((self.r - level[:, None])[:, None, :], R, out=R)
        sw = w.sum(axis=1)[:, None]
        wc = self.by_carrier(w[:, None, :], self.carrier_index(1))  # weight per carrier (b x 1 x C)
        S = np.matmul(R, self.one_hot * w[:, :, None])  # sum of w R by carrier (b x p x C)
        den = wc + lam[:, None, None]
        A = S.sum(axis=2) / sw
        A0 = A
        for _ in range(2):
            a = (S - wc * A[:, :, None]) / den
            A = A0 - np.sum(wc * a, axis=2) / sw
        fit = A[:, :, None] + a  # the model less the pattern, by carrier
        cost = (np.einsum("bpn,bpn,bn->bp", R, R, w) - 2.0 * np.sum(fit * S, axis=2)
                + np.sum(wc * fit * fit, axis=2) + lam[:, None] * np.sum(a * a, axis=2))
        e = None
        if residuals:
            e = R - np.take_along_axis(fit, np.broadcast_to(self.code[:, None, :], R.shape), axis=2)
        return cost, e, A + level[:, None], a


def _vertices(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per row, the minimum of the parabola through the grid points around the smallest
    ``y`` (the grid point itself at an end, or where the points do not curve up)."""
    b = np.arange(x.shape[0])
    k = np.argmin(y, axis=1)
    km, kp = np.clip(k - 1, 0, x.shape[1] - 1), np.clip(k + 1, 0, x.shape[1] - 1)
    y0, y1, y2 = y[b, km], y[b, k], y[b, kp]
    den = y0 - 2 * y1 + y2
    inner = (k > 0) & (k < x.shape[1] - 1) & (den > 0)
    step = x[:, 1] - x[:, 0]
    return np.where(inner, x[b, k] + 0.5 * step * (y0 - y2) / np.where(inner, den, 1.0), x[b, k])


def fit_lobe(az_rad: np.ndarray, rssi_dbm: np.ndarray, channel_mhz: np.ndarray, guess_rad: float,
             shape: LobeShape, span_rad: float = math.radians(12.0), min_reads: int = 5,
             half_window_rad: float | None = None) -> LobeFit | None:
    """Fit the two-way pattern to one tag's reads in one spin (module docstring).

    ``az_rad``: the nominal boresight azimuth of each read (unwrapped, in time order);
    ``guess_rad``: where the lobe is (the §5.2 peak), searched within ±``span_rad``.
    ``half_window_rad``: the part of the lobe fitted (default: the shape's).
    Returns None with fewer than ``min_reads`` reads within the lobe."""
    return fit_lobes([(az_rad, rssi_dbm, channel_mhz, guess_rad)], [shape], span_rad, min_reads,
                     None if half_window_rad is None else [half_window_rad])[0]


def fit_lobes(problems: list[LobeReads], shapes: list[LobeShape], span_rad: float = math.radians(12.0),
              min_reads: int = 5, half_windows_rad: list[float] | None = None) -> list[LobeFit | None]:
    """`fit_lobe` of many lobes at once, each with its own shape (and fitted half-window):
    the same fits, computed on padded arrays in batches instead of one lobe at a time, the
    batches on up to `_MAX_THREADS` threads (bit for bit what one thread gives)."""
    halves = [s.half_window_rad for s in shapes] if half_windows_rad is None else list(half_windows_rad)
    out: list[LobeFit | None] = [None] * len(problems)
    todo = []
    for i, (az, r, ch, guess) in enumerate(problems):
        az = np.asarray(az, dtype=float)
        near = np.abs(az - guess) <= halves[i] + math.radians(10.0)
        if near.sum() >= min_reads:
            todo.append((i, az[near], np.asarray(r, dtype=float)[near], np.asarray(ch, dtype=float)[near]))
    centres = int(round(2 * span_rad / math.radians(0.25))) + 1
    batches, start = [], 0
    while start < len(todo):
        stop, n = start + 1, todo[start][1].size
        while stop < len(todo) and (stop - start + 1) * centres * max(n, todo[stop][1].size) \
                <= _BATCH_ELEMENTS:
            n = max(n, todo[stop][1].size)
            stop += 1
        batches.append(todo[start:stop])
        start = stop

    def fit(batch) -> list[LobeFit]:
        idx = [i for i, *_ in batch]
        return _fit_batch(_Lobes([t[1] for t in batch], [t[2] for t in batch], [t[3] for t in batch]),
                          np.array([problems[i][3] for i in idx], dtype=float),
                          np.array([shapes[i].q for i in idx]), np.array([halves[i] for i in idx]),
                          span_rad, min_reads)

    # numpy's array loops let go of the GIL: batches side by side on the machine's cores
    workers = min(len(batches), os.cpu_count() or 1, _MAX_THREADS)
    if workers > 1:
        with ThreadPoolExecutor(workers) as pool:
            fitted = list(pool.map(fit, batches))
    else:
        fitted = [fit(b) for b in batches]
    for batch, fits in zip(batches, fitted, strict=True):
        for (i, *_), f in zip(batch, fits, strict=True):
            out[i] = f
    return out


def _fit_batch(lobes: _Lobes, guess: np.ndarray, q: np.ndarray, half: np.ndarray, span_rad: float,
               min_reads: int) -> list[LobeFit]:
    """The fits of `fit_lobes` for one padded batch (every lobe has ``min_reads`` reads)."""
    valid = lobes.valid
    w = valid.astype(float)
    phis = guess[:, None] + np.arange(-span_rad, span_rad + 1e-12, math.radians(0.25))[None, :]
    sigma = np.ones(guess.size)
    phi = guess.copy()
    for it in range(4):
        # the fitted window follows the centre: reads beyond it carry the skirt, not the lobe
        inside = (np.abs(lobes.az - phi[:, None]) <= half[:, None]) & valid
        wi = np.where((inside.sum(axis=1) >= min_reads)[:, None], w * inside, w)
        lam = (sigma / CARRIER_OFFSET_SD_DB) ** 2
        cost = lobes.profile(phis, q, wi, lam)[0]
        phi = _vertices(phis, cost)
        cost1, e1, A1, a1 = lobes.profile(phi[:, None], q, wi, lam, residuals=True)
        used = wi > 0
        sigma = masked_mad_sigma(e1[:, 0], used, floor=0.1)
        w = huber_weights(e1[:, 0], sigma[:, None]) * valid
        phis = phi[:, None] + np.radians(np.arange(-2.0, 2.0 + 1e-9, 0.1))[None, :] * (0.5 if it else 1.0)
    e, A, a, cost1 = e1[:, 0], A1[:, 0], a1[:, 0], cost1[:, 0]
    x = lobes.az - phi[:, None]
    # Gauss-Newton standard error of phi with A and the offsets projected out
    J = np.where(used, -pattern_slope_db(x, q[:, None]), 0.0)  # d model / d phi
    one = lobes.carrier_index(1)
    wc = lobes.by_carrier(wi[:, None, :], one)[:, 0]
    Jc = lobes.by_carrier((wi * J)[:, None, :], one)[:, 0] / (wc + lam[:, None])
    Jt = J - np.take_along_axis(Jc, lobes.code, axis=1)
    Jt = Jt - (np.sum(wi * Jt, axis=1) / np.maximum(wi.sum(axis=1), 1e-12))[:, None]
    info = np.sum(wi * Jt * Jt, axis=1)
    var = sigma * sigma / np.maximum(info, 1e-12) * masked_correlation_inflation(e, used, demean=True)
    right = used & (x > half[:, None] / 3)
    left = used & (x < -half[:, None] / 3)
    both = right.any(axis=1) & left.any(axis=1)
    asym = np.where(both, np.sum(e * right, axis=1) / np.maximum(right.sum(axis=1), 1)
                    - np.sum(e * left, axis=1) / np.maximum(left.sum(axis=1), 1), math.nan)
    reach_left = np.maximum(-np.min(np.where(used, x, np.inf), axis=1), 0.0)
    reach_right = np.maximum(np.max(np.where(used, x, -np.inf), axis=1), 0.0)
    cost = cost1 / np.maximum(sigma * sigma, 1e-12)
    return [LobeFit(phi_rad=float(phi[i]), se_rad=math.sqrt(var[i]), amplitude_dbm=float(A[i]),
                    sigma_db=float(sigma[i]), reads=int(used[i].sum()), left_rad=float(reach_left[i]),
                    right_rad=float(reach_right[i]), asymmetry_db=float(asym[i]),
                    carrier_offsets_db=dict(zip(lobes.carriers[i].tolist(),
                                                a[i, :lobes.carriers[i].size].tolist(), strict=True)),
                    cost=float(cost[i]))
            for i in range(guess.size)]


def calibrate_shape(lobes: list[LobeReads], prior: LobeShape, min_lobes: int = 1) -> LobeShape:
    """The two-way exponent q that fits the reference tags' lobes best: for each two-way
    half-power width of a grid (25-120° in 2.5° steps), every lobe fitted with its own
    centre over the prior's window, the costs (each in units of its own residual variance
    at the prior shape) summed; the minimum, refined by a parabola. ``lobes``: (azimuths,
    RSSI, carriers, guess) per reference and spin. Returns ``prior`` when fewer than
    ``min_lobes`` lobes fit."""
    half = prior.half_window_rad
    first = fit_lobes(lobes, [prior] * len(lobes))
    fits = [(lb, f) for lb, f in zip(lobes, first, strict=True) if f is not None]
    if len(fits) < min_lobes:
        return prior
    widths = np.radians(np.arange(25.0, 120.1, 2.5))
    total = np.full(widths.size, np.inf)

    def cost(at: np.ndarray) -> None:
        grid = [LobeShape(cos_exponent(wd)) for wd in widths[at]]
        problems = [(az, r, ch, f.phi_rad) for (az, r, ch, _), f in fits for _ in grid]
        got = fit_lobes(problems, grid * len(fits), math.radians(4.0),
                        half_windows_rad=[half] * len(problems))
        total[at] = 0.0
        for j, (_, f) in enumerate(fits):
            for i, g in zip(at, got[j * at.size:(j + 1) * at.size], strict=True):
                total[i] += g.cost * g.sigma_db ** 2 / f.sigma_db ** 2 if g is not None else 1e9

    # every fourth width, then all of them around the best: the cost is smooth in the width
    coarse = np.unique(np.r_[np.arange(0, widths.size, 4), widths.size - 1])
    cost(coarse)
    best = int(coarse[np.argmin(total[coarse])])
    fine = np.arange(max(best - 5, 0), min(best + 6, widths.size))
    cost(fine[~np.isin(fine, coarse)])
    width = float(_vertices(widths[None, fine], total[None, fine])[0])
    return LobeShape(cos_exponent(width), "references", len(fits))


__all__ = ["CARRIER_OFFSET_SD_DB", "FIT_DEPTH_DB", "LobeFit", "LobeReads", "LobeShape", "calibrate_shape",
           "fit_lobe", "fit_lobes", "pattern_db", "pattern_slope_db"]
