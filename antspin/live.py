"""Locating during a spin: reads arrive as a stream, estimates as the beam passes each tag.

`LiveLocator` keeps every read fed to it. A target is *passed* in a spin once the beam has
turned the block gap + ``window_deg`` beyond the tag's strongest read (the §5.2 window is
then complete) and no read has come within ``passed_drop_db`` of that strongest one for
a block gap (`antspin.peaks.block_gap_s`): the beam's half-power edge has moved off the
tag. Silence is not required, since back lobe and reflections keep a tag faintly read
all the way round; and a strongest read so far from the back lobe does not pass, since
reads stay near it until the main lobe comes. A spin that has ended has passed all.
A target is located when it is passed in every spin and its reference tags are passed
too; the method then runs on that tag alone. A tag read again later (a 360-degree spin
comes back round to where it started; a reference seen once more) is located anew at
`finish`, so the final estimates are exactly those `locate` gives on the whole capture.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import numpy as np

from .capture import Capture
from .estimate import Estimates, TagEstimate
from .methods import get_method
from .peaks import PeakParams, block_gap_s
from .reads import Read, Reads, concat_reads
from .scene import Scene, Spin


@dataclasses.dataclass
class _Seen:
    """A tag in one spin, so far."""

    first_t_s: float = math.inf
    last_t_s: float = -math.inf
    best_t_s: float = math.nan
    best_rssi_dbm: float = -math.inf
    strong_t_s: float = -math.inf  # the last read within passed_drop_db of the best so far


class LiveLocator:
    """Feed it read batches; it returns targets as the beam passes them.

    ``passed_drop_db``: 6 dB two-way is the one-way -3 dB edge of the beam.
    """

    def __init__(self, scene: Scene, method: str = "paper", passed_drop_db: float = 6.0,
                 motion: dict[str, tuple[np.ndarray, np.ndarray]] | None = None, **options):
        self.scene = scene
        self.motion = motion if motion is not None else {}  # encoder reports, as Capture.motion
        self.passed_drop_db = passed_drop_db
        self.method = get_method(method, **options)
        self._peaks = getattr(self.method.options, "peaks", None) or PeakParams()
        self._batches: list[Reads] = []
        self._seen: dict[tuple[str, str], _Seen] = {}  # (epc, spin id)
        self._located: dict[str, TagEstimate] = {}
        self._warned: dict[str, dict[str, str]] = {}  # per located target: its last locate's capture warnings
        self._counts: dict[str, int] = {}  # reads so far per EPC
        self._used: dict[str, dict[str, int]] = {}  # per located target: the counts it used
        self.now_s = -math.inf

    # ------------------------------------------------------------------ bookkeeping

    def _spins_at(self, antenna: str, t_s: np.ndarray) -> list[tuple[Spin, np.ndarray]]:
        return [(s, (t_s >= s.t_start_s) & (t_s <= s.t_end_s)) for s in self.scene.spins
                if s.antenna == antenna]

    def _note(self, batch: Reads) -> None:
        for a_code, antenna in enumerate(batch.antenna_ids):
            on_antenna = batch.antenna == a_code
            for spin, inside in self._spins_at(antenna, batch.t_s):
                sel = np.flatnonzero(on_antenna & inside)
                for e_code in np.unique(batch.epc[sel]):
                    k = sel[batch.epc[sel] == e_code]
                    self._counts[batch.epcs[e_code]] = self._counts.get(batch.epcs[e_code], 0) + k.size
                    seen = self._seen.setdefault((batch.epcs[e_code], spin.id), _Seen())
                    seen.first_t_s = min(seen.first_t_s, float(batch.t_s[k[0]]))
                    seen.last_t_s = max(seen.last_t_s, float(batch.t_s[k[-1]]))
                    rssi = batch.rssi_dbm[k]
                    running = np.maximum.accumulate(np.maximum(rssi, seen.best_rssi_dbm))
                    strong = np.flatnonzero(rssi >= running - self.passed_drop_db)
                    if strong.size:
                        seen.strong_t_s = max(seen.strong_t_s, float(batch.t_s[k[strong[-1]]]))
                    j = int(np.argmax(rssi))
                    if rssi[j] > seen.best_rssi_dbm:
                        seen.best_rssi_dbm, seen.best_t_s = float(rssi[j]), float(batch.t_s[k[j]])

    def _passed(self, epc: str, spin: Spin) -> bool:
        """Has the beam finished with ``epc`` in ``spin``?"""
        if self.now_s >= spin.t_end_s:
            return True
        if self.now_s < spin.t_start_s:
            return False
        seen = self._seen.get((epc, spin.id))
        if seen is None:
            return False  # may still come into view
        gap_s = block_gap_s(spin, self._peaks)
        window_s = self._peaks.window_deg / math.degrees(spin.rate_rad_s)
        return (self.now_s - seen.strong_t_s > gap_s
                and self.now_s - seen.best_t_s > gap_s + window_s)

    def _ready(self, epc: str) -> bool:
        return all(self._passed(epc, s) for s in self.scene.spins)

    # ------------------------------------------------------------------ stream

    def feed(self, batch: Reads | Iterable[Read], now_s: float | None = None) -> list[TagEstimate]:
        """Add a batch of reads; returns the targets located because of it.

        ``now_s``: the capture clock now (default: the latest read), so a quiet spell
        still advances the beam.
        """
        if not isinstance(batch, Reads):
            batch = Reads.from_reads(list(batch))
        if len(batch):
            self._batches.append(batch)
            self._note(batch)
            self.now_s = max(self.now_s, float(batch.t_s[-1]))
        if now_s is not None:
            self.now_s = max(self.now_s, now_s)
        ready = [t for t in self.scene.targets if t.epc not in self._located and self._ready(t.epc)
                 and all(self._ready(r.epc) for r in self.scene.references_for(t))]
        return self._locate(ready)

    def _locate(self, targets) -> list[TagEstimate]:
        if not targets:
            return []
        epcs = {t.epc for t in targets}
        for t in targets:
            epcs.update(r.epc for r in self.scene.references_for(t))
        tags = [t for t in self.scene.tags if t.epc in epcs and (t.is_reference or t in targets)]
        reads = self.reads()
        keep = np.isin(np.asarray(reads.epcs, dtype=object)[reads.epc], list(epcs)) if len(reads) else []
        sub = Capture(dataclasses.replace(self.scene, tags=tags), reads.take(keep) if len(reads) else reads,
                      motion=self.motion)
        est = self.method.locate(sub)
        for t in est.tags:
            self._located[t.epc] = t
            self._warned[t.epc] = dict(est.warnings)
            self._used[t.epc] = {e: self._counts.get(e, 0) for e in self._inputs(t.epc)}
        return est.tags

    def _inputs(self, epc: str) -> list[str]:
        return [epc, *(r.epc for r in self.scene.references_for(self.scene.tag(epc)))]

    def _stale(self) -> list:
        """Located targets whose reads (or their references') grew since."""
        return [t for t in self.scene.targets if t.epc in self._used and any(
            self._counts.get(e, 0) != n for e, n in self._used[t.epc].items())]

    def reads(self) -> Reads:
        """Every read so far, as one time-sorted table (batches merged on demand)."""
        if len(self._batches) > 1:
            self._batches = [concat_reads(self._batches)]
        return self._batches[0] if self._batches else Reads.empty()

    def finish(self) -> Estimates:
        """The spin is over: locate whatever is left and return all estimates."""
        self.now_s = math.inf
        self.feed(Reads.empty())
        self._locate(self._stale())
        return self.estimates()

    def estimates(self) -> Estimates:
        """What is located so far, in the scene's target order, with the capture warnings of
        each tag's last locate."""
        tags = [self._located[t.epc] for t in self.scene.targets if t.epc in self._located]
        warnings: dict[str, str] = {}
        for t in tags:
            warnings.update(self._warned.get(t.epc, {}))
        return Estimates(self.method.name, tags, [], self.method.options_dict(), warnings)
