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

Where a step of the paper fails on a lobe that was read, `fit_peak` does not give up; the
paper's result is kept wherever its own step succeeds, and each rescue is noted on the fit
(``PeakFit.notes``) so reports can tell them apart:

- ``double_lobe`` (`choose_lobe`): the segmentation found another block with a stronger
  smoothed RSSI than the largest one (the largest being a back lobe or a reflection read
  more often), or one nearly as strong; the strongest is kept, since the main lobe is the
  pattern's maximum by at least the skirt and front-to-back levels;
- ``peak_refit`` (`refit_window`): the vertex fell outside the window's reads (re-centre
  the window on it), or the parabola opened upward or had too few reads (widen the
  window), and a bounded number of refits found a maximum;
- ``peak_fallback`` (`lobe_centre`): no refit did; the lobe's centre is taken from the
  wavelet-denoised curve of the whole lobe: a parabola through its top ``fallback_drop_db``,
  or the middle of that region.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pywt

from .robust import median, median_rows
from .rotation import wrap_pi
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
    than ``gap_median_factor`` = 15 of the tag's own median gaps, measured among its reads
    within ``gap_top_db`` of its strongest (the main lobe's rate, `block_gap_s`).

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

    Rescues (module docstring; ``rescue=False`` runs the paper's steps alone): up to
    ``max_refits`` refits, each re-centring the window on the vertex or widening it by
    ``widen_factor``, never beyond ``max_window_deg`` (about the main lobe's two-way
    half-power half-width, past which a parabola no longer describes the lobe); the
    fallback's region is the top ``fallback_drop_db`` of the denoised lobe (its two-way
    half-power part). Every block with ``min_reads`` reads is a candidate lobe (in a
    dense array the main lobe, where every tag shares the reader, can have a tenth of the
    reads of the back lobe, where the tag is alone); the strongest is kept, joined with
    neighbouring blocks less than ``rejoin_deg`` of rotation away (fades within one
    lobe), and a runner-up within ``double_lobe_db`` of it is reported as ambiguous.
    """

    gap_deg: float = 5.0
    gap_s: float = 1.0
    gap_median_factor: float = 15.0
    gap_top_db: float = 10.0
    window_deg: float = 15.0
    wavelet: str = "sym4"
    level: int = 3
    threshold: str = "soft"
    threshold_rule: str = "universal"
    min_reads: int = 5
    rescue: bool = True
    max_refits: int = 4
    widen_factor: float = 1.5
    max_window_deg: float = 45.0
    fallback_drop_db: float = 3.0
    rejoin_deg: float = 10.0
    double_lobe_db: float = 3.0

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
    flag: str | None = None  # why there is no peak (None: there is one)
    reason: str | None = None
    notes: tuple[tuple[str, str], ...] = ()  # (flag, reason) of each rescue that was used

    def curve(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted parabola at (unwrapped) times ``t_s``."""
        a, b, c = self.coeffs
        x = np.asarray(t_s) - self.t_ref_s
        return a * x * x + b * x + c


def unwrap_full_turn(t_s: np.ndarray, spin: Spin, rssi_dbm: np.ndarray | None = None,
                     gap_s: float = math.inf) -> tuple[np.ndarray, float]:
    """Make a 360-degree spin's reads contiguous: cut the circle where no lobe is.

    The cut goes in the largest gap between reads. Given the RSSI, only gaps more than a
    quarter turn from the strongest reads count: in a dense array the main lobe, where
    every tag shares the reader's rate, can hold the largest gap of a tag read all round.
    A tag read all the way round (every such gap shorter than ``gap_s``: back lobe and
    reflections fill the circle) has no gap to cut in; it is then cut half a turn from its
    strongest reads, so the lobe stays whole. Returns the times with those before the cut
    moved one turn later, and the shift applied (0 when the cut falls at the spin's own
    start/end). Not in the paper, whose tags never straddle the start; needed in the
    world frame.
    """
    if not spin.is_full_turn or t_s.size < 2:
        return t_s, 0.0
    if rssi_dbm is None:
        gaps = np.append(np.diff(t_s), (t_s[0] + spin.duration_s) - t_s[-1])  # the last one wraps
        return _cut_after(t_s, int(np.argmax(gaps)), spin.duration_s)
    return unwrap_full_turns([(t_s, rssi_dbm)], spin, [gap_s])[0]


def _cut_after(t_s: np.ndarray, k: int, turn_s: float) -> tuple[np.ndarray, float]:
    """The reads up to gap ``k`` moved one turn later, and the shift; none when ``k`` is the
    gap that wraps (the cut falls at the spin's own start/end)."""
    if k == t_s.size - 1:
        return t_s, 0.0
    shifted = t_s.copy()
    shifted[: k + 1] += turn_s
    return shifted, turn_s


#: Padded elements (tags x reads) per batch of `unwrap_full_turns`: its temporaries (the
#: running median's windows, the phases) stay near 60 MB however large the capture.
_UNWRAP_BATCH_ELEMENTS = 1_000_000


def unwrap_full_turns(tags: list[tuple[np.ndarray, np.ndarray]], spin: Spin, gaps_s: list[float]
                      ) -> list[tuple[np.ndarray, float]]:
    """`unwrap_full_turn` of many tags of one spin, given their RSSI: (times, RSSI) and the
    block gap of each, computed on padded arrays, in batches of similar length."""
    if not spin.is_full_turn:
        return [(np.asarray(t, dtype=float), 0.0) for t, _ in tags]
    order = sorted(range(len(tags)), key=lambda i: np.asarray(tags[i][0]).size)
    out: list[tuple[np.ndarray, float] | None] = [None] * len(tags)
    start = 0
    while start < len(order):
        stop = start + 1
        while stop < len(order) and (stop - start + 1) * np.asarray(tags[order[stop]][0]).size \
                <= _UNWRAP_BATCH_ELEMENTS:
            stop += 1
        batch = order[start:stop]
        for i, got in zip(batch, _unwrap_batch([tags[i] for i in batch], spin, [gaps_s[i] for i in batch]),
                          strict=True):
            out[i] = got
        start = stop
    return out


def _unwrap_batch(tags: list[tuple[np.ndarray, np.ndarray]], spin: Spin, gaps_s: list[float]
                  ) -> list[tuple[np.ndarray, float]]:
    """`unwrap_full_turns` of one batch, all at once."""
    out: list[tuple[np.ndarray, float] | None] = [None] * len(tags)
    rows = []
    for i, (t, _) in enumerate(tags):
        if np.asarray(t).size < 2:
            out[i] = (t, 0.0)
        else:
            rows.append(i)
    if not rows:
        return out
    turn, t0 = spin.duration_s, spin.t_start_s
    n = np.array([tags[i][0].size for i in rows])
    width = int(n.max())
    valid = np.arange(width)[None, :] < n[:, None]
    T = np.zeros((len(rows), width))
    Y = np.zeros((len(rows), width + 4))  # the RSSI, edge-padded for the 5-point running median
    for j, i in enumerate(rows):
        t, r = tags[i]
        T[j, : t.size] = t
        Y[j, 2: 2 + r.size], Y[j, :2], Y[j, 2 + r.size:] = r, r[0], r[-1]
    last = T[np.arange(len(rows)), n - 1]
    G = np.full(T.shape, -np.inf)
    G[:, :-1] = np.where(valid[:, 1:], np.diff(T, axis=1), -np.inf)
    G[np.arange(len(rows)), n - 1] = (T[:, 0] + turn) - last  # the last gap wraps
    med = np.sort(np.lib.stride_tricks.sliding_window_view(Y, 5, axis=1), axis=2)[:, :width, 2]
    y = np.where((n >= 5)[:, None], med, Y[:, 2: 2 + width])
    y = np.where(valid, y, -np.inf)
    top = valid & (y == y.max(axis=1)[:, None])
    z = np.sum(np.where(top, np.exp(1j * (2 * np.pi * (T - t0) / turn)), 0), axis=1) / top.sum(axis=1)
    centre = t0 + turn * (np.angle(z) % (2 * np.pi)) / (2 * np.pi)
    mid = T + np.where(valid, G, 0.0) / 2
    far = valid & (np.abs(wrap_pi(2 * np.pi * (mid - centre[:, None]) / turn)) > np.pi / 2)
    gap = np.array([gaps_s[i] for i in rows])
    cuttable = np.any(far & (G >= gap[:, None]), axis=1)
    k = np.argmax(np.where(far, G, -np.inf), axis=1)
    for j, i in enumerate(rows):
        t = tags[i][0]
        if not cuttable[j]:
            c = centre[j]
            cut = c + turn / 2 if c + turn / 2 < spin.t_end_s else c - turn / 2
            before = t < cut
            out[i] = (np.where(before, t + turn, t), turn if before.any() else 0.0)
        else:
            out[i] = _cut_after(t, int(k[j]), turn)
    return out


def split_blocks(t_s: np.ndarray, gap_s: float) -> list[np.ndarray]:
    """§5.2, Fig. 9a: the blocks between gaps wider than ``gap_s``, as masks over ``t_s``,
    in time order."""
    if t_s.size == 0:
        return []
    order = np.argsort(t_s, kind="stable")
    cuts = np.flatnonzero(np.diff(t_s[order]) > gap_s) + 1
    out = []
    for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [t_s.size]]), strict=True):
        mask = np.zeros(t_s.size, dtype=bool)
        mask[order[a:b]] = True
        out.append(mask)
    return out


