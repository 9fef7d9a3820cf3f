"""The paper's analyses: known answers on synthetic data, an independent
simulator, and the reproduction of the paper's findings."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from contract.config import deep_merge
from contract.drive import NominalDrive
from ergorig.main import main
from pipeline import analysis as an
from pipeline import cycles as cy
from pipeline.models import DriveParams
from pipeline.recording import Recording
from pipeline.transfer import g2
from tests.independent_sim import record

TWO_PI = 2 * math.pi


def _steady_recording(p: DriveParams, rpm: float = 60.0, seconds: float = 14.0,
                      torque_error: np.ndarray | None = None) -> Recording:
    """Exact periodic steady state of ``p`` from its transfer function."""
    w0 = rpm * TWO_PI / 60
    t = np.arange(0, seconds, 1e-3)
    harm = {1: 0.8 + 0.3j, 2: 7.0 - 2.0j, 3: 0.5j, 4: 0.6 + 0.2j}  # torque amplitudes
    torque = 20.0 + sum(np.real(a * np.exp(1j * n * w0 * t)) for n, a in harm.items())
    theta = w0 * t + sum(np.real(g2(1j * n * w0, p) * a * np.exp(1j * n * w0 * t))
                         for n, a in harm.items())
    theta = theta - theta[0] + 1e-6
    meas = torque if torque_error is None else torque + torque_error(t)
    return Recording(t=t, angle=theta, torque=meas, sample_rate_hz=1000.0,
                     nominal=NominalDrive(I_Eff=p.I_Eff, T_Eff=20.0, I_Crk=p.I_Crk),
                     source="synthetic")


def test_frequency_response_fit_recovers_known_parameters():
    truth = DriveParams.from_total(40.0, 0.07, K_Eff=2200.0, C_Eff=3.0)
    rc = an.representative_cycle(_steady_recording(truth))
    pts = an.cycle_harmonics(rc, (1, 2, 3, 4))
    fit = an.fit_frequency_response(pts, DriveParams.from_total(40.0, 0.07, K_Eff=3000, C_Eff=1),
                                    ("I_Eff", "K_Eff", "C_Eff"))
    assert fit.params.K_Eff == pytest.approx(2200, rel=0.01)
    assert fit.params.I_Eff == pytest.approx(40.0, rel=0.01)
    assert fit.params.C_Eff == pytest.approx(3.0, abs=0.3)


def test_optimiser_needs_no_torque_change_for_the_true_model():
    truth = DriveParams.from_total(101.6, 0.06, K_Eff=3000.0, C_Eff=2.0)
    rc = an.representative_cycle(_steady_recording(truth))
    fit = an.fit_cycle(rc, truth)
    assert fit.rms_deg < 2e-3 and fit.torque_change_rms < 0.05
    rigid = an.fit_cycle(rc, truth.as_rigid())
    assert rigid.rms_deg > 20 * fit.rms_deg and rigid.torque_change_rms == pytest.approx(1.0)


def test_optimiser_recovers_a_torque_measurement_error():
    truth = DriveParams.from_total(5.2, 0.06, K_Eff=3000.0, C_Eff=2.0)
    w0 = TWO_PI
    err = 0.5 * np.sqrt(2)  # rms 0.5 N·m at the 2nd harmonic
    rec = _steady_recording(truth, torque_error=lambda t: err * np.cos(2 * w0 * t + 0.4))
    rc = an.representative_cycle(rec)
    before = an.fit_cycle(rc, truth, torque_budget=1e-6)
    after = an.fit_cycle(rc, truth, torque_budget=1.0)
    # |G(j·2ω0)| ≈ 0.05 °/(N·m) here, so 0.5 N·m rms of error is ≈ 0.025° rms.
    expected = 0.5 * abs(g2(2j * w0, truth)) * 180 / math.pi
    assert before.rms_deg == pytest.approx(expected, rel=0.25)
    assert after.rms_deg < before.rms_deg / 10
    assert after.torque_change_rms == pytest.approx(0.5, rel=0.1)


def test_cycle_averaging_and_selection_on_a_cadence_step():
    p = DriveParams.from_total(5.2, 0.06, K_Eff=3000.0)
    a, b = _steady_recording(p, 50, 16), _steady_recording(p, 70, 16)
    t = np.concatenate([a.t, b.t + 16.0])
    ang = np.concatenate([a.angle, b.angle - b.angle[0] + a.angle[-1] + 50 * TWO_PI / 60e3])
    rec = Recording(t=t, angle=ang, torque=np.concatenate([a.torque, b.torque]),
                    sample_rate_hz=1000, nominal=a.nominal, source="step")
    rc = an.representative_cycle(rec, 70)
    assert rc.cadence_rpm == pytest.approx(70, abs=0.05)
    assert all(c.t0 >= 16.0 for c in rc.cycles) and len(rc.cycles) == 10
    assert rc.torque_power > 0.999 and rc.residual_power > 0.99
    i = cy.select_consecutive(rc.all_cycles, 50)
    assert all(c.t1 <= 16.0 for c in rc.all_cycles[i:i + 10])  # inside the 50 rpm plateau


def test_independent_simulator_K_recovered_and_rigid_much_worse(tmp_path: Path, capsys):
    csv = record(tmp_path / "other-lab.csv", I_Eff=90.0, K=2500.0, C=3.0, rpm=62)
    assert main(["analyze", str(csv), "--json", "--report", str(tmp_path / "rep")]) == 0
    out = json.loads(capsys.readouterr().out)
    comp, rigid = out["models"]["compliant"], out["models"]["rigid"]
    assert comp["params"]["K_Eff"] == pytest.approx(2500, rel=0.10)
    assert rigid["phase_inverted"] is True
    assert comp["rms_deg"] < rigid["rms_deg"] / 5
    assert set(comp["params"]) >= {"I_Eff", "K_Eff", "C_Eff"}
    assert Path(out["report"]["trajectories"]).stat().st_size > 20_000
    assert Path(out["report"]["bode"]).stat().st_size > 20_000


def test_analyze_rejects_bad_input_with_exit_code_2(tmp_path: Path, capsys):
    assert main(["analyze", str(tmp_path / "nope.csv"), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)
    assert "not found" in err["error"]


# The simulated rigs differ from everything the analysis is told by a few per cent.
OFF_NOMINAL = {"road": {"drive": {"I_Eff": 101.6 * 1.03, "K_Eff": 3000 * 0.96, "I_Crk": 0.063}},
               "monark": {"drive": {"I_Eff": 5.2 * 0.97, "K_Eff": 3000 * 1.04, "I_Crk": 0.057}}}


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_reproduce_passes_on_a_rig_that_is_not_its_nominal(tmp_path: Path, capsys, monkeypatch):
    """The lab's procedure on a rig a few per cent off every nominal value: the wizard's
    pot calibration (wind friction on) sets the brake, its stiffness step gives K_Eff,
    the planner gives I_Eff; reproduce reports those and what it measured, and passes."""
    from harness import reproduce

    out = reproduce.run(tmp_path, per_preset=OFF_NOMINAL)
    failed = [c for c in out["checks"] if not c["passed"]]
    assert out["passed"] and out["not_checked"] == [], failed
    names = {c["name"] for c in out["cases"]}
    assert names == {"road-60", "road-75", "monark-60", "monark-75"}
    assert out["lab_profile"].endswith("paper-lab.yaml")
    # The road stage's wind friction makes the cadence term of the pot curve matter.
    assert out["calibrations"]["road"]["pot"]["form"].endswith("cadence2")
    for s, true_K in (("road", 3000 * 0.96), ("monark", 3000 * 1.04)):
        assert out["calibrations"][s]["K_Eff"] == pytest.approx(true_K, rel=0.15)
    for c in out["cases"]:
        assert set(c) >= {"name", "rigid_rms_deg", "compliant_rms_deg", "phase_inverted",
                          "calibrated_from", "residual_power_4h_pct", "torque_sd_Nm",
                          "smoothing_rms_deg"}
        assert 72 <= c["residual_power_4h_pct"] <= 88      # the paper's range, as untidy
        assert c["residual_power_4h_mean_curve_pct"] > 95  # the averaged curve alone
        assert "stiffness step" in c["calibrated_from"]["K_Eff"]
        assert "pot calibration" in c["calibrated_from"]["T_Eff"]
        assert c["K_Eff_told"] == out["calibrations"][c["name"].split("-")[0]]["K_Eff"]
        assert c["phase_inverted"] == c["name"].startswith("road")
        assert c["I_Eff"] == pytest.approx(101.61 if c["name"].startswith("road") else 5.17,
                                           abs=0.01)                 # the planner's value
        # Its K/C, held out: they predict the same drive's other cadence.
        assert c["held_out"]["predicts"].split("-")[0] == c["name"].split("-")[0]
        assert c["held_out"]["rms_deg"] <= 0.05
    for s, want in (("road", 101.6 * 1.03), ("monark", 5.2 * 0.97)):
        b = out["bode"][s]
        assert "truth" not in b
        assert b["fitted"]["I_Eff"] == pytest.approx(want, rel=0.03)   # measured, not told
        assert abs(b["fitted"]["I_Eff"] / b["nominal"]["I_Eff"] - 1) > 0.01
    assert 22 < out["bode"]["road"]["transition_rpm"] < 30
    for s in ("road", "monark"):
        pts = out["bode"][s]["points"]
        assert len(pts) == out["bode"][s]["n_points"] >= 4
        # The sweep brackets the transition: two plateaus or more on either side.
        assert len(out["bode"][s]["plateaus_below_omega_z"]) >= 2
        assert len(out["bode"][s]["plateaus_above_omega_z"]) >= 2
        assert {"cadence_rpm", "gain_db", "phase_deg", "harmonic"} <= set(pts[0])
    assert set(out["road_minus_ergo_rms_deg"]) == {"60rpm", "75rpm"}
    assert all(Path(p).exists() for p in out["report"].values())
    table = Path(out["report"]["table"]).read_text(encoding="utf-8")
    assert "| road-60 | rigid model rms error | 0.22° |" in table
    assert "| both | road − ergometer residual, 75 rpm | 0.80° |" in table
    # What the terminal shows fits 80 columns, nothing cut (issue #42: "compli…").
    from ergorig.commands.reproduce import show

    monkeypatch.setenv("COLUMNS", "80")
    show(out)
    shown = capsys.readouterr().out
    tables = shown.split("road vs ergometer")[0]
    assert "…" not in tables and max(len(x) for x in tables.splitlines()) <= 80, tables


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_reproduce_fails_when_the_simulated_drive_is_rigid(tmp_path: Path):
    """A mutation: with no compliance in the simulator the paper's central finding (the
    rigid model fails for emulated road riding, phase inverted) must not pass."""
    from harness import reproduce

    out = reproduce.run(None, sim_overrides={"drive": {"K_Eff": None}}, sweeps=False,
                        calibrate=False)
    assert out["passed"] is False
    failed = {c["check"] for c in out["checks"] if not c["passed"]}
    assert any(name.startswith("rigid model fails for emulated road riding") for name in failed)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_reproduce_fails_on_a_rig_tidier_than_the_papers_lab():
    """A mutation of the lab, not the drive: the simulator's tidy defaults (a steady
    rider, a 14-bit encoder) make data far cleaner than the paper's, and the checks of
    the paper's own statistics must say so."""
    from harness import reproduce

    out = reproduce.run(None, sweeps=False, profile=None, calibrate=False)
    assert out["lab_profile"] is None
    failed = {c["check"] for c in out["checks"] if not c["passed"]}
    assert any(name.startswith("4 harmonics keep 72–88 %") for name in failed), failed
    road = next(c for c in out["cases"] if c["name"] == "road-60")
    assert road["residual_power_4h_pct"] > 90
    # Without the pot calibration the brake is set to Table 1's value with nothing
    # allowed for the road stage's wind friction: T_Eff as set is 1.7–1.9 % high.
    assert any(name.startswith("T_Eff as set") for name in failed), failed
    assert road["T_Eff_measured_Nm"] / road["T_Eff"] - 1 > 0.012


