"""The freewheel (one-way clutch) variants of eqs. (1) and (2).

The clutch transmits torque from the crank side (inertia ``I_Crk``) to the
load (``I_Ref``) only while the contact torque stays above ``threshold_Nm``;
below it the crank side decouples and the load coasts against T_Eff.  It
re-engages when the crank side catches up with the load.

With a rigid drivetrain (``K_Eff = inf``) the engaged bodies move as one and
the contact torque is ``(I_Ref·T_c + I_Crk·R)/I_Eff``.  With a compliant
drivetrain the spring sits in series with the clutch: the spring transmits
``K·δ + C·δ̇`` while engaged and is unloaded while slipping.

:func:`step` advances any array shape of independent systems at once (one
per crank cycle in the fitters, a scalar in the simulator) with
semi-implicit Euler sub-steps.  :func:`simulate_ode` is the reference
solution with an ODE solver and events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


def step(s: FreewheelState, T: np.ndarray, R: np.ndarray, p: FreewheelParams, dt: float,
         substeps: int = 4, count: bool = True) -> int:
    """Advance ``s`` in place by ``dt`` with crank torque ``T`` and load
    resistance ``R``.  Returns the number of clutch transitions (0 when ``count`` is
    false, which spares the fitters two reductions per sub-step)."""
    h = dt / substeps
    ic, ir, ie = p.I_Crk, p.I_Ref, p.I_Eff
    thr = p.threshold_Nm
    changes = 0
    # The fitters call this once per sample for every cycle at once, so each numpy
    # call here is paid some 10⁵ times per fit: what depends on the inputs only is
    # computed once per call, not once per sub-step.
    rigid = math.isinf(p.K_Eff)
    if rigid:
        a = (T - R) / ie
        holds = T - ic * a >= thr          # the contact torque, engaged
        free1, free2 = T * (h / ic), R * (h / ir)
    else:
        K, C = p.K_Eff, p.C_Eff
        T1, R2 = T * (h / ic), R * (h / ir)
    for _ in range(substeps):
        eng = s.engaged
        if rigid:
            lock = eng & holds
            w1 = np.where(lock, s.w1 + a * h, s.w1 + free1)
            w2 = np.where(lock, w1, s.w2 - free2)
            catch = ~eng & (w1 >= w2)
            if catch.any():   # re-engage: momentum is shared (plastic contact)
                wc = (ic * w1 + ir * w2) / ie
                w1 = np.where(catch, wc, w1)
                w2 = np.where(catch, wc, w2)
        else:
            spring = K * s.delta + C * (s.w1 - s.w2)
            lock = eng & (spring >= thr)
            tx = np.where(lock, spring, 0.0)
            w1 = s.w1 + T1 - tx * (h / ic)
            w2 = s.w2 + tx * (h / ir) - R2
            dw = w1 - w2
            # While slipping the spring is unloaded; it re-engages when the crank
            # side catches up (relative speed crosses zero upward).
            catch = ~eng & (dw >= 0)
            s.delta = np.where(lock, s.delta + dw * h, 0.0)
        s.engaged = lock | catch
        if count:
            changes += int(np.count_nonzero(eng & ~lock)) + int(np.count_nonzero(catch))
        s.th1 = s.th1 + w1 * h
        s.w1, s.w2 = w1, w2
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
