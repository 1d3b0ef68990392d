"""Property-based tests of every parser of outside input (hypothesis).

The parsers: ``capture.json`` (`read_capture`'s and `read_scene`'s), ``reads.csv``,
``motion.csv`` and scene files (`antspin.sim.load_scene`, with its ``simulation`` object,
reflectors and the tags' ``sim`` objects). Each is fed arbitrary bytes and, mostly, valid
files mutated: fields replaced by wrong types, NaN, huge or negative numbers, nested
objects; lines deleted, duplicated, swapped, truncated; bytes changed; quotes, commas,
BOMs, CRLF, NUL bytes, invalid UTF-8 inserted. Every input must either parse, into
something sane, or raise `CaptureError` naming the file and the line (and the field,
where there is one). Any other exception fails the test with hypothesis' smallest input.

Most inputs go through the in-memory entry points (`parse_capture`, `parse_scene`,
`load_scene_text`, the CSV parsers) and a few thousand through real files. A property
test also checks that the two CSV paths (pandas for long files, Python for short ones)
agree. Runs are reproducible (fixed seeds, no example database); each in-memory test
counts its inputs, asserts at least `MIN_INPUTS`, and the totals per parser are printed
in pytest's summary (tests/conftest.py).
"""

from __future__ import annotations

import itertools
import json
import math
import re
from functools import partial
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from antspin import capture as C
from antspin.capture import CaptureError, parse_capture, parse_scene, read_capture, read_scene
from antspin.sim import SimParams, load_scene
from antspin.sim.channel import build_reflectors
from antspin.sim.inventory import Gen2Timing, HopPlan
from antspin.sim.simulate import _default_axis, load_scene_text

ROOT = Path(__file__).resolve().parents[1]
MIN_INPUTS = 10_000         # inputs per parser, in memory
DIFFERENTIAL = 2_000        # inputs through both CSV paths
ON_DISK = 500               # examples through real files (each a family of inputs)
SCENES = ("paper-2d", "paper-3d", "wang-room", "courier-room")


def _settings(n: int):
    """Reproducible: no example database, a fixed seed (`_explore`) or derandomized."""
    return settings(max_examples=n, deadline=None, derandomize=False, database=None,
                    suppress_health_check=list(HealthCheck), print_blob=False)


# ---------------------------------------------------------------------------- valid inputs


def _lines(path: Path) -> list[bytes]:
    return path.read_bytes().splitlines(keepends=True)


def _capture_bases() -> list[tuple[bytes, bytes, bytes]]:
    """(capture.json, reads.csv, motion.csv) of small valid captures, cut from the samples."""
    out = []
    for name in ("paper-2d", "paper-3d", "wang-room"):
        folder = ROOT / "captures" / f"{name}-sample"
        doc = json.loads((folder / "capture.json").read_text())
        lines = _lines(folder / "reads.csv")
        rows = lines[1:9]
        for a in doc["antennas"][1:]:  # a few reads of the other antennas too
            rows += [r for r in lines[1:] if r.split(b",")[1] == a["id"].encode()][:4]
        rows.sort(key=lambda r: float(r.split(b",")[0]))
        reads = lines[0] + b"".join(rows)
        epcs = {r.split(b",")[2].decode() for r in rows}
        small = dict(doc)
        small["tags"] = [t for t in doc["tags"] if t["role"] == "reference"][:2] + [
            t for t in doc["tags"] if t["epc"] in epcs and t["role"] != "reference"][:2]
        small.pop("simulation_truth", None)
        small.pop("simulation", None)
        motion = "t,antenna,azimuth_deg\n" + "".join(
            f"{s['t_start'] + k * 10:.3f},{s['antenna']},{k * 30.0:.1f}\n"
            for s in doc["spins"] for k in range(3))
        out.append((json.dumps(small, indent=2).encode(), reads, motion.encode()))
    return out


# The full-size capture.json the simulator wrote (slow to mutate: through real files only).
FULL_CAPTURE = ROOT / "captures" / "paper-2d-sample"


