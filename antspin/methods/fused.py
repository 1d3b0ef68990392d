"""``fused``: our estimator. Every read, every reference and every spin in one solve per tag.

The papers throw information away: Shen et al. fit a parabola to ±15° of a lobe whose top
is flatter than the fading on it, range by RSSI from two references ignoring the
elevation pattern, and correct one timing offset; Wang et al. trust every phase. Here,
per capture (`FusedMethod.prepare`), for every spin:

1. **Bearing from the whole lobe** (`antspin.lobe`): the two-way pattern fitted to every
   read of the main segment with Huber weights and one RSSI offset per carrier; its
   width calibrated on the spin's reference tags (`antspin.lobe.calibrate_shape`).
2. **Timing from every reference** (`antspin.timing`): the start offset (latency and
   squint) and the turntable's speed error from the references' lobe centres, or the
   offset alone with an encoder or a single reference (Shen Eq. 9), named in the
   spin's ``timing`` detail.
3. **Path loss that knows the geometry** (`antspin.pathloss.PatternPathLoss`): P0 and n
   fitted to all references, the elevation pattern included, so a bottom-layer tag is
   not taken for a far one.
4. **Phase ranging** (`antspin.phase_ranging`): per-read pi jumps undone, the reader's
   per-carrier offsets calibrated on the references and freed of the phase the scene's
   specular reflectors add to each (`antspin.multipath`, `FusedMethod._multipath`), a
   robust slope that rejects the carriers multipath bent.
5. **Honest uncertainty**: every reference is located as if it were a target against
   the others (leave one out); the scatter beyond what the fits explain is added to every
   target's variance (`Systematic`: a random-effects estimate, kept off zero by Chung et
   al.'s prior, since two to eight references cannot show that nothing is left). The solve
   weighs by that estimate; the covariance it reports takes the moment estimate widened
   by Student's t for the few references it rests on (`excess_sd_predictive`), so two
   references do not buy the confidence of twenty.

Per tag (`FusedMethod.locate_2d` / `locate_3d`, one solver): the bearings of every spin,
the phase ranges and the boresight RSSI (through 3.) in one robust nonlinear least
squares (scipy's ``least_squares``, soft-L1 loss, Triggs et al., "Bundle adjustment - a
modern synthesis", 2000, §3.1 on robust costs) bounded by the shelf volume; on the tag's
plane a stiff constraint keeps it there. Where the height is free (3-D, or a vertical
face) the solve starts at the height of least cost over the whole span: multipath leaves
more than one valley in z. The position's covariance is the Gauss-Newton
one scaled by the residuals' Birge ratio. Diagnostics (lobe coverage, sparse or noisy
lobe, asymmetry, double lobe, carriers rejected, RSSI and phase ranges that disagree,
a fit that does not close, a wide ellipse) become flags with reasons, and a quality score
in [0, 1]; what holds for every tag (references that disagree, a capture whose median
ellipse is wide, no two references to measure the systematic error) is a warning on the
capture, not a flag on each tag.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .. import coupling, multipath, ripple
from .. import geometry as geo
from ..capture import Capture
from ..estimate import SpinEstimate, TagEstimate
from ..lobe import LobeFit, LobeShape, calibrate_shape, fit_lobes, pattern_db, pattern_slope_db
from ..multipath import GammaFit
from ..pathloss import PatternPathLoss, fit_pattern_pathloss
from ..phase_ranging import (
    ROUND_TRIP_RAD_PER_HZ_M,
    CarrierOffsets,
    CarrierPhases,
    PhaseRange,
    calibrate_carriers,
    carrier_phases,
    phase_ranges_many,
)
from ..plausibility import shelf_corners
from ..robust import excess_sd_predictive
from ..rotation import wrap_pi
from ..scene import Antenna, Plane, Scene, Tag
from ..timing import SpinTiming, fit_timing
from . import built_in_summary
from .base import Method, MethodOptions, SpinView
from .steps import SpinPeak, reference_distance, spin_peaks

#: One-way half-power beamwidth assumed for the lobe shape when neither the scene's
#: antenna nor any reference gives one: a 9 dBic UHF panel's (e.g. Laird S9028PCL, 70°).
DEFAULT_ONE_WAY_HPBW_DEG = 70.0
#: dB of carrier fade that divides a carrier's phase weight by 10 (0: no fade weighting)
FADE_WEIGHT_DB = 5.0
#: sd of the plane constraint (m): tight, but keeps the problem smooth.
PLANE_SD_M = 1e-3
#: RSSI lost to neighbours (dB) below which no tag is solved again: a tenth of the tags'
#: own spread about the path-loss line.
COUPLING_MIN_DB = 0.3
#: How far from where the first pass put a target its neighbours are looked for (m): as far
#: as a range error moves a tag on a face (a first pass's worst, on a dense face, is 0.5 m).
NEIGHBOUR_SEARCH_M = 1.0
#: ... and how far across a vertical face (m), beyond the loss's reach: a bearing's error at
#: a few metres (the references' scatter, 1-3 degrees) moves a tag a few centimetres across.
NEIGHBOUR_ACROSS_M = 0.1
#: Step of the height scan that starts a solve (`FusedMethod._height_valleys`), and the largest
#: |normal z| of a face counted as vertical (its height is free).
HEIGHT_SCAN_M = 0.02
VERTICAL_NORMAL_Z = 0.3
#: the step of the finite differences of a target's image-path shift (m): a wavelength of
#: excess path turns it, so the step is far below that, and far above float rounding
IMAGE_STEP_M = 1e-5
#: the robust cost (half a chi-square) by which another valley's solution must lose to the
#: best for the height to count as measured: chi-square 3.84, the 95 % likelihood-ratio
#: test of one parameter (Wilks), halved
AMBIGUOUS_COST = 3.84 / 2
#: chi-square's 95 % points on three and two degrees of freedom
CHI2_95_3D = 7.81
CHI2_95_2D = 5.99


@dataclass(frozen=True)
class FusedOptions(MethodOptions):
    """``peaks``, ``branch``: as `MethodOptions`. ``min_carriers``: calibrated carriers a
    phase range needs; ``min_carriers_uncalibrated``: carriers it needs where no reference
    calibrates them and one offset is assumed for all (two: Wang's dual-frequency range).
    ``max_distance_m``: the farthest a passive tag is ranged.
    ``phase_lobe_deg``: half-width of the lobe whose reads give a tag's phases.
    ``speed_prior_frac``: prior sd of the turntable's speed error. ``tolerance_m``: the 95 %
    radius at which a tag's quality halves (a shelf slot). ``uncertain_m``: the 95 % radius
    beyond which a tag is flagged ``uncertain`` whatever its neighbours (half a metre is no
    longer a shelf position), and the capture warned ``positions_uncertain`` where the
    median tag is beyond it. ``coupling``: once every target is placed, the RSSI its close
    neighbours take from each tag and reference (`antspin.coupling`) enters the path loss,
    and the targets are solved again. ``multipath``: with three references or more, their
    carrier offsets lose the phase the scene's reflectors add (`antspin.multipath`).
    ``reflector_gamma``: the |Gamma| assumed of the scene's reflectors where they bend a
    tag's lobe (`antspin.multipath.lobe_bend_rms_rad`), the shift taken into the bearing's sd
    (0: not); 0.3, the middle of wood, plasterboard and concrete at UHF (ITU-R P.2040-1,
    Table 3: relative permittivities 1.99, 2.94 and 5.31, |Gamma| 0.17-0.40 at normal incidence).
    ``ripple_phase``: each tag's carrier phases lose the phase its RSSI ripple across the
    carriers implies for a causal channel (`antspin.ripple`), before calibration and ranging.
    ``target_images``: a target's phase range loses, at every position the solve tries, the
    shift its own image paths add (`antspin.multipath.shift_at_m`), at the Gamma fitted on the
    references, else the floor's prior (`antspin.multipath.FLOOR_GAMMA_PRIOR`), which then
    corrects the references' carrier offsets as well."""

    min_carriers: int = 5
    min_carriers_uncalibrated: int = 2
    max_distance_m: float = 20.0
    phase_lobe_deg: float = 30.0
    speed_prior_frac: float = 0.01
    tolerance_m: float = 0.15
    uncertain_m: float = 0.5
    coupling: bool = True
    multipath: bool = True
    reflector_gamma: float = 0.3
    ripple_phase: bool = True
    target_images: bool = True


@dataclass
class TagLobe:
    """A tag's lobe in one spin: the fit, the progress at its centre, its phases."""

    fit: LobeFit | None
    progress_rad: float = math.nan
    phases: CarrierPhases | None = None
    note: tuple[str, str] | None = None  # §5.2's double_lobe note, if any
    reads: int = 0
    #: how far the centre moves when only the lobe's top half is fitted, beyond what the
    #: narrower fit's own noise explains (rad): a lobe distorted by multipath
    distortion_rad: float = 0.0
    shift_rad: float = 0.0
    #: about how far taking out the phase its RSSI ripple implies moves the lobe's phase
    #: range (m; `antspin.ripple`), None where none was taken out
    ripple_shift_m: float | None = None

    @property
    def se_rad(self) -> float:
        """The centre's standard error with the distortion counted in."""
        return math.hypot(self.fit.se_rad, self.distortion_rad)


class ImageShift:
    """A target's image-path shift of one range as a function of its position
    (`antspin.multipath.shift_at_m`, rows at a time): at a point with its gradient by central
    differences, the seven points in one call (a solve asks for the gradient where it has
    just asked for the value), and the height scan's points computed at once beforehand
    (`prime`) and looked up."""

    def __init__(self, rows):
        self._rows = rows
        self._known: dict[tuple[float, ...], float] = {}
        self._slope: tuple[tuple[float, ...], np.ndarray] | None = None

    def prime(self, points_m: np.ndarray) -> None:
        self._known.update(zip(map(tuple, points_m.tolist()), self._rows(points_m).tolist(), strict=True))

    def at(self, p_m: np.ndarray) -> float:
        key = tuple(p_m.tolist())
        if key not in self._known:
            h = np.eye(3) * IMAGE_STEP_M
            s = self._rows(np.vstack([p_m[None], p_m + h, p_m - h]))
            self._known[key] = float(s[0])
            self._slope = (key, (s[1:4] - s[4:]) / (2 * IMAGE_STEP_M))
        return self._known[key]

    def gradient(self, p_m: np.ndarray) -> np.ndarray:
        key = tuple(p_m.tolist())
        if self._slope is None or self._slope[0] != key:
            self._known.pop(key, None)  # (a primed point has its value, not its slope)
            self.at(p_m)
        return self._slope[1]


@dataclass
class SpinCalibration:
    """What the references of one spin give every target of it."""

    shape: LobeShape
    timing: SpinTiming
    offsets: dict[str, CarrierOffsets]  # by reference EPC: its own carrier offsets
    reference_sigma_db: float  # median residual scale of the references' lobe fits
    references: list[str] = field(default_factory=list)
    #: the shared reflection coefficient its references' carrier offsets were corrected for
    multipath: GammaFit | None = None
    #: each scene reflector's Gamma the references' offsets were corrected for, and the
    #: targets' ranges are (None: neither); the floor's prior where ``multipath`` is None
    image_gamma: np.ndarray | None = None


@dataclass(frozen=True)
class Systematic:
    """Error the fits cannot see, measured on the references (leave one out): the sd of
    their bearing and range residuals beyond their formal sds, for the solve's weights,
    and the wider one for the covariance (`antspin.robust.excess_sd_predictive`)."""

    bearing_sd_rad: float = 0.0
    range_sd_m: float = 0.0
    bearing_wide_sd_rad: float = 0.0
    range_wide_sd_m: float = 0.0
    bearings: int = 0
    ranges: int = 0


@dataclass
class FusedState:
    """Per capture: each spin's lobes by EPC and calibration, the path loss, the systematic
    error measured on the references and the volume the tags may be in."""

    lobes: dict[str, dict[str, TagLobe]]
    calibration: dict[str, SpinCalibration]
    pathloss: PatternPathLoss | None
    systematic: Systematic
    bounds: tuple[np.ndarray, np.ndarray] | None
    radius95_m: dict[str, float] = field(default_factory=dict)  # filled as targets are placed
    #: each target's RSSI lost to its neighbours (dB), once the first pass placed them
    coupling_db: dict[str, float] = field(default_factory=dict)
    #: where a target's neighbours are, for the second pass to take its loss to them at
    #: every candidate position (`antspin.coupling.loss_at_db`); targets on dense faces only
    coupling_near: dict[str, np.ndarray] = field(default_factory=dict)
    #: what a target's solve needs to run again: its views, plane and flags before it
    solves: dict[str, tuple] = field(default_factory=dict)
    scene: Scene | None = None
    views: dict[str, SpinView] = field(default_factory=dict)
    #: warnings about the whole capture (`antspin.estimate.WARNINGS`), raised in `review`
    warnings: dict[str, str] = field(default_factory=dict)
    #: each spin's targets' phase ranges by EPC (`FusedMethod._target_ranges`)
    ranges: dict[str, dict] = field(default_factory=dict)
    #: the scene's specular reflectors (`antspin.multipath.scene_reflectors`)
    reflectors: list[multipath.SceneReflector] = field(default_factory=list)
    #: (EPC, spin) -> its bearing's (sd, wide sd) in degrees before the reflectors' bend
    unbent: dict[tuple[str, str], tuple[float, float]] = field(default_factory=dict)


def elevation_rad(antenna: Antenna, centre_m: np.ndarray, point_m: np.ndarray) -> float:
    """Elevation of ``point_m`` from the boresight of an antenna facing it (tilt removed)."""
    d = point_m - centre_m
    return math.atan2(float(d[2]), float(math.hypot(d[0], d[1]))) - antenna.tilt_rad


def volume_bounds(scene: Scene, margin_m: float = 0.15) -> tuple[np.ndarray, np.ndarray] | None:
    """The box the targets may be in: the shelves' (yaw included) widened by ``margin_m``,
    cut to the room; the room alone without shelves; None without either."""
    lo = hi = None
    if scene.shelves:
        corners = np.concatenate([shelf_corners(s) for s in scene.shelves])
        lo, hi = corners.min(axis=0) - margin_m, corners.max(axis=0) + margin_m
    if scene.room is not None:
        rlo, rhi = np.asarray(scene.room.min_m, float), np.asarray(scene.room.max_m, float)
        lo = rlo if lo is None else np.maximum(lo, rlo)
        hi = rhi if hi is None else np.minimum(hi, rhi)
    if lo is None or np.any(hi <= lo):
        return None
    return lo, hi


class FusedMethod(Method[FusedState]):
    name = "fused"
    summary = built_in_summary("fused")
    reference = ("this project; lobe fit after Balanis (Antenna Theory §2.5), phase ranging after Zhou & "
                 "Griffin, IEEE AWPL 2012")
    Options = FusedOptions
    options: FusedOptions

    # -------------------------------------------------------------------- per capture

    def prepare(self, capture: Capture, views: dict[str, SpinView]) -> FusedState:
        """Lobes of every tag of every spin, each spin's calibration on its references, the
        path loss over all of them and the leave-one-out systematic error (module docstring)."""
        scene = capture.scene
        reflectors = multipath.scene_reflectors(scene)
        lobes: dict[str, dict[str, TagLobe]] = {}
        calibration: dict[str, SpinCalibration] = {}
        for sid, view in views.items():
            peaks = spin_peaks(view, capture, self.options.peaks)
            lobes[sid], calibration[sid] = self._spin(view, capture, peaks, reflectors)
        pathloss = self._pathloss(views, lobes, calibration, scene)
        systematic = self._systematic(views, lobes, calibration, scene)
        ranges = {sid: self._target_ranges(lobes[sid], calibration[sid], scene) for sid in views}
        state = FusedState(lobes, calibration, pathloss, systematic, volume_bounds(scene), scene=scene,
                           views=views, ranges=ranges, reflectors=reflectors)
        self._state = state  # the placement hooks take no state: this call's, read back there
        return state

    def _prior_shape(self, antenna: Antenna) -> LobeShape:
        if antenna.beamwidth_rad is not None:
            return LobeShape.from_one_way_hpbw(antenna.beamwidth_rad, "scene")
        return LobeShape.from_one_way_hpbw(math.radians(DEFAULT_ONE_WAY_HPBW_DEG), "default")

    def _lobe_reads(self, view: SpinView, capture: Capture, peak: SpinPeak, epc: str):
        """(azimuths, RSSI, carriers, guess, times, indices) of a tag's main segment, or None
        without a §5.2 lobe to start from."""
        fit = peak.est.fit
        if fit is None or not fit.block.any():
            return None
        idx = view.reads[epc]
        block = fit.block
        t = fit.t_s[block]
        r = fit.rssi_dbm[block]
        if peak.t_s is not None:
            lo, hi = fit.window_s
            t_peak = peak.t_s if lo - 1e-9 <= peak.t_s <= hi + 1e-9 else peak.t_s + fit.turn_s
        else:  # §5.2 found no maximum: start from the strongest reads of the segment
            t_peak = float(np.median(t[r >= np.max(r) - 1.0]))
        az = np.asarray(view.rotation.azimuth_rad(t), dtype=float)
        guess = float(view.rotation.azimuth_rad(t_peak))
        ch = capture.reads.channel_mhz[idx][block]
        return az, r, ch, guess, t, idx[block]

    def _spin(self, view: SpinView, capture: Capture, peaks: dict[str, SpinPeak],
              reflectors: list[multipath.SceneReflector]) -> tuple[dict[str, TagLobe], SpinCalibration]:
        scene, reads = capture.scene, capture.reads
        inputs = {epc: self._lobe_reads(view, capture, p, epc) for epc, p in peaks.items()}
        refs = [r for r in scene.references if inputs.get(r.epc) is not None and r.position_m is not None]
        prior = self._prior_shape(view.antenna)
        shape = calibrate_shape([inputs[r.epc][:4] for r in refs], prior) if refs else prior
        lobes: dict[str, TagLobe] = {}
        ready = [epc for epc, got in inputs.items() if got is not None]
        fits = dict(zip(ready, fit_lobes([inputs[e][:4] for e in ready], [shape] * len(ready)), strict=True))
        fitted = [e for e in ready if fits[e] is not None]
        # the centre refitted on the lobe's top half (`_distortion`)
        tops = fit_lobes([(*inputs[e][:3], fits[e].phi_rad) for e in fitted], [shape] * len(fitted),
                         math.radians(6.0), half_windows_rad=[shape.half_window_rad / 2] * len(fitted))
        tops = dict(zip(fitted, tops, strict=True))
        for epc, got in inputs.items():
            note = next(((f, why) for f, why in (peaks[epc].est.fit.notes if peaks[epc].est.fit else ())
                         if f == "double_lobe"), None)
            fit = fits.get(epc)
            if fit is None:
                count = int(view.reads[epc].size) if got is None else int(got[0].size)
                lobes[epc] = TagLobe(None, note=note, reads=count)
                continue
            az, r, ch, guess, t, idx = got
            # progress at the centre: the spin's own, wrapped into [0, 2 pi)
            progress = float((view.spin.direction * (fit.phi_rad - view.rotation.start_azimuth_rad))
                             % (2 * math.pi))
            near = np.abs(az - fit.phi_rad) <= math.radians(self.options.phase_lobe_deg)
            phases = carrier_phases(reads.phase_rad[idx[near]], reads.channel_mhz[idx[near]])
            ripple_m = None
            if self.options.ripple_phase:
                phases, ripple_m = self._without_ripple(phases, fit, shape.q, az[near], r[near],
                                                        reads.phase_rad[idx[near]], ch[near])
            shift, distortion = self._distortion(fit, tops[epc])
            lobes[epc] = TagLobe(fit, progress, phases, note, int(az.size), distortion, shift, ripple_m)
        fitted = [r for r in refs if lobes[r.epc].fit is not None]
        timing = self._timing(view, fitted, lobes, exclude=None)
        offsets = self._offsets(view, fitted, lobes)
        fit, gamma = None, None
        if self.options.multipath:
            mp = self._multipath(view, fitted, lobes, offsets, scene, shape.q, reflectors)
            if mp is not None:
                fit, offsets = mp
                gamma = np.full(len(reflectors), fit.gamma)
            elif self.options.target_images and fitted and np.any(prior := multipath.prior_gamma(reflectors)):
                # nothing measured Gamma: the floor's prior, for the references as for the targets
                gamma = prior
                offsets = self._without_images(view, fitted, lobes, offsets, scene, shape.q, reflectors,
                                               gamma)
        if not self.options.target_images:
            gamma = None
        ref_sigma = float(np.median([lobes[r.epc].fit.sigma_db for r in fitted])) if fitted else math.nan
        return lobes, SpinCalibration(shape, timing, offsets, ref_sigma, [r.epc for r in fitted], fit, gamma)

    @staticmethod
    def _without_ripple(phases: CarrierPhases, fit: LobeFit, q: float, az: np.ndarray, rssi_dbm: np.ndarray,
                        phase_rad: np.ndarray, channel_mhz: np.ndarray) -> tuple[CarrierPhases, float | None]:
        """The tag's carrier phases less what its reflections add (`antspin.ripple`): from
        the same reads, each carrier's RSSI about the fitted lobe, and that mean's error; and
        the range the removed phase's slope is worth (m), None where nothing was removed."""
        ok = ~np.isnan(phase_rad) & ~np.isnan(channel_mhz)  # the reads `carrier_phases` used
        carriers, code = np.unique(channel_mhz[ok], return_inverse=True)
        if carriers.size != phases.carriers:
            return phases, None
        resid = rssi_dbm[ok] - (fit.amplitude_dbm + pattern_db(az[ok] - fit.phi_rad, q))
        n = np.bincount(code, minlength=carriers.size)
        mean = np.bincount(code, weights=resid, minlength=carriers.size) / np.maximum(n, 1)
        extra = ripple.ripple_phase_rad(phases.f_hz, mean, fit.sigma_db / np.sqrt(np.maximum(n, 1)))
        if not extra.any() or not np.all(np.isfinite(extra)):
            return phases, None
        f = phases.f_hz - phases.f_hz.mean()
        shift_m = -float(f @ extra / (f @ f) / ROUND_TRIP_RAD_PER_HZ_M)  # (less phase slope, less range)
        freed = dataclasses.replace(phases, phase_rad=np.angle(np.exp(1j * (phases.phase_rad - extra))))
        return freed, shift_m

    def _multipath(self, view: SpinView, refs: list[Tag], lobes: dict[str, TagLobe],
                   offsets: dict[str, CarrierOffsets], scene: Scene, q: float,
                   reflectors: list[multipath.SceneReflector]
                   ) -> tuple[GammaFit, dict[str, CarrierOffsets]] | None:
        """The references' carrier offsets without the phase the scene's reflectors add to each
        (`antspin.multipath`): their positions are known, so their image paths are, up to
        the shared Gamma fitted on their leave-one-out ranges. A target's own image paths
        are left to the systematic error: they depend on where it is, by a phase that turns
        every half wavelength of excess path. None where the fit is not significant."""
        used = [r for r in refs if r.epc in offsets]
        if len(used) < 3:
            return None
        shifts, paths = {}, {}
        for r in used:
            centre = view.antenna.phase_centre_m(self._true_bearing(view.antenna, r))
            paths[r.epc] = multipath.image_paths(view.antenna, centre, r.position_m, q, reflectors, scene)
            excess, rel = paths[r.epc]
            f = lobes[r.epc].phases.f_hz
            shifts[r.epc] = np.array([float(multipath.apparent_shift_m(excess, rel, g, f)[0])
                                      for g in multipath.GAMMA_GRID])
        res, model = [], []
        for r in used:
            # reference r against each other's offsets, combined as `_ranges` combines them
            pairs = self._ranges_by_reference(lobes[r.epc].phases, offsets, r.epc, lobes[r.epc].fit)
            if not pairs:
                continue
            w = np.array([1.0 / g.se_m ** 2 for g in pairs.values()])  # `_combine`'s weights
            theirs = np.array([shifts[e] for e in pairs])
            res.append(self._combine(list(pairs.values()))[0] - reference_distance(view.antenna, r))
            model.append(shifts[r.epc] - w @ theirs / np.sum(w))
        fit = multipath.fit_gamma(np.array(res), np.array(model)) if len(res) >= 3 else None
        if fit is None:
            return None
        return fit, self._without_images(view, used, lobes, offsets, scene, q, reflectors, fit.gamma, paths)

    def _without_images(self, view: SpinView, refs: list[Tag], lobes: dict[str, TagLobe],
                        offsets: dict[str, CarrierOffsets], scene: Scene, q: float,
                        reflectors: list[multipath.SceneReflector], gamma, paths: dict | None = None
                        ) -> dict[str, CarrierOffsets]:
        """The references' carrier offsets less the phase their image paths add at ``gamma``
        (one for all reflectors, or one each): their positions are known, so are their paths."""
        out = dict(offsets)
        for r in refs:
            if r.epc not in offsets:
                continue
            off = offsets[r.epc]
            if paths is not None and r.epc in paths:
                excess, rel = paths[r.epc]
            else:
                centre = view.antenna.phase_centre_m(self._true_bearing(view.antenna, r))
                excess, rel = multipath.image_paths(view.antenna, centre, r.position_m, q, reflectors, scene)
            extra = multipath.extra_phase_rad(excess, rel, gamma, off.f_hz)[0]
            out[r.epc] = dataclasses.replace(off, offset_rad=off.offset_rad - extra)
        return out

    def _target_ranges(self, lobes: dict[str, TagLobe], cal: SpinCalibration, scene: Scene) -> dict:
        """Every target's phase range in one spin (`_ranges`), by EPC: against each reference's
        carrier offsets, or one common offset without any (Wang's dual-frequency range, two
        carriers, only where the scene has no reference at all: elsewhere a spin that missed
        them still ranges by path loss)."""
        offsets = cal.offsets if cal.references else {"": CarrierOffsets.assume_common()}
        epcs = [t.epc for t in scene.targets if t.epc in lobes and lobes[t.epc].fit is not None]
        got = self._ranges([(lobes[e].phases, lobes[e].fit) for e in epcs], offsets,
                           min_carriers=None if scene.references else self.options.min_carriers_uncalibrated)
        return dict(zip(epcs, got, strict=True))

    @staticmethod
    def _distortion(fit: LobeFit, top: LobeFit | None) -> tuple[float, float]:
        """The centre fitted to the lobe's top half only (``top``), against the whole lobe's: a
        lobe that multipath or shadowing bent is no longer the pattern, and its centre then
        depends on how much of it is fitted. The shift, and its part beyond the nested fits'
        noise (``sqrt(max(0, shift^2 - (se_top^2 - se_all^2)))``), taken as the centre's model
        error."""
        if top is None:
            return 0.0, 0.0
        shift = top.phi_rad - fit.phi_rad
        noise2 = max(top.se_rad ** 2 - fit.se_rad ** 2, 0.0)
        return shift, math.sqrt(max(shift * shift - noise2, 0.0))

    def _timing(self, view: SpinView, refs: list[Tag], lobes: dict[str, TagLobe], exclude: str | None
                ) -> SpinTiming:
        use = [r for r in refs if r.epc != exclude]
        truth = [self._true_bearing(view.antenna, r) for r in use]
        return fit_timing(np.array([lobes[r.epc].progress_rad for r in use]),
                          np.array([float(wrap_pi(b - lobes[r.epc].fit.phi_rad)) for r, b in zip(use, truth,
                                                                                                   strict=True)]),
                          np.array([lobes[r.epc].se_rad for r in use]), view.rotation.has_motion,
                          self.options.speed_prior_frac)

    @staticmethod
    def _true_bearing(antenna: Antenna, tag: Tag) -> float:
        d = tag.position_m - antenna.position_m
        return math.atan2(d[1], d[0])

    @staticmethod
    def _offsets(view: SpinView, refs: list[Tag], lobes: dict[str, TagLobe]) -> dict[str, CarrierOffsets]:
        """Each reference's own carrier offsets: pooling them would mix, carrier by carrier,
        references whose multipath differs, and bend the line a target's phases lie on."""
        out = {}
        for r in refs:
            if lobes[r.epc].phases is not None:
                got = calibrate_carriers([(lobes[r.epc].phases, reference_distance(view.antenna, r))])
                if got is not None:
                    out[r.epc] = got
        return out

    def _range(self, phases: CarrierPhases | None, offsets: dict[str, CarrierOffsets],
               exclude: str | None = None, fit: LobeFit | None = None, min_carriers: int | None = None
               ) -> tuple[float, float, float, list[PhaseRange]] | None:
        """`_ranges` of one tag."""
        return self._ranges([(phases, fit)], offsets, exclude, min_carriers)[0]

    @staticmethod
    def _carrier_weight(phases: CarrierPhases, fit: LobeFit | None) -> np.ndarray | None:
        """Each carrier's weight in a phase range: a carrier in a multipath fade (its RSSI offset
        below the others) has its phase pulled furthest by the paths that cancel it, and counts
        less."""
        if fit is None or not FADE_WEIGHT_DB:
            return None
        a = np.array([fit.carrier_offsets_db.get(f / 1e6, 0.0) for f in phases.f_hz])
        return 10 ** (np.clip(a, -12.0, 0.0) / FADE_WEIGHT_DB)

    def _ranges_by_reference(self, phases: CarrierPhases | None, offsets: dict[str, CarrierOffsets],
                             exclude: str, fit: LobeFit | None) -> dict[str, PhaseRange]:
        """A tag's phase range against each reference's offsets but ``exclude``'s, by EPC (those
        that give one): what `_ranges` combines."""
        if phases is None or not phases.carriers:
            return {}
        names = [epc for epc in offsets if epc != exclude]
        weight = self._carrier_weight(phases, fit)
        got = phase_ranges_many([phases], [offsets[e] for e in names], self.options.max_distance_m,
                                self.options.min_carriers, carrier_weights=[weight])[0]
        return {e: g for e, g in zip(names, got, strict=True) if g is not None}

    def _ranges(self, tags: list[tuple[CarrierPhases | None, LobeFit | None]],
                offsets: dict[str, CarrierOffsets], exclude: str | None = None,
                min_carriers: int | None = None
                ) -> list[tuple[float, float, float, list[PhaseRange]] | None]:
        """Each tag's (phases, lobe fit) phase range against every reference's offsets but
        ``exclude``'s, all in one search (`phase_ranges_many`), combined by inverse variance:
        (distance, its se, the references' spread, the ranges); None where no reference
        gives one. ``min_carriers``: default the option's."""
        use = [i for i, (ph, _) in enumerate(tags) if ph is not None and ph.carriers]
        weights = [self._carrier_weight(*tags[i]) for i in use]
        calibrations = [off for epc, off in offsets.items() if epc != exclude]
        every = phase_ranges_many([tags[i][0] for i in use], calibrations, self.options.max_distance_m,
                                  self.options.min_carriers if min_carriers is None else min_carriers,
                                  carrier_weights=weights)
        out: list[tuple[float, float, float, list[PhaseRange]] | None] = [None] * len(tags)
        for i, got in zip(use, every, strict=True):
            got = [g for g in got if g is not None]
            if got:
                out[i] = self._combine(got)
        return out

    @staticmethod
    def _combine(got: list[PhaseRange]) -> tuple[float, float, float, list[PhaseRange]]:
        """A tag's ranges against several references' offsets, combined by inverse variance:
        (distance, its se, the references' weighted spread, the ranges)."""
        d = np.array([g.distance_m for g in got])
        w = 1.0 / np.array([g.se_m for g in got]) ** 2
        mean = float(np.sum(w * d) / np.sum(w))
        se = math.sqrt(1.0 / float(np.sum(w)))
        spread = float(np.sqrt(np.sum(w * (d - mean) ** 2) / np.sum(w))) if d.size > 1 else 0.0
        return mean, se, spread, got

    def _pathloss(self, views, lobes, calibration, scene: Scene, lost_db: dict[str, float] | None = None
                  ) -> PatternPathLoss | None:
        """`fit_pattern_pathloss` over every spin's references; ``lost_db``: the RSSI each
        reference loses to its neighbours (`antspin.coupling`), by EPC."""
        amp, dist, elev, ant = [], [], [], []
        q = None
        for sid, view in views.items():
            cal = calibration[sid]
            q = cal.shape.q if q is None or cal.shape.source == "references" else q
            for epc in cal.references:
                ref = scene.tag(epc)
                centre = view.antenna.phase_centre_m(self._true_bearing(view.antenna, ref))
                amp.append(lobes[sid][epc].fit.amplitude_dbm)
                dist.append(float(np.linalg.norm(ref.position_m - centre)))
                elev.append(float(pattern_db(np.array(elevation_rad(view.antenna, centre, ref.position_m)),
                                             cal.shape.q)) - (lost_db or {}).get(epc, 0.0))
                ant.append(view.antenna.id)
        if q is None:
            return None
        return fit_pattern_pathloss(amp, dist, elev, ant, q)

    def _systematic(self, views, lobes, calibration, scene: Scene) -> Systematic:
        """Leave one out: each reference's bearing from the others' timing and its phase range
        from the others' carrier offsets, against its known bearing and distance."""
        b_res, b_sd, r_res, r_sd, ranged = [], [], [], [], set()
        for sid, view in views.items():
            refs = [scene.tag(e) for e in calibration[sid].references]
            if len(refs) < 2:
                continue
            for r in refs:
                lobe = lobes[sid][r.epc]
                timing = self._timing(view, refs, lobes[sid], exclude=r.epc)
                bearing, se_t = timing.bearing(lobe.fit.phi_rad, lobe.progress_rad)
                b_res.append(float(wrap_pi(bearing - self._true_bearing(view.antenna, r))))
                b_sd.append(math.hypot(lobe.se_rad, se_t))
                got = self._range(lobe.phases, calibration[sid].offsets, exclude=r.epc, fit=lobe.fit)
                if got is not None:
                    r_res.append(got[0] - reference_distance(view.antenna, r))
                    r_sd.append(got[1])
                    ranged.add((sid, r.epc))
        b, bw = excess_sd_predictive(b_res, b_sd, len(b_res))
        r, rw = excess_sd_predictive(r_res, r_sd, len(ranged))
        # a reference left out is ranged against k - 1 others, a target against all k: its
        # share of the references' own errors is smaller by (1 + 1/k) / (1 + 1/(k - 1))
        k = max((len(calibration[sid].references) for sid in views), default=0)
        if k >= 2:
            share = math.sqrt((1 + 1 / k) / (1 + 1 / (k - 1)))
            r, rw = r * share, rw * share
        return Systematic(b, r, bw, rw, len(b_res), len(r_res))

    # -------------------------------------------------------------------- per spin

    def observe(self, tag: TagEstimate, target: Tag, view: SpinView, state: FusedState) -> SpinEstimate:
        """Bearing (lobe fit, reference timing) and phase range of one target in one spin,
        each with its standard deviation; the boresight RSSI for the path-loss term."""
        sid = view.spin.id
        lobe, cal = state.lobes[sid][target.epc], state.calibration[sid]
        est = SpinEstimate(spin=sid)
        if lobe.note is not None:
            tag.flag("double_lobe", f"spin {sid}: {lobe.note[1]}")
        if lobe.fit is None:
            tag.flag("too_few_reads", f"spin {sid}: {lobe.reads} reads in the main segment, fewer than "
                     "a lobe fit needs (5 within its window)")
            return est
        fit = lobe.fit
        bearing, se_timing = cal.timing.bearing(fit.phi_rad, lobe.progress_rad)
        formal2 = lobe.se_rad ** 2 + se_timing ** 2
        sysm = state.systematic
        bearing_sd = math.sqrt(formal2 + sysm.bearing_sd_rad ** 2)
        est.details["bearing_sd_wide_deg"] = math.degrees(math.sqrt(formal2 + sysm.bearing_wide_sd_rad ** 2))
        est.bearing_rad = float(wrap_pi(bearing))
        est.peak_rssi_dbm = fit.amplitude_dbm
        est.peak_t_s = float(view.rotation.time_at_progress(lobe.progress_rad))
        # the fitted pattern over the lobe, for the viewers' traces (carrier offsets average 0)
        # (in the reads' unwrapped frame: a lobe across a 360-degree spin's start runs past its end)
        psi = fit.phi_rad + np.linspace(-1.0, 1.0, 61) * cal.shape.half_window_rad
        progress = view.spin.direction * (psi - view.rotation.start_azimuth_rad)
        est.model_t_s = np.asarray(view.rotation.time_at_progress(progress), dtype=float)
        est.model_dbm = fit.amplitude_dbm + pattern_db(psi - fit.phi_rad, cal.shape.q)
        est.model_label = "pattern fit"
        est.details["time_correction_s"] = float(wrap_pi(bearing - fit.phi_rad)) * view.spin.direction \
            / view.spin.rate_rad_s
        est.details.update(bearing_sd_deg=math.degrees(bearing_sd), lobe_reads=fit.reads,
                           lobe_sigma_db=fit.sigma_db, lobe_coverage_deg=math.degrees(fit.coverage_rad),
                           lobe_asymmetry_db=fit.asymmetry_db,
                           lobe_hpbw_deg=math.degrees(cal.shape.two_way_hpbw_rad),
                           lobe_shape=cal.shape.source,
                           timing=cal.timing.source, speed_error=cal.timing.speed_error_frac,
                           time_offset_deg=math.degrees(cal.timing.offset_rad))
        self._lobe_flags(tag, sid, fit, cal)
        est.details.update(lobe_distortion_deg=math.degrees(lobe.distortion_rad),
                           lobe_top_shift_deg=math.degrees(lobe.shift_rad))
        if not cal.references:
            tag.flag("no_time_correction", f"spin {sid}: no reference lobe; nominal timing, default "
                     "lobe width")
        got = state.ranges[sid].get(target.epc)  # the phase range (`_target_ranges`)
        if got is not None and not cal.references:
            tag.flag("phase_uncalibrated", f"spin {sid}: no reference to calibrate the carriers' phase "
                     "offsets; the reader is taken to have one offset for all")
        if got is not None:
            distance, se, spread, ranges = got
            formal2 = se ** 2 + spread ** 2
            sd = math.sqrt(formal2 + sysm.range_sd_m ** 2)
            est.details["phase_range_sd_wide_m"] = math.sqrt(formal2 + sysm.range_wide_sd_m ** 2)
            rejected = sorted({f for g in ranges for f in g.rejected})
            carriers = max(g.carriers for g in ranges)
            est.details.update(phase_range_m=distance, phase_range_sd_m=sd, phase_carriers=carriers,
                               phase_rejected_mhz=rejected, phase_jumps_undone=lobe.phases.jumps,
                               phase_spread_mhz=max(g.spread_mhz for g in ranges),
                               phase_reference_spread_m=spread)
            if lobe.ripple_shift_m is not None:
                est.details["phase_ripple_shift_m"] = lobe.ripple_shift_m
            mp = cal.multipath  # the references' offsets were corrected for the room's image paths
            if mp is not None:
                est.details.update(multipath_gamma=mp.gamma,
                                   multipath_reference_rms_m=[mp.rms_before_m, mp.rms_after_m])
            elif cal.image_gamma is not None:  # not measured: the floor's prior
                est.details["multipath_gamma_assumed"] = multipath.FLOOR_GAMMA_PRIOR
            if len(rejected) > 0.25 * (carriers + len(rejected)):
                tag.flag("phase_multipath", f"spin {sid}: {len(rejected)} of {carriers + len(rejected)} "
                         "carriers off the phase line (multipath)")
        else:
            n = lobe.phases.carriers if lobe.phases is not None else 0
            tag.flag("phase_unavailable", f"spin {sid}: {n} carrier(s) with phase near the lobe, no phase "
                     "range; ranged by the boresight RSSI")
        return est

    def _lobe_flags(self, tag: TagEstimate, sid: str, fit: LobeFit, cal: SpinCalibration) -> None:
        half = cal.shape.two_way_hpbw_rad / 2
        if fit.reads < 10:
            tag.flag("lobe_sparse", f"spin {sid}: {fit.reads} reads on the lobe")
        if fit.coverage_rad < 0.5 * half:
            tag.flag("lobe_one_sided", f"spin {sid}: reads reach {math.degrees(fit.left_rad):.0f}° left and "
                     f"{math.degrees(fit.right_rad):.0f}° right of the centre, less than half the "
                     f"half-power half-width ({math.degrees(half):.0f}°) on one side")
        ref = cal.reference_sigma_db if math.isfinite(cal.reference_sigma_db) else 1.0
        if fit.sigma_db > max(2.0 * ref, 2.0):
            tag.flag("lobe_noisy", f"spin {sid}: reads scatter {fit.sigma_db:.1f} dB about the pattern, the "
                     f"references {ref:.1f} dB")
        if math.isfinite(fit.asymmetry_db) and abs(fit.asymmetry_db) > max(3.0, 3.0 * ref):
            side = "right" if fit.asymmetry_db > 0 else "left"
            tag.flag("lobe_asymmetric", f"spin {sid}: the {side} skirt is {abs(fit.asymmetry_db):.1f} dB "
                     "above the pattern (shadowing or a reflection near the beam)")

    # -------------------------------------------------------------------- geometry

    def locate_2d(self, tag: TagEstimate, plane: Plane, views: dict[str, SpinView]) -> None:
        """The joint solve with the tag held to its plane."""
        self._solve(tag, views, plane)

    def locate_3d(self, tag: TagEstimate, views: dict[str, SpinView]) -> None:
        """The joint solve in 3-D: two antenna positions at least. From one, in a scene
        without references (so no path loss to say the height) but with a phase range: Wang
        §IV's case, the tag at the antenna's height (flagged ``height_clamped``: not
        measured). A scene with references waits for its second antenna (a live spin's
        first turn: ``needs_two_antennas``)."""
        used = {views[sid].antenna.id for sid, e in tag.spins.items() if e.bearing_rad is not None}
        if len(used) >= 2:
            self._solve(tag, views, None)
            return
        ranged = [views[sid].antenna for sid, e in tag.spins.items()
                  if e.bearing_rad is not None and "phase_range_m" in e.details]
        if ranged and not self._state.scene.references:  # (one antenna: ``used`` has fewer than two)
            z = float(ranged[0].position_m[2])
            level = Plane("antenna height", np.array([0.0, 0.0, z]), np.array([0.0, 0.0, 1.0]))
            # raised first, so its reason is the one kept (the solve may also hold z at a bound);
            # a bearing and a phase range always give the solve a start, so the tag is located
            tag.flag("height_clamped", f"one antenna position and no reference: z = {100 * z:.0f} cm, "
                     "the antenna's height, as Wang §IV takes it; give the tag a plane, or spin from a "
                     "second position, to measure it")
            self._solve(tag, views, level)
            return
        tag.flag("needs_two_antennas", f"usable spins from {len(used)} antenna position(s)")

    def _observations(self, tag: TagEstimate, views: dict[str, SpinView]):
        state: FusedState = self._state
        obs = []
        for sid, e in tag.spins.items():
            if e.bearing_rad is None:
                continue
            ant = views[sid].antenna
            pl = state.pathloss if state.pathloss is not None and ant.id in state.pathloss.p0_dbm else None
            obs.append((ant, e, pl))
        return obs

    def _images_of(self, epc: str, ant: Antenna, e: SpinEstimate, centre_m: np.ndarray):
        """The shift (m) a target's own image paths add to its phase range in spin ``e``, as a
        function of its position, at the Gamma its spin's references were corrected for
        (`SpinCalibration.image_gamma`); None where there is none, or no phases."""
        state: FusedState = self._state
        cal = state.calibration.get(e.spin)
        lobe = state.lobes.get(e.spin, {}).get(epc)
        if cal is None or cal.image_gamma is None or lobe is None or lobe.phases is None:
            return None
        f_hz, q, gamma, reflectors, scene = (lobe.phases.f_hz, cal.shape.q, cal.image_gamma, state.reflectors,
                                             state.scene)

        def rows(points_m):
            return multipath.shift_at_m(ant, centre_m, points_m, q, reflectors, scene, gamma, f_hz)
        return ImageShift(rows)

    def _start(self, obs, plane: Plane | None) -> np.ndarray | None:
        """Where the solve starts: Eq. 15 (generalised) from the spin with a phase range (else
        the RSSI distance at boresight) on the plane; in 3-D the bearings' crossing at the
        ranges' heights."""
        def distance(ant, e, pl):
            if "phase_range_m" in e.details:
                return e.details["phase_range_m"]
            if pl is None:
                return None
            return 10 ** ((pl.p0_dbm[ant.id] - e.peak_rssi_dbm) / (10 * pl.exponent))

        ranged = [(a, e, distance(a, e, pl)) for a, e, pl in obs]
        ranged = [(a, e, d) for a, e, d in ranged if d is not None and 0 < d < self.options.max_distance_m]
        if not ranged:
            return None
        if plane is not None:
            ant, e, d = max(ranged, key=lambda o: "phase_range_m" in o[1].details)
            fix = geo.locate_on_plane(ant.phase_centre_m(e.bearing_rad), e.bearing_rad, d, plane,
                                      self.options.branch)
            return fix.position_m
        # 3-D: least-squares crossing of the bearing lines in the horizontal plane
        rows, rhs = [], []
        for a, e, _ in ranged:
            n = np.array([-math.sin(e.bearing_rad), math.cos(e.bearing_rad)])
            rows.append(n)
            rhs.append(float(n @ a.position_m[:2]))
        A, b = np.array(rows), np.array(rhs)
        if len(rows) >= 2 and abs(np.linalg.det(A.T @ A)) > 1e-6:
            xy = np.linalg.solve(A.T @ A, A.T @ b)
        else:
            a, e, d = ranged[0]
            xy = a.position_m[:2] + d * np.array([math.cos(e.bearing_rad), math.sin(e.bearing_rad)])
        sign = -1.0 if self.options.branch == "below" else 1.0
        zs = [a.position_m[2] + sign * math.sqrt(max(d * d - float(np.sum((xy - a.position_m[:2]) ** 2)),
                                                     0.0))
              for a, _, d in ranged]
        return np.array([xy[0], xy[1], float(np.mean(zs))])

    def _solve(self, tag: TagEstimate, views: dict[str, SpinView], plane: Plane | None) -> None:
        state: FusedState = self._state
        state.solves.setdefault(tag.epc, (views, plane, list(tag.flags), dict(tag.reasons)))
        lost = state.coupling_db.get(tag.epc, 0.0)
        near = state.coupling_near.get(tag.epc)

        def loss(p) -> tuple[float, np.ndarray | None]:
            """The RSSI lost to the neighbours at ``p``, and its gradient (None: constant)."""
            return (lost, None) if near is None else coupling.loss_at_db(p, near)

        obs = self._observations(tag, views)
        if not obs:
            return
        start = self._start(obs, plane)
        if start is None:
            tag.flag("reference_missing", "no phase range and no path loss (no reference was read) to give "
                     "a distance")
            return
        normal = None if plane is None else plane.normal / np.linalg.norm(plane.normal)

        # what the residuals need that does not depend on the position, looked up once
        terms = []
        rssi_sd = 1.0 if state.pathloss is None else math.hypot(state.pathloss.sigma_db,
                                                                coupling.UNCERTAINTY_FRAC * lost)
        for ant, e, pl in obs:
            d = e.details
            ranged = (d["phase_range_m"], d["phase_range_sd_m"], d["phase_range_sd_wide_m"]) \
                if "phase_range_m" in d else None
            # (a second pass starts from the sds before the reflectors' bend: `_bent_bearings`)
            sd_b, sd_b_wide = state.unbent.get((tag.epc, e.spin),
                                               (d["bearing_sd_deg"], d["bearing_sd_wide_deg"]))
            terms.append((ant, e, pl, ant.phase_centre_m(e.bearing_rad), math.radians(sd_b),
                          math.radians(sd_b_wide), ranged))
        # a target's own image paths are taken out only where phase ranges from two antenna
        # positions or more fix it: the shift turns with the position, so one range corrected
        # for it fits several heights as well as the true one
        images = [self._images_of(tag.epc, ant, e, c) if ranged is not None else None
                  for ant, e, _pl, c, _b, _bw, ranged in terms]
        if len({tuple(np.round(t[0].position_m, 3)) for t, im in zip(terms, images, strict=True)
                if im is not None}) < 2:
            images = [None] * len(terms)

        def residuals(p, wide=False):
            out = [] if normal is None else [float(normal @ (p - plane.point_m)) / PLANE_SD_M]
            lost_here = loss(p)[0]
            for (ant, e, pl, c, sd_b, sd_b_wide, ranged), image in zip(terms, images, strict=True):
                v = p - c
                rng = math.sqrt(float(v.dot(v)))  # (np.linalg.norm's own sum, without its checks)
                off = float(wrap_pi(math.atan2(v[1], v[0]) - e.bearing_rad))
                out.append(off / (sd_b_wide if wide else sd_b))
                if ranged is not None:
                    seen = rng if image is None else rng + image.at(p)  # the range the phase reads at p
                    out.append((seen - ranged[0]) / (ranged[2] if wide else ranged[1]))
                if pl is not None:
                    pred = pl.predict_dbm(ant.id, rng, elevation_rad(ant, c, p)) - lost_here
                    out.append((e.peak_rssi_dbm - pred) / rssi_sd)
            return np.array(out)

        ln10 = math.log(10.0)

        def jacobian(p, wide=False):
            """d residuals / d p, row for row (``wide``: of the covariance's residuals): the
            same solution as finite differences (to 1e-8 m on the sample captures), in fewer
            calls of the residuals."""
            rows = [] if normal is None else [normal / PLANE_SD_M]
            # the loss's slope steers the solve, but is not counted as knowing the position
            # (``wide``): it rests on a model of the neighbours, themselves placed roughly
            d_loss = None if wide else loss(p)[1]
            for (ant, _e, pl, c, sd_b, sd_b_wide, ranged), image in zip(terms, images, strict=True):
                v = p - c
                h2 = float(v[0] * v[0] + v[1] * v[1])
                r2 = h2 + float(v[2] * v[2])
                rng = math.sqrt(r2)
                rows.append(np.array([-v[1], v[0], 0.0]) / (h2 * (sd_b_wide if wide else sd_b)))
                if ranged is not None:
                    d_rng = v / rng
                    if image is not None and not wide:
                        # the image paths' shift steers the solve; like the loss, it is not counted
                        # as knowing the position: its phase rests on a Gamma and a floor plan
                        d_rng = d_rng + image.gradient(p)
                    rows.append(d_rng / (ranged[2] if wide else ranged[1]))
                if pl is not None:
                    h = math.sqrt(h2)
                    d_el = np.array([-v[2] * v[0] / (h * r2), -v[2] * v[1] / (h * r2), h / r2])
                    slope = float(pattern_slope_db(np.array(elevation_rad(ant, c, p)), pl.q))
                    d_pred = (-10.0 * pl.exponent / (ln10 * r2)) * v + slope * d_el
                    rows.append((-d_pred if d_loss is None else d_loss - d_pred) / rssi_sd)
            return np.array(rows)

        lo, hi = (np.full(3, -np.inf), np.full(3, np.inf)) if state.bounds is None else state.bounds
        lo, hi = lo.copy(), hi.copy()
        # keep to the branch: a range and a bearing leave two heights mirrored in the antennas'
        # (on a vertical plane too), and ``branch`` says which side the tags are on
        heights = [a.position_m[2] for a, _, _ in obs]
        branch_lo, branch_hi = lo.copy(), hi.copy()
        if self.options.branch == "below":
            branch_hi[2] = min(hi[2], min(heights))
        else:
            branch_lo[2] = max(lo[2], max(heights))
        if np.all(branch_hi > branch_lo):
            lo, hi = branch_lo, branch_hi
        if np.any(hi <= lo):
            lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
        x0 = np.clip(start, lo + 1e-6, hi - 1e-6)
        free_height = normal is None or abs(normal[2]) < VERTICAL_NORMAL_Z
        valleys, rival = [], None
        if free_height and np.isfinite(lo[2]) and np.isfinite(hi[2]):
            points = self._scan_points(x0, lo[2], hi[2])
            for image in images:  # the scan's positions in one call each
                if image is not None:
                    image.prime(points)
            valleys = self._height_valleys(residuals, x0, lo[2], hi[2])
            x0[2] = valleys[0] if valleys else x0[2]
        from scipy.optimize import least_squares  # imported here: it costs half a second to load

        def solve(start_m):
            return least_squares(residuals, start_m, jac=jacobian, bounds=(lo, hi), loss="soft_l1",
                                 f_scale=2.0, method="trf")

        sol = solve(x0)
        if self._bent_bearings(terms, sol.x, state, tag.epc):  # solved again with the bearings' new weights
            sol = solve(sol.x)
        if any(image is not None for image in images) and len(valleys) > 1:
            # the image paths' shift turns with the height, so the ranges may fit another one
            # as well: solved from the next valley too (with the same weights), the better kept
            # and the two mixed below
            x1 = x0.copy()
            x1[2] = valleys[1]
            other = solve(x1)
            if other.cost < sol.cost:
                sol, other = other, sol
            if float(np.linalg.norm(other.x - sol.x)) > self.options.tolerance_m / 3:
                rival = (other.x, float(other.cost - sol.cost))
        p = sol.x
        tag.position_m = p
        dof = sol.fun.size - 3
        raw = sol.fun  # the residuals at the solution, before the loss
        chi2 = float(np.sum(raw ** 2))
        birge = max(1.0, 2 * float(sol.cost) / dof) if dof > 0 else 1.0
        cov = None  # nothing measured the errors the fits cannot see: no ellipse, rather than a false one
        if state.systematic.bearings:
            # the covariance with the widened systematic error (Systematic), the residuals
            # weighted as the robust loss weighed them at the solution (soft-L1, f_scale 2)
            jac = jacobian(p, wide=True) * np.sqrt(1.0 / np.sqrt(1.0 + (raw / 2.0) ** 2))[:, None]
            try:
                cov = np.linalg.inv(jac.T @ jac) * birge
            except np.linalg.LinAlgError:
                cov = None
        if rival is not None:
            p, cov = self._with_rival(tag, p, cov, rival[0], rival[1] / birge, normal)
            tag.position_m = p
        for (_a, e, *_rest), image in zip(terms, images, strict=True):
            if image is not None:
                e.details["phase_image_shift_m"] = image.at(p)
        if cov is not None and normal is not None:
            proj = np.eye(3) - np.outer(normal, normal)
            cov = proj @ cov @ proj
        tag.covariance_m2 = cov
        at_branch = abs(sol.x[2] - (min(heights) if self.options.branch == "below" else max(heights))) < 1e-3
        if sol.active_mask[2] != 0 and at_branch:
            tag.flag("height_clamped", f"z held at the {self.options.branch} branch's bound, the antennas' "
                     "height: the range is too short for the bearing to reach the tag's side of it")
        self._after_solve(tag, obs, p, cov, chi2, dof, state, loss(p)[0], rssi_sd)

    @staticmethod
    def _with_rival(tag: TagEstimate, p: np.ndarray, cov: np.ndarray | None, other_m: np.ndarray,
                    cost_gap: float, normal: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The mean and covariance of the two solutions' mixture, each weighed by its
        likelihood (``exp(-cost)``, the gap in units of the fit's own scatter): ``p + w d`` and
        ``C + w (1 - w) d d^T``, d from the best to the rival, w the rival's weight (the
        posterior mean is the estimate of least mean square error: a near tie is placed
        between the two, not on the one that won by a hair); and ``height_ambiguous`` where
        the rival is a near tie (`AMBIGUOUS_COST`) outside the best one's 95 % ellipsoid (its
        ellipse, on a plane ``normal``: in the plane, on two degrees of freedom)."""
        d = other_m - p
        w = 1.0 / (1.0 + math.exp(min(cost_gap, 50.0)))
        if cov is None:
            outside = True
        elif normal is None:
            outside = float(d @ np.linalg.pinv(cov) @ d) > CHI2_95_3D
        else:
            proj = np.eye(3) - np.outer(normal, normal)
            flat = proj @ d
            outside = float(flat @ np.linalg.pinv(proj @ cov @ proj, rcond=1e-9) @ flat) > CHI2_95_2D
        if cost_gap < AMBIGUOUS_COST and outside:
            apart_cm = 100 * float(np.linalg.norm(d))
            tag.flag("height_ambiguous", f"with its own image paths taken out, the ranges fit a position "
                     f"{apart_cm:.0f} cm away about as well (z = {100 * other_m[2]:.0f} cm against "
                     f"{100 * p[2]:.0f} cm)")
        return p + w * d, None if cov is None else cov + w * (1.0 - w) * np.outer(d, d)

    def _bent_bearings(self, terms: list, p: np.ndarray, state: FusedState, epc: str) -> bool:
        """How far the scene's reflectors may move each spin's lobe centre for a tag near
        ``p`` (`antspin.multipath.lobe_bend_rms_rad`: RMS over the image paths' phases, which
        a decimetre of position leaves unknown; every reflector at ``reflector_gamma``), kept
        in the spin's details; a bearing whose shift is a fair part of its sd has the shift
        added to its sd (and its wide sd), in ``terms``. Whether any was."""
        gamma = self.options.reflector_gamma
        if not gamma or not state.reflectors:
            return False
        changed = False
        for i, (ant, e, pl, c, sd_b, sd_b_wide, ranged) in enumerate(terms):
            cal, fit = state.calibration[e.spin], state.lobes[e.spin][epc].fit
            carriers = np.array(sorted(f for f in fit.carrier_offsets_db if f > 0)) * 1e6  # (-1: no channel)
            if not carriers.size:
                carriers = np.array([915e6])
            bend = multipath.lobe_bend_rms_rad(ant, c, p, cal.shape.q, state.reflectors, state.scene, gamma,
                                           carriers, cal.shape.half_window_rad)
            e.details["lobe_bend_deg"] = math.degrees(bend)
            if abs(bend) > 0.25 * sd_b:
                terms[i] = (ant, e, pl, c, math.hypot(sd_b, bend), math.hypot(sd_b_wide, bend), ranged)
                state.unbent.setdefault((epc, e.spin), (math.degrees(sd_b), math.degrees(sd_b_wide)))
                changed = True
            # what the solve weighs by (a second pass may find no bend where the first did)
            e.details.update(bearing_sd_deg=math.degrees(terms[i][4]),
                             bearing_sd_wide_deg=math.degrees(terms[i][5]))
        return changed

    @staticmethod
    def _scan_points(x0: np.ndarray, z_lo: float, z_hi: float) -> np.ndarray:
        """The positions of the height scan (`_height_valleys`): x0's x and y, every
        `HEIGHT_SCAN_M` over the span."""
        zs = np.arange(z_lo + 1e-3, z_hi - 1e-3, HEIGHT_SCAN_M)
        return np.column_stack([np.full(zs.size, x0[0]), np.full(zs.size, x0[1]), zs])

    @staticmethod
    def _height_valleys(residuals, x0: np.ndarray, z_lo: float, z_hi: float) -> list[float]:
        """Where the solve starts in height: the valleys of the robust cost over the whole span,
        in `HEIGHT_SCAN_M` steps at the start's x and y, least cost first (the first is the
        start). A bearing fixes x and y well; the height comes from ranges that multipath
        bends, and the cost can have more than one valley in z, so a local solve from one
        start may settle in the wrong one."""
        points = FusedMethod._scan_points(x0, z_lo, z_hi)
        zs = points[:, 2]
        if zs.size < 2:
            return [float(x0[2])]
        costs = []
        for point in points:
            r = residuals(point)
            costs.append(float(np.sum(np.sqrt(1.0 + r * r / 4.0))))  # soft-L1, f_scale 2, up to constants
        c = np.array(costs)
        pad = np.concatenate([[np.inf], c, [np.inf]])
        low = np.flatnonzero((c <= pad[:-2]) & (c < pad[2:]))
        return [float(zs[i]) for i in low[np.argsort(c[low], kind="stable")]]

    def _after_solve(self, tag, obs, p, cov, chi2, dof, state: FusedState, lost: float = 0.0,
                     rssi_sd: float = 1.0) -> None:
        """Per-spin distances at the solution, the diagnostics that need it, the quality."""
        for ant, e, pl in obs:
            c = ant.phase_centre_m(e.bearing_rad)
            e.distance_m = float(np.linalg.norm(p - c))
            sideways = math.radians(e.details.get("lobe_distortion_deg", 0.0)) * e.distance_m
            if sideways > self.options.tolerance_m / 2:
                tag.flag("lobe_distorted", f"spin {e.spin}: the lobe's centre moves "
                         f"{e.details['lobe_top_shift_deg']:+.1f}° when only its top is fitted (multipath or "
                         f"shadowing bends it), {100 * sideways:.0f} cm at the tag")
            if pl is not None:
                pred = pl.predict_dbm(ant.id, e.distance_m, elevation_rad(ant, c, p)) - lost
                z = (e.peak_rssi_dbm - pred) / rssi_sd
                e.details["rssi_residual_db"] = e.peak_rssi_dbm - pred
                if "phase_range_m" in e.details and abs(z) > 3.0:
                    tag.flag("ranges_disagree", f"spin {e.spin}: the boresight RSSI is "
                             f"{e.peak_rssi_dbm - pred:+.1f} dB off what path loss predicts at the phase "
                             f"range {e.details['phase_range_m']:.2f} m")
        from scipy.special import chdtrc  # the chi-square survival function; scipy.stats loads slowly

        if dof > 0 and chdtrc(dof, chi2) < 0.01:
            tag.flag("fit_inconsistent", f"the spins' bearings and ranges do not meet: chi-square "
                     f"{chi2:.0f} on {dof} degree(s) of freedom")
        if cov is not None:
            dims = 2 if tag.plane is not None else 3
            major = math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))
            state.radius95_m[tag.epc] = major * (2.45 if dims == 2 else 2.8)  # chi-square 95 % radius

    def _couple(self, tags: list[TagEstimate], state: FusedState) -> None:
        """The second pass: each tag's RSSI lost to its close neighbours, from where the first
        pass put the targets and where the references are (`antspin.coupling.rssi_loss_db`);
        where any tag loses more than `COUPLING_MIN_DB`, the path loss is fitted again with
        the references' losses and every located target solved again with its own (each
        from its flags before the first solve)."""
        scene = state.scene
        located = [t for t in tags if t.located and t.epc in state.solves]
        refs = [r for r in scene.references if r.position_m is not None]
        if len(located) + len(refs) < 2:
            return
        everyone = np.array([t.position_m for t in located] + [r.position_m for r in refs]).reshape(-1, 3)
        lost = coupling.rssi_loss_db(everyone, everyone)
        # only dense faces (`coupling.DENSE_PITCH_M`): elsewhere the first pass's scatter would
        # put tags together that are not (tags off a face: no loss counted)
        faces = [scene.tag(t.epc).plane for t in located] + [r.plane for r in refs]
        dense = {pid for pid in set(faces) - {None} if self._face_pitch_m(scene, everyone, faces, pid)
                 <= coupling.DENSE_PITCH_M}
        lost = np.where([f in dense for f in faces], lost, 0.0)
        if float(lost.max()) < COUPLING_MIN_DB:
            return
        ref_lost = {r.epc: float(x) for r, x in zip(refs, lost[len(located):], strict=True)}
        # each target's neighbours where the first pass put them (and the references), so its
        # loss follows it in the solve: those within reach of anywhere a range error may move
        # it (on a vertical face, where bearings fix the tag across the face, up and down only)
        from scipy.spatial import cKDTree

        tree = cKDTree(everyone)
        for i, t in enumerate(located):
            if faces[i] not in dense:
                continue
            near = np.array([j for j in tree.query_ball_point(everyone[i], NEIGHBOUR_SEARCH_M) if j != i],
                            dtype=int)
            plane = scene.plane(faces[i])
            if abs(plane.normal[2]) < VERTICAL_NORMAL_Z * np.linalg.norm(plane.normal):
                across = np.abs((everyone[near] - everyone[i]) @ plane.frame()[0])  # along the face, level
                near = near[across <= coupling.REACH_M + NEIGHBOUR_ACROSS_M]
            state.coupling_near[t.epc] = everyone[near]
        if state.pathloss is not None:
            state.pathloss = self._pathloss(state.views, state.lobes, state.calibration, scene, ref_lost)
        for t, x in zip(located, lost[:len(located)], strict=True):
            views, plane, flags, reasons = state.solves[t.epc]
            t.flags[:] = flags
            t.reasons.clear()
            t.reasons.update(reasons)
            state.coupling_db[t.epc] = float(x)
            self._solve(t, views, plane)
            if t.spins:
                near = state.coupling_near.get(t.epc)
                at = float(x) if near is None or t.position_m is None else coupling.loss_at_db(t.position_m,
                                                                                           near)[0]
                next(iter(t.spins.values())).details["coupling_loss_db"] = at

    def capture_warnings(self, state: FusedState) -> dict[str, str]:
        return dict(state.warnings)

    @staticmethod
    def _face_pitch_m(scene: Scene, positions_m: np.ndarray, faces: list, pid: str) -> float:
        """The grid pitch of the tags on face ``pid`` (`antspin.coupling.grid_pitch_m`), from
        their positions along the face and up it (or across it, on a horizontal face)."""
        on = positions_m[[f == pid for f in faces]]
        along, up = scene.plane(pid).frame()
        return coupling.grid_pitch_m(on @ along, on @ up)

    def _review_bends(self, tags: list[TagEstimate], state: FusedState) -> None:
        """``lobe_reflected`` where the scene's reflectors may move a tag's lobe centre by more
        than half ``tolerance_m`` at the tag (`_bent_bearings`); where the median tag's does,
        the capture's warning ``lobes_reflected`` instead, and the flag only on a tag over
        twice that median (as ``uncertain`` is raised)."""
        sideways = {}
        for t in tags:
            bends = [(math.radians(e.details["lobe_bend_deg"]) * e.distance_m, e) for e in t.spins.values()
                     if t.located and "lobe_bend_deg" in e.details and e.distance_m is not None]
            if bends:
                sideways[t.epc] = max(bends, key=lambda b: b[0])
        if not sideways:
            return
        limit = self.options.tolerance_m / 2
        median = float(np.median([s for s, _ in sideways.values()]))
        if median > limit:
            state.warnings["lobes_reflected"] = (
                f"the scene's reflectors may move the median tag's lobe centre {100 * median:.0f} cm "
                f"sideways (RMS at |Γ| {self.options.reflector_gamma:g}): bearings, and the ellipses along "
                "the faces, count it")
        for t in tags:
            if t.epc not in sideways:
                continue
            s, e = sideways[t.epc]
            if s > limit and (median <= limit or s > 2 * median):
                t.flag("lobe_reflected", f"spin {e.spin}: the scene's reflectors lift one side of the lobe "
                       f"and may move its centre {e.details['lobe_bend_deg']:.1f}° (RMS at |Γ| "
                       f"{self.options.reflector_gamma:g}), {100 * s:.0f} cm at the tag; counted in the "
                       "bearing's sd")

    def review(self, tags: list[TagEstimate], state: FusedState) -> None:
        """``uncertain``: a 95 % radius over twice the capture's median (the tag stands out
        from its neighbours) or over ``uncertain_m`` where the median is within it; what
        holds for every tag is a capture warning instead (references that disagree, a median
        radius over ``uncertain_m``, nothing measured: ``errors_unmeasured``), so a flag
        singles a tag out. Then every located tag's quality, in [0, 1]: ``tol^2 / (tol^2 +
        r95^2)`` (``tolerance_m``), times 0.7 per flag; none where nothing was measured.
        First, with ``coupling``, the second pass (`_couple`)."""
        if self.options.coupling:
            self._couple(tags, state)
        sysm = state.systematic
        if sysm.bearings and (sysm.bearing_sd_rad > math.radians(3.0) or sysm.range_sd_m > 0.3):
            state.warnings["references_disagree"] = (
                "located as targets, the references scatter "
                f"{math.degrees(sysm.bearing_sd_rad):.1f}° in bearing and {100 * sysm.range_sd_m:.0f} cm in "
                "phase range beyond their fits: check their positions in the scene (every tag's "
                "covariance counts this scatter)")
        radii = {t.epc: state.radius95_m[t.epc] for t in tags if t.located and t.epc in state.radius95_m}
        median = float(np.median(list(radii.values()))) if radii else math.nan
        limit = self.options.uncertain_m
        if median > limit:
            state.warnings["positions_uncertain"] = (
                f"the tags' median 95 % error radius is {100 * median:.0f} cm, over {100 * limit:.0f} cm: "
                "positions here are good to a shelf region, not a slot")
        self._review_bends(tags, state)
        unmeasured = not state.systematic.bearings
        if unmeasured and any(t.located for t in tags):
            state.warnings["errors_unmeasured"] = (
                "no spin read two references, so nothing measured the errors the fits cannot see (squint, "
                "start latency, multipath): no covariance or quality is given; add references to get them")
        tol = self.options.tolerance_m
        for t in tags:
            if not t.located or unmeasured:
                continue
            r95 = radii.get(t.epc, math.nan)
            if math.isfinite(r95) and r95 > 2.0 * median:
                t.flag("uncertain", f"95 % error radius {100 * r95:.0f} cm, more than twice the capture's "
                       f"median {100 * median:.0f} cm")
            elif math.isfinite(r95) and r95 > limit >= median:
                t.flag("uncertain", f"95 % error radius {100 * r95:.0f} cm, more than {100 * limit:.0f} cm")
            warn = [f for f in t.flags if f != "phase_uncalibrated"]
            base = 1.0 if not math.isfinite(r95) else tol * tol / (tol * tol + r95 * r95)
            t.quality = round(base * 0.7 ** len(warn), 3)
