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
       "study": ["study", "analyze"]}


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
