"""The freewheel stepper against an ODE solver with events (the reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline import freewheel as fw


def test_stepper_matches_the_event_based_reference_through_decoupling():
    p = fw.FreewheelParams(I_Crk=0.3, I_Ref=4.9, threshold_Nm=0.0)
    dt = 1e-3
    t = np.arange(0, 4.0, dt)
    w0 = 2 * math.pi
    torque = 20.0 * (1 + 1.2 * np.cos(4 * math.pi * t))  # dips to −4 N·m: choppy
    ref = fw.simulate_ode(t, torque, 20.0, p, w0)
    # The reference reads the torque linearly between samples; give the stepper
    # the same input to second order (the mean over each step), so that what is
    # compared is the clutch physics, not the input-hold convention.
    mid = np.append(0.5 * (torque[1:] + torque[:-1]), torque[-1])
    s = fw.FreewheelState.steady(np.array([w0]), np.array([20.0]), p)
    th = np.empty(len(t))
    slips = 0
    for k in range(len(t)):
        th[k] = s.th1[0]
        slips += fw.step(s, mid[k:k + 1], np.array([20.0]), p, dt, substeps=8)
    assert slips >= 4                        # it really decoupled and re-engaged
    assert np.abs(th - ref).max() < 2e-3     # rad, over 4 s and several slips


@pytest.mark.parametrize("model", ["freewheel", "freewheel-compliant", "backlash"])
def test_the_fitters_batch_run_is_the_simulators_step_repeated(model):
    """Discovery runs a whole batch of cycles in one call, the simulator steps one
    sample at a time: the same compiled loop, so the same angles to the bit."""
    from pipeline import backlash as bl

    rng = np.random.default_rng(5)
    C, L = 3, 400
    T = 20.0 + 24.0 * np.cos(np.linspace(0, 4 * math.pi, L))[None, :] + rng.normal(0, 2, (C, L))
    R = np.full((C, L), 18.0)
    w = np.full(C, 6.0)
    if model == "backlash":
        p = bl.BacklashParams(I_Crk=0.1, I_Ref=5.0, K_Eff=2500.0, C_Eff=3.0,
                              backlash_rad=math.radians(1.5))
        mk, run, step = (lambda: bl.BacklashState.steady(w, R[:, 0], p)), bl.run, bl.step
        batch = run(mk(), T, R, p, 1e-3)
    else:
        p = fw.FreewheelParams(I_Crk=0.1, I_Ref=5.0, threshold_Nm=0.5,
                               K_Eff=2500.0 if model == "freewheel-compliant" else math.inf,
                               C_Eff=3.0)
        mk, step = (lambda: fw.FreewheelState.steady(w, R[:, 0], p)), fw.step
        batch, changes = fw.run(mk(), T, R, p, 1e-3, substeps=2)
        assert changes > 0                                   # it really slipped
    s = mk()
    one = np.empty((C, L))
    for k in range(L):
        one[:, k] = s.th1
        step(s, T[:, k], R[:, k], p, 1e-3, substeps=2 if model != "backlash" else None)
    assert np.array_equal(batch, one)
