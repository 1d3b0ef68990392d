"""Range from the slope of phase across the hopping carriers, calibrated on the references.

A tag's phase on carrier f is ``4 pi f d / c + theta_reader(f) + theta_tag`` (Shen Eq. 2):
the reader's offset depends on the carrier (its synthesiser and cables), the tag's on the
tag. The steps, each a function:

1. `carrier_phases`: per carrier, the reads' phases with the reader's pi ambiguity undone
   read by read. Real readers report some reads pi off (Impinj, "Low Level User Data
   Support": "PI radians of ambiguity"; 7 % of a real R420's reads lie more than pi/2
   from their channel's mean, shared/facts/real-reader-data.md). The doubled phase 2 phi
   is blind to pi; its mean fixes the carrier's phase up to pi, each read is turned back
   by pi when it lies on the other side, and the side most reads are on wins.
2. `calibrate_carriers`: every reference's phases minus ``4 pi f d_r / c`` (its distance
   is known) leave ``theta_reader(f) + theta_r``; with the tag constants aligned, their
   circular mean is the reader's offset per carrier, and their disagreement on a carrier
   (multipath on a reference) down-weights that carrier.
3. `phase_range`: a target's phases minus those offsets lie on a line in f whose slope is
   ``4 pi d / c``. A coherent search over d on the doubled phases (no unwrapping, blind to
   any pi left) finds it, each carrier's pi branch is then set by the line, and an
   iteratively reweighted fit with Tukey's biweight refines it: a carrier that multipath
   bent off the line gets weight 0 and is reported as rejected. The standard error comes
   from the residuals, inflated for their correlation across neighbouring carriers, so it
   scales with the frequency spread actually read.

Multi-frequency phase ranging: Zhou & Griffin, "Accurate phase-based ranging measurements
for backscatter RFID tags", IEEE AWPL 11, 2012 (Wang's Eq. 13 is its two-carrier case);
Tukey's biweight: Beaton & Tukey, Technometrics 16(2), 1974.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .robust import masked_correlation_inflation, masked_mad_sigma

SPEED_OF_LIGHT_M_S = 299_792_458.0
#: Phase slope per metre and hertz of the round trip (rad / (Hz m)).
ROUND_TRIP_RAD_PER_HZ_M = 4 * math.pi / SPEED_OF_LIGHT_M_S
#: Tukey's biweight constant (95 % efficiency at the normal).
TUKEY_C = 4.685
#: Floor of one carrier's phase sd (rad): quantisation and the reader's own jitter.
CARRIER_SD_FLOOR_RAD = 0.03


def _wrap(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class CarrierPhases:
    """One tag's phase per carrier (sorted by frequency), the sd of that mean, reads per
    carrier, and how many reads had their pi ambiguity undone."""

    f_hz: np.ndarray
    phase_rad: np.ndarray
    sd_rad: np.ndarray
    reads: np.ndarray
    jumps: int = 0

    @property
    def carriers(self) -> int:
        return int(self.f_hz.size)


def carrier_phases(phase_rad: np.ndarray, channel_mhz: np.ndarray) -> CarrierPhases:
    """Step 1 of the module docstring: per-read pi undone, one phase per carrier."""
    ok = ~np.isnan(phase_rad) & ~np.isnan(channel_mhz)
    ph, ch = np.asarray(phase_rad)[ok], np.asarray(channel_mhz)[ok]
    carriers, code = np.unique(ch, return_inverse=True)
    n = np.bincount(code, minlength=carriers.size).astype(float)
    z2 = np.zeros(carriers.size, dtype=complex)
    np.add.at(z2, code, np.exp(2j * ph))
    half = np.angle(z2) / 2  # the carrier's phase up to pi
    jumped = np.abs(_wrap(ph - half[code])) > np.pi / 2
    flips = np.bincount(code, weights=jumped.astype(float), minlength=carriers.size)
    half = np.where(flips > n / 2, half + np.pi, half)  # most reads are on the true side
    jumped = np.abs(_wrap(ph - half[code])) > np.pi / 2
    fixed = np.where(jumped, ph - np.pi, ph)
    z = np.zeros(carriers.size, dtype=complex)
    np.add.at(z, code, np.exp(1j * fixed))
    mean = np.angle(z)
    dev = _wrap(fixed - mean[code])
    var = np.bincount(code, weights=dev * dev, minlength=carriers.size) / np.maximum(n - 1, 1)
    # one read: its sd is the reader's, taken from the tag's other carriers
    pooled = float(np.sum(dev * dev) / max(float(np.sum(n - 1)), 1.0)) if np.any(n > 1) else 0.1 ** 2
    var = np.where(n > 1, var, pooled)
    sd = np.sqrt(np.maximum(var, CARRIER_SD_FLOOR_RAD ** 2) / n)
    return CarrierPhases(carriers * 1e6, mean, sd, n.astype(int), int(jumped.sum()))


@dataclass
class CarrierOffsets:
    """The reader's phase offset per carrier (Hz -> rad, up to one common constant), the sd
    of each, and the references each rests on; ``common`` True when no reference was
    available and the reader is assumed to have one offset for all carriers."""

    f_hz: np.ndarray
    offset_rad: np.ndarray
    sd_rad: np.ndarray
    references: np.ndarray
    common: bool = False

    @classmethod
    def assume_common(cls) -> CarrierOffsets:
        return cls(np.empty(0), np.empty(0), np.empty(0), np.empty(0, dtype=int), True)

    def lookup(self, f_hz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Offsets and sds at ``f_hz``, and a mask of the carriers that have one."""
        if self.common:
            return np.zeros(f_hz.size), np.zeros(f_hz.size), np.ones(f_hz.size, dtype=bool)
        idx = np.searchsorted(self.f_hz, f_hz)
        idx = np.clip(idx, 0, max(self.f_hz.size - 1, 0))
        have = (self.f_hz.size > 0) & (np.abs(self.f_hz[idx] - f_hz) < 1.0) if self.f_hz.size else \
            np.zeros(f_hz.size, dtype=bool)
        return (np.where(have, self.offset_rad[idx] if self.f_hz.size else 0.0, 0.0),
                np.where(have, self.sd_rad[idx] if self.f_hz.size else 0.0, 0.0), have)


