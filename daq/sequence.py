"""Each node's 16-bit sequence counter onto the session's sample index.

Stage: assemble (the first step of it).  Thread ownership: none of its own.
Each path holds its own instance, as with :mod:`daq.validate`: the slice
thread's :class:`daq.assembler.SampleAssembler` and the receive thread's
:class:`daq.livepath.LivePath`.  Both see the same frames of a node in the
same order, so a frame is refused, held or re-indexed on ``crank/sample``
exactly as on the batched streams.

The rule (docs/faults.md):

- A frame whose counter is within ``window`` samples of its node's newest
  is taken as it is (reordering and single losses are normal on a bus).
- A frame further away, ahead or behind, is held as a *suspect*.  One
  counter that is wrong once (a bit error under a valid checksum, a
  firmware glitch) must not move the sample clock: when the node's next
  frame continues its old sequence, the suspect is discarded and counted as
  an outlier (``seq_outliers``, event ``seq_outlier`` naming the node).
- ``CONFIRM`` consecutive suspects confirm a new sequence.  Their frame
  timestamps then say where they belong: the other nodes' newest sample,
  advanced by the time since it.  When the node's own counter agrees (every
  node jumped together, as after an outage) it is kept; when it does not (a
  node that power-cycled and counts from 0 again, or one that jumped alone)
  the node is re-indexed onto the others' clock (``seq_realigned``, event
  ``seq_realigned``).  The held frames are then released, so a reset loses
  nothing but frames still in flight.
"""

from __future__ import annotations

import math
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
    last_ts: float = math.nan
    run: list[tuple[int, int, float, Any]] = field(default_factory=list)  # (raw, seq, ts, item)


@dataclass
class SeqEvent:
    kind: str                        # "seq_outlier" or "seq_realigned"
    info: dict[str, Any]


class SeqClock:
    """Sample indices of frames, by node (``ENC``/``PR``/``PL`` of the assembler)."""

    def __init__(self, window: int, dt: float):
        self.window = window
        self.dt = dt
        self.nodes: dict[int, _Node] = {k: _Node() for k in NODE_NAMES}
        self.outliers = 0
        self.realigned = {name: 0 for name in NODE_NAMES.values()}
        self.events: list[SeqEvent] = []     # for the owner to drain

    # ------------------------------------------------------------- per frame
    def feed(self, kind: int, seq: int, ts: float, item: Any = None
             ) -> list[tuple[int, float, Any]]:
        """One frame: the ``(index, ts, item)`` that are now placed (none while it is
        held, several when it confirms a held run)."""
        n = self.nodes[kind]
        w = self.window
        if n.last_raw is None:
            ref = self._reference(kind)
            if ref is None or abs(seq - self._estimate(ref, ts)) <= w:
                return [self._take(n, seq, seq, ts, item)]
            raw = seq
        else:
            raw = n.last_raw + ((seq - n.last_raw + 32768) & 0xFFFF) - 32768
        if n.run:
            step = (seq - n.run[-1][1]) & 0xFFFF
            if 1 <= step <= w:
                n.run.append((n.run[-1][0] + step, seq, ts, item))
                return self._confirm(kind) if len(n.run) >= CONFIRM else []
            self._outliers(kind)
        if n.last_raw is not None and -w <= raw - n.last_raw <= w:
            return [self._take(n, raw, seq, ts, item)]
        n.run.append((raw, seq, ts, item))
        return []

    # ------------------------------------------------------------- per batch
    def map(self, kind: int, seq: np.ndarray, ts: np.ndarray, values: tuple[np.ndarray, ...]
            ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """A batch of one node's frames: ``(index, ts, values)`` of those placed now.
        A batch that continues the node's sequence (the usual one) is one vector step."""
        n = self.nodes[kind]
        if not n.run and n.last_raw is not None and len(seq):
            raw = n.last_raw + ((seq.astype(np.int64) - n.last_raw + 32768) & 0xFFFF) - 32768
            newest = np.maximum.accumulate(np.concatenate([[n.last_raw], raw]))[:-1]
            d = raw - newest
            if bool(((d >= -self.window) & (d <= self.window)).all()):
                j = int(np.argmax(raw))
                if raw[j] >= n.last_raw:
                    n.last_raw = int(raw[j])
                    n.last_abs = n.last_raw + n.offset
                    n.last_ts = float(ts[j])
                return raw + n.offset, ts, values
        out: list[tuple[int, float, Any]] = []
        for j in range(len(seq)):
            out.extend(self.feed(kind, int(seq[j]), float(ts[j]), tuple(v[j] for v in values)))
        idx = np.fromiter((o[0] for o in out), dtype=np.int64, count=len(out))
        tso = np.fromiter((o[1] for o in out), dtype=np.float64, count=len(out))
        vals = tuple(np.array([o[2][i] for o in out], dtype=v.dtype)
                     for i, v in enumerate(values))
        return idx, tso, vals

    def flush(self) -> None:
        """At the end: suspects never confirmed are outliers."""
        for k, n in self.nodes.items():
            if n.run:
                self._outliers(k)

    # ------------------------------------------------------------- internals
    def _take(self, n: _Node, raw: int, seq: int, ts: float, item: Any
              ) -> tuple[int, float, Any]:
        if n.last_raw is None or raw >= n.last_raw:
            n.last_raw, n.last_abs, n.last_ts = raw, raw + n.offset, ts
        return raw + n.offset, ts, item

    def _reference(self, kind: int) -> _Node | None:
        """The other node heard from most recently (its newest sample and time)."""
        others = [m for k, m in self.nodes.items() if k != kind and m.last_raw is not None
                  and math.isfinite(m.last_ts)]
        return max(others, key=lambda m: m.last_ts) if others else None

    def _estimate(self, ref: _Node, ts: float) -> int:
        return ref.last_abs + round((ts - ref.last_ts) / self.dt)

    def _outliers(self, kind: int) -> None:
        n = self.nodes[kind]
        self.outliers += len(n.run)
        expected = None if n.last_raw is None else (n.last_raw + 1) & 0xFFFF
        self.events.append(SeqEvent("seq_outlier", {
            "node": NODE_NAMES[kind], "seq": [r[1] for r in n.run], "expected_seq": expected}))
        n.run.clear()

    def _confirm(self, kind: int) -> list[tuple[int, float, Any]]:
        n = self.nodes[kind]
        raw0, seq0, ts0, _ = n.run[0]
        own = raw0 + n.offset
        ref = self._reference(kind)
        if ref is not None:
            est = self._estimate(ref, ts0)
            tol = self.window + 0.02 * abs(ts0 - ref.last_ts) / self.dt
            if abs(own - est) > tol:
                shift = est - own
                n.offset += shift
                name = NODE_NAMES[kind]
                self.realigned[name] += 1
                behind = n.last_raw is not None and raw0 < n.last_raw
                self.events.append(SeqEvent("seq_realigned", {
                    "node": name, "seq": seq0, "index_shift": shift,
                    "reason": "counter reset" if behind and seq0 < CONFIRM + self.window
                    else "counter jumped"}))
        run, n.run = n.run, []
        n.last_raw = None          # the run is the node's sequence from now on
        return [self._take(n, raw, seq, ts, item) for raw, seq, ts, item in run]
