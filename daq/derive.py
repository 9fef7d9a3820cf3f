"""Streaming derivations on validated samples: angle, torque, cycles, residual, T_Eff.

Stage: derive.  Thread ownership: the slice thread only (the live path keeps
its own per-sample derivation of torque and angle through the same
:func:`pipeline.crank.crank_torque`).

The equations live in :mod:`pipeline` (crank geometry, the residual, the
potentiometer curve); this module only keeps the state a stream needs between
batches: :class:`CrankDerive` turns a validated batch into a
:class:`CrankBatch` with the cycles it completed, :class:`LoadDerive` turns
potentiometer frames into T_Eff.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from contract.streams import FLAG_SATURATED
from pipeline import cycles as cy
from pipeline.crank import crank_torque

TWO_PI = 2 * math.pi


class TEffCalibration(Protocol):
    """What the daemon needs of a potentiometer calibration (see ``calibration``)."""

    content_hash: str
    source_name: str
    source_text: str

    def t_eff(self, pot_v: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """T_Eff (N·m) from potentiometer volts and crank speed (rad/s)."""
        ...

    def tare_offsets(self) -> tuple[float, float, float, float] | None:
        """Dynamometer zero offsets (N): right normal, right tangential, left n, left t."""
        ...

    def tdc_offset_deg(self) -> float | None:
        """The encoder's reading at true TDC, if calibrated."""
        ...


#: The unwrapped angle is re-based at every this-many samples of the index: each
#: block of ``ANCHOR_SAMPLES`` is unwrapped from the last angle before it.  So the
#: angle's rounding depends on the sample index only, never on how the frames were
#: split into slices (live, replayed, or handed over a second at a time), and it is
#: the rounding of every recording made while the daemon was handed blocks of 50.
ANCHOR_SAMPLES = 50


class AngleUnwrapper:
    """Continuous crank angle (rad) from the wrapped encoder reading.

    ``tdc_offset_deg`` is the encoder's reading at true TDC; it is subtracted
    so that θ = 0 at TDC.  The result is the same to the last bit however the
    readings are split into calls (:data:`ANCHOR_SAMPLES`).
    """

    def __init__(self, tdc_offset_deg: float = 0.0):
        self.offset = math.radians(tdc_offset_deg)
        self.last: float | None = None      # the newest unwrapped angle
        self._block = -1                    # the anchor block being filled
        self._anchor: float | None = None   # the angle before it (None: the first)
        self._w = np.empty(0)               # its present readings so far (rad)

    def __call__(self, wrapped_deg: np.ndarray, index: np.ndarray | None = None
                 ) -> np.ndarray:
        """NaN (a missing encoder frame) stays NaN; present values are unwrapped.
        ``index``: the samples' index (default: one block per call)."""
        out = np.full(len(wrapped_deg), np.nan)
        ok = np.flatnonzero(np.isfinite(wrapped_deg))
        if len(ok) == 0:
            return out
        w = np.radians(wrapped_deg[ok]) - self.offset
        blocks = (np.asarray(index)[ok] // ANCHOR_SAMPLES if index is not None
                  else np.full(len(ok), self._block + 1))
        cuts = np.flatnonzero(np.diff(blocks)) + 1
        for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(ok)], strict=True):
            if blocks[lo] != self._block:
                self._block, self._anchor, self._w = int(blocks[lo]), self.last, np.empty(0)
            out[ok[lo:hi]] = self._extend(w[lo:hi])
        return out

    def _extend(self, w: np.ndarray) -> np.ndarray:
        """The block's readings so far and ``w`` unwrapped together from its anchor
        (the same arithmetic whether the block came in one call or several)."""
        seen = len(self._w)
        self._w = np.concatenate([self._w, w])
        if self._anchor is None:
            base = np.unwrap(self._w)
            # Start the first revolution at 0 ≤ θ < 2π.
            base -= TWO_PI * math.floor(base[0] / TWO_PI)
        else:
            seq = np.unwrap(np.concatenate([[self._anchor % TWO_PI], self._w]))
            base = seq[1:] - seq[0] + self._anchor
        self.last = float(base[-1])
        return base[seen:]


def apply_tare(values: dict[str, np.ndarray], offsets: tuple[float, float, float, float]) -> None:
    """Subtract the dynamometers' zero offsets in place (N)."""
    for name, off in zip(("fn_r", "ft_r", "fn_l", "ft_l"), offsets, strict=True):
        values[name] = values[name] - off


def torque_of(values: dict[str, np.ndarray], crank_length: float) -> np.ndarray:
    """Bilateral crank torque (N·m) of a sample batch; NaN where a part is missing."""
    return crank_torque(values["fn_r"], values["ft_r"], np.radians(values["phi_r_deg"]),
                        values["fn_l"], values["ft_l"], np.radians(values["phi_l_deg"]),
                        crank_length)