def main_block(t_s: np.ndarray, gap_s: float) -> np.ndarray:
    """§5.2, Fig. 9a->b: split at gaps wider than ``gap_s``; mask of the largest block."""
    blocks = split_blocks(t_s, gap_s)
    if not blocks:
        return np.zeros(t_s.size, dtype=bool)
    return blocks[int(np.argmax([b.sum() for b in blocks]))]


def lobe_strength_dbm(t_s: np.ndarray, rssi_dbm: np.ndarray) -> float:
    """A block's peak RSSI, robust to a stray read: the maximum of a 5-read running median
    in time order (the whole block's median when it has fewer reads)."""
    y = rssi_dbm[np.argsort(t_s, kind="stable")]
    if y.size < 5:
        return median(y)
    return float(np.max(running_median5(y)))


def running_median5(y: np.ndarray) -> np.ndarray:
    """The median of each 5 consecutive values (sorting rows of 5 beats np.median's
    general machinery several times over)."""
    return np.sort(np.lib.stride_tricks.sliding_window_view(y, 5), axis=1)[:, 2]


def choose_lobe(t_s: np.ndarray, rssi_dbm: np.ndarray, blocks: list[np.ndarray],
                params: PeakParams, rate_deg_s: float) -> tuple[np.ndarray, tuple[str, str] | None]:
    """Of the blocks (in time order), the main lobe, and a ``double_lobe`` note when there
    is doubt.

    The paper keeps the largest block. A back lobe (behind the antenna, where the
    pattern rises again above the skirt) or a strong reflection can give a block as large
    or larger; every block of ``min_reads`` reads is a candidate, and the one with the
    strongest smoothed RSSI is kept (the main lobe is the pattern's maximum), joined with
    its neighbours less than ``rejoin_deg`` away. The note says so when that is not the
    largest block, or when the runner-up is within ``double_lobe_db`` of it."""
    sizes = np.array([b.sum() for b in blocks])
    largest = int(np.argmax(sizes))
    cands = [k for k in range(len(blocks)) if sizes[k] >= params.min_reads]
    if len(cands) < 2:
        return blocks[largest], None
    strength = {k: lobe_strength_dbm(t_s[blocks[k]], rssi_dbm[blocks[k]]) for k in cands}
    ranked = sorted(cands, key=lambda k: -strength[k])
    best, runner = ranked[0], ranked[1]
    gap_db = strength[best] - strength[runner]

    def when(k: int) -> str:
        t = t_s[blocks[k]]
        return f"{t.min():.1f}-{t.max():.1f} s ({sizes[k]} reads, {strength[k]:.1f} dBm)"

    if best != largest:
        lobe, lo, hi = blocks[best].copy(), best, best
        near = params.rejoin_deg / rate_deg_s
        while lo > 0 and t_s[blocks[lo]].min() - t_s[blocks[lo - 1]].max() < near:
            lo -= 1
            lobe |= blocks[lo]
        while hi < len(blocks) - 1 and t_s[blocks[hi + 1]].min() - t_s[blocks[hi]].max() < near:
            hi += 1
            lobe |= blocks[hi]
        joined = f", joined with {hi - lo} neighbouring block(s) within {params.rejoin_deg:g} deg" \
            if hi > lo else ""
        return lobe, ("double_lobe", f"kept the strongest lobe {when(best)}{joined} over the larger "
                      f"{when(largest)}, {gap_db:.1f} dB weaker: a back lobe or reflection")
    if gap_db < params.double_lobe_db:
        return blocks[best], ("double_lobe", f"kept {when(best)}; a second lobe {when(runner)} is "
                              f"only {gap_db:.1f} dB weaker")
    return blocks[best], None