def calibrate_carriers(references: list[tuple[CarrierPhases, float]]) -> CarrierOffsets | None:
    """Step 2 of the module docstring, from (phases, known distance) per reference.

    ``u_r(f) = phi_r(f) - 4 pi f d_r / c = theta(f) + theta_r``: the tag constants theta_r
    and the offsets theta(f) are found by alternating circular means (three rounds), each
    carrier's sd from its references' spread about the fit (or, on one reference, its own
    sd). None without any reference phase."""
    refs = [(cp, d) for cp, d in references if cp.carriers > 0]
    if not refs:
        return None
    f_all = np.unique(np.concatenate([cp.f_hz for cp, _ in refs]))
    m = len(refs)
    U = np.full((m, f_all.size), np.nan)
    S = np.full((m, f_all.size), np.nan)
    for i, (cp, d) in enumerate(refs):
        j = np.searchsorted(f_all, cp.f_hz)
        U[i, j] = _wrap(cp.phase_rad - ROUND_TRIP_RAD_PER_HZ_M * cp.f_hz * d)
        S[i, j] = cp.sd_rad
    have = ~np.isnan(U)
    Z = np.where(have, np.exp(1j * np.nan_to_num(U)), 0)
    const = np.zeros(m)
    for _ in range(3):
        theta = np.angle(np.sum(Z * np.exp(-1j * const)[:, None], axis=0))
        const = np.angle(np.sum(Z * np.exp(-1j * theta)[None, :], axis=1))
    dev = np.where(have, _wrap(U - theta[None, :] - const[:, None]), np.nan)
    n = have.sum(axis=0)
    own = np.sqrt(np.nanmean(np.where(have, S * S, np.nan), axis=0) / np.maximum(n, 1))
    spread = np.sqrt(np.nansum(dev * dev, axis=0) / np.maximum(n - 1, 1) / np.maximum(n, 1))
    sd = np.where(n > 1, np.maximum(own, spread), own)
    return CarrierOffsets(f_all, theta, sd, n)


@dataclass
class PhaseRange:
    """A phase range: distance, its standard error, carriers used and rejected (multipath),
    the fitted residual scale (rad), and the carriers' frequency spread (MHz)."""

    distance_m: float
    se_m: float
    carriers: int
    rejected: list[float] = field(default_factory=list)
    sigma_rad: float = 0.0
    spread_mhz: float = 0.0


