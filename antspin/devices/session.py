"""A live spin on devices: connect, check the references, rotate, inventory, record, stop.

`SpinSession.run` drives one reader and a rotator per antenna through the scene's spins,
in order, and writes the capture as it goes (`antspin.capture.CaptureWriter`): each spin
enters ``capture.json`` the moment it is commanded (its t_start is the command's time on
the capture clock, its t_end the sweep at the commanded speed), every batch of reads
inside it is appended and flushed (every ``poll_s``, at least once a second), and encoder
angles go to ``motion.csv``. So a process killed at any moment leaves a capture that
loads, missing at most the reads of the last batch.

A spin ends ``completed`` (its sweep's time has passed and the rotator is idle),
``stopped`` (`SpinSession.stop`), ``interrupted`` (Ctrl-C) or on a ``fault`` (a
`DeviceError` from the reader or a rotator, or a table that stopped turning): the devices
are stopped, the spin's t_end and sweep are cut to what was turned, and ``end`` in the
spin's entry of ``capture.json`` says how, when and why. The rest of the spins are not run.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from .. import __version__
from ..capture import CaptureWriter
from ..reads import Reads
from ..scene import Antenna, Scene, Spin
from .base import DeviceError, DeviceRead, Reader, Rotator, now_s


@dataclass
class SpinProgress:
    """Where a live spin is, for a progress bar."""

    spin: str
    t_s: float  # capture clock
    fraction: float  # of the sweep's time
    angle_deg: float  # encoder angle where there is one, else nominal
    reads: int
    reads_per_s: float
    tags_seen: int


@dataclass
class SessionResult:
    folder: Path
    scene: Scene
    ended: dict  # how, at_s, message (of the last spin that ran)
    reads: int
    unchecked_references: list[str] = field(default_factory=list)


def port_of(scene: Scene, antenna: Antenna) -> int:
    """The reader port of a scene antenna: its ``port``, else its 1-based position."""
    return antenna.port if antenna.port is not None else scene.antennas.index(antenna) + 1


def facing(antenna: Antenna, azimuth_rad: float, position_m: np.ndarray) -> bool:
    """Whether ``position_m`` is in front of a boresight at ``azimuth_rad`` (within 90 deg)."""
    d = position_m - antenna.position_m
    return math.cos(math.atan2(d[1], d[0]) - azimuth_rad) > 0


class SpinSession:
    """``rotators``: scene antenna id -> the rotator under it. ``speed_deg_s`` overrides
    the scene's spin speeds (a timed table turns at its own). ``check_references``: before
    rotating, every reference tag in front of the antenna must be read within
    ``reference_timeout_s``, or the session refuses to start and names the missing ones."""

    def __init__(self, reader: Reader, rotators: dict[str, Rotator], scene: Scene, out: str | Path,
                 speed_deg_s: float | None = None, check_references: bool = True,
                 reference_timeout_s: float = 5.0, poll_s: float = 0.1, stall_s: float = 3.0,
                 source: dict | None = None):
        missing = [s.antenna for s in scene.spins if s.antenna not in rotators]
        if missing:
            raise DeviceError(f"no rotator for antenna(s) {sorted(set(missing))}")
        if not scene.spins:
            raise DeviceError("the scene has no spins to run")
        self.reader, self.rotators, self.scene = reader, rotators, scene
        self.out = Path(out)
        self.speed_deg_s = speed_deg_s
        self.check_references = check_references
        self.reference_timeout_s = reference_timeout_s
        self.poll_s = min(poll_s, 1.0)
        self.stall_s = stall_s
        self.source = source or {}
        self._stop = threading.Event()
        self._interrupted = threading.Event()  # Ctrl-C while recording (see ctrl_c_sets)
        self._t0 = math.nan

    def stop(self) -> None:
        """End the running spin as ``stopped`` (from another thread)."""
        self._stop.set()

    # ------------------------------------------------------------------ the run

    def run(self, on_batch: Callable[[Reads], None] | None = None,
            on_progress: Callable[[SpinProgress], None] | None = None,
            on_message: Callable[[str], None] | None = None,
            on_timeline: Callable[[Scene], None] | None = None) -> SessionResult:
        """Run every spin; returns how it ended. Raises `DeviceError` only when nothing
        could be started (no capture is then written); later faults end the session and
        are in the result.

        The first spin is commanded as soon as the references are checked; the others
        keep the scene's own timeline after it (a spin planned 62 s after the first is
        commanded 62 s after it). ``on_timeline`` gets that plan, on the capture clock, the
        moment the first spin is commanded (a live viewer needs the spins' times)."""
        say = on_message or (lambda _m: None)
        self._open_devices()
        try:
            self._t0 = now_s()
            self._t0_utc = datetime.now(UTC)
            self.reader.start()
            unchecked = self._check_references(say) if self.check_references else []
        except BaseException:
            self._close_devices()
            raise
        scene = dataclasses.replace(
            self.scene, spins=[], tags=list(self.scene.tags), source=self._source(),
            created=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
        ended: dict = {}
        total = 0
        writer = CaptureWriter(self.out, scene)
        first = self.scene.spins[0]
        interrupted = threading.Event()
        try:
            with ctrl_c_sets(interrupted):
                self._interrupted = interrupted
                for k, spin in enumerate(self.scene.spins):
                    if k:
                        due = scene.spins[0].t_start_s + spin.t_start_s - first.t_start_s
                        self._wait_until(due)
                        if self._stop.is_set() or interrupted.is_set():
                            break
                    ended, n = self._run_spin(spin, writer, scene, on_batch, on_progress, say,
                                              on_timeline if k == 0 else None)
                    total += n
                    if ended["how"] != "completed":
                        break
        finally:
            writer.close()
            self._close_devices()
        return SessionResult(self.out, writer.scene, ended, total, unchecked)

    def _wait_until(self, t_s: float) -> None:
        """Until capture time ``t_s``, read and drop (no spin holds those reads)."""
        while now_s() - self._t0 < t_s and not self._stop.is_set():
            self.reader.reads(min(self.poll_s, max(t_s - (now_s() - self._t0), 0.0)))

    def timeline(self, t_first_s: float) -> Scene:
        """The scene's spins on the capture clock when the first is commanded at ``t_first_s``."""
        first = self.scene.spins[0]
        spins = []
        for s in self.scene.spins:
            start = t_first_s + s.t_start_s - first.t_start_s
            speed = self.speed_deg_s or math.degrees(s.rate_rad_s)
            end = start + math.degrees(s.sweep_rad) / speed
            spins.append(dataclasses.replace(s, t_start_s=start, t_end_s=end))
        return dataclasses.replace(self.scene, spins=spins)

    def _source(self) -> dict:
        info = self.reader.info
        return {"reader": str(info.get("model", type(self.reader).__name__)),
                "turntable": ", ".join(sorted({type(r).__name__ for r in self.rotators.values()})),
                "simulated": bool(info.get("simulated", False)), "seed": None,
                "software": f"antspin {__version__}",
                # the capture clock's zero as a wall-clock time, to line it up with other logs
                "clock_zero_utc": self._t0_utc.isoformat(timespec="microseconds"), **self.source}

    def _open_devices(self) -> None:
        opened: list = []
        try:
            self.reader.open()
            opened.append(self.reader)
            for r in dict.fromkeys(self.rotators.values()):
                r.open()
                opened.append(r)
                r.home()
        except BaseException:
            for d in reversed(opened):
                _quietly(d.close)
            raise

    def _close_devices(self) -> None:
        _quietly(self.reader.stop)
        _quietly(self.reader.close)
        for r in dict.fromkeys(self.rotators.values()):
            _quietly(r.stop)
            _quietly(r.close)

    def _check_references(self, say: Callable[[str], None]) -> list[str]:
        """Refuse to rotate while a reference tag in front of its antenna is not read."""
        first = self.scene.spins[0]
        antenna = self.scene.antenna(first.antenna)
        port = port_of(self.scene, antenna)
        refs = [r for r in self.scene.references if r.position_m is not None]
        front = {r.epc for r in refs if facing(antenna, first.start_azimuth_rad, r.position_m)}
        unchecked = sorted({r.epc for r in refs} - front)
        if not front:
            return unchecked
        say(f"checking that the {len(front)} reference tag(s) facing antenna {antenna.id} are read ...")
        seen: set[str] = set()
        deadline = now_s() + self.reference_timeout_s
        while now_s() < deadline and not front <= seen:
            seen |= {r.epc for r in self.reader.reads(self.poll_s) if r.port == port}
        if not front <= seen:
            missing = sorted(front - seen)
            raise DeviceError(
                f"reference tag(s) {', '.join(missing)} not read by antenna {antenna.id} (port {port}) in "
                f"{self.reference_timeout_s:g} s, though they face it: check they are in place, that the "
                "antenna cable is on that port and the power is high enough "
                "(--no-reference-check skips this)")
        return unchecked

    def _run_spin(self, planned: Spin, writer: CaptureWriter, scene: Scene,
                  on_batch, on_progress, say, on_timeline=None) -> tuple[dict, int]:
        rotator = self.rotators[planned.antenna]
        antenna = self.scene.antenna(planned.antenna)
        port = port_of(self.scene, antenna)
        sweep_deg = math.degrees(planned.sweep_rad)
        speed = self.speed_deg_s or math.degrees(planned.rate_rad_s)
        rotator.start_azimuth_deg = math.degrees(planned.start_azimuth_rad)
        self.reader.reads(0.0)  # drop what was read before the turn (no spin holds it)
        t_cmd = rotator.rotate(sweep_deg, speed, planned.direction) - self._t0
        # a head with a table of speeds turns at the nearest one, not at the one asked for
        speed = float(getattr(rotator, "commanded_speed_deg_s", None) or speed)
        spin = dataclasses.replace(planned, t_start_s=t_cmd, t_end_s=t_cmd + sweep_deg / speed)
        scene.spins.append(spin)
        writer.rewrite_scene(scene)
        if on_timeline is not None:
            on_timeline(self.timeline(t_cmd))
        say(f"spin {spin.id}: antenna {antenna.id} turning {sweep_deg:g} deg at {speed:g} deg/s")
        count, seen, angle = 0, set(), math.nan
        last_move_t, last_angle = t_cmd, math.nan
        how, message = "completed", ""
        try:
            while True:
                if self._stop.is_set():
                    how, message = "stopped", "stopped by the user"
                    break
                if self._interrupted.is_set():
                    how, message = "interrupted", "interrupted (Ctrl-C)"
                    break
                batch = self.reader.reads(self.poll_s)
                for m in rotator.reports():
                    t = m.host_t_s - self._t0
                    if spin.t_start_s <= t <= spin.t_end_s + 1.0:
                        writer.write_motion(t, antenna.id, m.azimuth_deg)
                    angle = m.azimuth_deg
                    if not math.isfinite(last_angle) or abs(angle - last_angle) > 0.05:
                        last_move_t, last_angle = t, angle
                now = now_s() - self._t0
                reads = self._to_reads(batch, port, antenna.id, spin)
                if len(reads):
                    writer.write_many(reads)
                    count += len(reads)
                    seen.update(reads.epcs[k] for k in np.unique(reads.epc))
                    if on_batch is not None:
                        on_batch(reads)
                if rotator.has_encoder and now < spin.t_end_s and now - last_move_t > self.stall_s:
                    raise DeviceError(f"the table under antenna {antenna.id} has not moved for "
                                      f"{now - last_move_t:.1f} s (at {last_angle:.1f} deg): check the "
                                      "motor, its power and that nothing blocks the table")
                if on_progress is not None:
                    frac = min(1.0, max(0.0, (now - spin.t_start_s) / spin.duration_s))
                    nominal = rotator.start_azimuth_deg + spin.direction * frac * sweep_deg
                    on_progress(SpinProgress(spin.id, now, frac, angle if math.isfinite(angle) else nominal,
                                             count, count / max(now - spin.t_start_s, 1e-9), len(seen)))
                if now > spin.t_end_s + 2 * self.poll_s and not rotator.busy():
                    break
        except DeviceError as e:
            how, message = "fault", str(e)
        except KeyboardInterrupt:
            how, message = "interrupted", "interrupted (Ctrl-C)"
        _quietly(rotator.stop)  # a timed table turns on until switched off
        if how != "completed":
            _quietly(self.reader.stop)
        now = now_s() - self._t0
        end = {"how": how, "at_s": round(now, 6)}
        if message:
            end["message"] = message
        if how != "completed" and now < spin.t_end_s:
            turned = max(now - spin.t_start_s, 1e-3)
            spin = dataclasses.replace(spin, t_end_s=spin.t_start_s + turned,
                                       sweep_rad=min(spin.sweep_rad, math.radians(speed * turned)))
        scene.spins[-1] = dataclasses.replace(spin, extra={**spin.extra, "end": end})
        writer.rewrite_scene(scene)
        return end, count

    def _to_reads(self, batch: list[DeviceRead], port: int, antenna_id: str, spin: Spin) -> Reads:
        """The batch's reads on the spinning antenna inside the spin, on the capture clock."""
        mine = [r for r in batch if r.port == port
                and spin.t_start_s <= r.host_t_s - self._t0 <= spin.t_end_s]
        if not mine:
            return Reads.empty((antenna_id,), ())
        t = np.array([r.host_t_s for r in mine]) - self._t0
        epcs, code = np.unique([r.epc for r in mine], return_inverse=True)
        cols = np.array([(r.rssi_dbm, r.phase_rad, r.doppler_hz, r.channel_mhz) for r in mine], dtype=float)
        order = np.argsort(t, kind="stable")
        return Reads(t[order], np.zeros(t.size, dtype=np.int32), code[order].astype(np.int32),
                     cols[order, 0], np.mod(cols[order, 1], 2 * np.pi), cols[order, 2], cols[order, 3],
                     (antenna_id,), tuple(str(e) for e in epcs))


@contextmanager
def ctrl_c_sets(flag: threading.Event) -> Iterator[None]:
    """While recording, a first Ctrl-C (SIGINT) sets ``flag`` instead of raising, so the
    spin ends between two batches and the read count matches what is on disk; a second one
    raises as usual. Only the main thread may set signal handlers: elsewhere (the studio's
    spin thread) this does nothing and Stop is the way to end a spin."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame) -> None:
        if flag.is_set():
            raise KeyboardInterrupt
        flag.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _quietly(fn: Callable[[], None]) -> None:
    try:
        fn()
    except Exception:
        pass


__all__ = ["SessionResult", "SpinProgress", "SpinSession", "facing", "port_of"]