def intercept_window(t_s: np.ndarray, rssi_dbm: np.ndarray, half_width_s: float
                     ) -> tuple[np.ndarray, tuple[float, float]]:
    """§5.2, Fig. 9c: keep reads within ``half_width_s`` of the maximum RSSI's time.

    RSSI comes in 0.5 dB steps, so the maximum is often shared by several reads; the
    window is centred on the median time of those reads rather than on the first of them.
    """
    centre = median(t_s[rssi_dbm == rssi_dbm.max()])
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
    return wavelet_denoise_rows(y[None, :], wavelet, level, threshold, rule)[0]


def wavelet_denoise_rows(rssi_dbm: np.ndarray, wavelet: str = "sym4", level: int = 3,
                         threshold: str = "soft", rule: str = "universal") -> np.ndarray:
    """`wavelet_denoise` of each row of ``rssi_dbm`` (rows of one length), each with its own
    noise estimate and threshold: PyWavelets along the last axis, row by row the same numbers."""
    y = np.asarray(rssi_dbm, dtype=float)
    n = y.shape[1]
    w = pywt.Wavelet(wavelet)
    level = min(level, pywt.dwt_max_level(n, w.dec_len))
    if level < 1:
        return y.copy()
    coeffs = pywt.wavedec(y, w, mode="symmetric", level=level, axis=-1)
    sigma = median_rows(np.abs(coeffs[-1])) / 0.6745
    if rule == "universal":
        lam = sigma * math.sqrt(2.0 * math.log(n))
    elif rule == "minimax":
        lam = sigma * (0.3936 + 0.1829 * math.log2(n)) if n > 32 else np.zeros_like(sigma)
    else:
        raise ValueError(f"threshold rule must be 'universal' or 'minimax', not {rule!r}")
    coeffs[1:] = [pywt.threshold(c, lam[:, None], mode=threshold) for c in coeffs[1:]]
    return pywt.waverec(coeffs, w, mode="symmetric", axis=-1)[:, :n]


