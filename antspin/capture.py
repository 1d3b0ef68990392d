"""Captures on disk: ``capture.json`` + ``reads.csv`` (+ ``motion.csv``).

The format is specified in ``shared/spec/capture-format.md`` (version 1). The reader
validates everything and fails with one `CaptureError` naming file, line and field; it
keeps unknown JSON keys (in ``extra``) and ignores them. The writer appends and flushes
reads as they arrive, so a spin cut short still leaves a valid capture.
"""

from __future__ import annotations

import csv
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
from .scene import Antenna, Plane, Room, Scene, Shelf, Spin, Tag

FORMAT = "antspin-capture"
VERSION = 1
READS_HEADER = ("t", "antenna", "epc", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz")
MOTION_HEADER = ("t", "antenna", "azimuth_deg")
_HEX_ANY_CASE = re.compile(r"[0-9A-Fa-f]+")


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

_JSON_WS = re.compile(r"[ \t\n\r]*")
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.S)
_JSON_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[\[{\]}]', re.S)
MAX_JSON_DEPTH = 100  # objects and arrays nested deeper than this are refused
_SHOW = 60  # characters of a bad value quoted in a message


def _cut(text: str, n: int = _SHOW) -> str:
    return text if len(text) <= n else text[:n - 4] + " ..."


def _show(value: Any) -> str:
    """``repr`` of a bad value, cut short so that a message stays one readable line."""
    return _cut(repr(value))


# Skips JSON values at C speed, converting no number (none can fail, however long).
_SKIPPER = json.JSONDecoder(parse_int=lambda s: 0, parse_float=lambda s: 0.0,
                            parse_constant=lambda s: 0.0)


def _json_offset(text: str, path: tuple) -> int:
    """Offset in a JSON text of the value at ``path``, or at its longest prefix there is.

    Walks down ``path`` only, skipping the values beside it (for a duplicate key, the
    last one counts, as for `json.loads`). A text that is not JSON gives what was found.
    """

    def skip(i: int) -> int:
        return _JSON_WS.match(text, i).end()

    best = i = skip(0)
    try:
        for key in path:
            found = None
            if text[i] == "{" and isinstance(key, str):
                i = skip(i + 1)
                while text[i] != "}":
                    name, i = scanstring(text, i + 1)
                    i = skip(skip(i) + 1)  # past ':'
                    if name == key:
                        found = i
                    i = skip(_SKIPPER.raw_decode(text, i)[1])
                    if text[i] == ",":
                        i = skip(i + 1)
            elif text[i] == "[" and isinstance(key, int):
                i, n = skip(i + 1), 0
                while text[i] != "]":
                    if n == key:
                        found = i
                        break
                    i = skip(_SKIPPER.raw_decode(text, i)[1])
                    n += 1
                    if text[i] == ",":
                        i = skip(i + 1)
            if found is None:
                break
            best = i = found
    except (ValueError, IndexError, RecursionError):
        pass  # not JSON after all: the enclosing value found so far
    return best


_PLAIN_KEY = re.compile(r"[^.\[\]\s\"']+")


def _path_str(path: tuple) -> str:
    """``tags[3].position``; a key that is empty or holds '.', '[', spaces...: ``["a.b"]``."""
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        elif _PLAIN_KEY.fullmatch(p) and p.isprintable() and len(p) <= 40:
            out += f".{p}" if out else p
        else:  # (a very long key is cut short: the field names it for a reader)
            out += f"[{json.dumps(p if len(p) <= 40 else p[:36] + '...')}]"
    return out


