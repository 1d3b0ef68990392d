"""Captures on disk: ``capture.json`` + ``reads.csv`` (+ ``motion.csv``).

The format is specified in ``shared/spec/capture-format.md`` (version 1). The reader
validates everything and fails with one `CaptureError` naming file, line and field; it
keeps unknown JSON keys (in ``extra``) and ignores them. The writer appends and flushes
reads as they arrive, so a spin cut short still leaves a valid capture.

One module per responsibility; this one only names them, so ``from antspin.capture
import X`` keeps working for every X it ever exported:

- `.types`: `Capture` and the format's names (numpy only); `.errors`: `CaptureError`;
- `.reader`: `read_capture`, `parse_capture`, `read_scene`, `parse_scene`, built on
  `.jsondoc` (strict JSON, the line of a field), `.schema` (capture.json <-> `Scene`,
  also `scene_to_json`) and `.csvtable` (reads.csv and motion.csv; pandas);
- `.writer`: `CaptureWriter`, `write_capture` (pandas).

Everything is imported on first use (PEP 562 ``__getattr__``), so code that only passes a
`Capture` around does not import pandas, and the command line catches a `CaptureError`
without numpy.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

#: Each lazily imported name -> the module that defines it (relative to this package).
_LAZY: dict[str, str] = {
    "FORMAT": ".types", "MOTION_HEADER": ".types", "READS_HEADER": ".types", "VERSION": ".types",
    "Capture": ".types", "CaptureError": ".errors",
    "read_capture": ".reader", "parse_capture": ".reader", "read_scene": ".reader",
    "parse_scene": ".reader", "scene_from_json": ".schema", "scene_to_json": ".schema",
    "CaptureWriter": ".writer", "write_capture": ".writer",
    # Internal, but imported from here by antspin.sim (scene files share the checks) and by
    # the parser tests, which call the CSV and JSON steps one by one.
    "_json_document": ".jsondoc", "_JsonFields": ".jsondoc", "_show": ".jsondoc",
    "MAX_JSON_DEPTH": ".jsondoc", "_read_bytes": ".reader", "_parse_reads": ".reader",
    "_parse_motion": ".reader", "_csv_table": ".csvtable", "PYTHON_CSV_BYTES": ".csvtable",
    "Reads": "..reads",  # (the old single module imported it; tests use C.Reads)
}


def __getattr__(name: str) -> Any:
    home = _LAZY.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(home, __name__), name)
    globals()[name] = value  # found once; later look-ups do not come here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


__all__ = ["Capture", "CaptureError", "CaptureWriter", "parse_capture", "parse_scene",
           "read_capture", "read_scene", "scene_from_json", "scene_to_json", "write_capture"]
