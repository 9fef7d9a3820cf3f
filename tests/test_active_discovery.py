"""Active discovery on the virtual rig: the experiment that separates two
confusable explanations is designed from the baseline, run on the hidden rig
with only the operator's change, and decides between them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from contract.config import deep_merge, read_yaml
from discovery_service.parallel import fit_in_processes
from ergorig.main import main
from pipeline.discovery import active, discover
from pipeline.recording import read_mcap
from rig.virtual import load_sim_config, record_simulation

pytestmark = [pytest.mark.timeout(400)]

ROOT = Path(__file__).resolve().parents[1]
HIDDEN = ROOT / "deploy" / "discover"
MONARK = str(HIDDEN / "rig-monark.yaml")


def _cli(capsys, *args: str, seconds: float = 45.0) -> dict:
    assert main(["discover", "--active", "--rig", "virtual", "--json", "--seconds",
                 str(seconds), *args]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
@pytest.mark.parametrize("hidden,name,param,truth", [
    ("hidden-gain-8pct.yaml", "torque_sensor_gain", "gain", 1.08),
    ("hidden-inertia-7pct.yaml", "inertia_error", "I_Eff", 5.564),
])
def test_a_torque_gain_is_told_from_an_inertia_error(capsys, tmp_path: Path, hidden, name,
                                                    param, truth):
    """The baseline alone cannot tell an 8 % gain from a 7 % inertia error (it says
    so); the experiment it designs, run on the hidden rig, names the right one."""
    report = ["--report", str(tmp_path / "report")] if name == "inertia_error" else []
    o = _cli(capsys, "--sim-config", str(HIDDEN / hidden), "--config", MONARK, *report)
    base = o["baseline"]
    assert base["alternatives"], base["summary"]           # confusable on the baseline
    assert not any(e["identified"] for e in base["effects"])
    (x,) = o["experiments"]
    assert set(x["pair"]) == {"inertia_error", "torque_sensor_gain"}
    assert x["decided"] == name, o["summary"]
    want = truth if name == "torque_sensor_gain" else 1.0
    assert x["observed_gain"] == pytest.approx(want, abs=0.005)
    (e,) = o["effects"]
    assert e["name"] == name and e["identified"] and e["decided_by"] == x["experiment"]
    assert e["params"][param] == pytest.approx(truth, rel=0.01)
    assert o["identified"] and Path(x["recording"]).is_file()
    if report:
        assert all(Path(f).is_file() for f in o["report"].values())


@pytest.mark.slow
@pytest.mark.parametrize("hidden,variant,param,truth", [
    ("hidden-aero-c2.yaml", "aerodynamic", "c2", 0.04),
    ("hidden-viscous-c1.yaml", "viscous", "c1", 0.6),
])
def test_c1_is_told_from_c2_by_a_wider_cadence_range(capsys, hidden, variant, param, truth):
    """At 65 and 75 rpm a viscous and an aerodynamic resistance fit alike, and the
    baseline says so; riding at the cadences it proposes decides, with the
    difference it predicted."""
    o = _cli(capsys, "--sim-config", str(HIDDEN / hidden), "--config", MONARK, seconds=75.0)
    (alt,) = o["baseline"]["alternatives"]
    assert alt["instead_of"] == "speed_dependent_resistance" and "variant" in alt
    (x,) = o["experiments"]
    assert x["experiment"] == "wider_cadence"
    lo, hi = x["cadences_rpm"]
    # Beyond the baseline's cadences, and not symmetric about them: the brake's level,
    # refitted, would take out the difference at two cadences that were.
    assert lo < 65 or hi > 75
    assert abs((lo + hi) / 2 - 70) > 5
    assert x["decided"] is not None and variant in x["decided"], o["summary"]
    assert x["observed_difference_deg"] == pytest.approx(x["predicted_difference_deg"], rel=0.3)
    (e,) = o["effects"]
    assert e["identified"] and variant in e["variant"]
    assert e["params"][param] == pytest.approx(truth, rel=0.05)
    other = "c1" if param == "c2" else "c2"
    assert e["params"][other] == 0.0


@pytest.mark.slow
def test_a_known_added_inertia_decides_on_its_riding_recording(tmp_path: Path):
    """The riding experiment's own decision: with a known flywheel stage added, an
    inertia error keeps its kg·m² and a gain its share; the two predictions are
    compared with the new recording (the hidden rig given only the added
    inertia), and the gain wins."""
    hidden = read_yaml(HIDDEN / "hidden-gain-8pct.yaml")
    nominal = {"kind": "rigid", "I_Eff": 5.2, "T_Eff": 20.7, "I_Crk": 0.06}
    sim = load_sim_config(None, hidden)
    base = discover(read_mcap(record_simulation(sim, tmp_path / "b", 40.0,
                                                       nominal=nominal)))
    (p,) = active.plan(base)
    inertia = next(x for x in p["alternative"]["separating_experiments"]
                   if x["experiment"] == "known_added_inertia")
    dI = 2.0 * nominal["I_Eff"]
    p = {**p, "experiment": {**inertia, "added_kgm2": dI}}
    heavier = deep_merge(hidden, {"drive": {"I_Eff": sim.drive.I_Eff + dI}})
    rec = read_mcap(record_simulation(load_sim_config(None, heavier), tmp_path / "x", 40.0,
                                      nominal={**nominal, "I_Eff": nominal["I_Eff"] + dI}))
    x = active.decide(base, p, rec)
    assert x["decided"] == "torque_sensor_gain", x
    assert x["rms_deg"]["torque_sensor_gain"] < x["rms_deg"]["inertia_error"]
    assert x["observed_difference_deg"] > 0
    # Something else changed as well (a 10 ms lag on the torque channel): the gain
    # still fits better than the inertia error, but neither predicts the recording,
    # and the pair is left undecided, with the reason.
    lagged = deep_merge(heavier, {"sensors": {"torque_delay_s": 0.010}})
    rec2 = read_mcap(record_simulation(load_sim_config(None, lagged), tmp_path / "y", 40.0,
                                       nominal={**nominal, "I_Eff": nominal["I_Eff"] + dI}))
    y = active.decide(base, p, rec2)
    assert y["decided"] is None and "neither model predicts" in y["note"], y


@pytest.mark.slow
def test_a_low_pass_is_named_not_a_delay(capsys):
    """A 40 Hz low-pass on the torque channel lags like a 3.5 ms delay at 50–60 rpm:
    the filter is named, at its cut-off, and never the delay in its place."""
    o = _cli(capsys, "--sim-config", str(HIDDEN / "hidden-lowpass-40hz.yaml"), "--config",
             MONARK)
    names = [e["name"] for e in o["effects"]]
    assert "sensor_lowpass" in names and "sensor_delay" not in names, o["summary"]
    lp = next(e for e in o["effects"] if e["name"] == "sensor_lowpass")
    assert lp["params"]["cutoff_hz"] == pytest.approx(40.0, rel=0.05)


@pytest.mark.slow
def test_compliance_and_delay_are_fitted_together(tmp_path: Path):
    """Alone, the compliance's damping absorbs the delay and pins at its bound (it
    was rejected, and nothing was named); refitted with the delay that relieves
    it, both come out at their true values."""
    sim = load_sim_config(None, read_yaml(HIDDEN / "hidden-compliance-delay.yaml"))
    nominal = {"kind": "rigid", "I_Eff": 5.2, "T_Eff": 20.7, "I_Crk": 0.06}
    r = discover(read_mcap(record_simulation(sim, tmp_path, 45.0, nominal=nominal)),
                 fit_all=fit_in_processes()).to_dict()
    got = {e["name"]: e["params"] for e in r["effects"]}
    assert set(got) == {"drivetrain_compliance", "sensor_delay"}, r["summary"]
    assert got["drivetrain_compliance"]["K_Eff"] == pytest.approx(3000, rel=0.02)
    assert got["drivetrain_compliance"]["C_Eff"] == pytest.approx(0.5, abs=0.2)
    assert got["sensor_delay"]["delay_s"] == pytest.approx(0.008, abs=0.0005)
    assert r["steps"][0]["accepted"] == "drivetrain_compliance+sensor_delay"
    assert r["residual_explained"]


@pytest.mark.slow
@pytest.mark.parametrize("hidden,name,param,truth", [
    ("hidden-delay-road.yaml", "sensor_delay", "delay_s", 0.008),
    ("hidden-damping-road.yaml", "drivetrain_compliance", "C_Eff", 8.0),
])
def test_a_delay_is_told_from_a_damping_below_the_transition(capsys, hidden, name, param,
                                                             truth):
    """Below ω_z a torque lag and a chain's damping both move the residual's phase.  On
    the road emulator at 35–45 rpm the baseline already tells them apart, and says so:
    the right one named, the other not, no alternative, no experiment needed."""
    o = _cli(capsys, "--sim-config", str(HIDDEN / hidden), "--config",
             str(HIDDEN / "rig-road-compliant.yaml"), seconds=75.0)
    (e,) = o["effects"]
    assert e["name"] == name and e["identified"], o["summary"]
    assert e["params"][param] == pytest.approx(truth, rel=0.05)
    assert o["baseline"]["alternatives"] == [] and o["experiments"] == []
    assert o["residual_explained"]


def test_active_refuses_what_it_cannot_run(capsys, tmp_path: Path):
    bad = tmp_path / "hidden.yaml"
    bad.write_text("sensors: {torque_gain: 9}\n", encoding="utf-8")
    assert main(["discover", "--active", "--rig", "virtual", "--sim-config", str(bad),
                 "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert str(bad) in err and "sensors.torque_gain" in err
    assert main(["discover", "--sim-config", "x.yaml", "--json"]) == 2
    assert "goes with --active" in json.loads(capsys.readouterr().out)["error"]