class _JsonFields:
    """Typed access to capture.json fields, raising `CaptureError` with the field's line.

    ``text`` is the JSON text ``doc`` was parsed from; without it (a document built in
    Python) the lines are those of ``json.dumps(doc, indent=1)``.
    """

    def __init__(self, file: Path, text: str | None, doc: Any = None):
        self.file, self.text, self.doc = file, text, doc

    def line(self, path: tuple) -> int:
        """The line of the value at ``path``, or of its nearest enclosing value."""
        if self.text is None:
            try:
                self.text = json.dumps(self.doc, indent=1)
            except (TypeError, ValueError, RecursionError):
                self.text = ""
        return self.text.count("\n", 0, _json_offset(self.text, path)) + 1

    def fail(self, path: tuple, message: str):
        raise CaptureError(self.file, message, line=self.line(path), field=_path_str(path) or None)

    def number(self, value: Any, path: tuple, message: str) -> float:
        """``value`` as a finite float (not a bool, not a string), else fail."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(path, message)
        try:
            x = float(value)
        except OverflowError:  # an int beyond float range
            x = math.inf
        if not math.isfinite(x):
            self.fail(path, message)
        return x

    def get(self, obj: dict, path: tuple, key: str, kind: str, default: Any = ...):
        if not isinstance(obj, dict):
            self.fail(path, f"expected an object, got {_show(obj)}")
        if key not in obj or obj[key] is None:
            if default is ...:
                self.fail((*path, key), f"missing required field '{key}'")
            return default
        value, p = obj[key], (*path, key)
        if kind == "str":
            if not isinstance(value, str) or not value:
                self.fail(p, f"expected a non-empty string, got {_show(value)}")
            return value
        if kind == "num":
            return self.number(value, p, f"expected a number, got {_show(value)}")
        if kind == "vec3":
            message = f"expected [x, y, z] in metres, got {_show(value)}"
            if not isinstance(value, list) or len(value) != 3:
                self.fail(p, message)
            return np.array([self.number(v, p, message) for v in value], dtype=float)
        if kind == "list":
            if not isinstance(value, list):
                self.fail(p, f"expected a list, got {type(value).__name__}")
            return value
        if kind == "obj":
            if not isinstance(value, dict):
                self.fail(p, f"expected an object, got {_show(value)}")
            return value
        raise AssertionError(kind)


class _Unrepresentable:
    """A JSON number the reader refuses: NaN, Infinity or beyond the range of a float."""

    __slots__ = ("token",)

    def __init__(self, token: str):
        self.token = token


def _first_path(doc: Any, match) -> tuple[tuple, Any] | None:
    """The path and value of the first value (in document order) ``match`` is true of."""
    stack: list[tuple[tuple, Any]] = [((), doc)]
    while stack:
        path, v = stack.pop()
        if match(v):
            return path, v
        if isinstance(v, dict):
            stack.extend(((*path, k), x) for k, x in reversed(list(v.items())))
        elif isinstance(v, list):
            stack.extend(((*path, k), x) for k, x in reversed(list(enumerate(v))))
    return None


def _check_json_depth(file: Path, text: str) -> None:
    """Refuse nesting deeper than `MAX_JSON_DEPTH` (Python's parser would recurse)."""
    if text.count("[") + text.count("{") <= MAX_JSON_DEPTH:
        return
    brackets = np.frombuffer(_JSON_STRING.sub('""', text).encode("utf-8", "surrogatepass"),
                             dtype=np.uint8)
    step = ((brackets == 91) | (brackets == 123)).astype(np.int32) - (
        (brackets == 93) | (brackets == 125))
    if not step.size or np.cumsum(step).max() <= MAX_JSON_DEPTH:
        return
    depth = 0
    for m in _JSON_TOKEN.finditer(text):
        c = m.group()[0]
        depth += 1 if c in "[{" else -1 if c in "]}" else 0
        if depth > MAX_JSON_DEPTH:
            raise CaptureError(file, f"invalid JSON: nested deeper than {MAX_JSON_DEPTH} levels",
                               line=text.count("\n", 0, m.start()) + 1)


def _json_document(file: Path, data: bytes | str) -> tuple[Any, str]:
    """Parse the text of a ``capture.json``-shaped file (bytes: UTF-8, a BOM is fine).

    Strict JSON: NaN, Infinity and numbers beyond a float's range are refused, naming the
    field, so whatever is read can be written back as JSON.
    """
    if isinstance(data, bytes | bytearray | memoryview):
        data = bytes(data)
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise CaptureError(file, f"not UTF-8 text ({e.reason})",
                               line=data.count(b"\n", 0, e.start) + 1) from None
    else:
        text = data.removeprefix("\ufeff")
    _check_json_depth(file, text)
    refused: list[str] = []

    def refuse(token: str) -> _Unrepresentable:
        refused.append(token)
        return _Unrepresentable(token)

    def parse_float(token: str) -> float | _Unrepresentable:
        x = float(token)
        return x if math.isfinite(x) else refuse(token)

    def parse_int(token: str) -> int | _Unrepresentable:
        return int(token) if len(token) <= 300 else refuse(token)  # 1e300 < max float

    try:
        doc = json.loads(text, parse_float=parse_float, parse_int=parse_int, parse_constant=refuse)
    except json.JSONDecodeError as e:
        raise CaptureError(file, f"invalid JSON: {e.msg} (column {e.colno})", line=e.lineno) from None
    except RecursionError:  # not reached below MAX_JSON_DEPTH; kept as a guard
        raise CaptureError(file, "invalid JSON: nested too deeply") from None
    found = _first_path(doc, lambda v: isinstance(v, _Unrepresentable)) if refused else None
    if found is not None:  # (None: a duplicate key replaced every refused value)
        path, bad = found
        token = bad.token if len(bad.token) <= 24 else bad.token[:20] + "..."
        if not path:
            _JsonFields(file, text).fail(path, f"expected a JSON object at the top level, got {token}")
        _JsonFields(file, text).fail(path, f"{token} is not a finite number (JSON has no NaN "
                                     "or infinity, and numbers must fit a 64-bit float)")
    return doc, text


_ANTENNA_KEYS = {"id", "port", "position", "tilt_deg", "arm_m", "gain_dbi", "beamwidth_deg"}
_SPIN_KEYS = {"id", "antenna", "t_start", "t_end", "start_azimuth_deg", "sweep_deg", "direction"}
_TAG_KEYS = {"epc", "role", "position", "plane"}
_PLANE_KEYS = {"id", "point", "normal"}
_SHELF_KEYS = {"id", "center", "size", "yaw_deg", "layers_z"}
_ROOM_KEYS = {"min", "max"}
_TOP_KEYS = {"format", "version", "created", "source", "antennas", "spins", "tags", "planes",
             "shelves", "room"}


def _extra(obj: dict, known: set[str]) -> dict:
    return {k: v for k, v in obj.items() if k not in known}


def scene_from_json(doc: Any, file: str | Path = "capture.json", text: str | None = None,
                    require_format: bool = True) -> Scene:
    """Validate a parsed ``capture.json`` (or a scene file) and build the `Scene`."""
    file = Path(file)
    f = _JsonFields(file, text, doc)
    if not isinstance(doc, dict):
        f.fail((), f"expected a JSON object at the top level, got {type(doc).__name__}")
    if require_format:
        fmt = f.get(doc, (), "format", "str")
        if fmt != FORMAT:
            f.fail(("format",), f"expected '{FORMAT}', got {_show(fmt)}")
        version = f.get(doc, (), "version", "num")
        if version < 1 or version != int(version):
            f.fail(("version",), f"expected a whole version number >= 1, got {_show(doc['version'])}")

    antennas: list[Antenna] = []
    for i, a in enumerate(f.get(doc, (), "antennas", "list")):
        p = ("antennas", i)
        aid = f.get(a, p, "id", "str")
        if aid != aid.strip() or not aid.isprintable() or "," in aid or '"' in aid:
            f.fail((*p, "id"), f"antenna id {_show(aid)} cannot be written in reads.csv (no "
                   "commas, quotes, control characters or spaces around it)")
        if any(x.id == aid for x in antennas):
            f.fail((*p, "id"), f"duplicate antenna id {_show(aid)}")
        bw = f.get(a, p, "beamwidth_deg", "num", None)
        port = a.get("port")
        if port is not None and (isinstance(port, bool) or not isinstance(port, int)):
            f.fail((*p, "port"), f"expected a whole number, got {_show(port)}")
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
            f.fail((*p, "id"), f"duplicate spin id {_show(sid)}")
        ant = f.get(s, p, "antenna", "str")
        if ant not in antenna_ids:
            f.fail((*p, "antenna"), f"unknown antenna id {_show(ant)} (antennas: "
                   f"{_show(sorted(antenna_ids))})")
        t0, t1 = f.get(s, p, "t_start", "num"), f.get(s, p, "t_end", "num")
        if not t1 > t0:
            f.fail((*p, "t_end"), f"t_end ({t1}) must be after t_start ({t0})")
        if not math.isfinite(t1 - t0):
            f.fail((*p, "t_end"), f"the spin from {t0} to {t1} s is too long to time")
        sweep = f.get(s, p, "sweep_deg", "num", 360.0)
        if not 0 < sweep <= 360:
            f.fail((*p, "sweep_deg"), f"expected 0 < sweep_deg <= 360, got {sweep}")
        direction = f.get(s, p, "direction", "str", "ccw")
        if direction not in ("ccw", "cw"):
            f.fail((*p, "direction"), f"expected 'ccw' or 'cw', got {_show(direction)}")
        spins.append(Spin(
            id=sid, antenna=ant, t_start_s=t0, t_end_s=t1,
            start_azimuth_rad=math.radians(f.get(s, p, "start_azimuth_deg", "num", 0.0)),
            sweep_rad=math.radians(sweep), direction=1 if direction == "ccw" else -1,
            extra=_extra(s, _SPIN_KEYS)))

    planes: list[Plane] = []
    for i, pl in enumerate(f.get(doc, (), "planes", "list", [])):
        p = ("planes", i)
        normal = f.get(pl, p, "normal", "vec3")
        biggest = float(np.max(np.abs(normal)))
        scaled = normal / biggest if biggest > 0 else normal  # huge components: no overflow
        if biggest * float(np.linalg.norm(scaled)) < 1e-12:
            f.fail((*p, "normal"), "the normal must not be zero")
        pid = f.get(pl, p, "id", "str")
        if any(x.id == pid for x in planes):
            f.fail((*p, "id"), f"duplicate plane id {_show(pid)}")
        planes.append(Plane(id=pid, point_m=f.get(pl, p, "point", "vec3"),
                            normal=scaled / np.linalg.norm(scaled), extra=_extra(pl, _PLANE_KEYS)))
    plane_ids = {pl.id for pl in planes}

    tags: list[Tag] = []
    seen: set[str] = set()
    for i, t in enumerate(f.get(doc, (), "tags", "list")):
        p = ("tags", i)
        epc = f.get(t, p, "epc", "str")
        if not _HEX_ANY_CASE.fullmatch(epc):
            f.fail((*p, "epc"), f"EPC must be hexadecimal, got {_show(epc)}")
        epc = epc.upper()
        if epc in seen:
            f.fail((*p, "epc"), f"duplicate tag {epc}")
        seen.add(epc)
        role = f.get(t, p, "role", "str", "target")
        if role not in ("reference", "target"):
            f.fail((*p, "role"), f"expected 'reference' or 'target', got {_show(role)}")
        position = f.get(t, p, "position", "vec3", None)
        if role == "reference" and position is None:
            f.fail((*p, "position"), f"reference tag {epc} has no position")
        plane = f.get(t, p, "plane", "str", None)
        if plane is not None and plane not in plane_ids:
            f.fail((*p, "plane"), f"unknown plane {_show(plane)} (planes: {_show(sorted(plane_ids))})")
        tags.append(Tag(epc=epc, role=role, position_m=position, plane=plane,
                        extra=_extra(t, _TAG_KEYS)))

    shelves: list[Shelf] = []
    for i, sh in enumerate(f.get(doc, (), "shelves", "list", [])):
        p = ("shelves", i)
        layers = f.get(sh, p, "layers_z", "list", [])
        message = f"expected a list of heights in metres, got {_show(layers)}"
        layers_z = tuple(f.number(z, (*p, "layers_z"), message) for z in layers)
        sid = f.get(sh, p, "id", "str")
        if any(x.id == sid for x in shelves):
            f.fail((*p, "id"), f"duplicate shelf id {_show(sid)}")
        shelves.append(Shelf(
            id=sid, center_m=f.get(sh, p, "center", "vec3"),
            size_m=f.get(sh, p, "size", "vec3"),
            yaw_rad=math.radians(f.get(sh, p, "yaw_deg", "num", 0.0)),
            layers_z_m=layers_z, extra=_extra(sh, _SHELF_KEYS)))

    room = None
    if doc.get("room") is not None:  # an ANTspin addition: the room as a box, floor at min z
        r = f.get(doc, (), "room", "obj")
        lo, hi = f.get(r, ("room",), "min", "vec3"), f.get(r, ("room",), "max", "vec3")
        if not np.all(hi > lo):
            f.fail(("room", "max"), f"every coordinate of max ({_show(_vec(hi))}) must exceed min's "
                   f"({_show(_vec(lo))})")
        room = Room(min_m=lo, max_m=hi, extra=_extra(r, _ROOM_KEYS))

    source = doc.get("source") if isinstance(doc.get("source"), dict) else {}
    return Scene(antennas=antennas, spins=spins, tags=tags, planes=planes, shelves=shelves,
                 source=source, created=doc.get("created"), extra=_extra(doc, _TOP_KEYS), room=room)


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
            "sweep_deg": round(math.degrees(s.sweep_rad), 6) or math.degrees(s.sweep_rad),  # (> 0)
            "direction": "ccw" if s.direction > 0 else "cw", **s.extra} for s in scene.spins],
        "tags": [drop_none({"epc": t.epc, "role": t.role, "plane": t.plane,
                            "position": _vec(t.position_m), **t.extra}) for t in scene.tags],
        "planes": [{"id": p.id, "point": _vec(p.point_m), "normal": _vec(p.normal), **p.extra}
                   for p in scene.planes],
        "shelves": [{"id": s.id, "center": _vec(s.center_m), "size": _vec(s.size_m),
                     "yaw_deg": round(math.degrees(s.yaw_rad), 6), "layers_z": list(s.layers_z_m),
                     **s.extra} for s in scene.shelves],
    }
    if scene.room is not None:
        doc["room"] = {"min": _vec(scene.room.min_m), "max": _vec(scene.room.max_m), **scene.room.extra}
    doc.update(scene.extra)
    return doc


