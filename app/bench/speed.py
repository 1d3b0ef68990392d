"""Speed: ``antspin bench throughput`` (``reports/bench-throughput.md``).

Write, load and locate the 1,000-tag x 500-read `captures.throughput_capture` (reads/s
per method), in-process and as whole ``antspin`` processes, and simulate the 1,000 tags of
`captures.one_spin_scene` in one spin. Each time is also a ratio to a floor timed in turn
with it on the same reads, so a slower machine moves the seconds but hardly the ratios:
reading is ``pyarrow.csv.read_csv`` of the same reads.csv (in-process, or a whole Python
process that does only that), writing ``pyarrow.csv.write_csv`` of the same table.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

from antspin.capture import read_capture, write_capture
from antspin.methods import METHODS, get_method

from .captures import one_spin_scene, throughput_capture


def read_floor(folder: Path):
    """The floor for loading, locating and logging a capture: pyarrow's multi-threaded CSV
    reader on its reads.csv, every read parsed once, nothing checked. Returns the table."""
    from pyarrow import csv as pacsv

    return pacsv.read_csv(folder / "reads.csv")


def csv_floor(folder: Path, repeat: int = 3) -> float:
    """Seconds (best of ``repeat``) of `read_floor`."""
    return _best_of(lambda: read_floor(folder), repeat)


def _write_floor(table, file: Path) -> None:
    from pyarrow import csv as pacsv

    pacsv.write_csv(table, file)


#: What a whole process runs: ``antspin ARGS`` by its console script, the floor as Python.
_FLOOR_PROCESS = "import sys, pyarrow.csv as c; c.read_csv(sys.argv[1])"


def _process_s(argv: list[str], env: dict[str, str] | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def _cached_bytecode_env(cache: Path) -> dict[str, str]:
    """The environment with Python's bytecode cached in ``cache``: a process is timed as an
    installed program runs, not compiling its modules on every start (as it does where
    PYTHONDONTWRITEBYTECODE is set, e.g. in CI containers)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    return env


def _antspin() -> list[str]:
    """The console script beside this interpreter (``.venv/bin/antspin``), else ``-m app.cli``."""
    script = Path(sys.executable).with_name("antspin")
    return [str(script)] if script.exists() else [sys.executable, "-m", "app.cli"]


def bench_processes(folder: Path, n_reads: int, repeat: int = 5) -> str:
    """Markdown: whole ``antspin`` processes (start, import, read, locate, print) against a
    Python process that only reads reads.csv with pyarrow, medians of ``repeat``, in turn."""
    floor_argv = [sys.executable, "-c", _FLOOR_PROCESS, str(folder / "reads.csv")]
    runs = [("`antspin --help`", ["--help"], None), ("`antspin methods`", ["methods"], None)]
    runs += [(f"`antspin locate --method {m}`", ["locate", str(folder), "--method", m, "--json", "-"],
              n_reads) for m in ("paper", "multichannel", "fused")]
    rows, few = [], max(1, repeat // 2)
    with tempfile.TemporaryDirectory() as cache:
        env = _cached_bytecode_env(Path(cache))
        for label, args, n in runs:
            _process_s(_antspin() + args, env)  # fills the bytecode cache; not timed
            times, floors = [], []
            for _ in range(few if "fused" in label else repeat):
                floors.append(_process_s(floor_argv, env))
                times.append(_process_s(_antspin() + args, env))
            rows.append((label, statistics.median(times), n, statistics.median(floors)))
    lines = [f"### Whole processes, {n_reads:,} reads, medians of {repeat} runs (`fused`: of {few})",
             "", "| command | seconds | reads/s | floor s | x floor |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {label} | {dt:.3f} | {(f'{n / dt:,.0f}' if n else '')} | {fl:.3f} | {dt / fl:.1f} |"
              for label, dt, n, fl in rows]
    lines += ["", "Floor: a Python process that imports pyarrow and reads the same reads.csv with "
              "`pyarrow.csv.read_csv`, run in turn with each command. Both with Python's bytecode "
              "cached, after one untimed run of each command."]
    return "\n".join(lines)


#: A whole process's peak memory, from the kernel (ru_maxrss of the child, KiB on Linux).
_PEAK_PROCESS = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, "
                 "stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL); "
                 "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


def bench_memory(n_tags: int = 20_000) -> str:
    """Markdown: peak memory of ``antspin locate --method paper`` of a 10-million-read
    capture (``n_tags`` x 500 reads), against the size of its numeric columns (five float64
    and two int32 codes a read, 48 bytes)."""
    big = throughput_capture(n_tags=n_tags)
    n = len(big.reads)
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_capture(Path(tmp) / "huge", big)
        del big
        size = (folder / "reads.csv").stat().st_size
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", _PEAK_PROCESS, *_antspin(), "locate", str(folder),
                              "--method", "paper", "--json", str(Path(tmp) / "est.json")],
                             check=True, capture_output=True, text=True).stdout
        wall = time.perf_counter() - t0
    peak = int(out.split()[-1]) * 1024
    columns = 48 * n
    return "\n".join([
        f"### Memory: {n:,} reads ({n_tags:,} tags x 500), `antspin locate --method paper`", "",
        "| reads.csv | seconds | peak memory | per read | x numeric columns |", "|---:|---:|---:|---:|---:|",
        f"| {size / 1e6:,.0f} MB | {wall:.1f} | {peak / 1e9:.2f} GB | {peak / n:.0f} B "
        f"| {peak / columns:.1f} |",
        "", "Peak: the process's maximum resident set (`getrusage`); numeric columns: 48 bytes a read "
        "(time, RSSI, phase, Doppler, channel as float64, antenna and EPC as int32 codes)."])


