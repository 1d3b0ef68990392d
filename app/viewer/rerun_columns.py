"""Arrow columns for `rr.send_columns`: the plumbing under `rerun_log` and `live`.

`send_columns` only asks its columns for `component_descriptor()` and `as_arrow_array()`
(and its indexes for `timeline_name()` and `as_arrow_array()`); building those arrow
arrays straight from numpy costs ~15 us per column, where `Archetype.columns()` costs
~100 us and a `log` call ~45 us. A series' style (name, colour, marker) is sent in the same
chunk, on its first row only (the other rows null): the viewer carries it forward.

pyarrow and rerun are imported where they are used, so importing this module needs neither.
"""

from __future__ import annotations

import numpy as np

TIMELINE = "capture_time"


class Times:
    """A ``capture_time`` index column from times in seconds (the TimeColumnLike protocol)."""

    __slots__ = ("_a",)

    def __init__(self, t_s: np.ndarray):
        import pyarrow as pa

        ns = np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
        self._a = pa.array(ns, type=pa.duration("ns"))

    def timeline_name(self) -> str:
        return TIMELINE

    def as_arrow_array(self):
        return self._a


class _IndexSlice:
    """A ``capture_time`` index column already in arrow form (a slice of a bulk array)."""

    __slots__ = ("_a",)

    def __init__(self, array):
        self._a = array

    def timeline_name(self) -> str:
        return TIMELINE

    def as_arrow_array(self):
        return self._a


class _Col:
    """A component column already in arrow form (the ComponentColumn protocol)."""

    __slots__ = ("_d", "_a")

    def __init__(self, descriptor, array):
        self._d, self._a = descriptor, array

    def component_descriptor(self):
        return self._d

    def as_arrow_array(self):
        return self._a


def pack_rgb(rgb: np.ndarray, alpha: int = 255) -> np.ndarray:
    """(n, 3) RGB -> n packed 0xRRGGBBAA (Rerun's colour component)."""
    c = np.asarray(rgb, dtype=np.uint32).reshape(-1, 3)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | np.uint32(alpha)


def rgba32(rgb, alpha: int = 255) -> int:
    """One RGB colour packed as 0xRRGGBBAA."""
    r, g, b = (int(c) for c in rgb[:3])
    return (r << 24) | (g << 16) | (b << 8) | alpha


def strips_column(strips: np.ndarray, counts: np.ndarray) -> _Col:
    """`LineStrips3D` strips of equal length, ``strips`` (n, k, 3), as one column whose row
    i holds the next ``counts[i]`` of them: `rr.LineStrips3D.columns(strips=...).partition`'s
    array, built from the buffers instead of strip by strip in Python."""
    import pyarrow as pa
    import rerun as rr

    s = np.ascontiguousarray(strips, dtype=np.float32)
    n, k = s.shape[0], s.shape[1]
    point = pa.list_(pa.field("item", pa.float32(), nullable=False), 3)
    strip = pa.list_(pa.field("item", point, nullable=False))
    points = pa.FixedSizeListArray.from_arrays(pa.array(s.reshape(-1)), 3).cast(point)
    inner = pa.ListArray.from_arrays(pa.array(np.arange(0, n * k + 1, k, dtype=np.int32)), points).cast(strip)
    rows = np.concatenate([[0], np.cumsum(np.asarray(counts, dtype=np.int64))]).astype(np.int32)
    return _Col(rr.LineStrips3D.descriptor_strips(), pa.ListArray.from_arrays(pa.array(rows), inner))


