"""Control over Zenoh on real, authenticated sessions (loopback): refusal
without credentials, refusal of a reader identity by the ACL, acceptance of
the operator, validation with reasons — while the data stays readable."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh

from daq.config import ControlApiConfig, ZenohConfig
from daq.control_api import request
from daq.publisher import zenoh_config
from ergorig.main import main
from ergorig.virtual_rig import run_virtual_rig
from tests.helpers import mcap_channel


@pytest.mark.timeout(120)
def test_control_needs_an_operator_identity(tmp_path: Path, free_port: int, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        cport = s.getsockname()[1]
    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d-secret\noperator:op-secret\nreader:rd-secret\n")
    users.chmod(0o600)      # plaintext passwords: a readable file is refused
    ctl_ep, data_ep = f"tcp/127.0.0.1:{cport}", f"tcp/127.0.0.1:{free_port}"
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(run_virtual_rig(
        9.0, tmp_path, zenoh_listen=[data_ep],
        overrides={"control": {"enabled": True, "frame_timeout_s": 3.0},   # auth, not watchdog
                   "control_api": {"enabled": True, "listen": [ctl_ep],
                                   "users_file": str(users)}})))
    th.start()
    time.sleep(3.0)
    try:
        # No credentials, a wrong password: the control session refuses the connection.
        assert request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 15}, None, None)[
            "refused_by"] == "auth"
        assert request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 15}, "operator", "nope")[
            "refused_by"] == "auth"
        # A reader identity: authenticated, but the ACL lets it query nothing.
        r = request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 15}, "reader", "rd-secret")
        assert r["accepted"] is False and r["refused_by"] == "acl"
        # The operator: a bad value is refused with a reason, a good one accepted.
        bad = request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 500}, "operator", "op-secret")
        assert bad["accepted"] is False and "outside 0–100" in bad["reason"]
        worse = request(ctl_ep, "virtual", "scenario", {"gear": "52/17", "colour": "red"},
                        "operator", "op-secret")
        assert worse["accepted"] is False and "colour" in worse["reason"]
        ok = request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 15.0}, "operator", "op-secret")
        assert ok["accepted"] is True and ok["control"]["target_Nm"] == 15.0
        # The CLI, as an operator would use it.
        pw = tmp_path / "pw"
        pw.write_text("op-secret\n")
        assert main(["control", "mark", "sprint 1", "--rig", "virtual", "--connect", ctl_ep,
                     "--user", "operator", "--password-file", str(pw), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["accepted"] is True
        assert main(["control", "setpoint", "15", "--rig", "virtual", "--connect", ctl_ep,
                     "--json"]) == 3
        capsys.readouterr()
        # Data stays readable without any credentials.
        got: list = []
        client = ZenohConfig(mode="client", listen=[], connect=[data_ep])
        with zenoh.open(zenoh_config(client)) as s:
            sub = s.declare_subscriber("ergorig/virtual/crank/torque", got.append)
            time.sleep(0.6)
            sub.undeclare()
        assert got
        assert request(ctl_ep, "virtual", "estop", {}, "operator", "op-secret")["accepted"]
    finally:
        th.join(timeout=60)
    ev = mcap_channel(Path(result["mcap"]), "/events")
    kinds = [(e.get("event"), e.get("command"), e.get("accepted")) for e in ev]
    assert ("control_request", "setpoint", True) in kinds
    assert ("control_request", "setpoint", False) in kinds
    assert any(e.get("event") == "mark" and e.get("label") == "sprint 1" for e in ev)
    assert any(e.get("event") == "brake_released" and "e-stop" in e.get("reason", "")
               for e in ev)
    targets = [c["target_Nm"] for c in mcap_channel(Path(result["mcap"]), "/control/brake")]
    assert 15.0 in targets


def test_control_session_is_never_open_without_a_users_file():
    from daq.config import ControlApiConfig
    from daq.control_api import server_config
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="users_file"):
        server_config(ControlApiConfig(enabled=True), "virtual")


def test_a_users_file_others_can_read_is_refused(tmp_path: Path):
    from daq.control_api import server_config
    from pipeline.errors import ConfigError

    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d\noperator:op\n")
    users.chmod(0o644)
    cfg = ControlApiConfig(enabled=True, users_file=str(users))
    with pytest.raises(ConfigError, match=r"mode 0644 .*chmod 0640"):
        server_config(cfg, "lab1")
    users.chmod(0o640)
    server_config(cfg, "lab1")     # the group may read it (the daemon's group)
