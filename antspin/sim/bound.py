"""The Cramér–Rao bound of a tag's position under the simulator's noise model.

What no unbiased estimator can beat on a simulated capture, given the reads it holds:

- **Bearing**, from the RSSI of the tag's reads within the main lobe: each read is
  ``A + P(psi_i - phi) + n_i`` with P the world's two-way pattern (the simulator's
  `ReaderPattern` at the tag's elevation) and white noise of the read, the fading and the
  RSSI step (``sigma^2 = read^2 + fading^2 + step^2 / 12``). With A unknown, the Fisher
  information on phi is ``sum (P'_i - mean P')^2 / sigma^2``.
- **Distance**, from the phases (``4 pi f d / c`` + a known offset per carrier + an
  unknown tag constant, white noise of the phase read): ``(4 pi / c)^2 sum (f_i -
  mean f)^2 / sigma_phase^2``; plus the boresight RSSI against path loss, ``(10 n / (d ln
  10))^2 / sigma_tag^2`` with the tag-to-tag gain spread as its noise.
- **Position**: the (bearing, distance) information of every spin mapped through their
  Jacobian, on the tag's plane (2 unknowns) or in 3-D; the bound is the inverse.

The model is an idealised receiver: the carriers' offsets, the timing, the pattern and
the path loss known; no multipath, no pi jumps (the real captures have both). It is a
floor, not a forecast (Kay, "Fundamentals of Statistical Signal Processing: Estimation
Theory", 1993, ch. 3; Van Trees, "Detection, Estimation and Modulation Theory I", 1968).
"""

from __future__ import annotations

import math

import numpy as np

from ..capture import Capture
from ..scene import Plane, Tag
from .antenna import ReaderPattern, local_angles
from .params import SimParams
from .turntable import TrueRotation

_K = 4 * math.pi / 299_792_458.0
#: Reads within this of the true boresight count towards the bearing (the main lobe).
LOBE_HALF_WIDTH_RAD = math.radians(60.0)


def _plane_basis(plane: Plane) -> np.ndarray:
    return np.column_stack(plane.frame())


def _two_way_db(pattern: ReaderPattern, direction: np.ndarray, azimuth_rad: np.ndarray, tilt_rad: float
                ) -> np.ndarray:
    """The reader's two-way gain (dB) towards ``direction`` with the boresight at each azimuth."""
    p, e = local_angles(direction[None, :], azimuth_rad, tilt_rad)
    return 20 * np.log10(np.maximum(pattern.gain_offsets_lin(p, e), 1e-30))


def position_bound(capture: Capture, params: SimParams, tag: Tag) -> np.ndarray | None:
    """The CRB covariance (3x3, m^2) of ``tag``'s position in ``capture`` simulated with
    ``params`` (module docstring); None when the reads do not bound it (one spin in 3-D,
    no phase and no references)."""
    scene, reads = capture.scene, capture.reads
    truth = scene.extra.get("simulation_truth", {}).get("spins", {})
    groups = reads.group_by_tag_antenna()
    sigma_r = math.sqrt(params.rssi_read_sigma_db ** 2 + params.fading_sigma_db ** 2
                        + params.rssi_step_db ** 2 / 12)
    info = np.zeros((3, 3))
    for spin in scene.spins:
        idx = groups.get((tag.epc, spin.antenna))
        if idx is None:
            continue
        t = reads.t_s[idx]
        keep = (t >= spin.t_start_s) & (t <= spin.t_end_s)
        idx, t = idx[keep], t[keep]
        antenna = scene.antenna(spin.antenna)
        pattern = ReaderPattern.for_antenna(antenna, params)
        tr = truth.get(spin.id, {})
        rot = TrueRotation(spin, tr.get("start_latency_s", 0.0), tr.get("speed_error_frac", 0.0))
        v = tag.position_m - antenna.position_m
        phi = math.atan2(v[1], v[0])
        az = np.asarray(rot.azimuth_rad(t))
        off = (az - phi + math.pi) % (2 * math.pi) - math.pi
        lobe = np.abs(off) <= LOBE_HALF_WIDTH_RAD
        if lobe.sum() < 3:
            continue
        direction = v / np.linalg.norm(v)

        h = 1e-4
        slope = (_two_way_db(pattern, direction, az[lobe] + h, antenna.tilt_rad)
                 - _two_way_db(pattern, direction, az[lobe] - h, antenna.tilt_rad)) / (2 * h)  # dB per rad
        i_bearing = float(np.sum((slope - slope.mean()) ** 2)) / sigma_r ** 2
        d = float(np.linalg.norm(v))
        f = reads.channel_mhz[idx][lobe] * 1e6
        ok = ~np.isnan(reads.phase_rad[idx][lobe]) & ~np.isnan(f)
        i_dist = 0.0
        if ok.sum() >= 2:
            fo = f[ok]
            i_dist += _K ** 2 * float(np.sum((fo - fo.mean()) ** 2)) / params.phase_read_sigma_rad ** 2
        if scene.references:
            i_dist += (10 * 4.0 / (d * math.log(10))) ** 2 / max(params.tag_gain_sigma_db, 0.1) ** 2
        # Jacobian of (bearing, distance) with respect to the position
        rho2 = v[0] ** 2 + v[1] ** 2
        g_b = np.array([-v[1] / rho2, v[0] / rho2, 0.0])
        g_d = v / d
        info += i_bearing * np.outer(g_b, g_b) + i_dist * np.outer(g_d, g_d)
    if tag.plane is not None:
        basis = _plane_basis(scene.plane(tag.plane))
        sub = basis.T @ info @ basis
        if np.linalg.cond(sub) > 1e12:
            return None
        return basis @ np.linalg.inv(sub) @ basis.T
    if np.linalg.cond(info) > 1e12:
        return None
    return np.linalg.inv(info)


def rms_bound_m(capture: Capture, params: SimParams, tag: Tag) -> float | None:
    """sqrt(trace) of `position_bound`: the RMS position error no unbiased estimator beats."""
    cov = position_bound(capture, params, tag)
    return None if cov is None else math.sqrt(max(float(np.trace(cov)), 0.0))


__all__ = ["position_bound", "rms_bound_m"]
