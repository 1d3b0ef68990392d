"""ANTspin studio: an interactive web app (Viser) to set up a spin, run it and see why a tag
landed where it did.

    antspin studio [--port 8080] [--host 127.0.0.1]

The 3-D scene is the one the Rerun viewer draws (shelves, antennas on turntables with
their beam, reference tags, ground truth, located tags coloured by quality, error lines,
bearing rays). The control panel opens a capture (``captures/`` or a path) or a scene
(``assets/scenes/*.json``), spins it (simulated, live: the antenna turns and tags appear as
the beam passes them), picks the method, toggles layers, and exports the estimates. Click
a tag for its RSSI trace with the §5.2 fit and its numbers; tick *Move antennas &
references* to drag them with gizmos, then *Re-run* (a scene is simulated again with the
same seed; a recorded capture is located again with the edited geometry).

`Studio` is also an API (tests drive it without a browser): `load_capture`, `load_scene`,
`spin`, `relocate`, `select`, `move_antenna`, `move_reference`, `export`, `stop`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import threading
from pathlib import Path

import numpy as np

from antspin.capture import Capture, read_capture
from antspin.estimate import Estimates, TagEstimate
from antspin.methods import METHODS, get_method
from antspin.scene import Scene

from . import model
from .folders import AccessError, DataFolders, default_data
from .guard import Guard, guarding_viser, is_loopback
from .meshes import Mesh, icosphere, part, quat_xyzw, shelf_mesh, stand_mesh, tag_rotation, trs

NONE = "(none)"
SIMULATED = "simulated"  # the Reader box's default: the offline simulator, paced by Speed
TAG_HINT = ("Click a tag in the scene to see its RSSI trace, the §5.2 window, the denoised curve, "
            "the fitted parabola and its peak.")


def _wxyz_yaw(az: float) -> tuple[float, float, float, float]:
    return (math.cos(az / 2), 0.0, 0.0, math.sin(az / 2))


def _wxyz(rot: np.ndarray) -> tuple[float, float, float, float]:
    x, y, z, w = quat_xyzw(rot)
    return (float(w), float(x), float(y), float(z))


def _hex(rgb) -> str:
    r, g, b = (int(c) for c in rgb[:3])
    return f"#{r:02x}{g:02x}{b:02x}"


class Studio:
    """The studio's state and its Viser server."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, *, method: str = "paper",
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
                       "labels": True}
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

    # ------------------------------------------------------------------ GUI

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=True, show_logo=False, show_share_button=False,
                            brand_color=(40, 130, 230))
        gui.main_panel.dock_right()
        self.g_title = gui.add_markdown("**ANTspin studio** · one spinning antenna, every tag located")
        self.g_summary = gui.add_markdown("Open a capture or a scene.")
        with gui.add_folder("Data"):
            self.g_open_list = gui.add_dropdown("Open", self._open_choices(), initial_value=NONE)
            where = ", ".join(f.label for f in self.folders.folders)
            self.g_path = gui.add_text("Path", "", hint=f"a capture folder, its capture.json or a scene "
                                                         f".json, in {where}")
            self.g_open = gui.add_button("Open path")
            self.g_seed = gui.add_number("Seed", 1, min=0, step=1)
            self.g_speed = gui.add_slider("Speed (x real time)", min=1, max=60, step=1, initial_value=12)
            self.g_reader = gui.add_text("Reader", SIMULATED,
                                         hint="simulated (offline, at Speed), or a device: sim, "
                                              "llrp://HOST, iot://HOST, m100:/dev/ttyUSB0")
            self.g_rotator = gui.add_text("Rotator", "timed:3",
                                          hint="timed:DEG_PER_S[?relay=/dev/ttyUSB2], grbl:/dev/ttyACM0, "
                                               "pelco:/dev/ttyUSB1")
            self.g_record = gui.add_text("Record to", f"{self.folders.work.label}/live-capture",
                                         hint="the capture folder a device spin writes (in a data folder)")
            self.g_spin = gui.add_button("Spin ▶", color="green")
            self.g_stop = gui.add_button("Stop ■", color="red", visible=False)
            self.g_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        with gui.add_folder("Method"):
            self.g_method = gui.add_dropdown("Method", list(METHODS), initial_value=self.method)
            self.g_relocate = gui.add_button("Locate again")
        with gui.add_folder("Layers", expand_by_default=False):
            self.g_layers = {k: gui.add_checkbox(k.capitalize(), v) for k, v in self.layers.items()}
        with gui.add_folder("Edit", expand_by_default=False):
            self.g_edit = gui.add_checkbox("Move antennas & references", False)
            self.g_rerun = gui.add_button("Re-run on the edited scene")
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
        with gui.add_folder("Export", expand_by_default=False):
            self.g_export_path = gui.add_text("Save to", f"{self.folders.work.label}/estimates.json",
                                              hint="a file in a data folder; .csv for Save CSV")
            self.g_save_json = gui.add_button("Save JSON")
            self.g_save_csv = gui.add_button("Save CSV")
            self.g_dl_json = gui.add_button("Download JSON")
            self.g_dl_csv = gui.add_button("Download CSV")

        self.g_open.on_click(lambda e: self._guard(lambda: self.open(self.g_path.value)))
        self.g_open_list.on_update(lambda e: self._guard(lambda: self._open_chosen(e.client)))
        self.g_spin.on_click(lambda e: self._guard(self._spin_from_gui))
        self.g_stop.on_click(lambda e: self.stop_spin(wait=False))
        self.g_method.on_update(lambda e: self._guard(lambda: self._method_chosen(e.client)))
        self.g_relocate.on_click(lambda e: self._guard(self.relocate))
        for key, box in self.g_layers.items():
            box.on_update(lambda e, k=key: self.set_layer(k, e.target.value))
        self.g_edit.on_update(lambda e: self._guard(lambda: self.show_gizmos(e.target.value)))
        self.g_rerun.on_click(lambda e: self._guard(self.rerun))
        self.g_save_json.on_click(lambda e: self._guard(lambda: self._save_from_gui(e.client, "json")))
        self.g_save_csv.on_click(lambda e: self._guard(lambda: self._save_from_gui(e.client, "csv")))
        self.g_dl_json.on_click(lambda e: self._guard(lambda: self._download(e.client, "json")))
        self.g_dl_csv.on_click(lambda e: self._guard(lambda: self._download(e.client, "csv")))

    def _guard(self, fn) -> None:
        """Run a GUI action; show errors in the panel instead of losing them in a thread."""
        try:
            fn()
        except Exception as e:  # noqa: BLE001 - shown to the user
            self.g_summary.content = f"⚠ **{type(e).__name__}**: {e}"

    def _open_choices(self) -> list[str]:
        return [NONE, *(self.folders.shown(p) for p in self.folders.captures()),
                *(self.folders.shown(p) for p in self.folders.scenes())]

    def _sync_open_list(self) -> None:
        """The Open list names what is loaded (and knows of captures recorded since)."""
        choices = self._open_choices()
        shown = self.folders.shown(self.source_path) if self.source_path is not None else NONE
        self.g_open_list.options = choices if shown in choices else [*choices, shown]
        self.g_open_list.value = shown
        self.g_path.value = "" if shown == NONE else shown

    def _open_chosen(self, client) -> None:
        if client is None or self.g_open_list.value == NONE:
            return  # set by the studio itself, not a choice of the user's
        self.open(self.g_open_list.value)

    def open(self, text: str | Path) -> Estimates | None:
        """Open what the user named: a capture folder or its capture.json (the recorded reads,
        located), or a scene file (simulated with the Seed box's seed)."""
        text = str(text).strip()
        if not text:
            raise AccessError("nothing to open: pick a capture or a scene in Open, or type one in Path")
        path = self.folders.find(text)
        if path.is_dir() and (path / "capture.json").exists():
            return self.load_capture(path)
        if path.name == "capture.json":
            return self.load_capture(path.parent)
        if path.is_file() and path.suffix == ".json":
            return self.load_scene(path, seed=int(self.g_seed.value))
        raise AccessError(f"{text!r} is neither a capture folder (capture.json + reads.csv) nor a scene "
                          f".json: pick one in Open")

    def _spin_from_gui(self) -> None:
        if self.scene is None:
            raise ValueError("open a scene (or a capture to replay) first, then press Spin ▶")
        self.seed = int(self.g_seed.value)
        reader = self.g_reader.value.strip() or SIMULATED
        if reader == SIMULATED:
            self.spin(live=True, speed=float(self.g_speed.value))
        else:
            out = self.folders.target(self.g_record.value, "record to")
            self.spin_devices(reader, self.g_rotator.value.strip(), out)

    def _save_from_gui(self, client, fmt: str) -> None:
        """Save to the Save-to file; an existing file is overwritten only once the user says so."""
        path = self.folders.target(self.g_export_path.value)
        path = path.with_suffix("." + fmt)
        if not path.exists():
            self.export(path, fmt)
            return
        shown = self.folders.shown(path)
        if client is None:
            raise FileExistsError(f"{shown} exists: choose another name")
        with client.gui.add_modal(f"Overwrite {path.name}?") as modal:
            client.gui.add_markdown(f"`{shown}` already exists. Replace it with these estimates?")
            yes = client.gui.add_button("Overwrite", color="red")
            no = client.gui.add_button("Cancel")

        def overwrite(_e) -> None:
            modal.close()
            self._guard(lambda: self.export(path, fmt, overwrite=True))

        def cancel(_e) -> None:
            modal.close()
            self.g_summary.content = self._summary_text() + f"\n\nnot saved: {shown} kept as it was"

        yes.on_click(overwrite)
        no.on_click(cancel)

    def _method_chosen(self, client) -> None:
        if client is None:
            return  # the studio showing its method, not a choice of the user's
        self.method = self.g_method.value
        if self.capture is not None and not self.spinning:
            self.relocate()

    def _download(self, client, fmt: str) -> None:
        """Hand the estimates to the browser as a file (nothing is written on this machine)."""
        if self.estimates is None:
            raise ValueError("nothing located yet: open a capture or spin a scene first")
        name = f"{self._stem()}-{self.estimates.method}.{fmt}"
        client.send_file_download(name, self.estimates_bytes(fmt), save_immediately=True)
        self.g_summary.content = self._summary_text() + f"\n\ndownloaded {name}"

    def _stem(self) -> str:
        p = self.source_path
        return "estimates" if p is None else (p.stem if p.suffix == ".json" else p.name)

    def estimates_bytes(self, fmt: str) -> bytes:
        """The estimates as the file `export` writes, in memory."""
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"estimates.{fmt}"
            self._write(path, fmt)
            return path.read_bytes()

    # ------------------------------------------------------------------ data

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
            for prefix in ("/reads", "/selection", "/rays", "/errors", "/tags"):
                self._remove(prefix)
            self.g_plot.visible = False
            self.g_tag.content = TAG_HINT
            if self.g_edit.value:
                self.g_edit.value = False

    def spin(self, live: bool = True, speed: float = 12.0, wait: bool = False) -> Estimates | None:
        """Simulate the scene's spins (a recorded capture: replay its reads). ``live``: in a
        thread, the antenna turning and tags appearing as the beam passes them (``wait``
        blocks until done); else at once."""
        from antspin.sim import simulate

        if self.scene is None:
            raise ValueError("open a scene first")
        if not live and self.recorded is not None:
            with self.lock:
                self.capture = dataclasses.replace(self.recorded, scene=self.scene)
            return self.relocate()
        if not live:
            cap = simulate(self.scene, self.params, seed=self.seed)
            with self.lock:
                self.capture = Capture(cap.scene, cap.reads, cap.motion)
            return self.relocate()
        if self.spinning:
            raise RuntimeError("a spin is already running")
        self._spin_stop.clear()
        self.stopped = False
        self.spinning = True
        self._spin_thread = threading.Thread(target=self._run_live, args=(speed,), daemon=True,
                                             name="antspin-studio-spin")
        self._spin_thread.start()
        if wait:
            self._spin_thread.join()
            return self.estimates
        return None

    def spin_devices(self, reader: str, rotator: str, out: Path, wait: bool = False) -> Estimates | None:
        """A live spin on devices (or ``sim``, the simulator in real time), recorded to ``out``:
        the same `SpinSession` as ``antspin spin``, shown as it turns."""
        import queue

        from antspin.devices import open_reader
        from antspin.devices.session import SpinSession, port_of

        from ..spin import _rotators
        from .live import LiveSpin

        if self.scene is None:
            raise ValueError("open a scene first")
        if self.spinning:
            raise RuntimeError("a spin is already running")
        scene = self.scene
        world = None
        if reader == "sim":
            from antspin.emulators.world import EmulatedWorld

            world = EmulatedWorld(scene, self.params, seed=self.seed)
        used = {s.antenna for s in scene.spins}
        ports = tuple(sorted(port_of(scene, a) for a in scene.antennas if a.id in used))
        session = SpinSession(open_reader(reader, ports, world=world),
                              _rotators([rotator], scene, world, self._say), scene, out)
        q: queue.Queue = queue.Queue()

        def record() -> None:
            try:
                result = session.run(on_batch=q.put, on_timeline=lambda tl: q.put(("timeline", tl)),
                                     on_message=self._say)
                self.device_result = result
                q.put(("done", result))
            except Exception as e:  # noqa: BLE001 - shown to the user
                q.put(("failed", e))

        def batches():
            while True:
                item = q.get()
                if isinstance(item, tuple):
                    if item[0] == "failed":
                        raise item[1]
                    return
                yield item

        def run() -> None:
            item = q.get()
            if isinstance(item, tuple) and item[0] == "timeline":
                live = LiveSpin(item[1], None, method=self.method, speed=float("inf"), stop=self._spin_stop,
                                source=batches())
                self._run_live(0.0, live=live, label=f"live spin ({reader}, {rotator}) → {out}")
                recorder.join(timeout=10)
                self._recorded_to(out)
                ended = (self.device_result.ended if self.device_result else {}) or {}
                if ended.get("how", "completed") != "completed":
                    self.g_summary.content = (f"⚠ the spin {ended['how']}: {ended.get('message', '')}\n\n"
                                              f"{out} holds everything read until then")
            else:
                self.spinning = False
                self._device_session = None
                self.g_summary.content = f"⚠ spin failed: {item[1]}"

        self.device_result = None
        self.g_reader.value, self.g_rotator.value, self.g_record.value = reader, rotator, str(out)
        self._spin_stop.clear()
        self._device_session = session
        self.stopped, self.spinning = False, True
        recorder = threading.Thread(target=record, daemon=True, name="antspin-studio-record")
        recorder.start()
        self._spin_thread = threading.Thread(target=run, daemon=True, name="antspin-studio-spin")
        self._spin_thread.start()
        if wait:
            self._spin_thread.join()
            return self.estimates
        return None

    def _recorded_to(self, out: Path) -> None:
        """After a device spin: what is loaded is the capture it wrote."""
        try:
            cap = read_capture(out)
        except Exception:  # noqa: BLE001 - the spin's own message says what went wrong
            return
        with self.lock:
            self.recorded, self.source, self.source_path = cap, "capture", Path(out).resolve()
            self._sync_open_list()

    def _say(self, message: str) -> None:
        self.g_summary.content = message

    def stop_spin(self, wait: bool = True) -> None:
        """Stop a live spin (what *Stop* does); the estimates so far stay."""
        session = getattr(self, "_device_session", None)
        if session is not None:
            session.stop()
        self._spin_stop.set()
        if wait and self._spin_thread is not None:
            self._spin_thread.join(timeout=10)

    FRAME_S = 0.05  # push the turning antenna and the read flashes at most 20 times a second

    def _run_live(self, speed: float, live=None, label: str | None = None) -> None:
        """Run a live spin and draw it as it turns: the simulator at ``speed`` x real time,
        or ``live`` (a `LiveSpin` fed by a device session, ``label`` saying which)."""
        import time

        from .live import LiveSpin, replay_batches

        scene = live.scene if live is not None else self.scene
        label = label or f"live spin (simulated, seed {self.seed})"
        try:
            self.g_spin.visible, self.g_stop.visible, self.g_progress.visible = False, True, True
            with self.lock:
                self.capture = None
                self.estimates = Estimates(self.method, [])
                self.draw_estimates()
            if live is None and self.recorded is not None:
                live = LiveSpin(scene, None, method=self.method, speed=speed, stop=self._spin_stop,
                                source=replay_batches(self.recorded), motion=self.recorded.motion)
                label = f"replaying the recorded reads at {speed:g}x"
            elif live is None:
                live = LiveSpin(scene, self.params, seed=self.seed, method=self.method, speed=speed,
                                stop=self._spin_stop)
            t0 = min(s.t_start_s for s in scene.spins)
            t1 = max(s.t_end_s for s in scene.spins)
            located: dict[str, TagEstimate] = {}
            n_reads, read_since, last_frame = 0, {}, 0.0
            for step in live:
                b = step.batch
                n_reads += len(b)
                for k in np.unique(b.epc):
                    best = float(b.rssi_dbm[b.epc == k].max())
                    read_since[b.epcs[k]] = max(best, read_since.get(b.epcs[k], -np.inf))
                self.progress = (step.now_s - t0) / max(t1 - t0, 1e-9)
                if step.located:
                    for t in step.located:
                        located[t.epc] = t
                    with self.lock:
                        self.capture = Capture(scene, live.locator.reads())
                        self.estimates = Estimates(self.method, [located[t.epc] for t in scene.targets
                                                                 if t.epc in located])
                        self.draw_estimates()
                now = time.perf_counter()
                if now - last_frame < self.FRAME_S and not step.located:
                    continue
                last_frame = now
                with self.server.atomic():
                    for spin in scene.spins:
                        if spin.t_start_s <= step.now_s <= spin.t_end_s + 0.5:
                            az = spin.start_azimuth_rad + spin.direction * spin.rate_rad_s * (
                                min(step.now_s, spin.t_end_s) - spin.t_start_s)
                            self.set_azimuth(spin.antenna, az)
                    self._flash_reads(read_since)
                    self.g_progress.value = 100.0 * self.progress
                    self.g_summary.content = (
                        f"**{self.source_path.name}** · {label} · method "
                        f"**{self.method}**\n\nspinning… t = {step.now_s:.1f} s · {n_reads:,} reads · "
                        f"{len(located)} tags located so far")
                read_since = {}
            with self.lock:
                self.capture = Capture(scene, live.locator.reads())
                self.estimates = live.final
                self.stopped = live.stopped_early
                self.draw_estimates()
                self._summary()
                if live.stopped_early:
                    self.g_summary.content = (
                        f"**{self.source_path.name}** · live spin stopped at t = {live.locator.now_s:.1f} s"
                        f"\n\n{n_reads:,} reads · {len(self.estimates.tags)} of {len(scene.targets)} tags "
                        f"located so far · press *Spin ▶* to start again")
                if self.selected:
                    self.select(self.selected)
        except Exception as e:  # noqa: BLE001 - shown to the user
            self.g_summary.content = f"⚠ spin failed: {type(e).__name__}: {e}"
        finally:
            self.spinning = False
            self._device_session = None
            self.g_spin.visible, self.g_stop.visible, self.g_progress.visible = True, False, False
            self._remove("/reads")  # stopped or finished, no tag is being read any more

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

    def rerun(self) -> Estimates:
        """After editing: simulate the edited scene again (same seed), or locate the recorded
        capture again with the edited geometry."""
        with self.lock:
            if self.source == "scene":
                return self.spin(live=False)
            if self.capture is None:
                raise ValueError("nothing to re-run")
            self.capture = dataclasses.replace(self.capture, scene=self.scene)
            return self.relocate()

    def export(self, path: str | Path, fmt: str | None = None, overwrite: bool = False) -> Path:
        """Write the estimates as JSON (`Estimates.write_json`) or CSV (`write_csv`) to a file
        in a data folder; an existing file only with ``overwrite``."""
        if self.estimates is None:
            raise ValueError("nothing located yet: open a capture or spin a scene first")
        path = self.folders.target(path)
        if path.is_dir():
            raise AccessError(f"{self.folders.shown(path)} is a folder: add a file name to Save to")
        fmt = fmt or path.suffix.lstrip(".") or "json"
        if path.exists() and not overwrite:
            raise FileExistsError(f"{self.folders.shown(path)} exists: choose another name, or confirm "
                                  "the overwrite")
        self._write(path, fmt)
        self.g_summary.content = self._summary_text() + f"\n\nsaved {self.folders.shown(path)}"
        return path

    def _write(self, path: Path, fmt: str) -> None:
        if fmt == "csv":
            self.estimates.write_csv(path)
        elif fmt == "json":
            self.estimates.write_json(path)
        else:
            raise ValueError(f"export format must be json or csv, not {fmt!r}")

    def _summary_text(self, live: bool = False) -> str:
        name = self.source_path.name if self.source_path else "?"
        what = f"scene (simulated, seed {self.seed})" if self.source == "scene" else "capture"
        if self.estimates is None or self.capture is None:
            return f"**{name}** · {what}" + (" · press *Spin ▶*" if self.source == "scene" else "")
        head = f"**{name}** · {what} · method **{self.estimates.method}**"
        n_reads = len(self.capture.reads) if self.capture is not None else 0
        body = model.summary_line(self.estimates) if self.estimates.tags else "locating…"
        return f"{head}\n\n{'spinning… ' if live else ''}{n_reads:,} reads · {body}"

    def _summary(self, live: bool = False) -> None:
        self.g_summary.content = self._summary_text(live)

    # ------------------------------------------------------------------ drawing

    def _add_mesh(self, name: str, mesh: Mesh, **kw) -> list:
        """A multi-coloured `Mesh` as one Viser mesh per colour, under ``name``."""
        handles = []
        colours = np.unique(mesh.colors, axis=0)
        for k, c in enumerate(colours):
            sel = np.all(mesh.colors[mesh.faces[:, 0]] == c, axis=1)
            faces = mesh.faces[sel]
            used, inverse = np.unique(faces, return_inverse=True)
            handles.append(self.server.scene.add_mesh_simple(
                f"{name}/c{k}", mesh.vertices[used], inverse.reshape(-1, 3).astype(np.uint32),
                color=tuple(int(v) for v in c), flat_shading=False, **kw))
        return handles

    def _remove(self, prefix: str) -> None:
        """Remove the nodes under ``prefix`` (Viser removes a node's children with it)."""
        names = sorted(n for n in self.nodes if n == prefix or n.startswith(prefix + "/"))
        removed: list[str] = []
        for name in names:
            node = self.nodes.pop(name)
            if not any(name.startswith(r + "/") for r in removed):
                node.remove()
                removed.append(name)
        for name in [n for n in self.picks if n == prefix or n.startswith(prefix + "/")]:
            self.picks.pop(name)

    def draw_scene(self) -> None:
        """Shelves, antennas (stand, turntable, rotor with panel and beam), references, truth."""
        scene, s = self.scene, self.server.scene
        for prefix in ("/shelves", "/antennas", "/tags", "/labels", "/selection", "/rays", "/errors"):
            self._remove(prefix)
        self.show_gizmos(False)
        for shelf in scene.shelves:
            name = f"/shelves/{shelf.id}"
            self.nodes[name] = s.add_frame(name, show_axes=False, visible=self.layers["shelves"])
            self._add_mesh(name, shelf_mesh(shelf))
        lobe_len = model.lobe_length_m(scene)
        for ant in scene.antennas:
            base = f"/antennas/{ant.id}"
            self.nodes[base] = s.add_frame(base, show_axes=False, position=tuple(ant.position_m))
            self._add_mesh(f"{base}/stand", stand_mesh(float(ant.position_m[2])))
            self._add_mesh(f"{base}/turntable", part("turntable"))
            spin = next((sp for sp in scene.spins if sp.antenna == ant.id), None)
            az0 = spin.start_azimuth_rad if spin else 0.0
            self.nodes[f"{base}/rotor"] = s.add_frame(f"{base}/rotor", show_axes=False, wxyz=_wxyz_yaw(az0))
            self._add_mesh(f"{base}/rotor/platter", part("rotor"))
            pose = trs((ant.arm_m, 0, 0), pitch_rad=-ant.tilt_rad)
            s.add_frame(f"{base}/rotor/panel", show_axes=False, position=tuple(pose[:3, 3]),
                        wxyz=_wxyz(pose[:3, :3]))
            self._add_mesh(f"{base}/rotor/panel/body", part("antenna"))
            v, f = model.beam_lobe(model.beamwidth_rad(ant), lobe_len)
            self.nodes[f"{base}/rotor/panel/beam"] = s.add_mesh_simple(
                f"{base}/rotor/panel/beam", v, f, color=model.BEAM, opacity=0.28, side="double",
                cast_shadow=False, receive_shadow=False, visible=self.layers["beam"])
            self.nodes[f"/labels/antenna/{ant.id}"] = s.add_label(
                f"/labels/antenna/{ant.id}", f"antenna {ant.id}",
                position=tuple(ant.position_m + [0, 0, 0.22]), visible=self.layers["labels"],
                anchor="bottom-center")
        refs = [t for t in scene.references if t.position_m is not None]
        names = model.tag_names(scene)
        if refs:
            pos = np.array([t.position_m for t in refs])
            self._batched("/tags/references", icosphere(0.028), pos, [t.epc for t in refs],
                          np.tile(model.REFERENCE, (len(refs), 1)))
            for t in refs:
                self.nodes[f"/labels/ref/{t.epc}"] = s.add_label(
                    f"/labels/ref/{t.epc}", f"ref {names[t.epc]}",
                    position=tuple(t.position_m + [0, 0, 0.05]), visible=self.layers["labels"],
                    anchor="bottom-center")
        targets = [t for t in scene.targets if t.position_m is not None]
        if targets:
            pos = np.array([t.position_m for t in targets])
            normals = np.array([model.tag_normal(scene, t.epc, p) for t, p in zip(targets, pos, strict=True)])
            wxyz = np.array([_wxyz(tag_rotation(n)) for n in normals])
            tag = part("tag")
            self._batched("/tags/truth", Mesh(tag.vertices, tag.faces, tag.normals, tag.colors),
                          pos + 0.005 * normals, [t.epc for t in targets],
                          np.tile(model.TRUTH, (len(targets), 1)), wxyz=wxyz, visible=self.layers["truth"])
        eye, target = model.camera_pose(scene, zoom=1.15)
        self.server.initial_camera.position = tuple(float(v) for v in eye)
        self.server.initial_camera.look_at = tuple(float(v) for v in target)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        for client in self.server.get_clients().values():
            client.camera.position, client.camera.look_at = tuple(eye), tuple(target)
        if self.g_edit.value:
            self.show_gizmos(True)

    def _batched(self, name: str, mesh: Mesh, positions: np.ndarray, epcs: list[str], colors: np.ndarray,
                 wxyz: np.ndarray | None = None, visible: bool = True, material: str = "standard"):
        n = len(epcs)
        handle = self.server.scene.add_batched_meshes_simple(
            name, mesh.vertices, mesh.faces,
            batched_wxyzs=wxyz if wxyz is not None else np.tile([1.0, 0, 0, 0], (n, 1)),
            batched_positions=np.asarray(positions, dtype=np.float32),
            batched_colors=np.asarray(colors, dtype=np.uint8), visible=visible, material=material)
        self.nodes[name] = handle
        self.picks[name] = list(epcs)

        @handle.on_click
        def _(event, name=name) -> None:
            self.on_pick(name, event.instance_index)

        return handle

    def on_pick(self, node: str, instance: int | None) -> None:
        """A click on a batched tag node (located, truth or reference)."""
        epcs = self.picks.get(node, [])
        if instance is None or not 0 <= instance < len(epcs):
            return
        self._guard(lambda: self.select(epcs[instance]))

    def draw_estimates(self) -> None:
        """Located tags (clickable, coloured by quality), failed tags, error lines, bearing rays."""
        for prefix in ("/tags/located", "/tags/failed", "/tags/implausible", "/labels/implausible", "/errors",
                       "/rays"):
            self._remove(prefix)
        est, s = self.estimates, self.server.scene
        if est is None or self.capture is None:
            return
        located = [t for t in est.tags if t.located]
        if located:
            self._batched("/tags/located", icosphere(0.038), np.array([t.position_m for t in located]),
                          [t.epc for t in located], np.array([model.quality_color(t) for t in located]))
        failed = [t for t in est.tags if not t.located and t.truth_m is not None]
        if failed:
            self._batched("/tags/failed", icosphere(0.02), np.array([t.truth_m for t in failed]),
                          [t.epc for t in failed], np.tile(model.QUALITY["failed"][0], (len(failed), 1)))
        err = [t for t in located if t.truth_m is not None]
        if err:
            pts = np.array([[t.truth_m, t.position_m] for t in err], dtype=np.float32)
            self.nodes["/errors"] = s.add_line_segments(
                "/errors", pts, np.tile(np.array(model.ERROR_LINE, np.uint8), (len(err), 2, 1)),
                thickness=2.5, thickness_units="screen", visible=self.layers["errors"])
        self._draw_implausible([t for t in located if t.implausible])
        rays = model.bearing_rays(self.capture, est, include_references=False)
        if rays.strips:
            pts = np.array(rays.strips, dtype=np.float32)
            self.nodes["/rays"] = s.add_line_segments(
                "/rays", pts, np.tile(np.array(model.RAY, np.uint8), (len(pts), 2, 1)),
                thickness=1.5, thickness_units="screen", visible=self.layers["rays"])

    def _draw_implausible(self, tags: list[TagEstimate]) -> None:
        """A located tag where no tag can be stays where it was estimated, boxed in
        `model.IMPLAUSIBLE` and labelled with what is wrong; one below the floor also gets a
        line up to the floor (the floor is translucent, so it is seen through it)."""
        if not tags:
            return
        s, h = self.server.scene, model.IMPLAUSIBLE_HALF_M
        corners = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        segs = [[t.position_m + corners[a], t.position_m + corners[b]] for t in tags for a, b in edges]
        segs += [[t.position_m, [t.position_m[0], t.position_m[1], 0.0]] for t in tags
                 if "below_floor" in t.flags]
        pts = np.array(segs, dtype=np.float32)
        self.nodes["/tags/implausible"] = s.add_frame("/tags/implausible", show_axes=False)
        s.add_line_segments("/tags/implausible/outline", pts,
                            np.tile(np.array(model.IMPLAUSIBLE, np.uint8), (len(pts), 2, 1)),
                            thickness=2.5, thickness_units="screen")
        names = model.tag_names(self.capture.scene)
        for t in tags:
            name = f"/labels/implausible/{t.epc}"
            self.nodes[name] = s.add_label(name, f"{names.get(t.epc, t.epc)}: {model.implausible_label(t)}",
                                           position=tuple(t.position_m + [0, 0, h + 0.02]),
                                           anchor="bottom-center", visible=self.layers["labels"])

    def _flash_reads(self, rssi_by_epc: dict[str, float]) -> None:
        """Light up the tags read since the last frame, where they are, by their RSSI (a tag
        read faintly, off the beam, barely glows)."""
        from .rerun_view import rssi_colors

        pos = {t.epc: t.position_m for t in self.scene.tags if t.position_m is not None}
        strongest = max(rssi_by_epc.values(), default=-np.inf)
        # Within 12 dB of the strongest read of the frame: the beam's footprint, not the
        # faint reads the back lobe and reflections give from everywhere.
        epcs = sorted(e for e in set(rssi_by_epc) & set(pos) if rssi_by_epc[e] >= strongest - 12.0)
        if not epcs:
            return
        pts = np.array([pos[e] for e in epcs], dtype=np.float32)
        cols = rssi_colors(np.array([rssi_by_epc[e] for e in epcs]), -70.0, -38.0)
        node = self.nodes.get("/reads")
        if node is None:
            self.nodes["/reads"] = self.server.scene.add_point_cloud(
                "/reads", pts, colors=cols, point_size=0.05, point_shape="circle")
        else:
            node.points, node.colors = pts, cols

    def set_azimuth(self, antenna_id: str, az_rad: float) -> None:
        node = self.nodes.get(f"/antennas/{antenna_id}/rotor")
        if node is not None:
            node.wxyz = _wxyz_yaw(az_rad)

    def set_layer(self, layer: str, on: bool) -> None:
        self.layers[layer] = bool(on)
        prefixes = {"shelves": ["/shelves/"], "truth": ["/tags/truth"], "rays": ["/rays"],
                    "beam": ["/beam"], "errors": ["/errors"], "labels": ["/labels/"]}[layer]
        for name, node in self.nodes.items():
            if any(name.startswith(p) or name.endswith(p) for p in prefixes):
                node.visible = bool(on)

    # ------------------------------------------------------------------ selection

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
            ("parabola", tr.fit_t_s, tr.fit_dbm, c["fit"], "line", 3),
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

    # ------------------------------------------------------------------ editing

    def show_gizmos(self, on: bool) -> None:
        self.gizmos.clear()
        self._remove("/gizmos")
        if not on or self.scene is None:
            return
        s = self.server.scene
        self.nodes["/gizmos"] = s.add_frame("/gizmos", show_axes=False)
        for ant in self.scene.antennas:
            gz = s.add_transform_controls(f"/gizmos/antenna/{ant.id}", scale=0.35, disable_rotations=True,
                                          position=tuple(ant.position_m), depth_test=False)
            gz.on_update(lambda e, a=ant.id: self._guard(lambda: self.move_antenna(a, e.target.position)))
            self.gizmos[f"antenna/{ant.id}"] = gz
        for ref in self.scene.references:
            if ref.position_m is None:
                continue
            gz = s.add_transform_controls(f"/gizmos/ref/{ref.epc}", scale=0.18, disable_rotations=True,
                                          position=tuple(ref.position_m), depth_test=False)
            gz.on_update(lambda e, r=ref.epc: self._guard(lambda: self.move_reference(r, e.target.position)))
            self.gizmos[f"ref/{ref.epc}"] = gz

    def move_antenna(self, antenna_id: str, position) -> None:
        """Put an antenna (its spin axis) elsewhere; `rerun` then simulates/locates again."""
        with self.lock:
            p = np.asarray(position, dtype=float)
            ants = [dataclasses.replace(a, position_m=p) if a.id == antenna_id else a
                    for a in self.scene.antennas]
            self.scene = dataclasses.replace(self.scene, antennas=ants)
            node = self.nodes.get(f"/antennas/{antenna_id}")
            if node is not None:
                node.position = tuple(p)
            self.g_summary.content = self._summary_text() + f"\n\nantenna {antenna_id} moved: press *Re-run*"

    def move_reference(self, epc: str, position) -> None:
        """Put a reference tag elsewhere (for a scene: physically; for a capture: its declared position)."""
        with self.lock:
            p = np.asarray(position, dtype=float)
            tags = [dataclasses.replace(t, position_m=p) if t.epc == epc else t for t in self.scene.tags]
            self.scene = dataclasses.replace(self.scene, tags=tags)
            refs = [t for t in self.scene.references if t.position_m is not None]
            node = self.nodes.get("/tags/references")
            if node is not None:
                node.batched_positions = np.array([t.position_m for t in refs], dtype=np.float32)
            lab = self.nodes.get(f"/labels/ref/{epc}")
            if lab is not None:
                lab.position = tuple(p + [0, 0, 0.05])
            self.g_summary.content = self._summary_text() + f"\n\nreference {epc[-4:]} moved: press *Re-run*"

    # ------------------------------------------------------------------ lifecycle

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


