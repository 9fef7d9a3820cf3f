"""Drivetrain backlash: the compliant drive (eq. 2) with free play in its spring.

A chain that is slack by ``backlash_rad`` (the total free play at the crank,
a dead zone of ±backlash/2 in the spring's deflection) transmits nothing
while the deflection is inside the dead zone.  Outside it, the spring and its
damper act as in eq. (2), and only push (never pull) on the side in contact.
While the crank torque stays positive the drive is the compliant model with
its spring offset by half the play; where the torque reverses (a rider whose
rising leg's weight outweighs the pushing one), the crank side crosses the
play alone, on its own inertia ``I_Crk``, and the load takes it up again.

:func:`run` takes independent systems through many samples at once (one per
crank cycle in discovery's fitters) and :func:`step` any array shape by one
sample (a scalar in the simulator), both through one compiled loop of
semi-implicit Euler sub-steps, as :mod:`pipeline.freewheel` does.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class BacklashParams:
    I_Crk: float
    I_Ref: float
    K_Eff: float
    C_Eff: float
    backlash_rad: float     # total free play, rad at the crank

    @property
    def I_Eff(self) -> float:
        return self.I_Crk + self.I_Ref

    def substeps(self, dt: float) -> int:
        """Sub-steps per ``dt`` that keep the spring mode's step ω·h at most 0.5."""
        i_red = self.I_Crk * self.I_Ref / self.I_Eff
        return max(2, math.ceil(dt * math.sqrt(self.K_Eff / i_red) / 0.5))


@dataclass
class BacklashState:
    """Arrays of equal shape: crank angle ``th1`` (rad), speeds (rad/s) and the
    deflection ``delta`` = θ_crank − θ_load (rad)."""

    th1: np.ndarray
    w1: np.ndarray
    w2: np.ndarray
    delta: np.ndarray

    @classmethod
    def steady(cls, w: np.ndarray, R: np.ndarray, p: BacklashParams,
               T: np.ndarray | None = None) -> BacklashState:
        """Driving at speed ``w`` against ``R``: the play taken up on the drive side
        and the spring loaded by ``R``, or, with the crank torque ``T`` of the instant,
        by the torque the two bodies would pass between them if the chain were rigid,
        ``(I_Ref·T + I_Crk·R)/I_Eff`` (a cycle that starts at the torque's peak starts
        with the spring loaded well above ``R``)."""
        w = np.asarray(w, float)
        R = np.asarray(R, float)
        tx = R if T is None else (p.I_Ref * np.asarray(T, float) + p.I_Crk * R) / p.I_Eff
        d = 0.5 * p.backlash_rad + np.maximum(tx, 0.0) / p.K_Eff * np.ones_like(w)
        return cls(np.zeros_like(w), w.copy(), w.copy(), d)


def _run(th1: np.ndarray, w1: np.ndarray, w2: np.ndarray, delta: np.ndarray,
         T: np.ndarray, R: np.ndarray, I_Crk: float, I_Ref: float, K: float, C: float,
         half: float, dt: float, n: int, out: np.ndarray) -> None:
    """Each system ``i`` through the samples of row ``i`` of ``T`` and ``R`` (``(N, L)``),
    its state updated in place; ``out[i, k]`` is the crank angle before sample ``k``.
    The chain transmits nothing inside the play (± ``half``), spring plus damper
    outside it, and never pulls."""
    h = dt / n
    a1, a2 = h / I_Crk, h / I_Ref
    for i in range(T.shape[0]):
        t1, v1, v2, d = th1[i], w1[i], w2[i], delta[i]
        for k in range(T.shape[1]):
            out[i, k] = t1
            T1, R2 = T[i, k] * a1, R[i, k] * a2
            for _ in range(n):
                if d > half:
                    tx = max(K * (d - half) + C * (v1 - v2), 0.0)
                elif d < -half:
                    tx = min(K * (d + half) + C * (v1 - v2), 0.0)
                else:
                    tx = 0.0
                v1, v2 = v1 + T1 - tx * a1, v2 + tx * a2 - R2
                d = d + (v1 - v2) * h
                t1 = t1 + v1 * h
        th1[i], w1[i], w2[i], delta[i] = t1, v1, v2, d


@functools.cache
def _compiled() -> Any:
    """:func:`_run` compiled by numba, which is imported on first use: a process that
    never steps free play (a calibration, the daemon) does not load it."""
    from numba import njit
    return njit(cache=True)(_run)


def run(s: BacklashState, T: np.ndarray, R: np.ndarray, p: BacklashParams, dt: float,
        substeps: int | None = None) -> np.ndarray:
    """Advance the systems of ``s`` (1-D arrays, one per row) through the samples of
    ``T`` and ``R`` (``(N, L)``), in place; the crank angle before each sample,
    ``(N, L)``.  Compiled: the fitters run a whole cycle batch per call."""
    n = substeps or p.substeps(dt)
    T = np.ascontiguousarray(T, float)
    R = np.ascontiguousarray(np.broadcast_to(R, T.shape), float)
    th1, w1, w2, d = (np.array(x, float).reshape(-1) for x in (s.th1, s.w1, s.w2, s.delta))
    out = np.empty(T.shape)
    _compiled()(th1, w1, w2, d, T, R, p.I_Crk, p.I_Ref, p.K_Eff, p.C_Eff, 0.5 * p.backlash_rad, dt, n,
         out)
    s.th1, s.w1, s.w2, s.delta = th1, w1, w2, d
    return out


def step(s: BacklashState, T: np.ndarray, R: np.ndarray, p: BacklashParams, dt: float,
         substeps: int | None = None) -> None:
    """Advance ``s`` (arrays of any one shape) in place by ``dt`` with crank torque
    ``T`` and load resistance ``R``."""
    shape = np.shape(s.th1)
    th1, w1, w2, d = (np.array(x, float).reshape(-1) for x in (s.th1, s.w1, s.w2, s.delta))
    flat = BacklashState(th1, w1, w2, d)
    N = flat.th1.size
    run(flat, np.broadcast_to(T, shape).reshape(N, 1), np.broadcast_to(R, shape).reshape(N, 1),
        p, dt, substeps)
    s.th1, s.w1, s.w2, s.delta = (x.reshape(shape) for x in (flat.th1, flat.w1, flat.w2,
                                                             flat.delta))