def phase_range(target: CarrierPhases, offsets: CarrierOffsets, max_distance_m: float = 20.0,
                min_carriers: int = 5, min_distance_m: float = 0.05,
                carrier_weight: np.ndarray | None = None) -> PhaseRange | None:
    """Step 3 of the module docstring. ``carrier_weight`` (aligned with ``target.f_hz``)
    scales each carrier's weight (e.g. down for a faded carrier). None with fewer than
    ``min_carriers`` calibrated carriers, or when the carriers span too little of the band
    for a slope."""
    return phase_ranges(target, [offsets], max_distance_m, min_carriers, min_distance_m, carrier_weight)[0]


def phase_ranges(target: CarrierPhases, offsets: list[CarrierOffsets], max_distance_m: float = 20.0,
                 min_carriers: int = 5, min_distance_m: float = 0.05,
                 carrier_weight: np.ndarray | None = None) -> list[PhaseRange | None]:
    """`phase_range` of one target against several calibrations at once (`phase_ranges_many`
    of one target)."""
    return phase_ranges_many([target], offsets, max_distance_m, min_carriers, min_distance_m,
                             [carrier_weight])[0]


#: rows (target x calibration) of one coherent search: its power matrix is rows x grid
_SEARCH_ROWS = 2048


def phase_ranges_many(targets: list[CarrierPhases], offsets: list[CarrierOffsets],
                      max_distance_m: float = 20.0, min_carriers: int = 5, min_distance_m: float = 0.05,
                      carrier_weights: list[np.ndarray | None] | None = None
                      ) -> list[list[PhaseRange | None]]:
    """`phase_range` of every target against every calibration: per target, one result per
    calibration. One row per (target, calibration) on the union of the targets' carriers
    (a mask marks those each row has), all rows searched and fitted together. A target
    searches up to the first alias of its own rows' carriers."""
    k = ROUND_TRIP_RAD_PER_HZ_M
    weights = carrier_weights if carrier_weights is not None else [None] * len(targets)
    out: list[list[PhaseRange | None]] = [[None] * len(offsets) for _ in targets]
    if not targets or not offsets:
        return out
    f_all = np.unique(np.concatenate([t.f_hz for t in targets]))
    got = [off.lookup(f_all) for off in offsets]
    rows_have, rows_psi, rows_sd, rows_w0, rows_of = [], [], [], [], []
    for ti, (target, cw) in enumerate(zip(targets, weights, strict=True)):
        j = np.searchsorted(f_all, target.f_hz)
        mine = np.zeros(f_all.size, dtype=bool)
        mine[j] = True
        phase = np.zeros(f_all.size)
        phase[j] = target.phase_rad
        tsd = np.zeros(f_all.size)
        tsd[j] = target.sd_rad
        w = np.zeros(f_all.size)
        w[j] = 1.0 if cw is None else np.asarray(cw, dtype=float)
        for oi, (o, o_sd, h) in enumerate(got):
            have = h & mine
            if have.sum() < max(min_carriers, 2):  # f_all is unique: two carriers give a slope
                continue
            rows_have.append(have)
            rows_psi.append(np.where(have, _wrap(phase - o), 0.0))
            sd = np.where(have, np.hypot(tsd, o_sd), 1.0)
            rows_sd.append(sd)
            rows_w0.append(np.where(have, w / sd ** 2, 0.0))
            rows_of.append((ti, oi))
    if not rows_of:
        return out
    have, psi, sd, w0 = (np.array(a) for a in (rows_have, rows_psi, rows_sd, rows_w0))
    n = have.sum(axis=1)
    centre = np.sum(np.where(have, f_all, 0.0), axis=1) / n
    x = np.where(have, f_all[None, :] - centre[:, None], 0.0)
    # coherent search on the doubled phases, 2 psi = 2 k f d + const, blind to pi (the power
    # does not depend on where f is measured from), up to the first alias of each target's rows
    reach = np.full(len(targets), np.inf)
    for r, (ti, _) in enumerate(rows_of):
        reach[ti] = min(reach[ti], unambiguous_range_m(f_all[have[r]]))
    row_reach = reach[[ti for ti, _ in rows_of]]
    grid = np.arange(min_distance_m, min(max_distance_m, float(row_reach.max())) + 1e-9, 0.05)
    steer = np.exp(-2j * k * np.outer(grid, f_all - f_all.mean()))
    start = np.empty(len(rows_of))
    z = w0 * np.exp(2j * psi)
    for a in range(0, len(rows_of), _SEARCH_ROWS):
        b = min(a + _SEARCH_ROWS, len(rows_of))
        power = np.abs(steer @ z[a:b].T)
        power[grid[:, None] > np.minimum(max_distance_m, row_reach[a:b])[None, :] + 1e-9] = -np.inf
        start[a:b] = grid[np.argmax(power, axis=0)]
    fits = _line_fits(f_all, have, x, psi, sd, w0, start, min_carriers, min_distance_m, max_distance_m)
    for (ti, oi), fit in zip(rows_of, fits, strict=True):
        out[ti][oi] = fit
    return out