# ---------------------------------------------------------------------------- reading

# What counts as a number in reads.csv and motion.csv (what pandas' C parser reads, less
# its true/false): decimal, optional exponent, spaces around; inf is read, then refused.
_NUMBER_RE = (r"[ \t\x0b\x0c]*(?:[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
              r"|[+-]?inf(?:inity)?)[ \t\x0b\x0c]*")
_NUMBER = re.compile(_NUMBER_RE, re.ASCII | re.IGNORECASE)
_NUMBER_LINES = re.compile(rf"(?:(?:{_NUMBER_RE})\n)*(?:{_NUMBER_RE})", re.ASCII | re.IGNORECASE)


def _check_field_counts(file: Path, data: np.ndarray, n_fields: int) -> int | None:
    """Every line must have the header's number of fields (pandas would pad short rows).

    Vectorised over the bytes: commas counted between newlines. A last line with too
    few fields and no newline is what a crash mid-write leaves: it is dropped (the
    caller warns), so a capture cut short stays readable. Returns the number of data
    rows to read when the last line is dropped, else None.
    """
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


def _check_text(file: Path, data: bytes) -> None:
    """UTF-8, one row per line: a carriage return only as part of a CRLF line end."""
    if not data.isascii():
        try:
            data.decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise CaptureError(file, f"not UTF-8 text ({e.reason})",
                               line=data.count(b"\n", 0, e.start) + 1) from None
    if b"\r" in data and data.count(b"\r") != data.count(b"\r\n"):
        i = data.find(b"\r")
        while data[i + 1:i + 2] == b"\n":
            i = data.find(b"\r", i + 1)
        if i < len(data) - 1:  # (a lone CR at the very end: a CRLF cut short, harmless)
            raise CaptureError(file, "a carriage return (\\r) inside a line: rows end with "
                               "LF or CRLF", line=data.count(b"\n", 0, i) + 1)


