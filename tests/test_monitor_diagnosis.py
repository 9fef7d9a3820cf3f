"""Issue #43's quick diagnosis: after an event the monitor fits each change it knows
alone to the cycles after it, and names one only where one, and only one, brings the
rig back to its reference.

On the virtual rig (preset ``road``, 60 rpm, the compliant nominal of
deploy/config/virtual-compliant.yaml) a chain that loosens, a dynamometer gain that
moves and a lag that appears are each told within 10 s, with the parameter within
10 %; a change it does not know is unexplained; and where the data cannot tell two
changes apart (a torque without ripple), it names both and claims neither."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ergorig.main import main
from pipeline.models import DriveParams, simulate_lti
from pipeline.monitor import DiagnosisInput, ModelEvent, ModelMonitor, diagnose

ROOT = Path(__file__).resolve().parents[1]
CHANGE_AT = 30.0


def _record(tmp_path: Path, change: dict, seconds: float = 40.0) -> str:
    from rig.virtual import run_virtual_rig

    s = run_virtual_rig(seconds, tmp_path, config=str(ROOT / "deploy/config/virtual-compliant.yaml"),
                        realtime=False, overrides={"zenoh": {"enabled": False}},
                        sim_overrides={"preset": "road",
                                       "changes": [{"at_s": CHANGE_AT, "set": change}]})
    return str(s["mcap"])


def _monitor(rec: str, capsys) -> dict:
    assert main(["monitor", rec, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("change,effect,param,truth", [
    # The fast tier sees the stiffness diagnosed through the daemon (test_monitor_daemon).
    pytest.param({"drive.K_Eff": 2000.0}, "drivetrain_compliance", "K_Eff", 2000.0,
                 marks=pytest.mark.slow),
    pytest.param({"sensors.torque_gain": 1.06}, "torque_sensor_gain", "gain", 1.06,
                 marks=pytest.mark.slow),
    pytest.param({"sensors.torque_delay_s": 0.008}, "sensor_delay", "delay_s", 0.008,
                 marks=pytest.mark.slow),
], ids=["stiffness", "gain", "delay"])
def test_a_change_mid_session_is_told_within_ten_seconds(tmp_path: Path, capsys, change,
                                                         effect, param, truth):
    out = _monitor(_record(tmp_path, change), capsys)
    assert out["nominal"]["kind"] == "compliant" and out["resistance"] == "recorded T_Eff"
    (e,) = out["events"]
    assert e["kind"] == "mismatch" and CHANGE_AT - 1.0 <= e["began_s"] <= CHANGE_AT + 1.0, e
    (d,) = out["diagnoses"]
    assert d["t"] - CHANGE_AT <= 10.0, d               # simulated time, event to finding
    assert d["verdict"] == "identified" and d["effect"] == effect, d["description"]
    assert d["params"][param] == pytest.approx(truth, rel=0.10)
    # The rest were fitted too, and each leaves distinctly more than the one named.
    best = next(f for f in d["fits"] if f["effect"] == effect)
    others = [f for f in d["fits"] if f["effect"] != effect]
    assert others and all(f["rms_deg"] >= 1.25 * best["rms_deg"] for f in others)
    assert f"diagnosed as a change of {effect}" in out["summary"]


@pytest.mark.slow
def test_a_change_it_does_not_know_is_unexplained(tmp_path: Path, capsys):
    """One pedal's force channel gains an offset: its torque error follows the crank's
    angle, which no change the monitor knows makes; it says so, and names the
    closest."""
    out = _monitor(_record(tmp_path, {"sensors.force_offset_N": [15.0, 15.0, 0.0, 0.0]}),
                   capsys)
    (d,) = out["diagnoses"]
    assert d["verdict"] == "unexplained" and d["effect"] is None and d["params"] == {}
    assert "unexplained by the changes the monitor knows" in d["description"]
    assert "found no known change" in out["summary"]


def _synthetic(ripple_Nm: float, gain_after: float, seconds: float = 45.0,
               seed: int = 3) -> list:
    """A compliant drive at 60 rpm driven open loop by a torque of constant mean (the
    resistance) and a twice-per-turn ripple, its dynamometers' gain stepping at 30 s;
    the angle read with 0.005° of noise.  Everything the monitor saw, in order."""
    p = DriveParams.from_total(101.6, 0.06, K_Eff=3000.0, C_Eff=2.0)
    dt, T = 1e-3, 20.0
    t = np.arange(round(seconds / dt)) * dt
    w0 = 2 * math.pi
    tau = T + ripple_Nm * np.sin(2 * w0 * t)
    x = simulate_lti(tau, dt, p, x0=np.array([0.0, 0.0, w0, w0]), resist=np.full(len(t), T))
    rng = np.random.default_rng(seed)
    angle = np.degrees(x[:, 0] + rng.normal(0, math.radians(0.005), len(t))) % 360
    measured = tau * np.where(t >= CHANGE_AT, gain_after, 1.0)
    mon = ModelMonitor(p, dt)
    got = []
    for i in range(0, len(t), 100):
        sl = slice(i, i + 100)
        got += mon.add(t[sl], angle[sl], measured[sl], np.full(len(t[sl]), T))
    return got


def test_a_gain_on_a_rippled_torque_is_told_from_a_zero_shift():
    got = _synthetic(ripple_Nm=15.0, gain_after=1.06)
    assert [x.kind for x in got if isinstance(x, ModelEvent)] == ["mismatch"]
    (inp,) = [x for x in got if isinstance(x, DiagnosisInput)]
    d = diagnose(inp)
    assert d.verdict == "identified" and d.effect == "torque_sensor_gain", d.describe()
    assert d.params["gain"] == pytest.approx(1.06, rel=0.01)


def test_where_nothing_tells_two_changes_apart_both_are_named_and_neither_claimed():
    """Without ripple a gain and a zero shift are one and the same extra torque: both
    fit, and the diagnosis is ambiguous."""
    got = _synthetic(ripple_Nm=0.0, gain_after=1.06)
    (inp,) = [x for x in got if isinstance(x, DiagnosisInput)]
    d = diagnose(inp)
    assert d.verdict == "ambiguous" and d.effect is None and d.params == {}, d.describe()
    named = {f["effect"] for f in d.fits if f["rival"]}
    assert {"torque_sensor_gain", "torque_sensor_offset"} <= named
    assert "none is claimed" in d.describe()
