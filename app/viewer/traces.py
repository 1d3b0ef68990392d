"""Each tag's RSSI trace in a spin, ready to plot: its reads, the §5.2 window and denoised
curve, the fitted parabola and its peak (before and after Eq. 9), Wang's zone and θ_max,
split where a 360° spin wraps. Both viewers draw these (`app.viewer.model` re-exports them)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from antspin.capture import Capture
from antspin.estimate import Estimates, SpinEstimate, TagEstimate
from antspin.peaks import PeakParams, main_block, unwrap_full_turn


@dataclass
class Trace:
    """One tag in one spin, ready to plot, on the capture clock.

    A 360-degree spin's fit sees a lobe that straddles the spin's start as one contiguous
    block (reads before the end continue into those after the start); the plot keeps the
    capture clock, so the time cursor matches the beam in the 3-D view, and such a lobe's
    lines are drawn in two pieces (a NaN between them breaks the line).
    """

    epc: str
    spin: str
    t_s: np.ndarray  # every read of the tag in the spin, capture clock, sorted
    rssi_dbm: np.ndarray
    kept: np.ndarray  # bool mask over t_s: inside the §5.2 window
    block: np.ndarray  # bool mask over t_s: the main block
    denoised_t_s: np.ndarray  # (NaN-separated pieces where the lobe wraps)
    denoised_dbm: np.ndarray
    fit_t_s: np.ndarray
    fit_dbm: np.ndarray
    window_t_s: np.ndarray  # the window as a bracket: times and levels of a polyline
    window_dbm: np.ndarray
    peak: tuple[float, float] | None  # observed (t, dBm)
    corrected_t_s: float | None  # the peak time after Eq. 9's reference correction
    phase_rad: np.ndarray
    channel_mhz: np.ndarray
    zone_s: tuple[float, float] | None = None  # Wang: interrogation zone entry/exit
    zone_t_s: np.ndarray | None = None  # ... drawn as a bracket (⊓)
    zone_dbm: np.ndarray | None = None
    theta_max_s: float | None = None  # Wang: time of the max-RSS direction
    flag: str | None = None
    focus_s: tuple[float, float] | None = None  # where the plot should look (window or block)
    y_range_dbm: tuple[float, float] | None = None  # RSSI range there, with headroom for a legend
    fit_on_denoised_dbm: np.ndarray | None = None  # the parabola at denoised_t_s
    fit_label: str = "parabola"  # what fit_t_s/fit_dbm is: §5.2's parabola or a method's model

    @property
    def span_s(self) -> tuple[float, float]:
        if self.focus_s is not None:
            return self.focus_s
        return float(self.t_s.min()), float(self.t_s.max())


def _wrapper(spin):
    """Unwrapped (fit) time -> capture clock, for a 360-degree spin."""
    if not spin.is_full_turn:
        return lambda x: np.asarray(x, dtype=float)
    t0, turn = spin.t_start_s, spin.duration_s
    return lambda x: t0 + (np.asarray(x, dtype=float) - t0) % turn


def _pieces(t: np.ndarray, y: np.ndarray, wrap) -> tuple[np.ndarray, np.ndarray]:
    """A polyline in unwrapped time on the capture clock, broken (NaN) where it wraps."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size == 0:
        return t, y
    d = wrap(t)
    jumps = np.flatnonzero(np.diff(d) < 0) + 1
    if jumps.size == 0:
        return d, y
    parts_t, parts_y = [], []
    for seg_t, seg_y in zip(np.split(d, jumps), np.split(y, jumps), strict=True):
        parts_t.append(seg_t)
        parts_y.append(seg_y)
    # Later pieces come earlier on the clock: order pieces by time, NaN between them.
    order = np.argsort([p[0] for p in parts_t])
    out_t, out_y = [], []
    for k, i in enumerate(order):
        if k:
            out_t.append([0.5 * (out_t[-1][-1] + parts_t[i][0])])
            out_y.append([np.nan])
        out_t.append(parts_t[i])
        out_y.append(parts_y[i])
    return np.concatenate(out_t), np.concatenate(out_y)


