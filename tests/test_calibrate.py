"""The calibration wizard, run as CI runs it (--scripted on the virtual rig),
as a person runs it (answers typed at the prompts), and in bad situations."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.files import load_calibration
from calibration.wizard import Plan, Point, RigLink, Wizard, pot_point
from contract.errors import CalibrationError
from ergorig.main import main
from tests.helpers import NoTransport

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "calibration"
TRUE = (1.5, 8.0, 0.4)          # the simulator's default true pot curve (N·m of band vs V)


def _run(tmp_path: Path, capsys, *args: str) -> tuple[int, dict]:
    import json

    code = main(["calibrate", *args, "--rig", "virtual", "--calibration",
                 str(tmp_path / "cal.yaml"), "--json"])
    return code, json.loads(capsys.readouterr().out)


# Whole pot calibrations (12 points each): the slow tier.  The fast tier has the
# scripted stiffness calibration, end to end, and the pot fit on its own.
@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("wind", [0.0, 0.01])
def test_scripted_pot_recovers_the_hidden_curve(tmp_path: Path, capsys, wind: float):
    sim = tmp_path / "sim.yaml"
    sim.write_text(yaml.safe_dump({"drive": {"wind_c2": wind}}))
    code, out = _run(tmp_path, capsys, "pot", "--scripted", "--plan", str(DEPLOY / "pot-plan.yaml"),
                     "--sim-config", str(sim))
    assert code == 0
    assert ("cadence" in out["form"]) == (wind > 0)
    assert out["validation_error_pct_fs"] < 2.0
    # The daemon's T_Eff from the new file against the true resistance, across the range.
    cal = load_calibration(out["file"], rig_id="virtual")
    v = np.linspace(*out["valid_range_V"], 50)
    fs = out["full_scale_Nm"]
    for rpm in (60.0, 90.0):
        w = rpm * 2 * np.pi / 60
        truth = TRUE[0] + TRUE[1] * v + TRUE[2] * v ** 2 + wind * w ** 2
        err = np.abs(cal.t_eff(v, np.full_like(v, w)) - truth).max() / fs * 100
        assert err < 2.0, (rpm, err)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_daemon_applies_the_wizards_file(tmp_path: Path, capsys):
    """Calibrate, then run the virtual rig with that file: the daemon's T_Eff
    (recorded, through its own calibration code) is the simulator's true
    resistance.  Tare and TDC from the wizard are applied too."""
    from rig.virtual import run_virtual_rig
    from tests.helpers import mcap_channel

    sim = tmp_path / "sim.yaml"
    sim.write_text(yaml.safe_dump({"sensors": {"tdc_offset_deg": 4.0,
                                               "force_offset_N": [6.0, -3.0, 2.0, 5.0]}}))
    for kind in ("tare", "tdc", "pot"):
        if kind == "pot":
            plan = _short_pot_plan(tmp_path)
        else:
            plan = tmp_path / f"{kind}.yaml"
            plan.write_text(yaml.safe_dump({"kind": kind, "hold_s": 2.0, "points": [{}]}))
        code, out = _run(tmp_path, capsys, kind, "--scripted", "--plan", str(plan), "--sim-config",
                         str(sim))
        assert code == 0, out
    cal = load_calibration(tmp_path / "cal.yaml", rig_id="virtual")
    assert cal.tdc_offset_deg() == pytest.approx(4.0, abs=0.05)
    assert np.allclose(cal.tare_offsets(), [6.0, -3.0, 2.0, 5.0], atol=0.3)
    res = run_virtual_rig(8.0, tmp_path / "rec", sim_config=str(sim), realtime=False,
                          calibration=str(tmp_path / "cal.yaml"),
                          overrides={"zenoh": {"enabled": False}})
    t_eff = [m["value"] for m in mcap_channel(Path(res["mcap"]), "/load/t_eff")
             if m["value"] is not None]
    assert len(t_eff) > 300       # ~800 pot frames; a cadence-term curve waits for a cycle
    # The default sim brakes with T_Eff 20.7 N·m (no wind friction).
    assert np.mean(t_eff) == pytest.approx(20.7, abs=0.02 * out["full_scale_Nm"])
    assert res["mean_torque_Nm"] == pytest.approx(20.7, abs=0.5)   # tare applied


@pytest.mark.timeout(200)
def test_scripted_stiffness_recovers_K(tmp_path: Path, capsys):
    sim = tmp_path / "sim.yaml"
    sim.write_text(yaml.safe_dump({"drive": {"K_Eff": 4200.0}}))
    code, out = _run(tmp_path, capsys, "stiffness", "--scripted", "--plan",
                     str(DEPLOY / "stiffness-plan.yaml"), "--sim-config", str(sim))
    assert code == 0
    assert out["K_Eff"] == pytest.approx(4200.0, rel=0.05) and out["r2"] > 0.99
    assert load_calibration(out["file"], require_pot=False).model.stiffness is not None
    # The steps say "crank horizontal, forward": the virtual operator holds it there
    # (the encoder reads 90° plus the deflection, a fraction of a degree).
    assert all(abs(p["angle_deg"] - 90.0) < 2.0 for p in out["points"]), out["points"]
    assert not any("encoder steps" in w for w in out["warnings"])     # 43 steps of 0.022°


def _short_pot_plan(tmp_path: Path) -> Path:
    """Six points (three brake levels at both of the shipped plan's cadences), each held
    and judged as in the shipped twelve: for tests of what follows a pot calibration,
    not of the curve's quality (the shipped plan's tests above are)."""
    plan = tmp_path / "pot-plan-short.yaml"
    plan.write_text(yaml.safe_dump({"kind": "pot", "points": [
        {"brake_level": lv, "cadence_rpm": rpm} for rpm, lvs in ((60, (2, 7, 12)),
                                                                 (90, (12, 7, 2)))
        for lv in lvs]}), encoding="utf-8")
    return plan


def _same_run(out: dict) -> dict:
    """A calibration's result, less what names this run (its file, and the hash of a
    file that carries the date)."""
    return {k: v for k, v in out.items() if k not in ("file", "content_hash")}


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("kind", ["stiffness", "pot"])
def test_a_scripted_calibration_run_twice_is_the_same_to_the_last_digit(tmp_path: Path, capsys,
                                                                        kind: str):
    """The wizard decides on data time and the virtual rig keeps in step with it, so the
    machine's load, the scheduler and Zenoh's timing change nothing.  The pot's plan is
    the short one: each point is held and decided as in the shipped twelve."""
    plan = _short_pot_plan(tmp_path) if kind == "pot" else DEPLOY / f"{kind}-plan.yaml"
    runs = []
    for i in range(2):
        code, out = _run(tmp_path / str(i), capsys, kind, "--scripted", "--plan", str(plan))
        assert code == 0
        runs.append(_same_run(out))
    assert runs[0] == runs[1]
    assert len(runs[0]["points"]) > 3


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_stiffness_from_a_coarse_encoder_is_flagged(tmp_path: Path, capsys):
    """A 2048-count encoder reads the 0.95° deflection at 50 N·m in 5 steps: r² still
    looks excellent, so the wizard must say what the quantisation allows."""
    sim = tmp_path / "sim.yaml"
    sim.write_text(yaml.safe_dump({"sensors": {"encoder_counts": 2048}}))
    code, out = _run(tmp_path, capsys, "stiffness", "--scripted", "--plan",
                     str(DEPLOY / "stiffness-plan.yaml"), "--sim-config", str(sim))
    assert code == 0
    assert out["angle_step_deg"] == pytest.approx(360 / 2048)
    assert out["K_quantisation_pct"] > 10
    assert any("encoder steps" in w for w in out["warnings"]), out["warnings"]


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_interactive_tdc_session_typed_at_the_prompts(tmp_path: Path):
    sim = tmp_path / "sim.yaml"
    sim.write_text(yaml.safe_dump({"sensors": {"tdc_offset_deg": 7.5}}))
    out = tmp_path / "cal.yaml"
    p = subprocess.run(
        [sys.executable, "-m", "ergorig.main", "calibrate", "tdc", "--rig", "virtual",
         "--virtual", "--sim-config", str(sim), "--calibration", str(out), "--operator", "tester"],
        input="\na\ny\n", capture_output=True, text=True, timeout=180,
        env={**os.environ, "COLUMNS": "120"})
    assert p.returncode == 0, p.stderr + p.stdout
    assert "Press Enter when ready" in p.stdout and "Write the calibration file?" in p.stdout
    cal = load_calibration(out, rig_id="virtual", require_pot=False)
    assert cal.model.operator == "tester"
    assert cal.tdc_offset_deg() == pytest.approx(7.5, abs=0.05)


def test_corrupt_existing_file_is_refused_with_a_way_on(tmp_path: Path, capsys):
    (tmp_path / "cal.yaml").write_text("rig_id: [unclosed\n")
    code = main(["calibrate", "tare", "--rig", "virtual", "--virtual", "--calibration",
                 str(tmp_path / "cal.yaml"), "--json"])
    assert code == 2
    err = capsys.readouterr().out
    assert "corrupt" in err and "--new" in err
    assert (tmp_path / "cal.yaml").read_text() == "rig_id: [unclosed\n"   # untouched


def test_plan_errors_name_the_file_and_field(tmp_path: Path, capsys):
    bad = tmp_path / "plan.yaml"
    bad.write_text(yaml.safe_dump({"kind": "pot", "points": [{"brake_level": 99}]}))
    code = main(["calibrate", "pot", "--rig", "virtual", "--scripted", "--plan", str(bad), "--json"])
    assert code == 2
    msg = capsys.readouterr().out
    assert str(bad) in msg and "brake_level" in msg


def _link_with(t: np.ndarray, rpm: np.ndarray, torque: float, pot_v: float) -> RigLink:
    link = RigLink(NoTransport(), "virtual")
    theta = np.cumsum(rpm * 2 * np.pi / 60 * 0.001)
    seq = np.arange(len(t))
    link.ingest("crank/angle", {"seq": list(seq), "t": list(t),
                                "value": list(np.degrees(theta) % 360)})
    link.ingest("crank/torque", {"seq": list(seq), "t": list(t), "value": [torque] * len(t)})
    pt = t[::10]
    link.ingest("load/t_eff", {"seq": list(seq[::10]), "t": list(pt), "value": [None] * len(pt),
                               "pot_V": [pot_v] * len(pt)})
    return link


def test_unsteady_pedalling_and_pot_out_of_range_are_clear():
    t = np.arange(60000) * 0.001
    plan = Plan(kind="pot", settle_s=0.0, max_wait_cycles=30, points=[{}])
    wobbly = 60 + 6 * np.sin(2 * np.pi * t / 7)
    with pytest.raises(CalibrationError, match="unsteady pedalling"):
        pot_point(_link_with(t, wobbly, 20.0, 2.0), 0, plan, 101.6)
    with pytest.raises(CalibrationError, match="potentiometer out of range"):
        pot_point(_link_with(t, np.full_like(t, 60.0), 20.0, 6.49), 0, plan, 101.6)
    ok = pot_point(_link_with(t, np.full_like(t, 60.0), 20.0, 2.0), 0, plan, 101.6)
    assert isinstance(ok, Point) and ok.values["T_Eff_Nm"] == pytest.approx(20.0, abs=1e-6)


def test_the_scripted_engineer_redoes_a_badly_pedalled_point_once():
    """As the message says: a point the pedalling spoiled is redone (once, as a lab
    engineer would); still unsteady, the run stops with the rider's error."""
    from calibration.ui import ScriptedOperator
    from calibration.wizard import UnsteadyPedalling

    t = np.arange(60000) * 0.001
    link = _link_with(t, 60 + 6 * np.sin(2 * np.pi * t / 7), 20.0, 2.0)
    link.status = {"samples": len(t)}
    said: list[str] = []
    op = ScriptedOperator(lambda p: 0, said.append)
    plan = Plan(kind="pot", settle_s=0.0, max_wait_cycles=30,
                points=[{"brake_level": 6, "cadence_rpm": 60}])
    with pytest.raises(UnsteadyPedalling, match="unsteady pedalling"):
        Wizard(link, op, I_Eff=101.6).collect("pot", plan)
    assert [m.split(":")[0] for m in said] == ["step 1/1", "  redo", "step 1/1"]
    # The rig's own faults are not the rider's: no redo.
    link = _link_with(t, np.full_like(t, 60.0), 20.0, 6.49)
    link.status = {"samples": len(t)}
    said.clear()
    with pytest.raises(CalibrationError, match="potentiometer out of range"):
        Wizard(link, ScriptedOperator(lambda p: 0, said.append), I_Eff=101.6).collect("pot",
                                                                                  plan)
    assert [m.split(":")[0] for m in said] == ["step 1/1"]


