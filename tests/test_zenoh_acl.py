"""Only the daemon writes the rig's data (#17 item 7).

A client in another process, anonymous, connects to the daemon's data
session and puts a forged ``status`` and a ``crank/torque`` of 9,999 N·m.
On real Zenoh, with the access control every shipped configuration has,
a subscriber receives the daemon's data and none of the forgery.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest
import zenoh

from daq.config import ZenohConfig
from daq.publisher import zenoh_config
from tests.helpers import client_when_listening

FORGER = textwrap.dedent("""
    import json, sys, zenoh
    conf = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": [sys.argv[1]]},
        "scouting": {"multicast": {"enabled": False}}}))
    with zenoh.open(conf) as s:
        for i in range(200):
            s.put("ergorig/virtual/status", json.dumps({"state": "forged", "samples": -1}))
            s.put("ergorig/virtual/crank/torque", json.dumps(
                {"seq": [i], "t": [0.0], "value": [9999.0], "flags": [0]}))
        print("sent", flush=True)
""")


@pytest.mark.timeout(180)
def test_a_forged_put_from_another_process_reaches_no_subscriber(tmp_path: Path,
                                                                 free_port: int):
    from rig.virtual import run_virtual_rig

    ep = f"tcp/127.0.0.1:{free_port}"
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()
    box: dict = {}

    def on(s: zenoh.Sample) -> None:
        with lock:
            got.append((str(s.key_expr), s.payload.to_bytes()))

    def started(daemon, stop) -> None:
        box["session"] = client_when_listening(ep)
        box["sub"] = box["session"].declare_subscriber("ergorig/virtual/**", on)
        p = subprocess.run([sys.executable, "-c", FORGER, ep], capture_output=True, text=True)
        box["forger"] = p

    try:
        run_virtual_rig(6.0, tmp_path, zenoh_listen=[ep], realtime=True, started=started)
    finally:
        if "sub" in box:
            box["sub"].undeclare()
        if "session" in box:
            box["session"].close()
    assert box["forger"].returncode == 0 and "sent" in box["forger"].stdout, box["forger"].stderr
    torque = [json.loads(b) for k, b in got if k == "ergorig/virtual/crank/torque"]
    status = [json.loads(b) for k, b in got if k == "ergorig/virtual/status"]
    assert sum(len(d["seq"]) for d in torque) > 3000            # the daemon's data arrived
    assert all(v < 1000 for d in torque for v in d["value"] if v is not None)
    assert status and all(d.get("state") != "forged" for d in status)


def test_every_shipped_data_config_protects_the_rigs_keys(tmp_path: Path):
    deploy = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
    # The defaults, and the shipped single-PC file, as the daemon opens them: no ingress
    # write on any key (a rule on the rig's keys would miss a put on a wildcard).
    for cfg in (ZenohConfig(), ZenohConfig(config_file=str(deploy / "local.json5"))):
        conf = zenoh_config(cfg, rig_id="lab1")
        assert json.loads(conf.get_json("access_control/enabled")) is True
        rules = json.loads(conf.get_json("access_control/rules"))
        deny = [r for r in rules if r["permission"] == "deny" and "ingress" in r["flows"]]
        assert deny and {"put", "delete", "declare_queryable", "reply"} <= set(deny[0]["messages"])
        assert deny[0]["key_exprs"] == ["**"]
        assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
        assert json.loads(conf.get_json("transport/unicast/accept_timeout")) <= 1000
    # A lab's own file without access control gets the daemon's rules.
    own = tmp_path / "own.json5"
    own.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7999"] }, '
                   'scouting: { multicast: { enabled: false } } }')
    conf = zenoh_config(ZenohConfig(config_file=str(own)), rig_id="lab1")
    assert json.loads(conf.get_json("access_control/enabled")) is True
    assert json.loads(conf.get_json("access_control/rules"))[0]["key_exprs"] == ["**"]
    # Every shipped file: no gossip, no multicast, handshakes bounded.
    for f in sorted(deploy.glob("*.json5")):
        c = zenoh.Config.from_file(str(f))
        assert json.loads(c.get_json("scouting/gossip/enabled")) is False, f
        assert json.loads(c.get_json("scouting/multicast/enabled")) is False, f
        assert json.loads(c.get_json("transport/unicast/accept_timeout")) <= 1000, f
    # The lab router denies by default, and each certified rig may put only on its own keys.
    router = zenoh.Config.from_file(str(deploy / "lab-router.json5"))
    assert json.loads(router.get_json("access_control/default_permission")) == "deny"
    rules = {r["id"]: r for r in json.loads(router.get_json("access_control/rules"))}
    policies = json.loads(router.get_json("access_control/policies"))
    for pol in policies:
        for rid in pol["rules"]:
            if "put" in rules[rid]["messages"] and "ingress" in rules[rid]["flows"]:
                (subject,) = pol["subjects"]
                assert rules[rid]["key_exprs"] == [f"ergorig/{subject.removeprefix('rig-')}/**"]
    # Everything a daemon publishes for its readers passes the router's read rule (a
    # stream added to the contract and not here would never reach a lab client).
    from contract import streams as S

    readable = [zenoh.KeyExpr(k) for k in rules["read-data"]["key_exprs"]]
    for st in S.STREAMS:
        if st.suffix is not None:
            k = zenoh.KeyExpr(S.key("lab1", st.suffix))
            assert any(r.includes(k) for r in readable), st.suffix
