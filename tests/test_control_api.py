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
from rig.virtual import run_virtual_rig
from tests.helpers import (
    admitted_again,
    client_when_listening,
    mcap_channel,
    servo_rig,
    wait_port,
)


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
    try:
        wait_port(cport, th.is_alive)     # readiness: the control session listens
        # No credentials, a wrong password: the control session refuses the connection.
        assert request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 15}, None, None)[
            "refused_by"] == "auth"
        assert request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 15}, "operator", "nope")[
            "refused_by"] == "auth"
        # A reader identity: authenticated, but the ACL lets it query nothing.
        r = admitted_again(lambda: request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 15},
                                             "reader", "rd-secret"))
        assert r["accepted"] is False and r["refused_by"] == "acl"
        # The operator: a bad value is refused with a reason, a good one accepted.
        while request(ctl_ep, "virtual", "mark", {"label": "ready"}, "operator",
                      "op-secret").get("refused_by"):
            time.sleep(0.05)                # readiness: the control queryable answers
        none = request(ctl_ep, "virtual", "inertia", {"I_Eff_target": 60}, "operator",
                       "op-secret")
        assert none["accepted"] is False and "emulation.enabled" in none["reason"]
        bad = request(ctl_ep, "virtual", "setpoint", {"T_Eff_Nm": 500}, "operator", "op-secret")
        assert bad["accepted"] is False and "outside 0–100" in bad["reason"]
        worse = request(ctl_ep, "virtual", "scenario", {"gear": "52/17", "colour": "red"},
                        "operator", "op-secret")
        assert worse["accepted"] is False and "colour" in worse["reason"]
        while True:      # the loop takes the target once it knows the cadence (a cycle)
            ok = admitted_again(lambda: request(ctl_ep, "virtual", "setpoint",
                                                {"T_Eff_Nm": 15.0}, "operator", "op-secret"))
            assert ok["accepted"] is True
            if ok["control"]["target_Nm"] == 15.0:
                break
            time.sleep(0.1)
        # The CLI, as an operator would use it.
        pw = tmp_path / "pw"
        pw.write_text("op-secret\n")
        assert main(["control", "mark", "sprint 1", "--rig", "virtual", "--control", ctl_ep,
                     "--user", "operator", "--password-file", str(pw), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["accepted"] is True
        assert main(["control", "setpoint", "15", "--rig", "virtual", "--control", ctl_ep,
                     "--json"]) == 3
        capsys.readouterr()
        # Data stays readable without any credentials.
        got: list = []
        client = ZenohConfig(mode="client", listen=[], connect=[data_ep])
        with zenoh.open(zenoh_config(client)) as s:
            sub = s.declare_subscriber("ergorig/virtual/crank/torque", got.append)
            while not got:                  # the test's timeout bounds data that never comes
                time.sleep(0.02)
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


@pytest.mark.timeout(120)
def test_the_servo_inertia_is_set_over_the_control_session(tmp_path: Path, free_port: int,
                                                           capsys):
    """What active discovery uses for a known added inertia on a rig with a servo: the
    emulated I_Eff, set by an operator over the authenticated session, validated, in
    the daemon's status and in the recording's events."""
    with servo_rig(tmp_path, 9.0, free_port, 101.6) as (ctl_ep, result):
        while request(ctl_ep, "virtual", "mark", {"label": "ready"}, "operator",
                      "op-secret").get("refused_by"):
            time.sleep(0.05)                # readiness: the control queryable answers
        for body, why in (({"I_Eff_target": 0}, "outside 0–500"),
                          ({"I_Eff_target": 9999}, "outside 0–500"),
                          ({"I_Eff_target": "heavy"}, "not a number"),
                          ({"I_Eff_target": 60, "also": 1}, "unknown keys")):
            r = request(ctl_ep, "virtual", "inertia", body, "operator", "op-secret")
            assert r["accepted"] is False and why in r["reason"], (body, r)
        pw = tmp_path / "pw"
        pw.write_text("op-secret\n")
        assert main(["control", "inertia", "110.5", "--rig", "virtual", "--control", ctl_ep,
                     "--user", "operator", "--password-file", str(pw), "--json"]) == 0
        ok = json.loads(capsys.readouterr().out)
        assert ok["accepted"] is True and ok["emulation"]["I_Eff_target"] == 110.5
    ev = mcap_channel(Path(result["mcap"]), "/events")
    assert [e["I_Eff_target"] for e in ev if e.get("event") == "emulated_inertia"] == [110.5]


def test_control_session_is_never_open_without_a_users_file():
    from contract.errors import ConfigError
    from daq.config import ControlApiConfig
    from daq.control_api import server_config

    with pytest.raises(ConfigError, match="users_file"):
        server_config(ControlApiConfig(enabled=True), "virtual")


def test_a_users_file_others_can_read_is_refused(tmp_path: Path):
    from contract.errors import ConfigError
    from daq.control_api import server_config

    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d\noperator:op\n")
    users.chmod(0o644)
    cfg = ControlApiConfig(enabled=True, users_file=str(users))
    with pytest.raises(ConfigError, match=r"mode 0644 .*chmod 0640"):
        server_config(cfg, "lab1")
    users.chmod(0o640)
    server_config(cfg, "lab1")     # the group may read it (the daemon's group)


@pytest.mark.timeout(180)
def test_resume_after_an_estop_puts_the_brake_back(tmp_path: Path, free_port: int):
    """e-stop, then resume: brake position commands and T_Eff come back (with the
    brake released the pot reads below its connected range, T_Eff null, so only
    the resume command itself can restart the loop)."""
    import socket

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        ctl_ep = f"tcp/127.0.0.1:{so.getsockname()[1]}"
    data_ep = f"tcp/127.0.0.1:{free_port}"
    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d\noperator:op\n")
    users.chmod(0o600)
    box: dict = {}
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(run_virtual_rig(
        300.0, tmp_path, zenoh_listen=[data_ep], started=lambda d, stop: box.update(stop=stop),
        overrides={"control": {"enabled": True, "T_Eff_setpoint_Nm": 18.0,
                               "frame_timeout_s": 3.0},
                   "control_api": {"enabled": True, "listen": [ctl_ep],
                                   "users_file": str(users)}})))
    th.start()
    values: list = []
    commands: list = []
    lock = threading.Lock()

    def on(s: zenoh.Sample) -> None:
        d = json.loads(s.payload.to_bytes())
        with lock:
            values.extend(d["value"])

    def on_cmd(s: zenoh.Sample) -> None:
        with lock:
            commands.append(json.loads(s.payload.to_bytes())["mode"])

    def wait_for(pred) -> None:            # readiness on the data itself; the test's
        while True:                        # timeout bounds a state never reached
            with lock:
                if pred(values):
                    return
            assert th.is_alive(), "the virtual rig stopped early"
            time.sleep(0.05)

    try:
        while not request(ctl_ep, "virtual", "mark", {"label": "ready"}, "operator",
                          "op")["accepted"]:
            time.sleep(0.1)
        with client_when_listening(data_ep, th.is_alive) as zs:
            sub = zs.declare_subscriber("ergorig/virtual/load/t_eff", on)
            sub2 = zs.declare_subscriber("ergorig/virtual/control/brake", on_cmd)
            # The loop holds the brake, then the e-stop.  Held: a second of position
            # commands, and T_Eff at its setpoint, so the loop has lifted the brake off its
            # lower limit (on a loaded machine the first second's commands may all be the
            # limit while the actuator still lags, and a resume there holds the brake at
            # it: ControlPart.resume says so).
            wait_for(lambda v: commands.count(1) > 100 and all(
                x is not None and abs(x - 18.0) < 1.5 for x in v[-20:]))
            assert request(ctl_ep, "virtual", "estop", {}, "operator", "op")["accepted"]
            wait_for(lambda v: len(v) > 20 and all(x is None for x in v[-20:]))
            assert request(ctl_ep, "virtual", "resume", {}, "operator", "op")["accepted"]
            wait_for(lambda v: all(x is not None for x in v[-50:]))
            with lock:
                back = [x for x in values[-50:]]
            sub.undeclare()
            sub2.undeclare()
    finally:
        if "stop" in box:
            box["stop"].set()
        th.join()
    # T_Eff measured again, and heading for the setpoint in force (18 N·m).
    assert all(x is not None for x in back)
    assert back[-1] > back[0] or abs(back[-1] - 18.0) < 3.0
    ev = mcap_channel(Path(result["mcap"]), "/events")
    assert [e["event"] for e in ev if e.get("event") in ("brake_released", "brake_resumed")] \
        == ["brake_released", "brake_resumed"]
    brake = mcap_channel(Path(result["mcap"]), "/control/brake")
    modes = [int(c["mode"]) for c in brake]
    last_release = max(i for i, m in enumerate(modes) if m == 0)
    assert sum(1 for m in modes[last_release:] if m == 1) > 50   # position commands again