def _azimuth_time(capture: Capture, spin_id: str, azimuth_deg: float) -> float:
    spin = capture.scene.spin(spin_id)
    rot = capture.rotation(spin)
    return float(rot.time_at_progress(rot.progress_of_azimuth(math.radians(azimuth_deg))))


def _bracket(lo: float, hi: float, y_lo: float, y_hi: float, wrap) -> tuple[np.ndarray, np.ndarray]:
    """A ⊔ from (lo, y_hi) down to y_lo, across to hi and up, in unwrapped time."""
    t = np.array([lo, lo, *np.linspace(lo, hi, 24)[1:-1], hi, hi])
    y = np.array([y_hi, y_lo, *np.full(22, y_lo), y_lo, y_hi])
    return _pieces(t, y, wrap)


def spin_trace(capture: Capture, tag: TagEstimate, est: SpinEstimate, reads_idx: np.ndarray | None) -> Trace:
    """The plot of one tag in one spin: from its `PeakFit` where the method kept one, else
    from the raw reads (``reads_idx``, the tag's reads in the spin in time order)."""
    reads = capture.reads
    spin = capture.scene.spin(est.spin)
    wrap = _wrapper(spin)
    fit = est.fit
    empty = np.zeros(0)
    window = None
    if fit is not None and fit.t_s.size:
        t_u, rssi, kept, block = fit.t_s, fit.rssi_dbm, fit.kept, fit.block
        tk = np.sort(t_u[kept])
        dn = fit.denoised_dbm if fit.denoised_dbm.size == tk.size else empty
        dn_t, dn_y = _pieces(tk, dn, wrap) if dn.size else (empty, empty)
        fit_dn = (_pieces(tk, fit.curve(tk), wrap)[1] if dn.size and fit.coeffs is not None
                  else np.full(dn_t.size, np.nan))
        if all(math.isfinite(w) for w in fit.window_s):
            window = fit.window_s
        if fit.coeffs is not None and tk.size:
            ft = np.linspace(tk[0], tk[-1], 60)
            fit_t, fit_y = _pieces(ft, fit.curve(ft), wrap)
        else:
            fit_t = fit_y = empty
        peak = None if fit.peak_t_s is None else (float(fit.peak_t_s), float(fit.peak_rssi_dbm))
        flag = fit.flag
    else:
        idx = reads_idx if reads_idx is not None else np.zeros(0, dtype=int)
        t_u, _ = unwrap_full_turn(reads.t_s[idx], spin)
        rssi = reads.rssi_dbm[idx]
        kept = np.zeros(t_u.size, dtype=bool)
        gap_s = PeakParams().gap_deg / max(math.degrees(spin.rate_rad_s), 1e-9)
        block = main_block(t_u, gap_s) if t_u.size else kept
        dn_t = dn_y = fit_t = fit_y = fit_dn = empty
        flag = est.flags[0] if est.flags else None
        peak = None
        if est.peak_t_s is not None and est.peak_rssi_dbm is not None:
            peak = (float(est.peak_t_s), float(est.peak_rssi_dbm))
        if est.model_t_s is not None and est.model_dbm is not None and est.model_t_s.size:
            fit_t, fit_y = _pieces(np.asarray(est.model_t_s, float), np.asarray(est.model_dbm, float), wrap)
    t = wrap(t_u)
    corrected = None
    if peak is not None and "time_correction_s" in est.details:
        corrected = float(wrap(peak[0] + float(est.details["time_correction_s"])))
    # fit.t_s is the reads in their original order (only moved one turn): it pairs
    # element-wise with the spin's read indices.
    if reads_idx is not None and reads_idx.size == t.size:
        phase, chan = reads.phase_rad[reads_idx], reads.channel_mhz[reads_idx]
    else:
        phase = chan = np.full(t.size, np.nan)
    core = rssi[kept] if kept.any() else (rssi[block] if block.any() else rssi)
    y_lo, y_hi = (float(np.min(core)) - 1.5, float(np.max(core)) + 1.0) if core.size else (-80.0, -30.0)
    win_t, win_y = _bracket(window[0], window[1], y_lo, y_hi, wrap) if window else (empty, empty)
    zone = theta_max = None
    d = est.details
    if "theta_in_deg" in d and "theta_out_deg" in d:
        zone = (_azimuth_time(capture, est.spin, d["theta_in_deg"]),
                _azimuth_time(capture, est.spin, d["theta_out_deg"]))
        theta_max = None if est.peak_t_s is None else float(est.peak_t_s)
        lo, hi = zone
        if hi < lo and spin.is_full_turn:
            hi += spin.duration_s
        zone_t, zone_y = _bracket(lo, hi, y_hi + 0.5, y_lo - 0.5, wrap)
    else:
        zone_t = zone_y = None
    # Focus: the window (or the zone, or the block) with some margin, on the capture clock.
    if window is not None:
        c, h = 0.5 * (window[0] + window[1]), 1.4 * (window[1] - window[0])
    elif block.any():
        c, h = 0.5 * (t_u[block].min() + t_u[block].max()), 0.6 * np.ptp(t_u[block]) + 1.0
    else:
        c, h = float(np.mean(t_u)) if t_u.size else 0.0, 5.0
    c = float(wrap(c))
    focus = (c - h, c + h)
    seen = rssi[(t >= focus[0]) & (t <= focus[1])]
    y_range = (float(seen.min()) - 2.0, float(seen.max()) + 0.8 * np.ptp(seen) + 3.0) if seen.size else None
    return Trace(tag.epc, est.spin, np.asarray(t, float), np.asarray(rssi, float), np.asarray(kept, bool),
                 np.asarray(block, bool), dn_t, dn_y, fit_t, fit_y, win_t, win_y, peak, corrected,
                 np.asarray(phase, float), np.asarray(chan, float), zone, zone_t, zone_y, theta_max, flag,
                 focus, y_range, fit_dn, est.model_label or "parabola")


