"""The crank-angle residual, cycle selection and Fourier smoothing on
synthetic data with a known answer."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from pipeline import cycles as cy
from pipeline import fourier


def _synthetic(rpm: float, amp_deg: float, phase: float, seconds: float, fs: float = 1000.0):
    w0 = rpm * 2 * math.pi / 60
    t = np.arange(0, seconds, 1 / fs)
    periodic = np.radians(amp_deg) * np.sin(2 * w0 * t + phase)
    theta = w0 * t + periodic - periodic[0] + 1e-9
    return t, theta, w0


def test_residual_of_a_known_periodic_motion():
    t, theta, w0 = _synthetic(60, 0.3, 0.7, 12.0)
    cycles = cy.segment_cycles(t, theta)
    assert len(cycles) == 10  # the first revolution has no observed opening TDC
    for c in cycles:
        assert c.cadence_rpm == pytest.approx(60, abs=1e-6)
        sl = slice(c.i0, c.i1)
        r = cy.residual(t[sl], theta[sl], c.t0, c.t1, c.k)
        # θ_r = θ_c − (360/t_f)·t: for uniform speed plus a periodic part p,
        # the residual is p(t) − p(t0).
        p = np.radians(0.3) * np.sin(2 * w0 * t[sl] + 0.7)
        p0 = np.radians(0.3) * np.sin(2 * w0 * c.t0 + 0.7)
        np.testing.assert_allclose(r, p - p0, atol=1e-9)


def test_residual_endpoints_are_zero_at_tdc():
    t, theta, _ = _synthetic(75, 0.5, 0.2, 5.0)
    for c in cy.segment_cycles(t, theta):
        assert cy.residual(np.array([c.t0, c.t1]), np.array([2 * math.pi * c.k,
                                                             2 * math.pi * (c.k + 1)]),
                           c.t0, c.t1, c.k) == pytest.approx([0, 0], abs=1e-12)


def test_nan_breaks_cycles_never_invents():
    t, theta, _ = _synthetic(60, 0.2, 0.0, 6.0)
    theta[2500] = np.nan
    cycles = cy.segment_cycles(t, theta)
    assert all(not (c.i0 <= 2500 < c.i1) for c in cycles)
    assert len(cycles) == 3  # 4 complete cycles, one broken by the NaN


def test_selects_the_ten_consecutive_cycles_closest_to_target():
    # cadence steps 50 → 60 → 70 rpm; the ten cycles at ~60 must be chosen
    periods = [60 / 50] * 12 + [60 / 61] * 4 + [60 / 60.1] * 10 + [60 / 70] * 12
    t_edges = np.concatenate([[0], np.cumsum(periods)])
    cycles = [cy.Cycle(k=i, i0=0, i1=1, t0=float(a), t1=float(b))
              for i, (a, b) in enumerate(itertools.pairwise(t_edges))]
    start = cy.select_consecutive(cycles, 60.0, 10)
    assert start == 16


def test_fourier_power_and_smoothing_known_answer():
    n = 1000
    tau = np.arange(n) / n
    y = 20 + 10 * np.cos(2 * math.pi * 2 * tau) + 1 * np.sin(2 * math.pi * 4 * tau) \
        + 0.3 * np.cos(2 * math.pi * 30 * tau)
    sm, frac = fourier.smooth(y, 10)
    total = 10 ** 2 / 2 + 1 / 2 + 0.3 ** 2 / 2
    assert frac == pytest.approx((total - 0.045) / total, rel=1e-9)
    np.testing.assert_allclose(sm, y - 0.3 * np.cos(2 * math.pi * 30 * tau), atol=1e-9)
    a = fourier.harmonic_at(tau, y, 0.0, 1.0, 2)
    assert a == pytest.approx(10 + 0j, abs=1e-9)
