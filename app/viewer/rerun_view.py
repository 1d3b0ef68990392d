"""A capture (and its estimates) in Rerun: the 3-D scene over the capture clock + each tag's trace.

Everything is logged in columns (`rr.send_columns`), one call per entity, never one row
per call. Entities (``world`` is z-up, metres; the timeline is ``capture_time``):

- ``world/shelves/ID``: the shelf (boards at ``layers_z`` + side panels).
- ``world/antennas/ID``: the stand and turntable housing at the spin axis;
  ``.../rotor`` turns with the boresight azimuth over time (Transform3D columns);
  ``.../rotor/panel`` the antenna (arm offset, tilt); ``.../rotor/panel/beam`` the lobe
  (one-way cos^q pattern from ``beamwidth_deg``), bright while the antenna spins.
- ``world/tags/truth``: every tag where it really is (a label mesh per tag);
  ``world/tags/references``: reference tags; ``world/tags/located``: estimates, coloured by
  quality, each appearing when the beam has passed it; ``world/tags/errors``: truth to
  estimate; ``world/tags/implausible``: a magenta box around each located tag whose
  position is implausible (below the floor, outside the scene, a clamped height), ``.../why``
  the words above it, and ``.../below_floor`` a line down from the floor to it (a shelf that
  would hide one is drawn translucent); ``world/tags/failed``: tags that could not be
  located (at their truth);
  ``world/reads``: the tags read in the last 0.2 s, lit by their RSSI (the beam sweeping).
- ``world/rays/SPIN``: each tag's bearing from that spin (horizontal ray, then down/up
  to the estimate).
- ``traces/EPC/SPIN/reads`` (all reads; blue = kept in the window), ``denoised``, ``fit``
  (the parabola), ``peak`` (observed peak red, after the Eq. 9 correction green, Wang's
  theta_max yellow), ``window`` (the §5.2 window), ``zone`` (Wang's entry/exit),
  ``phase`` (phase per read, coloured by channel); ``traces/EPC/info`` the numbers.
"""

from __future__ import annotations

import colorsys
import time

import numpy as np

from antspin.capture import Capture
from antspin.estimate import Estimates
from antspin.plausibility import PlausibleVolume
from antspin.scene import Scene

from . import model
from .meshes import Mesh, part, quat_xyzw, shelf_mesh, stand_mesh, tag_rotation, trs

TIMELINE = "capture_time"
APP_ID = "antspin"
READ_BIN_S = 0.2


# ---------------------------------------------------------------------------- column helpers
#
# `send_columns` only asks its columns for `component_descriptor()` and `as_arrow_array()`
# (and its indexes for `timeline_name()` and `as_arrow_array()`); building those arrow
# arrays straight from numpy costs ~15 us per column, where `Archetype.columns()` costs
# ~100 us and a `log` call ~45 us. A series' style (name, colour, marker) is sent in the same
# chunk, on its first row only (the other rows null): the viewer carries it forward.


class _Times:
    """A ``capture_time`` index column (the TimeColumnLike protocol)."""

    __slots__ = ("_a",)

    def __init__(self, t_s: np.ndarray):
        import pyarrow as pa

        ns = np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
        self._a = pa.array(ns, type=pa.duration("ns"))

    def timeline_name(self) -> str:
        return TIMELINE

    def as_arrow_array(self):
        return self._a


class _Col:
    """A component column already in arrow form (the ComponentColumn protocol)."""

    __slots__ = ("_d", "_a")

    def __init__(self, descriptor, array):
        self._d, self._a = descriptor, array

    def component_descriptor(self):
        return self._d

    def as_arrow_array(self):
        return self._a


def _per_row(descriptor, values) -> _Col:
    """One value per row: ``values`` is an arrow array of the component's item type."""
    import pyarrow as pa

    offsets = pa.array(np.arange(len(values) + 1, dtype=np.int32))
    return _Col(descriptor, pa.ListArray.from_arrays(offsets, values))


def _scalars(values: np.ndarray) -> _Col:
    import pyarrow as pa
    import rerun as rr

    return _per_row(rr.Scalars.descriptor_scalars(), pa.array(np.asarray(values, dtype=np.float64)))


def _pack_rgb(rgb: np.ndarray, alpha: int = 255) -> np.ndarray:
    c = np.asarray(rgb, dtype=np.uint32).reshape(-1, 3)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | np.uint32(alpha)


def _colors(rgb: np.ndarray, descriptor) -> _Col:
    import pyarrow as pa

    return _per_row(descriptor, pa.array(_pack_rgb(rgb), type=pa.uint32()))


def _rgba32(rgb, alpha: int = 255) -> int:
    r, g, b = (int(c) for c in rgb[:3])
    return (r << 24) | (g << 16) | (b << 8) | alpha