@pytest.mark.slow
@pytest.mark.timeout(900)      # a hang guard: two reproductions, beside the tier's others
def test_reproduce_run_twice_with_the_same_seed_prints_the_same_science(tmp_path: Path,
                                                                        capsys):
    """Issue #42: two runs with the default seed gave a road-60 rigid error of 0.148°
    then 0.166°, and a stiffness told of 3258 then 3115, because the virtual lab's
    calibration decided on the wall clock.  Everything but where the run wrote its
    files is now the same.  Without the sweeps (the calibrations and the four cases,
    where the wall clock decided): the sweeps are the same simulator and analysis on
    a longer plan, and the off-nominal test above runs them."""
    outs = []
    for _ in range(2):
        assert main(["reproduce", "--no-sweeps", "--json"]) == 0
        outs.append(json.loads(capsys.readouterr().out))

    def science(o):
        if isinstance(o, dict):
            return {k: science(v) for k, v in o.items()
                    if k not in ("calibration_file", "recordings", "report", "elapsed_s")}
        if isinstance(o, list):
            return [science(v) for v in o]
        return o

    a, b = science(outs[0]), science(outs[1])
    assert a == b
    assert a["cases"][0]["rigid_rms_deg"] > 0.1 and a["passed"] is True
    # A run without the sweeps says what its "passed" leaves out.
    assert a["bode"] == {} and "no sweeps were run" in a["not_checked"][0]
    assert not any("Bode" in c["check"] for c in a["checks"])
    from ergorig.commands.reproduce import show

    show(outs[0])
    shown = capsys.readouterr().out
    assert "NOT CHECKED" in shown and "Frequency response (Bode) fits" not in shown


