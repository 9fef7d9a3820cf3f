"""Active discovery on a lab rig: the loop reads a running daemon's live stream over
Zenoh and asks the operator for each change.

The "lab rig" here is the calibration wizard's: the simulator and the real daemon
publishing on a loopback port, nothing shared with the loop but that endpoint.
The operator is the only stand-in: a person would turn the brake or ask the rider
for a cadence; the virtual operator does the same to the simulated rig."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from contract import paper
from discovery_service.active import active_loop
from discovery_service.lab import LabActiveRig, VirtualOperator
from ergorig.main import main
from pipeline.recording import read
from rig.virtual import calibration_rig

pytestmark = [pytest.mark.timeout(400)]

HIDDEN = Path(__file__).resolve().parents[1] / "deploy" / "discover"
MONARK = {"kind": "rigid", "I_Eff": 5.2, "T_Eff": 20.7, "I_Crk": 0.06}


@pytest.mark.slow
def test_c1_is_told_from_c2_on_a_lab_rig_through_its_live_stream(tmp_path: Path):
    """The baseline at 65 and 75 rpm cannot tell a viscous from an aerodynamic
    resistance; the loop asks the operator for the wider cadences it designed, records
    them from the daemon's stream, and decides; each recording reads again from its
    CSV and sidecar."""
    with calibration_rig(str(HIDDEN / "hidden-viscous-c1.yaml"), "lab1", tmp_path / "rig", "pot"
                     ) as (ep, act, rig, gate):
        op = VirtualOperator(act, rig)
        with LabActiveRig("lab1", ep, 1000.0, paper.CRANK_LENGTH_M, MONARK, op,
                          baseline_cadences=(65.0, 75.0), max_seconds=75.0) as lab:
            gate[0] = lambda: lab.watermark
            out = active_loop(lab, MONARK, 75.0, tmp_path / "out")
    assert out["rig"] == "lab1"
    (x,) = out["experiments"]
    assert x["experiment"] == "wider_cadence"
    lo, hi = x["cadences_rpm"]
    assert [s for s in op.said if "rpm" in s] == [
        "the rider pedals steadily at 65 rpm", "the rider pedals steadily at 75 rpm",
        f"the rider pedals steadily at {lo:g} rpm", f"the rider pedals steadily at {hi:g} rpm"]
    assert x["decided"] is not None and "viscous" in x["decided"], out["summary"]
    assert x["observed_difference_deg"] == pytest.approx(x["predicted_difference_deg"], rel=0.3)
    (e,) = out["effects"]
    assert e["identified"] and "viscous" in e["variant"]
    assert e["params"]["c1"] == pytest.approx(0.6, rel=0.05)
    # The experiment's recording: the cadences asked for, read back from its files.
    rec = read(x["recording"])
    assert rec.duration_s == pytest.approx(75.0, abs=0.01)
    rpm = 60.0 * (rec.angle[-1] - rec.angle[0]) / (2 * math.pi) / rec.duration_s
    assert lo < rpm < hi
    assert rec.nominal.I_Eff == 5.2


@pytest.mark.slow
def test_a_two_cadence_recording_the_stream_broke_is_ridden_again(tmp_path: Path):
    """The stream loses 20 samples after the rider was asked for the second cadence:
    the first half is gone, so the operator is asked for the first cadence again and
    the recording starts over.  It holds both cadences, never the second alone."""
    sim = tmp_path / "sim.yaml"
    sim.write_text("preset: monark\nfaults:\n  inject:\n"
                   "    - {kind: burst, at_s: 13.5, samples: 20}\n", encoding="utf-8")
    progress: list[str] = []
    with calibration_rig(str(sim), "lab1", tmp_path / "rig", "pot") as (ep, act, rig, gate):
        op = VirtualOperator(act, rig)
        with LabActiveRig("lab1", ep, 1000.0, paper.CRANK_LENGTH_M, MONARK, op,
                          progress=progress.append, max_seconds=10.0) as lab:
            # The first cadence takes effect at sample 2000 (the gate's lead), the
            # recording keeps 7000–17000 after 5 s of settling, and its second half,
            # from 12000 (the second cadence at 14000), holds the burst at 13500.
            gate[0] = lambda: lab.watermark
            path = lab.record(tmp_path / "out", "wider", 10.0,
                              {"experiment": "wider_cadence", "cadences_rpm": [60.0, 80.0]})
    assert op.said == ["the rider pedals steadily at 60 rpm",
                       "the rider pedals steadily at 80 rpm",
                       "the rider pedals steadily at 60 rpm again",
                       "the rider pedals steadily at 80 rpm"]
    assert any("the stream broke after the change to 80 rpm" in s for s in progress)
    rec = read(path)
    assert rec.duration_s == pytest.approx(10.0, abs=0.01)

    def rpm(a: float, b: float) -> float:
        k = (rec.t >= a) & (rec.t < b)
        return 60.0 * (rec.angle[k][-1] - rec.angle[k][0]) / (2 * math.pi) / (b - a)

    # The first half at the first cadence; by the end, the rider is on the way to the
    # second (the switch lands 2 s of samples after half way, and the rider overshoots
    # on the way).
    assert rpm(1.0, 5.0) == pytest.approx(60.0, abs=2.0)
    assert rpm(8.5, 10.0) > 70.0


def test_a_lab_rig_needs_its_config_and_a_daemon(tmp_path: Path, capsys, free_port: int):
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"rig_id: lab2\nzenoh: {{listen: ['tcp/127.0.0.1:{free_port}']}}\n",
                   encoding="utf-8")
    assert main(["discover", "--active", "--rig", "lab3", "--json"]) == 2
    assert "give --config" in json.loads(capsys.readouterr().out)["error"]
    assert main(["discover", "--active", "--rig", "lab3", "--config", str(cfg), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert str(cfg) in err and "rig_id" in err and "'lab2'" in err
    assert main(["discover", "--active", "--rig", "virtual", "--cadence", "60",
                 "--json"]) == 2
    assert "for a lab rig" in json.loads(capsys.readouterr().out)["error"]
    assert main(["discover", "--active", "--rig", "lab2", "--config", str(cfg), "--cadence",
                 "60,999", "--json"]) == 2
    assert "20 to 200 rpm" in json.loads(capsys.readouterr().out)["error"]
    # Nothing listens there: the loop says so before asking the operator anything.
    assert main(["discover", "--active", "--rig", "lab2", "--config", str(cfg), "--json"]) == 3
    assert "cannot reach Zenoh endpoint" in json.loads(capsys.readouterr().out)["error"]


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_a_known_inertia_is_added_through_the_servo_and_taken_off_again(
        tmp_path: Path, free_port: int):
    """On a rig whose servo emulates its inertia, the loop adds the experiment's known
    inertia over the authenticated control session, records, and sets it back; the
    recording's nominal model carries the added inertia."""
    from daq.control_api import request
    from tests.helpers import mcap_channel, servo_rig

    op = VirtualOperator(None, None)
    with servo_rig(tmp_path, 20.0, free_port, 5.2) as (ctl_ep, result):
        def control(command: str, body: dict) -> dict:
            return request(ctl_ep, "virtual", command, body, "operator", "op-secret")

        with LabActiveRig("virtual", f"tcp/127.0.0.1:{free_port}", 1000.0,
                          paper.CRANK_LENGTH_M, MONARK, op, control=control) as lab:
            path = lab.record(tmp_path / "exp", "known_added_inertia", 3.0,
                              {"experiment": "known_added_inertia", "added_kgm2": 0.4})
    assert any("servo now emulates 5.6 kg·m²" in s for s in op.said), op.said
    rec = read(path)
    assert rec.nominal.I_Eff == pytest.approx(5.6)
    assert rec.duration_s == pytest.approx(3.0, abs=0.01)
    ev = mcap_channel(Path(result["mcap"]), "/events")
    assert [e["I_Eff_target"] for e in ev if e.get("event") == "emulated_inertia"] == [
        pytest.approx(5.6), 5.2]