def fit_quadratic(t_s: np.ndarray, rssi_dbm: np.ndarray) -> tuple[float, float, float]:
    """Eq. 5–7: least-squares parabola P_t = a t^2 + b t + c.

    Solves the normal equations of Eq. 7 (dQ/da = dQ/db = dQ/dc = 0). Pass times relative
    to a reference near the data (as `fit_peak` does) to keep them well conditioned.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(rssi_dbm, dtype=float)
    a, b, c = fit_quadratic_rows(t[None, :], y[None, :])[0]
    return float(a), float(b), float(c)


def fit_quadratic_rows(t_s: np.ndarray, rssi_dbm: np.ndarray) -> np.ndarray:
    """`fit_quadratic` of each row (rows of one length): (a, b, c) per row. Raises
    LinAlgError when any row's system is singular."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(rssi_dbm, dtype=float)
    s = [np.sum(t**k, axis=1) for k in range(5)]
    normal = np.stack([np.stack([s[4], s[3], s[2]], -1), np.stack([s[3], s[2], s[1]], -1),
                       np.stack([s[2], s[1], s[0]], -1)], -2)
    rhs = np.stack([np.sum(y * t * t, axis=1), np.sum(y * t, axis=1), np.sum(y, axis=1)], -1)
    return np.linalg.solve(normal, rhs[..., None])[..., 0]


