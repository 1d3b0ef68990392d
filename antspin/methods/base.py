"""The base class every localization method derives from, and what they share."""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .. import geometry as geo
from ..capture import Capture
from ..estimate import Estimates, SpinEstimate, TagEstimate
from ..peaks import PeakParams
from ..plausibility import check_plausibility
from ..rotation import Rotation
from ..scene import Antenna, Plane, Spin, Tag


@dataclass
class SpinView:
    """One spin with what a method needs: its rotation, antenna, and each tag's reads."""

    spin: Spin
    rotation: Rotation
    antenna: Antenna
    reads: dict[str, np.ndarray]  # epc -> indices into capture.reads, in time order


def spin_views(capture: Capture) -> Iterator[SpinView]:
    """Each spin's reads grouped by tag, from one sort of the whole capture."""
    reads = capture.reads
    groups = reads.group_by_tag_antenna()
    for spin in capture.scene.spins:
        by_tag = {}
        for (epc, antenna), idx in groups.items():
            if antenna != spin.antenna:
                continue
            t = reads.t_s[idx]
            lo, hi = np.searchsorted(t, [spin.t_start_s, spin.t_end_s], side="left")
            hi = np.searchsorted(t, spin.t_end_s, side="right")
            if hi > lo:
                by_tag[epc] = idx[lo:hi]
        yield SpinView(spin, capture.rotation(spin), capture.scene.antenna(spin.antenna), by_tag)


def new_estimate(tag: Tag) -> TagEstimate:
    return TagEstimate(epc=tag.epc, role=tag.role, truth_m=tag.position_m, plane=tag.plane)


def raise_peak_flags(tag: TagEstimate, est: SpinEstimate) -> bool:
    """Copy one spin's §5.2 outcome onto the tag: each rescue the peak fit used and, when
    it found no peak, why. True when the spin has a peak."""
    for flag, reason in (est.fit.notes if est.fit is not None else ()):
        tag.flag(flag, f"spin {est.spin}: {reason}")
    if est.peak_t_s is None:
        tag.flag(est.flags[0], f"spin {est.spin}: {est.details.get('reason')}")
        return False
    return True


def fix_on_plane(tag: TagEstimate, est: SpinEstimate, antenna: Antenna, plane: Plane,
                 branch: str) -> np.ndarray | None:
    """One spin's 2-D position (generalised Eq. 15) from its bearing and distance, raising
    the tag's flags when the ray misses the plane or the distance falls short of it."""
    origin = antenna.phase_centre_m(est.bearing_rad)
    fix = geo.locate_on_plane(origin, est.bearing_rad, est.distance_m, plane, branch)
    est.details["theta_deg"] = math.degrees(fix.theta_rad)
    if fix.position_m is None:
        tag.flag("bearing_misses_plane", f"spin {est.spin}: {fix.reason}")
    elif fix.short:
        tag.flag("distance_short", f"spin {est.spin}: {fix.reason}")
    return fix.position_m


@dataclass(frozen=True)
class PeakOptions:
    """What every method's options start with: ``peaks``, the §5.2 options (a dict is
    accepted, as JSON or a command line gives them), and ``branch``, whether tags sit
    'below' the antenna (the paper's deployment, §5.1) or 'above' it."""

    peaks: PeakParams = field(default_factory=PeakParams)
    branch: str = "below"

    def __post_init__(self):
        if self.branch not in ("below", "above"):
            raise ValueError(f"branch must be 'below' or 'above', not {self.branch!r}")
        object.__setattr__(self, "peaks", PeakParams.coerce(self.peaks))


class Method(ABC):
    """A localization method: options in, `Estimates` out.

    Subclasses set ``name`` (the registry key), ``summary`` (one line) and ``reference``
    (the paper), declare their options as a dataclass ``Options``, and implement
    `estimate`; callers call `locate`, which adds the plausibility flags to what
    `estimate` found (`antspin.plausibility`), so no method can skip them.
    """

    name: ClassVar[str]
    summary: ClassVar[str]
    reference: ClassVar[str] = ""
    Options: ClassVar[type]

    def __init__(self, **options: Any):
        fields = {f.name for f in dataclasses.fields(self.Options)}
        unknown = set(options) - fields
        if unknown:
            raise ValueError(f"method {self.name!r} has no option(s) {sorted(unknown)}; "
                             f"it takes {sorted(fields)}")
        self.options = self.Options(**options)

    def locate(self, capture: Capture) -> Estimates:
        """Estimate every target tag of ``capture``, then flag the located ones whose position
        no tag can have (below the floor, outside the scene, a clamped height); positions are
        kept as estimated."""
        return check_plausibility(self.estimate(capture), capture.scene)

    @abstractmethod
    def estimate(self, capture: Capture) -> Estimates:
        """The method itself: every target tag of ``capture``, before the plausibility check."""

    def place(self, tag: TagEstimate, target: Tag, capture: Capture, views: dict[str, SpinView]) -> None:
        """From per-spin bearings and distances to a position: in 2-D on the tag's plane,
        else in 3-D (methods that do both define ``locate_2d`` and ``locate_3d``)."""
        if not tag.spins:
            tag.flag("not_read", "no reads in any spin")
        elif target.plane is not None:
            self.locate_2d(tag, capture.scene.plane(target.plane), views)
        else:
            self.locate_3d(tag, views)

    def options_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self.options)
