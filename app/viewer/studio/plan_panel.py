"""The Plan panel: the deployment planner (`antspin.planner`) on the scene open in the studio.

*Forecast this layout* simulates the scene in randomised worlds and locates it, colours a
square on every target's face by its predicted error (green to red, the scale in the
panel), and lists the targets at risk and the other reference layouts, ranked on the same
worlds. *Apply the recommended layout* moves the references there; *Download the scene*
hands the layout, as moved or applied, to the browser as a scene file. After a gizmo moves an
antenna or a reference, the map follows at once with the quick forecast
(`antspin.planner.quick`: the layout model times the last Monte Carlo's ratio to it, about
0.1 s for a 40-tag scene), and the layout is forecast again by Monte Carlo in the
background, which replaces it a few seconds later.
"""

from __future__ import annotations

import dataclasses
import json
import threading

import numpy as np

from .. import model
from ..meshes import Mesh, quats_xyzw, tag_rotations

#: Worlds per forecast in the studio: the command line's default (`antspin plan`).
PLAN_WORLDS = 2
#: Searched layouts the studio verifies by Monte Carlo (the command line verifies 3).
PLAN_VERIFY = 2
#: Side of the square drawn on a target's face (m).
MAP_SQUARE_M = 0.05


def error_rgb(err_cm: np.ndarray, top_cm: float) -> np.ndarray:
    """Green (0) through yellow to red (``top_cm`` and beyond), (n, 3) uint8; grey if unknown."""
    e = np.asarray(err_cm, dtype=float)
    x = np.clip(np.nan_to_num(e) / max(top_cm, 1e-9), 0.0, 1.0)[:, None]
    green, yellow, red = np.array([70, 210, 90]), np.array([250, 220, 60]), np.array([240, 60, 50])
    rgb = np.where(x < 0.5, green + (yellow - green) * 2 * x, yellow + (red - yellow) * (2 * x - 1))
    rgb[~np.isfinite(e)] = (120, 120, 120)
    return rgb.astype(np.uint8)


def map_top_cm(p) -> float:
    """The error at the map's red end: the 95th percentile of the targets' forecasts (cm),
    of the last Monte Carlo (a quick forecast after a drag keeps its scale)."""
    err = np.array([100 * t.mean_m for t in p.current.targets])
    return float(np.nanpercentile(err, 95)) if np.isfinite(err).any() else 1.0


