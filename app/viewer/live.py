"""A simulated spin as it happens: reads stream in batches, tags are located as the beam passes.

`LiveSpin` runs the simulator (``antspin.sim.stream``) in a producer thread, releases its
batches at the pace of the capture clock (``speed`` x real time; ``math.inf``: as fast as
possible) and feeds them to ``antspin.live.LiveLocator``. Each `LiveStep` carries the batch,
the tags it got located, and when its reads "arrived", so a viewer can log them and the
read-to-screen latency can be measured. `log_live` is the Rerun consumer; the studio has
its own (Viser). ``antspin bench viewer`` (`app.bench.viewers.bench_live`) measures the
read-to-log latency.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from antspin.capture import Capture
from antspin.estimate import Estimates, TagEstimate
from antspin.methods import DEFAULT_METHOD
from antspin.reads import Reads
from antspin.rotation import Rotation
from antspin.scene import Scene

from . import model
from .rerun_columns import SeriesBatch, Times


@dataclass
class LiveStep:
    batch: Reads
    now_s: float  # capture clock: the batch's last read
    arrived_wall_s: np.ndarray  # perf_counter() at which each read of the batch was due
    located: list[TagEstimate]  # targets located because of this batch


@dataclass
class LiveSpin:
    """Iterate to run the spin; afterwards ``final`` holds the estimates of the whole capture."""

    scene: Scene
    params: object = None
    seed: int | None = 0
    method: str = DEFAULT_METHOD
    speed: float = 1.0
    batch_s: float = 0.1
    stop: threading.Event = field(default_factory=threading.Event)
    source: object = None  # an iterable of time-ordered `Reads` batches; None: the simulator
    motion: dict | None = None  # encoder reports of a replayed capture (Capture.motion)
    final: Estimates | None = None
    relocated: list[TagEstimate] = field(default_factory=list)
    locator: object = None
    stopped_early: bool = False

    def _producer(self, out: queue.Queue) -> None:
        try:
            if self.source is None:
                from antspin.sim import stream

                batches = stream(self.scene, self.params, seed=self.seed, batch_s=self.batch_s)
            else:
                batches = self.source
            for batch in batches:
                if self.stop.is_set():
                    break
                out.put(batch)
        except BaseException as e:  # handed to the consumer, raised there
            out.put(e)
        out.put(None)

    def __iter__(self) -> Iterator[LiveStep]:
        from antspin.live import LiveLocator

        self.locator = LiveLocator(self.scene, self.method, motion=self.motion)
        q: queue.Queue = queue.Queue(maxsize=256)
        worker = threading.Thread(target=self._producer, args=(q,), daemon=True, name="antspin-sim")
        worker.start()
        t0_capture = min((s.t_start_s for s in self.scene.spins), default=0.0)
        t0_wall = time.perf_counter()
        paced = math.isfinite(self.speed) and self.speed > 0
        self.stopped_early = False
        try:
            while True:
                if self.stop.is_set():
                    self.stopped_early = True
                    break
                item = q.get()
                if item is None:
                    break
                if isinstance(item, BaseException):
                    raise item
                batch: Reads = item
                now = float(batch.t_s[-1])
                if paced:
                    due = t0_wall + (batch.t_s - t0_capture) / self.speed
                    wait = float(due[-1]) - time.perf_counter()
                    if wait > 0:
                        self.stop.wait(wait)
                else:
                    due = np.full(len(batch), time.perf_counter())
                located = self.locator.feed(batch, now_s=now)
                yield LiveStep(batch, now, due, located)
        finally:
            self.stop.set()
            while worker.is_alive():  # drain so the producer can finish
                try:
                    q.get(timeout=0.05)
                except queue.Empty:
                    pass
            worker.join(timeout=5.0)
        if self.stopped_early:  # stopped mid-spin: what was located so far
            self.final = self.locator.estimates()
            return
        before = {t.epc: t for t in self.locator.estimates().tags}
        self.final = self.locator.finish()
        self.relocated = [t for t in self.final.tags if before.get(t.epc) is not t]


def replay_batches(capture: Capture, batch_s: float = 0.1) -> Iterator[Reads]:
    """A recorded capture's reads in batches of ``batch_s`` of capture time, as if live."""
    reads = capture.reads
    if not len(reads):
        return
    k = np.floor((reads.t_s - reads.t_s[0]) / batch_s).astype(np.int64)
    bounds = np.flatnonzero(np.diff(k)) + 1
    for a, b in zip(np.r_[0, bounds], np.r_[bounds, len(reads)], strict=True):
        yield reads.take(slice(int(a), int(b)))


