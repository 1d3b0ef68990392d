"""``reads.csv`` and ``motion.csv`` as columns, every field checked.

Two paths give one table (a property test compares them on arbitrary input): short files
are split in Python, long ones parsed by pandas in C (`PYTHON_CSV_BYTES` is the switch).
In front of both, `_arrow_columns` reads a well-formed long file with pyarrow's
multi-threaded parser, text columns dictionary-encoded (no Python object per read); on
anything it is not sure of it steps aside, and the careful path reads the file and names
the first bad field (a property test compares the two on arbitrary input).
"""

from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path

import numpy as np

from .jsondoc import _show
from .types import _HEX_ANY_CASE, CaptureError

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
    import pandas as pd  # (the careful path only: the fast one never loads pandas)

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
    import pandas as pd  # (the careful path only: the fast one never loads pandas)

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


def _valid(arr) -> np.ndarray | None:
    """An Arrow array's validity bitmap as booleans (None: no nulls)."""
    bitmap = arr.buffers()[0]
    if bitmap is None or arr.null_count == 0:
        return None
    bits = np.unpackbits(np.frombuffer(bitmap, dtype=np.uint8), bitorder="little")
    return bits[arr.offset:arr.offset + len(arr)].astype(bool)


def _values(arr, dtype, missing) -> np.ndarray:
    """A fixed-width Arrow array (float64 numbers, int32 dictionary indices) as numpy,
    ``missing`` where null. (From its buffers: pyarrow's own to_numpy would import pandas,
    a third of a second.)"""
    out = np.frombuffer(arr.buffers()[1], dtype=dtype, count=arr.offset + len(arr))[arr.offset:].copy()
    valid = _valid(arr)
    if valid is not None:
        out[~valid] = missing
    return out


_Columns = dict[str, "np.ndarray | tuple[np.ndarray, list[str]]"]
#: Beyond this size reads.csv is parsed block by block (peak memory: the numbers, not the
#: file); below it all at once, on every core.
STREAM_CSV_BYTES = 256 << 20
#: pyarrow's block: the unit of its parallel parse and of what is in flight when streaming.
CSV_BLOCK_BYTES = 4 << 20


def _arrow_columns(source: bytes | Path, header: tuple[str, ...], numeric: tuple[str, ...],
                   min_bytes: int | None = None) -> _Columns | None:
    """A long file (its bytes, or its path: then it is streamed, never held whole) whose
    header is exactly ``header``, read by pyarrow in blocks, each turned into numpy at once:
    numeric columns float64 (NaN where empty), text ones (codes, values in order of first
    appearance; code -1 where empty). None, leaving the file to `_csv_table`, unless every
    field parsed and every number is one `_NUMBER` matches or an empty field (pyarrow also
    reads 'nan'), the file ends with a line end (a cut-short last line is `_csv_table`'s to
    drop) and no line is blank. Files up to ``min_bytes`` (default `PYTHON_CSV_BYTES`) are
    left too."""
    small = PYTHON_CSV_BYTES if min_bytes is None else min_bytes
    if isinstance(source, Path):
        try:
            size = source.stat().st_size
            if size <= small:
                return None
            with open(source, "rb") as f:
                head = f.readline(1 << 16)
                f.seek(max(size - 1, 0))
                last = f.read(1)
                f.seek(0)
                lines = 0
                # pyarrow ends a row at a lone CR, which `_check_text` refuses: CRs go the careful way
                while chunk := f.read(1 << 24):
                    if b"\r" in chunk:
                        return None
                    lines += chunk.count(b"\n")
        except OSError:
            return None
    else:
        size, end = len(source), source.find(b"\n")
        head, last = source[:end + 1], source[-1:]
        if b"\r" in source:
            return None
        lines = source.count(b"\n")
    if size <= small or not head.endswith(b"\n") or last != b"\n":
        return None
    first = head.decode("utf-8-sig", errors="replace").rstrip("\r\n")
    if tuple(c.strip() for c in first.split(",")) != header:
        return None
    import pyarrow as pa
    from pyarrow import csv as pacsv

    text = pa.dictionary(pa.int32(), pa.string())
    rows = lines - 1  # every line ends with LF, none is blank: the header and one row each
    # the columns, filled block by block (no copy of the reads is ever held twice)
    out: _Columns = {c: np.empty(rows) if c in numeric else np.empty(rows, dtype=np.int32) for c in header}
    tables: dict[str, dict[str, int]] = {c: {} for c in header if c not in numeric}
    options = dict(
        read_options=pacsv.ReadOptions(skip_rows=1, column_names=list(header), block_size=CSV_BLOCK_BYTES),
        parse_options=pacsv.ParseOptions(quote_char=False, double_quote=False, escape_char=False,
                                         newlines_in_values=False, ignore_empty_lines=False),
        convert_options=pacsv.ConvertOptions(
            column_types={c: (pa.float64() if c in numeric else text) for c in header},
            null_values=[""], strings_can_be_null=True, quoted_strings_can_be_null=False))
    where = str(source) if isinstance(source, Path) else pa.BufferReader(source)
    at = 0
    try:
        # up to STREAM_CSV_BYTES all at once on every core, beyond that block by block
        blocks = pacsv.open_csv(where, **options) if size > STREAM_CSV_BYTES else \
            pacsv.read_csv(where, **options).to_batches()
        for batch in blocks:
            n = batch.num_rows
            if at + n > rows:
                return None
            for c in header:
                col = batch.column(c)
                if c in numeric:
                    values = _values(col, np.float64, np.nan)
                    if col.null_count != np.count_nonzero(np.isnan(values)):
                        return None  # a field spelled 'nan': the careful path refuses it by name
                else:
                    values = _global_codes(_values(col.indices, np.int32, -1), col.dictionary.to_pylist(),
                                           tables[c])
                out[c][at:at + n] = values
            at += n
        del blocks
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, UnicodeDecodeError):
        return None
    if at != rows or not all(tables.values()):
        return None
    for c, table in tables.items():
        out[c] = (out[c], list(table))
    return out


def _global_codes(local: np.ndarray, values: list[str], table: dict[str, int]) -> np.ndarray:
    """One block's dictionary codes (-1 where empty) as codes into ``table`` (value -> code,
    in order of first appearance over the blocks so far, as pandas.factorize numbers them),
    which it extends with the values this block shows first."""
    first = np.full(len(values) + 1, local.size)
    np.minimum.at(first, local, np.arange(local.size))  # (code -1: the last slot)
    used = np.flatnonzero(first[:-1] < local.size)
    renumber = np.full(len(values) + 1, -1, dtype=np.int32)
    for k in used[np.argsort(first[used], kind="stable")]:
        renumber[k] = table.setdefault(values[k], len(table))
    return renumber[local]


def _require(file: Path, df: dict[str, np.ndarray], name: str, what: str) -> np.ndarray:
    import pandas as pd  # (the careful path only: the fast one never loads pandas)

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
    import pandas as pd  # (the careful path only: the fast one never loads pandas)

    codes, uniques = pd.factorize(df[name])
    return _code_table(file, codes, list(uniques), name, known, what, upper)


def _code_table(file: Path, codes: np.ndarray, uniques: list, name: str, known: tuple[str, ...] | None,
                what: str, upper: bool = False) -> tuple[np.ndarray, tuple[str, ...]]:
    """`_codes` from the column's codes (-1 where empty) and its distinct values, numbered
    by first appearance."""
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
    table, remap = {}, np.empty(len(values), dtype=np.int32)
    for k, v in enumerate(values):
        remap[k] = table.setdefault(v, len(table))
    return remap[codes].astype(np.int32), tuple(table)