def quadratic_vertex(a: float, b: float, c: float) -> tuple[float, float]:
    """The extreme of Eq. 5: t* = -b / 2a, P* = c - b^2 / 4a (a maximum when a < 0)."""
    t_peak = -b / (2.0 * a)
    return t_peak, c - b * b / (4.0 * a)


def block_gap_s(spin: Spin, params: PeakParams, t_s: np.ndarray | None = None,
                rssi_dbm: np.ndarray | None = None) -> float:
    """The gap that splits blocks in ``spin``: ``gap_deg`` of rotation, at least ``gap_s``
    and (given the tag's sorted read times ``t_s``) ``gap_median_factor`` median gaps.

    The median is taken where it matters, among the reads within ``gap_top_db`` of the
    strongest (given ``rssi_dbm``): in the main lobe every tag in the beam is powered and
    shares the reader's rate, so a tag there is read several times more slowly than from
    behind, where it may be the only one powered."""
    gap = max(params.gap_deg / math.degrees(spin.rate_rad_s), params.gap_s)
    if t_s is not None and t_s.size > 2:
        top = t_s if rssi_dbm is None else t_s[rssi_dbm >= rssi_dbm.max() - params.gap_top_db]
        if top.size < 3:
            top = t_s
        gap = max(gap, params.gap_median_factor * median(np.diff(top)))
    return gap


@dataclass(frozen=True)
class _Try:
    """One parabola fit on a window of a lobe (§5.2 Fig. 9c-11), successful or not."""

    kept: np.ndarray
    window_s: tuple[float, float]
    denoised_dbm: np.ndarray
    t_ref_s: float
    coeffs: tuple[float, float, float] | None
    peak_t_s: float | None = None  # unwrapped
    peak_rssi_dbm: float | None = None
    flag: str | None = None
    reason: str | None = None
    vertex_t_s: float | None = None  # where a failed fit put its vertex


def fit_window(t_u: np.ndarray, rssi_dbm: np.ndarray, lobe: np.ndarray, centre_s: float,
               half_width_s: float, params: PeakParams) -> _Try:
    """Fig. 9c-11 on the reads of ``lobe`` within ``half_width_s`` of ``centre_s``:
    wavelet denoising (Fig. 10), the Eq. 5-7 parabola and its vertex (Fig. 11), which must
    be a maximum inside the fitted reads."""
    return fit_windows([(t_u, rssi_dbm, lobe, centre_s, half_width_s)], params)[0]