@dataclass(frozen=True)
class CompletedCycle:
    k: int
    t0: float
    t1: float
    index: np.ndarray      # sample indices inside the cycle
    t: np.ndarray
    residual: np.ndarray   # rad
    gaps: int              # samples missing inside the cycle

    @property
    def cadence_rpm(self) -> float:
        return 60.0 / (self.t1 - self.t0)


class CycleTracker:
    """Find TDC crossings in the stream and emit each completed cycle."""

    def __init__(self) -> None:
        self.idx = np.zeros(0, np.int64)
        self.t = np.zeros(0)
        self.th = np.zeros(0)

    def feed(self, index: np.ndarray, t: np.ndarray, theta: np.ndarray) -> list[CompletedCycle]:
        ok = np.isfinite(theta)
        if not ok.any():
            return []
        self.idx = np.concatenate([self.idx, index[ok]])
        self.t = np.concatenate([self.t, t[ok]])
        self.th = np.concatenate([self.th, theta[ok]])
        rev = np.floor(self.th[[0, -1]] / TWO_PI)
        if rev[1] - rev[0] < 2:   # no complete cycle yet
            return []
        out = []
        cycles = cy.segment_cycles(self.t, self.th)
        for c in cycles:
            sl = slice(c.i0, c.i1)
            r = cy.residual(self.t[sl], self.th[sl], c.t0, c.t1, c.k)
            gaps = int(self.idx[c.i1 - 1] - self.idx[c.i0] + 1 - (c.i1 - c.i0))
            out.append(CompletedCycle(c.k, c.t0, c.t1, self.idx[sl].copy(), self.t[sl].copy(),
                                      r, gaps))
        if cycles:
            keep = cycles[-1].i1 - 1   # the sample before the last TDC opens the next cycle
            self.idx, self.t, self.th = self.idx[keep:], self.t[keep:], self.th[keep:]
        return out


@dataclass
class CrankBatch:
    """One batch of samples, derived: the session's index and time, crank torque
    (N·m) and angle (deg from TDC, [0, 360)), flags, the tared pedal fields, and the
    cycles it completed."""

    idx: np.ndarray
    t: np.ndarray
    torque: np.ndarray
    angle_deg: np.ndarray
    flags: np.ndarray
    values: dict[str, np.ndarray]
    cycles: list[Cycle] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.idx)

    @property
    def saturated(self) -> int:
        return int(((self.flags & FLAG_SATURATED) != 0).sum())


@dataclass(frozen=True)
class Cycle:
    """A completed cycle on the session's index and clock."""

    k: int
    idx: np.ndarray
    t: np.ndarray
    t1: float
    residual_deg: np.ndarray
    cadence_rpm: float
    gaps: int


class CrankDerive:
    def __init__(self, crank_length: float, dt: float, tdc_offset_deg: float):
        self.L = crank_length
        self.dt = dt
        self.unwrap = AngleUnwrapper(tdc_offset_deg)
        self.tracker = CycleTracker()

    def derive(self, index: np.ndarray, idx: np.ndarray, values: dict[str, np.ndarray],
               flags: np.ndarray) -> CrankBatch:
        """``index`` absolute, ``idx`` on the session (they differ by a constant)."""
        theta = self.unwrap(values["crank_deg"], index)
        torque = torque_of(values, self.L)
        angle = np.degrees(np.mod(theta, TWO_PI))
        base = int(index[0] - idx[0]) if len(idx) else 0
        cycles = [Cycle(c.k, c.index - base, c.t - base * self.dt, c.t1 - base * self.dt,
                        np.degrees(c.residual), c.cadence_rpm, c.gaps)
                  for c in self.tracker.feed(index, index * self.dt, theta)]
        return CrankBatch(idx, idx * self.dt, torque, angle, flags, values, cycles)


# A connected potentiometer reads inside this; below it floats low, above it is shorted.
POT_CONNECTED_V = (0.02, 6.5)


@dataclass
class LoadBatch:
    idx: np.ndarray
    t: np.ndarray
    t_eff: np.ndarray      # N·m; NaN where unknown
    volts: np.ndarray      # NaN where out of range


class LoadDerive:
    """Potentiometer frames → T_Eff through the calibration, at the last cycle's speed."""

    def __init__(self, cal: TEffCalibration | None, dt: float):
        self.cal = cal
        self.dt = dt
        self.out_of_range = 0

    def derive(self, idx: np.ndarray, volts: np.ndarray, omega: float) -> LoadBatch:
        bad = (volts < POT_CONNECTED_V[0]) | (volts > POT_CONNECTED_V[1])
        if bad.any():
            self.out_of_range += int(bad.sum())
            volts = np.where(bad, np.nan, volts)
        # Before the first whole cycle the speed is unknown (NaN): a curve with a
        # cadence term then gives NaN, one without gives T_Eff at once.
        t_eff = (self.cal.t_eff(volts, np.full(len(volts), omega)) if self.cal is not None
                 else np.full(len(volts), np.nan))
        return LoadBatch(idx, idx * self.dt, t_eff, volts)
