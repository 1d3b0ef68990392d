"""Distance from peak RSSI against two reference tags: Shen et al. 2019, §5.4, Eq. 1, 11–14.

Log-distance path loss (Eq. 1): PL(d) = PL(d0) + 10 n lg(d/d0) + X_sigma. With the
reader's transmit power fixed, PL(a) - PL(b) = RSSI(b) - RSSI(a), so only RSSI
differences enter and PL(d0), X_sigma and n cancel (Eq. 12–13).

`distance_from_pair` is the whole two-reference step with its guards, as every method
that ranges by path loss uses it (through `antspin.methods.steps.range_from_references`).
Where a spin lacks two usable references, that ladder falls back on Eq. 1 itself:
`fit_log_distance` fits n to every reference peak of the capture, and
`distance_from_anchors` ranges against the references that were read. Monostatic
backscatter in free space gives n = 4 in these RSSI terms (n = 2 each way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lobe import pattern_db

#: Free-space exponent of monostatic backscatter in RSSI terms: n = 2 each way.
FREE_SPACE_EXPONENT = 4.0
#: Exponents Eq. 1 can have in RSSI terms (twice the one-way exponent): measured one-way
#: exponents run from 1.6-1.8 in line of sight in buildings to 4-6 obstructed (Rappaport,
#: Wireless Communications, 2nd ed., Table 4.2), so 3.2-12 here; the range is kept loose
#: below. Outside it the pair's RSSI does not fall with distance as a path loss does
#: (multipath on one reference, a detuned tag) and Eq. 14 extrapolates nonsense.
EXPONENT_RANGE = (2.0, 12.0)


def alpha_ratio(rssi_tag_dbm, rssi_r1_dbm, rssi_r2_dbm):
    """Eq. 13, left side: alpha = [PL(d) - PL(d_r1)] / [PL(d_r1) - PL(d_r2)], from RSSI."""
    return (np.asarray(rssi_r1_dbm) - rssi_tag_dbm) / (np.asarray(rssi_r2_dbm) - rssi_r1_dbm)


def distance_from_references(rssi_tag_dbm, rssi_r1_dbm, rssi_r2_dbm, d_r1_m, d_r2_m):
    """Eq. 14: d = (d_r1 / d_r2)^alpha * d_r1, the tag's distance from the antenna.

    ``rssi_*`` are the fitted peak RSSIs of the tag and of references r1, r2 in the same
    spin; ``d_r*`` their known distances from the antenna. Vectorised over tags.
    """
    alpha = alpha_ratio(rssi_tag_dbm, rssi_r1_dbm, rssi_r2_dbm)
    return (np.asarray(d_r1_m) / d_r2_m) ** alpha * d_r1_m


def path_loss_exponent(rssi_r1_dbm, rssi_r2_dbm, d_r1_m, d_r2_m):
    """Eq. 12, second line, solved for n: n = [PL(d_r1) - PL(d_r2)] / (10 lg(d_r1/d_r2)).

    A diagnostic: backscatter in free space gives n = 4 (the path is travelled twice).
    """
    return (np.asarray(rssi_r2_dbm) - rssi_r1_dbm) / (10.0 * np.log10(np.asarray(d_r1_m) / d_r2_m))


def fit_log_distance(rssi_dbm, distance_m, group) -> float | None:
    """Eq. 1 fitted by least squares to reference peaks: RSSI = P0_g - 10 n lg d, one P0
    per ``group`` (antenna) and one n for all. Returns n, or None when no group has two
    distinct distances (n is then not identifiable)."""
    rssi = np.asarray(rssi_dbm, dtype=float)
    lg = np.log10(np.asarray(distance_m, dtype=float))
    _, g = np.unique(np.asarray(group), return_inverse=True)
    design = np.column_stack([np.eye(g.max() + 1)[g], -10.0 * lg]) if rssi.size else np.empty((0, 1))
    if rssi.size < 2 or np.linalg.matrix_rank(design) < design.shape[1]:
        return None
    return float(np.linalg.lstsq(design, rssi, rcond=None)[0][-1])


def distance_from_anchors(rssi_tag_dbm: float, rssi_anchor_dbm, d_anchor_m, n: float) -> float:
    """Eq. 1 with a known exponent n and P0 taken from anchor references of the same
    antenna: P0 = mean(RSSI_r + 10 n lg d_r), d = 10^((P0 - RSSI) / 10 n)."""
    p0 = float(np.mean(np.asarray(rssi_anchor_dbm) + 10.0 * n * np.log10(np.asarray(d_anchor_m))))
    return float(10 ** ((p0 - rssi_tag_dbm) / (10.0 * n)))


@dataclass(frozen=True)
class PairRange:
    """What `distance_from_pair` found: Eq. 12's exponent and Eq. 14's distance where they
    were computed, and ``failure``, the flag saying why the pair gives no distance (None:
    ``eq14_m`` is the distance)."""

    exponent: float | None
    eq14_m: float | None
    failure: str | None = None

    @property
    def distance_m(self) -> float | None:
        return self.eq14_m if self.failure is None else None


def distance_from_pair(rssi_tag_dbm: float, rssi_r1_dbm: float, rssi_r2_dbm: float, d_r1_m: float,
                       d_r2_m: float, max_distance_m: float) -> PairRange:
    """Eq. 11-14 on one reference pair, guarded where the equations break:

    - ``reference_degenerate``: equal peaks or equal distances make Eq. 13's denominator or
      lg(d_r1 / d_r2) zero, so alpha and n are undefined;
    - ``reference_inconsistent``: n of Eq. 12 outside `EXPONENT_RANGE`, not a path loss;
    - ``distance_implausible``: Eq. 14 is exponential in alpha, so nearly equal peaks give
      any distance; none beyond ``max_distance_m`` (or not positive) is kept."""
    if abs(rssi_r1_dbm - rssi_r2_dbm) < 1e-9 or abs(math.log(d_r1_m / d_r2_m)) < 1e-6:
        return PairRange(None, None, "reference_degenerate")
    n = float(path_loss_exponent(rssi_r1_dbm, rssi_r2_dbm, d_r1_m, d_r2_m))
    if not EXPONENT_RANGE[0] <= n <= EXPONENT_RANGE[1]:
        return PairRange(n, None, "reference_inconsistent")
    d_m = float(distance_from_references(rssi_tag_dbm, rssi_r1_dbm, rssi_r2_dbm, d_r1_m, d_r2_m))
    return PairRange(n, d_m, None if 0 < d_m <= max_distance_m else "distance_implausible")


@dataclass(frozen=True)
class PatternPathLoss:
    """Eq. 1 with the elevation pattern: a tag's boresight RSSI (the lobe fit's amplitude)
    is ``P0_antenna - 10 n lg d + P(el)``, P the two-way pattern (`antspin.lobe.pattern_db`)
    at the tag's elevation from the boresight. A tag below or above the beam is weaker
    for its elevation, not its distance; the plain Eq. 1 takes it for farther away.
    ``sigma_db``: a tag's spread about the line (tag-to-tag gain and sensitivity);
    ``source`` says how the parameters were found."""

    p0_dbm: dict[str, float]
    exponent: float
    q: float
    sigma_db: float
    references: int
    source: str

    def predict_dbm(self, antenna: str, distance_m: float, elevation_rad: float) -> float:
        return (self.p0_dbm[antenna] - 10.0 * self.exponent * math.log10(max(distance_m, 1e-3))
                + float(pattern_db(np.array(elevation_rad), self.q)))


#: Prior spread of a tag's boresight RSSI about the path-loss line (dB) when too few
#: references measure it: tag-to-tag gain and sensitivity spread of one inlay model,
#: 1-2 dB (Nikitin & Rao, "Performance limitations of passive UHF RFID systems", IEEE
#: APS 2006), with the multipath of one place, 1.3 dB median and 2.8 dB p90 on a real
#: R420 (shared/facts/real-reader-data.md): sqrt(2^2 + 2^2), about 3 dB.
TAG_SPREAD_PRIOR_DB = 3.0


def fit_pattern_pathloss(amplitude_dbm, distance_m, elevation_db, antenna, q: float
                         ) -> PatternPathLoss | None:
    """`PatternPathLoss` by least squares on the references: one P0 per antenna, one n
    (within `EXPONENT_RANGE`, else the free-space 4) when any antenna has two distinct
    distances; ``elevation_db`` is each reference's P(el). None without references."""
    a = np.asarray(amplitude_dbm, dtype=float) - np.asarray(elevation_db, dtype=float)
    d = np.asarray(distance_m, dtype=float)
    g = np.asarray(antenna)
    if a.size == 0:
        return None
    groups = sorted(set(g.tolist()))
    x = -10.0 * np.log10(d)
    n = fit_log_distance(a, d, g)
    source = f"P0 and n fitted to {a.size} reference(s)"
    if n is None or not EXPONENT_RANGE[0] <= n <= EXPONENT_RANGE[1]:
        n = FREE_SPACE_EXPONENT
        source = f"P0 from {a.size} reference(s), free-space n = 4"
    p0 = {k: float(np.mean(a[g == k] - n * x[g == k])) for k in groups}
    resid = a - np.array([p0[k] for k in g]) - n * x
    params = len(groups) + (1 if source.startswith("P0 and n") else 0)
    dof = a.size - params
    sigma = (max(math.sqrt(float(resid @ resid) / dof), 1.0) if dof >= 2 else TAG_SPREAD_PRIOR_DB)
    return PatternPathLoss(p0, float(n), q, sigma, int(a.size), source)