def fit_windows(items: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, float]], params: PeakParams
                ) -> list[_Try]:
    """`fit_window` of many lobes, (t_u, RSSI, lobe, centre, half-width) each: the windows
    with as many reads denoised and fitted together, each with the same numbers and the
    same outcome as alone."""
    out: list[_Try | None] = [None] * len(items)
    by_size: dict[int, list] = {}
    for i, (t_u, rssi_dbm, lobe, centre_s, half_width_s) in enumerate(items):
        window = (centre_s - half_width_s, centre_s + half_width_s)
        kept = lobe & (t_u >= window[0]) & (t_u <= window[1])
        n = int(kept.sum())
        if n < params.min_reads:
            out[i] = _Try(kept, window, np.empty(0), 0.0, None, flag="too_few_reads",
                          reason=f"{n} reads in the window around the maximum (need {params.min_reads})")
            continue
        order = np.argsort(t_u[kept], kind="stable")
        by_size.setdefault(n, []).append((i, kept, window, t_u[kept][order], rssi_dbm[kept][order]))
    for group in by_size.values():
        tk = np.stack([g[3] for g in group])
        yk = wavelet_denoise_rows(np.stack([g[4] for g in group]), params.wavelet, params.level,
                                  params.threshold, params.threshold_rule)
        t_ref = np.mean(tk, axis=1)
        distinct = 1 + np.count_nonzero(np.diff(tk, axis=1) != 0, axis=1)
        fit = distinct >= 3
        coeffs = np.full((len(group), 3), np.nan)
        singular = np.zeros(len(group), dtype=bool)
        try:
            coeffs[fit] = fit_quadratic_rows(tk[fit] - t_ref[fit, None], yk[fit])
        except np.linalg.LinAlgError:  # (rare: find which, one at a time)
            for j in np.flatnonzero(fit):
                try:
                    coeffs[j] = fit_quadratic(tk[j] - t_ref[j], yk[j])
                except np.linalg.LinAlgError:
                    singular[j] = True
        for j, (i, kept, window, *_) in enumerate(group):
            out[i] = _window_outcome(kept, window, tk[j], yk[j], float(t_ref[j]), int(distinct[j]),
                                     None if singular[j] else tuple(float(v) for v in coeffs[j]))
    return out


def _window_outcome(kept: np.ndarray, window: tuple[float, float], tk: np.ndarray, yk: np.ndarray,
                    t_ref: float, distinct: int, coeffs: tuple[float, float, float] | None) -> _Try:
    """`fit_window`'s verdict on a window's parabola (``coeffs`` None: the system was singular)."""
    if distinct < 3:  # a parabola needs three distinct times (coarse clocks)
        return _Try(kept, window, yk, t_ref, None, flag="fit_failed", reason=f"the window's reads "
                    f"have {distinct} distinct timestamp(s); a parabola needs 3")
    if coeffs is None:
        return _Try(kept, window, yk, t_ref, None, flag="fit_failed",
                    reason="the least-squares system is singular")
    a, b, c = coeffs
    if not a < 0:
        return _Try(kept, window, yk, t_ref, (a, b, c), flag="no_peak",
                    reason=f"the fitted parabola opens upward (a={a:.3g} dB/s^2)")
    x_peak, p_peak = quadratic_vertex(a, b, c)
    t_peak = t_ref + x_peak
    if not tk[0] <= t_peak <= tk[-1]:
        return _Try(kept, window, yk, t_ref, (a, b, c), flag="no_peak", vertex_t_s=t_peak,
                    reason=f"the fitted vertex ({t_peak:.2f} s) lies outside the reads it was "
                    f"fitted to ({tk[0]:.2f}-{tk[-1]:.2f} s)")
    return _Try(kept, window, yk, t_ref, (a, b, c), t_peak, p_peak)


def refit_window(t_u: np.ndarray, rssi_dbm: np.ndarray, lobe: np.ndarray, first: _Try,
                 half_width_s: float, rate_deg_s: float, params: PeakParams
                 ) -> tuple[_Try, str] | None:
    """Rescue of a failed Fig. 9c-11 fit: re-centre the window towards a vertex that fell
    outside it (by at most its half-width: a nearly flat parabola can put its vertex
    anywhere), widen a window whose parabola opened upward or had too few reads; at most
    ``max_refits`` times, the window never wider than ``max_window_deg``. A refit counts
    only if its peak is within ``fallback_drop_db`` of the lobe's strongest reads (a
    maximum found on a flank or in the skirt is not the lobe's). Returns the first
    successful fit and what was done, or None."""
    lo, hi = float(t_u[lobe].min()), float(t_u[lobe].max())
    widest = params.max_window_deg / rate_deg_s
    floor_dbm = lobe_strength_dbm(t_u[lobe], rssi_dbm[lobe]) - params.fallback_drop_db
    centre, hw, tried, steps = 0.5 * sum(first.window_s), half_width_s, first, []
    for _ in range(params.max_refits):
        moved = None if tried.vertex_t_s is None else float(
            np.clip(tried.vertex_t_s, max(lo, centre - hw), min(hi, centre + hw)))
        if moved is not None and abs(moved - centre) > 1e-9:
            towards = "on" if moved == tried.vertex_t_s else "towards"
            centre = moved
            steps.append(f"re-centred {towards} the vertex, at {centre:.2f} s")
        elif hw < widest:  # upward, too few reads, or a vertex pinned at the lobe's edge
            hw = min(hw * params.widen_factor, widest)
            steps.append(f"widened to ±{hw * rate_deg_s:.0f} deg")
        else:
            break
        tried = fit_window(t_u, rssi_dbm, lobe, centre, hw, params)
        if tried.flag is None and tried.peak_rssi_dbm >= floor_dbm:
            return tried, f"{first.reason}; " + ", then ".join(steps)
        if tried.flag is None:  # a maximum, but not the lobe's: widen from here
            tried = dataclasses.replace(tried, vertex_t_s=None)
    return None


