"""The Data panel: what to open (the Open list and Path), and what Spin spins with (Seed,
Speed, Reader, Rotator, Record to)."""

from __future__ import annotations

from pathlib import Path

from antspin.estimate import Estimates

from ..folders import AccessError
from .texts import NONE, SIMULATED


class DataPanel:
    """Opening what the user named, and Spin ▶. Owns ``g_open_list``, ``g_path``, ``g_open``,
    ``g_seed``, ``g_speed``, ``g_reader``, ``g_rotator``, ``g_record``, ``g_spin``, ``g_stop``,
    ``g_progress``."""

    def _build_data_panel(self, gui) -> None:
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
        self.g_open.on_click(lambda e: self._safely(lambda: self.open(self.g_path.value)))
        self.g_open_list.on_update(lambda e: self._safely(lambda: self._open_chosen(e.client)))
        self.g_spin.on_click(lambda e: self._safely(self._spin_from_gui))
        self.g_stop.on_click(lambda e: self.stop_spin(wait=False))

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
