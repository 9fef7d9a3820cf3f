"""The freewheel stepper against an ODE solver with events (the reference)."""

from __future__ import annotations

import math

import numpy as np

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