def _scene_bases() -> list[bytes]:
    """Scene files: the shipped ones (cut down to a few tags) and one using every feature."""
    out = []
    for name in SCENES:
        doc = json.loads((ROOT / "assets" / "scenes" / f"{name}.json").read_text())
        doc["tags"] = [t for t in doc["tags"] if t.get("role") == "reference"][:2] + \
            [t for t in doc["tags"] if t.get("role") != "reference"][:3]
        out.append(json.dumps(doc, indent=2).encode())
    full = {
        "antennas": [{"id": "A", "position": [0, 0, 1.3], "gain_dbi": 8.0, "beamwidth_deg": 65},
                     {"id": "B", "position": [1.5, 0, 1.3], "arm_m": 0.05, "tilt_deg": -5}],
        "spins": [{"id": "A1", "antenna": "A", "t_start": 1, "t_end": 61, "sweep_deg": 180},
                  {"id": "B1", "antenna": "B", "t_start": 62, "t_end": 122, "direction": "cw"}],
        "planes": [{"id": "front", "point": [0, 0.75, 0], "normal": [0, -1, 0]}],
        "shelves": [{"id": "S1", "center": [0, 0.88, 0.445], "size": [1.5, 0.26, 0.89],
                     "layers_z": [0, 0.3, 0.6, 0.89]}],
        "tags": [{"epc": "E2801160600002000000000A", "role": "reference", "plane": "front",
                  "position": [-0.6, 0.75, 0.9], "sim": {"gain_offset_db": -1.5}},
                 {"epc": "E2801160600002000000000B", "role": "reference",
                  "position": [0.6, 0.75, 0.2], "sim": {"sensitivity_dbm": -20}},
                 {"epc": "E2801160600002000000000C", "plane": "front",
                  "position": [0.1, 0.75, 0.5], "sim": {"axis": [0, 0, 1]}}],
        "simulation": {
            "tx_power_dbm": 27, "channels_mhz": [902.75, 915.25], "hop_order": "sequential",
            "phase_bits": 12, "tag_phase_offsets": False, "motion_report_hz": 2,
            "channel_phase_offsets": "common", "tag_pattern": "isotropic",
            "reflectors": [
                {"type": "plane", "id": "wall", "point": [0, 3, 0], "normal": [0, -1, 0],
                 "gamma": 0.3, "gamma_phase_deg": 170},
                {"type": "rect", "center": [0, -2, 1], "normal": [0, 1, 0], "u": [1, 0, 0],
                 "size": [2, 1]},
                {"type": "shelf", "shelf": "S1", "faces": ["boards", "front", "sides"]}]},
    }
    load_scene_text(json.dumps(full), "check.json")  # (a base must be valid)
    out.append(json.dumps(full, indent=1).encode())
    return out


CAPTURES = _capture_bases()
SCENE_FILES = _scene_bases()
SMALL_SCENES = [parse_scene(cj) for cj, _, _ in CAPTURES]
for _cj, _reads, _motion in CAPTURES:  # the bases are valid, or every mutation is moot
    assert all("not in capture.json tags" in w for w in parse_capture(_cj, _reads, _motion).warnings)
for _scene in SCENE_FILES:
    load_scene_text(_scene)


# ---------------------------------------------------------------------------- mutations

NASTY_TEXT = ["", " ", "  ", "\t", '"', '""', "'", ",", ",,", "\\", "\x00", "\r", "\r\n", "\n",
              "\ufeff", "\u00a0", "\u2028", "\ud7ff", "é", "١٢", "１", "🙂", "nan", "NaN", "-nan",
              "inf", "-inf", "Infinity", "1e999", "-1e999", "1e-999", "1e308", "-0", "0x1F",
              "1_000", "1,5", "1.2.3", "True", "false", "TRUE", "null", "None", "NA", "-",
              "+", ".", "e5", "1e", "9" * 400, "-" + "9" * 400, "1" * 5000, "A", "B", "Z",
              "a", "E280", "e280abc", "E28 0", " E280 ", "ZZZ", "ccw", "cw", "reference",
              "target", "front", "S1", "A1"]
NASTY_BYTES = [b"\xff", b"\xfe", b"\xc3", b"\xc3(", b"\xed\xa0\x80", b"\xf4\x90\x80\x80", b"\x80",
               b"\xef\xbb\xbf", b"\x00", b"\r", b"\r\n", b"\n", b",", b'"', b"'", b"{", b"}",
               b"[", b"]", b":", b"\\", b"\\u12", b"\\ud800", b"\x1b", b"\x7f"]
RAW_JSON = ["NaN", "-NaN", "Infinity", "-Infinity", "1e999", "-1e400", "1E400", "1" * 301,
            "-" + "9" * 400, "1" * 5000, "0." + "0" * 400 + "1", "5e-324", "1.7976931348623157e308",
            "[" * 101 + "]" * 101, "[" * 150 + "]" * 150, "{" + '"a":{' * 120 + "}" * 121,
            "[" * 99 + "1" + "]" * 99, '"\\ud800"', '"\\u0000"', '"\\udfff\\ud800"', "tru",
            "nul", "01", "1.", ".5", "+1", "--1", "0x10", "'x'", '"unterminated', "[1,]",
            '{"a" 1}', "{,}", "[,]", "", "-", "1e", "Nan", "infinity", '"\\x41"', '"\t"']
SENTINEL = "\x01raw-json-token\x01"


JSON_SCALAR = st.one_of(
    st.none(), st.booleans(), st.integers(-10, 10), st.integers(),
    st.integers(min_value=10**300, max_value=10**302), st.floats(), st.floats(-1e3, 1e3),
    st.sampled_from([0, -1, 0.0, -0.0, 1e-300, 1e308, -1e308, 361, -360, 2**63, -(2**63), 1e16]),
    st.sampled_from(NASTY_TEXT), st.text(max_size=12), st.just(SENTINEL))
