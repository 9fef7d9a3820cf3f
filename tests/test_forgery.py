"""Forged data against a running daemon's data endpoint, as a hostile neighbour on the lab
network would send it: separate processes over real Zenoh, in client and peer mode,
with wildcard keys (issue #40).  A subscriber on exactly the rig's key, as the README
shows, receives none of it: not a put, a delete, a put through a declared publisher,
nor a reply from a forged queryable."""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import Processes, wait_port

PROBE = Path(__file__).with_name("zenoh_probe.py")
# Every key expression the probes found passing the old ACL, and the exact key.
WILDCARDS = ["ergorig/*/crank/sample", "**/crank/sample", "**", "*/virtual/crank/sample",
             "ergori$*/virtual/crank/sample", "ergorig/virtual/**", "ergorig/**",
             "ergorig/*/status", "ergorig/virtual/crank/sample", "ergorig/other/crank/sample"]


class RunningRig:
    """A virtual rig publishing on ``port`` until stopped."""

    def __init__(self, tmp_path: Path, port: int):
        from rig.virtual import run_virtual_rig

        self.stop: threading.Event | None = None
        self.ready = threading.Event()
        self.result: dict[str, Any] = {}

        def started(daemon: Any, stop: threading.Event) -> None:
            self.stop = stop
            self.ready.set()

        self.thread = threading.Thread(target=lambda: self.result.update(run_virtual_rig(
            300.0, tmp_path, zenoh_listen=[f"tcp/127.0.0.1:{port}"], started=started)))

    def __enter__(self) -> RunningRig:
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.ready.wait()
        assert self.stop is not None
        self.stop.set()
        self.thread.join()


def _line(p: Any) -> str:
    line = p.stdout.readline()
    assert line, p.stderr.read()
    return line.strip()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("forger,listener", [("client", "client"), ("peer", "client"),
                                             ("peer", "peer")])
def test_no_forged_message_reaches_a_subscriber_on_the_rigs_keys(tmp_path: Path, free_port: int,
                                                                 forger: str, listener: str):
    from rig.session import free_loopback_port

    ep = f"tcp/127.0.0.1:{free_port}"
    with RunningRig(tmp_path, free_port) as rig, Processes(tmp_path) as procs:
        wait_port(free_port, rig.thread.is_alive)
        own = [f"tcp/127.0.0.1:{free_loopback_port()}"] if listener == "peer" else []
        sub = procs.start([sys.executable, str(PROBE), "listen", listener, ep,
                           *own], stdin=-1)
        assert _line(sub) == "subscribed"
        forge = procs.start([sys.executable, str(PROBE), "forge", forger, ep,
                             "2.0", *WILDCARDS])
        assert _line(forge) == "forging"
        assert forge.wait() == 0, forge.stderr.read()
        sub.stdin.write("done\n")
        sub.stdin.flush()
        counts = json.loads(_line(sub))
        assert sub.wait() == 0
    assert counts["genuine"] > 0, counts          # the daemon's own data got through
    assert counts["forged"] == 0 and counts["deletes"] == 0, counts
    assert counts["forged_replies"] == 0, counts


@pytest.mark.timeout(120)
def test_a_forger_linked_around_the_daemon_is_refused_by_ergorigs_own_client(
        tmp_path: Path, free_port: int):
    """No ACL can stop a forger that links to a listening subscriber directly: only the
    daemon's signature tells.  The wizard's RigLink took in forged torques (9999) and a
    latest sample of 1,000,000,019; it now drops every one, and counts them, while the
    raw subscriber beside it shows what came."""
    from rig.session import free_loopback_port

    ep = f"tcp/127.0.0.1:{free_port}"
    own = f"tcp/127.0.0.1:{free_loopback_port()}"
    with RunningRig(tmp_path, free_port) as rig, Processes(tmp_path) as procs:
        wait_port(free_port, rig.thread.is_alive)
        sub = procs.start([sys.executable, str(PROBE), "verified", "peer", ep, own, "virtual"],
                          stdin=-1)
        assert _line(sub) == "subscribed"
        forge = procs.start([sys.executable, str(PROBE), "forge", "peer", own, "2.0",
                             "ergorig/virtual/crank/torque", "ergorig/virtual/status"])
        assert _line(forge) == "forging"
        assert forge.wait() == 0, forge.stderr.read()
        sub.stdin.write("done\n")
        sub.stdin.flush()
        got = json.loads(_line(sub))
        assert sub.wait() == 0
    assert got["raw"]["forged"] > 0, got          # the forger did reach this peer
    assert got["raw"]["genuine"] > 0, got
    assert got["refused"].get("unsigned", 0) >= got["raw"]["forged"], got
    assert 0 < got["latest_seq"] < 10**6 and got["max_value"] < 1000, got


def test_a_sessions_own_key_is_gone_with_the_session(tmp_path: Path, free_port: int):
    """Without a configured key file the daemon writes a new key per session for its
    clients (mode 0600, the user's runtime directory); it removes it when it stops,
    but never a newer daemon's key on the same endpoint."""
    from daq.datakey import daemon_key, forget_runtime_key, runtime_key_path
    from rig.virtual import run_virtual_rig

    ep = f"tcp/127.0.0.1:{free_port}"
    seen: list[bool] = []
    run_virtual_rig(1.0, tmp_path, realtime=False, zenoh_listen=[ep],
                    started=lambda daemon, stop: seen.append(
                        runtime_key_path("virtual", ep).exists()))
    assert seen == [True] and not runtime_key_path("virtual", ep).exists()
    old = daemon_key(None, "t-rig", [ep])
    new = daemon_key(None, "t-rig", [ep])           # another daemon since, same endpoint
    forget_runtime_key(old, "t-rig", [ep])
    assert runtime_key_path("t-rig", ep).read_bytes() == new
    forget_runtime_key(new, "t-rig", [ep])
    assert not runtime_key_path("t-rig", ep).exists()