def test_reproduce_names_a_bad_lab_profile(tmp_path: Path, capsys):
    bad = tmp_path / "lab.yaml"
    bad.write_text("rider:\n  peak_jitter_deg: 99\n")
    assert main(["reproduce", "--sim-config", str(bad), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert "lab.yaml" in err and "peak_jitter_deg" in err


def test_sweep_points_corrected_by_the_model_match_the_true_transfer_function():
    """On the virtual rig's own truth (true angle, true torque: no sensor at all) the
    harmonic ratio is not the transfer function, because a rider's torque is not
    periodic: it changes each revolution and steps at each half-revolution decision.
    Corrected by the true model, the points are the transfer function; raw, they are
    percent off.  (The sweep's bias, benchmarks/bode_bias.py, came from this.)"""
    from contract.drive import NominalDrive
    from harness import reproduce
    from pipeline.transfer import RAD2DEG
    from rig.virtual import PAPER_LAB, load_sim_config
    from sim_hw.rig import VirtualRig

    plan = [{"rpm": r, "duration_s": 16.0} for r in (20, 30, 45)]
    sim = load_sim_config(None, deep_merge(
        reproduce.rig_dict("monark", 5, None, None, reproduce.lab_profile(PAPER_LAB)),
        {"rider": {"plan": plan}, "brake": {"T_Eff": 20.7}}))
    rig = VirtualRig(sim, keep_truth=True)
    rig.step_block(48_000)
    tr = rig.truth.arrays()
    d = sim.drive
    truth = DriveParams.from_total(d.I_Eff, d.I_Crk, K_Eff=d.K, C_Eff=d.C_Eff)
    rec = Recording(t=tr["t"], angle=tr["theta1"] - tr["theta1"][0] + 1e-6,
                    torque=tr["torque"], sample_rate_hz=1000.0,
                    nominal=NominalDrive(I_Eff=d.I_Eff, T_Eff=20.7, I_Crk=d.I_Crk),
                    source="virtual rig truth")
    err = {}
    for name, model in (("raw", None), ("corrected", truth)):
        pts = an.sweep_points(rec, 3, model=model)
        assert len(pts.H) >= 2
        err[name] = np.abs(pts.H / (np.asarray(g2(1j * pts.omega, truth)) * RAD2DEG) - 1)
    assert err["corrected"].max() < 0.003
    assert err["raw"].max() > 0.01
    # A gap in the angle where a group's model simulation would start: it starts at the
    # group instead, and the simulated angle is still a number.
    grp = an.sweep_groups(rec, 3)[-1]
    angle = rec.angle.copy()
    angle[grp[0].i0 - 2003:grp[0].i0 - 1997] = np.nan
    holed = Recording(t=rec.t, angle=angle, torque=rec.torque, sample_rate_hz=1000.0,
                      nominal=rec.nominal, source="virtual rig truth, with a gap")
    _a0, th = an._model_angle(holed, grp[0].i0, grp[-1].i1, truth)
    assert np.isfinite(th).all()


def test_held_out_k_predicts_another_cadence_and_a_wrong_one_does_not():
    """reproduce's held-out check: K/C from one cadence on the other cadence's cycle."""
    from dataclasses import replace

    from harness.reproduce import COMPLIANT_MAX_DEG, held_out
    from pipeline.analyze import analyze

    truth = DriveParams.from_total(101.6, 0.06, K_Eff=3000.0, C_Eff=2.0)
    a60, a75 = (analyze(_steady_recording(truth, rpm=r)) for r in (60.0, 75.0))
    ok = held_out(a60, a75)
    assert ok["K_Eff"] == pytest.approx(3000, rel=0.01)
    assert ok["rms_deg"] < 0.01
    wrong = replace(a60, response_fit=replace(a60.response_fit,
                                              params=replace(truth, K_Eff=1500.0)))
    assert held_out(wrong, a75)["rms_deg"] > COMPLIANT_MAX_DEG


@pytest.mark.parametrize("factor,unit", [(1e-3, "kN·m"), (0.1, "daN·m"), (1 / 0.17, "pedal force")])
def test_a_torque_in_the_wrong_unit_is_refused_naming_the_likely_one(tmp_path: Path, capsys,
                                                                     factor: float, unit: str):
    """Issue #42: torque in kN·m analysed to K_Eff 13 N·m/rad and ω_z 1.7 rpm, exit 0,
    beside a sidecar saying T_Eff 20.7 N·m."""
    from tests.independent_sim import record

    csv = record(tmp_path / "rec.csv", I_Eff=90.0, K=2500.0, C=3.0, seconds=20.0)
    rows = np.loadtxt(csv, delimiter=",", skiprows=1)
    rows[:, 2] *= factor
    np.savetxt(csv, rows, delimiter=",", header="t_s,crank_angle_deg,crank_torque_Nm",
               comments="", fmt="%.9g")
    for cmd in ("analyze", "discover"):
        assert main([cmd, str(csv), "--json"]) == 2
        err = json.loads(capsys.readouterr().out)["error"]
        assert "nominal T_Eff" in err and unit in err, err


def test_the_figures_show_what_they_say():
    """Issue #42: the Bode plot of one recording drew one point (its 4th and 6th
    harmonics were dropped), and the spectrum's title promised red lines it did not
    draw."""
    from reports.analysis import second_harmonic_cadence
    from reports.discovery import spectrum_found

    w60 = 2 * math.pi * 60 / 60                    # the crank at 60 rpm, rad/s
    assert second_harmonic_cadence([2 * w60, 4 * w60, 6 * w60]) == pytest.approx([60, 120, 180])
    assert spectrum_found([]) == "no line away from the crank's orders found"
    assert spectrum_found([{"order": 2.7}]).startswith("red: 1 line not")
