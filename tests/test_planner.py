"""The planner reproduces the paper's numbers and the Martin worked example."""

from __future__ import annotations

import json

import pytest

from emulator_control.planner import martin_example, plan_road, road_stiffness
from ergorig.main import main


@pytest.mark.parametrize("rpm,T,W,v", [(60, 20.7, 130, 6.6), (75, 28.7, 225, 8.2)])
def test_plan_road_52_17(rpm, T, W, v, capsys):
    assert main(["plan", "road", "--gear", "52/17", "--cadence", str(rpm), "--json"]) == 0
    o = json.loads(capsys.readouterr().out)
    assert o["I_Eff"] == pytest.approx(97.7, abs=0.05)
    assert o["T_Eff"] == pytest.approx(T, abs=0.05)
    assert o["work_rate_W"] == pytest.approx(W, abs=0.5)
    assert o["speed_mps"] == pytest.approx(v, abs=0.05)
    assert o["transition_rpm"] == pytest.approx(26.5, abs=0.5)
    assert o["rigid_model_adequate"] is False


def test_plan_equivalent_paper_example(capsys):
    assert main(["plan", "equivalent", "--inertia", "5.2", "--cadence", "90", "--power", "200",
                 "--json"]) == 0
    o = json.loads(capsys.readouterr().out)
    assert o["gear"] == "26/37" and o["gear_ratio"] == pytest.approx(26 / 37, abs=0.002)
    assert o["T_Eff_road"] == pytest.approx(1.9, abs=0.05)
    assert o["headwind_mps"] == pytest.approx(14.0, abs=0.15)


def test_martin_worked_example():
    t = martin_example()
    expect = {"air_speed": 10.906, "aero": 158.90, "rolling": 23.61, "bearings": 1.369,
              "potential": 22.14, "kinetic": 2.305, "total": 213.44}
    for k, v in expect.items():
        assert t[k] == pytest.approx(v, abs=0.006 if k != "total" else 0.01), k


def test_table2_command(capsys):
    assert main(["plan", "table2", "--json"]) == 0
    rows = {r["situation"]: r for r in json.loads(capsys.readouterr().out)["table2"]}
    assert rows["Road bicycle"]["I_Eff_max"] == pytest.approx(167.1, abs=0.1)


def test_road_stiffness_matches_the_measurement_at_52_18():
    assert road_stiffness(52) == pytest.approx(3000.0)
    assert road_stiffness(42) < 3000 < road_stiffness(53)


def test_martin_road_model_and_bad_input():
    p = plan_road("52/17", 60, model="martin", grade=0.02, wind_mps=3.0)
    assert p.terms_W is not None and p.terms_W["potential"] > 0
    assert p.T_Eff == pytest.approx(p.work_rate_W / (60 * 2 * 3.14159265 / 60), rel=1e-6)
    from contract.errors import ConfigError
    with pytest.raises(ConfigError, match="cadence"):
        plan_road("52/17", 500)
    with pytest.raises(ConfigError, match="gear"):
        plan_road("52:17", 60)
    with pytest.raises(ConfigError, match="eq4 or martin"):
        plan_road("52/17", 60, grade=0.05)


def test_plan_ergometer_chooses_the_papers_stage_chain_and_pot_setpoint(tmp_path, capsys):
    import json

    import yaml

    from ergorig.main import main
    from pipeline import potcurve

    cal = tmp_path / "cal.yaml"
    cal.write_text(yaml.safe_dump({
        "schema_version": 1, "rig_id": "virtual", "date": "2026-12-01T00:00:00+00:00",
        "operator": "t", "pot": {"form": "quadratic", "coefficients": [1.5, 8.0, 0.4],
                                 "valid_range_V": [0.0, 5.0]}}))
    assert main(["plan", "ergometer", "--gear", "52/17", "--cadence", "60", "--calibration",
                 str(cal), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # Table 1: the 16.4:1 three-stage gearing gives 101.6 kg·m² for the 97.7 target.
    assert out["stage_ratio"] == 16.4
    assert round(out["I_Eff_achieved"], 1) == 101.6 and round(out["I_Eff_desired"], 1) == 97.7
    assert out["K_Eff_achieved"] == 3000.0
    T = float(potcurve.evaluate("quadratic", [1.5, 8.0, 0.4], out["pot_setpoint_V"])[0])
    assert T == pytest.approx(out["T_Eff"], abs=1e-6)
    # A target the calibration cannot reach says so instead of inventing a setpoint.
    assert main(["plan", "ergometer", "--gear", "53/11", "--cadence", "120", "--calibration",
                 str(cal), "--json"]) == 0
    far = json.loads(capsys.readouterr().out)
    assert far["pot_setpoint_V"] is None and "outside the calibrated range" in far["pot_note"]
