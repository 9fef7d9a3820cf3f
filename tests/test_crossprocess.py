"""Across processes: bus server, simulator, daemon and an independent Zenoh
subscriber, each its own process, all on loopback."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline import cycles as cy
from rig.virtual import load_sim_config, write_virtual_calibration
from tests.helpers import Processes, mcap_channel, until_samples, wait_port

pytestmark = [pytest.mark.crossprocess, pytest.mark.timeout(300)]
ERGORIG = [sys.executable, "-m", "ergorig.main"]

# Written against zenoh's own API only, as another lab tool would be.
SUBSCRIBER = textwrap.dedent("""
    import json, sys, time, zenoh
    ep = sys.argv[1]
    conf = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": [ep]},
        "scouting": {"multicast": {"enabled": False}}}))
    counts = {"torque": 0, "residual": 0, "status": 0}
    last = {}
    def cb(s):
        topic = str(s.key_expr).split("/", 2)[2]
        d = json.loads(s.payload.to_bytes())
        if topic == "crank/torque":
            counts["torque"] += len(d["seq"]); last["torque"] = d["value"][-1]
        elif topic == "crank/residual":
            counts["residual"] += len(d["seq"])
        elif topic == "status" and "event" not in d:
            counts["status"] += 1
            # The daemon's status reaches us: our subscription is in place (readiness),
            # and says how many samples it has.
            print("samples", d["samples"], flush=True)
    with zenoh.open(conf) as s:
        sub = s.declare_subscriber("ergorig/**", cb)
        sys.stdin.read()   # until the test closes our stdin
        sub.undeclare()
    print(json.dumps({"counts": counts, "last": last}), flush=True)
""")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_sim_daemon_and_subscriber_in_separate_processes(tmp_path: Path):
    bus_port, z_port = _port(), _port()
    ep = f"tcp/127.0.0.1:{z_port}"
    ws = f"ws://127.0.0.1:{bus_port}/"
    cal = write_virtual_calibration(load_sim_config(None), "xproc", tmp_path)
    rig_yaml = tmp_path / "rig.yaml"
    rig_yaml.write_text(yaml.safe_dump({
        "rig_id": "xproc",
        "bus": {"interface": "remote", "channel": ws},
        "zenoh": {"listen": [ep]},
        "recording": {"directory": str(tmp_path / "rec")},
        "calibration": {"file": str(cal)},
    }))
    sim_yaml = tmp_path / "sim.yaml"
    sim_yaml.write_text(yaml.safe_dump({"rig_id": "xproc",
                                        "sensors": {"force_noise_N": 0.0},
                                        "bus": {"interface": "remote", "channel": ws}}))
    truth_path = tmp_path / "truth.npz"
    with Processes(tmp_path) as procs:
        start = procs.start
        start([*ERGORIG, "bus-server", "--port", str(bus_port)])
        wait_port(bus_port)
        daemon = start([*ERGORIG, "daq", "run", "--config", str(rig_yaml), "--json"])
        wait_port(z_port, lambda: daemon.poll() is None)
        sub = start([sys.executable, "-c", SUBSCRIBER, ep], stdin=subprocess.PIPE)
        assert sub.stdout is not None and sub.stdout.readline().startswith("samples")
        sim = start([*ERGORIG, "sim", "run", "--sim-config", str(sim_yaml), "--duration", "6",
                     "--truth-out", str(truth_path), "--json"])
        sim_out, sim_err = sim.communicate(timeout=120)
        assert sim.returncode == 0, sim_err
        assert json.loads(sim_out)["samples"] == 6000
        until_samples(sub, 5999)    # readiness: the daemon's status says it has every sample
        daemon.send_signal(signal.SIGTERM)
        d_out, d_err = daemon.communicate(timeout=30)
        assert daemon.returncode == 0, d_err
        sub_out, _ = sub.communicate(input="", timeout=30)
    summary = json.loads(d_out)
    assert summary["samples"] == 6000 and summary["drops"] == 0
    assert summary["counters"]["bad_checksum"] == 0
    assert summary["mean_cadence_rpm"] == pytest.approx(60, abs=1.5)
    got = json.loads(sub_out.strip().splitlines()[-1])
    assert got["counts"]["torque"] >= 5900 and got["counts"]["residual"] >= 3900  # 4 cycles in 6 s
    assert got["counts"]["status"] >= 3
    assert 0 < got["last"]["torque"] < 60
    # SIGTERM finalised the file: it has its summary and all samples, and they
    # equal the other process's ground truth within the wire's quantisation.
    mcap = Path(summary["mcap"])
    tq = mcap_channel(mcap, "/crank/sample")
    assert len(tq) == 6000
    truth = np.load(truth_path)
    err = np.array([m["torque"] for m in tq]) - truth["torque"][[m["seq"] for m in tq]]
    assert np.abs(err).max() < 0.2
    theta = truth["theta1"]
    true_res = np.degrees(cy.residual_trace(truth["t"], theta, cy.segment_cycles(truth["t"], theta)))
    res = mcap_channel(mcap, "/crank/residual")
    d = np.array([m["value"] for m in res]) - true_res[[m["seq"] for m in res]]
    assert len(res) >= 3900 and np.nanmax(np.abs(d)) < 2.5 * 360 / 16384
