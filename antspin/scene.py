"""The geometry of a spin: antennas, spins, tags, planes and shelves.

World frame: right-handed, z up, metres; azimuth in the x-y plane from +x towards +y.
Angles are radians inside the engine and degrees only at the edges (files, tables).
A `Scene` is everything in ``capture.json`` except the reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

Role = Literal["reference", "target"]


@dataclass(frozen=True)
class Antenna:
    """A reader antenna on a turntable; ``position_m`` is the spin axis at phase-centre height."""

    id: str
    position_m: np.ndarray
    port: int | None = None
    tilt_rad: float = 0.0
    arm_m: float = 0.0
    gain_dbi: float | None = None
    beamwidth_rad: float | None = None
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def phase_centre_m(self, azimuth_rad: float | np.ndarray) -> np.ndarray:
        """Where the antenna is when its boresight points at ``azimuth_rad`` (arm offset)."""
        if isinstance(azimuth_rad, float | int):  # one tag's bearing: no arrays to stack
            return self.position_m + np.array([math.cos(azimuth_rad) * self.arm_m,
                                               math.sin(azimuth_rad) * self.arm_m, 0.0])
        az = np.asarray(azimuth_rad, dtype=float)
        offset = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=-1) * self.arm_m
        return self.position_m + offset


@dataclass(frozen=True)
class Spin:
    """One rotation of one antenna between ``t_start_s`` and ``t_end_s`` on the capture clock.

    Boresight azimuth: ``start_azimuth_rad + direction * sweep_rad * (t - t_start)/(t_end - t_start)``,
    ``direction`` +1 for counter-clockwise, -1 for clockwise.
    """

    id: str
    antenna: str
    t_start_s: float
    t_end_s: float
    start_azimuth_rad: float
    sweep_rad: float
    direction: int = 1
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    @property
    def rate_rad_s(self) -> float:
        """Nominal angular speed (always positive)."""
        return self.sweep_rad / self.duration_s

    @property
    def is_full_turn(self) -> bool:
        """A 360-degree spin is circular: its end meets its start."""
        return abs(self.sweep_rad - 2 * np.pi) < 1e-6


@dataclass(frozen=True)
class Tag:
    epc: str
    role: Role
    position_m: np.ndarray | None = None
    plane: str | None = None
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def is_reference(self) -> bool:
        return self.role == "reference"


@dataclass(frozen=True)
class Plane:
    """A plane tags are known to lie on (2-D localization); ``normal`` is a unit vector."""

    id: str
    point_m: np.ndarray
    normal: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def is_vertical(self) -> bool:
        return abs(float(self.normal[2])) < 1e-9

    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Two unit axes in the plane: ``along``, horizontal (z x normal; x on a horizontal
        plane), and ``up`` = normal x along (up the face on a vertical plane)."""
        n = np.asarray(self.normal, dtype=float)
        n = n / np.linalg.norm(n)
        along = np.cross([0.0, 0.0, 1.0], n)
        along = along / np.linalg.norm(along) if np.linalg.norm(along) > 1e-9 else np.array([1.0, 0.0, 0.0])
        return along, np.cross(n, along)


@dataclass(frozen=True)
class Shelf:
    """A box of shelving, drawn by the viewers; boards at ``layers_z_m`` (relative to its bottom)."""

    id: str
    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float = 0.0
    layers_z_m: tuple[float, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict, compare=False)


@dataclass(frozen=True)
class Room:
    """The room the tags are in, as an axis-aligned box (``capture.json`` key ``room``, an
    ANTspin addition): its floor is ``min_m[2]``. Where a capture declares one, a located
    tag outside it is implausible (`antspin.plausibility`)."""

    min_m: np.ndarray
    max_m: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict, compare=False)


@dataclass
class Scene:
    """Geometry and spin plan: ``capture.json`` without the reads."""

    antennas: list[Antenna]
    spins: list[Spin]
    tags: list[Tag]
    planes: list[Plane] = field(default_factory=list)
    shelves: list[Shelf] = field(default_factory=list)
    source: dict[str, Any] = field(default_factory=dict)
    created: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    room: Room | None = None

    def antenna(self, antenna_id: str) -> Antenna:
        return next(a for a in self.antennas if a.id == antenna_id)

    def spin(self, spin_id: str) -> Spin:
        return next(s for s in self.spins if s.id == spin_id)

    def plane(self, plane_id: str) -> Plane:
        return next(p for p in self.planes if p.id == plane_id)

    def tag(self, epc: str) -> Tag:
        return next(t for t in self.tags if t.epc == epc)

    @property
    def references(self) -> list[Tag]:
        return [t for t in self.tags if t.is_reference]

    @property
    def targets(self) -> list[Tag]:
        return [t for t in self.tags if not t.is_reference]

    def references_for(self, target: Tag, references: list[Tag] | None = None) -> list[Tag]:
        """References that serve ``target``: those on its plane and those without a plane.

        Capture format: a reference with a ``plane`` serves that plane's targets (one tag
        array); references without one serve every target. Pass ``references`` (this
        scene's, computed once) when asking for many targets.
        """
        refs = self.references if references is None else references
        return [r for r in refs if r.plane is None or r.plane == target.plane]