def _strict_numbers(file: Path, values: np.ndarray, name: str) -> np.ndarray:
    """A text column as floats, empty fields NaN; the first field not a number fails."""
    present = ~pd.isna(values)
    out = np.full(values.size, np.nan)
    if present.any():
        text = values[present]
        if _NUMBER_LINES.fullmatch("\n".join(text)) is None:  # (no field holds a newline)
            first = next(i for i, v in enumerate(text) if _NUMBER.fullmatch(v) is None)
            k = int(np.flatnonzero(present)[first])
            raise CaptureError(file, f"{_show(values[k])} is not a number", line=k + 2, field=name)
        out[present] = text.astype(float)
    return out


# Up to this many bytes, fields are split in Python: pandas costs a millisecond a call,
# more than it saves on a short file. Both give the same table (a property test checks).
PYTHON_CSV_BYTES = 32_000


def _python_columns(data: bytes, end: int, n_fields: int, nrows: int | None) -> list[np.ndarray]:
    """The fields below the header line, column by column (text; NaN where empty)."""
    lines = data[end + 1:].decode("utf-8").split("\n")
    if lines[-1] == "":
        lines.pop()  # (the last line's end)
    if nrows is not None:
        lines = lines[:nrows]
    blank = [np.nan] * n_fields
    rows = []
    for line in lines:
        if line.endswith("\r"):
            line = line[:-1]
        rows.append([f if f else np.nan for f in line.split(",")] if line else blank)
    out = np.empty((len(rows), n_fields), dtype=object)
    out[:] = rows
    return list(out.T)


