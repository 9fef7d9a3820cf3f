"""The control endpoint under what a hostile neighbour can do without a password
(issue #40, items 10 and 11): hold hundreds of idle TCP connections open, send huge
requests.  The e-stop gets through all of it, the operator gets back in once the
daemon has dropped the idle connections, and a huge request is refused unread."""

from __future__ import annotations

import contextlib
import json
import select
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from daq.config import ControlApiConfig
from daq.control_api import MAX_REQUEST_BYTES, request, server_config
from ergorig.main import main
from tests.helpers import admitted_again, wait_port


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def control_rig(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """A virtual rig with road-load control, its control session and its e-stop
    datagram on free loopback ports, running until the block ends."""
    from rig.virtual import run_virtual_rig

    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d-secret\noperator:op-secret\n")
    users.chmod(0o600)
    pw = tmp_path / "pw"
    pw.write_text("op-secret\n")
    cport, eport = _port(), _udp_port()
    rig: dict[str, Any] = {"ctl": f"tcp/127.0.0.1:{cport}", "cport": cport, "eport": eport,
                           "pw": str(pw), "summary": {}}
    ready = threading.Event()

    def started(daemon: Any, stop: threading.Event) -> None:
        rig["stop"] = stop
        ready.set()

    th = threading.Thread(target=lambda: rig["summary"].update(run_virtual_rig(
        600.0, tmp_path / "rig", started=started,
        overrides={"zenoh": {"enabled": False},
                   "control": {"enabled": True, "frame_timeout_s": 3.0},
                   "estop": {"port": eport},
                   "control_api": {"enabled": True, "listen": [rig["ctl"]],
                                   "users_file": str(users)}})))
    th.start()
    try:
        wait_port(cport, th.is_alive)
        ready.wait()
        yield rig
    finally:
        ready.wait()
        rig["stop"].set()
        th.join()


def _cli(rig: dict[str, Any], capsys: Any, *args: str) -> tuple[int, dict[str, Any]]:
    code = main(["control", *args, "--rig", "virtual", "--control", rig["ctl"],
                 "--estop-port", str(rig["eport"]), "--user", "operator", "--password-file",
                 rig["pw"], "--json"])
    return code, json.loads(capsys.readouterr().out)


def _until_closed_by_the_daemon(socks: list[socket.socket]) -> None:
    """Readiness, not a sleep: each idle socket reads end-of-file once the daemon has
    dropped it (the test's timeout bounds a daemon that never does)."""
    open_ = list(socks)
    while open_:
        readable, _, _ = select.select(open_, [], [], 1.0)
        for s in readable:
            try:
                data = s.recv(4096)
            except OSError:
                data = b""
            if not data:
                open_.remove(s)


@pytest.mark.timeout(120)
def test_the_estop_gets_through_300_idle_connections_and_the_operator_gets_back_in(
        tmp_path: Path, capsys):
    with control_rig(tmp_path) as rig:
        while not _cli(rig, capsys, "mark", "ready")[1]["accepted"]:
            time.sleep(0.05)               # readiness: the control queryable answers
        idle = []
        try:
            for _ in range(300):           # more than the handshakes the session admits
                s = socket.create_connection(("127.0.0.1", rig["cport"]))
                idle.append(s)
            code, out = _cli(rig, capsys, "estop")
            assert code == 0 and out["accepted"], out
            assert out["estop_datagram"] == "acknowledged"
            _until_closed_by_the_daemon(idle)
            # 300 connections from one address are over the guard's rate limit: the
            # operator is admitted again once it has passed (readiness, not a sleep).
            out = admitted_again(lambda: _cli(rig, capsys, "resume")[1])
            assert out["accepted"], out
        finally:
            for s in idle:
                s.close()


@pytest.mark.timeout(120)
def test_a_huge_request_is_refused_unread(tmp_path: Path):
    with control_rig(tmp_path) as rig:
        ep, pw = rig["ctl"], "op-secret"
        while request(ep, "virtual", "mark", {"label": "ready"}, "operator", pw).get(
                "refused_by"):
            time.sleep(0.05)
        big = request(ep, "virtual", "mark", {"label": "x" * (50 << 20)}, "operator", pw,
                      timeout=30.0)
        assert big["accepted"] is False
        assert f"at most {MAX_REQUEST_BYTES}" in big["reason"]
        keys = {f"k{i}": 0 for i in range(200_000)}
        wide = request(ep, "virtual", "setpoint", {"T_Eff_Nm": 15.0, **keys}, "operator", pw,
                       timeout=30.0)
        assert wide["accepted"] is False and "bytes" in wide["reason"]
        ok = request(ep, "virtual", "setpoint", {"T_Eff_Nm": 15.0}, "operator", pw)
        assert ok["accepted"] is True


def test_the_control_session_bounds_its_handshakes(tmp_path: Path):
    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d\noperator:o\n")
    users.chmod(0o600)
    conf = server_config(ControlApiConfig(enabled=True, users_file=str(users)), "lab1")
    assert json.loads(conf.get_json("transport/unicast/accept_timeout")) <= 1000
    assert json.loads(conf.get_json("transport/unicast/accept_pending")) >= 256
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False


def test_the_estop_datagram_releases_once_per_burst_and_answers_only_its_rig():
    from daq.estop import EstopListener, send

    released: list[str] = []
    listener = EstopListener("127.0.0.1", 0, "lab1", released.append)
    try:
        assert send("127.0.0.1", listener.port, "lab1") is True
        assert released and released[0].startswith("e-stop (datagram from 127.0.0.1")
        assert send("127.0.0.1", listener.port, "lab2", timeout_s=0.3) is False
        assert listener.received == 1 and listener.released == 1
    finally:
        listener.close()


@pytest.mark.timeout(120)
def test_a_source_guessing_passwords_is_held_to_the_rate_limit(tmp_path: Path):
    """Item 12: 545 password guesses a second were possible.  An address that connects
    faster than the guard's rate is refused until it slows down; the right password gets
    in again once it has."""
    from daq.guard import BURST

    with control_rig(tmp_path) as rig:
        ep = rig["ctl"]
        while request(ep, "virtual", "mark", {"label": "ready"}, "operator",
                      "op-secret").get("refused_by"):
            time.sleep(0.05)
        for _ in range(2 * BURST):
            r = request(ep, "virtual", "mark", {"label": "guess"}, "operator", "wrong")
            assert r["accepted"] is False and r["refused_by"] == "auth"
        while not request(ep, "virtual", "mark", {"label": "in"}, "operator",
                          "op-secret")["accepted"]:
            time.sleep(0.05)          # readiness: the address is under its rate again
    guard = rig["summary"]["counters"]["control_guard"]
    assert guard["refused_rate"] > 0
    assert guard["relayed"] < 2 * BURST + 10     # not every guess reached the daemon