def test_a_daemon_that_sends_status_but_no_samples_is_named_not_waited_on():
    """Status keeps coming, no samples do (a silent bus): the point's limit counts
    samples, so without this the wizard waited for ever."""
    import threading

    from calibration.ui import ScriptedOperator

    link = RigLink(NoTransport(), "virtual")
    stop = threading.Event()

    def status() -> None:
        while not stop.wait(0.05):
            link.ingest("status", {"samples": 0})

    th = threading.Thread(target=status)
    th.start()
    try:
        plan = Plan(kind="tare", points=[{}])
        wiz = Wizard(link, ScriptedOperator(lambda p: 0, lambda m: None), I_Eff=101.6,
                     no_data_timeout_s=0.5)
        with pytest.raises(CalibrationError, match="status arrives but no samples"):
            wiz.collect("tare", plan)
    finally:
        stop.set()
        th.join()


def test_too_few_points_and_non_monotonic_curve_are_refused():
    wiz = Wizard(RigLink(NoTransport(), "virtual"), None, I_Eff=101.6)  # type: ignore[arg-type]
    pts = [Point({"pot_V": v, "T_Eff_Nm": 3 + 8 * v, "cadence_rpm": 60.0}, "") for v in (1, 2, 3)]
    with pytest.raises(CalibrationError, match="need at least 4"):
        wiz.fit("pot", pts, None)
    zig = [Point({"pot_V": v, "T_Eff_Nm": T, "cadence_rpm": 60.0}, "")
           for v, T in ((0.5, 5), (1.0, 10), (1.5, 14), (2.0, 16), (2.5, 14), (3.0, 10))]
    with pytest.raises(CalibrationError, match="not monotonic"):
        wiz.fit("pot", zig, None)


def test_no_data_from_the_rig_is_a_clear_error(tmp_path: Path, capsys, free_port: int):
    code = main(["calibrate", "tdc", "--rig", "virtual", "--connect",
                 f"tcp/127.0.0.1:{free_port}", "--calibration", str(tmp_path / "c.yaml"), "--json"])
    assert code == 3          # the environment, not the input: nothing is listening there
    out = capsys.readouterr().out
    assert "cannot reach Zenoh endpoint" in out and "is the daemon running" in out
