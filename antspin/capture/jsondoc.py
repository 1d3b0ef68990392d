"""Strict JSON for ``capture.json``-shaped files, and where in the text a field is.

`_json_document` parses (refusing NaN, infinities, numbers beyond a float, nesting
beyond `MAX_JSON_DEPTH`); `_JsonFields` reads typed fields and fails with a
`CaptureError` naming the line of the field (`_json_offset`: the JSON line locator).
The simulator's scene loader uses the same two for its ``simulation`` object.
"""

from __future__ import annotations

import json
import math
import re
from json.decoder import scanstring
from pathlib import Path
from typing import Any

import numpy as np

from .types import CaptureError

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
