"""The Selected-tag panel (docked left): a tag's RSSI trace with the §5.2 fit, and its numbers."""

from __future__ import annotations

import numpy as np

from antspin.estimate import Estimates, TagEstimate

from .. import model
from .scene_view import _hex
from .texts import TAG_HINT


class TagPanel:
    """Owns ``tag_panel``, ``g_plot``, ``g_tag`` and ``selected``."""

    def _build_tag_panel(self, gui) -> None:
        from viser import uplot

        # The tag inspector: a panel of its own, docked on the left.
        self.tag_panel = gui.add_panel()
        with self.tag_panel.add_tab("Selected tag"):
            self.g_plot = gui.add_uplot((np.zeros(2), np.zeros(2)), (uplot.Series(label="t (s)"),
                                                                     uplot.Series(label="RSSI")),
                                        title="RSSI trace", aspect=1.25, visible=False)
            self.g_tag = gui.add_markdown(TAG_HINT)
        self.tag_panel.dock_left()
        self.tag_panel.set_width(440)

    def on_pick(self, node: str, instance: int | None) -> None:
        """A click on a batched tag node (located, truth or reference)."""
        epcs = self.picks.get(node, [])
        if instance is None or not 0 <= instance < len(epcs):
            return
        self._safely(lambda: self.select(epcs[instance]))

    def select(self, epc: str) -> dict:
        """Show a tag's trace (reads, window, denoised curve, parabola, peak) and numbers."""
        from viser import uplot

        with self.lock:
            if self.capture is None:
                raise ValueError("nothing loaded")
            scene = self.capture.scene
            est = None
            if self.estimates is not None:
                est = next((t for t in list(self.estimates.tags) + list(self.estimates.references)
                            if t.epc == epc), None)
            pending = False
            if est is None:  # a reference (or a tag not located yet): its raw reads
                tag = scene.tag(epc)
                est = TagEstimate(epc, role=tag.role, truth_m=tag.position_m, plane=tag.plane)
                trs_ = model.raw_traces(self.capture, epc)
                pending = tag.role == "target" and (self.spinning or self.stopped)
            else:
                trs_ = model.traces(self.capture, Estimates(self.method, [est]))
            self.selected = epc
            if not (self.spinning or self.stopped):  # point each antenna where it saw the tag
                for sid, se in est.spins.items():
                    if se.bearing_rad is not None:
                        self.set_azimuth(scene.spin(sid).antenna, se.bearing_rad)
            report = model.tag_report(est, self.method, pending=pending)
            self.g_tag.content = report.replace("### ", "#### ")
            self._highlight(est)
            if not trs_:
                self.g_plot.visible = False
                return {"epc": epc, "series": 0}
            tr = max(trs_, key=lambda t: t.peak[1] if t.peak is not None else -np.inf)
            data, series = self._plot_data(tr, uplot)
            lo, hi = tr.span_s
            scales = {"x": uplot.Scale(time=False, auto=False, range=(lo, hi))}
            if tr.y_range_dbm is not None:
                scales["y"] = uplot.Scale(auto=False, range=(tr.y_range_dbm[0], tr.y_range_dbm[1] - 3))
            title = f"RSSI of {model.tag_names(scene).get(epc, epc)} in spin {tr.spin} (dBm vs s)"
            with self.server.atomic():
                self.g_plot.data, self.g_plot.series, self.g_plot.scales = data, series, scales
                self.g_plot.title, self.g_plot.visible = title, True
            return {"epc": epc, "series": len(series) - 1, "points": int(len(data[0])), "spin": tr.spin}

    def _plot_data(self, tr: model.Trace, uplot):
        """uPlot's aligned columns: one x (union of times), NaN where a series has no point."""
        c = model.TRACE
        parts = [
            ("reads", tr.t_s[~tr.kept], tr.rssi_dbm[~tr.kept], c["rssi"], "points", 3),
            ("in window", tr.t_s[tr.kept], tr.rssi_dbm[tr.kept], c["kept"], "points", 4),
            ("denoised", tr.denoised_t_s, tr.denoised_dbm, c["denoised"], "line", 2),
            (tr.fit_label, tr.fit_t_s, tr.fit_dbm, c["fit"], "line", 3),
            ("window", tr.window_t_s, tr.window_dbm, c["window"], "line", 1.5),
        ]
        if tr.zone_t_s is not None:
            parts.append(("zone (Wang)", tr.zone_t_s, tr.zone_dbm, c["zone"], "line", 1.5))
        if tr.peak is not None:
            parts.append(("peak", np.array([tr.peak[0]]), np.array([tr.peak[1]]), c["peak"], "points", 11))
            if tr.corrected_t_s is not None:
                parts.append(("Eq. 9 corrected", np.array([tr.corrected_t_s]), np.array([tr.peak[1]]),
                              c["corrected"], "points", 9))
        if tr.theta_max_s is not None and tr.peak is not None:
            parts.append(("θ_max", np.array([tr.theta_max_s]), np.array([tr.peak[1]]), c["theta_max"],
                          "points", 9))
        parts = [p for p in parts if len(p[1])]
        x = np.concatenate([p[1] for p in parts])
        order = np.argsort(x, kind="stable")
        x = x[order]
        cols = []
        offset = 0
        for p in parts:
            y = np.full(x.size, np.nan)
            idx = np.arange(offset, offset + len(p[1]))
            y[np.argsort(order, kind="stable")[idx]] = p[2]
            offset += len(p[1])
            cols.append(y)
        series = [uplot.Series(label="t (s)")]
        for name, _, _, colour, kind, size in parts:
            if kind == "points":
                series.append(uplot.Series(label=name, stroke=_hex(colour), width=0,
                                           points=uplot.Series_Points(show=True, size=size, fill=_hex(colour),
                                                                      stroke=_hex(colour)),
                                           spanGaps=True))
            else:
                series.append(uplot.Series(label=name, stroke=_hex(colour), width=size, spanGaps=True,
                                           points=uplot.Series_Points(show=False)))
        return (x, *cols), tuple(series)

    def _highlight(self, est: TagEstimate) -> None:
        self._remove("/selection")
        s = self.server.scene
        # An explicit parent: removing it takes its children (an implicit one would stay behind).
        self.nodes["/selection"] = s.add_frame("/selection", show_axes=False)
        for key, p in (("estimate", est.position_m), ("truth", est.truth_m)):
            if p is None:
                continue
            name = f"/selection/{key}"
            self.nodes[name] = s.add_icosphere(name, radius=0.055, color=(255, 200, 0), wireframe=True,
                                               subdivisions=2, position=tuple(p), cast_shadow=False)
        label_at = est.position_m if est.position_m is not None else est.truth_m
        if label_at is not None:
            name = "/selection/label"
            self.nodes[name] = s.add_label(name, model.tag_names(self.scene).get(est.epc, est.epc),
                                           position=tuple(label_at + [0, 0, 0.06]), anchor="bottom-center")
