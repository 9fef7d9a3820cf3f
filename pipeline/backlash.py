"""Drivetrain backlash: the compliant drive (eq. 2) with free play in its spring.

A chain that is slack by ``backlash_rad`` (the total free play at the crank,
a dead zone of ±backlash/2 in the spring's deflection) transmits nothing
while the deflection is inside the dead zone.  Outside it, the spring and its
damper act as in eq. (2), and only push (never pull) on the side in contact.
While the crank torque stays positive the drive is the compliant model with
its spring offset by half the play; where the torque reverses (a rider whose
rising leg's weight outweighs the pushing one), the crank side crosses the
play alone, on its own inertia ``I_Crk``, and the load takes it up again.

:func:`step` advances any array shape of independent systems at once (one
per crank cycle in discovery's fitters, a scalar in the simulator) with
semi-implicit Euler sub-steps, as :mod:`pipeline.freewheel` does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


def chain_torque(delta: np.ndarray, rate: np.ndarray, p: BacklashParams) -> np.ndarray:
    """The torque the chain transmits at deflection ``delta`` and deflection rate
    ``rate`` (N·m): zero inside the play, spring plus damper outside, never pulling."""
    h = 0.5 * p.backlash_rad
    drive = np.maximum(p.K_Eff * (delta - h) + p.C_Eff * rate, 0.0)
    back = np.minimum(p.K_Eff * (delta + h) + p.C_Eff * rate, 0.0)
    return np.where(delta > h, drive, np.where(delta < -h, back, 0.0))


def step(s: BacklashState, T: np.ndarray, R: np.ndarray, p: BacklashParams, dt: float,
         substeps: int | None = None) -> None:
    """Advance ``s`` in place by ``dt`` with crank torque ``T`` and load resistance ``R``."""
    n = substeps or p.substeps(dt)
    h = dt / n
    T1, R2 = T * (h / p.I_Crk), R * (h / p.I_Ref)
    for _ in range(n):
        tx = chain_torque(s.delta, s.w1 - s.w2, p)
        w1 = s.w1 + T1 - tx * (h / p.I_Crk)
        w2 = s.w2 + tx * (h / p.I_Ref) - R2
        s.delta = s.delta + (w1 - w2) * h
        s.th1 = s.th1 + w1 * h
        s.w1, s.w2 = w1, w2
