"""Viewer speed: ``antspin bench viewer`` (``reports/bench-viewer.md``).

`bench_rerun` times `rerun_view.save_rrd` of the 1,000-tag x 500-read throughput capture;
`bench_live` measures the read-to-log latency of a live simulated spin logged to Rerun
(`live.log_live`). Both return Markdown; each time is also a ratio to a floor of the same run.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from antspin.capture import write_capture
from antspin.methods import get_method
from antspin.sim import load_scene

from ..viewer import rerun_view as rv
from ..viewer.live import LiveSpin, log_live
from . import SCENES
from .captures import throughput_capture
from .speed import _best_of, csv_floor


def bench_rerun(repeat: int = 3) -> str:
    """Markdown: time to log the 1,000-tag x 500-read throughput capture (`throughput_capture`),
    and each part's ratio to ``pyarrow.csv.read_csv`` of the same reads.csv, timed in the same run:
    best of ``repeat`` in one process (the floors are best of 3 too), and the first of them, which
    also pays for importing Rerun and building the meshes."""
    cap = throughput_capture()
    est = get_method("paper").locate(cap)
    best: dict[str, float] | None = None
    first: float | None = None
    with tempfile.TemporaryDirectory() as tmp:
        floor = csv_floor(write_capture(Path(tmp) / "cap", cap))
        for _ in range(max(1, repeat)):
            t0 = time.perf_counter()
            timings = rv.save_rrd(Path(tmp) / "bench.rrd", cap, est)
            timings["total+flush"] = time.perf_counter() - t0
            first = timings["total+flush"] if first is None else first
            if best is None or timings["total+flush"] < best["total+flush"]:
                best = timings
            size = (Path(tmp) / "bench.rrd").stat().st_size
        columns_floor = _send_columns_floor(Path(tmp) / "floor.rrd", cap.reads.t_s, repeat=3)
    n = len(cap.reads)
    rows = [f"### Rerun logging: {len(cap.scene.targets)} tags, {n:,} reads (`log_capture` to .rrd)", "",
            f"Best of {max(1, repeat)}; .rrd size {size / 1e6:.1f} MB.", "",
            "| part | seconds | x floor | x send_columns floor |", "|---|---:|---:|---:|"]
    rows += [f"| {k} | {v:.3f} | {v / floor:.1f} | {v / columns_floor:.1f} |" for k, v in best.items()]
    rows.append(f"| first call (imports, meshes) | {first:.3f} | {first / floor:.1f} | "
                f"{first / columns_floor:.1f} |")
    rows.append(f"\nReads logged per second: {n / best['total+flush']:,.0f}.")
    rows.append(f"\nFloor: `pyarrow.csv.read_csv` of the same capture's reads.csv (every read parsed once), "
                f"{floor:.3f} s, best of 3 in the same run.")
    rows.append(f"\nsend_columns floor: one `send_columns` of {2 * n:,} scalars (an RSSI and a phase per "
                "read, what the traces hold most of) on one entity to an .rrd, flushed, "
                f"{columns_floor:.3f} s, best of 3 in the same run.")
    return "\n".join(rows)


def _send_columns_floor(path: Path, t_s: np.ndarray, repeat: int) -> float:
    """Seconds (best of ``repeat``) to log ``2 * len(t_s)`` scalars in one `send_columns` call
    to an .rrd and flush it: the least logging the capture's reads can cost."""
    import rerun as rr

    from ..viewer.rerun_columns import Times

    t = np.repeat(np.asarray(t_s, dtype=float), 2)
    y = np.tile(np.array([-50.0, 1.0]), t.size // 2)

    def log_once() -> None:
        rec = rv.new_recording()
        rec.save(str(path))
        rec.send_columns("floor", indexes=[Times(t)], columns=rr.Scalars.columns(scalars=y))
        rec.flush()

    return _best_of(log_once, repeat)


def bench_live(scene_path: str | None = None, seconds: float = 40.0, speed: float = 1.0,
               seed: int = 1) -> str:
    """Markdown: read-to-log latency of a live simulated spin at ``speed`` x real time
    (the first ``seconds`` of the capture clock), logged to a Rerun recording (.rrd sink)."""
    path = Path(scene_path) if scene_path else SCENES / "paper-2d.json"
    scene, params = load_scene(path)
    if seconds:
        t0 = min(s.t_start_s for s in scene.spins)
        spins = [dataclasses.replace(s, t_end_s=min(s.t_end_s, t0 + seconds),
                                     sweep_rad=s.sweep_rad * (min(s.t_end_s, t0 + seconds) - s.t_start_s)
                                     / s.duration_s) for s in scene.spins if s.t_start_s < t0 + seconds]
        scene = dataclasses.replace(scene, spins=spins)

    floor: list[float] = []  # per read: its wait for the end of its batch (a logger taking no time)

    def batch_wait(step, _live) -> None:
        floor.extend((step.arrived_wall_s[-1] - step.arrived_wall_s).tolist())

    with tempfile.TemporaryDirectory() as tmp:
        rec = rv.new_recording()
        rec.save(str(Path(tmp) / "live.rrd"))
        spin = LiveSpin(scene, params, seed=seed, speed=speed)
        t_start = time.perf_counter()
        stats = log_live(rec, spin, on_step=batch_wait)
        wall = time.perf_counter() - t_start
        rec.flush()
        rec.disconnect()
    s = stats.summary()
    lat, fl = 1e3 * np.array(stats.latency_s), 1e3 * np.array(floor)
    rows = [(name, f(lat), f(fl)) for name, f in (("median", np.median),
                                                  ("p95", lambda x: np.percentile(x, 95)),
                                                  ("max", np.max))]
    return "\n".join([
        f"### Live spin: read-to-log latency ({path.name}, first {seconds:g} s at {speed:g}x real time)", "",
        f"{s['reads']:,} reads in {s['batches']} batches of 0.1 s, {wall:.1f} s wall; {s['located']} tags "
        f"located, {s['located_live']} of them while the antenna was turning (LiveLocator), the others "
        "when the spin ended.", "",
        "| latency | ms | floor ms | x floor |", "|---|---:|---:|---:|",
        *[f"| {name} | {v:.1f} | {f:.1f} | {v / f if f > 0 else math.nan:.2f} |" for name, v, f in rows], "",
        "Latency: from the moment a read is due on the capture clock to the return of the Rerun call "
        "that logged it (batching included: a read waits for the end of its 0.1 s batch).", "",
        f"Floor: that wait alone, per read of the same run (due time of its batch's last read minus its "
        f"own, at {speed:g}x): the latency of a logger that took no time.",
    ])