def replay(capture: Capture, method: str = DEFAULT_METHOD, speed: float = 1.0, batch_s: float = 0.1
           ) -> LiveSpin:
    """A `LiveSpin` that streams a recorded capture instead of simulating."""
    return LiveSpin(capture.scene, None, method=method, speed=speed, batch_s=batch_s,
                    source=replay_batches(capture, batch_s), motion=capture.motion)


# ---------------------------------------------------------------------------- Rerun consumer


@dataclass
class LiveStats:
    reads: int = 0
    batches: int = 0
    located: int = 0
    located_live: int = 0  # of those, located while the spin was running (not at its end)
    latency_s: list[float] = field(default_factory=list)  # one per read: due -> logged

    def summary(self) -> dict[str, float]:
        lat = np.array(self.latency_s) if self.latency_s else np.zeros(1)
        return {"reads": self.reads, "batches": self.batches, "located": self.located,
                "located_live": self.located_live,
                "latency_p50_ms": 1e3 * float(np.median(lat)),
                "latency_p95_ms": 1e3 * float(np.percentile(lat, 95)),
                "latency_max_ms": 1e3 * float(lat.max())}


class RerunLive:
    """Logs a `LiveSpin` to a Rerun recording as it runs.

    Every batch's rows (the turning antenna, the tags lit, each tag's raw reads) are queued
    per entity and sent with one `send_columns` call per entity once ``flush_every_s`` of
    capture time has passed: 0 (a viewer watching) sends every batch at once; ``math.inf``
    (a file) sends each entity once, at the end (or when `MAX_QUEUED_ROWS` are queued), so
    the .rrd holds a chunk per entity instead of one per entity and 0.1 s batch (each chunk
    costs about 1.4 kB of header in a .rrd). Static styles are sent once per entity."""

    MAX_QUEUED_ROWS = 250_000

    def __init__(self, rec, spin: LiveSpin, flush_every_s: float = 0.0):
        from . import rerun_view as rv

        self.rv, self.rec, self.spin = rv, rec, spin
        self.scene, self.method = spin.scene, spin.method
        self.styles = rv.trace_styles()
        self.names = model.tag_names(self.scene)
        self.positions = {t.epc: t.position_m for t in self.scene.tags if t.position_m is not None}
        self.started: set = set()  # entities whose static style was sent
        self.located: dict[str, TagEstimate] = {}
        self.chan = None
        self.stats = LiveStats()
        self._rssi_range = (-75.0, -35.0)
        self.flush_every_s = flush_every_s
        self._flushed_at: float | None = None  # capture clock of the last flush (or of the start)
        self._rotor: dict[str, list[tuple[float, np.ndarray]]] = {}  # entity -> (time, quaternion)
        self._lit: list[tuple[float, np.ndarray, np.ndarray]] = []  # (time, positions, colours)
        self._trace_reads: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}  # (t, rssi, rgb)
        self.styled: set[str] = set()  # series whose static style is logged
        self._queued = 0
        self._legend_due = False

    def start(self) -> None:
        empty = Capture(self.scene, Reads.empty([a.id for a in self.scene.antennas],
                                                [t.epc for t in self.scene.tags]))
        self.rv.log_scene(self.rec, empty, rotors=False)
        self.rec.log("legend", self._legend(), static=True)

    def _legend(self):
        import rerun as rr

        est = Estimates(self.method, list(self.located.values()))
        return rr.TextDocument(self.rv.legend_markdown(est), media_type=rr.MediaType.MARKDOWN)

    def step(self, step: LiveStep) -> None:
        import rerun as rr

        b = step.batch
        now = step.now_s
        # The antenna(s) turning: the nominal azimuth of every spin running now.
        for spin in self.scene.spins:
            if spin.t_start_s - 1.0 <= now <= spin.t_end_s + 1.0:
                az = float(Rotation.nominal(spin).azimuth_rad(min(max(now, spin.t_start_s), spin.t_end_s)))
                path = f"world/antennas/{spin.antenna}/rotor"
                self._rotor.setdefault(path, []).append((now, model.yaw_quaternions(np.array([az]))[0]))
        # The tags being read light up where they are.
        epcs = np.asarray(b.epcs, dtype=object)[b.epc]
        uniq, inv = np.unique(epcs, return_inverse=True)
        best = np.full(len(uniq), -np.inf)
        np.maximum.at(best, inv, b.rssi_dbm)
        pos = [self.positions.get(e) for e in uniq]
        keep = [k for k, p in enumerate(pos) if p is not None]
        self._lit.append((now, np.array([pos[k] for k in keep], dtype=np.float32).reshape(-1, 3),
                          self.rv.rssi_colors(best[keep], *self._rssi_range).reshape(-1, 3)))
        if "world/reads" not in self.started:
            self.rec.log("world/reads", rr.Points3D.from_fields(radii=0.016), static=True)
            self.started.add("world/reads")
        # Raw reads per tag and spin.
        grey = np.array(model.TRACE["rssi"], np.uint8)
        for spin in self.scene.spins:
            a_code = b.antenna_ids.index(spin.antenna) if spin.antenna in b.antenna_ids else -1
            inside = (b.antenna == a_code) & (b.t_s >= spin.t_start_s) & (b.t_s <= spin.t_end_s)
            if not inside.any():
                continue
            for k in np.unique(b.epc[inside]):
                sel = inside & (b.epc == k)
                path = f"traces/{b.epcs[k]}/{spin.id}/reads"
                if path not in self.started:
                    self.rec.log(path, self.styles["reads"].archetype, static=True)
                    self.started.add(path)
                n = int(sel.sum())
                self._trace_reads.setdefault(path, []).append(
                    (b.t_s[sel], b.rssi_dbm[sel], np.tile(grey, (n, 1))))
                self._queued += n
        self._queued += 1 + len(keep)
        if step.located:
            self.stats.located_live += sum(t.located for t in step.located)
            self.show_located(step.located, now)
        if self._flushed_at is None:
            self._flushed_at = now
        if now - self._flushed_at >= self.flush_every_s or self._queued >= self.MAX_QUEUED_ROWS:
            self.flush(now)
        done = time.perf_counter()
        self.stats.reads += len(b)
        self.stats.batches += 1
        self.stats.latency_s.extend((done - step.arrived_wall_s).tolist())

    def flush(self, now: float | None = None) -> None:
        """Send what is queued: one `send_columns` call per entity."""
        import rerun as rr

        rec = self.rec
        for path, rows in self._rotor.items():
            if rows:
                rec.send_columns(path, indexes=[Times(np.array([t for t, _ in rows]))],
                                 columns=rr.Transform3D.columns(quaternion=np.stack([q for _, q in rows])))
        self._rotor = {}
        if self._lit:
            cols = rr.Points3D.columns(positions=np.concatenate([p for _, p, _ in self._lit]),
                                       colors=np.concatenate([c for _, _, c in self._lit]))
            rec.send_columns("world/reads", indexes=[Times(np.array([t for t, _, _ in self._lit]))],
                             columns=[*cols.partition([len(p) for _, p, _ in self._lit])])
            self._lit = []
        if self._trace_reads:
            batch = SeriesBatch(static_styles=True, styled=self.styled)
            for path, parts in self._trace_reads.items():
                t, y, c = (np.concatenate(col) for col in zip(*parts, strict=True))
                batch.add(path, t, y, c)
            batch.send(rec)
            self._trace_reads = {}
        if self._legend_due:
            rec.log("legend", self._legend(), static=True)
            self._legend_due = False
        self._queued = 0
        if now is not None:
            self._flushed_at = now

    def show_located(self, tags: list[TagEstimate], now: float) -> None:
        """Log the located set at ``now`` (points, errors, rays) and the new tags' fitted traces."""
        import rerun as rr

        rv, rec = self.rv, self.rec
        for t in tags:
            self.located[t.epc] = t
        self.stats.located = sum(t.located for t in self.located.values())
        tags_all = [t for t in self.located.values() if t.located]
        times = Times(np.array([now]))
        if tags_all:
            pos = np.array([t.position_m for t in tags_all], dtype=np.float32)
            rec.send_columns("world/tags/located", indexes=[times], columns=[*rr.Points3D.columns(
                positions=pos, colors=np.array([model.quality_color(t) for t in tags_all], np.uint8),
                labels=[self.names.get(t.epc, t.epc) for t in tags_all]).partition([len(tags_all)])])
            show_labels = len(tags_all) <= 24
            if ("world/tags/located", show_labels) not in self.started:  # only when it changes
                self.started.discard(("world/tags/located", not show_labels))
                self.started.add(("world/tags/located", show_labels))
                rec.log("world/tags/located", rr.Points3D.from_fields(radii=0.032, show_labels=show_labels),
                        static=True)
            # where no tag can be: boxed, as in a recording (one snapshot of the located set)
            rv.log_implausible(rec, self.scene, tags_all, np.array([now]), np.array([len(tags_all)]),
                               self.names)
            err = [t for t in tags_all if t.truth_m is not None]
            if err:
                strips = np.array([[t.truth_m, t.position_m] for t in err], dtype=np.float32)
                rec.send_columns("world/tags/errors", indexes=[times],
                                 columns=[*rr.LineStrips3D.columns(strips=strips).partition([len(err)])])
                if "world/tags/errors" not in self.started:
                    self.started.add("world/tags/errors")
                    rec.log("world/tags/errors", rr.LineStrips3D.from_fields(
                        colors=[(*model.ERROR_LINE, 255)], radii=0.004), static=True)
        reads = self.spin.locator.reads()
        cap = Capture(self.scene, reads)
        est = Estimates(self.method, list(self.located.values()))
        rays = model.bearing_rays(cap, est, include_references=False)
        for sid in {s.id for s in self.scene.spins}:
            strips = [st for st, s in zip(rays.strips, rays.spin, strict=True) if s == sid]
            if strips:
                cols = rr.LineStrips3D.columns(strips=np.array(strips, dtype=np.float32))
                rec.send_columns(f"world/rays/{sid}", indexes=[times],
                                 columns=[*cols.partition([len(strips)])])
                if f"world/rays/{sid}" not in self.started:
                    self.started.add(f"world/rays/{sid}")
                    rec.log(f"world/rays/{sid}", rr.LineStrips3D.from_fields(colors=[(*model.RAY, 150)],
                                                                             radii=0.0025), static=True)
        index = model.spin_read_index(cap)
        if self.chan is None:
            self.chan = rv.ChannelColors(reads.channel_mhz)
        batch = SeriesBatch(static_styles=True, styled=self.styled)
        for t in tags:
            for sid, s in t.spins.items():
                tr = model.spin_trace(cap, t, s, index.get((t.epc, sid)))
                if not tr.t_s.size:
                    continue
                rv.log_trace(rec, tr, self.styles, self.chan, batch, skip_reads=True)
            rec.log(f"traces/{t.epc}/info", rr.TextDocument(model.tag_report(t, self.method),
                                                            media_type=rr.MediaType.MARKDOWN), static=True)
        batch.send(rec)
        self._legend_due = True  # sent with the next flush


def log_live(rec, spin: LiveSpin, on_step=None, flush_every_s: float = 0.0) -> LiveStats:
    """Run ``spin`` and log it to ``rec`` as it goes; returns the latency statistics.
    ``flush_every_s``: see `RerunLive` (``math.inf`` for a file: compact, sent at the end)."""
    live = RerunLive(rec, spin, flush_every_s=flush_every_s)
    live.start()
    try:
        for step in spin:
            live.step(step)
            if on_step is not None:
                on_step(step, live)
    finally:
        live.flush()  # what is queued, also when the spin is cut short
    # `finish` locates what is left and locates anew tags read again since; show those whose
    # estimate is new or moved (the others are already on screen).
    changed = []
    for t in spin.relocated:
        before = live.located.get(t.epc)
        if before is None or (before.position_m is None) != (t.position_m is None) or (
                t.position_m is not None and np.linalg.norm(t.position_m - before.position_m) > 1e-3):
            changed.append(t)
    if changed:
        live.show_located(changed, max(s.t_end_s for s in spin.scene.spins))
        live.flush()
    return live.stats
