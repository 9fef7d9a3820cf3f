"""Calibration fitting: form choice by held-out error, inverse, stiffness,
and the torque balance — on synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.errors import CalibrationError
from pipeline import calfit, potcurve
from pipeline import cycles as cy

RNG = np.random.default_rng(4)


def _points(curve, wind: float, n_per: int = 2, noise: float = 0.1):
    V = np.repeat(np.linspace(0.4, 4.5, 8), n_per)
    rpm = np.tile(np.linspace(50, 90, n_per), 8)
    w = rpm * 2 * math.pi / 60
    T = curve(V) + wind * w ** 2 + RNG.normal(0, noise, len(V))
    return V, w, T


def test_linear_truth_chooses_a_linear_form_and_recovers_it():
    V, w, T = _points(lambda v: 1.5 + 8.0 * v, 0.0)
    f = calfit.fit_pot(V, w, T)
    assert f.form == "linear"
    assert f.coefficients == pytest.approx([1.5, 8.0], abs=0.15)
    assert f.validation_error_pct_fs < 1.0 and f.r2 > 0.999


def test_wind_friction_chooses_the_cadence_term():
    V, w, T = _points(lambda v: 1.5 + 8.0 * v, 0.05)
    f = calfit.fit_pot(V, w, T)
    assert "cadence2" in f.form
    assert f.coefficients[-1] == pytest.approx(0.05, rel=0.15)


def test_no_cadence_term_without_wind_even_at_several_cadences():
    V, w, T = _points(lambda v: 1.5 + 8.0 * v + 0.4 * v * v, 0.0)
    f = calfit.fit_pot(V, w, T)
    assert f.form == "quadratic"


@settings(max_examples=40, deadline=None)
@given(target=st.floats(5.0, 35.0), rpm=st.floats(40, 100))
def test_inverse_round_trips(target, rpm):
    c = [1.5, 8.0, 0.4]
    w = rpm * 2 * math.pi / 60
    v = calfit.inverse("quadratic", c, target, w, (0.0, 6.0))
    assert float(potcurve.evaluate("quadratic", c, np.array([v]), w)[0]) == pytest.approx(
        target, abs=1e-6)


def test_inverse_refuses_non_monotonic_and_out_of_range():
    with pytest.raises(CalibrationError, match="not monotonic"):
        calfit.inverse("quadratic", [20.0, 8.0, -2.0], 25.0, 0.0, (0.0, 5.0))
    with pytest.raises(CalibrationError, match="outside the calibrated range"):
        calfit.inverse("linear", [1.5, 8.0], 80.0, 0.0, (0.0, 5.0))


def test_too_few_points_is_a_clear_error():
    with pytest.raises(CalibrationError, match="at least 4"):
        calfit.fit_pot(np.array([1.0, 2.0, 3.0]), np.zeros(3), np.array([9.0, 17, 25]))


def test_stiffness_recovers_K_and_hysteresis():
    d = np.concatenate([np.linspace(0, 0.01, 20), np.linspace(0.01, 0, 20)])
    up = np.arange(40) < 20
    T = 3000 * d + np.where(up, 0.6, -0.6) + RNG.normal(0, 0.05, 40)
    s = calfit.fit_stiffness(d, T)
    assert s.K_Eff == pytest.approx(3000, rel=0.02) and s.r2 > 0.97
    assert s.hysteresis_Nm == pytest.approx(1.2, abs=0.2)
    with pytest.raises(CalibrationError, match="torque must rise"):
        calfit.fit_stiffness(d, -T)


def test_torque_balance_corrects_for_cadence_change():
    # Constant torque 25 N·m, resistance 20 N·m, I = 5: the crank accelerates
    # at 1 rad/s²; the balance must return the resistance, not the torque.
    I, R, Tq = 5.0, 20.0, 25.0
    t = np.arange(0, 12, 1e-3)
    w0 = 2 * math.pi
    theta = w0 * t + 0.5 * (Tq - R) / I * t ** 2
    cycles = cy.segment_cycles(t, theta)
    T_eff, cad, dcad = calfit.torque_balance(t, np.full(len(t), Tq), cycles, I)
    assert T_eff == pytest.approx(R, abs=0.05)
    assert dcad > 0 and cad > 60.0   # accelerating from 60 rpm
