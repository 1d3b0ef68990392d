"""Live spins in the studio: the simulator or a recorded capture paced in a thread, or a device
spin through `SpinSession`, drawn as the antenna turns."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np

from antspin.capture import Capture, read_capture
from antspin.estimate import Estimates, TagEstimate


class LiveSpins:
    """Owns ``spinning``, ``stopped``, ``progress`` and the spin threads."""

    FRAME_S = 0.05  # push the turning antenna and the read flashes at most 20 times a second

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

        from ...spin import _rotators
        from ..live import LiveSpin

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

    def stop_spin(self, wait: bool = True) -> None:
        """Stop a live spin (what *Stop* does); the estimates so far stay."""
        session = getattr(self, "_device_session", None)
        if session is not None:
            session.stop()
        self._spin_stop.set()
        if wait and self._spin_thread is not None:
            self._spin_thread.join(timeout=10)

    def _run_live(self, speed: float, live=None, label: str | None = None) -> None:
        """Run a live spin and draw it as it turns: the simulator at ``speed`` x real time,
        or ``live`` (a `LiveSpin` fed by a device session, ``label`` saying which)."""
        import time

        from ..live import LiveSpin, replay_batches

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
