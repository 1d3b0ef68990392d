"""CORE_DOC"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import threading
from pathlib import Path

from antspin.capture import Capture, read_capture
from antspin.estimate import Estimates
from antspin.methods import DEFAULT_METHOD, get_method
from antspin.scene import Scene

from .. import model
from ..folders import DataFolders
from ..guard import Guard, guarding_viser
from .data_panel import DataPanel
from .edit_panel import EditPanel
from .export_panel import ExportPanel
from .layers_panel import LayersPanel
from .live_spins import LiveSpins
from .method_panel import MethodPanel
from .plan_panel import PlanPanel
from .scene_view import SceneView
from .tag_panel import TagPanel
from .texts import TAG_HINT


class Studio(DataPanel, MethodPanel, LayersPanel, EditPanel, PlanPanel, TagPanel, ExportPanel, LiveSpins,
             SceneView):
    """The studio's state and its Viser server; each panel's behaviour is in its own module."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, *, method: str = DEFAULT_METHOD,
                 data: list[Path] | None = None, work: Path | None = None, token: bool | str | None = None,
                 verbose: bool = False):
        import viser

        self.folders = DataFolders.default(data, work)
        self.guard = Guard.for_bind(host, token)
        # Viser prints its own banner with an address that lacks the token: `serve` prints ours.
        with guarding_viser(self.guard), contextlib.redirect_stdout(io.StringIO()):
            self.server = viser.ViserServer(host=host, port=port, label="ANTspin studio", verbose=verbose)
        self.host, self.port = host, self.server.get_port()
        self.guard.port = self.port
        self.lock = threading.RLock()
        self.method = method
        self.capture: Capture | None = None
        self.recorded: Capture | None = None  # a capture opened from disk, for Spin to replay
        self.scene: Scene | None = None
        self.params = None
        self.source: str | None = None  # "capture" | "scene"
        self.source_path: Path | None = None
        self.seed = 1
        self.estimates: Estimates | None = None
        self.selected: str | None = None
        self.layers = {"shelves": True, "truth": True, "rays": True, "beam": True, "errors": True,
                       "uncertainty": True, "labels": True}
        self.picks: dict[str, list[str]] = {}  # batched node name -> EPC per instance
        self.nodes: dict[str, object] = {}
        self.gizmos: dict[str, object] = {}
        self._spin_thread: threading.Thread | None = None
        self._spin_stop = threading.Event()
        self.spinning = False
        self.stopped = False  # the last live spin was stopped before its end
        self.progress = 0.0
        self._build_gui()
        self.server.scene.set_up_direction("+z")
        # A dimmer environment than Viser's default keeps the quality colours saturated.
        self.server.scene.configure_environment_map("warehouse", environment_intensity=0.45)
        self.server.scene.add_grid("/floor", width=10, height=10, cell_size=0.25, section_size=1.0,
                                   cell_color=(62, 66, 78), section_color=(92, 98, 112),
                                   # translucent: a tag located below the floor is seen through it
                                   plane_color=(30, 32, 40), plane_opacity=0.55, shadow_opacity=0.35)

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=True, show_logo=False, show_share_button=False,
                            brand_color=(40, 130, 230))
        gui.main_panel.dock_right()
        self.g_title = gui.add_markdown("**ANTspin studio** · one spinning antenna, every tag located")
        self.g_summary = gui.add_markdown("Open a capture or a scene.")
        # the panels, in the order they appear
        self._build_data_panel(gui)
        self._build_method_panel(gui)
        self._build_layers_panel(gui)
        self._build_edit_panel(gui)
        self._build_plan_panel(gui)
        self._build_tag_panel(gui)
        self._build_export_panel(gui)

    def _safely(self, fn) -> None:
        """Run a GUI action; show errors in the panel instead of losing them in a thread."""
        try:
            fn()
        except Exception as e:  # noqa: BLE001 - shown to the user
            self.g_summary.content = f"⚠ **{type(e).__name__}**: {e}"

    def load_capture(self, path: str | Path) -> Estimates:
        """Open a recorded (or simulated) capture folder and locate it."""
        cap = read_capture(path)
        self._reset()
        with self.lock:
            self.capture, self.recorded, self.scene, self.params = cap, cap, cap.scene, None
            self.source, self.source_path = "capture", Path(path).resolve()
            self.draw_scene()
            self._sync_open_list()
        return self.relocate()

    def load_scene(self, path: str | Path, seed: int = 1, locate: bool = True) -> Estimates | None:
        """Open a scene file (simulated); ``locate`` simulates the spin at once and locates it."""
        from antspin.sim import load_scene

        scene, params = load_scene(path)
        self._reset()
        with self.lock:
            self.scene, self.params, self.seed = scene, params, int(seed)
            self.source, self.source_path = "scene", Path(path).resolve()
            self.capture, self.recorded, self.estimates = None, None, None
            self.draw_scene()
            self.draw_estimates()
            self._summary()
            self._sync_open_list()
        if locate:
            return self.spin(live=False)
        return None

    def _reset(self) -> None:
        """Forget everything of what was loaded before: a running spin, the selection and its
        panel, the live overlays, the gizmos; `draw_scene` then reframes the camera."""
        if self.spinning:
            self.stop_spin(wait=True)
        with self.lock:
            self.selected, self.stopped, self.estimates = None, False, None
            self.plan, self.quick_plan, self.quick_shown = None, None, False  # forecasts of what was open
            self.plan_generation += 1  # and one still running for it is dropped
            self.g_plan_apply.disabled = True
            for prefix in ("/reads", "/selection", "/rays", "/errors", "/tags", "/plan"):
                self._remove(prefix)
            self.g_plot.visible = False
            self.g_tag.content = TAG_HINT
            if self.g_edit.value:
                self.g_edit.value = False

    def relocate(self) -> Estimates:
        """Run the chosen method on the current capture and redraw the estimates."""
        with self.lock:
            if self.capture is None:
                raise ValueError("nothing to locate: open a capture or spin a scene")
            self.estimates = get_method(self.method).locate(self.capture)
            self.g_method.value = self.method
            self.draw_estimates()
            self._summary()
            if self.selected:
                self.select(self.selected)
            return self.estimates

    def run_again(self) -> Estimates:
        """After editing: simulate the edited scene again (same seed), or locate the recorded
        capture again with the edited geometry."""
        with self.lock:
            if self.source == "scene":
                return self.spin(live=False)
            if self.capture is None:
                raise ValueError("nothing to re-run")
            self.capture = dataclasses.replace(self.capture, scene=self.scene)
            return self.relocate()

    def _summary_text(self, live: bool = False) -> str:
        name = self.source_path.name if self.source_path else "?"
        what = f"scene (simulated, seed {self.seed})" if self.source == "scene" else "capture"
        if self.estimates is None or self.capture is None:
            return f"**{name}** · {what}" + (" · press *Spin ▶*" if self.source == "scene" else "")
        head = f"**{name}** · {what} · method **{self.estimates.method}**"
        n_reads = len(self.capture.reads) if self.capture is not None else 0
        body = model.summary_line(self.estimates) if self.estimates.tags else "locating…"
        warn = "".join(f"\n\n⚠ {w}" for w in model.warning_lines(self.estimates))
        return f"{head}\n\n{'spinning… ' if live else ''}{n_reads:,} reads · {body}{warn}"

    def _summary(self, live: bool = False) -> None:
        self.g_summary.content = self._summary_text(live)

    def _say(self, message: str) -> None:
        self.g_summary.content = message

    def url(self) -> str:
        """The address to open, with the token when one is needed."""
        if self.host in ("127.0.0.1", "localhost", "0.0.0.0", "::"):
            name = "127.0.0.1"
        else:
            name = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{name}:{self.port}/{self.guard.url_query()}"

    def stop(self) -> None:
        self._spin_stop.set()
        if self._spin_thread is not None:
            self._spin_thread.join(timeout=10)
        self.server.stop()

    def __enter__(self) -> Studio:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
