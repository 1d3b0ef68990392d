"""A capture and its estimates in Rerun's 3-D world, logged in columns (`rr.send_columns`).

`log_capture` logs all of it: `log_scene` (shelves, antennas turning on their turntables,
beams, references, truth), `log_read_flashes` (the tags read, as the beam sweeps),
`log_estimates` (located tags as the beam passes them, error lines, `log_uncertainty`'s
ellipsoids, `log_implausible`'s boxes, failed tags, bearing rays), each tag's trace
(`rerun_traces`) and the legend. The entities are listed in `rerun_view`.
"""

from __future__ import annotations

import time

import numpy as np

from antspin.capture import Capture
from antspin.estimate import Estimates, TagEstimate
from antspin.plausibility import PlausibleVolume
from antspin.scene import Scene

from . import model
from .meshes import Mesh, part, quat_xyzw, quats_xyzw, shelf_mesh, stand_mesh, tag_rotations, trs
from .rerun_columns import Times, rgba32, strips_column
from .rerun_traces import log_traces

READ_BIN_S = 0.2


def _mesh3d(m: Mesh):
    import rerun as rr

    return rr.Mesh3D(vertex_positions=m.vertices, triangle_indices=m.faces, vertex_normals=m.normals,
                     vertex_colors=m.colors)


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
            rec.send_columns(f"{base}/rotor", indexes=[Times(t)],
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
        rgba = np.array([rgba32(model.BEAM, a) for a in alpha], dtype=np.uint32)
        rec.send_columns(f"{base}/rotor/panel/beam", indexes=[Times(np.array(bt))],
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
    normals = model.tag_normals(scene, tags, pos)
    quats = quats_xyzw(tag_rotations(normals))
    # Push the label 5 mm off its plane towards the antenna so it does not sink into a board.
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
        rec.send_columns("world/tags/located", indexes=[Times(steps)], columns=[*cols.partition(counts)])
        rec.log("world/tags/located", rr.Points3D.from_fields(radii=0.032, show_labels=show_labels),
                static=True)
        with_truth = [k for k, t in enumerate(np.array(tags, dtype=object)[order]) if t.truth_m is not None]
        if with_truth:
            wt = np.array(with_truth)
            truth = np.array([tags[order[k]].truth_m for k in wt], dtype=np.float32)
            strips = np.stack([truth, pos[wt]], axis=1)
            n_err = np.searchsorted(wt, counts, side="left")
            eidx = np.concatenate([np.arange(c) for c in n_err])
            rec.send_columns("world/tags/errors", indexes=[Times(steps)],
                             columns=[strips_column(strips[eidx], n_err)])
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
        rec.send_columns(f"world/rays/{sid}", indexes=[Times(steps)],
                         columns=[strips_column(strips[idx], counts)])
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
    rec.send_columns("world/tags/implausible", indexes=[Times(steps)], columns=[*cols.partition(n)])
    rec.log("world/tags/implausible", rr.Boxes3D.from_fields(
        colors=[(*model.IMPLAUSIBLE, 255)], radii=0.004, fill_mode=rr.components.FillMode.MajorWireframe),
        static=True)
    # The words sit just above the box: a label at its centre would cover the tag's own.
    above = pos + np.array([0.0, 0.0, model.IMPLAUSIBLE_HALF_M + 0.025], dtype=np.float32)
    cols = rr.Points3D.columns(positions=above[idx], labels=[labels[i] for i in idx])
    rec.send_columns("world/tags/implausible/why", indexes=[Times(steps)], columns=[*cols.partition(n)])
    rec.log("world/tags/implausible/why", rr.Points3D.from_fields(
        colors=[(*model.IMPLAUSIBLE, 255)], radii=0.004, show_labels=len(marked) <= 24), static=True)
    below = [k for k, t in enumerate(marked) if "below_floor" in t.flags]
    if below:
        floor_z = PlausibleVolume.of_scene(scene).floor_z_m
        drops = np.stack([pos[below], pos[below]], axis=1)
        drops[:, 0, 2] = floor_z
        nb = np.searchsorted(np.array(below), n, side="left")
        bidx = np.concatenate([np.arange(c) for c in nb]).astype(np.int64)
        rec.send_columns("world/tags/implausible/below_floor", indexes=[Times(steps)],
                         columns=[strips_column(drops[bidx], nb)])
        rec.log("world/tags/implausible/below_floor", rr.LineStrips3D.from_fields(
            colors=[(*model.IMPLAUSIBLE, 255)], radii=0.003), static=True)
    for shelf in scene.shelves:
        if any(_hides(shelf, p, model.IMPLAUSIBLE_HALF_M) for p in pos):
            rec.log(f"world/shelves/{shelf.id}", rr.Mesh3D.from_fields(
                albedo_factor=rgba32((255, 255, 255), SEE_THROUGH_ALPHA)), static=True)


def uncertainty_ellipsoids(tags: list[TagEstimate]) -> tuple[np.ndarray, np.ndarray]:
    """Half-sizes of each tag's 95 % ellipsoid (`model.ellipsoids_95`) and xyzw quaternions."""
    from scipy.spatial.transform import Rotation

    half, axes = model.ellipsoids_95(tags)
    return half.astype(np.float32), Rotation.from_matrix(axes).as_quat().astype(np.float32)


def log_uncertainty(rec, tags_in_order, steps: np.ndarray, counts: np.ndarray) -> None:
    """``world/tags/uncertainty``: the 95 % ellipsoid of each located tag that has a
    covariance, appearing with the tag (same snapshots as ``world/tags/located``)."""
    import rerun as rr

    has = [k for k, t in enumerate(tags_in_order) if t.covariance_m2 is not None]
    if not has:
        return
    centres = np.array([tags_in_order[k].position_m for k in has], dtype=np.float32)
    half, quat = uncertainty_ellipsoids([tags_in_order[k] for k in has])
    n = np.searchsorted(np.array(has), counts, side="left")
    idx = np.concatenate([np.arange(c) for c in n])
    cols = rr.Ellipsoids3D.columns(centers=centres[idx], half_sizes=half[idx], quaternions=quat[idx])
    rec.send_columns("world/tags/uncertainty", indexes=[Times(steps)], columns=[*cols.partition(n)])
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
    rec.send_columns("world/reads", indexes=[Times(times)], columns=[
        *rr.Points3D.columns(positions=table[ue].astype(np.float32),
                             colors=rssi_colors(best, r_lo, r_hi)).partition(counts)])
    rec.log("world/reads", rr.Points3D.from_fields(radii=0.016), static=True)


# ---------------------------------------------------------------------------- legend, all of it


def legend_markdown(estimates: Estimates | None) -> str:
    sq = {"good": "🟩", "fair": "🟨", "poor": "🟥", "ok": "🟦", "flagged": "🟧", "failed": "❌"}
    lines = ["### Legend", ""]
    if estimates is not None:
        lines += [f"**{estimates.method}**: {model.summary_line(estimates)}", ""]
        lines += [f"- ⚠ {w}" for w in model.warning_lines(estimates)] + [""] * bool(estimates.warnings)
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
