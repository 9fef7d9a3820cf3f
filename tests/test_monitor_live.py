"""``ergorig monitor --rig ID`` beside a running virtual rig, each its own process,
over Zenoh on loopback: the dynamometers' gain moves 26 s into the ride, and the
monitor says so, once, from the daemon's signed streams."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml

from tests.helpers import Processes, client_when_listening

ERGORIG = [sys.executable, "-m", "ergorig.main"]


@pytest.mark.slow
@pytest.mark.crossprocess
@pytest.mark.timeout(300)
def test_the_live_monitor_tells_when_the_gain_moved(tmp_path: Path, free_port: int):
    sim = tmp_path / "sim.yaml"
    sim.write_text(yaml.safe_dump({"changes": [{"at_s": 26.0,
                                                "set": {"sensors.torque_gain": 1.06}}]}))
    ep = f"tcp/127.0.0.1:{free_port}"
    with Processes(tmp_path) as procs:
        rig = procs.start([*ERGORIG, "virtual-rig", "--sim-config", str(sim), "--duration",
                           "42", "--out", str(tmp_path / "rec"), "--zenoh-listen", ep],
                          log=tmp_path / "rig.log")
        client_when_listening(ep, alive=lambda: rig.poll() is None).close()   # readiness
        mon = procs.start([*ERGORIG, "monitor", "--rig", "virtual", "--connect", ep,
                           "--reference-cycles", "10", "--duration", "35", "--json"])
        out, err = mon.communicate()
        assert mon.returncode == 0, (out, err)
    lines = [json.loads(x) for x in out.splitlines() if x.strip()]
    *said, summary = lines
    events = [x for x in said if x["kind"] != "diagnosis"]
    (e,) = events
    assert e["kind"] == "mismatch" and 25.5 <= e["began_s"] <= 27.5, e
    assert e["balance_shift_Nm"] > 0.3, e          # the dynamometers, not the drive
    assert summary["events"] == 1 and summary["reference_cycles"] == 10, summary
    # Its diagnosis, from a worker process.  Against this rig's rigid nominal the gain's
    # scaling of the torque's ripple is under the floor, and a wrong nominal's own error
    # scales with the torque too, so a zero shift or a wind fits nearly as well, and
    # whether any fits within the tolerance depends on the reference.  What holds: the
    # gain fits best, at its value, and nothing else is claimed.
    (d,) = [x for x in said if x["kind"] == "diagnosis"]
    best = min(d["fits"], key=lambda f: f["rms_deg"])
    assert best["effect"] == "torque_sensor_gain", d["description"]
    assert best["value"] == pytest.approx(1.06, rel=0.10)
    assert d["effect"] in (None, "torque_sensor_gain"), d["description"]
