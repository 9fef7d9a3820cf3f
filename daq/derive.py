"""Streaming derivations on assembled samples: angle, torque, cycles, residual.

Stage: derive.  Thread ownership: the slice thread only.

The equations live in :mod:`pipeline` (crank geometry, the residual); this
module only keeps the state a stream needs between batches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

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


class AngleUnwrapper:
    """Continuous crank angle (rad) from the wrapped encoder reading.

    ``tdc_offset_deg`` is the encoder's reading at true TDC; it is subtracted
    so that θ = 0 at TDC.
    """

    def __init__(self, tdc_offset_deg: float = 0.0):
        self.offset = math.radians(tdc_offset_deg)
        self.last: float | None = None

    def __call__(self, wrapped_deg: np.ndarray) -> np.ndarray:
        """NaN (a missing encoder frame) stays NaN; present values are unwrapped."""
        out = np.full(len(wrapped_deg), np.nan)
        ok = np.isfinite(wrapped_deg)
        if not ok.any():
            return out
        w = np.radians(wrapped_deg[ok]) - self.offset
        if self.last is None:
            base = np.unwrap(w)
            # Start the first revolution at 0 ≤ θ < 2π.
            base -= TWO_PI * math.floor(base[0] / TWO_PI)
        else:
            seq = np.unwrap(np.concatenate([[self.last % TWO_PI], w]))
            base = seq[1:] - seq[0] + self.last
        self.last = float(base[-1])
        out[ok] = base
        return out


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
