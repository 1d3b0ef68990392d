"""What a capture is, in memory: `Capture`, `CaptureError` and the format's names.

Light on purpose (numpy, no pandas): everything that only holds or passes a capture,
the engine's methods included, imports this and not the reader or the writer.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..reads import Reads
from ..rotation import Rotation
from ..scene import Scene, Spin
from .errors import CaptureError  # noqa: F401  (defined alone, importable without numpy)

FORMAT = "antspin-capture"
VERSION = 1
READS_HEADER = ("t", "antenna", "epc", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz")
MOTION_HEADER = ("t", "antenna", "azimuth_deg")
_HEX_ANY_CASE = re.compile(r"[0-9A-Fa-f]+")  # what an EPC may hold, in capture.json and reads.csv


@dataclass
class Capture:
    """A scene with the reads (and turntable reports) of its spins."""

    scene: Scene
    reads: Reads
    motion: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    path: Path | None = None
    warnings: list[str] = field(default_factory=list)

    def rotation(self, spin: Spin) -> Rotation:
        """The spin's azimuth over time, from motion.csv where its antenna has reports."""
        if spin.antenna in self.motion:
            t, az = self.motion[spin.antenna]
            inside = (t >= spin.t_start_s - 1.0) & (t <= spin.t_end_s + 1.0)
            return Rotation.from_motion(spin, t[inside], az[inside])
        return Rotation.nominal(spin)