def _pandas_columns(data: bytes, end: int, n_fields: int, nrows: int | None,
                    is_numeric: list[bool]) -> tuple[list[np.ndarray], bool]:
    """The columns, numbers parsed in C where every one is a number; else all as text."""
    kwargs = dict(header=None, names=list(range(n_fields)), skiprows=1,  # (names: a blank
                  skip_blank_lines=False, keep_default_na=False,          # line 2 is a row)
                  na_values=[""], engine="c", nrows=nrows, encoding="utf-8-sig",
                  quoting=csv.QUOTE_NONE)
    # pandas reads true or false (any case, as a whole field) as 1 or 0 in a float column
    maybe_bool = any(data.find(c, end) >= 0 for c in (b"u", b"U", b"l", b"L"))
    if maybe_bool:
        lowered = data[end:].lower()
        maybe_bool = b"true" in lowered or b"false" in lowered
    if not maybe_bool:
        dtype = {k: (np.float64 if num else np.object_) for k, num in enumerate(is_numeric)}
        try:
            df = pd.read_csv(io.BytesIO(data), dtype=dtype, **kwargs)
            return [df[k].to_numpy() for k in range(n_fields)], True
        except (ValueError, TypeError):  # a field that is not a number: read it as text
            pass
    df = pd.read_csv(io.BytesIO(data), dtype=np.object_, **kwargs)
    return [df[k].to_numpy(dtype=object) for k in range(n_fields)], False


