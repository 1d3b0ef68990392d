"""Finding a tag's RSSI peak in one spin: Shen et al. 2019, §5.2 (Fig. 9–11, Eq. 5–7).

The steps, one function each, in the paper's order:

1. `unwrap_full_turn` (our extension): a 360-degree spin is circular, so reads just after
   the start continue those just before the end; cut the circle at its largest gap.
2. `main_block`: split the reads into blocks at timestamp gaps and keep the largest block
   (Fig. 9a -> 9b; reflections give the small blocks either side).
3. `intercept_window`: keep a window around the maximum (Fig. 9c; paper: 5 s around the
   maximum at 3 deg/s; configured here in degrees of rotation).
4. `wavelet_denoise`: 1-D discrete wavelet denoising (Fig. 10).
5. `fit_quadratic` + `quadratic_vertex`: least-squares parabola Eq. 5–7 and its vertex,
   giving the peak time T_Tag and the peak RSSI (Fig. 11).

`fit_peak` runs them in order and returns a `PeakFit` (everything a viewer needs to draw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pywt

from .scene import Spin


@dataclass(frozen=True)
class PeakParams:
    """Options of the §5.2 pipeline.

    ``gap_deg``/``gap_s``: a gap between consecutive reads wider than both (degrees of
    rotation, seconds) splits blocks. 5 deg is 1.7 s at the paper's 3 deg/s: several times
    the typical gap between reads of a tag in the beam (0.1–0.5 s at 2–10 reads/s), so
    Poisson-spaced reads of one lobe stay one block, while reflections tens of degrees away
    do not join it. The paper splits on timestamps, and some gaps are made in time, not
    angle: a tag near its threshold drops out on faded carriers, and with 0.2 s hop dwells
    a few faded channels in a row silence it for up to a second; so a block is never split
    by less than ``gap_s`` = 1 s, however fast the turntable. Reads arrive at random
    (slotted ALOHA), so gaps between reads are near-exponential: with a tag's rate lambda
    (median gap ln2/lambda) one of N ~ 400 gaps exceeds x with probability N e^(-lambda x),
    below 1 % for x > 10.6/lambda = 15 median gaps; so neither is a block split by less
    than ``gap_median_factor`` = 15 of the tag's own median gaps.

    ``window_deg``: half-width of the interception window; 15 deg equals the paper's ±5 s
    at 3 deg/s and keeps the top of a 65–70 deg beam, where a parabola fits the lobe.

    ``wavelet``/``level``/``threshold``/``threshold_rule``: Donoho–Johnstone wavelet
    shrinkage (IEEE Trans. Inf. Theory 41(3), 1995): noise sigma from the median absolute
    deviation of the finest details; the ``universal`` threshold sigma*sqrt(2 ln N) (the
    default: with high probability it removes all the noise, keeping the curve smooth for
    the parabola) or the ``minimax`` one (Biometrika 81(3), 1994; sigma*(0.3936 + 0.1829
    log2 N), gentler); ``soft`` thresholding. ``sym4`` is the
    near-symmetric Daubechies family, so smoothing does not shift the peak; level 3 (capped
    by the data length) removes read-to-read jitter but not the lobe's shape.
    """

    gap_deg: float = 5.0
    gap_s: float = 1.0
    gap_median_factor: float = 15.0
    window_deg: float = 15.0
    wavelet: str = "sym4"
    level: int = 3
    threshold: str = "soft"
    threshold_rule: str = "universal"
    min_reads: int = 5

    @classmethod
    def coerce(cls, value: PeakParams | dict) -> PeakParams:
        """Options given as a dict (JSON, command line) become `PeakParams`."""
        return cls(**value) if isinstance(value, dict) else value


@dataclass(frozen=True)
class PeakFit:
    """The outcome of `fit_peak` for one tag in one spin.

    Times ``t_s`` of the kept reads are on the capture clock, except that for a 360-degree
    spin whose lobe straddles the start, reads before the cut are moved one turn later
    (``turn_s`` added); ``peak_t_s`` is mapped back into the spin.
    """

    peak_t_s: float | None
    peak_rssi_dbm: float | None
    coeffs: tuple[float, float, float] | None  # a, b, c of Eq. 5 in (t - t_ref)
    t_ref_s: float
    window_s: tuple[float, float]
    t_s: np.ndarray  # all reads of the tag in the spin (unwrapped)
    rssi_dbm: np.ndarray
    block: np.ndarray  # bool mask over t_s: the main block
    kept: np.ndarray  # bool mask over t_s: inside the window (subset of block)
    denoised_dbm: np.ndarray  # over the kept reads
    turn_s: float  # 0 unless reads were moved one turn
    flag: str | None = None
    reason: str | None = None

    def curve(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted parabola at (unwrapped) times ``t_s``."""
        a, b, c = self.coeffs
        x = np.asarray(t_s) - self.t_ref_s
        return a * x * x + b * x + c


