"""The default Rerun layout: the 3-D scene large on the left; the selected tag's RSSI trace,
its phase per channel and its numbers (or the legend) on the right."""

from __future__ import annotations

import numpy as np

from antspin.capture import Capture
from antspin.estimate import Estimates

from . import model
from .rerun_columns import TIMELINE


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
