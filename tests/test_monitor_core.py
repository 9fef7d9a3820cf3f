"""The model monitor's science (pipeline.monitor) on recordings made here from the
compliant model itself, with a change at 30 s: each change is an event within a few
cycles, its torque balance says whether the dynamometers moved, nothing is raised
on an unchanged rig, and a change that goes away is said to be over."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from contract.errors import ConfigError
from pipeline.models import DriveParams, simulate_lti
from pipeline.monitor import (
    CycleMismatch,
    DiagnosisInput,
    ModelEvent,
    ModelMonitor,
    MonitorSettings,
    diagnose,
)

DT = 0.001
T_EFF = 20.7
ROAD = DriveParams.from_total(101.6, 0.06, K_Eff=3000.0, C_Eff=2.0, T_Eff=T_EFF)


def _ride(seconds: float, *, at: float = math.inf, after: DriveParams | None = None,
          gain: float = 1.0, delay_s: float = 0.0, until: float = math.inf, seed: int = 1
          ) -> tuple[np.ndarray, ...]:
    """t, the encoder's angle (deg, 14 bits), the measured torque and T_Eff at 60 rpm.
    The rider's torque varies cycle to cycle (its mean and its second harmonic); from
    ``at`` to ``until`` the drive is ``after`` and the dynamometers read ``gain`` × the
    torque, ``delay_s`` late."""
    rng = np.random.default_rng(seed)
    n = round(seconds / DT)
    t = np.arange(n) * DT
    cyc = np.floor(t).astype(int)                   # 60 rpm: one cycle a second
    mean = T_EFF + rng.normal(0, 0.3, cyc[-1] + 1)[cyc]
    a2 = 0.62 * (1 + rng.normal(0, 0.08, cyc[-1] + 1))[cyc]
    true = mean * (1 + a2 * np.cos(2 * (2 * math.pi * t) - 3.5)
                   + 0.08 * np.cos(2 * math.pi * t - 1.0))
    w = 2 * math.pi
    x0 = np.array([T_EFF / ROAD.K_Eff, 0.0, w, w])
    k = n if after is None else round(at / DT)
    states = simulate_lti(true[:k], DT, ROAD, x0=x0)
    x = states[:, 0]
    if k < n:
        assert after is not None
        x = np.concatenate([x, simulate_lti(true[k - 1:], DT, after, x0=states[-1])[1:, 0]])
    counts = 16384
    angle = (np.floor(x / (2 * math.pi) * counts) % counts) * (360.0 / counts)
    meas = true.copy()
    on = (t >= at) & (t < until)
    if delay_s:
        meas[on] = np.interp(t[on] - delay_s, t, true)[:]
    meas[on] *= gain
    meas += rng.normal(0, 0.4, n)
    return t, angle, meas, np.full(n, T_EFF)


def _watch(data: tuple[np.ndarray, ...], p: DriveParams = ROAD, block: int = 100,
           diagnoses: list | None = None):
    mon = ModelMonitor(p)
    cycles, events = [], []
    t = data[0]
    for i in range(0, len(t), block):
        for x in mon.add(*(d[i:i + block] for d in data)):
            if isinstance(x, ModelEvent):
                events.append(x)
            elif isinstance(x, CycleMismatch):
                cycles.append(x)
            elif isinstance(x, DiagnosisInput) and diagnoses is not None:
                diagnoses.append(diagnose(x))
    return mon, cycles, events


@pytest.mark.parametrize("change,seed", [(c, s) for c in ("stiffness", "gain", "delay")
                                         for s in (1, 2)])
def test_a_change_at_30_s_is_an_event_within_a_few_cycles(change, seed):
    kw = {"stiffness": {"after": replace(ROAD, K_Eff=2000.0)},
          "gain": {"gain": 1.06}, "delay": {"delay_s": 0.008}}[change]
    found: list = []
    _mon, cycles, events = _watch(_ride(40.0, at=30.0, seed=seed, **kw), diagnoses=found)
    assert [e.kind for e in events] == ["mismatch"], events
    (e,) = events
    assert 29.0 <= e.began_s <= 31.0 and e.t < 36.0, e
    assert e.change_deg > e.floor_deg * MonitorSettings().min_ratio
    assert not any(c.above for c in cycles if c.t_end < 29.0)
    # A gain moves the torque balance by (gain − 1)·T_Eff once the windows are past the
    # change; the others do not.  The event, raised sooner, already says which way.
    moved = 0.06 * T_EFF if change == "gain" else 0.0
    settled = [c.balance_Nm for c in cycles if c.t_start > 35.0]
    assert np.median(settled) == pytest.approx(moved, abs=0.15 * 0.06 * T_EFF)
    assert (e.balance_shift_Nm > 0.3) == (change == "gain"), e
    # The diagnosis, with the rider's effort and torque shape varying cycle to cycle.
    (d,) = found
    effect, param, truth = {"stiffness": ("drivetrain_compliance", "K_Eff", 2000.0),
                            "gain": ("torque_sensor_gain", "gain", 1.06),
                            "delay": ("sensor_delay", "delay_s", 0.008)}[change]
    assert d.verdict == "identified" and d.effect == effect, d.describe()
    assert d.params[param] == pytest.approx(truth, rel=0.10)
    assert d.t - 30.0 <= 10.0


@pytest.mark.slow
def test_an_unchanged_rig_raises_nothing_in_five_minutes():
    _mon, cycles, events = _watch(_ride(300.0, seed=7))
    assert events == []
    assert len(cycles) >= 290
    judged = [c for c in cycles if c.change_deg is not None]
    assert max(c.change_deg for c in judged) < judged[-1].threshold_deg


def test_a_change_that_goes_away_is_said_to_be_over():
    _mon, _cycles, events = _watch(_ride(60.0, at=30.0, until=40.0, gain=1.06))
    assert [e.kind for e in events] == ["mismatch", "within"]
    # Back once a whole window is past the change: window_cycles − 1 cycles later.
    assert 40.0 <= events[1].began_s <= 40.0 + MonitorSettings().window_cycles


def test_the_blocks_the_samples_come_in_do_not_matter():
    data = _ride(36.0, at=30.0, gain=1.06)
    _, a, ea = _watch(data, block=100)
    _, b, eb = _watch(data, block=37)
    assert [c.rms_deg for c in a] == pytest.approx([c.rms_deg for c in b], rel=1e-9)
    assert [e.began_s for e in ea] == [e.began_s for e in eb]


def test_flagged_samples_are_bridged_and_not_judged():
    t, angle, torque, t_eff = _ride(40.0)
    torque[12_000:12_050] = np.nan                  # a 50 ms dropout
    ok = np.ones(len(t), bool)
    ok[25_000:25_030] = False
    mon = ModelMonitor(ROAD)
    out = mon.add(t, angle, torque, t_eff, ok)
    assert not any(isinstance(x, ModelEvent) for x in out)


@pytest.mark.parametrize("bad", [{"window_cycles": 0}, {"reference_cycles": 2},
                                 {"k_sigma": 0.0}, {"min_ratio": 0.5}])
def test_settings_out_of_range_are_refused(bad):
    with pytest.raises(ConfigError):
        MonitorSettings(**bad)


def test_a_sparse_reading_is_held_to_the_next():
    from pipeline.recording import hold_last

    got = hold_last(np.array([30, 10]), np.array([2.0, 1.0]), np.arange(5, 45, 10), 9.0)
    assert got.tolist() == [9.0, 1.0, 1.0, 2.0]


def test_a_recording_too_short_to_judge_says_what_it_needs():
    from contract.drive import PAPER_ROAD
    from pipeline.monitor import replay
    from pipeline.recording import Recording

    t, angle, torque, _ = _ride(12.0)
    rec = Recording(t=t, angle=np.radians(np.unwrap(angle, period=360.0)), torque=torque,
                    sample_rate_hz=1000.0, nominal=PAPER_ROAD, source="short")
    out = replay(rec, None, MonitorSettings(reference_cycles=10, window_cycles=4))
    assert out["events"] == [] and out["cycles_judged"] == 0
    assert "the reference needs 10, after a window of 4" in out["summary"], out["summary"]
