"""Reading captures and scene files: `read_capture`, `parse_capture`, `read_scene`,
`parse_scene`. Everything is validated; anything wrong raises one `CaptureError` naming
the file, line and field. The JSON is checked by `.jsondoc` and `.schema`, the CSV by
`.csvtable`; this module puts them together and checks what spans files (every read
inside a spin of its antenna, EPCs that capture.json does not list).
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..reads import Reads
from ..scene import Scene
from .csvtable import _arrow_columns, _code_table, _codes, _csv_table, _finite, _require
from .jsondoc import _cut, _json_document, _show
from .schema import scene_from_json
from .types import MOTION_HEADER, READS_HEADER, VERSION, Capture, CaptureError

_READS_NUMERIC = ("t", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz")


def _fast_reads(file: Path, data: bytes | Path, antenna_ids: tuple[str, ...], min_bytes: int | None = None):
    """reads.csv's columns by pyarrow (`_arrow_columns`) when the file is well formed:
    (t, rssi, antenna codes and table, EPC codes and table, phase, doppler, channel), or
    None for `_parse_reads`' careful path to read it and name what is wrong."""
    cols = _arrow_columns(data, READS_HEADER, _READS_NUMERIC, min_bytes)
    if cols is None:
        return None
    t, rssi = cols["t"], cols["rssi_dbm"]
    if np.isnan(t).any() or np.isnan(rssi).any():
        return None
    if any(np.isinf(cols[c]).any() for c in _READS_NUMERIC):
        return None  # (the careful path names the field)
    try:
        antenna, antenna_table = _code_table(file, *cols["antenna"], "antenna", antenna_ids, "antenna id")
        epc, epcs = _code_table(file, *cols["epc"], "epc", None, "EPC", upper=True)
    except CaptureError:
        return None
    return (t, rssi, antenna, antenna_table, epc, epcs, cols["phase_rad"], cols["doppler_hz"],
            cols["channel_mhz"])


def _parse_reads(file: Path, data: bytes | Path, scene: Scene, warnings: list[str],
                 arrow_bytes: int | None = None) -> Reads:
    """reads.csv (its bytes, or its path: pyarrow streams it, and only a file it steps
    aside from is read whole), checked; ``arrow_bytes``: the size above which pyarrow tries
    first (default `PYTHON_CSV_BYTES`; a property test sets 0 to compare the paths)."""
    antenna_ids = tuple(a.id for a in scene.antennas)
    fast = _fast_reads(file, data, antenna_ids, arrow_bytes)
    if fast is not None:
        t, rssi, antenna, antenna_table, epc, epcs, phase, doppler, channel = fast
    else:
        df = _csv_table(file, _read_bytes(data) if isinstance(data, Path) else data, READS_HEADER,
                        _READS_NUMERIC, warnings)
        extra = [c for c in df if c not in READS_HEADER]
        if extra:
            warnings.append(f"{file}: ignoring unknown columns {extra}")
        t = _require(file, df, "t", "time").astype(float)
        rssi = _require(file, df, "rssi_dbm", "RSSI").astype(float)
        antenna, antenna_table = _codes(file, df, "antenna", antenna_ids, "antenna id")
        epc, epcs = _codes(file, df, "epc", None, "EPC", upper=True)
        _finite(file, df, _READS_NUMERIC)
        phase, doppler, channel = df["phase_rad"], df["doppler_hz"], df["channel_mhz"]
    # (in place when the column is ours alone: on 10 M reads, 80 MB not allocated again)
    phase = np.remainder(phase, 2 * np.pi, out=phase if fast is not None else None)
    phase[phase == 2 * np.pi] = 0.0  # (-1e-20 % 2 pi rounds to 2 pi: [0, 2 pi) it is)

    # Every read must fall inside a spin of the antenna it names.
    inside = np.zeros(t.size, dtype=bool)
    for s in scene.spins:
        code = antenna_table.index(s.antenna) if s.antenna in antenna_table else -1
        inside |= (antenna == code) & (t >= s.t_start_s) & (t <= s.t_end_s)
    if not inside.all():
        k = int(np.argmin(inside))
        spans = [f"{s.id}: {s.t_start_s:g}-{s.t_end_s:g} s" for s in scene.spins
                 if s.antenna == antenna_table[antenna[k]]] or ["none"]
        raise CaptureError(file, f"t={t[k]:g} s is outside every spin of antenna "
                           f"{_show(antenna_table[antenna[k]])} ({_cut(', '.join(spans))})",
                           line=k + 2, field="t")

    backwards = t[1:] < t[:-1]
    if backwards.any():
        warnings.append(f"{file}: {int(backwards.sum())} rows out of time order; sorted by t")
        order = np.argsort(t, kind="stable")
    else:
        order = slice(None)  # (sorted already, as a writer leaves it: no copies)
    del backwards
    return Reads(t[order], antenna[order], epc[order], rssi[order], phase[order], doppler[order],
                 channel[order], antenna_table, epcs)


