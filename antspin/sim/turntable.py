"""The turntable as it really turns: a start latency and a speed error the capture never sees.

The capture records the nominal spin (``t_start``, ``t_end``, sweep). The table actually
starts ``latency_s`` later and turns at ``nominal * (1 + speed_error_frac)``, so the true
boresight azimuth is::

    az(t) = start + direction * rate * (1 + e) * clip(t - t_start - latency, 0, sweep / rate')

(after the full sweep it stops). Shen et al. 2019 Eq. 9 uses reference tags to correct the
resulting bearing error. With ``motion_report_hz`` > 0 an encoder reports the true angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Spin
from .params import SimParams


@dataclass(frozen=True)
class TrueRotation:
    spin: Spin
    latency_s: float = 0.0
    speed_error_frac: float = 0.0

    @classmethod
    def draw(cls, spin: Spin, params: SimParams, rng: np.random.Generator) -> TrueRotation:
        latency = max(0.0, params.turntable_latency_s
                      + params.turntable_latency_sigma_s * float(rng.standard_normal()))
        error = (params.turntable_speed_error_frac
                 + params.turntable_speed_error_sigma_frac * float(rng.standard_normal()))
        return cls(spin, latency, error)

    @property
    def rate_rad_s(self) -> float:
        return self.spin.rate_rad_s * (1 + self.speed_error_frac)

    def progress_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        moving = np.asarray(t_s, dtype=float) - self.spin.t_start_s - self.latency_s
        return np.clip(moving * self.rate_rad_s, 0.0, self.spin.sweep_rad)

    def azimuth_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        """True boresight azimuth (not wrapped)."""
        return self.spin.start_azimuth_rad + self.spin.direction * self.progress_rad(t_s)

    def motion_reports(self, params: SimParams) -> tuple[np.ndarray, np.ndarray]:
        """Encoder reports (t, azimuth in radians wrapped to [0, 2 pi)) over the spin."""
        if params.motion_report_hz <= 0:
            return np.empty(0), np.empty(0)
        s = self.spin
        t = np.arange(s.t_start_s, s.t_end_s + 1e-9, 1.0 / params.motion_report_hz)
        az_deg = np.degrees(self.azimuth_rad(t))
        if params.motion_resolution_deg > 0:  # whole encoder counts
            az_deg = np.round(az_deg / params.motion_resolution_deg) * params.motion_resolution_deg
        return t, np.radians(np.mod(az_deg, 360.0))

    def truth(self) -> dict:
        return {"start_latency_s": round(self.latency_s, 6),
                "speed_error_frac": round(self.speed_error_frac, 8),
                "true_rate_deg_s": round(math.degrees(self.rate_rad_s), 8)}
