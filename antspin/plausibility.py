"""Could a tag be where a method located it? Flags for positions no tag can have.

Every method ends here (`antspin.methods.base.Method.locate` calls `check_plausibility`),
so the table of ``antspin locate``, its ``--json`` and both viewers agree. A located
target is flagged, with a reason naming the numbers, when its position is

- ``below_floor``: lower than the floor by more than `FLOOR_TOLERANCE_M`;
- ``outside_volume``: outside the room the capture declares (``room``, an ANTspin
  addition to ``capture.json``), else outside the box around what the capture knows
  (shelves, reference tags, antennas) grown by `VOLUME_MARGIN_M`;
- ``height_clamped``: its height was forced, not measured: a distance shorter than the
  bearing's reach puts the tag at the antenna's height or the nearest point
  (``distance_short``; `antspin.geometry.locate_on_plane`, `height_from_distance`,
  `z_on_loop`), or a fit stopped at its height bound (``multichannel`` and ``fused`` raise
  that themselves; ``fused`` also where it takes Wang §IV's antenna height).

The position is never moved: the flag says what is wrong with it, the viewers draw it
where it was estimated and mark it. Target positions in the capture (ground truth) are
not used: the spec keeps them for errors only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .estimate import IMPLAUSIBLE, Estimates, TagEstimate
from .scene import Scene, Shelf

#: How far below the floor a position may be before it is flagged. A scene's heights are
#: measured by tape to a centimetre or two (the antenna's phase-centre height least
#: surely), so a tag lying on the floor and located 2 cm under it is within what the
#: scene itself knows; 3 cm and more below is a position no tag can have.
FLOOR_TOLERANCE_M = 0.03
#: How far beyond what the capture knows (shelves, references, antennas) a tag may be
#: located before it is flagged, where no room is declared: tags sit on the shelves and
#: between the references (the spec puts references at the array's corners), so a
#: position half a metre past all of them is off the furniture. Less than this is left
#: to the error figures: the paper's own p90 error is 20 cm (Shen §6.3).
VOLUME_MARGIN_M = 0.5

#: Short words for each implausibility flag, for summaries ("3 implausible (below floor)").
LABELS = {"below_floor": "below floor", "outside_volume": "outside the scene",
          "height_clamped": "height clamped"}


def shelf_corners(shelf: Shelf) -> np.ndarray:
    """The 8 corners of a shelf's box in the world frame (its yaw about its centre)."""
    half = 0.5 * np.asarray(shelf.size_m, dtype=float)
    c, s = math.cos(shelf.yaw_rad), math.sin(shelf.yaw_rad)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    local = signs * half
    world = np.column_stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1],
                             local[:, 2]])
    return world + np.asarray(shelf.center_m, dtype=float)


@dataclass(frozen=True)
class PlausibleVolume:
    """Where a located tag may be: an axis-aligned box with the floor as its bottom.

    ``bounded_xy`` False: nothing but antennas is known (no room, no shelves, no
    references), and an antenna says nothing about how far away its tags are within the
    read range, so only the floor and the top are checked. ``source`` says in words what
    the box is, for the flags' reasons."""

    min_m: np.ndarray
    max_m: np.ndarray
    source: str
    bounded_xy: bool = True
    tolerance_m: float = FLOOR_TOLERANCE_M

    @property
    def floor_z_m(self) -> float:
        return float(self.min_m[2])

    @classmethod
    def of_scene(cls, scene: Scene, margin_m: float = VOLUME_MARGIN_M,
                 tolerance_m: float = FLOOR_TOLERANCE_M) -> PlausibleVolume:
        """The declared room, else the box of the shelves, references and antennas grown by
        ``margin_m`` (sideways and up). The floor is z = 0 (the frame's convention, where the
        shelves stand), or lower where the scene puts something lower."""
        if scene.room is not None:
            return cls(np.asarray(scene.room.min_m, float), np.asarray(scene.room.max_m, float),
                       "the room declared in capture.json", True, tolerance_m)
        known = [a.position_m for a in scene.antennas]
        known += [t.position_m for t in scene.references if t.position_m is not None]
        points = np.array(known + [c for s in scene.shelves for c in shelf_corners(s)], dtype=float)
        if not points.size:  # nothing known (a scene built in code): only the floor at z = 0
            return cls(np.array([-np.inf, -np.inf, 0.0]), np.full(3, np.inf), "nothing", False, tolerance_m)
        lo, hi = points.min(axis=0) - margin_m, points.max(axis=0) + margin_m
        lo[2] = min(0.0, float(points[:, 2].min()))
        bounded = bool(scene.shelves) or any(t.position_m is not None for t in scene.references)
        what = "shelves, references and antennas" if bounded else "antennas"
        return cls(lo, hi, f"the capture's {what} grown by {100 * margin_m:.0f} cm", bounded, tolerance_m)

    def below_floor_m(self, position_m: np.ndarray) -> float:
        """How far below the floor ``position_m`` is (0 when above it)."""
        return max(self.floor_z_m - float(position_m[2]), 0.0)

    def outside(self, position_m: np.ndarray) -> tuple[int, float] | None:
        """The axis (0, 1, 2) along which ``position_m`` lies farthest outside the box, and by
        how much, beyond the tolerance; None when inside. Below the floor is `below_floor_m`'s."""
        p = np.asarray(position_m, dtype=float)
        beyond = np.maximum(self.min_m - p, p - self.max_m)
        beyond[2] = p[2] - self.max_m[2]  # the floor is checked on its own
        if not self.bounded_xy:
            beyond[:2] = 0.0
        axis = int(np.argmax(beyond))
        return (axis, float(beyond[axis])) if beyond[axis] > self.tolerance_m else None


