"""Tag reads: one `Read` as it streams from a reader, `Reads` as columns for the engine."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Read:
    """One tag read as a reader reports it; NaN where the reader gives no value."""

    t_s: float
    antenna: str
    epc: str
    rssi_dbm: float
    phase_rad: float = math.nan
    doppler_hz: float = math.nan
    channel_mhz: float = math.nan


@dataclass
class Reads:
    """All reads of a capture as columns, sorted by time.

    ``antenna`` and ``epc`` are integer codes into ``antenna_ids`` and ``epcs``.
    """

    t_s: np.ndarray
    antenna: np.ndarray
    epc: np.ndarray
    rssi_dbm: np.ndarray
    phase_rad: np.ndarray
    doppler_hz: np.ndarray
    channel_mhz: np.ndarray
    antenna_ids: tuple[str, ...]
    epcs: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.t_s.size)

    @classmethod
    def empty(cls, antenna_ids=(), epcs=()) -> Reads:
        f = np.empty(0)
        i = np.empty(0, dtype=np.int32)
        return cls(f, i, i, f, f, f, f, tuple(antenna_ids), tuple(epcs))

    @classmethod
    def from_reads(cls, reads: list[Read]) -> Reads:
        """Columns from a list of single reads (a stream collected so far)."""
        if not reads:
            return cls.empty()
        antenna_ids, antenna = np.unique([r.antenna for r in reads], return_inverse=True)
        epcs, epc = np.unique([r.epc for r in reads], return_inverse=True)
        col = np.array(
            [(r.t_s, r.rssi_dbm, r.phase_rad, r.doppler_hz, r.channel_mhz) for r in reads],
            dtype=float,
        )
        order = np.argsort(col[:, 0], kind="stable")
        return cls(
            t_s=col[order, 0],
            antenna=antenna[order].astype(np.int32),
            epc=epc[order].astype(np.int32),
            rssi_dbm=col[order, 1],
            phase_rad=col[order, 2],
            doppler_hz=col[order, 3],
            channel_mhz=col[order, 4],
            antenna_ids=tuple(str(a) for a in antenna_ids),
            epcs=tuple(str(e) for e in epcs),
        )

    def take(self, index: np.ndarray) -> Reads:
        """The reads at ``index`` (an integer or boolean array), codes unchanged."""
        return Reads(
            self.t_s[index], self.antenna[index], self.epc[index], self.rssi_dbm[index],
            self.phase_rad[index], self.doppler_hz[index], self.channel_mhz[index],
            self.antenna_ids, self.epcs,
        )

    def group_by_tag_antenna(self) -> dict[tuple[str, str], np.ndarray]:
        """Indices of each (epc, antenna) pair's reads, in time order; one sort, no Python scan."""
        key = self.epc.astype(np.int64) * max(len(self.antenna_ids), 1) + self.antenna
        if key.size and 0 <= int(key.min()) and int(key.max()) < 1 << 16:
            key = key.astype(np.uint16)  # numpy's stable sort of 16-bit keys is a radix sort: 10x faster
        order = np.argsort(key, kind="stable")  # stable: keeps time order within a group
        sorted_key = key[order]
        bounds = np.flatnonzero(np.diff(sorted_key)) + 1
        starts = np.concatenate([[0], bounds])
        ends = np.concatenate([bounds, [key.size]])
        groups = {}
        n_ant = max(len(self.antenna_ids), 1)
        for s, e in zip(starts, ends, strict=True):
            if s == e:
                continue
            k = int(sorted_key[s])
            groups[(self.epcs[k // n_ant], self.antenna_ids[k % n_ant])] = order[s:e]
        return groups


def concat_reads(parts: list[Reads]) -> Reads:
    """Join batches whose code tables differ (as a stream delivers them), sorted by time."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return Reads.empty()
    antenna_ids = tuple(dict.fromkeys(a for p in parts for a in p.antenna_ids))
    epcs = tuple(dict.fromkeys(e for p in parts for e in p.epcs))
    a_index = {a: i for i, a in enumerate(antenna_ids)}
    e_index = {e: i for i, e in enumerate(epcs)}
    antenna = np.concatenate([np.array([a_index[a] for a in p.antenna_ids], dtype=np.int32)[p.antenna]
                              for p in parts])
    epc = np.concatenate([np.array([e_index[e] for e in p.epcs], dtype=np.int32)[p.epc] for p in parts])
    cols = {k: np.concatenate([getattr(p, k) for p in parts])
            for k in ("t_s", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz")}
    order = np.argsort(cols["t_s"], kind="stable")
    return Reads(cols["t_s"][order], antenna[order], epc[order], cols["rssi_dbm"][order],
                 cols["phase_rad"][order], cols["doppler_hz"][order], cols["channel_mhz"][order],
                 antenna_ids, epcs)