class _Style:
    """An archetype's components, sent on the first row of a series only."""

    def __init__(self, archetype):
        self.archetype = archetype
        self.batches = [(b.component_descriptor(), b.as_arrow_array())
                        for b in archetype.as_component_batches()]
        self._cache: dict[str, list] = {}

    def columns(self, n_rows: int) -> list[_Col]:
        """Columns of ``n_rows`` rows: the style on the first, null on the others (slices of
        one prebuilt column, so this costs next to nothing per series)."""
        import pyarrow as pa

        have = self._cache.get("cols")
        if have is None or len(have[0].as_arrow_array()) < n_rows:
            n = max(n_rows, 2 * (len(have[0].as_arrow_array()) if have else 1024))
            mask = np.ones(n, dtype=bool)
            mask[0] = False
            mask = pa.array(mask)
            have = []
            for desc, values in self.batches:
                offsets = np.full(n + 1, len(values), dtype=np.int32)
                offsets[0] = 0
                have.append(_Col(desc, pa.ListArray.from_arrays(pa.array(offsets), values, mask=mask)))
            self._cache["cols"] = have
        return [_Col(c.component_descriptor(), c.as_arrow_array()[:n_rows]) for c in have]


class _SeriesBatch:
    """Many series (one entity each) sent with one `send_columns` call per entity, their
    arrow arrays built in bulk and sliced (zero-copy) per entity."""

    def __init__(self, static_styles: bool = False):
        """``static_styles``: log each style once, statically, instead of on the first row (for a
        live spin, where a series may be sent again and the first-row style would not carry)."""
        self.static_styles = static_styles
        self.items: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None, _Style | None]] = []

    def add(self, path: str, t: np.ndarray, y: np.ndarray, colors: np.ndarray | None = None,
            style: _Style | None = None) -> None:
        if len(t):
            self.items.append((path, np.asarray(t, dtype=float), np.asarray(y, dtype=float), colors, style))

    def send(self, rec) -> int:
        import pyarrow as pa
        import rerun as rr

        if not self.items:
            return 0
        lengths = np.array([len(it[1]) for it in self.items])
        starts = np.concatenate([[0], np.cumsum(lengths)])
        t_all = np.concatenate([it[1] for it in self.items])
        times = pa.array(np.round(t_all * 1e9).astype(np.int64), type=pa.duration("ns"))
        widths = np.array([1 if it[2].ndim == 1 else it[2].shape[1] for it in self.items])
        values = pa.array(np.concatenate([it[2].ravel() for it in self.items]))
        scalars = pa.ListArray.from_arrays(
            pa.array(np.concatenate([[0], np.cumsum(np.repeat(widths, lengths))]).astype(np.int32)), values)
        has_c = [it[3] is not None for it in self.items]
        if any(has_c):
            packed = np.concatenate([_pack_rgb(it[3]) if it[3] is not None
                                     else np.zeros(len(it[1]), np.uint32) for it in self.items])
            colors = pa.ListArray.from_arrays(pa.array(np.arange(len(t_all) + 1, dtype=np.int32)),
                                              pa.array(packed, type=pa.uint32()))
        d_scalars, d_colors = rr.Scalars.descriptor_scalars(), rr.SeriesPoints.descriptor_colors()
        for k, (path, _, _, c, style) in enumerate(self.items):
            a, n = int(starts[k]), int(lengths[k])
            cols = [_Col(d_scalars, scalars[a:a + n])]
            if c is not None:
                cols.append(_Col(d_colors, colors[a:a + n]))
            if style is not None and not self.static_styles:
                cols += style.columns(n)
            rec.send_columns(path, indexes=[_IndexSlice(times[a:a + n])], columns=cols)
            if style is not None and self.static_styles:
                rec.log(path, style.archetype, static=True)
        sent = len(self.items)
        self.items = []
        return sent


class _IndexSlice:
    __slots__ = ("_a",)

    def __init__(self, array):
        self._a = array

    def timeline_name(self) -> str:
        return TIMELINE

    def as_arrow_array(self):
        return self._a


def _series(rec, path: str, t: np.ndarray, y: np.ndarray, colors: np.ndarray | None = None,
            style: _Style | None = None) -> None:
    """One series right away (the live path; bulk logging goes through `_SeriesBatch`)."""
    batch = _SeriesBatch()
    batch.add(path, t, y, colors, style)
    batch.send(rec)


def _mesh3d(m: Mesh, albedo=None):
    import rerun as rr

    kw = {}
    if albedo is not None:
        kw["albedo_factor"] = albedo
    return rr.Mesh3D(vertex_positions=m.vertices, triangle_indices=m.faces, vertex_normals=m.normals,
                     vertex_colors=m.colors, **kw)


class ChannelColors:
    """A distinct hue per carrier of the capture (spread over the colour wheel), grey when unknown."""

    def __init__(self, channel_mhz: np.ndarray):
        f = np.asarray(channel_mhz, dtype=float)
        self.channels = np.unique(f[np.isfinite(f)])
        n = max(len(self.channels) - 1, 1)
        hues = [colorsys.hsv_to_rgb(0.83 * k / n, 0.75, 1.0) for k in range(len(self.channels))]
        self.lut = (np.array(hues).reshape(-1, 3) * 255).astype(np.uint8)

    def __call__(self, channel_mhz: np.ndarray) -> np.ndarray:
        f = np.asarray(channel_mhz, dtype=float)
        out = np.full((f.size, 3), 150, dtype=np.uint8)
        ok = np.isfinite(f)
        if ok.any() and len(self.channels):
            k = np.clip(np.searchsorted(self.channels, f[ok]), 0, len(self.channels) - 1)
            out[ok] = self.lut[k]
        return out


