"""Test helpers shared by several test modules (no fixtures here)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import cycles as cy
from rig.virtual import load_sim_config
from sim_hw.rig import VirtualRig


def noiseless_sim(**over: Any):
    sensors = {"force_noise_N": 0.0}
    sensors.update(over.pop("sensors", {}))
    brake = {"pot_noise_V": 0.0}
    brake.update(over.pop("brake", {}))
    return load_sim_config(None, {"sensors": sensors, "brake": brake, **over})


def truth_residual(rig: VirtualRig) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth residual (deg) per sample index, NaN outside complete cycles."""
    tr = rig.truth.arrays()
    theta = tr["theta1"]
    c = cy.segment_cycles(tr["t"], theta)
    return tr["t"], np.degrees(cy.residual_trace(tr["t"], theta, c))


def mcap_channel(path: Path, topic: str) -> list[dict]:
    from pipeline.mcap_file import messages

    return [d for _, _, d in messages(path, [topic])]


class NoTransport:
    """A stand-in Zenoh session for RigLink in pure tests: subscriptions that are
    never called (the test feeds the link itself, through ``ingest``)."""

    def declare_subscriber(self, key: str, cb: Any) -> Any:
        class Subscription:
            def undeclare(self) -> None:
                pass
        return Subscription()


def client_when_listening(endpoint: str, alive: Any = lambda: True) -> Any:
    """A Zenoh client session on ``endpoint``, opened once something listens there
    (readiness, not a fixed sleep; the test's timeout bounds a daemon that never
    does).  ``alive()`` false means the process meant to listen has gone."""
    import time

    import zenoh

    from daq.config import ZenohConfig
    from daq.publisher import zenoh_config

    while True:
        assert alive(), f"nothing will listen on {endpoint}: its process has gone"
        try:
            return zenoh.open(zenoh_config(ZenohConfig(mode="client", listen=[],
                                                       connect=[endpoint])))
        except zenoh.ZError:
            time.sleep(0.05)


def wait_port(port: int, alive: Any = lambda: True) -> None:
    """Return once something accepts on 127.0.0.1:``port`` (readiness, not a sleep;
    the test's timeout bounds a process that never listens)."""
    import socket
    import time

    while True:
        assert alive(), f"nothing will listen on port {port}: its process has gone"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)


@contextlib.contextmanager
def servo_rig(tmp_path: Path, seconds: float, data_port: int, I_Eff_target: float
              ) -> Iterator[tuple[str, dict[str, Any]]]:
    """The Monark-like virtual rig with its flywheel servo emulating ``I_Eff_target``,
    publishing on ``data_port`` and answering an ``operator`` (password
    ``op-secret``) on an authenticated control session.  Yields the control endpoint,
    once it listens, and the run's summary (filled when it ends, on leaving)."""
    import socket
    import threading

    from rig.virtual import run_virtual_rig

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        cport = so.getsockname()[1]
    users = tmp_path / "users.txt"
    users.write_text("ergorig-daemon:d-secret\noperator:op-secret\n")
    users.chmod(0o600)
    ctl_ep = f"tcp/127.0.0.1:{cport}"
    result: dict[str, Any] = {}
    th = threading.Thread(target=lambda: result.update(run_virtual_rig(
        seconds, tmp_path / "rig", zenoh_listen=[f"tcp/127.0.0.1:{data_port}"],
        sim_overrides={"preset": "monark", "servo": {"enabled": True}},
        overrides={"emulation": {"enabled": True, "I_Eff_target": I_Eff_target},
                   "control_api": {"enabled": True, "listen": [ctl_ep],
                                   "users_file": str(users)}})))
    th.start()
    try:
        wait_port(cport, th.is_alive)     # readiness: the control session listens
        yield ctl_ep, result
    finally:
        th.join(timeout=60)


def sigint_as_from_a_terminal() -> None:
    """In the child, before it runs: SIGINT back to its default.  A suite started in
    the background by a non-interactive shell (a CI runner, ``make test &``) inherits
    SIGINT ignored, Python then keeps it ignored, and a test's Ctrl-C would never
    arrive (its command ran to the end and exited 0)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Processes:
    """Processes a test starts (text pipes, unbuffered), each stopped and reaped on
    exit: terminated, killed if it will not go, its pipes closed."""

    def __init__(self, cwd: Path):
        import os

        self.cwd = cwd
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.procs: list[Any] = []

    def start(self, args: list[str], stdin: int | None = None, log: Path | None = None) -> Any:
        """``log``: stdout and stderr to that file instead of pipes (a chatty process,
        a Dask scheduler or worker, whose pipes nobody reads would fill and block)."""
        import subprocess

        out: Any = subprocess.PIPE
        if log is not None:
            out = open(log, "w")            # noqa: SIM115 - closed once the child has it
        try:
            p = subprocess.Popen(args, stdin=stdin, stdout=out,
                                 stderr=subprocess.STDOUT if log is not None else subprocess.PIPE,
                                 text=True, env=self.env, cwd=self.cwd,
                                 preexec_fn=sigint_as_from_a_terminal)
        finally:
            if log is not None:
                out.close()
        self.procs.append(p)
        return p

    def __enter__(self) -> Processes:
        return self

    def __exit__(self, *exc: Any) -> None:
        import subprocess

        for p in self.procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            for f in (p.stdin, p.stdout, p.stderr):
                if f:
                    f.close()


def until_samples(sub: Any, n: int) -> None:
    """Read a subscriber's ``samples N`` lines (from the daemon's status) until N ≥ n:
    readiness for stopping the daemon with every sample in."""
    while True:
        line = sub.stdout.readline()
        assert line, "the subscriber stopped"
        if line.startswith("samples") and int(line.split()[1]) >= n:
            return


def admitted_again(call: Any) -> Any:
    """``call()``'s result once the control endpoint admits this address again: one that
    connected faster than its rate limit (daq.guard) is refused for a while, which a test
    that goes on with good credentials waits out (readiness; the test's timeout bounds
    it)."""
    import time

    while True:
        r = call()
        if r.get("refused_by") != "auth":
            return r
        time.sleep(0.05)
