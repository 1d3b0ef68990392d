"""Each tag's trace in Rerun: ``traces/EPC/SPIN/...`` series on the ``capture_time`` timeline.

One `send_columns` call per series, queued on a `SeriesBatch` (every trace of a capture in
one batch): the raw reads, the wavelet-denoised curve and the fitted parabola, the peaks,
the §5.2 window, Wang's zone and the phase per channel; ``traces/EPC/info`` the numbers.
"""

from __future__ import annotations

import colorsys

import numpy as np

from antspin.capture import Capture
from antspin.estimate import Estimates

from . import model
from .rerun_columns import SeriesBatch, SeriesStyle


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


def trace_styles() -> dict[str, SeriesStyle]:
    """Style of each series (no colour where the colour is per row)."""
    import rerun as rr

    c = model.TRACE
    styles = {
        "reads": rr.SeriesPoints(names="reads (blue: in the window)", markers="circle", marker_sizes=2.5),
        "fit": rr.SeriesLines(names=["wavelet-denoised", "fitted parabola"], colors=[c["denoised"], c["fit"]],
                              widths=[2.0, 3.0]),
        "parabola": rr.SeriesLines(names="fitted parabola", colors=[c["fit"]], widths=3.0),
        "pattern fit": rr.SeriesLines(names="fitted antenna pattern (fused)", colors=[c["fit"]], widths=3.0),
        "peak": rr.SeriesPoints(names="peak (red), Eq. 9 corrected (green), θ_max (yellow)",
                                markers="diamond", marker_sizes=8.0),
        "window": rr.SeriesLines(names="§5.2 window", colors=[c["window"]], widths=1.5),
        "zone": rr.SeriesLines(names="interrogation zone (Wang)", colors=[c["zone"]], widths=1.5),
        "phase": rr.SeriesPoints(names="phase, coloured by channel", markers="circle", marker_sizes=2.0),
    }
    return {k: SeriesStyle(v) for k, v in styles.items()}


def log_trace(rec, tr: model.Trace, styles: dict | None = None, chan: ChannelColors | None = None,
              batch: SeriesBatch | None = None, skip_reads: bool = False) -> None:
    """One tag's trace in one spin: one `send_columns` call per series, style included
    (queued on ``batch`` when given; the caller sends it)."""
    styles = trace_styles() if styles is None else styles
    own = batch is None
    batch = SeriesBatch() if own else batch

    base = f"traces/{tr.epc}/{tr.spin}"
    c = model.TRACE
    kept_c = np.where(tr.kept[:, None], np.array(c["kept"], np.uint8), np.array(c["rssi"], np.uint8))
    if not skip_reads:
        batch.add(f"{base}/reads", tr.t_s, tr.rssi_dbm, kept_c, styles["reads"])
    dn = tr.denoised_t_s.size and tr.denoised_dbm.size == tr.denoised_t_s.size
    if dn and tr.fit_on_denoised_dbm is not None and tr.fit_on_denoised_dbm.size == tr.denoised_t_s.size:
        # Both curves at the denoised reads' times: one entity, two series.
        batch.add(f"{base}/fit", tr.denoised_t_s, np.stack([tr.denoised_dbm, tr.fit_on_denoised_dbm], 1),
                  style=styles["fit"])
    elif tr.fit_t_s.size:
        batch.add(f"{base}/fit", tr.fit_t_s, tr.fit_dbm, style=styles.get(tr.fit_label, styles["parabola"]))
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
        batch.add(f"{base}/peak", np.array([m[0] for m in marks]), np.array([m[1] for m in marks]),
                  np.array([m[2] for m in marks], dtype=np.uint8), styles["peak"])
    if tr.window_t_s.size:
        batch.add(f"{base}/window", tr.window_t_s, tr.window_dbm, style=styles["window"])
    if tr.zone_t_s is not None and tr.zone_t_s.size:
        batch.add(f"{base}/zone", tr.zone_t_s, tr.zone_dbm, style=styles["zone"])
    ok = np.isfinite(tr.phase_rad)
    if ok.any():
        colour = chan or ChannelColors(tr.channel_mhz)
        batch.add(f"{base}/phase", tr.t_s[ok], tr.phase_rad[ok], colour(tr.channel_mhz[ok]),
                  styles["phase"])
    if own:
        batch.send(rec)


def log_traces(rec, capture: Capture, estimates: Estimates) -> int:
    """Every tag's trace (targets, and references the method reports or that were read)."""
    import rerun as rr

    index = model.spin_read_index(capture)
    trs_ = model.traces(capture, estimates, index) + model.reference_traces(capture, estimates, index)
    styles = trace_styles()
    chan = ChannelColors(capture.reads.channel_mhz)
    batch = SeriesBatch()
    for tr in trs_:
        log_trace(rec, tr, styles, chan, batch)
    batch.send(rec)
    for tag in list(estimates.tags) + list(estimates.references):
        rec.log(f"traces/{tag.epc}/info", rr.TextDocument(model.tag_report(tag, estimates.method),
                                                          media_type=rr.MediaType.MARKDOWN), static=True)
    return len(trs_)
