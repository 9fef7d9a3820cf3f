"""Fourier smoothing of periodic (cycle-averaged) data, as in the paper.

Signals are one period sampled uniformly on ``τ = k/N``.  Harmonic ``n`` is
``n`` cycles per crank revolution.  The *signal power* fraction is computed
on the AC part (mean removed), so that a large mean torque does not make
every smoothing look perfect.
"""

from __future__ import annotations

import numpy as np


def coefficients(y: np.ndarray, n_harm: int) -> np.ndarray:
    """Complex coefficients ``c[0..n_harm]`` with ``y ≈ c0 + Σ 2·Re(c_n e^{i2πnτ})``."""
    c = np.fft.rfft(np.asarray(y, float)) / len(y)
    if n_harm >= len(c):
        raise ValueError(f"{n_harm} harmonics need more than {2 * n_harm} samples per cycle")
    return c[: n_harm + 1]


def synthesise(c: np.ndarray, npts: int, tau: np.ndarray | None = None) -> np.ndarray:
    """Evaluate a truncated series at ``tau`` (default: the npts-point grid)."""
    tau = np.arange(npts) / npts if tau is None else tau
    n = np.arange(1, len(c))
    return c[0].real + 2 * np.real(np.exp(2j * np.pi * np.outer(tau, n)) @ c[1:])


def power_fraction(y: np.ndarray, n_harm: int) -> float:
    """Share of the AC signal power carried by harmonics 1..n_harm."""
    c = np.fft.rfft(np.asarray(y, float) - np.mean(y))
    p = np.abs(c) ** 2
    p[1:] *= 2
    if len(y) % 2 == 0:
        p[-1] /= 2
    total = p[1:].sum()
    return float(p[1:n_harm + 1].sum() / total) if total > 0 else 1.0


def captured(cycles: np.ndarray, smoothed: np.ndarray) -> float:
    """Share of the power of a stack of cycles (rows, mean included) that one smoothed
    curve reproduces: ``1 − Σ(y − s)² / Σ y²``.

    This is the reading of the paper's "captured between 72 and 88 percent of the
    signal power" that agrees with its other figures: on the averaged curve alone,
    4 harmonics would keep > 99 % of residuals of ±1° whose smoothing changes them by
    < 0.03° rms (the removed power is (0.03/0.5)² of it at most).  Across the cycles
    that were averaged, what 4 harmonics of the mean miss is mostly the cycle-to-cycle
    variation, which the paper's ±4 N·m of torque variability makes 10–30 %.
    """
    y = np.asarray(cycles, float)
    total = float(np.sum(y ** 2))
    return 1.0 - float(np.sum((y - smoothed) ** 2)) / total if total > 0 else 1.0


def smooth(y: np.ndarray, n_harm: int) -> tuple[np.ndarray, float]:
    """Smoothed curve with ``n_harm`` harmonics, and the power fraction it keeps."""
    return synthesise(coefficients(y, n_harm), len(y)), power_fraction(y, n_harm)


def harmonic_at(t: np.ndarray, y: np.ndarray, t0: float, period: float, n: int) -> complex:
    """Complex amplitude of harmonic ``n`` of ``y(t)`` over one period, by
    least-squares projection on ``[1, cos, sin]`` at the actual sample times.

    Returns ``a`` with ``y ≈ Re(a·e^{i n ω0 (t−t0)})`` (note: *amplitude*,
    i.e. twice the two-sided coefficient).
    """
    ph = 2 * np.pi * n * (np.asarray(t) - t0) / period
    X = np.column_stack([np.ones_like(ph), np.cos(ph), np.sin(ph)])
    sol, *_ = np.linalg.lstsq(X, np.asarray(y, float), rcond=None)
    return complex(sol[1], -sol[2])
