"""Mutual coupling of close tags: what a tag's neighbours take from its peak RSSI.

A passive tag a few centimetres from another is detuned and shadowed by it: Zhang, White &
Penty (IEEE RFID-TA 2014) measured two tags under 2 cm apart losing about 40 % (2.2 dB) of
their power margin, and nothing measurable beyond a quarter to half a wavelength; arrays
of tags lose more (Zhang et al., IEEE TAP 63(5), 2015). Modelled as ``C e^(-s/L)`` of antenna
gain per neighbour at distance s (L = 3 cm, C so that one neighbour at 2 cm takes 2.2 dB),
summed over the neighbours and capped; the peak RSSI, a two-way quantity, loses twice that.

On a 6 cm-pitch shelf a tag inside the grid loses about 3 dB more RSSI than a reference at
its corner: read as path loss, that is a quarter more distance, and a tag put far below
where it is. `rssi_loss_db` gives each tag's loss from where its neighbours are, or are
estimated to be.
"""

from __future__ import annotations

import math

import numpy as np

#: Gain lost to one neighbour at 2 cm (dB), Zhang, White & Penty 2014.
LOSS_AT_2CM_DB = 2.2
#: Decay length of the loss with the neighbour's distance (m): nothing left at lambda/4.
LENGTH_M = 0.03
#: The most gain a tag loses to its neighbours (dB): a detuned tag still reads.
MAX_LOSS_DB = 5.0
#: Share of the expected loss taken as its standard deviation: the measurements are of a few
#: inlays and spacings, a shelf's tags sit and face as they were stuck.
UNCERTAINTY_FRAC = 0.5
#: A face whose located tags seem to sit farther apart than this (m) is taken not to couple:
#: nothing is measurable beyond a quarter wavelength (8 cm at 915 MHz, Zhang et al. 2014),
#: plus what a first pass's scatter does to a grid's apparent pitch. Over 5 nominal and 5
#: randomised worlds each (`grid_pitch_m` of `fused`'s first pass), dense-shelf's 6 cm grid
#: read as 7.0-10.5 cm and paper-2d's 15 cm as 13.9-18.2 cm: the threshold sits between.
DENSE_PITCH_M = 0.12
#: Farthest neighbour counted (m): five decay lengths (the Gaussian is then under 0.1 % of its peak).
REACH_M = 5 * LENGTH_M
#: The exponential's Gaussian stand-in ``G e^(-s^2 / 2 W^2)``: the same area over a face
#: (2 pi C L^2) and the measured 2.2 dB at 2 cm, solved for G and W.
GAUSS_WIDTH_M = 0.0393
GAUSS_PEAK_DB = LOSS_AT_2CM_DB * math.exp(0.02 / LENGTH_M) * (LENGTH_M / GAUSS_WIDTH_M) ** 2


def rssi_loss_db(positions_m: np.ndarray, neighbours_m: np.ndarray) -> np.ndarray:
    """Each position's expected peak-RSSI loss (dB, positive) to the tags at ``neighbours_m``
    (a position equal to a neighbour's is the tag itself and does not count). The exponential
    is taken as a Gaussian of the same area through the measured 2.2 dB at 2 cm
    (`GAUSS_PEAK_DB`, `GAUSS_WIDTH_M`); neighbours beyond `REACH_M` are left out."""
    from scipy.spatial import cKDTree  # a tree: a warehouse has tens of thousands of tags

    p = np.asarray(positions_m, dtype=float).reshape(-1, 3)
    q = np.asarray(neighbours_m, dtype=float).reshape(-1, 3)
    loss = np.zeros(p.shape[0])
    if p.size == 0 or q.size == 0:
        return loss
    pairs = cKDTree(p).sparse_distance_matrix(cKDTree(q), REACH_M, output_type="coo_matrix")
    keep = pairs.data > 1e-9
    d = pairs.data[keep]
    np.add.at(loss, pairs.row[keep], GAUSS_PEAK_DB * np.exp(-d * d / (2.0 * GAUSS_WIDTH_M ** 2)))
    return 2.0 * np.minimum(loss, MAX_LOSS_DB)


def loss_at_db(position_m: np.ndarray, neighbours_m: np.ndarray) -> tuple[float, np.ndarray]:
    """`rssi_loss_db` of one candidate position to fixed neighbours (every one within
    `REACH_M` counts, but one exactly at the position), and its gradient (dB/m; zero
    where the cap holds). What a solve needs to let the loss follow the tag: a tag a first
    pass put below the grid has no neighbours there, and so no loss to explain its weak RSSI
    by anything but distance."""
    q = np.asarray(neighbours_m, dtype=float).reshape(-1, 3)
    if q.size == 0:
        return 0.0, np.zeros(3)
    v = np.asarray(position_m, dtype=float) - q
    d2 = np.einsum("ij,ij->i", v, v)
    # (a neighbour where the position is, is the tag itself, as `rssi_loss_db` takes it)
    near = (d2 <= REACH_M ** 2) & (d2 > 1e-18)
    g = np.where(near, GAUSS_PEAK_DB * np.exp(-d2 / (2.0 * GAUSS_WIDTH_M ** 2)), 0.0)
    total = float(g.sum())
    if total >= MAX_LOSS_DB:
        return 2.0 * MAX_LOSS_DB, np.zeros(3)
    return 2.0 * total, (-2.0 / GAUSS_WIDTH_M ** 2) * (g @ v)


def grid_pitch_m(along_m: np.ndarray, up_m: np.ndarray) -> float:
    """The pitch a of a square grid of n tags whose coordinates on their face spread so: an
    m-point row at pitch a has ``sqrt(12) sd = a sqrt(m^2 - 1)``, so with U and V those
    spreads along and up the face ``n^2 = (U^2/a^2 + 1)(V^2/a^2 + 1)``, solved for a (exact for a
    full grid). Estimates that scatter widen the spreads: the pitch comes out no smaller
    than the true one."""
    n = int(np.size(along_m))
    if n < 2:
        return math.inf
    u2, v2 = 12.0 * float(np.var(along_m)), 12.0 * float(np.var(up_m))
    if u2 * v2 < 1e-18:  # one row or one column
        return math.sqrt((u2 + v2) / (n * n - 1))
    x = (-(u2 + v2) + math.sqrt((u2 + v2) ** 2 + 4 * u2 * v2 * (n * n - 1))) / (2 * u2 * v2)
    return 1.0 / math.sqrt(x)


__all__ = ["DENSE_PITCH_M", "GAUSS_PEAK_DB", "GAUSS_WIDTH_M", "LENGTH_M", "LOSS_AT_2CM_DB", "MAX_LOSS_DB",
           "REACH_M", "UNCERTAINTY_FRAC", "grid_pitch_m", "loss_at_db", "rssi_loss_db"]
