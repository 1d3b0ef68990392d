"""The reader antenna's cos^q main lobe, shared by the simulator, the viewers and the benches.

A panel's one-way power pattern near boresight is modelled as cos(phi)^q, with q set by
the half-power beamwidth (HPBW): cos(HPBW/2)^q = 1/2, so the gain is exactly 3 dB down
at +-HPBW/2. Here, not in `antspin.sim`, so that a viewer drawing the beam needs no
simulator: this module imports nothing but `math`.
"""

from __future__ import annotations

import math


def cos_exponent(hpbw_rad: float) -> float:
    """q such that cos(HPBW/2)^q = 1/2 (one-way, power)."""
    if not 0 < hpbw_rad < math.pi:
        raise ValueError(f"beamwidth must be in (0, 180) degrees, got {math.degrees(hpbw_rad)}")
    return math.log(0.5) / math.log(math.cos(hpbw_rad / 2))


__all__ = ["cos_exponent"]