def _csv_table(file: Path, data: bytes, header: tuple[str, ...], numeric: tuple[str, ...],
               warnings: list[str], python_bytes: int | None = None) -> dict[str, np.ndarray]:
    """Parse a CSV whose first line names the columns: its columns by name, numeric ones
    float64 (NaN where empty), the others object arrays of str (NaN where empty).

    One row per line, no quoting (the format has none: a quote is a character of its
    field). Numbers are what `_NUMBER` matches. A long file is parsed by pandas, in C; if
    a field is not a number, its text is read again and the first bad field named.
    """
    _check_text(file, data)
    end = data.find(b"\n")
    first = data[: end if end >= 0 else len(data)].decode("utf-8-sig").rstrip("\r")
    columns = [c.strip() for c in first.split(",")]
    for name in header:
        if name not in columns:
            raise CaptureError(file, f"missing column '{name}' (header: {_show(first)})", line=1,
                               field=name)
    for k, name in enumerate(columns):
        if name in columns[:k]:
            raise CaptureError(file, f"column {_show(name)} appears twice (header: {_show(first)})",
                               line=1, field=name)
    nrows = _check_field_counts(file, np.frombuffer(data, dtype=np.uint8), len(columns))
    if nrows is not None:
        warnings.append(f"{file}: the last line is incomplete (cut short mid-write); ignored")
    is_numeric = [c in numeric for c in columns]
    if end < 0 or end == len(data) - 1 or nrows == 0:  # the header alone
        return {c: np.empty(0, dtype=float if num else object)
                for c, num in zip(columns, is_numeric, strict=True)}
    if len(data) <= (PYTHON_CSV_BYTES if python_bytes is None else python_bytes):
        cols, parsed = _python_columns(data, end, len(columns), nrows), False
    else:
        cols, parsed = _pandas_columns(data, end, len(columns), nrows, is_numeric)
    if not parsed:
        cols = [_strict_numbers(file, col, c) if num else col
                for col, c, num in zip(cols, columns, is_numeric, strict=True)]
    # Blank lines at the very end are harmless; anywhere else they are reported below.
    last = cols[0].size
    while last and all(isinstance(col[last - 1], float) and math.isnan(col[last - 1])
                       for col in cols):
        last -= 1
    return {c: col[:last] for c, col in zip(columns, cols, strict=True)}


