"""``ergorig monitor REC`` on a virtual-rig recording whose dynamometers' gain moves
16 s in: the daemon's own recording (its nominal drive, its recorded T_Eff) gives one
event there and none before, and a recording without the change gives none."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ergorig.main import main


def _record(tmp_path: Path, changes: list[dict]) -> str:
    from rig.virtual import run_virtual_rig

    s = run_virtual_rig(22.0, tmp_path, realtime=False, overrides={"zenoh": {"enabled": False}},
                        sim_overrides={"changes": changes})
    return str(s["mcap"])


@pytest.mark.slow      # the fast tier replays a change in test_monitor_diagnosis
def test_a_gain_that_moves_is_one_event_where_it_moved(tmp_path: Path, capsys):
    rec = _record(tmp_path, [{"at_s": 16.0, "set": {"sensors.torque_gain": 1.06}}])
    assert main(["monitor", rec, "--reference-cycles", "10", "--json", "--cycles"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["resistance"] == "recorded T_Eff" and out["nominal"]["kind"] == "rigid"
    (e,) = out["events"]
    assert e["kind"] == "mismatch" and 15.5 <= e["began_s"] <= 17.0, e
    assert e["balance_shift_Nm"] > 0.3               # the dynamometers read high
    assert not any(c["above"] for c in out["cycles"] if c["t_end"] < 15.5)
    assert "left its model 1 time(s), first at t = 1" in out["summary"]


@pytest.mark.slow
def test_an_unchanged_recording_raises_nothing(tmp_path: Path, capsys):
    rec = _record(tmp_path, [])
    assert main(["monitor", rec, "--reference-cycles", "10"]) == 0
    said = capsys.readouterr().out
    assert "none changed from it beyond the threshold" in said, said


def test_a_recording_that_is_not_one_is_refused_by_name(tmp_path: Path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap")
    assert main(["monitor", str(bad), "--json"]) == 2
    assert str(bad) in json.loads(capsys.readouterr().out)["error"]


def test_a_recording_or_a_rig_one_of_the_two(tmp_path: Path, capsys):
    assert main(["monitor", "--json"]) == 2
    assert "one of the two" in json.loads(capsys.readouterr().out)["error"]
    assert main(["monitor", str(tmp_path / "x.mcap"), "--rig", "lab1", "--json"]) == 2
    capsys.readouterr()
    # No daemon there: its data cannot be checked, so nothing is judged (exit 3).
    assert main(["monitor", "--rig", "nobody", "--connect", "tcp/127.0.0.1:9", "--json"]) == 3
    assert "nobody" in json.loads(capsys.readouterr().out)["error"]
