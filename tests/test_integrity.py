"""Integrity, round two (issue #40): every number a calibration holds is finite and in
range, configurations nested absurdly deep are named, a killed calibration write
leaves nothing behind the next run, a file is not a recordings directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from calibration.files import load_calibration
from calibration.wizard import clean_stale_writes
from contract.config import read_yaml
from contract.errors import CalibrationError, ConfigError, RecordingError
from ergorig.main import main

GOOD = {"schema_version": 1, "rig_id": "virtual", "date": "2026-12-24T00:00:00+00:00",
        "operator": "test",
        "pot": {"form": "quadratic", "coefficients": [1.5, 8.0, 0.4], "valid_range_V": [0, 6]},
        "tare": {"offsets_N": [0.0, 0.0, 0.0, 0.0]}}


def _with(path: Path, section: str, key: str, value) -> Path:
    doc = yaml.safe_load(yaml.safe_dump(GOOD))
    doc[section][key] = value
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


@pytest.mark.parametrize("section,key,value,field", [
    ("tare", "offsets_N", [float("nan"), 0.0, 0.0, 0.0], "tare.offsets_N.0"),
    ("tare", "offsets_N", [0.0, 1e6, 0.0, 0.0], "tare.offsets_N.1"),
    ("pot", "coefficients", [1.5, float("nan"), 0.4], "pot.coefficients.1"),
    ("pot", "coefficients", [1.5, 8.0, 1e308], "pot.coefficients.2"),
    ("pot", "coefficients", [float("inf"), 8.0, 0.4], "pot.coefficients.0"),
])
def test_a_calibration_number_that_is_not_finite_or_in_range_is_refused_at_load(
        tmp_path: Path, section, key, value, field):
    p = _with(tmp_path / "cal.yaml", section, key, value)
    with pytest.raises(CalibrationError) as e:
        load_calibration(p, require_pot=False)
    assert str(p) in str(e.value) and field in str(e.value)


def test_plan_ergometer_refuses_a_nan_calibration(tmp_path: Path, capsys):
    cal = _with(tmp_path / "cal.yaml", "pot", "coefficients", [1.5, float("nan"), 0.4])
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"calibration": {"file": str(cal)}}), encoding="utf-8")
    code = main(["plan", "ergometer", "--rig", str(rig), "--gear", "52/17", "--cadence", "60"])
    assert code == 2
    assert "pot.coefficients.1" in capsys.readouterr().err


def test_a_nan_in_any_typed_config_is_refused(tmp_path: Path):
    from contract.config import load_config
    from rig.config import RigConfig

    p = tmp_path / "rig.yaml"
    p.write_text("drive:\n  I_Eff: .nan\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"drive\.I_Eff"):
        load_config(RigConfig, str(p))


def test_yaml_nested_thousands_deep_is_named_not_a_traceback(tmp_path: Path):
    p = tmp_path / "deep.yaml"
    p.write_text("a: " + "[" * 5000 + "]" * 5000 + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="nested too deeply") as e:
        read_yaml(p)
    assert str(p) in str(e.value)
    with pytest.raises(CalibrationError, match="nested") as e2:
        load_calibration(p, require_pot=False)
    assert str(p) in str(e2.value)


def test_what_a_killed_calibration_write_left_is_removed_at_the_next_run(tmp_path: Path):
    target = tmp_path / "calibration-virtual.yaml"
    # A writer killed mid-write (its process is gone), and one still writing (this one).
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    left = tmp_path / f".{target.name}.{dead.stdout.strip()}.abc123.tmp"
    left.write_text("half a file")
    live = tmp_path / f".{target.name}.{os.getpid()}.def456.tmp"
    live.write_text("being written")
    other = tmp_path / ".another.yaml.1.x.tmp"
    other.write_text("not ours")
    assert clean_stale_writes(target) == [left]
    assert not left.exists() and live.exists() and other.exists()


def test_a_file_given_as_the_recordings_directory_is_named_as_such(tmp_path: Path):
    from daq.recorder import Recorder

    f = tmp_path / "hostname"
    f.write_text("not a directory")
    with pytest.raises(RecordingError, match="is not a directory"):
        Recorder(f / "rig_20261224.mcap", {}, {})
