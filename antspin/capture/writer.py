"""Writing captures: `CaptureWriter` appends and flushes reads as they arrive (a spin cut
short still leaves a valid capture); `write_capture` writes a whole one in one go. A batch
of columns is formatted by pyarrow's CSV writer in C++ (numbers rounded to 6 decimals,
written shortest), not row by row in Python.
"""

from __future__ import annotations

import io
import json
import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..reads import Read, Reads
from ..scene import Scene, Tag
from .schema import scene_to_json
from .types import MOTION_HEADER, READS_HEADER, Capture


def _fmt(x: float, digits: int) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _read_row(r: Read) -> str:
    return (f"{r.t_s:.6f},{r.antenna},{r.epc.upper()},{r.rssi_dbm:.2f},{_fmt(r.phase_rad, 6)},"
            f"{_fmt(r.doppler_hz, 3)},{_fmt(r.channel_mhz, 3)}\n")


def _csv_rows(reads: Reads) -> bytes:
    """reads.csv's rows for a batch of columns: numbers to 6 decimals (empty where NaN),
    antenna and EPC from their tables. The Arrow arrays are built from the numpy buffers:
    pyarrow's own conversions import pandas, a second at a live spin's first batch."""
    import pyarrow as pa
    from pyarrow import csv as pacsv

    def number(x: np.ndarray) -> pa.Array:
        values = np.ascontiguousarray(np.round(np.asarray(x, dtype=float), 6))
        nan = np.isnan(values)
        valid = pa.py_buffer(np.packbits(~nan, bitorder="little")) if nan.any() else None  # NaN -> empty
        return pa.Array.from_buffers(pa.float64(), values.size, [valid, pa.py_buffer(values)],
                                     null_count=int(nan.sum()))

    def text(codes: np.ndarray, table: tuple[str, ...]) -> pa.Array:
        data = [v.encode() for v in table]
        offsets = np.zeros(len(data) + 1, dtype=np.int32)
        offsets[1:] = np.cumsum([len(d) for d in data])
        values = pa.Array.from_buffers(pa.string(), len(data), [None, pa.py_buffer(offsets),
                                                                pa.py_buffer(b"".join(data))])
        index = np.ascontiguousarray(codes, dtype=np.int32)
        return pa.DictionaryArray.from_arrays(pa.Array.from_buffers(pa.int32(), index.size,
                                                                    [None, pa.py_buffer(index)]), values)

    columns = [number(reads.t_s), text(reads.antenna, reads.antenna_ids), text(reads.epc, reads.epcs),
               number(reads.rssi_dbm), number(reads.phase_rad), number(reads.doppler_hz),
               number(reads.channel_mhz)]
    out = pa.BufferOutputStream()
    pacsv.write_csv(pa.Table.from_arrays(columns, names=list(READS_HEADER)), out,
                    write_options=pacsv.WriteOptions(include_header=False, quoting_style="none"))
    return out.getvalue().to_pybytes()


def _atomic_write(file: Path, text: str) -> None:
    tmp = file.with_suffix(file.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, file)


class CaptureWriter:
    """Write a capture as it happens: geometry first, then reads appended and flushed.

    Use as a context manager; ``close`` rewrites ``capture.json`` (atomically) with any
    tags first seen during the spin. A crash before ``close`` leaves a readable capture.
    """

    def __init__(self, folder: str | Path, scene: Scene, fsync: bool = False):
        import pyarrow.csv  # noqa: F401  (loaded now: not in a live spin's first batch, which must flush at once)

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.scene = scene
        self._fsync = fsync
        _atomic_write(self.folder / "capture.json", json.dumps(scene_to_json(scene), indent=2) + "\n")
        self._reads = open(self.folder / "reads.csv", "wb")
        self._reads.write((",".join(READS_HEADER) + "\n").encode())
        self._motion: io.TextIOBase | None = None
        self._seen: set[str] = set()
        self.count = 0
        self._flush()

    def _flush(self) -> None:
        self._reads.flush()
        if self._fsync:
            os.fsync(self._reads.fileno())

    def write(self, read: Read) -> None:
        """Append one read and flush it to disk."""
        self._reads.write(_read_row(read).encode())
        self._seen.add(read.epc.upper())
        self.count += 1
        self._flush()

    def write_many(self, reads: Iterable[Read] | Reads) -> None:
        """Append a batch (single reads, or columns from a simulator) with one flush."""
        if isinstance(reads, Reads):
            self._reads.write(_csv_rows(reads))
            self._seen.update(reads.epcs[k] for k in np.unique(reads.epc))
            self.count += len(reads)
        else:
            rows = [_read_row(r) for r in reads]
            self._reads.write("".join(rows).encode())
            self._seen.update(r.epc.upper() for r in reads)
            self.count += len(rows)
        self._flush()

    def rewrite_scene(self, scene: Scene) -> None:
        """Replace ``capture.json`` (atomically) with ``scene``: a live spin records its
        spins as they start and end. Reads already written must stay inside its spins."""
        self.scene = scene
        _atomic_write(self.folder / "capture.json", json.dumps(scene_to_json(scene), indent=2) + "\n")

    def write_motion(self, t_s: float, antenna: str, azimuth_deg: float) -> None:
        """Append one turntable angle report to motion.csv."""
        if self._motion is None:
            self._motion = open(self.folder / "motion.csv", "w", encoding="utf-8", newline="")
            self._motion.write(",".join(MOTION_HEADER) + "\n")
        self._motion.write(f"{t_s:.6f},{antenna},{azimuth_deg:.4f}\n")
        self._motion.flush()

    def close(self) -> None:
        if self._reads.closed:
            return
        self._reads.close()
        if self._motion is not None:
            self._motion.close()
        known = {t.epc for t in self.scene.tags}
        new = sorted(self._seen - known)
        if new:
            self.scene.tags.extend(Tag(epc=e, role="target") for e in new)
            _atomic_write(self.folder / "capture.json",
                          json.dumps(scene_to_json(self.scene), indent=2) + "\n")

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_capture(folder: str | Path, capture: Capture) -> Path:
    """Write a whole capture (e.g. a simulated one) in one go."""
    with CaptureWriter(folder, capture.scene) as w:
        w.write_many(capture.reads)
        for antenna, (t, az) in capture.motion.items():
            for ti, ai in zip(t, az, strict=True):
                w.write_motion(float(ti), antenna, math.degrees(float(ai)))
    return Path(folder)
