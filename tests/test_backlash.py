"""Drivetrain backlash: the stepper against the linear compliant model where the chain
stays loaded, conservation of momentum through the play, and the virtual rig."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contract.errors import ConfigError
from pipeline import backlash as bl
from pipeline.models import DriveParams, simulate_lti
from rig.virtual import load_sim_config
from sim_hw.rig import VirtualRig

P = bl.BacklashParams(I_Crk=0.06, I_Ref=5.14, K_Eff=3000.0, C_Eff=2.0,
                      backlash_rad=math.radians(2.0))


def _run(torque: np.ndarray, R: float, p: bl.BacklashParams, dt: float) -> tuple[np.ndarray, ...]:
    s = bl.BacklashState.steady(np.array([2 * math.pi]), np.array([R]), p)
    th, d, w1, w2 = (np.empty(len(torque)) for _ in range(4))
    for k in range(len(torque)):
        th[k], d[k], w1[k], w2[k] = s.th1[0], s.delta[0], s.w1[0], s.w2[0]
        bl.step(s, torque[k:k + 1], np.array([R]), p, dt, substeps=16)
    return th, d, w1, w2


def test_a_loaded_chain_is_the_compliant_model_offset_by_half_the_play():
    dt = 1e-3
    t = np.arange(0, 3.0, dt)
    torque = 20.0 * (1 + 0.6 * np.cos(4 * math.pi * t))      # never reverses
    # The stepper holds each sample's input over the step, the linear model reads it as
    # piecewise linear: give the stepper each step's mean, as the freewheel's test does.
    mid = np.append(0.5 * (torque[1:] + torque[:-1]), torque[-1])
    th, d, *_ = _run(mid, 20.0, P, dt)
    assert d.min() > 0.5 * P.backlash_rad                   # always on the drive side
    lin = simulate_lti(torque, dt, DriveParams(I_Crk=P.I_Crk, I_Ref=P.I_Ref, K_Eff=P.K_Eff,
                                               C_Eff=P.C_Eff),
                       x0=np.array([20.0 / P.K_Eff, 0.0, 2 * math.pi, 2 * math.pi]),
                       resist=np.full(len(t), 20.0))
    # Semi-implicit Euler against the exact discretisation: within 1e-4 rad over 3 s.
    assert np.abs(th - (lin[:, 0] - lin[0, 0])).max() < 1e-4


def test_a_reversing_torque_crosses_the_play_and_keeps_momentum():
    dt = 1e-3
    t = np.arange(0, 2.0, dt)
    torque = 20.0 * (1 + 1.3 * np.cos(4 * math.pi * t))      # dips to −6 N·m
    _th, d, w1, w2 = _run(torque, 0.0, P, dt)
    h = 0.5 * P.backlash_rad
    assert d.min() < -h < h < d.max()                       # the chain went slack, both ways
    inside = np.abs(d) < h
    assert 0.01 < inside.mean() < 0.5
    # With no resistance the chain's torque is internal: the momentum changes by the
    # crank torque's impulse alone (the input held over each step).
    p_mom = P.I_Crk * w1 + P.I_Ref * w2
    impulse = np.concatenate([[0.0], np.cumsum(torque[:-1]) * dt])
    assert np.abs(p_mom - p_mom[0] - impulse).max() < 1e-9


def test_the_virtual_rig_conceals_free_play_where_the_rider_torque_reverses():
    cfg = load_sim_config(None, {
        "preset": "monark", "seed": 3,
        "drive": {"K_Eff": 3000, "C_Eff": 1.5, "I_Crk": 0.06, "backlash_deg": 2.0},
        "rider": {"mean_torque_shape": [1.0, 1.2, 0.05], "plan": [{"rpm": 70, "duration_s": 60}]}})
    rig = VirtualRig(cfg)
    for _ in range(10):
        rig.step_block(1000)
    tr = rig.truth.arrays()
    defl = np.degrees(tr["theta1"] - tr["theta2"])
    assert (tr["torque"] < 0).mean() > 0.05
    assert defl.min() < -1.0 and defl.max() > 1.0           # across the ±1° dead zone
    assert tr["theta1"][-1] > 10 * 2 * math.pi               # and it kept pedalling


@pytest.mark.parametrize("drive", [{"K_Eff": None, "backlash_deg": 1.0},
                                   {"freewheel": True, "backlash_deg": 1.0}])
def test_free_play_needs_a_chain_that_stays_engaged(drive):
    with pytest.raises(ConfigError, match="backlash_deg"):
        load_sim_config(None, {"drive": drive})


def test_a_scenario_refuses_free_play_with_a_freewheel():
    from sim_hw.concealed import scenario
    with pytest.raises(ConfigError, match="cannot be concealed together"):
        scenario(("freewheel_decoupling", "drivetrain_backlash"), 1)


def test_an_effect_taken_out_takes_its_free_play_with_it():
    """Pruning, a partial fit or a drifting constant takes the compliance out: the
    free play that sat in it leaves the model and the findings together (it once
    stayed a finding with no parameters, and describing it failed)."""
    from pipeline.discovery.models import Spec
    from pipeline.discovery.passes.eliminate import kept_effects

    s = Spec({"I_Eff": 5.2, "I_Crk": 0.06, "T_Eff": 20.0, "K_Eff": math.inf},
             ("drivetrain_compliance", "drivetrain_backlash", "sensor_delay"),
             {"K_Eff": 3000.0, "zeta": 0.1, "backlash_deg": 2.0, "delay_s": 0.01})
    gone = s.without("drivetrain_compliance")
    assert gone.effects == ("sensor_delay",) and "backlash_deg" not in gone.values
    accepted = [{"name": e} for e in s.effects]
    assert [a["name"] for a in kept_effects(accepted, gone)] == ["sensor_delay"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_free_play_beside_a_speed_term_is_found_at_its_size(tmp_path):
    """Seed 994: 2.30° of free play beside an aerodynamic term.  The dead zone moves its
    engagement within a sample, so the optimiser saw no gradient and left the play at
    1.0°, a start of its grid (the cost falls all the way to 2.3°).  The play is now
    scanned on its own after the joint fit.

    The fit leaves 0.25°, and adjacent revolutions differ by 0.24°: it was called
    explained against that floor, though the recording's measurement noise leaves
    0.009° through the model.  A floor so far above the noise is structure, and
    nothing is claimed explained against it."""
    from discovery_service.parallel import fit_in_processes
    from pipeline.discovery import discover
    from pipeline.recording import read_mcap
    from rig.virtual import record_scenario
    from sim_hw.concealed import scenario

    sc = scenario(("speed_dependent_resistance", "drivetrain_backlash"), 994)
    r = discover(read_mcap(record_scenario(sc, tmp_path)), fit_all=fit_in_processes()).to_dict()
    p = {e["name"]: e["params"] for e in r["effects"]}
    assert set(p) == {"speed_dependent_resistance", "drivetrain_backlash"}, r["summary"]
    assert p["drivetrain_backlash"]["backlash_deg"] == pytest.approx(sc.truth["backlash_deg"],
                                                                     rel=0.15)
    assert not r["residual_explained"]
    assert "structure, not noise" in r["unexplained"]["floor_unreliable"]
