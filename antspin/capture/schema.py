"""``capture.json`` <-> `Scene`: the schema checks of the reader and the document the
writer writes (``shared/spec/capture-format.md``; ANTspin's additions are in
``docs/format-extensions.md``). Unknown keys are kept in each object's ``extra``.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..scene import Antenna, Plane, Room, Scene, Shelf, Spin, Tag
from .jsondoc import _JsonFields, _show
from .types import _HEX_ANY_CASE, FORMAT, VERSION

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
        # compared as written (to the micrometre), so that a room read is a room that writes back
        if not np.all(np.array(_vec(hi)) > np.array(_vec(lo))):
            f.fail(("room", "max"), f"every coordinate of max ({_show(_vec(hi))}) must exceed min's "
                   f"({_show(_vec(lo))}) by at least 1 µm")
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