JSON_VALUE = st.one_of(
    JSON_SCALAR, JSON_SCALAR,
    st.lists(st.one_of(st.floats(-5, 5), st.integers(-3, 3), JSON_SCALAR), max_size=4),
    st.recursive(JSON_SCALAR, lambda kids: st.one_of(
        st.lists(kids, max_size=3),
        st.dictionaries(st.sampled_from(["id", "type", "x", "position", "epc", "", "a"]), kids,
                        max_size=3)), max_leaves=6),
    st.integers(95, 110).map(lambda n: json.loads("[" * n + "]" * n)),  # deep, Python side
)
OPS = st.sampled_from(["replace", "replace", "replace", "delete", "duplicate", "swap", "rename",
                       "insert"])
KEYS = st.sampled_from(NASTY_TEXT + ["id", "epc", "Position"])
NEW_KEYS = st.sampled_from(["sim", "simulation", "extra", "id", "x", "", "plane", "port",
                            "reflectors"])


INDEX = st.integers(0, 2**16)
DESCEND = st.integers(0, 3)
STEPS = st.integers(1, 4)


def _index(draw, n: int) -> int:
    """0 <= i < n (one strategy for every n: building strategies costs more than drawing)."""
    return draw(INDEX) % n if n > 0 else 0


def _path(draw, doc) -> tuple:
    """A node of ``doc``: walk down from the root, stopping at random."""
    path: tuple = ()
    while isinstance(doc, dict | list) and doc and (not path or draw(DESCEND)):
        keys = list(doc) if isinstance(doc, dict) else range(len(doc))
        key = keys[_index(draw, len(keys))]
        path, doc = (*path, key), doc[key]
    return path


def _at(doc, path: tuple):
    for p in path:
        doc = doc[p]
    return doc


def _mutated_doc(draw, doc):
    """A copy of a JSON document with 1-4 structural edits."""
    doc = json.loads(json.dumps(doc))
    for _ in range(draw(STEPS)):
        path = _path(draw, doc)
        op = draw(OPS)
        if not path:
            if op == "replace":
                doc = draw(JSON_VALUE)
            continue
        parent, key = _at(doc, path[:-1]), path[-1]
        if op == "replace":
            parent[key] = draw(JSON_VALUE)
        elif op == "delete":
            del parent[key]
        elif op == "duplicate" and isinstance(parent, list):
            parent.insert(key, json.loads(json.dumps(parent[key])))
        elif op == "swap" and isinstance(parent, list) and len(parent) > 1:
            other = _index(draw, len(parent))
            parent[key], parent[other] = parent[other], parent[key]
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(KEYS)] = parent.pop(key)
        elif op == "insert":
            target = _at(doc, path)
            if isinstance(target, dict):
                target[draw(NEW_KEYS)] = draw(JSON_VALUE)
            elif isinstance(target, list):
                target.insert(_index(draw, len(target) + 1), draw(JSON_VALUE))
    return doc


def _dump(doc, style) -> str:
    """JSON text (NaN, Infinity: json.dumps writes them, the reader refuses them): indented
    (slow, Python's encoder), one item a line (C's), or all on one line."""
    if style == "lines":
        return json.dumps(doc, separators=(",\n", ": "))
    return json.dumps(doc, indent=style)


TEXT_OPS = ("insert", "insert", "replace", "delete", "byte", "truncate", "line-delete",
            "line-duplicate", "line-swap", "crlf", "bom")
TEXT_STEPS = st.integers(0, 3)
EDIT = st.integers(0, 2**62)  # one draw says what to do, where and with what
REPLACEMENTS = NASTY_BYTES + [t.encode("utf-8", "surrogatepass") for t in NASTY_TEXT[:40]]


def _text_edits(draw, data: bytes, steps: st.SearchStrategy = TEXT_STEPS) -> bytes:
    """0-3 byte-level edits: bytes changed, snippets inserted, lines moved, cut short."""
    for _ in range(draw(steps)):
        x = draw(EDIT)
        op, x = TEXT_OPS[x % len(TEXT_OPS)], x // len(TEXT_OPS)
        n = len(data)
        i, x = x % (n + 1), x // (n + 1)
        if op == "insert":
            data = data[:i] + NASTY_BYTES[x % len(NASTY_BYTES)] + data[i:]
        elif op == "replace" and n:
            cut, x = x % 9, x // 9
            data = data[:i] + REPLACEMENTS[x % len(REPLACEMENTS)] + data[i + cut:]
        elif op == "delete":
            data = data[:i] + data[i + 1 + x % 20:]
        elif op == "byte" and i < n:  # two in three printable ASCII
            byte = 32 + x % 95 if x % 3 else (x // 3) % 256
            data = data[:i] + bytes([byte]) + data[i + 1:]
        elif op == "truncate":
            data = data[:i]
        elif op.startswith("line-"):
            lines = data.splitlines(keepends=True)
            if lines:
                k, m = i % len(lines), x % len(lines)
                if op == "line-delete":
                    del lines[k]
                elif op == "line-duplicate":
                    lines.insert(k, lines[k])
                else:
                    lines[k], lines[m] = lines[m], lines[k]
                data = b"".join(lines)
        elif op == "crlf":
            data = data.replace(b"\n", b"\r\n")
        elif op == "bom":
            data = b"\xef\xbb\xbf" + data
    return data


# ---------------------------------------------------------------------------- input families
#
# One hypothesis example is a family of inputs, each fed to the parser: a JSON base edited,
# then copies of its text with byte-level edits; a CSV base edited step by step, each step
# an input. (Hypothesis draws more slowly than the parsers parse: this keeps the suite
# fast.) On a failure, the message quotes the one input that failed.

KINDS = st.sampled_from(["mutated"] * 8 + ["raw-token", "arbitrary"])
ARBITRARY = st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode))
INDENTS = st.sampled_from([2, "lines", "lines", "lines", None])
RAW_TOKEN = st.sampled_from(RAW_JSON)
MORE_TEXT_STEPS = st.integers(0, 16)