def _best_of(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_with_floor(fn, floor_fn, repeat: int) -> tuple[float, float]:
    """Best of ``repeat`` for ``fn`` and for its floor, run in turn so both see the same load."""
    best = fl = math.inf
    for _ in range(repeat):
        fl = min(fl, _best_of(floor_fn, 1))
        best = min(best, _best_of(fn, 1))
    return best, fl


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python " \
           f"{platform.python_version()}, numpy {np.__version__}"


def bench_throughput(repeat: int = 3) -> str:
    cap = throughput_capture()
    n = len(cap.reads)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "cap"
        write_capture(folder, cap)
        table = read_floor(folder)
        dt, floor = _best_with_floor(lambda: write_capture(folder, cap),
                                     lambda: _write_floor(table, Path(tmp) / "floor.csv"), repeat)
        rows.append(("write capture", dt, n, floor))
        read_csv = partial(read_floor, folder)
        dt, floor = _best_with_floor(lambda: read_capture(folder), read_csv, repeat)
        rows.append(("load capture", dt, n, floor))
        loaded = read_capture(folder)
        for name in METHODS:
            method = get_method(name)
            dt, floor = _best_with_floor(lambda m=method: m.locate(loaded), read_csv, repeat)
            rows.append((f"locate `{name}`", dt, n, floor))
        processes = bench_processes(folder, n)
    big = throughput_capture(n_tags=2000)
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_capture(Path(tmp) / "big", big)
        dt, floor = _best_with_floor(lambda: read_capture(folder), partial(read_floor, folder), repeat)
        rows.append((f"load capture, {len(big.reads):,} reads", dt, len(big.reads), floor))
    lines = [f"### Throughput: {len(cap.scene.targets)} tags x 500 reads = {n:,} reads",
             "", f"Machine: {machine()}. Best of {repeat} (writes: best of {repeat}).", "",
             "| step | seconds | reads/s | floor s | x floor |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {step} | {dt:.3f} | {k / dt:,.0f} | {fl:.3f} | {dt / fl:.1f} |" for step, dt, k, fl in rows]
    lines += ["", "Floors, timed in turn with each step on the same reads:", "",
              "- write: `pyarrow.csv.write_csv` of the same table (reads.csv as `pyarrow.csv.read_csv` "
              "gives it back);",
              "- load and locate: `pyarrow.csv.read_csv` of the same reads.csv (every read parsed once, "
              "nothing checked)."]
    return "\n\n".join(["\n".join(lines), processes, bench_memory(), bench_simulate(repeat)])


def bench_simulate(repeat: int = 3) -> str:
    """Markdown: `antspin.sim.simulate` of `one_spin_scene`, against a toy model's floor."""
    from antspin.sim import SimParams, simulate

    scene = one_spin_scene()
    n_tags = len(scene.tags)
    cap = simulate(scene, SimParams(), seed=1)
    n = len(cap.reads)
    per_tag = max(1, round(n / n_tags))
    # throughput_capture adds 4 references to its n_tags targets
    dt, floor = _best_with_floor(lambda: simulate(scene, SimParams(), seed=1),
                                 lambda: throughput_capture(n_tags=n_tags - 4, reads_per_tag=per_tag), repeat)
    return "\n".join([
        f"### Simulation: {n_tags:,} tags, one 120 s spin (`antspin.sim.simulate`, default SimParams)",
        "", f"Best of {repeat}; {n:,} reads of {np.unique(cap.reads.epc).size:,} tags.", "",
        "| step | seconds | reads/s | floor s | x floor |", "|---|---:|---:|---:|---:|",
        f"| simulate | {dt:.3f} | {n / dt:,.0f} | {floor:.3f} | {dt / floor:.1f} |", "",
        f"Floor: the vectorised numpy toy model of `throughput_capture` (path loss, cos^q lobe, noise, "
        f"0.5 dB steps, hopping phase, time sort) drawing {n_tags:,} tags x {per_tag} reads, as many "
        "as the simulation gives "
        "(the simulator also runs every tag's link on its MAC grid, multipath and the Gen2 inventory, "
        "so the ratio is large by design: watch it change, not its size).",
    ])
