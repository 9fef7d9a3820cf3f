"""The daemon's assemble-and-validate stage: data frames → flagged samples.

Stage: assemble and validate.  Thread ownership: the slice thread only.

The frames of the three nodes are placed by their sequence counters
(:class:`daq.assembler.SampleAssembler`, :mod:`daq.sequence`); a sample is
out when its three frames are in or its reorder window has passed.  The
dynamometers' tare is applied, then the validation rules every path shares
(:mod:`daq.validate`): an implausible encoder jump nulls the angle and flags
it, a channel repeating bit for bit is flagged stuck.  The result is a
:class:`Validated` batch on the session's index (0 at the first sample).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from contract.streams import FLAG_ENC_GLITCH, FLAG_STUCK
from daq.assembler import AssemblerCounts, SampleAssembler
from daq.decode import DataPart
from daq.derive import apply_tare
from daq.validate import EncoderGlitches, StuckChannels


@dataclass
class Validated:
    """Consecutive samples, tared and flagged."""

    index: np.ndarray                 # the assembler's absolute index
    idx: np.ndarray                   # the session's index (0 at the first sample)
    values: dict[str, np.ndarray]     # the assembler's fields, forces tared
    flags: np.ndarray
    events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.idx)


class SampleStage:
    def __init__(self, window: int, tare: tuple[float, float, float, float] | None):
        self.asm = SampleAssembler(window=window)
        self.tare = tare
        self.index0: int | None = None      # the session's first sample (absolute)
        self.glitches = EncoderGlitches()   # the slice thread's (the live path has its own)
        self.stuck = StuckChannels()        # likewise

    @property
    def counts(self) -> AssemblerCounts:
        return self.asm.counts

    @property
    def newest(self) -> int:
        """The newest sample seen (absolute; 0 before any)."""
        return max(self.asm.newest, 0)

    def start_at(self, index0: int | None) -> None:
        """The session starts at this sample (the live path saw it first)."""
        if self.index0 is None and index0 is not None:
            self.index0 = index0

    def add(self, parts: list[DataPart]) -> None:
        self.asm.add_frames(parts)

    def session_index(self, seq: np.ndarray) -> np.ndarray:
        """Another node's sample counters (the potentiometer's) on the session's index."""
        absx = self.asm.unwrap(seq)
        base = self.index0 if self.index0 is not None else (self.asm.cursor or int(absx[0]))
        return absx - base

    def pop(self, at_stop: bool = False) -> Validated | None:
        """The samples that are ready (all of them at the stop), validated."""
        s = self.asm.pop_ready(force=at_stop, at_stop=at_stop)
        events: list[tuple[str, dict[str, Any]]] = [(e.kind, e.info)
                                                    for e in self.asm.seq.events]
        self.asm.seq.events.clear()
        if len(s) == 0:
            return Validated(np.zeros(0, np.int64), np.zeros(0, np.int64), {},
                             np.zeros(0, np.int64), events) if events else None
        if self.index0 is None:
            self.index0 = int(s.index[0])
        v = s.values
        if self.tare is not None:
            apply_tare(v, self.tare)
        glitch = self.glitches.mark(s.index, v["crank_deg"])
        stuck = self.stuck.mark(v)
        events += [("sensor_stuck", {"pedal": p}) for p in self.stuck.new_episodes]
        self.stuck.new_episodes.clear()
        flags = s.flags | np.where(glitch, FLAG_ENC_GLITCH, 0) | np.where(stuck, FLAG_STUCK, 0)
        return Validated(s.index, s.index - self.index0, v, flags, events)
