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
from dataclasses import dataclass, field

import numpy as np

from .pattern import cos_exponent
from .robust import correlation_inflation, huber_weights, mad_sigma

#: Prior spread of one carrier's RSSI offset (dB): the real R420's RSSI spread over all
#: channels of one static tag (median 1.33 dB, shared/facts/real-reader-data.md).
CARRIER_OFFSET_SD_DB = 1.3
#: The part of the lobe fitted: down to this far below its top (two-way dB), where a
#: panel's pattern is still its main lobe (first side lobes sit 8-20 dB down).
FIT_DEPTH_DB = 12.0
_MIN_HALF_WINDOW = math.radians(20.0)
_MAX_HALF_WINDOW = math.radians(60.0)
_EDGE = math.radians(85.0)


def pattern_db(x_rad: np.ndarray, q: float) -> np.ndarray:
    """Two-way power pattern 10 q log10 cos x (dB), x from the lobe's centre."""
    c = np.cos(np.clip(np.abs(x_rad), 0.0, _EDGE))
    return 10.0 * q * np.log10(c)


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


class _Lobe:
    """One tag's reads near its lobe, coded by carrier, for repeated profiling."""

    def __init__(self, az_rad: np.ndarray, rssi_dbm: np.ndarray, channel_mhz: np.ndarray):
        self.az = np.asarray(az_rad, dtype=float)
        self.r = np.asarray(rssi_dbm, dtype=float)
        ch = np.where(np.isnan(channel_mhz), -1.0, channel_mhz)
        self.carriers, self.code = np.unique(ch, return_inverse=True)
        self.onehot = np.zeros((self.az.size, self.carriers.size))
        self.onehot[np.arange(self.az.size), self.code] = 1.0

    def profile(self, phis: np.ndarray, q: float, w: np.ndarray, lam: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For every candidate centre: the weighted cost with A and the carrier offsets
        solved (two alternations of the ridge-regularised normal equations), the residuals,
        A and the offsets."""
        R = self.r[None, :] - pattern_db(self.az[None, :] - phis[:, None], q)
        sw = float(w.sum())
        wc = w @ self.onehot  # weight per carrier
        A = (R @ w) / sw
        a = np.zeros((phis.size, self.carriers.size))
        for _ in range(2):
            a = (((R - A[:, None]) * w) @ self.onehot) / (wc + lam)
            A = ((R - a[:, self.code]) @ w) / sw
        e = R - A[:, None] - a[:, self.code]
        cost = (e * e) @ w + lam * np.sum(a * a, axis=1)
        return cost, e, A, a


def _vertex(x: np.ndarray, y: np.ndarray, k: int) -> float:
    """The minimum of the parabola through grid points k-1, k, k+1 (the grid point at an end)."""
    if k == 0 or k == x.size - 1:
        return float(x[k])
    y0, y1, y2 = y[k - 1], y[k], y[k + 1]
    den = y0 - 2 * y1 + y2
    if den <= 0:
        return float(x[k])
    return float(x[k] + 0.5 * (x[1] - x[0]) * (y0 - y2) / den)


def fit_lobe(az_rad: np.ndarray, rssi_dbm: np.ndarray, channel_mhz: np.ndarray, guess_rad: float,
             shape: LobeShape, span_rad: float = math.radians(12.0), min_reads: int = 5,
             half_window_rad: float | None = None) -> LobeFit | None:
    """Fit the two-way pattern to one tag's reads in one spin (module docstring).

    ``az_rad``: the nominal boresight azimuth of each read (unwrapped, in time order);
    ``guess_rad``: where the lobe is (the §5.2 peak), searched within ±``span_rad``.
    ``half_window_rad``: the part of the lobe fitted (default: the shape's).
    Returns None with fewer than ``min_reads`` reads within the lobe."""
    az_rad = np.asarray(az_rad, dtype=float)
    half = shape.half_window_rad if half_window_rad is None else half_window_rad
    near = np.abs(az_rad - guess_rad) <= half + math.radians(10.0)
    if near.sum() < min_reads:
        return None
    lobe = _Lobe(az_rad[near], np.asarray(rssi_dbm, dtype=float)[near], np.asarray(channel_mhz)[near])
    w = np.ones(lobe.az.size)
    step = math.radians(0.25)
    phis = guess_rad + np.arange(-span_rad, span_rad + 1e-12, step)
    sigma = 1.0
    phi = guess_rad
    for it in range(4):
        # the fitted window follows the centre: reads beyond it carry the skirt, not the lobe
        inside = np.abs(lobe.az - phi) <= half
        wi = w * inside if inside.sum() >= min_reads else w
        lam = (sigma / CARRIER_OFFSET_SD_DB) ** 2
        cost, e, A, a = lobe.profile(phis, shape.q, wi, lam)
        k = int(np.argmin(cost))
        phi = _vertex(phis, cost, k)
        cost1, e1, A1, a1 = lobe.profile(np.array([phi]), shape.q, wi, lam)
        used = wi > 0
        sigma = mad_sigma(e1[0][used], floor=0.1)
        w = huber_weights(e1[0], sigma)
        phis = phi + np.arange(-2.0, 2.0 + 1e-9, 0.1) * math.radians(1.0) * (0.5 if it else 1.0)
    e, A, a = e1[0], float(A1[0]), a1[0]
    used = wi > 0
    x = lobe.az - phi
    # Gauss-Newton standard error of phi with A and the offsets projected out
    J = -pattern_slope_db(x, shape.q)  # d model / d phi
    J = np.where(used, J, 0.0)
    wj = wi * J
    wc = wi @ lobe.onehot
    Jc = (wj @ lobe.onehot) / (wc + lam)
    Jt = J - Jc[lobe.code]
    Jt = Jt - (wi @ Jt) / max(float(wi.sum()), 1e-12)
    info = float((wi * Jt * Jt).sum())
    resid_used = e[used]
    var = sigma * sigma / max(info, 1e-12) * correlation_inflation(resid_used - resid_used.mean())
    right = used & (x > half / 3)
    left = used & (x < -half / 3)
    asym = float(e[right].mean() - e[left].mean()) if right.any() and left.any() else math.nan
    return LobeFit(phi_rad=phi, se_rad=math.sqrt(var), amplitude_dbm=A, sigma_db=sigma,
                   reads=int(used.sum()), left_rad=float(max(-x[used].min(), 0.0)),
                   right_rad=float(max(x[used].max(), 0.0)), asymmetry_db=asym,
                   carrier_offsets_db={float(c): float(v) for c, v in zip(lobe.carriers, a, strict=True)},
                   cost=float(cost1[0]) / max(sigma * sigma, 1e-12))


def calibrate_shape(lobes: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]], prior: LobeShape,
                    min_lobes: int = 1) -> LobeShape:
    """The two-way exponent q that fits the reference tags' lobes best: for each two-way
    half-power width of a grid (25-120° in 2.5° steps), every lobe fitted with its own
    centre over the prior's window, the costs (each in units of its own residual variance
    at the prior shape) summed; the minimum, refined by a parabola. ``lobes``: (azimuths,
    RSSI, carriers, guess) per reference and spin. Returns ``prior`` when fewer than
    ``min_lobes`` lobes fit."""
    half = prior.half_window_rad
    fits = [(lb, fit_lobe(*lb, prior)) for lb in lobes]
    fits = [(lb, f) for lb, f in fits if f is not None]
    if len(fits) < min_lobes:
        return prior
    widths = np.radians(np.arange(25.0, 120.1, 2.5))
    total = np.zeros(widths.size)
    for (az, r, ch, _), f in fits:
        for i, wd in enumerate(widths):
            g = fit_lobe(az, r, ch, f.phi_rad, LobeShape(cos_exponent(wd)), span_rad=math.radians(4.0),
                         half_window_rad=half)
            total[i] += g.cost * g.sigma_db ** 2 / f.sigma_db ** 2 if g is not None else 1e9
    width = _vertex(widths, total, int(np.argmin(total)))
    return LobeShape(cos_exponent(width), "references", len(fits))


__all__ = ["CARRIER_OFFSET_SD_DB", "FIT_DEPTH_DB", "LobeFit", "LobeShape", "calibrate_shape", "fit_lobe",
           "pattern_db", "pattern_slope_db"]
