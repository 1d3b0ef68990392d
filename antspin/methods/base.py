"""The base class every localization method derives from: the loop, written once.

`Method.estimate` is a template method. For one capture it

1. groups the reads by spin and tag (`spin_views`) and calls `Method.prepare` once, for
   whatever the method computes over the whole capture (peaks, reference book, ...);
2. for every target and every spin that read it, calls `Method.observe`: the tag's
   bearing and distance in that spin (a `SpinEstimate`), flags raised on the tag;
3. places every target (`Method.place`): ``not_read`` when no spin read it, else
   `Method.locate_2d` on the tag's plane or `Method.locate_3d`;
4. lets the method compare the placed targets with each other (`Method.review`) and say
   what holds for the whole capture (`Method.capture_warnings`);
5. for methods that report their references (``reports_references``), calls
   `Method.observe_reference` for every reference and spin that read it;

and `Method.locate`, what callers call, ends it with the plausibility check. A method
is its options and these hooks; steps several methods share are in `.steps`.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np

from ..capture import Capture
from ..estimate import Estimates, SpinEstimate, TagEstimate
from ..peaks import PeakParams
from ..plausibility import check_plausibility
from ..rotation import Rotation
from ..scene import Antenna, Plane, Scene, Spin, Tag
from .steps import fix_on_plane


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


@dataclass(frozen=True)
class MethodOptions:
    """The options every method has (its ``Options`` extends this): ``peaks``, the §5.2
    options (`antspin.peaks.PeakParams`; a dict is accepted, as JSON or a command line
    gives them), and ``branch``, whether tags sit 'below' the antenna (the paper's
    deployment, §5.1) or 'above' it, which placement needs wherever a distance and a
    bearing leave two heights (Eq. 15, Eq. 17's loop)."""

    peaks: PeakParams = field(default_factory=PeakParams)
    branch: str = "below"

    def __post_init__(self):
        if self.branch not in ("below", "above"):
            raise ValueError(f"branch must be 'below' or 'above', not {self.branch!r}")
        object.__setattr__(self, "peaks", PeakParams.coerce(self.peaks))


#: What a method's `Method.prepare` computes once per capture and its hooks receive.
State = TypeVar("State")


class Method(ABC, Generic[State]):
    """A localization method: options in, `Estimates` out.

    Subclasses set ``name`` (the registry key), ``summary`` (one line), ``reference`` (the
    paper) and ``Options`` (a `MethodOptions` dataclass), and implement the hooks:
    `observe` and `locate_3d` always; `prepare`, `locate_2d` and `observe_reference` when
    the defaults do not fit. They do not override `locate`, `estimate` or `place`
    (`antspin.methods.register` refuses a class that does), so every method runs the
    same loop and ends in the plausibility check.
    """

    name: ClassVar[str]
    summary: ClassVar[str]
    reference: ClassVar[str] = ""
    Options: ClassVar[type[MethodOptions]] = MethodOptions
    #: True: the estimates list every reference tag with `observe_reference`'s per-spin
    #: estimates (the viewers draw their bearings and traces).
    reports_references: ClassVar[bool] = False

    def __init__(self, **options: Any):
        fields = {f.name for f in dataclasses.fields(self.Options)}
        unknown = set(options) - fields
        if unknown:
            raise ValueError(f"method {self.name!r} has no option(s) {sorted(unknown)}; "
                             f"it takes {sorted(fields)}")
        self.options = self.Options(**options)

    def options_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self.options)

    # -------------------------------------------------------------------- the loop

    def locate(self, capture: Capture) -> Estimates:
        """Estimate every target tag of ``capture``, then flag the located ones whose position
        no tag can have (below the floor, outside the scene, a clamped height); positions are
        kept as estimated."""
        return check_plausibility(self.estimate(capture), capture.scene)

    def estimate(self, capture: Capture) -> Estimates:
        """Every target tag of ``capture`` through the hooks, before the plausibility check
        (the module docstring gives the order)."""
        scene = capture.scene
        views = {v.spin.id: v for v in spin_views(capture)}
        state = self.prepare(capture, views)
        tags = []
        for target in scene.targets:
            tag = new_estimate(target)
            for sid, view in views.items():
                if target.epc in view.reads:
                    tag.spins[sid] = self.observe(tag, target, view, state)
            self.place(tag, target, scene, views)
            tags.append(tag)
        self.review(tags, state)
        references = []
        if self.reports_references:
            for ref in scene.references:
                est = new_estimate(ref)
                for sid, view in views.items():
                    if ref.epc in view.reads:
                        est.spins[sid] = self.observe_reference(ref, view, state)
                references.append(est)
        return Estimates(self.name, tags, references, self.options_dict(), self.capture_warnings(state))

    def place(self, tag: TagEstimate, target: Tag, scene: Scene, views: dict[str, SpinView]) -> None:
        """From per-spin bearings and distances to a position: on the tag's plane in 2-D,
        else in 3-D; ``not_read`` when no spin read the tag."""
        if not tag.spins:
            tag.flag("not_read", "no reads in any spin")
        elif target.plane is not None:
            self.locate_2d(tag, scene.plane(target.plane), views)
        else:
            self.locate_3d(tag, views)

    # -------------------------------------------------------------------- hooks

    def prepare(self, capture: Capture, views: dict[str, SpinView]) -> State:
        """Hook: what the method computes once per capture, before any target (default:
        nothing). Every other hook receives it as ``state``."""
        return None  # type: ignore[return-value]

    @abstractmethod
    def observe(self, tag: TagEstimate, target: Tag, view: SpinView, state: State) -> SpinEstimate:
        """Hook: ``target`` in one spin that read it: its `SpinEstimate`, with
        ``bearing_rad`` and ``distance_m`` set where the method found them (either left
        None: the spin does not place the tag). Raise flags on ``tag``."""

    def locate_2d(self, tag: TagEstimate, plane: Plane, views: dict[str, SpinView]) -> None:
        """Hook: set ``tag.position_m`` (and ``covariance_m2``) on ``plane`` from
        ``tag.spins``. Default: the generalised Eq. 15 (`fix_on_plane`) from every spin
        with a bearing and a distance, their mean."""
        fixes = [fix_on_plane(tag, est, views[sid].antenna, plane, self.options.branch)
                 for sid, est in tag.spins.items()
                 if est.bearing_rad is not None and est.distance_m is not None]
        fixes = [f for f in fixes if f is not None]
        if fixes:
            tag.position_m = np.mean(fixes, axis=0)

    @abstractmethod
    def locate_3d(self, tag: TagEstimate, views: dict[str, SpinView]) -> None:
        """Hook: set ``tag.position_m`` (and ``covariance_m2``) of a tag without a plane
        from ``tag.spins``, flagging why where it cannot."""

    def review(self, tags: list[TagEstimate], state: State) -> None:
        """Hook: after every target is placed, compare them with each other (flag the ones
        that stand out); default: nothing."""

    def capture_warnings(self, state: State) -> dict[str, str]:
        """Hook: warnings about the whole capture (`antspin.estimate.WARNINGS` code -> reason),
        after `review`; default: none."""
        return {}

    def observe_reference(self, ref: Tag, view: SpinView, state: State) -> SpinEstimate:
        """Hook, called when ``reports_references``: reference ``ref`` in one spin that read
        it, for the viewers."""
        raise NotImplementedError(f"method {self.name!r} reports references but does not "
                                  "observe them")


__all__ = ["Method", "MethodOptions", "SpinView", "new_estimate", "spin_views"]