def unwrap_full_turn(t_s: np.ndarray, spin: Spin, rssi_dbm: np.ndarray | None = None,
                     gap_s: float = math.inf) -> tuple[np.ndarray, float]:
    """Make a 360-degree spin's reads contiguous: cut the circle where no lobe is.

    The cut goes in the largest gap between reads. A tag read all the way round (every
    gap shorter than ``gap_s``: back lobe and reflections fill the circle) has no such
    gap; it is then cut half a turn from its strongest read, so the lobe stays whole.
    Returns the times with those before the cut moved one turn later, and the shift
    applied (0 when the cut falls at the spin's own start/end). Not in the paper, whose
    tags never straddle the start; needed in the world frame.
    """
    if not spin.is_full_turn or t_s.size < 2:
        return t_s, 0.0
    turn = spin.duration_s
    gaps = np.diff(t_s)
    wrap_gap = (t_s[0] + turn) - t_s[-1]
    k = int(np.argmax(gaps))
    if max(gaps[k], wrap_gap) < gap_s and rssi_dbm is not None:
        top = t_s[rssi_dbm == rssi_dbm.max()]
        phase = 2 * np.pi * (top - spin.t_start_s) / turn
        centre = spin.t_start_s + turn * (np.angle(np.mean(np.exp(1j * phase))) % (2 * np.pi)) / (2 * np.pi)
        cut = centre + turn / 2 if centre + turn / 2 < spin.t_end_s else centre - turn / 2
        shifted = np.where(t_s < cut, t_s + turn, t_s)
        return shifted, (turn if np.any(t_s < cut) else 0.0)
    if gaps[k] <= wrap_gap:
        return t_s, 0.0
    shifted = t_s.copy()
    shifted[: k + 1] += turn
    return shifted, turn


def main_block(t_s: np.ndarray, gap_s: float) -> np.ndarray:
    """§5.2, Fig. 9a->b: split at gaps wider than ``gap_s``; mask of the largest block."""
    mask = np.zeros(t_s.size, dtype=bool)
    if t_s.size == 0:
        return mask
    order = np.argsort(t_s, kind="stable")
    cuts = np.flatnonzero(np.diff(t_s[order]) > gap_s) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [t_s.size]])
    k = int(np.argmax(ends - starts))
    mask[order[starts[k]:ends[k]]] = True
    return mask


def intercept_window(t_s: np.ndarray, rssi_dbm: np.ndarray, half_width_s: float
                     ) -> tuple[np.ndarray, tuple[float, float]]:
    """§5.2, Fig. 9c: keep reads within ``half_width_s`` of the maximum RSSI's time.

    RSSI comes in 0.5 dB steps, so the maximum is often shared by several reads; the
    window is centred on the median time of those reads rather than on the first of them.
    """
    centre = float(np.median(t_s[rssi_dbm == rssi_dbm.max()]))
    lo, hi = centre - half_width_s, centre + half_width_s
    return (t_s >= lo) & (t_s <= hi), (lo, hi)


def wavelet_denoise(rssi_dbm: np.ndarray, wavelet: str = "sym4", level: int = 3,
                    threshold: str = "soft", rule: str = "universal") -> np.ndarray:
    """§5.2, Fig. 10: 1-D discrete wavelet denoising with PyWavelets.

    Decompose to ``level`` (capped by the length), estimate the noise from the finest
    detail coefficients (MAD / 0.6745), shrink every detail level with the ``universal``
    threshold sigma*sqrt(2 ln N) or the ``minimax`` one, and reconstruct. Noise-free input
    comes back unchanged.
    """
    y = np.asarray(rssi_dbm, dtype=float)
    w = pywt.Wavelet(wavelet)
    level = min(level, pywt.dwt_max_level(y.size, w.dec_len))
    if level < 1:
        return y.copy()
    coeffs = pywt.wavedec(y, w, mode="symmetric", level=level)
    sigma = np.median(np.abs(coeffs[-1])) / 0.6745
    if rule == "universal":
        lam = sigma * math.sqrt(2.0 * math.log(y.size))
    elif rule == "minimax":
        lam = sigma * (0.3936 + 0.1829 * math.log2(y.size)) if y.size > 32 else 0.0
    else:
        raise ValueError(f"threshold rule must be 'universal' or 'minimax', not {rule!r}")
    coeffs[1:] = [pywt.threshold(c, lam, mode=threshold) for c in coeffs[1:]]
    return pywt.waverec(coeffs, w, mode="symmetric")[: y.size]