def serve(host: str = "127.0.0.1", port: int = 8080, capture: str | None = None, scene: str | None = None,
          method: str = "paper", data: list[Path] | None = None, work: Path | None = None,
          token: bool | str | None = None) -> int:
    """Run the studio until Ctrl-C (or SIGTERM, handled alike). A capture or scene named on the
    command line adds its folder to the data folders (the user chose it)."""
    import time

    from .sinks import interrupt_on_sigterm

    restore_signals = interrupt_on_sigterm()  # SIGTERM: KeyboardInterrupt, so studio.stop() runs

    data = list(data or default_data())
    data += [Path(given).resolve().parent for given in (capture, scene) if given]
    studio = None
    try:
        studio = Studio(host, port, method=method, data=data, work=work, token=token)
        print(f"ANTspin studio: {studio.url()}  (Ctrl-C to stop)", flush=True)
        print(f"  opens and saves only in: {studio.folders.describe()}", flush=True)
        if not is_loopback(host):
            print(f"  listening on {host}: reachable from other machines; requests need the token above",
                  flush=True)
        if capture:
            studio.load_capture(capture)
        else:
            default = Path(scene) if scene else next(
                (p for p in studio.folders.scenes() if p.stem == "paper-2d"), None)
            if default:
                studio.load_scene(default)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        if studio is not None:
            studio.stop()
        restore_signals()
    return 0
