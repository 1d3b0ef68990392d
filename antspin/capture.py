"""Captures on disk: ``capture.json`` + ``reads.csv`` (+ ``motion.csv``).

The format is specified in ``shared/spec/capture-format.md`` (version 1). The reader
validates everything and fails with one `CaptureError` naming file, line and field; it
keeps unknown JSON keys (in ``extra``) and ignores them. The writer appends and flushes
reads as they arrive, so a spin cut short still leaves a valid capture.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from json.decoder import scanstring
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import __version__
from .reads import Read, Reads
from .rotation import Rotation
from .scene import Antenna, Plane, Scene, Shelf, Spin, Tag

FORMAT = "antspin-capture"
VERSION = 1
READS_HEADER = ("t", "antenna", "epc", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz")
MOTION_HEADER = ("t", "antenna", "azimuth_deg")
_HEX = re.compile(r"^[0-9A-F]+$")


class CaptureError(ValueError):
    """A capture that cannot be read; the message names the file, line and field."""

    def __init__(self, file: str | Path, message: str, line: int | None = None,
                 field: str | None = None):
        self.file, self.line, self.field, self.reason = str(file), line, field, message
        where = self.file + (f" line {line}" if line else "") + (f", field {field}" if field else "")
        super().__init__(f"{where}: {message}")


@dataclass
class Capture:
    """A scene with the reads (and turntable reports) of its spins."""

    scene: Scene
    reads: Reads
    motion: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    path: Path | None = None
    warnings: list[str] = field(default_factory=list)

    def rotation(self, spin: Spin) -> Rotation:
        """The spin's azimuth over time, from motion.csv where its antenna has reports."""
        if spin.antenna in self.motion:
            t, az = self.motion[spin.antenna]
            inside = (t >= spin.t_start_s - 1.0) & (t <= spin.t_end_s + 1.0)
            return Rotation.from_motion(spin, t[inside], az[inside])
        return Rotation.nominal(spin)


# ---------------------------------------------------------------------------- JSON <-> Scene


def _json_positions(text: str) -> dict[tuple, int]:
    """Offsets of every value in a JSON text by its path, to name the line of a bad field."""
    decoder = json.JSONDecoder()
    pos: dict[tuple, int] = {}
    ws = re.compile(r"\s*")

    def skip(i: int) -> int:
        return ws.match(text, i).end()

    def walk(i: int, path: tuple) -> int:
        i = skip(i)
        pos[path] = i
        if text[i] == "{":
            i = skip(i + 1)
            while text[i] != "}":
                key, i = scanstring(text, i + 1)
                i = skip(skip(i) + 1)  # past ':'
                i = skip(walk(i, (*path, key)))
                if text[i] == ",":
                    i = skip(i + 1)
            return i + 1
        if text[i] == "[":
            i, n = skip(i + 1), 0
            while text[i] != "]":
                i = skip(walk(i, (*path, n)))
                n += 1
                if text[i] == ",":
                    i = skip(i + 1)
            return i + 1
        return decoder.raw_decode(text, i)[1]

    walk(0, ())
    return pos