def _square() -> Mesh:
    """A square in the tag's face plane (local y-z), its normal +x."""
    h = MAP_SQUARE_M / 2
    v = np.array([[0, -h, -h], [0, h, -h], [0, h, h], [0, -h, h]], dtype=np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    return Mesh(v, f, np.tile(np.float32([1, 0, 0]), (4, 1)), np.full((4, 3), 255, np.uint8))


def panel_text(p) -> str:
    """The forecast for the panel, in short Markdown: the numbers, the map's scale, the
    targets most at risk, the layouts ranked."""
    import math

    from antspin.planner import rank

    from ...plan import _change
    from ...plan import _cm as cm

    cur = p.current
    risky = sorted((t for t in cur.targets if t.risks), key=lambda t: -t.mean_m if math.isfinite(t.mean_m)
                   else -math.inf)
    lines = [f"**Predicted error** {cm(cur.mean_m)} cm mean (± {cm(cur.spread_m)}), "
             f"{cm(cur.p90_m)} cm p90, over {p.worlds} randomised worlds of `{p.method}`.",
             f"Map: green 0 cm, red {map_top_cm(p):.0f} cm or more.", ""]
    margins = [c.margin_db for t in cur.targets for c in t.coverage.values() if math.isfinite(c.margin_db)]
    if margins:
        powered = sum(1 for t in cur.targets if t.coverage and all(c.reads and c.margin_db >= 0
                                                                  for c in t.coverage.values()))
        lines[-1:-1] = ["", f"**Coverage** {powered}/{len(cur.targets)} targets powered in every spin, "
                        f"{min(margins):+.1f} to {max(margins):+.1f} dB of margin at boresight."]
    if risky:
        lines.append(f"**At risk** ({len(risky)} of {len(cur.targets)}):")
        lines += [f"- {t.epc[-4:]}: {t.risks[0]}" for t in risky[:4]]
        lines.append("")
    lines += [f"- {r}" for r in cur.risks]
    if p.alternatives:
        lines += [f"**Layouts**: {len(p.screened)} searched by the quick forecast, the best "
                  f"{len(p.alternatives)} verified by Monte Carlo (mean cm, change; quick):", ""]
        for lay in sorted([cur, *p.alternatives], key=rank)[:6]:
            change = "" if lay is cur else f" ({_change(lay.mean_m, cur.mean_m)}; quick {cm(lay.quick_m)})"
            best = " ← recommended" if lay is p.best and lay is not cur else ""
            name = "**current**" if lay is cur else lay.name
            lines.append(f"- {name}: {cm(lay.mean_m)}{change}{best}")
    return "\n".join(lines)


class PlanPanel:
    """Owns ``g_plan_*``, ``plan`` (the last `antspin.planner.Plan`) and its worker."""

    def _build_plan_panel(self, gui) -> None:
        with gui.add_folder("Plan", expand_by_default=False):
            self.g_plan_run = gui.add_button("Forecast this layout")
            self.g_plan_apply = gui.add_button("Apply the recommended layout", disabled=True)
            self.g_plan_download = gui.add_button("Download the scene")
            self.g_plan_text = gui.add_markdown("Forecast the open scene's accuracy before it is set up: "
                                                "which targets are at risk, and where the references "
                                                "should go.")
        self.plan = None
        self.plan_generation = 0  # bumped when something else is opened: a forecast running then is dropped
        self._plan_thread: threading.Thread | None = None
        self._plan_again: bool | None = None  # a forecast asked for while one runs (with alternatives?)
        self.quick_plan = None  # the last quick forecast drawn (after a move)
        self.quick_shown = False  # and it is on the map, until a Monte Carlo replaces it
        self.layout_version = 0  # bumped by every move: a forecast older than what is drawn is not drawn
        self._drawn_version = -1
        self._quick_thread: threading.Thread | None = None
        self._quick_pending = False
        self.g_plan_run.on_click(lambda e: self._safely(lambda: self.forecast(alternatives=True, wait=False)))
        self.g_plan_apply.on_click(lambda e: self._safely(self.apply_plan))
        self.g_plan_download.on_click(lambda e: self._safely(lambda: self._download_scene(e.client)))

    @property
    def forecasting(self) -> bool:
        return self._plan_thread is not None and self._plan_thread.is_alive()

    def forecast(self, alternatives: bool = True, wait: bool = True) -> None:
        """Forecast the open scene (`antspin.planner.plan`) in a worker; with ``wait``, return
        when it is drawn. Asked again while one runs, it runs once more after it."""
        with self.lock:
            if self.scene is None:
                raise ValueError("open a scene or a capture to forecast")
            if self.forecasting:
                self._plan_again = bool(alternatives or self._plan_again)
                thread = self._plan_thread
            else:
                thread = threading.Thread(target=self._forecast_loop, args=(alternatives,), daemon=True,
                                          name="studio-plan")
                self._plan_thread = thread
                thread.start()
        if wait:
            while thread is not None:
                thread.join()
                thread = self._plan_thread

    def _forecast_loop(self, alternatives: bool) -> None:
        from antspin.planner import plan
        from antspin.sim import SimParams

        try:
            while True:
                with self.lock:
                    scene, generation, version = self.scene, self.plan_generation, self.layout_version
                    params = self.params if self.params is not None else SimParams()
                if not self.quick_shown:
                    self.g_plan_text.content = "forecasting… (simulating and locating the layout)"
                try:
                    got = plan(scene, params, worlds=PLAN_WORLDS, alternatives=alternatives,
                               verify=PLAN_VERIFY)
                    with self.lock:
                        if generation == self.plan_generation:  # still what is open
                            self._landed(got, version)
                except Exception as e:  # noqa: BLE001 - shown to the user
                    self.g_plan_text.content = f"⚠ **{type(e).__name__}**: {e}"
                with self.lock:
                    again, self._plan_again = self._plan_again, None
                    if again is None:
                        self._plan_thread = None  # with the check, so a request now starts a new one
                        return
                    alternatives = again
        finally:  # whatever ended it, `forecasting` must not stay true
            with self.lock:
                if self._plan_thread is threading.current_thread():
                    self._plan_thread = None

    def _landed(self, got, version: int) -> None:
        """A Monte Carlo forecast arrived (under the lock): the base of quick forecasts from
        now on; drawn if the layout has not moved since it started, else the quick forecast
        of the layout as it now is follows (the Monte Carlo of it is queued)."""
        self.plan = got
        if version != self.layout_version:
            self._start_quick()
            return
        self.quick_shown, self._drawn_version = False, version
        self.draw_plan()
        note = "" if self.source == "scene" else (
            "\n\n*A recorded capture: forecast in the simulator's nominal world family, not "
            "the capture's own physics; Apply is for scenes.*")
        self.g_plan_text.content = panel_text(got) + note
        self.g_plan_apply.disabled = got.best is got.current or self.source != "scene"

    def draw_plan(self, layout=None) -> None:
        """``/plan/map``: a square on each target's face, coloured by its predicted error
        (``layout``'s, a quick forecast; default the last Monte Carlo's), on the scale of
        the last Monte Carlo."""
        self._remove("/plan")
        p = self.plan
        layout = layout if layout is not None else (p.current if p is not None else None)
        if p is None or not layout.targets:
            return
        targets = layout.targets
        pos = np.array([t.position_m for t in targets], dtype=float)
        normals = model.tag_normals(self.scene, targets, pos)  # a target's plan carries its plane
        wxyz = quats_xyzw(tag_rotations(normals))[:, [3, 0, 1, 2]]
        err = np.array([100 * t.mean_m for t in targets])
        self.nodes["/plan"] = self.server.scene.add_frame("/plan", show_axes=False)
        self._batched("/plan/map", _square(), pos + 0.012 * normals, [t.epc for t in targets],
                      error_rgb(err, map_top_cm(p)), wxyz=wxyz)

    def apply_plan(self) -> None:
        """Move the references, antennas and spins to the recommended layout, and forecast it."""
        with self.lock:
            p = self.plan
            if p is None or p.best is p.current:
                raise ValueError("no better layout to apply: forecast first")
            if self.source != "scene":
                raise ValueError("Apply moves a scene's references; a recorded capture's were read where "
                                 "they were")
            best = p.best.scene
            self.scene = dataclasses.replace(self.scene, tags=best.tags, antennas=best.antennas,
                                             spins=best.spins)
            self.layout_version += 1  # a forecast of the layout before is not drawn over it
            self.draw_scene()
            self.g_summary.content = (self._summary_text()
                                      + f"\n\nlayout *{p.best.name}* applied: press *Re-run*")
        self.forecast(alternatives=False, wait=False)

    def scene_bytes(self) -> bytes:
        """The open layout as a scene file (`antspin.capture.scene_to_json`, its simulation
        parameters kept): what `antspin plan`, `antspin simulate` and the studio open."""
        from antspin.capture import scene_to_json

        with self.lock:
            if self.scene is None:
                raise ValueError("open a scene or a capture first")
            doc = scene_to_json(self.scene)
        return (json.dumps(doc, indent=2) + "\n").encode("utf-8")

    def _download_scene(self, client) -> None:
        """Hand the layout, as moved or applied, to the browser (nothing is written here)."""
        name = f"{self._stem()}-layout.json"
        client.send_file_download(name, self.scene_bytes(), save_immediately=True)
        self.g_summary.content = self._summary_text() + f"\n\ndownloaded {name}"

    def layout_moved(self) -> None:
        """A gizmo moved an antenna or a reference: if a forecast is shown (or running), the
        quick one follows at once (`_quick_loop`) and the Monte Carlo in the background."""
        with self.lock:
            if self.plan is None and not self.forecasting:
                return
            self.layout_version += 1
            if self.plan is not None:
                self._start_quick()
        self.forecast(alternatives=False, wait=False)

    def _start_quick(self) -> None:
        """Ask for a quick forecast of the layout as it is (under the lock)."""
        self._quick_pending = True
        if self._quick_thread is None or not self._quick_thread.is_alive():
            self._quick_thread = threading.Thread(target=self._quick_loop, daemon=True,
                                                  name="studio-quick")
            self._quick_thread.start()

    def quick_forecast(self) -> None:
        """The quick forecast of the open layout from the last Monte Carlo (`antspin.planner.quick`),
        drawn while the layout is still the one it forecasts and no Monte Carlo of it is drawn."""
        from antspin.planner import quick
        from antspin.sim import SimParams

        from ...plan import _cm as cm

        with self.lock:
            p, scene, generation, version = self.plan, self.scene, self.plan_generation, self.layout_version
            params = self.params if self.params is not None else SimParams()
        if p is None:
            return
        got = quick(p.current, scene, params, "moved", "the layout as moved")
        with self.lock:
            if generation != self.plan_generation or version != self.layout_version:
                return  # something newer was opened or moved: its own forecast follows
            if self._drawn_version == version and not self.quick_shown:
                return  # the Monte Carlo of this very layout is already drawn
            self.quick_plan, self.quick_shown, self._drawn_version = got, True, version
            self.draw_plan(got)
            self.g_plan_text.content = (
                f"**Quick forecast** {cm(got.mean_m)} cm mean, {cm(got.p90_m)} cm p90 (the last Monte Carlo: "
                f"{cm(p.current.mean_m)} cm): the layout model times that Monte Carlo's ratio to it. "
                f"Map: green 0 cm, red {map_top_cm(p):.0f} cm or more.\n\n*Monte Carlo of the moved layout "
                "running…*")

    def _quick_loop(self) -> None:
        while True:
            with self.lock:
                if not self._quick_pending:
                    self._quick_thread = None
                    return
                self._quick_pending = False
            try:
                self.quick_forecast()
            except Exception as e:  # noqa: BLE001 - shown to the user
                self.g_plan_text.content = f"⚠ **{type(e).__name__}**: {e}"