def lobe_centre(t_u: np.ndarray, rssi_dbm: np.ndarray, lobe: np.ndarray, params: PeakParams
                ) -> tuple[_Try | None, str]:
    """Fallback: the lobe's centre from its wavelet-denoised curve (Fig. 10 over the whole
    lobe). A parabola through the contiguous region within ``fallback_drop_db`` of the
    curve's maximum gives the vertex; if it has no maximum inside the region, the middle
    of the region does. The curve must fall by ``fallback_drop_db`` on both sides of its
    maximum: a lobe cut off by the end of a sweep has no centre to find. Returns the fit
    and what was done, or None and why not."""
    idx = np.flatnonzero(lobe)
    order = idx[np.argsort(t_u[idx], kind="stable")]
    ts = t_u[order]
    if np.unique(ts).size < 3:
        return None, f"the lobe's reads have {np.unique(ts).size} distinct timestamp(s)"
    yd = wavelet_denoise(rssi_dbm[order], params.wavelet, params.level, params.threshold,
                         params.threshold_rule)
    top = int(np.argmax(yd))
    low = np.flatnonzero(yd < yd[top] - params.fallback_drop_db)
    if not (np.any(low < top) and np.any(low > top)):
        return None, (f"the denoised lobe does not fall {params.fallback_drop_db:g} dB on both sides "
                      f"of its maximum at {ts[top]:.2f} s: its centre was not read")
    a, b = int(low[low < top].max()) + 1, int(low[low > top].min())
    kept = np.zeros(t_u.size, dtype=bool)
    kept[order[a:b]] = True
    tr, yr = ts[a:b], yd[a:b]
    window = (float(tr[0]), float(tr[-1]))
    t_ref = float(np.mean(tr))
    if np.unique(tr).size >= 3:
        qa, qb, qc = fit_quadratic(tr - t_ref, yr)
        if qa < 0:
            x_peak, p_peak = quadratic_vertex(qa, qb, qc)
            if tr[0] <= t_ref + x_peak <= tr[-1]:
                return (_Try(kept, window, yr, t_ref, (qa, qb, qc), t_ref + x_peak, p_peak),
                        f"parabola through the denoised lobe's top {params.fallback_drop_db:g} dB "
                        f"({b - a} reads)")
    return (_Try(kept, window, yr, t_ref, None, 0.5 * (tr[0] + tr[-1]), float(yd[top])),
            f"middle of the denoised lobe's top {params.fallback_drop_db:g} dB ({b - a} reads)")


def fit_peak(t_s: np.ndarray, rssi_dbm: np.ndarray, spin: Spin,
             params: PeakParams = PeakParams()) -> PeakFit:
    """Run §5.2 on one tag's reads in one spin (times sorted, inside the spin), with the
    rescues of the module docstring where a step of the paper fails."""
    return fit_peaks([(t_s, rssi_dbm)], spin, params)[0]


@dataclass
class _Lobe:
    """A tag's reads of one spin made contiguous, its main lobe chosen and its Fig. 9c
    window placed: what `fit_window` runs on."""

    t_u: np.ndarray
    rssi_dbm: np.ndarray
    turn: float
    block: np.ndarray
    centre_s: float
    notes: list