def _path_str(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


class _JsonFields:
    """Typed access to capture.json fields, raising `CaptureError` with the field's line."""

    def __init__(self, file: Path, text: str):
        self.file, self.text = file, text
        self._positions: dict[tuple, int] | None = None

    def fail(self, path: tuple, message: str):
        if self._positions is None:
            self._positions = _json_positions(self.text)
        line = None
        for k in range(len(path), -1, -1):  # nearest enclosing value that exists
            if path[:k] in self._positions:
                line = self.text.count("\n", 0, self._positions[path[:k]]) + 1
                break
        raise CaptureError(self.file, message, line=line, field=_path_str(path) or None)

    def get(self, obj: dict, path: tuple, key: str, kind: str, default: Any = ...):
        if not isinstance(obj, dict):
            self.fail(path, "expected an object")
        if key not in obj or obj[key] is None:
            if default is ...:
                self.fail((*path, key), f"missing required field '{key}'")
            return default
        value, p = obj[key], (*path, key)
        if kind == "str":
            if not isinstance(value, str) or not value:
                self.fail(p, f"expected a non-empty string, got {value!r}")
            return value
        if kind == "num":
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                self.fail(p, f"expected a number, got {value!r}")
            return float(value)
        if kind == "vec3":
            if (not isinstance(value, list) or len(value) != 3
                    or not all(isinstance(v, int | float) and not isinstance(v, bool)
                               and math.isfinite(v) for v in value)):
                self.fail(p, f"expected [x, y, z] in metres, got {value!r}")
            return np.array(value, dtype=float)
        if kind == "list":
            if not isinstance(value, list):
                self.fail(p, f"expected a list, got {type(value).__name__}")
            return value
        raise AssertionError(kind)


_ANTENNA_KEYS = {"id", "port", "position", "tilt_deg", "arm_m", "gain_dbi", "beamwidth_deg"}
_SPIN_KEYS = {"id", "antenna", "t_start", "t_end", "start_azimuth_deg", "sweep_deg", "direction"}
_TAG_KEYS = {"epc", "role", "position", "plane"}
_PLANE_KEYS = {"id", "point", "normal"}
_SHELF_KEYS = {"id", "center", "size", "yaw_deg", "layers_z"}
_TOP_KEYS = {"format", "version", "created", "source", "antennas", "spins", "tags", "planes",
             "shelves"}


def _extra(obj: dict, known: set[str]) -> dict:
    return {k: v for k, v in obj.items() if k not in known}


def scene_from_json(doc: Any, file: str | Path = "capture.json", text: str | None = None,
                    require_format: bool = True) -> Scene:
    """Validate a parsed ``capture.json`` (or a scene file) and build the `Scene`."""
    file = Path(file)
    f = _JsonFields(file, text if text is not None else json.dumps(doc, indent=1))
    if not isinstance(doc, dict):
        f.fail((), "expected a JSON object at the top level")
    if require_format:
        fmt = f.get(doc, (), "format", "str")
        if fmt != FORMAT:
            f.fail(("format",), f"expected '{FORMAT}', got {fmt!r}")
        version = f.get(doc, (), "version", "num")
        if version < 1 or version != int(version):
            f.fail(("version",), f"expected a whole version number >= 1, got {doc['version']!r}")

    antennas: list[Antenna] = []
    for i, a in enumerate(f.get(doc, (), "antennas", "list")):
        p = ("antennas", i)
        aid = f.get(a, p, "id", "str")
        if any(x.id == aid for x in antennas):
            f.fail((*p, "id"), f"duplicate antenna id {aid!r}")
        bw = f.get(a, p, "beamwidth_deg", "num", None)
        port = a.get("port")
        if port is not None and (isinstance(port, bool) or not isinstance(port, int)):
            f.fail((*p, "port"), f"expected a whole number, got {port!r}")
        antennas.append(Antenna(
            id=aid, position_m=f.get(a, p, "position", "vec3"), port=port,
            tilt_rad=math.radians(f.get(a, p, "tilt_deg", "num", 0.0)),
            arm_m=f.get(a, p, "arm_m", "num", 0.0),
            gain_dbi=f.get(a, p, "gain_dbi", "num", None),
            beamwidth_rad=None if bw is None else math.radians(bw),
            extra=_extra(a, _ANTENNA_KEYS)))
    if not antennas:
        f.fail(("antennas",), "a capture needs at least one antenna")
    antenna_ids = {a.id for a in antennas}

    spins: list[Spin] = []
    for i, s in enumerate(f.get(doc, (), "spins", "list")):
        p = ("spins", i)
        sid = f.get(s, p, "id", "str")
        if any(x.id == sid for x in spins):
            f.fail((*p, "id"), f"duplicate spin id {sid!r}")
        ant = f.get(s, p, "antenna", "str")
        if ant not in antenna_ids:
            f.fail((*p, "antenna"), f"unknown antenna id {ant!r} (antennas: {sorted(antenna_ids)})")
        t0, t1 = f.get(s, p, "t_start", "num"), f.get(s, p, "t_end", "num")
        if not t1 > t0:
            f.fail((*p, "t_end"), f"t_end ({t1}) must be after t_start ({t0})")
        sweep = f.get(s, p, "sweep_deg", "num", 360.0)
        if not 0 < sweep <= 360:
            f.fail((*p, "sweep_deg"), f"expected 0 < sweep_deg <= 360, got {sweep}")
        direction = f.get(s, p, "direction", "str", "ccw")
        if direction not in ("ccw", "cw"):
            f.fail((*p, "direction"), f"expected 'ccw' or 'cw', got {direction!r}")
        spins.append(Spin(
            id=sid, antenna=ant, t_start_s=t0, t_end_s=t1,
            start_azimuth_rad=math.radians(f.get(s, p, "start_azimuth_deg", "num", 0.0)),
            sweep_rad=math.radians(sweep), direction=1 if direction == "ccw" else -1,
            extra=_extra(s, _SPIN_KEYS)))

    planes: list[Plane] = []
    for i, pl in enumerate(f.get(doc, (), "planes", "list", [])):
        p = ("planes", i)
        normal = f.get(pl, p, "normal", "vec3")
        norm = float(np.linalg.norm(normal))
        if norm < 1e-12:
            f.fail((*p, "normal"), "the normal must not be zero")
        planes.append(Plane(id=f.get(pl, p, "id", "str"), point_m=f.get(pl, p, "point", "vec3"),
                            normal=normal / norm, extra=_extra(pl, _PLANE_KEYS)))
    plane_ids = {pl.id for pl in planes}

    tags: list[Tag] = []
    seen: set[str] = set()
    for i, t in enumerate(f.get(doc, (), "tags", "list")):
        p = ("tags", i)
        epc = f.get(t, p, "epc", "str").upper()
        if not _HEX.match(epc):
            f.fail((*p, "epc"), f"EPC must be hexadecimal, got {t['epc']!r}")
        if epc in seen:
            f.fail((*p, "epc"), f"duplicate tag {epc}")
        seen.add(epc)
        role = f.get(t, p, "role", "str", "target")
        if role not in ("reference", "target"):
            f.fail((*p, "role"), f"expected 'reference' or 'target', got {role!r}")
        position = f.get(t, p, "position", "vec3", None)
        if role == "reference" and position is None:
            f.fail((*p, "position"), f"reference tag {epc} has no position")
        plane = f.get(t, p, "plane", "str", None)
        if plane is not None and plane not in plane_ids:
            f.fail((*p, "plane"), f"unknown plane {plane!r} (planes: {sorted(plane_ids)})")
        tags.append(Tag(epc=epc, role=role, position_m=position, plane=plane,
                        extra=_extra(t, _TAG_KEYS)))

    shelves: list[Shelf] = []
    for i, sh in enumerate(f.get(doc, (), "shelves", "list", [])):
        p = ("shelves", i)
        layers = f.get(sh, p, "layers_z", "list", [])
        if not all(isinstance(z, int | float) and not isinstance(z, bool) for z in layers):
            f.fail((*p, "layers_z"), f"expected a list of heights in metres, got {layers!r}")
        shelves.append(Shelf(
            id=f.get(sh, p, "id", "str"), center_m=f.get(sh, p, "center", "vec3"),
            size_m=f.get(sh, p, "size", "vec3"),
            yaw_rad=math.radians(f.get(sh, p, "yaw_deg", "num", 0.0)),
            layers_z_m=tuple(float(z) for z in layers), extra=_extra(sh, _SHELF_KEYS)))

    source = doc.get("source") if isinstance(doc.get("source"), dict) else {}
    return Scene(antennas=antennas, spins=spins, tags=tags, planes=planes, shelves=shelves,
                 source=source, created=doc.get("created"), extra=_extra(doc, _TOP_KEYS))


def _vec(v: np.ndarray | None) -> list[float] | None:
    return None if v is None else [round(float(x), 6) for x in v]


def scene_to_json(scene: Scene) -> dict:
    """The ``capture.json`` document of a scene (unknown keys it was read with are kept)."""

    def drop_none(d: dict) -> dict:
        return {k: v for k, v in d.items() if v is not None}

    doc = {
        "format": FORMAT, "version": VERSION,
        "created": scene.created or datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "source": {"software": f"antspin {__version__}", **scene.source},
        "antennas": [drop_none({
            "id": a.id, "port": a.port, "position": _vec(a.position_m),
            "tilt_deg": round(math.degrees(a.tilt_rad), 6), "arm_m": a.arm_m,
            "gain_dbi": a.gain_dbi,
            "beamwidth_deg": None if a.beamwidth_rad is None else round(math.degrees(a.beamwidth_rad), 6),
            **a.extra}) for a in scene.antennas],
        "spins": [{
            "id": s.id, "antenna": s.antenna, "t_start": s.t_start_s, "t_end": s.t_end_s,
            "start_azimuth_deg": round(math.degrees(s.start_azimuth_rad), 6),
            "sweep_deg": round(math.degrees(s.sweep_rad), 6),
            "direction": "ccw" if s.direction > 0 else "cw", **s.extra} for s in scene.spins],
        "tags": [drop_none({"epc": t.epc, "role": t.role, "plane": t.plane,
                            "position": _vec(t.position_m), **t.extra}) for t in scene.tags],
        "planes": [{"id": p.id, "point": _vec(p.point_m), "normal": _vec(p.normal), **p.extra}
                   for p in scene.planes],
        "shelves": [{"id": s.id, "center": _vec(s.center_m), "size": _vec(s.size_m),
                     "yaw_deg": round(math.degrees(s.yaw_rad), 6), "layers_z": list(s.layers_z_m),
                     **s.extra} for s in scene.shelves],
    }
    doc.update(scene.extra)
    return doc


# ---------------------------------------------------------------------------- reading


def _check_field_counts(file: Path, n_fields: int) -> int | None:
    """Every line must have the header's number of fields (pandas would pad short rows).

    Vectorised over the bytes: commas counted between newlines. A last line with too
    few fields and no newline is what a crash mid-write leaves: it is dropped (the
    caller warns), so a capture cut short stays readable. Returns the number of data
    rows to read when the last line is dropped, else None.
    """
    data = np.fromfile(file, dtype=np.uint8)
    newlines = np.flatnonzero(data == 10)
    unterminated = bool(data.size) and data[-1] != 10
    ends = np.append(newlines, data.size) if unterminated else newlines
    commas = np.flatnonzero(data == 44)
    per_line = np.diff(np.concatenate([[0], np.searchsorted(commas, ends)]))
    length = np.diff(np.concatenate([[-1], ends]))
    crlf = (length == 2) & (data[np.maximum(ends - 1, 0)] == 13)
    blank = (length <= 1) | crlf  # empty lines, LF or CRLF
    bad = np.flatnonzero((per_line != n_fields - 1) & ~blank)
    if unterminated and bad.size and bad[-1] == ends.size - 1 and per_line[-1] < n_fields - 1:
        bad = bad[:-1]
        if not bad.size:
            return ends.size - 2  # data rows before the truncated line
    if bad.size:
        k = int(bad[0])
        raise CaptureError(file, f"expected {n_fields} fields, found {per_line[k] + 1}",
                           line=k + 1)
    return None


def _csv_table(file: Path, header: tuple[str, ...], numeric: tuple[str, ...],
               warnings: list[str]) -> pd.DataFrame:
    """Parse a CSV whose first line names the columns; numeric columns become float64.

    A fast path parses numbers in C; if any field is not a number, a slow path finds the
    first offending line so that the error can name it.
    """
    try:
        with open(file, encoding="utf-8-sig", newline="") as fh:  # a spreadsheet's BOM is fine
            first = fh.readline().rstrip("\r\n")
    except FileNotFoundError:
        raise CaptureError(file, "file not found") from None
    except UnicodeDecodeError as e:
        raise CaptureError(file, f"not UTF-8 text ({e.reason})") from None
    columns = [c.strip() for c in first.split(",")]
    for name in header:
        if name not in columns:
            raise CaptureError(file, f"missing column '{name}' (header: {first!r})", line=1,
                               field=name)
    nrows = _check_field_counts(file, len(columns))
    if nrows is not None:
        warnings.append(f"{file}: the last line is incomplete (cut short mid-write); ignored")
    text_cols = [c for c in columns if c not in numeric]
    kwargs = dict(skip_blank_lines=False, keep_default_na=False, na_values=[""], engine="c",
                  nrows=nrows, encoding="utf-8-sig")
    # names as the header spells them (pandas keeps spaces around them; the check strips them)
    raw_names = first.split(",")
    strip = {raw: raw.strip() for raw in raw_names}
    kwargs["dtype"] = {raw: (str if strip[raw] in text_cols else "float64") for raw in raw_names}
    try:
        df = pd.read_csv(file, **kwargs).rename(columns=strip)
    except pd.errors.ParserError as e:
        m = re.search(r"line (\d+)", str(e))
        raise CaptureError(file, f"wrong number of fields ({e})".replace("\n", " "),
                           line=int(m.group(1)) if m else None) from None
    except (ValueError, TypeError):
        kwargs["dtype"] = str
        df = pd.read_csv(file, **kwargs).rename(columns=strip)
        for name in numeric:
            raw = df[name]
            num = pd.to_numeric(raw, errors="coerce")
            bad = np.flatnonzero(num.isna().to_numpy() & raw.notna().to_numpy())
            if bad.size:
                raise CaptureError(file, f"{raw.iloc[bad[0]]!r} is not a number",
                                   line=int(bad[0]) + 2, field=name) from None
        raise
    # Blank lines at the very end are harmless; anywhere else they are reported below.
    empty_rows = df.isna().all(axis=1).to_numpy()
    if empty_rows.any():
        last = len(df) - np.argmin(empty_rows[::-1]) if not empty_rows.all() else 0
        df = df.iloc[:last]
    return df


def _require(file: Path, df: pd.DataFrame, name: str, what: str) -> np.ndarray:
    col = df[name].to_numpy()
    missing = pd.isna(col) if col.dtype == object else np.isnan(col)
    if missing.any():
        raise CaptureError(file, f"empty {what}", line=int(np.argmax(missing)) + 2, field=name)
    return col


def _codes(file: Path, df: pd.DataFrame, name: str, known: tuple[str, ...] | None,
           what: str, upper: bool = False) -> tuple[np.ndarray, tuple[str, ...]]:
    """Integer codes of a text column; ``known`` lists the allowed values (None: any hex)."""
    raw = _require(file, df, name, what)
    codes, uniques = pd.factorize(raw)
    values = [str(u).strip() for u in uniques]
    if upper:
        values = [v.upper() for v in values]
    for k, v in enumerate(values):
        ok = (v in known) if known is not None else bool(_HEX.match(v))
        if not ok:
            line = int(np.argmax(codes == k)) + 2
            hint = f" (known: {sorted(known)})" if known is not None else " (expected hexadecimal)"
            raise CaptureError(file, f"unknown {what} {uniques[k]!r}{hint}", line=line, field=name)
    # Merge codes of values that differ only by case/spacing.
    table, remap = [], np.empty(len(values), dtype=np.int32)
    for k, v in enumerate(values):
        if v not in table:
            table.append(v)
        remap[k] = table.index(v)
    return remap[codes].astype(np.int32), tuple(table)


def _read_reads(file: Path, scene: Scene, warnings: list[str]) -> Reads:
    if not file.exists():
        raise CaptureError(file, "file not found (every capture needs reads.csv)")
    df = _csv_table(file, READS_HEADER, ("t", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz"),
                    warnings)
    extra = [c for c in df.columns if c not in READS_HEADER]
    if extra:
        warnings.append(f"{file}: ignoring unknown columns {extra}")
    antenna_ids = tuple(a.id for a in scene.antennas)
    t = _require(file, df, "t", "time").astype(float)
    rssi = _require(file, df, "rssi_dbm", "RSSI").astype(float)
    antenna, antenna_table = _codes(file, df, "antenna", antenna_ids, "antenna id")
    epc, epcs = _codes(file, df, "epc", None, "EPC", upper=True)
    for name, col in (("t", t), ("rssi_dbm", rssi)):
        bad = ~np.isfinite(col)
        if bad.any():
            raise CaptureError(file, f"{col[np.argmax(bad)]} is not a finite number",
                               line=int(np.argmax(bad)) + 2, field=name)
    phase = df["phase_rad"].to_numpy(dtype=float) % (2 * np.pi)
    doppler = df["doppler_hz"].to_numpy(dtype=float)
    channel = df["channel_mhz"].to_numpy(dtype=float)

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
                           f"{antenna_table[antenna[k]]!r} ({', '.join(spans)})", line=k + 2, field="t")

    order = np.argsort(t, kind="stable")
    if np.any(np.diff(t) < 0):
        n = int(np.sum(np.diff(t) < 0))
        warnings.append(f"{file}: {n} rows out of time order; sorted by t")
    else:
        order = slice(None)
    return Reads(t[order], antenna[order], epc[order], rssi[order], phase[order], doppler[order],
                 channel[order], antenna_table, epcs)


def _read_motion(file: Path, scene: Scene, warnings: list[str]
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    if not file.exists():
        return {}
    df = _csv_table(file, MOTION_HEADER, ("t", "azimuth_deg"), warnings)
    t = _require(file, df, "t", "time").astype(float)
    az = _require(file, df, "azimuth_deg", "azimuth").astype(float)
    antenna, table = _codes(file, df, "antenna", tuple(a.id for a in scene.antennas), "antenna id")
    return {a: (t[antenna == k], np.radians(az[antenna == k])) for k, a in enumerate(table)}


def read_scene(path: str | Path) -> Scene:
    """A scene from a ``capture.json``-shaped file (reads, if any, are not loaded)."""
    file = Path(path)
    if file.is_dir():
        file = file / "capture.json"
    try:
        text = file.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CaptureError(file, "file not found") from None
    except (UnicodeDecodeError, IsADirectoryError) as e:
        raise CaptureError(file, f"cannot read ({e})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise CaptureError(file, f"invalid JSON: {e.msg} (column {e.colno})", line=e.lineno) from None
    return scene_from_json(doc, file, text, require_format=isinstance(doc, dict) and "format" in doc)


def read_capture(path: str | Path) -> Capture:
    """Load and validate a capture folder; raises `CaptureError` on any bad field."""
    folder = Path(path)
    if not folder.is_dir():
        raise CaptureError(folder, "not a capture folder (expected capture.json and reads.csv)")
    warnings: list[str] = []
    file = folder / "capture.json"
    try:
        text = file.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        inside = sorted(p.name for p in folder.iterdir() if (p / "capture.json").is_file())
        hint = f"; captures in this folder: {', '.join(inside)}" if inside else ""
        raise CaptureError(file, f"file not found: {folder} is not a capture folder{hint}") from None
    except UnicodeDecodeError as e:
        raise CaptureError(file, f"not UTF-8 text ({e.reason})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise CaptureError(file, f"invalid JSON: {e.msg} (column {e.colno})", line=e.lineno) from None
    scene = scene_from_json(doc, file, text)
    if isinstance(doc, dict) and isinstance(doc.get("version"), int) and doc["version"] > VERSION:
        warnings.append(f"{file}: version {doc['version']} is newer than {VERSION}; reading what "
                        "this version knows")
    reads = _read_reads(folder / "reads.csv", scene, warnings)
    known = {t.epc for t in scene.tags}
    stray = sorted(set(reads.epcs) - known)
    if stray:
        warnings.append(f"{folder / 'reads.csv'}: {len(stray)} EPCs not in capture.json tags "
                        f"ignored ({', '.join(stray[:3])}{', ...' if len(stray) > 3 else ''})")
    motion = _read_motion(folder / "motion.csv", scene, warnings)
    return Capture(scene=scene, reads=reads, motion=motion, path=folder, warnings=warnings)


# ---------------------------------------------------------------------------- writing


def _fmt(x: float, digits: int) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _read_row(r: Read) -> str:
    return (f"{r.t_s:.6f},{r.antenna},{r.epc.upper()},{r.rssi_dbm:.2f},{_fmt(r.phase_rad, 6)},"
            f"{_fmt(r.doppler_hz, 3)},{_fmt(r.channel_mhz, 3)}\n")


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
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.scene = scene
        self._fsync = fsync
        _atomic_write(self.folder / "capture.json", json.dumps(scene_to_json(scene), indent=2) + "\n")
        self._reads = open(self.folder / "reads.csv", "w", encoding="utf-8", newline="")
        self._reads.write(",".join(READS_HEADER) + "\n")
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
        self._reads.write(_read_row(read))
        self._seen.add(read.epc.upper())
        self.count += 1
        self._flush()

    def write_many(self, reads: Iterable[Read] | Reads) -> None:
        """Append a batch (single reads, or columns from a simulator) with one flush."""
        if isinstance(reads, Reads):
            buf = io.StringIO()
            frame = pd.DataFrame({
                "t": reads.t_s, "antenna": np.asarray(reads.antenna_ids, dtype=object)[reads.antenna],
                "epc": np.asarray(reads.epcs, dtype=object)[reads.epc], "rssi_dbm": reads.rssi_dbm,
                "phase_rad": reads.phase_rad, "doppler_hz": reads.doppler_hz,
                "channel_mhz": reads.channel_mhz})
            frame.to_csv(buf, header=False, index=False, float_format="%.6f", lineterminator="\n")
            self._reads.write(buf.getvalue())
            self._seen.update(reads.epcs[k] for k in np.unique(reads.epc))
            self.count += len(reads)
        else:
            rows = [_read_row(r) for r in reads]
            self._reads.write("".join(rows))
            self._seen.update(r.epc.upper() for r in reads)
            self.count += len(rows)
        self._flush()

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


__all__ = ["Capture", "CaptureError", "CaptureWriter", "read_capture", "read_scene",
           "scene_from_json", "scene_to_json", "write_capture"]
