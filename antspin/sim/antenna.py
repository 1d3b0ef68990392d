"""Directional reader antenna (cos^q main lobe, optional measured-like skirt and back lobe)
and the tag's dipole.

Reader antenna, one-way power gain towards a direction with azimuth offset ``phi`` and
elevation offset ``eps`` from the (squinted) boresight, in the antenna's own frame::

    G = G0 * max(cos(phi)^q_az * cos(eps)^q_el, 10^(-FBR/10)),   |phi| < pi/2, else floor
    q = ln 0.5 / ln cos(HPBW/2)

so the gain is exactly 3 dB down at +-HPBW/2 in each principal plane. With asymmetry ``a``
the half-beamwidth is HPBW/2 * (1 + a) on the left (phi > 0) and (1 - a) on the right.

Measured panel patterns are not cos^q down to a flat floor: beyond the main lobe a
patch's ground-plane edges radiate a wide-angle skirt with side lobes 8-20 dB down, and
behind it sits a real back lobe (front-to-back 15-25 dB). With ``skirt_db`` set::

    G = G0 * el(eps) * max(main(phi), S sin^2(phi) cos^2(pi (|phi| - phi_s) / P),
                           B cos^q_b(pi - |phi|), floor)

``S`` = 10^(skirt_db/10) with side lobes at ``phi_s``, ``phi_s + P``, ..; ``B`` =
10^(-FBR/10) with a back lobe of half-power width ``backlobe_hpbw``; the nulls between
them bottom out 10 dB below the weaker of S and B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..pattern import cos_exponent
from ..scene import Antenna
from .params import SimParams


def one_way_hpbw_rad(two_way_hpbw_rad: float) -> float:
    """The one-way half-power width of the cos^q lobe whose two-way (squared) pattern is
    half power at +-two_way/2: the same q puts cos^q at 1/sqrt(2) there."""
    q = 0.5 * cos_exponent(two_way_hpbw_rad)
    return 2 * math.acos(0.5 ** (1 / q))


@dataclass(frozen=True)
class ReaderPattern:
    gain_dbi: float
    hpbw_az_rad: float
    hpbw_el_rad: float
    front_to_back_db: float = 22.0
    squint_az_rad: float = 0.0
    squint_el_rad: float = 0.0
    asymmetry_frac: float = 0.0
    skirt_db: float | None = None  # None: cos^q down to the flat back-lobe floor
    sidelobe_rad: float = math.radians(95.0)
    sidelobe_period_rad: float = math.radians(50.0)
    backlobe_hpbw_rad: float = math.radians(100.0)

    @classmethod
    def for_antenna(cls, antenna: Antenna | None, params: SimParams) -> ReaderPattern:
        gain, bw_az, bw_el = params.antenna_gain_dbi, params.antenna_hpbw_az_rad, \
            params.antenna_hpbw_el_rad
        if antenna is not None and params.use_scene_antenna_hints:
            if antenna.gain_dbi is not None:
                gain = antenna.gain_dbi
            if antenna.beamwidth_rad is not None:
                bw_az = bw_el = antenna.beamwidth_rad
        return cls(gain_dbi=gain, hpbw_az_rad=bw_az, hpbw_el_rad=bw_el,
                   front_to_back_db=params.antenna_front_to_back_db,
                   squint_az_rad=math.radians(params.antenna_squint_az_deg),
                   squint_el_rad=math.radians(params.antenna_squint_el_deg),
                   asymmetry_frac=params.antenna_asymmetry_frac,
                   skirt_db=params.antenna_skirt_db,
                   sidelobe_rad=math.radians(params.antenna_sidelobe_deg),
                   sidelobe_period_rad=math.radians(params.antenna_sidelobe_period_deg),
                   backlobe_hpbw_rad=math.radians(params.antenna_backlobe_hpbw_deg))

    def gain_offsets_lin(self, phi: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """Linear power gain at azimuth/elevation offsets from the *mechanical* boresight."""
        phi = (np.asarray(phi, dtype=float) - self.squint_az_rad + np.pi) % (2 * np.pi) - np.pi
        eps = np.asarray(eps, dtype=float) - self.squint_el_rad
        a = self.asymmetry_frac
        q_left = cos_exponent(min(self.hpbw_az_rad * (1 + a), math.pi * 0.999))
        q_right = cos_exponent(self.hpbw_az_rad * (1 - a))
        q_az = np.where(phi > 0, q_left, q_right)
        q_el = cos_exponent(self.hpbw_el_rad)
        front = np.abs(phi) < np.pi / 2
        c_az = np.where(front, np.cos(np.where(front, phi, 0.0)), 0.0)
        c_el = np.clip(np.cos(np.clip(eps, -np.pi / 2, np.pi / 2)), 0.0, 1.0)
        with np.errstate(divide="ignore"):
            rel = c_az ** q_az * c_el ** q_el
        back = 10 ** (-self.front_to_back_db / 10)
        if self.skirt_db is None:
            return 10 ** (self.gain_dbi / 10) * np.maximum(rel, back)
        skirt = 10 ** (self.skirt_db / 10)
        off = np.abs(phi)
        lobes = np.where(off >= self.sidelobe_rad - self.sidelobe_period_rad / 2,
                         np.cos(np.pi * (off - self.sidelobe_rad) / self.sidelobe_period_rad) ** 2, 0.0)
        lobes *= np.sin(off) ** 2  # side lobes flank the panel; behind it is the back lobe
        behind = np.cos(np.clip(np.pi - off, 0.0, np.pi / 2)) ** cos_exponent(self.backlobe_hpbw_rad)
        with np.errstate(divide="ignore"):
            el = c_el ** q_el
        wide = np.maximum(skirt * lobes, back * behind) * el
        return 10 ** (self.gain_dbi / 10) * np.maximum(np.maximum(rel, wide), 0.1 * min(skirt, back))

    def gain_lin(self, direction: np.ndarray, azimuth_rad: np.ndarray,
                 tilt_rad: float) -> np.ndarray:
        """Linear gain towards unit ``direction`` (..., 3) with boresight at azimuth/tilt."""
        phi, eps = local_angles(direction, azimuth_rad, tilt_rad)
        return self.gain_offsets_lin(phi, eps)


def local_angles(direction: np.ndarray, azimuth_rad: np.ndarray,
                 tilt_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation of ``direction`` in the frame of a boresight (azimuth, tilt)."""
    az = np.asarray(azimuth_rad, dtype=float)
    ca, sa = np.cos(az), np.sin(az)
    ct, st = math.cos(tilt_rad), math.sin(tilt_rad)
    dx, dy, dz = direction[..., 0], direction[..., 1], direction[..., 2]
    fwd = ct * (ca * dx + sa * dy) + st * dz          # along boresight
    left = -sa * dx + ca * dy                          # horizontal, left of boresight
    up = -st * (ca * dx + sa * dy) + ct * dz           # up, perpendicular to both
    return np.arctan2(left, fwd), np.arctan2(up, np.hypot(fwd, left))


def dipole_gain_lin(direction: np.ndarray, axis: np.ndarray, gain_dbi: float,
                    pattern: str = "dipole") -> np.ndarray:
    """Tag antenna gain towards ``direction`` for a half-wave dipole along ``axis``.

    Normalised half-wave dipole pattern (cos(pi/2 cos psi) / sin psi)^2, psi the angle from
    the dipole axis, scaled to ``gain_dbi`` at broadside.
    """
    g0 = 10 ** (gain_dbi / 10)
    if pattern == "isotropic":
        return np.full(direction.shape[:-1], g0)
    c = np.clip(np.sum(direction * axis, axis=-1), -1.0, 1.0)
    s2 = np.maximum(1.0 - c * c, 1e-12)
    return g0 * np.cos(0.5 * np.pi * c) ** 2 / s2