def _json_family(draw, doc) -> list[tuple[bytes, object]]:
    """[(bytes, the document where they are its json.dumps over lines, else None)]: the
    document edited, then copies of its text with byte-level edits."""
    kind = draw(KINDS)
    if kind == "arbitrary":
        return [(draw(ARBITRARY), None)]
    doc = _mutated_doc(draw, doc)
    indent = draw(INDENTS)
    text = _dump(doc, indent)
    if SENTINEL in text or kind == "raw-token":  # a token only raw text can carry
        token = json.dumps(SENTINEL)
        if token not in text:
            path = _path(draw, doc)
            if path:
                _at(doc, path[:-1])[path[-1]] = SENTINEL
                text = _dump(doc, indent)
        text = text.replace(token, draw(RAW_TOKEN))
        doc = None
    return _variants(draw, text.encode("utf-8", "surrogatepass"), doc if indent is not None else None)


ONE_OR_TWO = st.integers(1, 2)


def _variants(draw, data: bytes, doc) -> list[tuple[bytes, object]]:
    """``data``, then copies of it with one or two byte-level edits each."""
    return [(data, doc)] + [(_text_edits(draw, data, ONE_OR_TWO), None)
                            for _ in range(draw(MORE_TEXT_STEPS))]


@st.composite
def capture_json_families(draw):
    k = _index(draw, len(CAPTURE_DOCS))
    return k, _json_family(draw, CAPTURE_DOCS[k])


SIM_KEYS = sorted(f for f in SimParams.__dataclass_fields__)
SIM_VALUE = st.one_of(
    JSON_VALUE,
    st.fixed_dictionaries({}, optional={
        "type": st.sampled_from(["plane", "rect", "shelf", "mirror", 3, None]),
        "id": st.one_of(st.sampled_from(["w", "", "S1"]), JSON_SCALAR),
        "point": st.one_of(st.lists(st.floats(-3, 3), min_size=3, max_size=3), JSON_VALUE),
        "center": st.lists(st.floats(-3, 3), min_size=2, max_size=4),
        "normal": st.one_of(st.lists(st.integers(-1, 1), min_size=3, max_size=3), JSON_VALUE),
        "u": st.lists(st.integers(-1, 1), min_size=3, max_size=3),
        "size": st.one_of(st.lists(st.floats(-1, 3), min_size=2, max_size=2), JSON_VALUE),
        "gamma": st.one_of(st.floats(-0.5, 1.5), JSON_SCALAR),
        "gamma_phase_deg": JSON_SCALAR,
        "shelf": st.sampled_from(["S1", "S2", "nope", 1, None]),
        "faces": st.one_of(st.lists(st.sampled_from(["boards", "front", "back", "sides", "top",
                                                     1]), max_size=3), JSON_SCALAR),
    }),
    st.sampled_from(["random", "sequential", "common", "dipole", "isotropic", "x", True, 0, 0.0,
                     -1, 12, 33, 1e9, [], [902.75], [0], [-1], ["902"], {}]))


def _mutated_scene(draw, doc):
    """Edits aimed at what the simulator takes from a scene: ``simulation`` and tag ``sim``."""
    doc = json.loads(json.dumps(doc))
    for _ in range(draw(STEPS)):
        if not isinstance(doc, dict):
            break
        where = _index(draw, 4)
        if where == 0:  # a simulation parameter, known or not, set to anything
            sim = doc.setdefault("simulation", {})
            if isinstance(sim, dict):
                sim[SIM_KEYS[_index(draw, len(SIM_KEYS))] if draw(st.booleans())
                    else draw(KEYS)] = draw(SIM_VALUE)
        elif where == 1:  # a reflector
            sim = doc.setdefault("simulation", {})
            if isinstance(sim, dict):
                refl = sim.setdefault("reflectors", [])
                if isinstance(refl, list):
                    if refl and draw(st.booleans()):
                        r = refl[_index(draw, len(refl))]
                        if isinstance(r, dict):
                            keys = ["type", "id", "point", "center", "normal", "u", "size",
                                    "gamma", "gamma_phase_deg", "shelf", "faces"]
                            r[keys[_index(draw, len(keys))]] = draw(SIM_VALUE)
                    else:
                        refl.append(draw(SIM_VALUE))
        elif where == 2 and isinstance(doc.get("tags"), list) and doc["tags"]:  # a tag's sim
            tag = doc["tags"][_index(draw, len(doc["tags"]))]
            if isinstance(tag, dict):
                sim = tag.setdefault("sim", {})
                if isinstance(sim, dict) and draw(st.booleans()):
                    keys = ["axis", "gain_offset_db", "sensitivity_dbm", "other"]
                    sim[keys[_index(draw, len(keys))]] = draw(SIM_VALUE)
                else:
                    tag["sim"] = draw(SIM_VALUE)
        else:
            doc = _mutated_doc(draw, doc)
    return doc


