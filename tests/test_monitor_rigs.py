"""One ``ergorig monitor`` watching two virtual rigs behind one ``ergorig
zenoh-router``, each rig its own process keyed by its id: the chain of one loosens,
and the monitor raises an event and a diagnosis for that rig only."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
import yaml

from tests.helpers import Processes, client_when_listening

ERGORIG = [sys.executable, "-m", "ergorig.main"]
DRIVE = {"kind": "compliant", "I_Eff": 101.6, "T_Eff": 20.7, "I_Crk": 0.06, "K_Eff": 3000,
         "C_Eff": 2.0}


@pytest.mark.slow
@pytest.mark.crossprocess
@pytest.mark.timeout(400)
def test_one_monitor_two_rigs_through_a_router(tmp_path: Path, free_port: int):
    from rig.session import free_loopback_port

    router_ep = f"tcp/127.0.0.1:{free_port}"
    (tmp_path / "router.json5").write_text(json.dumps({
        "mode": "router", "listen": {"endpoints": [router_ep]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
    key = tmp_path / "data.key"             # the lab's one data key, given to every rig
    key.write_bytes(os.urandom(32))
    key.chmod(0o640)
    rig_eps = {}
    for rig in ("A", "B"):
        rig_eps[rig] = f"tcp/127.0.0.1:{free_loopback_port()}"
        (tmp_path / f"{rig}.yaml").write_text(yaml.safe_dump({
            "rig_id": rig, "bus": {"interface": "virtual", "channel": f"ergorig-{rig}"},
            "zenoh": {"mode": "peer", "listen": [rig_eps[rig]], "connect": [router_ep],
                      "multicast_scouting": False, "data_key_file": str(key)},
            "recording": {"directory": str(tmp_path / rig)}, "drive": DRIVE}))
    (tmp_path / "sim-A.yaml").write_text(yaml.safe_dump(
        {"preset": "road", "changes": [{"at_s": 26.0, "set": {"drive.K_Eff": 2000.0}}]}))
    (tmp_path / "sim-B.yaml").write_text(yaml.safe_dump({"preset": "road", "seed": 2}))
    (tmp_path / "monitor.yaml").write_text(yaml.safe_dump(
        {"zenoh": {"data_key_file": str(key)}, "drive": DRIVE}))
    with Processes(tmp_path) as procs:
        router = procs.start([*ERGORIG, "zenoh-router", "--zenoh-config",
                              str(tmp_path / "router.json5")], log=tmp_path / "router.log")
        client_when_listening(router_ep, alive=lambda: router.poll() is None).close()
        rigs = {r: procs.start([*ERGORIG, "virtual-rig", "--config", str(tmp_path / f"{r}.yaml"),
                                "--sim-config", str(tmp_path / f"sim-{r}.yaml"),
                                "--duration", "44", "--out", str(tmp_path / r)],
                               log=tmp_path / f"rig-{r}.log") for r in ("A", "B")}
        for r, p in rigs.items():       # readiness: each daemon's endpoint listens
            client_when_listening(rig_eps[r], alive=lambda p=p: p.poll() is None).close()
        mon = procs.start([*ERGORIG, "monitor", "--rig", "A", "--rig", "B",
                           "--config", str(tmp_path / "monitor.yaml"), "--connect", router_ep,
                           "--reference-cycles", "10", "--duration", "32", "--json"])
        out, err = mon.communicate()
        assert mon.returncode == 0, (out, err)
    lines = [json.loads(x) for x in out.splitlines() if x.strip()]
    said = [x for x in lines if "kind" in x]
    summaries = {x["rig"]: x for x in lines if "summary" in x}
    assert set(summaries) == {"A", "B"}
    assert summaries["B"]["events"] == 0 and summaries["B"]["cycles_judged"] >= 10, summaries
    assert summaries["A"]["events"] == 1, summaries
    assert {x["rig"] for x in said} == {"A"}, said
    (e,) = [x for x in said if x["kind"] == "mismatch"]
    assert 25.0 <= e["began_s"] <= 28.0, e
    (d,) = [x for x in said if x["kind"] == "diagnosis"]
    assert d["verdict"] == "identified" and d["effect"] == "drivetrain_compliance", d
    assert d["params"]["K_Eff"] == pytest.approx(2000.0, rel=0.10)
