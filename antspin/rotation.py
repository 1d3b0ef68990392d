"""The turntable's angle over time: nominal (from the spin) or reported (motion.csv)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Spin


def wrap_pi(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap an angle into [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class Rotation:
    """Boresight azimuth of one spin as a function of time.

    *Progress* is the angle turned since ``t_start`` (0 .. sweep, always positive; Eq. 8's
    phi). Without motion reports it grows linearly, which is Eq. 8 of Shen et al. 2019:
    ``phi = sweep * (T - T_S) / (T_E - T_S)``. With motion reports (encoder angles) it is
    interpolated from them, unwrapped in the spin's direction.
    """

    spin: Spin
    motion_t_s: np.ndarray | None = None
    motion_azimuth_rad: np.ndarray | None = None  # unwrapped

    @classmethod
    def nominal(cls, spin: Spin) -> Rotation:
        return cls(spin)

    @classmethod
    def from_motion(cls, spin: Spin, t_s: np.ndarray, azimuth_rad: np.ndarray) -> Rotation:
        """Use the reports of ``spin``'s antenna; fewer than two reports fall back to nominal."""
        if t_s.size < 2:
            return cls(spin)
        order = np.argsort(t_s, kind="stable")
        return cls(spin, t_s[order], np.unwrap(azimuth_rad[order]))

    @property
    def has_motion(self) -> bool:
        return self.motion_t_s is not None

    def progress_rad(self, t_s: np.ndarray | float) -> np.ndarray | float:
        """Angle turned since the spin's start at time ``t_s`` (Eq. 8, or encoder-interpolated)."""
        s = self.spin
        if self.motion_t_s is None:
            return s.sweep_rad * (np.asarray(t_s, dtype=float) - s.t_start_s) / s.duration_s
        return s.direction * (self._motion_azimuth(t_s) - self._motion_azimuth(s.t_start_s))

    def _motion_azimuth(self, t_s):
        """Encoder azimuth at ``t_s``: interpolated between reports, extended at the spin's
        nominal rate beyond the first and last (Eq. 9 and the 360-degree seam look there)."""
        t, az = self.motion_t_s, self.motion_azimuth_rad
        t_s = np.asarray(t_s, dtype=float)
        rate = self.spin.direction * self.spin.rate_rad_s
        inside = np.interp(t_s, t, az)
        return np.where(t_s < t[0], az[0] + rate * (t_s - t[0]),
                        np.where(t_s > t[-1], az[-1] + rate * (t_s - t[-1]), inside))

    @property
    def start_azimuth_rad(self) -> float:
        """Boresight azimuth at ``t_start``: reported by the encoder where there is one."""
        if self.motion_t_s is None:
            return self.spin.start_azimuth_rad
        return float(self._motion_azimuth(self.spin.t_start_s))

    def azimuth_rad(self, t_s: np.ndarray | float) -> np.ndarray | float:
        """Boresight azimuth at ``t_s`` (not wrapped)."""
        return self.start_azimuth_rad + self.spin.direction * self.progress_rad(t_s)

    def time_at_progress(self, progress_rad: np.ndarray | float) -> np.ndarray | float:
        """Inverse of `progress_rad` (the time at which the antenna has turned that far)."""
        s = self.spin
        if self.motion_t_s is None:
            return s.t_start_s + np.asarray(progress_rad, dtype=float) * s.duration_s / s.sweep_rad
        prog = np.maximum.accumulate(self.progress_rad(self.motion_t_s))
        p = np.asarray(progress_rad, dtype=float)
        t = self.motion_t_s
        return np.where(p < prog[0], t[0] + (p - prog[0]) / s.rate_rad_s,
                        np.where(p > prog[-1], t[-1] + (p - prog[-1]) / s.rate_rad_s,
                                 np.interp(p, prog, t)))

    def progress_of_azimuth(self, azimuth_rad: float) -> float:
        """The progress at which the boresight points at ``azimuth_rad``, in [0, 2pi)."""
        return float((self.spin.direction * (azimuth_rad - self.start_azimuth_rad)) % (2 * np.pi))