@st.composite
def scene_families(draw):
    k = _index(draw, len(SCENE_DOCS))
    if draw(st.booleans()):
        return _json_family(draw, SCENE_DOCS[k])
    doc = _mutated_scene(draw, SCENE_DOCS[k])
    indent = draw(INDENTS)
    data = _dump(doc, indent).encode("utf-8", "surrogatepass")
    return _variants(draw, data, doc if indent is not None else None)


NASTY_FIELD = st.one_of(st.sampled_from(NASTY_TEXT), st.text(max_size=8),
                        st.floats().map(repr), st.integers().map(str),
                        st.floats(-200, 200).map(lambda x: f"{x:.3f}"))
CSV_STEPS = st.integers(1, 8)
CSV_OPS = ["field"] * 6 + ["line", "blank", "text", "text"]
CSV_FIRST_OPS = CSV_OPS + ["header", "column-add", "column-drop", "column-swap"]
HEADER_NAMES = st.one_of(NASTY_FIELD, st.sampled_from([" t", "t ", "T", "rssi", "epc",
                                                       "antenna", "x"]))
LINE = st.one_of(st.binary(max_size=40), NASTY_FIELD.map(str.encode))


def _csv_family(draw, data: bytes) -> list[tuple[bytes, set | None]]:
    """[(bytes, the lines edited when only lines were edited in place (no line moved))]."""
    kind = draw(KINDS)
    if kind == "arbitrary":
        return [(draw(ARBITRARY), None)]
    rows = [line.split(b",") for line in data.split(b"\n")[:-1]]
    touched: set | None = set()
    out = []
    for step in range(draw(CSV_STEPS)):
        x = draw(EDIT)  # the edit, its line and its field
        ops = CSV_FIRST_OPS if step == 0 else CSV_OPS  # (a bad header hides what follows)
        op, x = ops[x % len(ops)], x // len(ops)
        k, x = (1 + x % (len(rows) - 1) if len(rows) > 1 else 0), x // max(len(rows) - 1, 1)
        if op == "field" and rows[k]:
            rows[k][x % len(rows[k])] = draw(NASTY_FIELD).encode("utf-8", "surrogatepass")
        elif op == "line":
            rows[k] = draw(LINE).split(b",")
        elif op == "header":
            rows[0][x % len(rows[0])] = draw(HEADER_NAMES).encode("utf-8", "surrogatepass")
            k = 0
        elif op == "column-add":
            value = draw(NASTY_FIELD).encode("utf-8", "surrogatepass")
            rows = [r + [b"extra" if i == 0 else value] for i, r in enumerate(rows)]
            k = None
        elif op == "column-drop" and len(rows[0]) > 1:
            j = x % len(rows[0])
            rows = [r[:j] + r[j + 1:] for r in rows]
            k = None
        elif op == "column-swap" and rows[0]:
            i, j = x % len(rows[0]), (x // len(rows[0])) % len(rows[0])
            for r in rows:
                if len(r) == len(rows[0]):
                    r[i], r[j] = r[j], r[i]
            k = None
        elif op == "blank":
            rows.insert(k, [b""])
            touched = None
        data = b"\n".join(b",".join(r) for r in rows) + b"\n"
        if op == "text":  # (a variant: the rows stay as they were for the next steps)
            out.append((_text_edits(draw, data, ONE_OR_TWO), None))
            continue
        if touched is not None:
            if k is None or b"\n" in b",".join(rows[k] if k < len(rows) else []):
                touched = None
            else:
                touched.add(k + 1)
        out.append((data, None if touched is None else set(touched)))
    return out


@st.composite
def reads_families(draw):
    k = _index(draw, len(CAPTURES))
    return k, _csv_family(draw, CAPTURES[k][1])


@st.composite
def motion_families(draw):
    k = _index(draw, len(CAPTURES))
    return k, _csv_family(draw, CAPTURES[k][2])


# ---------------------------------------------------------------------------- oracles

# Errors about the whole text or a whole line: no field to name.
_NO_FIELD = re.compile(r"^(invalid JSON|not UTF-8|expected a JSON object at the top level|"
                       r"expected \d+ fields|a carriage return)")


def _check_error(e: CaptureError, files: dict[Path, bytes]) -> None:
    """The error names one of ``files`` (name -> contents), a line of it, and a field."""
    file = Path(e.file)
    assert file in files, (e.file, list(files))
    data = files[file]
    n_lines = data.count(b"\n") + 1
    assert e.line is not None and 1 <= e.line <= n_lines, (str(e), n_lines)
    head = f"{file} line {e.line}" + (f", field {e.field}" if e.field else "") + ": "
    assert str(e) == head + e.reason, str(e)
    assert e.field or _NO_FIELD.match(e.reason), str(e)
    assert "\n" not in str(e) and len(str(e)) < 1000, str(e)


def _check_json_line(doc, text: str, e: CaptureError) -> None:
    """With json.dumps output, the line named holds the key named."""
    if doc is None or not e.field or e.file.endswith(".csv") or '["' in e.field:
        return  # (a key written ["..."] is empty, long or odd: not worth decoding here)
    path = tuple(int(p) if p.isdigit() else p for p in re.findall(r"[^.\[\]]+", e.field))
    try:
        parent = _at(doc, path[:-1])
    except (KeyError, IndexError, TypeError):
        return
    line = text.splitlines()[e.line - 1]
    if isinstance(parent, dict) and path[-1] in parent:
        assert json.dumps(path[-1]) + ":" in line, (str(e), line)


def _same(a, b) -> bool:
    """Equal JSON values, numbers to 1e-5 (the writer rounds to 6 decimals)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float | int) and not isinstance(a, bool):
        return isinstance(b, float | int) and not isinstance(b, bool) and abs(a - b) <= 1e-5 * max(
            1.0, abs(a))
    return a == b


def _check_scene(scene) -> None:
    """What the reader accepts, the writer writes as strict JSON, and it reads back the same."""
    once = json.loads(json.dumps(C.scene_to_json(scene), allow_nan=False))
    again = C.scene_to_json(parse_scene(json.dumps(once)))
    assert _same(once, again), (once, again)


def _check_capture(cap) -> None:
    r = cap.reads
    n = len(r)
    for col in (r.t_s, r.antenna, r.epc, r.rssi_dbm, r.phase_rad, r.doppler_hz, r.channel_mhz):
        assert len(col) == n
    assert np.all(np.isfinite(r.t_s)) and np.all(np.diff(r.t_s) >= 0)
    assert np.all(np.isfinite(r.rssi_dbm))
    for col in (r.phase_rad, r.doppler_hz, r.channel_mhz):
        assert col.dtype == float and not np.any(np.isinf(col))
    ok = r.phase_rad[~np.isnan(r.phase_rad)]
    assert np.all((ok >= 0) & (ok < 2 * math.pi))
    assert set(r.antenna_ids) <= {a.id for a in cap.scene.antennas}
    assert n == 0 or (0 <= r.antenna.min() and r.antenna.max() < len(r.antenna_ids))
    assert all(re.fullmatch("[0-9A-F]+", e) for e in r.epcs)
    assert len(set(r.epcs)) == len(r.epcs)
    for antenna, (t, az) in cap.motion.items():
        assert antenna in r.antenna_ids or antenna in {a.id for a in cap.scene.antennas}
        assert t.dtype == float and np.all(np.isfinite(t)) and np.all(np.isfinite(az))
    for spin in cap.scene.spins:
        cap.rotation(spin)


def _check_scene_and_params(out: tuple) -> None:
    """What the simulator takes from an accepted scene file, it can use."""
    scene, params = out
    _check_scene(scene)
    assert isinstance(params, SimParams)
    assert SimParams.from_dict(params.to_dict()) == params
    build_reflectors(params, scene)
    HopPlan.from_params(params, np.random.default_rng(0))
    Gen2Timing.from_params(params)
    for t in scene.tags:
        if t.position_m is not None:
            axis = _default_axis(scene, t)
            assert axis.shape == (3,) and np.all(np.isfinite(axis))
            sim = t.extra.get("sim") or {}
            float(sim.get("gain_offset_db", 0.0))
            float(sim.get("sensitivity_dbm", 0.0))


def _feed(files: dict[Path, bytes], fn, *args, check=None, then=None):
    """``fn(*args)``, and ``then(result)`` if it returns; None where it raised a well-formed
    `CaptureError` (``check(e)`` too). Anything else fails, quoting the input."""
    try:
        out = fn(*args)
    except CaptureError as e:
        try:
            _check_error(e, files)
            if check is not None:
                check(e)
        except AssertionError as bad:
            raise AssertionError(f"{bad}\ninput: {files!r}") from None
        return None
    except Exception as e:
        raise AssertionError(f"{type(e).__name__}: {e}\ninput: {files!r}") from e
    if then is not None:
        try:
            then(out)
        except Exception as e:
            raise AssertionError(f"accepted, but {type(e).__name__}: {e}\ninput: {files!r}") from e
    return out


def _counted(name: str, counts, n: int) -> None:
    counts[name] += n
    assert n >= MIN_INPUTS, f"{name}: only {n} inputs"


# ---------------------------------------------------------------------------- in memory

CAPTURE_DOCS = [json.loads(cj) for cj, _, _ in CAPTURES]
SCENE_DOCS = [json.loads(s) for s in SCENE_FILES]
FOLDER = Path("in-memory/cap")
CJ, RD, MO = FOLDER / "capture.json", FOLDER / "reads.csv", FOLDER / "motion.csv"
SCENE = Path("in-memory/scene.json")


def _explore(strategy, feed, minimum: int = MIN_INPUTS, first: int = 400) -> int:
    """Run ``feed`` (which returns how many inputs it fed) on examples of ``strategy`` in
    seeded rounds (seed 0, 1, ...) until ``minimum`` inputs; returns the count. Each round
    is sized from the inputs per example seen so far, so the count does not hang on how a
    hypothesis version happens to draw."""
    n = examples = 0
    for round_ in itertools.count():
        size = first if not n else max(50, math.ceil((minimum - n) * examples / n * 1.05))

        def run(case):
            nonlocal n, examples
            examples += 1
            n += feed(case)

        seed(round_)(_settings(size)(given(strategy)(run)))()
        if n >= minimum:
            return n


def test_capture_json(input_counts):
    """capture.json: `read_scene`'s parser for every input, `read_capture`'s for a third."""

    def feed(family) -> int:
        k, inputs = family
        reads = CAPTURES[k][1]
        for i, (data, doc) in enumerate(inputs):
            check = partial(_check_json_line, doc, data.decode("utf-8", "replace"))
            _feed({SCENE: data}, parse_scene, data, SCENE, check=check, then=_check_scene)
            if i % 3 == 0:
                _feed({CJ: data, RD: reads}, parse_capture, data, reads, None, FOLDER,
                      check=check, then=_check_capture)
        return len(inputs)

    _counted("capture.json", input_counts, _explore(capture_json_families(), feed))


def _check_lines(touched):
    def check(e: CaptureError):
        if touched is not None:
            assert e.line in touched, (str(e), touched)
    return check


def test_reads_csv(input_counts):
    """reads.csv, with the capture.json it belongs to."""

    def feed(family) -> int:
        k, inputs = family
        scene = SMALL_SCENES[k]
        for data, touched in inputs:
            _feed({RD: data}, C._parse_reads, RD, data, scene, [], check=_check_lines(touched),
                  then=lambda reads, scene=scene: _check_capture(C.Capture(scene, reads)))
        return len(inputs)

    _counted("reads.csv", input_counts, _explore(reads_families(), feed))


def test_motion_csv(input_counts):
    """motion.csv, with the capture.json it belongs to."""

    def feed(family) -> int:
        k, inputs = family
        scene = SMALL_SCENES[k]
        for data, touched in inputs:
            _feed({MO: data}, C._parse_motion, MO, data, scene, [], check=_check_lines(touched),
                  then=lambda motion, scene=scene: _check_capture(C.Capture(
                      scene, C.Reads.empty(tuple(a.id for a in scene.antennas), ()), motion)))
        return len(inputs)

    _counted("motion.csv", input_counts, _explore(motion_families(), feed))


def test_scene_files(input_counts):
    """Scene files: `load_scene`'s parser, ``simulation``, reflectors and tags' ``sim``."""

    def feed(inputs) -> int:
        for data, doc in inputs:
            _feed({SCENE: data}, load_scene_text, data, SCENE,
                  check=partial(_check_json_line, doc, data.decode("utf-8", "replace")),
                  then=_check_scene_and_params)
        return len(inputs)

    _counted("scene files", input_counts, _explore(scene_families(), feed))


def test_csv_paths_agree(input_counts):
    """The two CSV paths (pandas for long files, Python for short ones) give one result."""
    numeric = ("t", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz", "azimuth_deg")

    def feed(family) -> int:
        _, inputs = family
        for data, _ in inputs:
            header = C.READS_HEADER if data.startswith(b"t,antenna,epc") else C.MOTION_HEADER
            pandas, python = _both_paths(
                data, lambda size, warnings, data=data, header=header: {
                    c: list(v) for c, v in C._csv_table(RD, data, header, numeric, warnings, size).items()})
            assert _same_table(pandas, python), f"{pandas}\n!=\n{python}\ninput: {data!r}"
        return len(inputs)

    n = _explore(st.one_of(reads_families(), motion_families()), feed, DIFFERENTIAL, first=500)
    input_counts["reads.csv and motion.csv, C and Python paths compared"] += n


def test_reads_csv_arrow_path_agrees(input_counts):
    """pyarrow's path for long reads.csv files (here tried on every input) gives the careful
    path's reads, warnings or error: where it is unsure it steps aside, never answers otherwise."""

    def feed(family) -> int:
        k, inputs = family
        scene = SMALL_SCENES[k]
        for data, _ in inputs:
            arrow, careful = _both_paths(data, lambda size, warnings, data=data: _reads_columns(
                C._parse_reads(RD, data, scene, warnings, size)))
            assert _same_reads(arrow, careful), f"{arrow}\n!=\n{careful}\ninput: {data!r}"
        return len(inputs)

    n = _explore(reads_families(), feed, DIFFERENTIAL, first=500)
    input_counts["reads.csv, pyarrow and careful paths compared"] += n


def _both_paths(data: bytes, parse) -> list:
    """``parse(size, warnings)`` with the switch between two paths at 0 bytes, then at 1 GiB
    (every input down the first path, then down the second): per path, its result and the
    warnings, or the CaptureError's message. Anything else fails the test with the input."""
    results = []
    for size in (0, 1 << 30):
        warnings: list[str] = []
        try:
            results.append((parse(size, warnings), warnings))
        except CaptureError as e:
            results.append(str(e))
        except Exception as e:
            raise AssertionError(f"{type(e).__name__}: {e}\ninput: {data!r}") from e
    return results


def _reads_columns(reads) -> dict:
    cols = {f: getattr(reads, f) for f in ("t_s", "antenna", "epc", "rssi_dbm", "phase_rad", "doppler_hz",
                                            "channel_mhz")}
    return {**cols, "antenna_ids": reads.antenna_ids, "epcs": reads.epcs}


def _same_reads(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    (ca, wa), (cb, wb) = a, b
    if wa != wb:
        return False
    for name, x in ca.items():
        y = cb[name]
        if isinstance(x, tuple):
            if x != y:
                return False
        elif x.dtype != y.dtype or not np.array_equal(x, y, equal_nan=True):
            return False
    return True


def _same_table(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    (ta, wa), (tb, wb) = a, b
    if wa != wb or ta.keys() != tb.keys():
        return False
    for c in ta:
        for x, y in zip(ta[c], tb[c], strict=True):
            if isinstance(x, float) and math.isnan(x):
                if not (isinstance(y, float) and math.isnan(y)):
                    return False
            elif x != y or type(x) is not type(y) and not (
                    isinstance(x, float) and isinstance(y, float)):
                return False
    return True


# ---------------------------------------------------------------------------- real files

def _write(file: Path, data: bytes | None) -> None:
    """A new file (ext4 flushes a file truncated and rewritten on close: 2 ms a write)."""
    file.unlink(missing_ok=True)
    if data is not None:
        file.write_bytes(data)


FILE_CHOICE = st.sampled_from(["capture.json", "reads.csv", "reads.csv", "motion.csv", "none"])
FULL_DOC = json.loads((FULL_CAPTURE / "capture.json").read_text())
FULL_FILES = ((FULL_CAPTURE / "capture.json").read_bytes(), (FULL_CAPTURE / "reads.csv").read_bytes(),
              CAPTURES[0][2])


@st.composite
def capture_folders(draw):
    """(which file is edited, [(capture.json, reads.csv, motion.csv or None)])."""
    full = draw(INDEX) % 40 == 0  # now and then the sample the simulator wrote, 20,000 reads
    k = _index(draw, len(CAPTURES))
    cj, reads, motion = FULL_FILES if full else CAPTURES[k]
    which = draw(FILE_CHOICE)
    if which == "capture.json":
        family = [(d, reads, motion) for d, _ in _json_family(draw, FULL_DOC if full
                                                              else CAPTURE_DOCS[k])]
    elif which == "reads.csv":  # (20,000 rows: edited as bytes, not split into fields)
        family = [(cj, d, motion) for d, _ in (_variants(draw, reads, None) if full
                                               else _csv_family(draw, reads))]
    elif which == "motion.csv":
        family = [(cj, reads, d) for d, _ in _csv_family(draw, motion)]
    else:
        family = [(cj, reads, None)]
    return which, family


def test_capture_folders(input_counts, tmp_path):
    """`read_capture` and `read_scene` on folders of real files."""
    folder = tmp_path / "cap"
    folder.mkdir()
    counts = {"capture.json": 0, "reads.csv": 0, "motion.csv": 0}
    on_disk: dict[Path, bytes | None] = {}

    def put(file: Path, data: bytes | None) -> None:  # (only what changed)
        if on_disk.get(file, b"-") != data:
            _write(file, data)
            on_disk[file] = data

    @seed(0)
    @_settings(ON_DISK)
    @given(capture_folders())
    def run(case):
        which, family = case
        for cj, reads, motion in family:
            if which in counts:
                counts[which] += 1
            files = {folder / "capture.json": cj, folder / "reads.csv": reads}
            for file, data in files.items():
                put(file, data)
            put(folder / "motion.csv", motion)
            if motion is not None:
                files[folder / "motion.csv"] = motion
            _feed(files, read_capture, folder, then=_check_capture)
            _feed(files, read_scene, folder)

    run()
    for name, n in counts.items():
        input_counts[f"{name} (files)"] += n


def test_scene_paths(input_counts, tmp_path):
    """`load_scene` and `read_scene` on scene files on disk."""
    file = tmp_path / "scene.json"
    n = 0

    @seed(0)
    @_settings(ON_DISK // 2)
    @given(scene_families())
    def run(inputs):
        nonlocal n
        for data, _ in inputs:
            n += 1
            _write(file, data)
            _feed({file: data}, load_scene, file, then=_check_scene_and_params)
            _feed({file: data}, read_scene, file)

    run()
    input_counts["scene files (files)"] += n