def fit_quadratic(t_s: np.ndarray, rssi_dbm: np.ndarray) -> tuple[float, float, float]:
    """Eq. 5–7: least-squares parabola P_t = a t^2 + b t + c.

    Solves the normal equations of Eq. 7 (dQ/da = dQ/db = dQ/dc = 0). Pass times relative
    to a reference near the data (as `fit_peak` does) to keep them well conditioned.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(rssi_dbm, dtype=float)
    s = [np.sum(t**k) for k in range(5)]
    normal = np.array([[s[4], s[3], s[2]], [s[3], s[2], s[1]], [s[2], s[1], s[0]]])
    rhs = np.array([np.sum(y * t * t), np.sum(y * t), np.sum(y)])
    a, b, c = np.linalg.solve(normal, rhs)
    return float(a), float(b), float(c)


def quadratic_vertex(a: float, b: float, c: float) -> tuple[float, float]:
    """The extreme of Eq. 5: t* = -b / 2a, P* = c - b^2 / 4a (a maximum when a < 0)."""
    t_peak = -b / (2.0 * a)
    return t_peak, c - b * b / (4.0 * a)


def block_gap_s(spin: Spin, params: PeakParams, t_s: np.ndarray | None = None) -> float:
    """The gap that splits blocks in ``spin``: ``gap_deg`` of rotation, at least ``gap_s``
    and (given the tag's sorted read times ``t_s``) ``gap_median_factor`` median gaps."""
    gap = max(params.gap_deg / math.degrees(spin.rate_rad_s), params.gap_s)
    if t_s is not None and t_s.size > 2:
        gap = max(gap, params.gap_median_factor * float(np.median(np.diff(t_s))))
    return gap


def fit_peak(t_s: np.ndarray, rssi_dbm: np.ndarray, spin: Spin,
             params: PeakParams = PeakParams()) -> PeakFit:
    """Run §5.2 on one tag's reads in one spin (times sorted, inside the spin)."""
    t_s = np.asarray(t_s, dtype=float)
    rssi_dbm = np.asarray(rssi_dbm, dtype=float)
    rate_deg_s = math.degrees(spin.rate_rad_s)
    gap_s = block_gap_s(spin, params, t_s)
    t_u, turn = unwrap_full_turn(t_s, spin, rssi_dbm, gap_s)
    empty = np.zeros(t_s.size, dtype=bool)

    def failed(flag, reason, block=empty, kept=empty, window=(math.nan, math.nan)):
        return PeakFit(None, None, None, 0.0, window, t_u, rssi_dbm, block, kept,
                       np.empty(0), turn, flag, reason)

    if t_s.size < params.min_reads:
        return failed("too_few_reads", f"{t_s.size} reads (need {params.min_reads})")
    block = main_block(t_u, gap_s)
    kept, window = intercept_window(t_u, np.where(block, rssi_dbm, -np.inf),
                                    params.window_deg / rate_deg_s)
    kept &= block
    n = int(kept.sum())
    if n < params.min_reads:
        return failed("too_few_reads", f"{n} reads in the window around the maximum "
                      f"(need {params.min_reads})", block, kept, window)
    order = np.argsort(t_u[kept], kind="stable")
    tk = t_u[kept][order]
    yk = wavelet_denoise(rssi_dbm[kept][order], params.wavelet, params.level, params.threshold,
                         params.threshold_rule)
    t_ref = float(np.mean(tk))
    if np.unique(tk).size < 3:  # a parabola needs three distinct times (coarse clocks)
        return failed("fit_failed", f"the window's reads have {np.unique(tk).size} distinct "
                      "timestamp(s); a parabola needs 3", block, kept, window)
    try:
        a, b, c = fit_quadratic(tk - t_ref, yk)
    except np.linalg.LinAlgError:
        return failed("fit_failed", "the least-squares system is singular", block, kept, window)
    if not a < 0:
        return PeakFit(None, None, (a, b, c), t_ref, window, t_u, rssi_dbm, block, kept, yk,
                       turn, "no_peak", f"the fitted parabola opens upward (a={a:.3g} dB/s^2)")
    x_peak, p_peak = quadratic_vertex(a, b, c)
    t_peak = t_ref + x_peak
    if not tk[0] <= t_peak <= tk[-1]:
        return PeakFit(None, None, (a, b, c), t_ref, window, t_u, rssi_dbm, block, kept, yk,
                       turn, "no_peak", f"the fitted vertex ({t_peak:.2f} s) lies outside the "
                       f"reads it was fitted to ({tk[0]:.2f}-{tk[-1]:.2f} s)")
    if t_peak > spin.t_end_s:
        t_peak -= spin.duration_s
    return PeakFit(t_peak, p_peak, (a, b, c), t_ref, window, t_u, rssi_dbm, block, kept, yk,
                   turn)
