"""What a method says about each tag, and the estimates file (``antspin-estimates``).

Every method returns `Estimates`: one `TagEstimate` per target (position or None, a
covariance where the method has one, flags with reasons) holding one `SpinEstimate` per
spin that saw the tag (bearing, distance, peak and the fitted curve the viewer draws).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .peaks import PeakFit

FORMAT = "antspin-estimates"
VERSION = 1

#: Flags a method may raise, and what each means (the reason text adds the specifics).
FLAGS = {
    "not_read": "the tag was never read in any spin",
    "too_few_reads": "too few reads to find a peak",
    "no_peak": "no RSSI maximum inside the reads (the parabola opens upward or peaks outside)",
    "fit_failed": "the peak fit could not be computed",
    "peak_refit": "the paper's peak fit failed; a re-centred or widened window found the maximum",
    "peak_fallback": "no window's parabola had a maximum; the centre of the denoised lobe was used",
    "double_lobe": "the reads form two lobes (back lobe or reflection); the strongest was used",
    "reference_missing": "fewer than two usable reference tags in the spin",
    "reference_degenerate": "the two references are at the same distance from the antenna",
    "reference_inconsistent": "the pair's RSSI does not fall with distance as path loss does (n not in 2-12)",
    "reference_substituted": "too few of the tag's own references; other references of the antenna used",
    "pathloss_fitted": "no usable reference pair; Eq. 1 with the exponent fitted to all references",
    "pathloss_free_space": "no usable reference pair; Eq. 1 with the free-space exponent (n = 4)",
    "no_time_correction": "no reference peak to correct t_start (Eq. 9); nominal timing used",
    "bearing_misses_plane": "the bearing ray never meets the tag's plane",
    "distance_implausible": "Eq. 14 gives a distance beyond any passive tag's range",
    "distance_short": "the distance is shorter than the bearing's reach; nearest point used",
    "needs_two_antennas": "3-D needs the tag seen from two antenna positions",
    "rays_parallel": "the two bearings do not cross in front of both antennas",
    "phase_unavailable": "too few carriers with phase to range by phase; path loss (Eq. 14) used",
    "no_phase": "the capture has no phase for this tag",
    "no_channel": "reads carry no carrier frequency, so phases cannot be paired",
    "single_channel": "fewer than two carrier frequencies near the bearing",
    # Diagnostics of `fused` (antspin.methods.fused): the tag is located, but look at it
    "lobe_sparse": "few reads on the main lobe: its centre rests on little",
    "lobe_one_sided": "the reads cover one side of the lobe only, so its centre is extrapolated",
    "lobe_noisy": "the reads scatter about the antenna pattern far more than the references' do",
    "lobe_distorted": "the lobe's centre moves when only its top is fitted: multipath bends the lobe",
    "lobe_asymmetric": "one skirt of the lobe is well above the pattern: shadowing or a reflection",
    "lobe_reflected": "the scene's reflectors lift one side of the lobe, so its centre may sit off the "
                      "tag's bearing",
    "phase_multipath": "many carriers' phases lie off the range line: multipath near the tag",
    "phase_uncalibrated": "no reference to calibrate the carriers' phase offsets; one offset assumed",
    "ranges_disagree": "the boresight RSSI and the phase range disagree beyond their errors",
    "fit_inconsistent": "the spins' bearings and ranges do not meet at one point",
    "uncertain": "the 95 % error radius is over twice the median of the capture's tags, or over half a "
                 "metre where the capture's median is within it",
    # Raised on located tags by the plausibility check every method ends with
    # (`antspin.plausibility`); the position is kept where it was estimated.
    "below_floor": "the position is below the floor, where no tag can be",
    "outside_volume": "the position is outside the room, or far outside the shelves, references "
                      "and antennas the capture describes",
    "height_ambiguous": "with the tag's own image paths taken out, its ranges fit another height about "
                        "as well",
    "height_clamped": "the height was forced, not measured: a too-short distance left the tag at "
                      "the antenna's height or the nearest point, or a fit stopped at its height bound",
}

#: Warnings about a whole capture, not one tag (`Estimates.warnings`): they hold for every
#: tag alike, so a tag's flags stay for what singles it out.
WARNINGS = {
    "references_disagree": "the references, located as targets, miss their positions beyond their fits",
    "positions_uncertain": "the median 95 % error radius of the capture's tags is over the method's "
                           "limit (`fused`'s uncertain_m, half a metre)",
    "lobes_reflected": "the scene's reflectors may bend most tags' lobes by more than half a shelf slot "
                       "at the tags: bearings count it, so the ellipses along the faces are wide",
    "errors_unmeasured": "no spin read two references: nothing measured the errors the fits cannot see, "
                         "so no covariance is given",
}

#: The flags that say a located tag's position is impossible or not measured: the tag is
#: drawn where it was estimated but marked, and counted in the summary as implausible.
IMPLAUSIBLE = ("below_floor", "outside_volume", "height_clamped")


@dataclass
class SpinEstimate:
    """One tag as seen in one spin."""

    spin: str
    bearing_rad: float | None = None
    distance_m: float | None = None
    peak_t_s: float | None = None
    peak_rssi_dbm: float | None = None
    fit: PeakFit | None = None
    details: dict[str, Any] = field(default_factory=dict)  # method-specific numbers
    flags: list[str] = field(default_factory=list)
    #: the RSSI model a method fitted where it is not §5.2's parabola (`fit`): times on the
    #: capture clock (unwrapped like the fit's), RSSI, and its name, for the viewers
    model_t_s: np.ndarray | None = None
    model_dbm: np.ndarray | None = None
    model_label: str | None = None


@dataclass
class TagEstimate:
    epc: str
    role: str = "target"
    position_m: np.ndarray | None = None
    covariance_m2: np.ndarray | None = None
    spins: dict[str, SpinEstimate] = field(default_factory=dict)
    flags: list[str] = field(default_factory=list)
    reasons: dict[str, str] = field(default_factory=dict)
    truth_m: np.ndarray | None = None
    plane: str | None = None
    #: 0-1, where a method scores its own result (`fused`); None where it does not
    quality: float | None = None

    def flag(self, code: str, reason: str | None = None) -> None:
        """Raise ``code`` (one of `FLAGS`) with a specific reason; the first reason is kept."""
        assert code in FLAGS, code
        if code not in self.flags:
            self.flags.append(code)
            self.reasons[code] = reason or FLAGS[code]

    @property
    def located(self) -> bool:
        return self.position_m is not None

    @property
    def implausible_flags(self) -> list[str]:
        """This tag's flags of `IMPLAUSIBLE`, in the order they were raised."""
        return [f for f in self.flags if f in IMPLAUSIBLE]

    @property
    def implausible(self) -> bool:
        """Located where no tag can be, or with a height that was not measured."""
        return self.located and any(f in IMPLAUSIBLE for f in self.flags)

    @property
    def error_m(self) -> float | None:
        if self.position_m is None or self.truth_m is None:
            return None
        return float(np.linalg.norm(self.position_m - self.truth_m))


