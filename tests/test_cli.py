"""Every command has --help; bad starts are clear errors with exit code 2."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml

from ergorig.main import COMMANDS, main

SUB = {"virtual_rig": ["virtual-rig"], "daq": ["daq", "run"], "sim": ["sim", "run"],
       "bus_server": ["bus-server"], "export": ["export"], "analyze": ["analyze"],
       "reproduce": ["reproduce"], "discover": ["discover"], "plan": ["plan", "road"],
       "bench": ["bench"], "calibrate": ["calibrate"], "control": ["control"], "recover": ["recover"],
       "zenoh_router": ["zenoh-router"], "session": ["session", "run"],
       "study": ["study", "analyze"], "batch": ["batch", "discover"], "monitor": ["monitor"]}


@pytest.mark.parametrize("name", COMMANDS)
def test_help(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([*SUB[name], "--help"])
    assert e.value.code == 0
    assert "usage: ergorig" in capsys.readouterr().out


def _rig(tmp: Path, **over) -> Path:
    p = tmp / "rig.yaml"
    p.write_text(yaml.safe_dump({"rig_id": "lab1", "bus": {"interface": "virtual", "channel": "x"},
                                 "zenoh": {"enabled": False},
                                 "recording": {"directory": str(tmp / "rec")}, **over}))
    return p


def test_daq_refuses_to_start_without_a_calibration(tmp_path: Path, capsys):
    assert main(["daq", "run", "--config", str(_rig(tmp_path)), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert "calibration" in err and "--uncalibrated" in err
    assert not (tmp_path / "rec").exists()   # nothing started


def test_daq_refuses_an_expired_or_foreign_calibration(tmp_path: Path, capsys):
    cal = tmp_path / "cal.yaml"
    cal.write_text(Path("deploy/calibration/example-rig.yaml").read_text()
                   .replace("2026-12-01T09:30:00Z", "2020-01-01T00:00:00Z"))
    rig = _rig(tmp_path, calibration={"file": str(cal), "max_age_days": 30})
    assert main(["daq", "run", "--config", str(rig), "--json"]) == 2
    assert "days old" in json.loads(capsys.readouterr().out)["error"]
    cal.write_text(Path("deploy/calibration/example-rig.yaml").read_text()
                   .replace("rig_id: lab1", "rig_id: lab7"))
    rig = _rig(tmp_path, calibration={"file": str(cal), "max_age_days": 3650})
    assert main(["daq", "run", "--config", str(rig), "--json"]) == 2
    assert "lab7" in json.loads(capsys.readouterr().out)["error"]


def test_daq_runs_uncalibrated_and_marks_the_recording(tmp_path: Path, capsys):
    from mcap.reader import make_reader

    rig = _rig(tmp_path)
    assert main(["daq", "run", "--config", str(rig), "--uncalibrated", "--duration", "0.3",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    with open(out["mcap"], "rb") as fh:
        meta = next(make_reader(fh).iter_metadata()).metadata
    assert meta["uncalibrated"] == "true" and meta["calibration_hash"] == ""


def test_bad_config_is_exit_2_and_names_the_field(tmp_path: Path, capsys):
    rig = _rig(tmp_path, crank_lenght_m=0.17)
    assert main(["daq", "run", "--config", str(rig), "--json"]) == 2
    assert "crank_lenght_m" in json.loads(capsys.readouterr().out)["error"]


@pytest.mark.parametrize("argv", [
    ["plan", "road", "--gear", "52/17", "--cadence", "60", "--json"],
    ["plan", "road", "--gear", "52/17", "--cadence", "60"],      # a rich table (rich exits 1)
    ["plan", "table2"],
], ids=["json", "table", "wide-table"])
def test_a_reader_that_goes_away_is_not_a_traceback(argv):
    """`ergorig … | head`: the pipe closes before the output is written: 141."""
    import subprocess

    p = subprocess.Popen([sys.executable, "-m", "ergorig.main", *argv],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()
    err = p.stderr.read().decode()
    p.stderr.close()
    assert p.wait() == 141
    assert "Traceback" not in err, err


def test_tables_fit_an_80_column_terminal_with_their_units(monkeypatch, capsys):
    """Issue #42: tables dropped units ("I_Eff 101.6", "C_Eff 2.42") and cut headers at
    80 columns ("compli…").  Rendered at 80 columns, nothing is cut and each number
    has its unit."""
    from ergorig.commands.analyze import print_analysis
    from ergorig.commands.discover import show
    from pipeline.discovery.describe import PARAM_UNITS

    monkeypatch.setenv("COLUMNS", "80")
    print_analysis({
        "source": "r.mcap", "cadence_rpm": 60.0,
        "selected_cycles": {"first_k": 2, "last_k": 11, "available": 15, "t_start_s": 2.0,
                            "t_end_s": 12.0},
        "smoothing": {"torque_harmonics": 10, "torque_power": 0.999, "residual_harmonics": 4,
                      "residual_power": 0.99, "smoothing_rms_deg": 0.002,
                      "residual_power_cycles": 0.8},
        "models": {"rigid": {"rms_deg": 0.273, "phase_inverted": True,
                             "torque_change_rms_Nm": 1.0,
                             "params": {"I_Eff": 101.6, "T_Eff": 20.7}},
                   "compliant": {"rms_deg": 0.001, "torque_change_rms_Nm": 0.0,
                                 "params": {"I_Eff": 101.6, "K_Eff": 3003.0, "C_Eff": 1.64},
                                 "stderr": {"K_Eff": 1.1, "C_Eff": 0.10},
                                 "transition_rpm": 26.0}}})
    text = capsys.readouterr().out
    assert "…" not in text
    for said in ("101.6 kg·m²", "± 1 N·m/rad", "1.64 ± 0.10 N·m·s/rad", "0.273°"):
        assert said in " ".join(text.split()).replace("│ ", ""), (said, text)
    show({"summary": "…", "effects": [{"name": "drivetrain_compliance",
                                       "params": {k: 1.0 for k in PARAM_UNITS},
                                       "stderr": {"K_Eff": 1.1}, "rms_after_deg": 0.007,
                                       "z": 85.8}],
          "rms_before_deg": 0.2, "rms_after_deg": 0.007, "noise_floor_deg": 0.006,
          "residual_explained": True, "elapsed_s": 1.0})
    text = capsys.readouterr().out.split("\n", 1)[1]      # past the summary line
    assert "…" not in text
    assert max(len(line) for line in text.splitlines()) <= 80
    for u in ("N·m/rad", "N·m·s/rad", "kg·m²", "Hz"):
        assert u in text


@pytest.mark.parametrize("argv, new", [
    (["calibrate", "pot", "--rig", "virtual", "--out", "c.yaml"], "--calibration"),
    (["calibrate", "pot", "--rig", "virtual", "--scripted", "plan.yaml"], "--plan plan.yaml"),
    (["plan", "ergometer", "--rig", "rig.yaml", "--gear", "52/17", "--cadence", "60"],
     "--config"),
    (["control", "mark", "x", "--rig", "lab1", "--connect", "tcp/127.0.0.1:7448"], "--control"),
    (["sim", "run", "--config", "sim.yaml"], "--sim-config"),
    (["zenoh-router", "--config", "r.json5"], "--zenoh-config"),
    (["recover", "a.mcap", "--out", "b.mcap"], "-o/--mcap"),
])
def test_one_vocabulary_and_old_spellings_name_the_new(argv, new, capsys):
    """Issue #42: --rig was a file in `plan ergometer`, --config meant three kinds of
    file, --out a folder or a file, --connect the data or the control endpoint.  Each
    option now means one thing; its old spelling is refused, naming the new one."""
    with pytest.raises(SystemExit) as e:
        main([*argv, "--json"])
    assert e.value.code == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert f"is now {new}" in err or f"give the plan as {new}" in err, err


@pytest.mark.parametrize("argv", [
    ["plan", "road", "--gear", "52/17", "--cadence", "15"],
    ["analyze", "x.mcap", "--target-cadence", "201"],
    ["plan", "equivalent", "--inertia", "5", "--cadence", "250", "--power", "100"],
])
def test_a_cadence_is_the_same_range_to_every_command(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--json"])
    assert e.value.code == 2
    assert "from 20 to 200 rpm" in json.loads(capsys.readouterr().out)["error"]


def test_a_port_already_taken_is_exit_3_naming_the_endpoint(tmp_path: Path, capsys):
    """The machine refusing an address is a link failure (3), not a bad config (2)."""
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        conf = tmp_path / "r.json5"
        conf.write_text(json.dumps({"mode": "router",
                                    "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                    "scouting": {"multicast": {"enabled": False},
                                                 "gossip": {"enabled": False}}}))
        assert main(["zenoh-router", "--zenoh-config", str(conf)]) == 3
        err = capsys.readouterr().err
        assert f"127.0.0.1:{port}" in err and "in use" in err and ".rs:" not in err
        assert main(["bus-server", "--port", str(port)]) == 3
        err = capsys.readouterr().err
        assert f"--port {port}" in err and "in use" in err
