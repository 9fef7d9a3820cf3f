"""The freewheel (one-way clutch) variants of eqs. (1) and (2).

The clutch transmits torque from the crank side (inertia ``I_Crk``) to the
load (``I_Ref``) only while the contact torque stays above ``threshold_Nm``;
below it the crank side decouples and the load coasts against T_Eff.  It
re-engages when the crank side catches up with the load.

With a rigid drivetrain (``K_Eff = inf``) the engaged bodies move as one and
the contact torque is ``(I_Ref·T_c + I_Crk·R)/I_Eff``.  With a compliant
drivetrain the spring sits in series with the clutch: the spring transmits
``K·δ + C·δ̇`` while engaged and is unloaded while slipping.

:func:`run` takes independent systems through many samples at once (one per
crank cycle in the fitters) and :func:`step` any array shape by one sample (a
scalar in the simulator), both through one compiled loop of semi-implicit
Euler sub-steps.  :func:`simulate_ode` is the reference
solution with an ODE solver and events.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp


@dataclass(frozen=True)
class FreewheelParams:
    I_Crk: float
    I_Ref: float
    threshold_Nm: float = 0.0
    K_Eff: float = math.inf
    C_Eff: float = 0.0

    @property
    def I_Eff(self) -> float:
        return self.I_Crk + self.I_Ref


@dataclass
class FreewheelState:
    """Arrays of equal shape: angles (rad), speeds (rad/s), spring deflection
    ``delta`` (rad, compliant only) and the clutch state."""

    th1: np.ndarray
    w1: np.ndarray
    w2: np.ndarray
    delta: np.ndarray
    engaged: np.ndarray

    @classmethod
    def steady(cls, w: np.ndarray, R: np.ndarray, p: FreewheelParams) -> FreewheelState:
        w = np.asarray(w, float)
        d = np.zeros_like(w) if math.isinf(p.K_Eff) else np.asarray(R, float) / p.K_Eff * np.ones_like(w)
        return cls(np.zeros_like(w), w.copy(), w.copy(), d, np.ones(w.shape, bool))


def _run(th1: np.ndarray, w1: np.ndarray, w2: np.ndarray, delta: np.ndarray,
         engaged: np.ndarray, T: np.ndarray, R: np.ndarray, ic: float, ir: float,
         thr: float, rigid: bool, K: float, C: float, dt: float, n: int,
         out: np.ndarray, c1: float, c2: float) -> int:
    """Each system ``i`` through the samples of row ``i`` of ``T`` and ``R`` (``(N, L)``),
    its state updated in place; ``out[i, k]`` is the crank angle before sample ``k``.
    The load's resistance at sample ``k`` is ``R[i, k] + c1·w2 + c2·w2²``, with ``w2``
    the load's own speed at the sample's start.  Returns the number of clutch
    transitions."""
    h = dt / n
    ie = ic + ir
    changes = 0
    for i in range(T.shape[0]):
        t1, v1, v2, d, eng = th1[i], w1[i], w2[i], delta[i], engaged[i]
        for k in range(T.shape[1]):
            out[i, k] = t1
            Tk, Rk = T[i, k], R[i, k] + c1 * v2 + c2 * v2 * v2
            a = free1 = free2 = T1 = R2 = 0.0
            holds = False
            if rigid:
                a = (Tk - Rk) / ie
                holds = Tk - ic * a >= thr          # the contact torque, engaged
                free1, free2 = Tk * (h / ic), Rk * (h / ir)
            else:
                T1, R2 = Tk * (h / ic), Rk * (h / ir)
            for _ in range(n):
                if rigid:
                    lock = eng and holds
                    if lock:
                        v1 = v1 + a * h
                        v2 = v1
                    else:
                        v1 = v1 + free1
                        v2 = v2 - free2
                    catch = (not eng) and v1 >= v2
                    if catch:   # re-engage: momentum is shared (plastic contact)
                        wc = (ic * v1 + ir * v2) / ie
                        v1 = wc
                        v2 = wc
                else:
                    spring = K * d + C * (v1 - v2)
                    lock = eng and spring >= thr
                    tx = spring if lock else 0.0
                    v1 = v1 + T1 - tx * (h / ic)
                    v2 = v2 + tx * (h / ir) - R2
                    dw = v1 - v2
                    # While slipping the spring is unloaded; it re-engages when the
                    # crank side catches up (relative speed crosses zero upward).
                    catch = (not eng) and dw >= 0
                    d = d + dw * h if lock else 0.0
                changes += int(eng and not lock) + int(catch)
                eng = lock or catch
                t1 = t1 + v1 * h
        th1[i], w1[i], w2[i], delta[i], engaged[i] = t1, v1, v2, d, eng
    return changes


@functools.cache
def _compiled() -> Any:
    """:func:`_run` compiled by numba, which is imported on first use: a process that
    never steps a clutch (a calibration, the daemon) does not load it."""
    from numba import njit
    return njit(cache=True)(_run)


def run(s: FreewheelState, T: np.ndarray, R: np.ndarray, p: FreewheelParams, dt: float,
        substeps: int = 4, c1: float = 0.0, c2: float = 0.0) -> tuple[np.ndarray, int]:
    """Advance the systems of ``s`` (1-D arrays, one per row) through the samples of
    ``T`` and ``R`` (``(N, L)``), in place: the crank angle before each sample,
    ``(N, L)``, and the number of clutch transitions.  A speed-dependent part of the
    load's resistance, ``c1·w2 + c2·w2²``, follows the load's own speed ``w2``, which
    while the clutch slips is not the crank's.  Compiled: the fitters run a whole
    cycle batch per call."""
    T = np.ascontiguousarray(T, float)
    R = np.ascontiguousarray(np.broadcast_to(R, T.shape), float)
    th1, w1, w2, d = (np.array(x, float).reshape(-1) for x in (s.th1, s.w1, s.w2, s.delta))
    eng = np.array(s.engaged, bool).reshape(-1)
    out = np.empty(T.shape)
    rigid = math.isinf(p.K_Eff)
    changes = _compiled()(th1, w1, w2, d, eng, T, R, p.I_Crk, p.I_Ref, p.threshold_Nm, rigid,
                   0.0 if rigid else p.K_Eff, p.C_Eff, dt, substeps, out, c1, c2)
    s.th1, s.w1, s.w2, s.delta, s.engaged = th1, w1, w2, d, eng
    return out, int(changes)


def step(s: FreewheelState, T: np.ndarray, R: np.ndarray, p: FreewheelParams, dt: float,
         substeps: int = 4) -> int:
    """Advance ``s`` (arrays of any one shape) in place by ``dt`` with crank torque
    ``T`` and load resistance ``R``.  Returns the number of clutch transitions."""
    shape = np.shape(s.th1)
    th1, w1, w2, d = (np.array(x, float).reshape(-1) for x in (s.th1, s.w1, s.w2, s.delta))
    flat = FreewheelState(th1, w1, w2, d, np.array(s.engaged, bool).reshape(-1))
    N = flat.th1.size
    _, changes = run(flat, np.broadcast_to(T, shape).reshape(N, 1),
                     np.broadcast_to(R, shape).reshape(N, 1), p, dt, substeps)
    s.th1, s.w1, s.w2, s.delta = (x.reshape(shape) for x in (flat.th1, flat.w1, flat.w2,
                                                             flat.delta))
    s.engaged = flat.engaged.reshape(shape)
    return changes


def simulate_ode(t: np.ndarray, torque: np.ndarray, R: float, p: FreewheelParams,
                 w0: float) -> np.ndarray:
    """Reference solution of the rigid-drivetrain freewheel with solve_ivp and
    events (for tests).  Returns the crank angle at ``t``."""
    if not math.isinf(p.K_Eff):
        raise NotImplementedError("reference ODE is for the rigid drivetrain")

    def tq(tt: float) -> float:
        return float(np.interp(tt, t, torque))

    def engaged_rhs(tt: float, y: np.ndarray) -> list[float]:
        return [y[1], (tq(tt) - R) / p.I_Eff, (tq(tt) - R) / p.I_Eff]

    def free_rhs(tt: float, y: np.ndarray) -> list[float]:
        return [y[1], tq(tt) / p.I_Crk, -R / p.I_Ref]

    def contact(tt: float, y: np.ndarray) -> float:
        a = (tq(tt) - R) / p.I_Eff
        return tq(tt) - p.I_Crk * a - p.threshold_Nm

    def catch(tt: float, y: np.ndarray) -> float:
        return y[1] - y[2]

    contact.terminal = True  # type: ignore[attr-defined]
    contact.direction = -1   # type: ignore[attr-defined]
    catch.terminal = True    # type: ignore[attr-defined]
    catch.direction = 1      # type: ignore[attr-defined]
    y = np.array([0.0, w0, w0])
    t0, engaged = float(t[0]), True
    out = np.empty(len(t))
    done = 0
    while t0 < t[-1] - 1e-12:
        rhs, ev = (engaged_rhs, contact) if engaged else (free_rhs, catch)
        te = t[(t > t0) & (t <= t[-1])]
        sol = solve_ivp(rhs, (t0, float(t[-1])), y, t_eval=te, events=ev, max_step=5e-4,
                        rtol=1e-9, atol=1e-12)
        n = len(sol.t)
        out[done + 1:done + 1 + n] = sol.y[0]
        if done == 0:
            out[0] = y[0]
        done += n
        if sol.status == 1 and sol.t_events[0].size:
            t0 = float(sol.t_events[0][0])
            y = sol.y_events[0][0].copy()
            if not engaged:
                wc = (p.I_Crk * y[1] + p.I_Ref * y[2]) / p.I_Eff
                y[1] = y[2] = wc
            engaged = not engaged
            # nudge past the event so it does not refire at once
            t0 += 1e-9
        else:
            break
    return out
