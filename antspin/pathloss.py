"""Distance from peak RSSI against two reference tags: Shen et al. 2019, §5.4, Eq. 1, 11–14.

Log-distance path loss (Eq. 1): PL(d) = PL(d0) + 10 n lg(d/d0) + X_sigma. With the
reader's transmit power fixed, PL(a) - PL(b) = RSSI(b) - RSSI(a), so only RSSI
differences enter and PL(d0), X_sigma and n cancel (Eq. 12–13).
"""

from __future__ import annotations

import numpy as np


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
