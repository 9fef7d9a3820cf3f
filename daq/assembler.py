"""Assemble 1 kHz samples from encoder and pedal frames by sequence counter.

Stage: assemble.  Thread ownership: the slice thread (``daq-slices``) only.

Frames of one sample share a 16-bit ``Seq``.  The assembler unwraps it to an
absolute sample index, tolerates reordering within ``window`` samples,
counts duplicates and late frames, and emits samples strictly in order.  A frame
that comes after its sample was emitted is a duplicate if the sample had that part
and late if it had not, so the counts do not depend on how frames were sliced.  A
sample whose frames did not all arrive within the window is emitted with the
missing parts flagged and NaN in their fields — never filled in.  A sample
of which no frame arrived is counted as dropped and emitted as all-NaN so
that every consumer sees the gap.

Everything is vectorised per batch of frames: no per-frame Python work.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from contract.streams import FLAG_NO_ENC, FLAG_NO_PL, FLAG_NO_PR, FLAG_SATURATED
from daq.sequence import SeqClock

# A sample's parts, as bits: the encoder's and each pedal's frame.  A missing part's
# flag (contract.streams) is the same bit.
ENC, PR, PL = FLAG_NO_ENC, FLAG_NO_PR, FLAG_NO_PL
ALL = ENC | PR | PL

FIELDS = {
    ENC: ("crank_deg", "phi_r_deg", "phi_l_deg"),
    PR: ("fn_r", "ft_r", "st_r"),
    PL: ("fn_l", "ft_l", "st_l"),
}


@dataclass
class AssemblerCounts:
    duplicates: int = 0
    late: int = 0
    dropped_samples: int = 0
    incomplete_samples: int = 0
    missing_frames: dict[str, int] = field(default_factory=lambda: {"encoder": 0, "pedal_r": 0,
                                                                    "pedal_l": 0})
    seq_resyncs: int = 0   # a jump beyond the buffer (a long outage): the cursor restarts
    seq_outliers: int = 0  # frames whose counter was wrong once (daq.sequence)
    seq_realigned: dict[str, int] = field(default_factory=lambda: {"encoder": 0, "pedal_r": 0,
                                                                   "pedal_l": 0})
    reordered: int = 0     # frames that arrived after a later sample's frame of the same kind
    cut_at_stop: int = 0   # the newest sample, cut by the stop itself (not a loss)


@dataclass
class Samples:
    """A batch of consecutive samples (structure of arrays)."""

    index: np.ndarray          # absolute sample index, int64
    present: np.ndarray        # uint8 mask of ENC | PR | PL
    values: dict[str, np.ndarray]
    ts: np.ndarray             # adapter timestamp of the first frame received, s (NaN if none)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def flags(self) -> np.ndarray:
        f = (~self.present) & ALL
        sat = ((np.nan_to_num(self.values["st_r"]).astype(np.int64) |
                np.nan_to_num(self.values["st_l"]).astype(np.int64)) & 1) * FLAG_SATURATED
        return f.astype(np.int64) | sat


class SampleAssembler:
    def __init__(self, window: int = 20, capacity: int = 8192):
        if capacity <= 2 * window:
            raise ValueError("capacity must exceed twice the window")
        self.window = window
        self.R = capacity
        self.abs_idx = np.full(capacity, -1, dtype=np.int64)
        self.mask = np.zeros(capacity, dtype=np.uint8)
        self.ts = np.full(capacity, np.nan)
        names = [n for f in FIELDS.values() for n in f]
        self.buf = {n: np.full(capacity, np.nan) for n in names}
        # What each slot last emitted: a frame that comes after its sample went out is
        # a duplicate if that part was in it, else late (however the frames were sliced).
        self.out_idx = np.full(capacity, -1, dtype=np.int64)
        self.out_mask = np.zeros(capacity, dtype=np.uint8)
        self.cursor: int | None = None   # next absolute index to emit
        self.newest = -1
        self.newest_by_kind = {ENC: -1, PR: -1, PL: -1}
        self.counts = AssemblerCounts()
        self._pending_flush: Samples | None = None
        # Each node's counter onto the sample index, outliers held back (daq.sequence).
        self.seq = SeqClock(window)

    def unwrap(self, seq: np.ndarray) -> np.ndarray:
        """Absolute sample indices of 16-bit sequence counters (nearest to the newest)."""
        return self._unwrap(seq)

    def _unwrap(self, seq: np.ndarray) -> np.ndarray:
        ref = self.newest if self.newest >= 0 else int(seq[0])
        d = ((seq.astype(np.int64) - ref + 32768) & 0xFFFF) - 32768
        return ref + d

    def add(self, kind: int, seq: np.ndarray, values: tuple[np.ndarray, ...], ts: np.ndarray) -> None:
        """Add frames of one kind (``ENC``/``PR``/``PL``) with their decoded fields."""
        self.add_frames([(kind, seq, values, ts, np.arange(len(seq)))])

    def add_frames(self, parts: list[tuple[int, np.ndarray, tuple[np.ndarray, ...], np.ndarray,
                                           np.ndarray]]) -> None:
        """Add one slice's data frames: ``(kind, seq, values, ts, position)`` per kind,
        ``position`` being each frame's place in arrival order.

        Each node's counter goes through the sequence rule (:mod:`daq.sequence`): in
        one vector step per node when every node simply continues, else frame by
        frame in arrival order, as the live path sees them."""
        parts = [p for p in parts if len(p[1])]
        if not parts:
            return
        clock = self.seq
        raws = [clock.continues(kind, seq) for kind, seq, *_ in parts]
        if all(r is not None for r in raws):
            leads = _leader(parts, [r + clock.nodes[p[0]].offset for p, r in  # type: ignore
                                    zip(parts, raws, strict=True)])
            for (kind, _seq, values, ts, _pos), raw in zip(parts, raws, strict=True):
                assert raw is not None
                self._place(kind, clock.take(kind, raw, leads.get(kind)), values, ts)
        else:
            kinds = np.concatenate([np.full(len(p[1]), p[0]) for p in parts])
            seqs = np.concatenate([p[1] for p in parts])
            pos = np.concatenate([p[4] for p in parts])
            row = np.concatenate([np.arange(len(p[1])) for p in parts])
            by_kind = {p[0]: p for p in parts}
            got: dict[int, list[tuple[int, Any]]] = {p[0]: [] for p in parts}
            for j in np.argsort(pos, kind="stable").tolist():
                kind = int(kinds[j])
                p = by_kind[kind]
                r = int(row[j])
                item = (tuple(v[r] for v in p[2]), float(p[3][r]))
                for a, it in clock.feed(kind, int(seqs[j]), item):
                    got[kind].append((a, it))
            for kind, placed in got.items():
                if not placed:
                    continue
                p = by_kind[kind]
                absx = np.fromiter((a for a, _ in placed), dtype=np.int64, count=len(placed))
                vals = tuple(np.array([it[0][i] for _, it in placed], dtype=v.dtype)
                             for i, v in enumerate(p[2]))
                tss = np.array([it[1] for _, it in placed])
                self._place(kind, absx, vals, tss)
        self.counts.seq_outliers = clock.outliers
        self.counts.seq_realigned = clock.realigned

    def _place(self, kind: int, absx: np.ndarray, values: tuple[np.ndarray, ...],
               ts: np.ndarray) -> None:
        # Out of order within the window is normal on a busy bus; it is counted, not an error.
        prev = np.maximum.accumulate(np.concatenate([[self.newest_by_kind[kind]], absx]))[:-1]
        self.counts.reordered += int((absx < prev).sum())
        self.newest_by_kind[kind] = max(self.newest_by_kind[kind], int(absx.max()))
        if self.cursor is None:
            self.cursor = int(absx.min())
        late = absx < self.cursor
        if late.any():
            la = absx[late]
            ls = la % self.R
            dup = (self.out_idx[ls] == la) & ((self.out_mask[ls] & kind) != 0)
            self.counts.duplicates += int(dup.sum())
            self.counts.late += int((~dup).sum())
            keep = ~late
            absx, ts = absx[keep], ts[keep]
            values = tuple(v[keep] for v in values)
            if len(absx) == 0:
                return
        if absx.max() >= self.cursor + self.R - self.window:
            # A jump beyond the buffer (a long outage or a reset node): emit
            # what is pending as incomplete, then restart the cursor.
            self.counts.seq_resyncs += 1
            self._resync(int(absx.min()))
        if len(absx) == 1 or bool((absx[1:] > absx[:-1]).all()):
            # The usual case, in order and no repeats: what np.unique would return, for
            # a tenth of its cost (it sorts).
            uniq, first = absx, np.arange(len(absx))
        else:
            uniq, first, cnt = np.unique(absx, return_index=True, return_counts=True)
            self.counts.duplicates += int((cnt - 1).sum())
        slots = uniq % self.R
        stale = self.abs_idx[slots] != uniq
        if stale.any():
            s = slots[stale]
            self.abs_idx[s] = uniq[stale]
            self.mask[s] = 0
            self.ts[s] = np.nan
            for b in self.buf.values():
                b[s] = np.nan
        already = (self.mask[slots] & kind) != 0
        if already.any():
            self.counts.duplicates += int(already.sum())
        w = ~already
        s, src = slots[w], first[w]
        for name, v in zip(FIELDS[kind], values, strict=True):
            self.buf[name][s] = v[src]
        self.mask[s] |= kind
        tsw = ts[src]
        self.ts[s] = np.where(np.isnan(self.ts[s]), tsw, np.minimum(self.ts[s], tsw))
        self.newest = max(self.newest, int(uniq.max()))

    def _resync(self, new_cursor: int) -> None:
        self._pending_flush = self.pop_ready(force=True)
        self.cursor = new_cursor
        self.newest = max(self.newest, new_cursor - 1)

    def pop_ready(self, force: bool = False, at_stop: bool = False) -> Samples:
        """Samples that are complete, or whose window has expired, in order.

        ``force`` emits everything up to the newest index (end of session).  With
        ``at_stop`` too, a partial newest sample — its last frames were still on the
        wire when acquisition stopped — is left out and counted as ``cut_at_stop``
        rather than as an incomplete sample.
        """
        if at_stop:
            self.seq.flush()
            self.counts.seq_outliers = self.seq.outliers
        flushed = self._pending_flush
        self._pending_flush = None
        if self.cursor is None or self.newest < self.cursor:
            return flushed if flushed is not None else self._empty()
        idx = np.arange(self.cursor, self.newest + 1, dtype=np.int64)
        slots = idx % self.R
        mine = self.abs_idx[slots] == idx
        present = np.where(mine, self.mask[slots], 0).astype(np.uint8)
        if force:
            n = len(idx)
            if at_stop and n and present[-1] not in (0, ALL) and int(idx[-1]) == self.newest:
                n -= 1
                self.counts.cut_at_stop += 1
                self.abs_idx[slots[-1]] = -1
        else:
            waiting = (present != ALL) & (idx > self.newest - self.window)
            n = int(np.argmax(waiting)) if waiting.any() else len(idx)
        if n == 0:
            return flushed if flushed is not None else self._empty()
        idx, slots, present, mine = idx[:n], slots[:n], present[:n], mine[:n]
        vals = {k: np.where(mine, b[slots], np.nan) for k, b in self.buf.items()}
        # A part that did not arrive stays NaN even if the slot held older data.
        for kind, names in FIELDS.items():
            gone = (present & kind) == 0
            for name in names:
                vals[name][gone] = np.nan
        ts = np.where(mine, self.ts[slots], np.nan)
        self.out_idx[slots], self.out_mask[slots] = idx, present
        self.abs_idx[slots] = -1
        self.cursor = int(idx[-1]) + 1
        c = self.counts
        c.dropped_samples += int((present == 0).sum())
        partial = (present != 0) & (present != ALL)
        c.incomplete_samples += int(partial.sum())
        c.missing_frames["encoder"] += int(((present & ENC) == 0).sum())
        c.missing_frames["pedal_r"] += int(((present & PR) == 0).sum())
        c.missing_frames["pedal_l"] += int(((present & PL) == 0).sum())
        out = Samples(idx, present, vals, ts)
        if flushed is not None and len(flushed):
            out = concat([flushed, out])
        return out

    @staticmethod
    def _empty() -> Samples:
        names = [n for f in FIELDS.values() for n in f]
        return Samples(np.zeros(0, np.int64), np.zeros(0, np.uint8),
                       {n: np.zeros(0) for n in names}, np.zeros(0))


def _leader(parts: list[Any], idx: list[np.ndarray]) -> dict[int, bool]:
    """Which node's frame of a sample comes first on the bus (from the newest sample
    every node has in this slice): the sequence rule's ``leads``."""
    if len(parts) < 2:
        return {}
    j = min(int(i.max()) for i in idx)
    first: dict[int, int] = {}
    for p, i in zip(parts, idx, strict=True):
        hit = np.flatnonzero(i == j)
        if not len(hit):
            return {}
        first[p[0]] = int(p[4][hit[0]])
    lead = min(first, key=lambda k: first[k])
    return {k: k == lead for k in first}


def concat(parts: list[Samples]) -> Samples:
    return Samples(
        np.concatenate([p.index for p in parts]),
        np.concatenate([p.present for p in parts]),
        {k: np.concatenate([p.values[k] for p in parts]) for k in parts[0].values},
        np.concatenate([p.ts for p in parts]),
    )
