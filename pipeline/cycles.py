"""Crank cycles: segmentation at TDC, the crank-angle residual, selection, averaging.

The residual is the paper's definition: over one cycle starting at TDC,
``θ_r = θ_c − (360/t_f)·t`` with ``t`` from the start of the cycle and ``t_f``
the cycle's duration.  TDC crossings are located by linear interpolation
between samples, so ``t`` and ``t_f`` are not quantised to the sample period.
The daemon (streaming) and the analyses (batch) both call :func:`residual`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from contract.errors import AnalysisError

TWO_PI = 2 * math.pi


@dataclass(frozen=True)
class Cycle:
    """One crank revolution from TDC to TDC.

    ``i0`` is the first sample at or after the opening TDC, ``i1`` the first
    sample at or after the closing TDC (so the cycle's samples are
    ``[i0, i1)``).  ``t0``/``t1`` are the interpolated TDC times (s) and
    ``k`` the revolution number (the angle at the opening TDC is ``2πk``).
    """

    k: int
    i0: int
    i1: int
    t0: float
    t1: float

    @property
    def period(self) -> float:
        return self.t1 - self.t0

    @property
    def cadence_rpm(self) -> float:
        return 60.0 / self.period


def tdc_time(t_a: float, th_a: float, t_b: float, th_b: float, level: float) -> float:
    """Interpolated time at which the angle crosses ``level`` between two samples."""
    if th_b == th_a:
        return t_b
    return t_a + (level - th_a) * (t_b - t_a) / (th_b - th_a)


def residual(t: np.ndarray, angle: np.ndarray, t0: float, t1: float, k: int) -> np.ndarray:
    """Crank-angle residual (rad) of samples inside one cycle.

    Parameters
    ----------
    t : (n,) s — sample times inside the cycle
    angle : (n,) rad — unwrapped crank angle, TDC = 2πk at ``t0``
    t0, t1 : s — opening and closing TDC times
    k : revolution number
    """
    return angle - TWO_PI * k - TWO_PI * (t - t0) / (t1 - t0)


def segment_cycles(t: np.ndarray, angle: np.ndarray) -> list[Cycle]:
    """Split an unwrapped crank-angle trace (rad) into complete TDC-to-TDC cycles.

    Samples with NaN angle break the record: a cycle containing one is not
    returned (data is never invented).
    """
    t = np.asarray(t, float)
    angle = np.asarray(angle, float)
    rev = np.floor(angle / TWO_PI)
    ok = np.isfinite(angle)
    step = np.flatnonzero(ok[1:] & ok[:-1] & (rev[1:] == rev[:-1] + 1)) + 1
    cycles: list[Cycle] = []
    bad = np.cumsum(~ok)
    for a, b in itertools.pairwise(step):
        k = int(rev[a])
        if int(rev[b]) != k + 1 or bad[b] != bad[a]:
            continue
        t0 = tdc_time(t[a - 1], angle[a - 1], t[a], angle[a], TWO_PI * k)
        t1 = tdc_time(t[b - 1], angle[b - 1], t[b], angle[b], TWO_PI * (k + 1))
        cycles.append(Cycle(k=k, i0=int(a), i1=int(b), t0=float(t0), t1=float(t1)))
    return cycles


def residual_trace(t: np.ndarray, angle: np.ndarray, cycles: list[Cycle]) -> np.ndarray:
    """Residual (rad) for every sample inside a complete cycle; NaN elsewhere."""
    out = np.full(len(t), np.nan)
    for c in cycles:
        sl = slice(c.i0, c.i1)
        out[sl] = residual(t[sl], angle[sl], c.t0, c.t1, c.k)
    return out


def select_consecutive(cycles: list[Cycle], target_rpm: float, n: int = 10) -> int:
    """Index of the first of the ``n`` consecutive cycles whose mean cadence is
    closest to ``target_rpm`` (the paper's selection rule).

    "Consecutive" means adjacent revolutions (``k`` increasing by one); runs
    broken by dropped data are not joined.
    """
    if len(cycles) < n:
        raise AnalysisError(f"need at least {n} complete cycles, found {len(cycles)}")
    cad = np.array([c.cadence_rpm for c in cycles])
    ks = np.array([c.k for c in cycles])
    best, best_err = -1, math.inf
    for i in range(len(cycles) - n + 1):
        if ks[i + n - 1] - ks[i] != n - 1:
            continue
        err = abs(cad[i:i + n].mean() - target_rpm)
        if err < best_err:
            best, best_err = i, err
    if best < 0:
        raise AnalysisError(f"no run of {n} consecutive complete cycles")
    return best


def normalised_grid(npts: int) -> np.ndarray:
    """Normalised cycle time τ = 0, 1/npts, …, (npts−1)/npts."""
    return np.arange(npts) / npts


def resample_cycle(t: np.ndarray, y: np.ndarray, c: Cycle, npts: int) -> np.ndarray:
    """Resample one cycle of ``y`` onto the normalised grid (linear interpolation).

    The opening TDC value is interpolated from the samples either side of it.
    """
    lo = max(c.i0 - 1, 0)
    tt = (t[lo:c.i1 + 1] - c.t0) / c.period
    return np.interp(normalised_grid(npts), tt, y[lo:c.i1 + 1])


def average_cycles(t: np.ndarray, y: np.ndarray, cycles: list[Cycle], npts: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of ``y`` over cycles, on the normalised grid."""
    stack = np.vstack([resample_cycle(t, y, c, npts) for c in cycles])
    return stack.mean(axis=0), stack.std(axis=0, ddof=1 if len(cycles) > 1 else 0)
