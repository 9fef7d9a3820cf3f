"""Each node's 16-bit sequence counter onto the session's sample index.

Stage: assemble (the first step of it).  Thread ownership: none of its own.
Each path holds its own instance, as with :mod:`daq.validate`: the slice
thread's :class:`daq.assembler.SampleAssembler` and the receive thread's
:class:`daq.livepath.LivePath`.  Both feed it a node's frames in arrival
order (the slice path interleaves the nodes whenever a decision depends on
it), so a frame is refused, held or re-indexed on ``crank/sample`` exactly
as on the batched streams.

The rule (docs/faults.md):

- A frame whose counter is within ``window`` samples of its node's newest
  is taken as it is (reordering and single losses are normal on a bus).
- A frame further away, ahead or behind, is held as a *suspect*.  One
  counter that is wrong once (a bit error under a valid checksum, a
  firmware glitch) must not move the sample clock: when the node's next
  frame continues its old sequence, the suspect is discarded and counted as
  an outlier (``seq_outliers``, event ``seq_outlier`` naming the node).
- ``CONFIRM`` consecutive suspects confirm a new sequence.  The other nodes
  say where it belongs.  If they jumped too (their own suspects agree, as
  after an outage) the node's counter is kept: the counters say how many
  samples the silence took.  If they carried on, the node alone jumped or
  restarted at 0 (a power cycle): it is re-indexed onto their newest sample
  (``seq_realigned``, event ``seq_realigned``).  The held frames are then
  released, so a reset loses nothing but the frames in flight.

Frame timestamps are not used: an adapter stamps on its own clock, and a
simulator running faster than real time on python-can's virtual bus stamps
frames as they are sent, so their spacing says nothing about samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

CONFIRM = 3     # consecutive frames that confirm a node's new sequence

NODE_NAMES = {1: "encoder", 2: "pedal_r", 4: "pedal_l"}


@dataclass
class _Node:
    offset: int = 0                  # session index = unwrapped counter + offset
    last_raw: int | None = None      # the newest unwrapped counter taken
    last_abs: int = -1
    leads: bool = False              # its frame of a sample comes before the other nodes'
    # Suspects, as candidate runs of consecutive counters: [(raw, seq, item), ...].
    # More than one, because a genuine new sequence may be interleaved with an outlier.
    runs: list[list[tuple[int, int, Any]]] = field(default_factory=list)


@dataclass
class SeqEvent:
    kind: str                        # "seq_outlier" or "seq_realigned"
    info: dict[str, Any]


class SeqClock:
    """Sample indices of frames, by node (``ENC``/``PR``/``PL`` of the assembler)."""

    def __init__(self, window: int):
        self.window = window
        self.nodes: dict[int, _Node] = {k: _Node() for k in NODE_NAMES}
        self.outliers = 0
        self.realigned = {name: 0 for name in NODE_NAMES.values()}
        self.events: list[SeqEvent] = []     # for the owner to drain
        self._pair = {k: tuple(m for kk, m in self.nodes.items() if kk != k) for k in NODE_NAMES}

    # ------------------------------------------------------ per frame, usual case
    def index(self, kind: int, seq: int) -> int | None:
        """The usual frame in one step: one that continues its node's sequence gets its
        index; None means it needs :meth:`feed` (a suspect, or the node's first)."""
        n = self.nodes[kind]
        lr = n.last_raw
        if lr is None or n.runs:
            return None
        d = ((seq - lr + 32768) & 0xFFFF) - 32768
        if d > self.window or d < -self.window:
            return None
        a = lr + d + n.offset
        if d >= 0:
            n.last_raw, n.last_abs = lr + d, a
            o1, o2 = self._pair[kind]
            n.leads = a > o1.last_abs and a > o2.last_abs
        return a

    # ------------------------------------------------------------- per frame
    def feed(self, kind: int, seq: int, item: Any = None) -> list[tuple[int, Any]]:
        """One frame, in arrival order: the ``(index, item)`` now placed (none while it
        is held, several when it confirms a held run)."""
        n = self.nodes[kind]
        if n.last_raw is None and not n.runs:
            return [self._take(kind, seq, item)]      # a node's first frame
        w = self.window
        ref = n.last_raw if n.last_raw is not None else n.runs[0][0][0]
        raw = ref + ((seq - ref + 32768) & 0xFFFF) - 32768
        if n.last_raw is not None and -w <= raw - n.last_raw <= w:
            if raw > n.last_raw and n.runs:
                self._outliers(kind)      # the old sequence goes on: the suspects were wrong
            # (A late frame of the old sequence leaves the suspects be: they may still
            # be confirmed, as after an outage that held a reordered frame back.)
            return [self._take(kind, raw, item)]
        for run in n.runs:
            step = (seq - run[-1][1]) & 0xFFFF
            if 1 <= step <= w:
                run.append((run[-1][0] + step, seq, item))
                return self._confirm(kind, run) if len(run) >= CONFIRM else []
        n.runs.append([(raw, seq, item)])
        if len(n.runs) > CONFIRM:         # bounded: the oldest candidate was an outlier
            self._outliers(kind, [n.runs.pop(0)])
        return []

    # ------------------------------------------------------------- per batch
    def continues(self, kind: int, seq: np.ndarray) -> np.ndarray | None:
        """The unwrapped counters of a batch of one node's frames if the batch simply
        continues its sequence (the usual case, decided in one vector step), else None."""
        n = self.nodes[kind]
        if n.runs or n.last_raw is None or not len(seq):
            return None
        raw = n.last_raw + ((seq.astype(np.int64) - n.last_raw + 32768) & 0xFFFF) - 32768
        newest = np.maximum.accumulate(np.concatenate([[n.last_raw], raw]))[:-1]
        d = raw - newest
        return raw if bool(((d >= -self.window) & (d <= self.window)).all()) else None

    def take(self, kind: int, raw: np.ndarray, leads: bool | None) -> np.ndarray:
        """Commit a batch :meth:`continues` accepted: its session indices."""
        n = self.nodes[kind]
        top = int(raw.max())
        if n.last_raw is None or top >= n.last_raw:
            n.last_raw, n.last_abs = top, top + n.offset
        if leads is not None:
            n.leads = leads
        return raw + n.offset

    def flush(self) -> None:
        """At the end: suspects never confirmed are outliers."""
        for k, n in self.nodes.items():
            if n.runs:
                self._outliers(k)

    # ------------------------------------------------------------- internals
    def _others(self, kind: int) -> list[_Node]:
        return [m for k, m in self.nodes.items() if k != kind and m.last_raw is not None]

    def _take(self, kind: int, raw: int, item: Any) -> tuple[int, Any]:
        n = self.nodes[kind]
        a = raw + n.offset
        if n.last_raw is None or raw >= n.last_raw:
            n.last_raw, n.last_abs = raw, a
            o1, o2 = self._pair[kind]     # (a node not heard from has last_abs -1)
            n.leads = a > o1.last_abs and a > o2.last_abs
        return a, item

    def _outliers(self, kind: int, runs: list[list[tuple[int, int, Any]]] | None = None
                  ) -> None:
        """Suspect runs that were never confirmed (all of the node's, by default)."""
        n = self.nodes[kind]
        if runs is None:
            runs, n.runs = n.runs, []
        seqs = [r[1] for run in runs for r in run]
        if not seqs:
            return
        self.outliers += len(seqs)
        expected = None if n.last_raw is None else (n.last_raw + 1) & 0xFFFF
        self.events.append(SeqEvent("seq_outlier", {
            "node": NODE_NAMES[kind], "seq": seqs, "expected_seq": expected}))

    def _confirm(self, kind: int, run: list[tuple[int, int, Any]]) -> list[tuple[int, Any]]:
        n = self.nodes[kind]
        w = self.window
        own = run[-1][0] + n.offset            # where the node's counter puts its newest frame
        others = self._others(kind)
        with_it: dict[int, list[tuple[int, int, Any]]] = {}   # other nodes that jumped too
        for k, m in self.nodes.items():
            if k != kind:
                for r in m.runs:
                    if abs(r[-1][0] + m.offset - own) <= w + CONFIRM:
                        with_it[k] = r
                        break
        newest = max((m.last_abs for m in self.nodes.values() if m.last_raw is not None),
                     default=-1)
        if with_it or not others:
            # Every node jumped together: an outage keeps its counters; a rig-wide
            # restart (behind what was placed) carries on after the newest sample.
            target = own if own >= newest - w else newest + len(run)
        elif abs(max(m.last_abs for m in others) - own) <= w:
            target = own                       # back in step with the others
        else:
            target = max(m.last_abs for m in others) + (1 if n.leads else 0)
        if target != own:
            shift = target - own
            for k, r in [(kind, run), *with_it.items()]:   # nodes that jumped together
                m = self.nodes[k]                          # move together
                m.offset += shift
                self.realigned[NODE_NAMES[k]] += 1
                behind = m.last_raw is not None and r[0][0] < m.last_raw
                self.events.append(SeqEvent("seq_realigned", {
                    "node": NODE_NAMES[k], "seq": r[0][1], "index_shift": shift,
                    "reason": "counter reset" if behind and r[0][1] <= w
                    else "counter jumped"}))
        n.runs.remove(run)
        self._outliers(kind)                   # any other candidate was wrong
        n.last_raw = None          # the run is the node's sequence from now on
        return [self._take(kind, raw, item) for raw, _seq, item in run]