def unambiguous_range_m(f_hz: np.ndarray) -> float:
    """How far the doubled phases of carriers ``f_hz`` range before they repeat: c / (4 g),
    g the largest step every spacing is a multiple of (to 1 kHz; readers hop on a 100 kHz
    raster or finer, so hundreds of metres; two carriers 4.75 MHz apart, 15.8 m)."""
    khz = np.unique(np.round(np.asarray(f_hz, dtype=float) / 1e3).astype(np.int64))
    if khz.size < 2:
        return math.inf
    return SPEED_OF_LIGHT_M_S / (4 * 1e3 * float(np.gcd.reduce(np.diff(khz))))


def _line_fits(f: np.ndarray, have: np.ndarray, x: np.ndarray, psi: np.ndarray, sd: np.ndarray,
               w0: np.ndarray, d: np.ndarray, min_carriers: int, min_distance_m: float,
               max_distance_m: float) -> list[PhaseRange | None]:
    """Per row, the Tukey-weighted line through the calibrated phases ``psi`` against ``x``
    (carrier frequency from the row's mean) over the ``have`` carriers, from the coherent
    search's distance ``d``."""
    k = ROUND_TRIP_RAD_PER_HZ_M
    d = d.astype(float).copy()
    weights = w0.copy()
    rejected = np.zeros(have.shape, dtype=bool)
    failed = np.zeros(have.shape[0], dtype=bool)
    line = np.zeros(have.shape)
    with np.errstate(invalid="ignore", divide="ignore"):  # a failed row may run out of weight
        for _ in range(6):
            res = _wrap(psi - k * d[:, None] * x)
            res = _wrap(res - np.angle(np.sum(weights * np.exp(1j * res), axis=1))[:, None])
            res = _wrap(2 * res) / 2  # each carrier's pi branch, set by the line
            b = np.sum(weights * res, axis=1) / np.sum(weights, axis=1)
            sxx = np.maximum(np.sum(weights * x * x, axis=1), 1e-30)
            slope = np.sum(weights * x * (res - b[:, None]), axis=1) / sxx
            d += slope / k
            line = np.where(have, res - b[:, None] - slope[:, None] * x, 0.0)
            sigma = np.maximum(masked_mad_sigma(line / sd, have), 0.5)
            u = line / (sd * sigma[:, None] * TUKEY_C)
            tukey = np.where(have & (np.abs(u) < 1), (1 - u * u) ** 2, 0.0)
            rejected = have & (tukey == 0)
            weights = w0 * tukey
            failed |= (have & ~rejected).sum(axis=1) < min_carriers
        kept = have & ~rejected
        xw = x - (np.sum(weights * x, axis=1) / np.sum(weights, axis=1))[:, None]
        info = np.sum(weights * xw * xw, axis=1)
        chi2 = np.sum(weights * line ** 2, axis=1) / np.maximum(kept.sum(axis=1) - 2, 1)
        inflate = masked_correlation_inflation(line, kept)  # carriers are in frequency order
        se = np.sqrt(np.maximum(chi2, 1.0) / np.maximum(info, 1e-30) * inflate) / k
    out: list[PhaseRange | None] = []
    for i in range(have.shape[0]):
        if failed[i] or not min_distance_m <= d[i] <= max_distance_m:
            out.append(None)
            continue
        fi = f[have[i]]
        rms = float(np.sqrt(np.mean(line[i][kept[i]] ** 2)))
        out.append(PhaseRange(float(d[i]), float(se[i]), int(kept[i].sum()),
                              [float(v) / 1e6 for v in f[rejected[i]]], rms,
                              float(fi.max() - fi.min()) / 1e6))
    return out


__all__ = ["CarrierOffsets", "CarrierPhases", "PhaseRange", "ROUND_TRIP_RAD_PER_HZ_M", "SPEED_OF_LIGHT_M_S",
           "calibrate_carriers", "carrier_phases", "phase_range",
           "phase_ranges", "phase_ranges_many", "unambiguous_range_m"]