def channel_colors(channel_mhz: np.ndarray) -> np.ndarray:
    return ChannelColors(channel_mhz)(channel_mhz)


def rssi_colors(rssi_dbm: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Almost dark (weak) through orange to bright yellow-white (strong)."""
    x = np.clip((np.asarray(rssi_dbm) - lo) / max(hi - lo, 1e-9), 0, 1)[:, None] ** 1.5
    weak, strong = np.array([60, 30, 12]), np.array([255, 245, 160])
    return (weak + x * (strong - weak)).astype(np.uint8)


# ---------------------------------------------------------------------------- static scene


def log_scene(rec, capture: Capture, truth: bool = True, rotors: bool = True) -> None:
    """Shelves, antennas on their turntables (rotating over the capture), beams, reference
    tags and ground truth: everything that does not depend on a method. ``rotors`` False
    leaves the turntables' rotation to the caller (a live spin logs it as it turns)."""
    import rerun as rr

    scene = capture.scene
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for shelf in scene.shelves:
        rec.log(f"world/shelves/{shelf.id}", _mesh3d(shelf_mesh(shelf)), static=True)
    lobe_len = model.lobe_length_m(scene)
    span = model.capture_span_s(capture)
    for ant in scene.antennas:
        base = f"world/antennas/{ant.id}"
        rec.log(base, rr.Transform3D(translation=ant.position_m), static=True)
        rec.log(f"{base}/stand", _mesh3d(stand_mesh(float(ant.position_m[2]))), static=True)
        rec.log(f"{base}/turntable", _mesh3d(part("turntable")), static=True)
        if rotors:
            t, az = model.antenna_track(capture, ant.id)
            rec.send_columns(f"{base}/rotor", indexes=[_Times(t)],
                             columns=rr.Transform3D.columns(quaternion=model.yaw_quaternions(az)))
        rec.log(f"{base}/rotor/platter", _mesh3d(part("rotor")), static=True)
        panel_pose = trs((ant.arm_m, 0, 0), pitch_rad=-ant.tilt_rad)
        rec.log(f"{base}/rotor/panel", rr.Transform3D(translation=panel_pose[:3, 3],
                                                      quaternion=quat_xyzw(panel_pose[:3, :3])), static=True)
        rec.log(f"{base}/rotor/panel/body", _mesh3d(part("antenna")), static=True)
        bw = model.beamwidth_rad(ant)
        v, f = model.beam_lobe(bw, lobe_len)
        rec.log(f"{base}/rotor/panel/beam", rr.Mesh3D(vertex_positions=v, triangle_indices=f), static=True)
        # Bright while this antenna spins, faint otherwise.
        spins = sorted((s for s in scene.spins if s.antenna == ant.id), key=lambda s: s.t_start_s)
        bt, alpha = [span[0]], [28]
        for s in spins:
            bt += [s.t_start_s, s.t_end_s]
            alpha += [58, 28]
        rgba = np.array([_rgba32(model.BEAM, a) for a in alpha], dtype=np.uint32)
        rec.send_columns(f"{base}/rotor/panel/beam", indexes=[_Times(np.array(bt))],
                         columns=[rr.ComponentColumn(rr.Mesh3D.descriptor_albedo_factor(),
                                                     rr.components.AlbedoFactorBatch(rgba))])
        rec.log(f"{base}/rotor/panel/beam_outline",
                rr.LineStrips3D(model.beam_outline(bw, lobe_len), colors=[(*model.BEAM, 255)],
                                radii=[0.002, 0.003, 0.002, 0.002]), static=True)
        rec.log(f"{base}/label", rr.Points3D([[0, 0, 0.22]], radii=[0.001], labels=[f"antenna {ant.id}"],
                                              colors=[(255, 255, 255)]), static=True)
    names = model.tag_names(scene)
    refs = [t for t in scene.references if t.position_m is not None]
    if refs:
        pos = np.array([t.position_m for t in refs])
        rec.log("world/tags/references", rr.Points3D(
            pos, radii=0.028, colors=[model.REFERENCE] * len(refs),
            labels=[f"ref {names[t.epc]}" for t in refs],
            show_labels=len(refs) <= 12), static=True)
        _tag_labels(rec, "world/tags/references/label", scene, refs, model.REFERENCE)
    targets = [t for t in scene.targets if t.position_m is not None]
    if truth and targets:
        _tag_labels(rec, "world/tags/truth", scene, targets, None)


def _tag_labels(rec, path: str, scene, tags, color) -> None:
    """The tag's label mesh at each tag's position, facing away from its plane (instanced)."""
    import rerun as rr

    m = part("tag") if color is None else part("tag").recoloured(color)
    pos = np.array([t.position_m for t in tags], dtype=float)
    quats = np.array([quat_xyzw(tag_rotation(model.tag_normal(scene, t.epc, p)))
                      for t, p in zip(tags, pos, strict=True)])
    # Push the label 5 mm off its plane towards the antenna so it does not sink into a board.
    normals = np.array([model.tag_normal(scene, t.epc, p) for t, p in zip(tags, pos, strict=True)])
    rec.log(path, _mesh3d(m), static=True)
    rec.log(path, rr.InstancePoses3D(translations=pos + 0.005 * normals, quaternions=quats), static=True)


# ---------------------------------------------------------------------------- estimates


def _snapshots(times: np.ndarray, bin_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Reveal order and the distinct (binned) times at which the set of revealed items grows."""
    order = np.argsort(times, kind="stable")
    binned = np.ceil(times[order] / bin_s) * bin_s
    steps = np.unique(binned)
    return order, steps


def log_estimates(rec, capture: Capture, estimates: Estimates, bin_s: float = 0.25) -> None:
    """Located tags (appearing as the beam passes), error lines, failed tags and bearing rays."""
    import rerun as rr

    tags = [t for t in estimates.tags if t.located]
    names = model.tag_names(capture.scene)
    show_labels = len(tags) <= 24
    if tags:
        reveal = np.array([model.reveal_time_s(capture, t) for t in tags])
        order, steps = _snapshots(reveal, bin_s)
        rev_sorted = np.ceil(reveal[order] / bin_s) * bin_s
        counts = np.searchsorted(rev_sorted, steps, side="right")  # revealed so far at each step
        pos = np.array([t.position_m for t in tags], dtype=np.float32)[order]
        col = np.array([model.quality_color(t) for t in tags], dtype=np.uint8)[order]
        lab = np.array([names.get(t.epc, model.short_epc(t.epc)) for t in tags], dtype=object)[order]
        # Snapshot k holds the first counts[k] tags: rows of a cumulative batch.
        idx = np.concatenate([np.arange(c) for c in counts])
        cols = rr.Points3D.columns(positions=pos[idx], colors=col[idx], labels=list(lab[idx]))
        rec.send_columns("world/tags/located", indexes=[_Times(steps)], columns=[*cols.partition(counts)])
        rec.log("world/tags/located", rr.Points3D.from_fields(radii=0.032, show_labels=show_labels),
                static=True)
        with_truth = [k for k, t in enumerate(np.array(tags, dtype=object)[order]) if t.truth_m is not None]
        if with_truth:
            wt = np.array(with_truth)
            truth = np.array([tags[order[k]].truth_m for k in wt], dtype=np.float32)
            strips = np.stack([truth, pos[wt]], axis=1)
            n_err = np.searchsorted(wt, counts, side="left")
            eidx = np.concatenate([np.arange(c) for c in n_err])
            rec.send_columns("world/tags/errors", indexes=[_Times(steps)], columns=[
                *rr.LineStrips3D.columns(strips=strips[eidx]).partition(n_err)])
            rec.log("world/tags/errors", rr.LineStrips3D.from_fields(colors=[(*model.ERROR_LINE, 255)],
                                                                      radii=0.004), static=True)
        in_order = [tags[k] for k in order]
        log_uncertainty(rec, in_order, steps, counts)
        log_implausible(rec, capture.scene, in_order, steps, counts, names)
    failed = [t for t in estimates.tags if not t.located and t.truth_m is not None]
    if failed:
        rec.log("world/tags/failed", rr.Points3D(
            [t.truth_m for t in failed], radii=0.03, colors=[model.QUALITY["failed"][0]] * len(failed),
            labels=[f"{names.get(t.epc, t.epc)}: {', '.join(t.flags)}" for t in failed],
            show_labels=len(failed) <= 20), static=True)
    rays = model.bearing_rays(capture, estimates)
    for sid in dict.fromkeys(rays.spin):
        sel = [k for k, s in enumerate(rays.spin) if s == sid]
        rv = np.array([rays.reveal_s[k] for k in sel])
        order, steps = _snapshots(rv, bin_s)
        counts = np.searchsorted(np.ceil(rv[order] / bin_s) * bin_s, steps, side="right")
        strips = np.array([rays.strips[sel[k]] for k in order], dtype=np.float32)
        idx = np.concatenate([np.arange(c) for c in counts])
        rec.send_columns(f"world/rays/{sid}", indexes=[_Times(steps)], columns=[
            *rr.LineStrips3D.columns(strips=strips[idx]).partition(counts)])
        rec.log(f"world/rays/{sid}", rr.LineStrips3D.from_fields(colors=[(*model.RAY, 150)], radii=0.0025),
                static=True)


#: Alpha of a shelf that an implausible estimate sits in or under (a board would hide it).
SEE_THROUGH_ALPHA = 90


def _hides(shelf, position_m: np.ndarray, margin_m: float) -> bool:
    """Whether ``shelf`` can hide a point: inside its footprint (grown by ``margin_m``) and
    no higher than its top."""
    d = np.asarray(position_m, dtype=float) - shelf.center_m
    c, s = np.cos(shelf.yaw_rad), np.sin(shelf.yaw_rad)
    along, across = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    half = 0.5 * np.asarray(shelf.size_m, dtype=float)
    return bool(abs(along) <= half[0] + margin_m and abs(across) <= half[1] + margin_m
                and d[2] <= half[2] + margin_m)


def log_implausible(rec, scene: Scene, tags_in_order, steps: np.ndarray, counts: np.ndarray,
                    names: dict[str, str] | None = None) -> None:
    """``world/tags/implausible``: a box outline (`model.IMPLAUSIBLE`) around each located tag
    whose position is implausible, appearing with the tag (same snapshots as
    ``world/tags/located``: the first ``counts[k]`` of ``tags_in_order`` at ``steps[k]``);
    ``.../why``: what is wrong, labelled above the box; ``.../below_floor``: a line from the
    floor down to each tag below it. Shelves such a tag sits in or under turn translucent,
    so that nothing hides it."""
    import rerun as rr

    has = [k for k, t in enumerate(tags_in_order) if t.implausible]
    if not has:
        return
    names = names or {}
    marked = [tags_in_order[k] for k in has]
    pos = np.array([t.position_m for t in marked], dtype=np.float32)
    labels = [f"{names.get(t.epc, model.short_epc(t.epc))}: {model.implausible_label(t)}" for t in marked]
    n = np.searchsorted(np.array(has), counts, side="left")  # marked among the revealed
    idx = np.concatenate([np.arange(c) for c in n]).astype(np.int64)
    half = np.full((idx.size, 3), model.IMPLAUSIBLE_HALF_M, dtype=np.float32)
    cols = rr.Boxes3D.columns(centers=pos[idx], half_sizes=half)
    rec.send_columns("world/tags/implausible", indexes=[_Times(steps)], columns=[*cols.partition(n)])
    rec.log("world/tags/implausible", rr.Boxes3D.from_fields(
        colors=[(*model.IMPLAUSIBLE, 255)], radii=0.004, fill_mode=rr.components.FillMode.MajorWireframe),
        static=True)
    # The words sit just above the box: a label at its centre would cover the tag's own.
    above = pos + np.array([0.0, 0.0, model.IMPLAUSIBLE_HALF_M + 0.025], dtype=np.float32)
    cols = rr.Points3D.columns(positions=above[idx], labels=[labels[i] for i in idx])
    rec.send_columns("world/tags/implausible/why", indexes=[_Times(steps)], columns=[*cols.partition(n)])
    rec.log("world/tags/implausible/why", rr.Points3D.from_fields(
        colors=[(*model.IMPLAUSIBLE, 255)], radii=0.004, show_labels=len(marked) <= 24), static=True)
    below = [k for k, t in enumerate(marked) if "below_floor" in t.flags]
    if below:
        floor_z = PlausibleVolume.of_scene(scene).floor_z_m
        drops = np.stack([pos[below], pos[below]], axis=1)
        drops[:, 0, 2] = floor_z
        nb = np.searchsorted(np.array(below), n, side="left")
        bidx = np.concatenate([np.arange(c) for c in nb]).astype(np.int64)
        rec.send_columns("world/tags/implausible/below_floor", indexes=[_Times(steps)], columns=[
            *rr.LineStrips3D.columns(strips=drops[bidx]).partition(nb)])
        rec.log("world/tags/implausible/below_floor", rr.LineStrips3D.from_fields(
            colors=[(*model.IMPLAUSIBLE, 255)], radii=0.003), static=True)
    for shelf in scene.shelves:
        if any(_hides(shelf, p, model.IMPLAUSIBLE_HALF_M) for p in pos):
            rec.log(f"world/shelves/{shelf.id}", rr.Mesh3D.from_fields(
                albedo_factor=_rgba32((255, 255, 255), SEE_THROUGH_ALPHA)), static=True)


def uncertainty_ellipsoids(covariances: np.ndarray, sigmas: float = 2.0, min_half_m: float = 0.002
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Half-sizes (``sigmas`` standard deviations along each principal axis, at least
    ``min_half_m`` so a flat 2-D covariance still shows as a disc) and xyzw quaternions."""
    from scipy.spatial.transform import Rotation

    values, vectors = np.linalg.eigh((covariances + np.swapaxes(covariances, 1, 2)) / 2)
    half = np.maximum(sigmas * np.sqrt(np.clip(values, 0.0, None)), min_half_m)
    flip = np.linalg.det(vectors) < 0
    vectors[flip, :, 0] *= -1  # a proper rotation
    return half.astype(np.float32), Rotation.from_matrix(vectors).as_quat().astype(np.float32)


def log_uncertainty(rec, tags_in_order, steps: np.ndarray, counts: np.ndarray) -> None:
    """``world/tags/uncertainty``: the 2-sigma ellipsoid of each located tag that has a
    covariance, appearing with the tag (same snapshots as ``world/tags/located``)."""
    import rerun as rr

    has = [k for k, t in enumerate(tags_in_order) if t.covariance_m2 is not None]
    if not has:
        return
    centres = np.array([tags_in_order[k].position_m for k in has], dtype=np.float32)
    half, quat = uncertainty_ellipsoids(np.array([tags_in_order[k].covariance_m2 for k in has]))
    n = np.searchsorted(np.array(has), counts, side="left")
    idx = np.concatenate([np.arange(c) for c in n])
    cols = rr.Ellipsoids3D.columns(centers=centres[idx], half_sizes=half[idx], quaternions=quat[idx])
    rec.send_columns("world/tags/uncertainty", indexes=[_Times(steps)], columns=[*cols.partition(n)])
    rec.log("world/tags/uncertainty", rr.Ellipsoids3D.from_fields(
        colors=[(255, 255, 255, 70)], fill_mode=rr.components.FillMode.Solid), static=True)


def log_read_flashes(rec, capture: Capture, bin_s: float = READ_BIN_S) -> None:
    """``world/reads``: in every ``bin_s`` of the capture, the tags read (where they really
    are), lit by their strongest RSSI; this is the beam sweeping across the shelf."""
    import rerun as rr

    reads, scene = capture.reads, capture.scene
    if not len(reads):
        return
    known = {t.epc: t.position_m for t in scene.tags if t.position_m is not None}
    table = np.full((len(reads.epcs), 3), np.nan)
    for k, e in enumerate(reads.epcs):
        if e in known:
            table[k] = known[e]
    lo, hi = model.capture_span_s(capture)
    b = np.floor((reads.t_s - lo) / bin_s).astype(np.int64)
    n_bins = int(b.max()) + 2
    key = b * len(reads.epcs) + reads.epc
    order = np.argsort(key, kind="stable")
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    best = np.maximum.reduceat(reads.rssi_dbm[order], starts)
    ukey = ks[starts]
    ub, ue = ukey // len(reads.epcs), ukey % len(reads.epcs)
    ok = np.isfinite(table[ue, 0])
    ub, ue, best = ub[ok], ue[ok], best[ok]
    counts = np.bincount(ub, minlength=n_bins)
    r_lo, r_hi = np.percentile(reads.rssi_dbm, [5, 99.5]) if len(reads) > 20 else (-80.0, -30.0)
    times = lo + (np.arange(n_bins) + 1) * bin_s
    rec.send_columns("world/reads", indexes=[_Times(times)], columns=[
        *rr.Points3D.columns(positions=table[ue].astype(np.float32),
                             colors=rssi_colors(best, r_lo, r_hi)).partition(counts)])
    rec.log("world/reads", rr.Points3D.from_fields(radii=0.016), static=True)


# ---------------------------------------------------------------------------- traces


def _styles() -> dict[str, _Style]:
    """Style of each series (no colour where the colour is per row)."""
    import rerun as rr

    c = model.TRACE
    styles = {
        "reads": rr.SeriesPoints(names="reads (blue: in the window)", markers="circle", marker_sizes=2.5),
        "fit": rr.SeriesLines(names=["wavelet-denoised", "fitted parabola"], colors=[c["denoised"], c["fit"]],
                              widths=[2.0, 3.0]),
        "parabola": rr.SeriesLines(names="fitted parabola", colors=[c["fit"]], widths=3.0),
        "peak": rr.SeriesPoints(names="peak (red), Eq. 9 corrected (green), θ_max (yellow)",
                                markers="diamond", marker_sizes=8.0),
        "window": rr.SeriesLines(names="§5.2 window", colors=[c["window"]], widths=1.5),
        "zone": rr.SeriesLines(names="interrogation zone (Wang)", colors=[c["zone"]], widths=1.5),
        "phase": rr.SeriesPoints(names="phase, coloured by channel", markers="circle", marker_sizes=2.0),
    }
    return {k: _Style(v) for k, v in styles.items()}


def log_trace(rec, tr: model.Trace, styles: dict | None = None, chan: ChannelColors | None = None,
              batch: _SeriesBatch | None = None, skip_reads: bool = False) -> None:
    """One tag's trace in one spin: one `send_columns` call per series, style included
    (queued on ``batch`` when given; the caller sends it)."""
    styles = _styles() if styles is None else styles
    own = batch is None
    batch = _SeriesBatch() if own else batch

    def _series(_rec, path, t, y, colors=None, style=None):
        batch.add(path, t, y, colors, style)

    base = f"traces/{tr.epc}/{tr.spin}"
    c = model.TRACE
    kept_c = np.where(tr.kept[:, None], np.array(c["kept"], np.uint8), np.array(c["rssi"], np.uint8))
    if not skip_reads:
        _series(rec, f"{base}/reads", tr.t_s, tr.rssi_dbm, kept_c, styles["reads"])
    dn = tr.denoised_t_s.size and tr.denoised_dbm.size == tr.denoised_t_s.size
    if dn and tr.fit_on_denoised_dbm is not None and tr.fit_on_denoised_dbm.size == tr.denoised_t_s.size:
        # Both curves at the denoised reads' times: one entity, two series.
        _series(rec, f"{base}/fit", tr.denoised_t_s, np.stack([tr.denoised_dbm, tr.fit_on_denoised_dbm], 1),
                style=styles["fit"])
    elif tr.fit_t_s.size:
        _series(rec, f"{base}/fit", tr.fit_t_s, tr.fit_dbm, style=styles["parabola"])
    y_hi = float(np.max(tr.rssi_dbm)) + 1.0
    marks = []
    if tr.peak is not None:
        marks.append((tr.peak[0], tr.peak[1], c["peak"]))
        if tr.corrected_t_s is not None and abs(tr.corrected_t_s - tr.peak[0]) > 1e-6:
            marks.append((tr.corrected_t_s, tr.peak[1], c["corrected"]))
    if tr.theta_max_s is not None:
        marks.append((tr.theta_max_s, tr.peak[1] if tr.peak is not None else y_hi, c["theta_max"]))
    if marks:
        marks.sort(key=lambda m: m[0])
        _series(rec, f"{base}/peak", np.array([m[0] for m in marks]), np.array([m[1] for m in marks]),
                np.array([m[2] for m in marks], dtype=np.uint8), styles["peak"])
    if tr.window_t_s.size:
        _series(rec, f"{base}/window", tr.window_t_s, tr.window_dbm, style=styles["window"])
    if tr.zone_t_s is not None and tr.zone_t_s.size:
        _series(rec, f"{base}/zone", tr.zone_t_s, tr.zone_dbm, style=styles["zone"])
    ok = np.isfinite(tr.phase_rad)
    if ok.any():
        colour = chan or ChannelColors(tr.channel_mhz)
        _series(rec, f"{base}/phase", tr.t_s[ok], tr.phase_rad[ok], colour(tr.channel_mhz[ok]),
                styles["phase"])
    if own:
        batch.send(rec)


def log_traces(rec, capture: Capture, estimates: Estimates) -> int:
    """Every tag's trace (targets, and references the method reports or that were read)."""
    import rerun as rr

    index = model.spin_read_index(capture)
    trs_ = model.traces(capture, estimates, index) + model.reference_traces(capture, estimates, index)
    styles = _styles()
    chan = ChannelColors(capture.reads.channel_mhz)
    batch = _SeriesBatch()
    for tr in trs_:
        log_trace(rec, tr, styles, chan, batch)
    batch.send(rec)
    for tag in list(estimates.tags) + list(estimates.references):
        rec.log(f"traces/{tag.epc}/info", rr.TextDocument(model.tag_report(tag, estimates.method),
                                                          media_type=rr.MediaType.MARKDOWN), static=True)
    return len(trs_)


def legend_markdown(estimates: Estimates | None) -> str:
    sq = {"good": "🟩", "fair": "🟨", "poor": "🟥", "ok": "🟦", "flagged": "🟧", "failed": "❌"}
    lines = ["### Legend", ""]
    if estimates is not None:
        lines += [f"**{estimates.method}**: {model.summary_line(estimates)}", ""]
    lines += [f"- {sq[k]} located, {v[1]}" for k, v in model.QUALITY.items() if k in sq]
    lines += [f"- magenta box = {model.QUALITY['implausible'][1]}; magenta line = how far below "
              "the floor"]
    lines += ["- 🟪 reference tag · ⬜ label = true position · red line = error",
              "- blue lobe = antenna beam (one-way cos^q pattern) · blue lines = bearing rays",
              "- yellow dots = tags being read now (brighter = stronger RSSI)", "",
              "**Trace**: grey/blue dots = reads (blue: inside the §5.2 window) · orange = "
              "wavelet-denoised · pink = fitted parabola · red ◆ = peak · green ◆ = after the Eq. 9 "
              "reference correction · grey ⊔ = window · cyan ⊓ = Wang's zone, yellow ◆ = θ_max.", "",
              "Pick another tag: select it in the 3-D view, read its EPC, and set the trace views' "
              "origin to `traces/EPC` (or run `antspin view CAPTURE --tag EPC`)."]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- blueprint


def blueprint(capture: Capture, estimates: Estimates | None, tag_epc: str | None = None,
              panels: bool = True, eye: tuple | None = None):
    """3-D scene large on the left; the selected tag's RSSI trace, phase and numbers on the right.

    ``tag_epc``: whose trace to show (default: the worst-located tag); ``panels`` False hides
    the side panels (for screenshots); ``eye``: (position, look-at) of the 3-D camera."""
    import rerun.blueprint as rrb

    eye, target = eye if eye is not None else model.camera_pose(capture.scene)
    view3d = rrb.Spatial3DView(
        origin="world", name="Scene",
        eye_controls=rrb.EyeControls3D(position=eye, look_target=target, eye_up=[0, 0, 1]),
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.25, color=[90, 95, 110, 110]),
        background=[22, 24, 30])
    tag, spins = None, []
    if estimates is not None:
        if tag_epc:
            tag = next((t for t in list(estimates.tags) + list(estimates.references)
                        if t.epc.upper() == tag_epc.upper()), None)
            if tag is None:
                raise ValueError(f"--tag {tag_epc}: no such tag in the estimates")
        else:
            tag = model.worst_tag(estimates)
        epc = tag.epc if tag is not None else None
        spins = list(tag.spins) if tag is not None else []
    else:  # a live spin: nothing located yet; show the chosen (or first) target as it is read
        targets = capture.scene.targets
        epc = tag_epc.upper() if tag_epc else (targets[0].epc if targets else None)
        spins = [s.id for s in capture.scene.spins]
    if epc is not None:
        origin = f"traces/{epc}"
        kw, kw_rssi = {}, {}
        trs_ = [tr for tr in model.traces(capture, Estimates(estimates.method, [tag])) if tr.t_s.size] \
            if tag is not None else []
        if trs_:
            best = max(trs_, key=lambda tr: tr.peak[1] if tr.peak is not None else -np.inf)
            lo, hi = best.span_s
            kw["axis_x"] = rrb.TimeAxis(view_range=rrb.TimeRange(
                start=rrb.TimeRangeBoundary.absolute(seconds=lo),
                end=rrb.TimeRangeBoundary.absolute(seconds=hi)))
            if best.y_range_dbm is not None:
                kw_rssi["axis_y"] = rrb.ScalarAxis(range=best.y_range_dbm)
        phase = [f"$origin/{sid}/phase" for sid in spins]
        name = model.tag_names(capture.scene).get(epc, epc)
        right = [
            rrb.TimeSeriesView(origin=origin, contents=["+ $origin/**", *(f"- {p}" for p in phase)],
                               name=f"RSSI of tag {name} (dBm)", plot_legend=rrb.PlotLegend(corner="LeftTop"),
                               **kw, **kw_rssi),
            rrb.TimeSeriesView(origin=origin, contents=phase, name="Phase per channel (rad)",
                               plot_legend=rrb.PlotLegend(visible=False),
                               axis_y=rrb.ScalarAxis(range=(0.0, 2 * np.pi)), **kw),
            rrb.Tabs(rrb.TextDocumentView(origin=f"{origin}/info", name="Tag"),
                     rrb.TextDocumentView(origin="legend", name="Legend")),
        ]
        layout = rrb.Horizontal(view3d, rrb.Vertical(*right, row_shares=[3, 1.5, 2.3]), column_shares=[3, 2])
    else:
        layout = rrb.Horizontal(view3d, rrb.TextDocumentView(origin="legend", name="Legend"),
                                column_shares=[3, 1])
    side = "collapsed" if panels else "hidden"
    return rrb.Blueprint(layout, rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
                         rrb.BlueprintPanel(state=side), rrb.SelectionPanel(state=side),
                         rrb.TopPanel(state="expanded" if panels else "hidden"))


# ---------------------------------------------------------------------------- all of it


def log_capture(rec, capture: Capture, estimates: Estimates | None, *, traces: bool = True,
                flashes: bool = True) -> dict[str, float]:
    """Log a capture and its estimates to ``rec`` (any sink). Returns seconds per part."""
    import rerun as rr

    timings = {}
    t0 = time.perf_counter()
    log_scene(rec, capture)
    timings["scene"] = time.perf_counter() - t0
    if flashes:
        t1 = time.perf_counter()
        log_read_flashes(rec, capture)
        timings["reads"] = time.perf_counter() - t1
    if estimates is not None:
        t1 = time.perf_counter()
        log_estimates(rec, capture, estimates)
        timings["estimates"] = time.perf_counter() - t1
        if traces:
            t1 = time.perf_counter()
            log_traces(rec, capture, estimates)
            timings["traces"] = time.perf_counter() - t1
    rec.log("legend", rr.TextDocument(legend_markdown(estimates), media_type=rr.MediaType.MARKDOWN),
            static=True)
    timings["total"] = time.perf_counter() - t0
    return timings


def new_recording(recording_id: str | None = None):
    import rerun as rr

    return rr.RecordingStream(APP_ID, recording_id=recording_id)


def save_rrd(path, capture: Capture, estimates: Estimates | None, tag_epc: str | None = None,
             panels: bool = True) -> dict[str, float]:
    """Write a .rrd with the default blueprint; returns the timings of `log_capture`."""
    rec = new_recording()
    rec.save(str(path), default_blueprint=blueprint(capture, estimates, tag_epc, panels))
    timings = log_capture(rec, capture, estimates)
    rec.flush()
    rec.disconnect()
    return timings


def bench_rerun(repeat: int = 1) -> str:
    """Markdown: time to log the 1,000-tag x 500-read throughput capture (app.bench), and each
    part's ratio to ``pandas.read_csv`` of the same reads.csv, timed in the same run."""
    import tempfile
    from pathlib import Path

    from antspin.capture import write_capture
    from antspin.methods import get_method
    from app.bench import csv_floor, throughput_capture

    cap = throughput_capture()
    est = get_method("paper").locate(cap)
    best: dict[str, float] | None = None
    with tempfile.TemporaryDirectory() as tmp:
        floor = csv_floor(write_capture(Path(tmp) / "cap", cap))
        for _ in range(max(1, repeat)):
            t0 = time.perf_counter()
            timings = save_rrd(Path(tmp) / "bench.rrd", cap, est)
            timings["total+flush"] = time.perf_counter() - t0
            if best is None or timings["total+flush"] < best["total+flush"]:
                best = timings
            size = (Path(tmp) / "bench.rrd").stat().st_size
    n = len(cap.reads)
    rows = [f"### Rerun logging: {len(cap.scene.targets)} tags, {n:,} reads (`log_capture` to .rrd)", "",
            f"Best of {max(1, repeat)}; .rrd size {size / 1e6:.1f} MB.", "", "| part | seconds | x floor |",
            "|---|---:|---:|"]
    rows += [f"| {k} | {v:.3f} | {v / floor:.1f} |" for k, v in best.items()]
    rows.append(f"\nReads logged per second: {n / best['total+flush']:,.0f}.")
    rows.append(f"\nFloor: plain `pandas.read_csv` of the same capture's reads.csv (every read parsed once), "
                f"{floor:.3f} s, best of 3 in the same run.")
    return "\n".join(rows)


__all__ = ["blueprint", "bench_rerun", "log_capture", "log_estimates", "log_implausible", "log_read_flashes",
           "log_scene", "log_trace", "log_traces", "save_rrd", "TIMELINE"]
