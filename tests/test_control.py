"""Closed-loop road-load control on the virtual rig: tracking, limits, safety."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from contract.errors import ConfigError
from emulator_control.config import ControlConfig
from emulator_control.control import MODE_POSITION, MODE_RELEASE, RoadLoadController
from emulator_control.planner import plan_road
from rig.virtual import run_virtual_rig
from tests.helpers import mcap_channel


def _series(path: Path, topic: str, key: str = "value") -> tuple[np.ndarray, np.ndarray]:
    msgs = mcap_channel(path, topic)
    return (np.array([m["t"] for m in msgs]),
            np.array([math.nan if m[key] is None else m[key] for m in msgs]))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_road_load_tracks_the_52_17_road_through_a_cadence_change(tmp_path: Path):
    res = run_virtual_rig(
        60.0, tmp_path, realtime=False,
        # As fast as possible there is no real-time guarantee: on a loaded machine the
        # simulator may stall longer than the 70 ms watchdog, which is tested in real
        # time below; here it is relaxed.
        overrides={"zenoh": {"enabled": False},
                   "control": {"enabled": True, "scenario": {"gear": "52/17"},
                               "frame_timeout_s": 3.0}},
        sim_overrides={"rider": {"plan": [{"rpm": 60, "duration_s": 30},
                                          {"rpm": 75, "duration_s": 600}]}})
    path = Path(res["mcap"])
    tc, target = _series(path, "/control/brake", "target_Nm")
    _, pos = _series(path, "/control/brake", "position_pct")
    _, mode = _series(path, "/control/brake", "mode")
    tt, t_eff = _series(path, "/load/t_eff")
    for (a, b), rpm in (((20, 30), 60), ((50, 59), 75)):
        road = plan_road("52/17", rpm).T_Eff
        m, mc = (tt > a) & (tt < b), (tc > a) & (tc < b)
        assert np.nanmean(target[mc]) == pytest.approx(road, rel=0.03)     # cadence held
        assert np.nanmean(t_eff[m]) == pytest.approx(np.nanmean(target[mc]), rel=0.03)
    assert np.all((pos >= 0) & (pos <= 100))                                  # never beyond
    assert set(mode[:-1].astype(int)) == {MODE_POSITION}   # no release while riding


@pytest.mark.timeout(120)
def test_frame_outage_releases_the_brake_in_the_outage(tmp_path: Path):
    """The watchdog releases the brake once the frames have stopped for its 70 ms, and
    while they are still stopped (the outage lasts 500 ms).  How soon past 70 ms is a
    timing figure of the machine (``benchmarks.brake_release``, docs/performance.md):
    in the loaded suite one release came at 103.5 ms."""
    res = run_virtual_rig(
        5.0, tmp_path, realtime=True,
        overrides={"zenoh": {"enabled": False},
                   "control": {"enabled": True, "T_Eff_setpoint_Nm": 18.0}},
        sim_overrides={"faults": {"outages": [{"at_s": 3.0, "duration_s": 0.5}]}})
    ev = [e for e in mcap_channel(Path(res["mcap"]), "/events")
          if e.get("event") == "brake_released"]
    assert len(ev) >= 1
    assert 70.0 <= ev[0]["since_last_frame_ms"] < 500.0
    _, mode = _series(Path(res["mcap"]), "/control/brake", "mode")
    assert MODE_RELEASE in set(mode.astype(int))


def test_pi_limits_antiwindup_and_latched_release():
    cfg = ControlConfig(enabled=True, T_Eff_setpoint_Nm=30.0, position_max_pct=60.0,
                        rate_limit_pct_per_s=20.0)
    c = RoadLoadController(cfg)
    c.on_cadence(60.0)
    cmds = [c.update(0.01 * i, 5.0) for i in range(1, 1001)]     # far below target for 10 s
    pos = np.array([x.position_pct for x in cmds if x is not None])
    assert pos.max() <= 60.0 and np.all(np.diff(pos) <= 20.0 * 0.01 + 1e-9)
    assert c.integral <= 60.0                                     # no windup past the limit
    # As soon as the measurement exceeds the target, the command comes down at once.
    down = c.update(10.02, 40.0)
    assert down is not None and down.position_pct < 60.0
    r = c.release(10.03, "e-stop")
    assert r.mode == MODE_RELEASE and r.position_pct == 0.0
    assert c.update(10.04, 5.0) is None                           # latched
    back = c.resume(10.045)                 # bumpless: where the loop had it
    assert back.mode == MODE_POSITION and back.position_pct == down.position_pct
    assert c.update(10.05, 5.0) is not None
    with pytest.raises(ConfigError):
        RoadLoadController(ControlConfig(position_min_pct=50, position_max_pct=40))


def test_control_needs_a_calibration(tmp_path: Path):
    from rig.config import RigConfig
    from rig.session import daemon_session

    cfg = RigConfig(zenoh={"enabled": False}, recording={"enabled": False},
                    control={"enabled": True})
    with pytest.raises(ConfigError, match="calibrated"), daemon_session(cfg, None, None):  # type: ignore[arg-type]
        pass


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_servo_makes_the_light_rig_feel_like_the_heavy_one(tmp_path: Path):
    """The 5.2 kg·m² rig with the servo emulating 101.6 kg·m² gives the crank-angle
    residual of the real 101.6 kg·m² configuration at 60 rpm (the paper's own
    analysis: ten cycles nearest 60 rpm, averaged, Fourier-smoothed), within
    0.1° rms, where the light rig without it differs by far more."""
    from pipeline.analysis import representative_cycle
    from pipeline.recording import read_mcap

    def residual(name: str, sim: dict, ov: dict) -> np.ndarray:
        r = run_virtual_rig(40.0, tmp_path / name, realtime=False,
                            overrides={"zenoh": {"enabled": False}, **ov},
                            sim_overrides={"seed": 3, **sim})
        return np.degrees(representative_cycle(read_mcap(Path(r["mcap"])), 60.0).residual_smooth)

    road = residual("road", {"preset": "road"}, {})
    emulated = residual("emulated", {"preset": "monark", "servo": {
        "enabled": True, "rider_feels_I_Eff": 101.6}}, {"emulation": {"enabled": True}})
    light = residual("light", {"preset": "monark"}, {})
    rms = float(np.sqrt(np.mean((emulated - road) ** 2)))
    assert rms < 0.1
    assert float(np.sqrt(np.mean((light - road) ** 2))) > 5 * rms


def test_servo_speed_loop_margins_against_the_two_mass_resonance():
    from pipeline.servo import speed_loop_margins
    from sim_hw.config import ServoConfig

    sv = ServoConfig()
    m = speed_loop_margins(sv.kp_Nms_per_rad, sv.ki_Nm_per_rad, sv.torque_time_constant_s,
                           I_c=0.06, I_L=5.2 - 0.06, K=3000.0, C=2.0)
    assert m.phase_margin_deg > 30 and m.gain_margin_db > 6
    assert 30 < m.two_mass_hz < 40


@pytest.mark.timeout(120)
def test_estop_signal_releases_the_brake(tmp_path: Path):
    import os
    import signal
    import subprocess
    import sys

    import yaml

    cfg = tmp_path / "rig.yaml"
    cfg.write_text(yaml.safe_dump({"zenoh": {"enabled": False},
                                   "control": {"enabled": True, "T_Eff_setpoint_Nm": 18.0,
                                               "frame_timeout_s": 3.0}}))
    p = subprocess.Popen([sys.executable, "-m", "ergorig.main", "virtual-rig", "--duration", "5",
                          "--out", str(tmp_path), "--config", str(cfg), "--json",
                          "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    assert p.stderr is not None
    for line in p.stderr:       # readiness: the e-stop handler is installed
        if "is the e-stop" in line:
            break
    os.kill(p.pid, signal.SIGUSR1)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    import json

    mcap = Path(json.loads(out)["mcap"])
    ev = [e for e in mcap_channel(mcap, "/events") if e.get("event") == "brake_released"]
    assert any(e["reason"] == "e-stop (SIGUSR1)" for e in ev)


@pytest.mark.parametrize("held_at", [0.0, 35.0])
def test_a_resume_at_the_lower_limit_says_the_loop_holds_there(held_at, caplog):
    """An e-stop while the loop's commands are still its lower limit: the resume puts
    the brake back there, where the pot may read below its connected range and the
    loop never acts; the daemon says so rather than that control resumed."""
    from daq import codec as C
    from daq.clock import LogClock
    from daq.controlpart import ControlPart, Sender
    from daq.output import Output

    cfg = ControlConfig(enabled=True, T_Eff_setpoint_Nm=18.0)
    loop = RoadLoadController(cfg)
    loop.on_cadence(60.0)
    loop.position = loop.integral = held_at           # where the loop had the brake
    codec = C.load_codec()
    part = ControlPart(cfg, 0.001, codec, Sender(None, codec), Output(None, None, None,
                                                                      LogClock()),
                       None, loop, None)
    part.safety_release("e-stop (test)")
    part.resume()
    said = [r.getMessage() for r in caplog.records if r.name == "daq.controlpart"]
    assert loop.position == held_at and not loop.released
    assert ("at the lower limit" in said[-1]) == (held_at == 0.0), said