def _num(x: float | None, digits: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def _finite(doc: Any) -> Any:
    """JSON has no NaN or infinity: they become null; numpy scalars become Python numbers."""
    if isinstance(doc, dict):
        return {k: _finite(v) for k, v in doc.items()}
    if isinstance(doc, list | tuple):
        return [_finite(v) for v in doc]
    if isinstance(doc, np.generic):
        doc = doc.item()
    if isinstance(doc, float) and not math.isfinite(doc):
        return None
    return doc


def _plain(value: Any) -> Any:
    """json's ``default`` for what `_finite` turns into Python numbers: numpy scalars."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _degrees(x: float | None) -> float | None:
    return None if x is None else _num(math.degrees(x) % 360.0, 3)


@dataclass
class Estimates:
    method: str
    tags: list[TagEstimate]
    references: list[TagEstimate] = field(default_factory=list)
    options: dict[str, Any] = field(default_factory=dict)
    #: warnings about the whole capture (`WARNINGS` code -> specific reason)
    warnings: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        unknown = set(self.warnings) - set(WARNINGS)
        assert not unknown, f"warnings not in WARNINGS: {sorted(unknown)}"

    def tag(self, epc: str) -> TagEstimate:
        return next(t for t in self.tags if t.epc == epc)

    @property
    def implausible_tags(self) -> list[TagEstimate]:
        """Located targets whose position is implausible (`TagEstimate.implausible`)."""
        return [t for t in self.tags if t.implausible]

    def implausible_counts(self) -> dict[str, int]:
        """How many located targets carry each flag of `IMPLAUSIBLE` (only those raised, in
        `IMPLAUSIBLE` order); a tag with two such flags counts under both."""
        counts = {f: sum(f in t.flags for t in self.implausible_tags) for f in IMPLAUSIBLE}
        return {f: n for f, n in counts.items() if n}

    def summary(self) -> dict[str, Any]:
        located = [t for t in self.tags if t.located]
        out: dict[str, Any] = {"located": len(located), "failed": len(self.tags) - len(located),
                               "implausible": len(self.implausible_tags),
                               "implausible_flags": self.implausible_counts()}
        errors = np.array([t.error_m for t in located if t.error_m is not None])
        if errors.size:
            out.update(mean_error_m=_num(errors.mean()), median_error_m=_num(np.median(errors)),
                       p90_error_m=_num(np.percentile(errors, 90)), max_error_m=_num(errors.max()))
        return out

    def to_json(self) -> dict[str, Any]:
        """The estimates document of the capture-format spec (extra keys are allowed)."""
        return _finite(self._document())

    def _document(self) -> dict[str, Any]:
        """`to_json` before `_finite`: numpy scalars, NaN and infinity left where they are."""

        def spin_doc(s: SpinEstimate) -> dict:
            doc = {"bearing_deg": _degrees(s.bearing_rad), "distance_m": _num(s.distance_m),
                   "peak_t": _num(s.peak_t_s), "peak_rssi_dbm": _num(s.peak_rssi_dbm, 3)}
            if s.fit is not None and s.fit.coeffs is not None:
                a, b, c = s.fit.coeffs
                doc["fit"] = {"a": a, "b": b, "c": c, "t_ref": s.fit.t_ref_s,
                              "window": [_num(s.fit.window_s[0]), _num(s.fit.window_s[1])],
                              "reads": int(s.fit.kept.sum())}
            doc.update({k: _num(v) if isinstance(v, float) else v for k, v in s.details.items()})
            if s.flags:
                doc["flags"] = list(s.flags)
            return doc

        def tag_doc(t: TagEstimate) -> dict:
            doc: dict[str, Any] = {
                "epc": t.epc,
                "position": None if t.position_m is None else [_num(v) for v in t.position_m],
                "spins": {k: spin_doc(s) for k, s in t.spins.items()},
                "flags": list(t.flags),
            }
            if t.reasons:
                doc["flag_reasons"] = dict(t.reasons)
            if t.covariance_m2 is not None:
                doc["covariance_m2"] = [[_num(v, 6) for v in row] for row in t.covariance_m2]
            if t.quality is not None:
                doc["quality"] = _num(t.quality, 3)
            if t.error_m is not None:
                doc["error_m"] = _num(t.error_m)
            return doc

        doc = {"format": FORMAT, "version": VERSION, "method": self.method,
               "tags": [tag_doc(t) for t in self.tags],
               "references": [tag_doc(t) for t in self.references],
               "summary": self.summary(), "options": self.options}
        if self.warnings:
            doc["warnings"] = dict(self.warnings)
        return doc

    def json_text(self) -> str:
        """The estimates document (`to_json`) as `write_json` writes it: a line per tag (and
        reference), each by json's C encoder (any indent sends the whole document through its
        pure-Python one, a third of `antspin locate`'s time on 1,000 tags); still a tag a
        line to read and diff."""
        def dumps(value) -> str:
            return json.dumps(value, allow_nan=False)

        def dumps_tag(doc) -> str:
            """A tag's line as `_finite` would leave it, by the C encoder alone where nothing
            in it is NaN or infinite (numpy floats are floats to it; other numpy scalars go
            through `_plain`); else through `_finite` first."""
            try:
                return json.dumps(doc, allow_nan=False, default=_plain)
            except ValueError:
                return dumps(_finite(doc))

        lines = []
        for key, value in self._document().items():
            if key in ("tags", "references") and value:
                body = ",\n".join("  " + dumps_tag(t) for t in value)
                lines.append(f" {dumps(key)}: [\n{body}\n ]")
            else:
                lines.append(f" {dumps(key)}: {dumps(_finite(value))}")
        return "{\n" + ",\n".join(lines) + "\n}\n"

    def csv_text(self) -> str:
        """One row per target: position in metres, error, flags (';'-separated)."""
        buf = io.StringIO(newline="")
        w = csv.writer(buf)
        w.writerow(["epc", "x_m", "y_m", "z_m", "error_m", "spins", "flags"])
        for t in self.tags:
            p = [""] * 3 if t.position_m is None else [f"{v:.4f}" for v in t.position_m]
            e = "" if t.error_m is None else f"{t.error_m:.4f}"
            w.writerow([t.epc, *p, e, ";".join(t.spins), ";".join(t.flags)])
        return buf.getvalue()

    def write_json(self, path: str | Path) -> None:
        Path(path).write_text(self.json_text(), encoding="utf-8")

    def write_csv(self, path: str | Path) -> None:
        """`csv_text` to a file (the csv module's CR-LF rows, as written before)."""
        with open(path, "w", newline="", encoding="utf-8") as fh:
            fh.write(self.csv_text())