class SeriesStyle:
    """An archetype's components, sent on the first row of a series only."""

    def __init__(self, archetype):
        self.archetype = archetype
        self.batches = [(b.component_descriptor(), b.as_arrow_array())
                        for b in archetype.as_component_batches()]
        self._cache: dict[str, list] = {}

    def columns(self, n_rows: int) -> list[_Col]:
        """Columns of ``n_rows`` rows: the style on the first, null on the others (slices of
        one prebuilt column, so this costs next to nothing per series)."""
        import pyarrow as pa

        have = self._cache.get("cols")
        if have is None or len(have[0].as_arrow_array()) < n_rows:
            n = max(n_rows, 2 * (len(have[0].as_arrow_array()) if have else 1024))
            mask = np.ones(n, dtype=bool)
            mask[0] = False
            mask = pa.array(mask)
            have = []
            for desc, values in self.batches:
                offsets = np.full(n + 1, len(values), dtype=np.int32)
                offsets[0] = 0
                have.append(_Col(desc, pa.ListArray.from_arrays(pa.array(offsets), values, mask=mask)))
            self._cache["cols"] = have
        return [_Col(c.component_descriptor(), c.as_arrow_array()[:n_rows]) for c in have]


class SeriesBatch:
    """Many series (one entity each) sent with one `send_columns` call per entity, their
    arrow arrays built in bulk and sliced (zero-copy) per entity."""

    def __init__(self, static_styles: bool = False, styled: set[str] | None = None):
        """``static_styles``: log each style once, statically, instead of on the first row (for a
        live spin, where a series may be sent again and the first-row style would not carry);
        ``styled``: the paths whose static style is already logged (kept by the caller across
        batches, so a series sent again does not send its style again)."""
        self.static_styles = static_styles
        self.styled = set() if styled is None else styled
        self.items: list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None, SeriesStyle | None]] = []

    def add(self, path: str, t: np.ndarray, y: np.ndarray, colors: np.ndarray | None = None,
            style: SeriesStyle | None = None) -> None:
        """Queue the series ``y`` (one value per row, or (n, k) for k series in one entity) at
        times ``t``, with per-row RGB ``colors`` and a ``style``; an empty series is skipped."""
        if len(t):
            self.items.append((path, np.asarray(t, dtype=float), np.asarray(y, dtype=float), colors, style))

    def send(self, rec) -> int:
        """Send what is queued (one `send_columns` call per entity); returns how many series."""
        import pyarrow as pa
        import rerun as rr

        if not self.items:
            return 0
        lengths = np.array([len(it[1]) for it in self.items])
        starts = np.concatenate([[0], np.cumsum(lengths)])
        t_all = np.concatenate([it[1] for it in self.items])
        times = pa.array(np.round(t_all * 1e9).astype(np.int64), type=pa.duration("ns"))
        widths = np.array([1 if it[2].ndim == 1 else it[2].shape[1] for it in self.items])
        values = pa.array(np.concatenate([it[2].ravel() for it in self.items]))
        scalars = pa.ListArray.from_arrays(
            pa.array(np.concatenate([[0], np.cumsum(np.repeat(widths, lengths))]).astype(np.int32)), values)
        has_c = [it[3] is not None for it in self.items]
        if any(has_c):
            packed = np.concatenate([pack_rgb(it[3]) if it[3] is not None
                                     else np.zeros(len(it[1]), np.uint32) for it in self.items])
            colors = pa.ListArray.from_arrays(pa.array(np.arange(len(t_all) + 1, dtype=np.int32)),
                                              pa.array(packed, type=pa.uint32()))
        d_scalars, d_colors = rr.Scalars.descriptor_scalars(), rr.SeriesPoints.descriptor_colors()
        for k, (path, _, _, c, style) in enumerate(self.items):
            a, n = int(starts[k]), int(lengths[k])
            cols = [_Col(d_scalars, scalars[a:a + n])]
            if c is not None:
                cols.append(_Col(d_colors, colors[a:a + n]))
            if style is not None and not self.static_styles:
                cols += style.columns(n)
            rec.send_columns(path, indexes=[_IndexSlice(times[a:a + n])], columns=cols)
            if style is not None and self.static_styles and path not in self.styled:
                rec.log(path, style.archetype, static=True)
                self.styled.add(path)
        sent = len(self.items)
        self.items = []
        return sent
