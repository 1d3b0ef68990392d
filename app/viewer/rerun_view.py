"""A capture (and its estimates) in Rerun: the 3-D scene over the capture clock + each tag's trace.

This module is the Rerun viewer's front door (``from app.viewer import rerun_view as rv``):
`new_recording`, `save_rrd`, and the names of the modules behind it:

- `rerun_log`: the 3-D world (`log_capture`, `log_scene`, `log_estimates`, `log_implausible`,
  `log_uncertainty`, `log_read_flashes`, `legend_markdown`, `rssi_colors`);
- `rerun_traces`: each tag's trace (`log_trace`, `log_traces`, `trace_styles`, `ChannelColors`);
- `rerun_blueprint`: the default layout (`blueprint`);
- `rerun_columns`: the Arrow columns under all of them (`Times`, `SeriesBatch`, `rgba32`).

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

from antspin.capture import Capture
from antspin.estimate import Estimates

from .rerun_blueprint import blueprint
from .rerun_columns import TIMELINE, SeriesBatch, Times, rgba32
from .rerun_log import (
    READ_BIN_S,
    SEE_THROUGH_ALPHA,
    legend_markdown,
    log_capture,
    log_estimates,
    log_implausible,
    log_read_flashes,
    log_scene,
    log_uncertainty,
    rssi_colors,
    uncertainty_ellipsoids,
)
from .rerun_traces import ChannelColors, log_trace, log_traces, trace_styles

APP_ID = "antspin"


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


__all__ = [
    "APP_ID", "READ_BIN_S", "SEE_THROUGH_ALPHA", "TIMELINE", "ChannelColors", "SeriesBatch", "Times",
    "blueprint", "legend_markdown", "log_capture", "log_estimates", "log_implausible", "log_read_flashes",
    "log_scene", "log_trace", "log_traces", "log_uncertainty", "new_recording", "rgba32", "rssi_colors",
    "save_rrd", "trace_styles", "uncertainty_ellipsoids",
]