def _require(file: Path, df: dict[str, np.ndarray], name: str, what: str) -> np.ndarray:
    col = df[name]
    missing = pd.isna(col) if col.dtype == object else np.isnan(col)
    if missing.any():
        raise CaptureError(file, f"empty {what}", line=int(np.argmax(missing)) + 2, field=name)
    return col


def _finite(file: Path, df: dict[str, np.ndarray], names: tuple[str, ...]) -> None:
    """Numbers must be finite (empty fields, NaN, are checked by `_require` where needed)."""
    for name in names:
        col = df[name]
        bad = np.isinf(col)
        if bad.any():
            k = int(np.argmax(bad))
            raise CaptureError(file, f"{col[k]} is not a finite number", line=k + 2, field=name)


def _codes(file: Path, df: dict[str, np.ndarray], name: str, known: tuple[str, ...] | None,
           what: str, upper: bool = False) -> tuple[np.ndarray, tuple[str, ...]]:
    """Integer codes of a text column; ``known`` lists the allowed values (None: any hex)."""
    codes, uniques = pd.factorize(df[name])
    if codes.size and codes.min() < 0:  # (faster than pd.isna on text)
        raise CaptureError(file, f"empty {what}", line=int(np.argmax(codes < 0)) + 2, field=name)
    values = [str(u).strip() for u in uniques]
    for k, v in enumerate(values):
        ok = (v in known) if known is not None else bool(_HEX_ANY_CASE.fullmatch(v))
        if not ok:
            line = int(np.argmax(codes == k)) + 2
            hint = f" (known: {_show(sorted(known))})" if known is not None else " (expected hexadecimal)"
            raise CaptureError(file, f"unknown {what} {_show(uniques[k])}{hint}", line=line,
                               field=name)
    if upper:
        values = [v.upper() for v in values]
    # Merge codes of values that differ only by case/spacing.
    table, remap = [], np.empty(len(values), dtype=np.int32)
    for k, v in enumerate(values):
        if v not in table:
            table.append(v)
        remap[k] = table.index(v)
    return remap[codes].astype(np.int32), tuple(table)


def _parse_reads(file: Path, data: bytes, scene: Scene, warnings: list[str]) -> Reads:
    numeric = ("t", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz")
    df = _csv_table(file, data, READS_HEADER, numeric, warnings)
    extra = [c for c in df if c not in READS_HEADER]
    if extra:
        warnings.append(f"{file}: ignoring unknown columns {extra}")
    antenna_ids = tuple(a.id for a in scene.antennas)
    t = _require(file, df, "t", "time").astype(float)
    rssi = _require(file, df, "rssi_dbm", "RSSI").astype(float)
    antenna, antenna_table = _codes(file, df, "antenna", antenna_ids, "antenna id")
    epc, epcs = _codes(file, df, "epc", None, "EPC", upper=True)
    _finite(file, df, numeric)
    phase = df["phase_rad"] % (2 * np.pi)
    phase[phase == 2 * np.pi] = 0.0  # (-1e-20 % 2 pi rounds to 2 pi: [0, 2 pi) it is)
    doppler, channel = df["doppler_hz"], df["channel_mhz"]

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

    order = np.argsort(t, kind="stable")
    if np.any(np.diff(t) < 0):
        n = int(np.sum(np.diff(t) < 0))
        warnings.append(f"{file}: {n} rows out of time order; sorted by t")
    else:
        order = slice(None)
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


def _read_bytes(file: Path) -> bytes:
    try:
        return file.read_bytes()
    except FileNotFoundError:
        raise CaptureError(file, "file not found") from None
    except OSError as e:  # a folder, no permission, ...
        raise CaptureError(file, f"cannot read ({e.strerror or e})") from None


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


def parse_capture(capture_json: bytes | str, reads_csv: bytes | None,
                  motion_csv: bytes | None = None, folder: str | Path = ".") -> Capture:
    """A capture from the contents of its files (``None``: the file is absent).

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
    reads = _parse_reads(folder / "reads.csv", bytes(reads_csv), scene, warnings)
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
    return parse_capture(capture_json, _read_bytes(reads) if reads.exists() else None,
                         _read_bytes(motion) if motion.exists() else None, folder)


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


__all__ = ["Capture", "CaptureError", "CaptureWriter", "parse_capture", "parse_scene",
           "read_capture", "read_scene", "scene_from_json", "scene_to_json", "write_capture"]