def _parse_motion(file: Path, data: bytes, scene: Scene, warnings: list[str]
                  ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    df = _csv_table(file, data, MOTION_HEADER, ("t", "azimuth_deg"), warnings)
    t = _require(file, df, "t", "time").astype(float)
    az = _require(file, df, "azimuth_deg", "azimuth").astype(float)
    antenna, table = _codes(file, df, "antenna", tuple(a.id for a in scene.antennas), "antenna id")
    _finite(file, df, ("t", "azimuth_deg"))
    return {a: (t[antenna == k], np.radians(az[antenna == k])) for k, a in enumerate(table)}


@contextmanager
def _reading(file: Path):
    """A file's I/O errors as a `CaptureError` naming it."""
    try:
        yield
    except FileNotFoundError:
        raise CaptureError(file, "file not found") from None
    except OSError as e:  # a folder, no permission, ...
        raise CaptureError(file, f"cannot read ({e.strerror or e})") from None


def _read_bytes(file: Path) -> bytes:
    with _reading(file):
        return file.read_bytes()


def parse_scene(data: bytes | str, file: str | Path = "capture.json") -> Scene:
    """A scene from the text of a ``capture.json``-shaped file; ``file`` names it in errors.

    A scene file need not say ``"format"``; where it does, it must be ours.
    """
    file = Path(file)
    doc, text = _json_document(file, data)
    return scene_from_json(doc, file, text, require_format=isinstance(doc, dict) and "format" in doc)


def read_scene(path: str | Path) -> Scene:
    """A scene from a ``capture.json``-shaped file (reads, if any, are not loaded)."""
    file = Path(path)
    if file.is_dir():
        file = file / "capture.json"
    return parse_scene(_read_bytes(file), file)


def parse_capture(capture_json: bytes | str, reads_csv: bytes | Path | None,
                  motion_csv: bytes | None = None, folder: str | Path = ".") -> Capture:
    """A capture from the contents of its files (``None``: the file is absent; reads.csv
    may also be given by its path, to be streamed).

    What `read_capture` does once it has read the files; ``folder`` names them in errors.
    """
    folder = Path(folder)
    warnings: list[str] = []
    file = folder / "capture.json"
    doc, text = _json_document(file, capture_json)
    scene = scene_from_json(doc, file, text)
    if isinstance(doc.get("version"), int) and doc["version"] > VERSION:
        warnings.append(f"{file}: version {doc['version']} is newer than {VERSION}; reading what "
                        "this version knows")
    if reads_csv is None:
        raise CaptureError(folder / "reads.csv", "file not found (every capture needs reads.csv)")
    reads = _parse_reads(folder / "reads.csv", reads_csv if isinstance(reads_csv, Path) else bytes(reads_csv),
                         scene, warnings)
    known = {t.epc for t in scene.tags}
    stray = sorted(set(reads.epcs) - known)
    if stray:
        warnings.append(f"{folder / 'reads.csv'}: {len(stray)} EPCs not in capture.json tags "
                        f"ignored ({', '.join(stray[:3])}{', ...' if len(stray) > 3 else ''})")
    motion = ({} if motion_csv is None
              else _parse_motion(folder / "motion.csv", bytes(motion_csv), scene, warnings))
    return Capture(scene=scene, reads=reads, motion=motion, path=folder, warnings=warnings)


def read_capture(path: str | Path) -> Capture:
    """Load and validate a capture folder; raises `CaptureError` on any bad field."""
    folder = Path(path)
    if not folder.is_dir():
        raise CaptureError(folder, "not a capture folder (expected capture.json and reads.csv)")
    file = folder / "capture.json"
    if not file.exists():
        inside = sorted(p.name for p in folder.iterdir() if (p / "capture.json").is_file())
        hint = f"; captures in this folder: {', '.join(inside)}" if inside else ""
        raise CaptureError(file, f"file not found: {folder} is not a capture folder{hint}")
    capture_json = _read_bytes(file)
    reads, motion = folder / "reads.csv", folder / "motion.csv"
    if reads.exists():
        _check_readable(reads)  # (as reading it whole would, before capture.json is parsed)
    return parse_capture(capture_json, reads if reads.exists() else None,
                         _read_bytes(motion) if motion.exists() else None, folder)


def _check_readable(file: Path) -> None:
    """`_read_bytes`' errors for a file that will be streamed."""
    with _reading(file), open(file, "rb"):
        pass