def _cm(x: float) -> str:
    return f"{100 * x:.1f} cm"


def _is_horizontal(scene: Scene, plane_id: str | None) -> bool:
    """A tag on a horizontal plane (a table) has its height given by the plane."""
    if plane_id is None:
        return False
    plane = next((p for p in scene.planes if p.id == plane_id), None)
    return plane is not None and abs(float(plane.normal[2])) > 1.0 - 1e-9


def check_tag(tag: TagEstimate, volume: PlausibleVolume, scene: Scene) -> list[str]:
    """Raise on ``tag`` each flag of `IMPLAUSIBLE` its position earns (a tag not located
    earns none); returns them. The position is left as it is."""
    if tag.position_m is None:
        return []
    p = np.asarray(tag.position_m, dtype=float)
    if not np.all(np.isfinite(p)):
        tag.flag("outside_volume", f"the position {p.tolist()} is not a finite point")
        return tag.implausible_flags
    below = volume.below_floor_m(p)
    if below > volume.tolerance_m:
        tag.flag("below_floor", f"z = {_cm(p[2])}, {_cm(below)} below the floor at z = "
                 f"{_cm(volume.floor_z_m)} (tolerance {_cm(volume.tolerance_m)})")
    out = volume.outside(p)
    if out is not None:
        axis, by = out
        name = "xyz"[axis]
        tag.flag("outside_volume", f"{name} = {_cm(p[axis])} is {_cm(by)} outside {volume.source} "
                 f"({name} {_cm(volume.min_m[axis])} to {_cm(volume.max_m[axis])})")
    if "distance_short" in tag.flags and not _is_horizontal(scene, tag.plane):
        at = next((a for a in scene.antennas if abs(float(a.position_m[2]) - p[2]) < 0.005), None)
        what = f"is antenna {at.id}'s height, where a too-short distance leaves a tag," \
            if at is not None else "is"
        tag.flag("height_clamped", f"z = {_cm(p[2])} {what} not a measured height: "
                 f"{tag.reasons['distance_short']}")
    return tag.implausible_flags


def check_plausibility(estimates: Estimates, scene: Scene,
                       volume: PlausibleVolume | None = None) -> Estimates:
    """`check_tag` on every target of ``estimates`` against ``scene``'s plausible volume
    (`PlausibleVolume.of_scene` unless given); returns ``estimates``, flagged in place."""
    volume = PlausibleVolume.of_scene(scene) if volume is None else volume
    for tag in estimates.tags:
        check_tag(tag, volume, scene)
    return estimates


def implausible_text(estimates: Estimates) -> str:
    """'3 implausible (below floor)', '5 implausible (3 below floor, 2 height clamped)', or ''
    when every located tag is plausible: the words the summaries of the CLI and viewers use."""
    n = len(estimates.implausible_tags)
    if not n:
        return ""
    counts = estimates.implausible_counts()
    if len(counts) == 1 and next(iter(counts.values())) == n:
        parts = LABELS[next(iter(counts))]
    else:
        parts = ", ".join(f"{k} {LABELS[f]}" for f, k in counts.items())
    return f"{n} implausible ({parts})"


__all__ = ["FLOOR_TOLERANCE_M", "IMPLAUSIBLE", "LABELS", "VOLUME_MARGIN_M", "PlausibleVolume",
           "check_plausibility", "check_tag", "implausible_text", "shelf_corners"]