def fit_peaks(tags: list[tuple[np.ndarray, np.ndarray]], spin: Spin, params: PeakParams = PeakParams()
              ) -> list[PeakFit]:
    """`fit_peak` of many tags of one spin: each lobe chosen and windowed on its own, the
    windows' wavelet denoising and parabolas (Fig. 10-11) computed together (`fit_windows`),
    the rescues one tag at a time. The same fits as one `fit_peak` each."""
    rate_deg_s = math.degrees(spin.rate_rad_s)
    half_width_s = params.window_deg / rate_deg_s
    out: list[PeakFit | _Lobe] = []
    tags = [(np.asarray(t_s, dtype=float), np.asarray(rssi_dbm, dtype=float)) for t_s, rssi_dbm in tags]
    gaps = [block_gap_s(spin, params, t_s, rssi_dbm) for t_s, rssi_dbm in tags]
    unwrapped = unwrap_full_turns(tags, spin, gaps)
    for (t_s, rssi_dbm), gap_s, (t_u, turn) in zip(tags, gaps, unwrapped, strict=True):
        if t_s.size < params.min_reads:
            empty = np.zeros(t_s.size, dtype=bool)
            out.append(PeakFit(None, None, None, 0.0, (math.nan, math.nan), t_u, rssi_dbm, empty, empty,
                               np.empty(0), turn, "too_few_reads",
                               f"{t_s.size} reads (need {params.min_reads})"))
            continue
        blocks = split_blocks(t_u, gap_s)
        notes: list[tuple[str, str]] = []
        if params.rescue:
            block, note = choose_lobe(t_u, rssi_dbm, blocks, params, rate_deg_s)
            notes += [note] if note else []
        else:
            block = blocks[int(np.argmax([b.sum() for b in blocks]))]
        _, window = intercept_window(t_u, np.where(block, rssi_dbm, -np.inf), half_width_s)
        out.append(_Lobe(t_u, rssi_dbm, turn, block, 0.5 * (window[0] + window[1]), notes))
    lobes = [k for k, o in enumerate(out) if isinstance(o, _Lobe)]
    tries = fit_windows([(out[k].t_u, out[k].rssi_dbm, out[k].block, out[k].centre_s, half_width_s)
                         for k in lobes], params)
    for k, got in zip(lobes, tries, strict=True):
        out[k] = _finish_peak(out[k], got, spin, half_width_s, rate_deg_s, params)
    return out


def _finish_peak(lobe: _Lobe, got: _Try, spin: Spin, half_width_s: float, rate_deg_s: float,
                 params: PeakParams) -> PeakFit:
    """A window's fit, rescued where it failed (`refit_window`, then `lobe_centre`), as a `PeakFit`."""
    t_u, rssi_dbm, block, notes = lobe.t_u, lobe.rssi_dbm, lobe.block, lobe.notes
    if got.flag is not None and params.rescue and block.sum() >= params.min_reads:
        rescued = refit_window(t_u, rssi_dbm, block, got, half_width_s, rate_deg_s, params)
        if rescued is not None:
            notes.append(("peak_refit", rescued[1]))
            got = rescued[0]
        else:
            centre, why = lobe_centre(t_u, rssi_dbm, block, params)
            if centre is not None:
                notes.append(("peak_fallback", f"{got.reason}; no refit found a maximum, so the {why}"))
                got = centre
            else:
                got = dataclasses.replace(got, reason=f"{got.reason}; no refit found a maximum and {why}")
    t_peak = got.peak_t_s
    if t_peak is not None and t_peak > spin.t_end_s:
        t_peak -= spin.duration_s
    return PeakFit(t_peak, got.peak_rssi_dbm, got.coeffs, got.t_ref_s, got.window_s, t_u, rssi_dbm,
                   block, got.kept, got.denoised_dbm, lobe.turn, got.flag, got.reason, tuple(notes))