def spin_read_index(capture: Capture) -> dict[tuple[str, str], np.ndarray]:
    """Indices of each (epc, spin id)'s reads, in time order."""
    out = {}
    groups = capture.reads.group_by_tag_antenna()
    t_all = capture.reads.t_s
    for spin in capture.scene.spins:
        for (epc, antenna), idx in groups.items():
            if antenna != spin.antenna:
                continue
            t = t_all[idx]
            lo = np.searchsorted(t, spin.t_start_s, side="left")
            hi = np.searchsorted(t, spin.t_end_s, side="right")
            if hi > lo:
                out[(epc, spin.id)] = idx[lo:hi]
    return out


def traces(capture: Capture, estimates: Estimates, index: dict | None = None) -> list[Trace]:
    """Every tag's trace in every spin (targets and the references the method reports)."""
    index = spin_read_index(capture) if index is None else index
    out = []
    for tag in list(estimates.tags) + list(estimates.references):
        for sid, est in tag.spins.items():
            idx = index.get((tag.epc, sid))
            if idx is None and est.fit is None:
                continue
            tr = spin_trace(capture, tag, est, idx)
            if tr.t_s.size:
                out.append(tr)
    return out


def reference_traces(capture: Capture, estimates: Estimates, index: dict | None = None) -> list[Trace]:
    """Raw traces of reference tags the method did not report (so every tag can be inspected)."""
    index = spin_read_index(capture) if index is None else index
    reported = {t.epc for t in estimates.references}
    out = []
    for ref in capture.scene.references:
        if ref.epc in reported:
            continue
        for spin in capture.scene.spins:
            idx = index.get((ref.epc, spin.id))
            if idx is None:
                continue
            tag = TagEstimate(ref.epc, role="reference", position_m=ref.position_m, truth_m=ref.position_m)
            out.append(spin_trace(capture, tag, SpinEstimate(spin=spin.id), idx))
    return out


def raw_traces(capture: Capture, epc: str, index: dict | None = None) -> list[Trace]:
    """One tag's reads in each spin, without a fit (a tag not located, or not located yet)."""
    index = spin_read_index(capture) if index is None else index
    tag = capture.scene.tag(epc)
    est = TagEstimate(epc, role=tag.role, truth_m=tag.position_m, plane=tag.plane)
    return [spin_trace(capture, est, SpinEstimate(spin=s.id), index[(epc, s.id)])
            for s in capture.scene.spins if (epc, s.id) in index]


# ---------------------------------------------------------------------------- reports
