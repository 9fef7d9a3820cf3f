"""The daemon under hostile surroundings: a full disk, and Zenoh peers coming and going."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from daq.config import ZenohConfig
from daq.publisher import zenoh_config
from rig.virtual import run_virtual_rig
from tests.helpers import wait_port

_LIMITED = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)        # a write past the limit fails (EFBIG)
resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))
from ergorig.main import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.timeout(120)
def test_disk_full_stops_recording_not_acquisition(tmp_path: Path, free_port: int):
    """The recording's file may not grow past 300 kB (RLIMIT_FSIZE stands in for a
    full disk): recording stops with a clear status and log line, acquisition and
    publishing go on, the daemon exits cleanly."""
    p = subprocess.run([sys.executable, "-c", _LIMITED, "virtual-rig", "--duration", "10",
                        "--out", str(tmp_path), "--zenoh-listen", f"tcp/127.0.0.1:{free_port}",
                        "--json", "--no-progress"],
                       capture_output=True, text=True, timeout=100)
    assert p.returncode == 3, p.stderr          # docs/cli.md: a disk failure is exit 3
    s = json.loads(p.stdout)
    assert s["samples"] == 10000 and s["drops"] == 0          # acquisition went on
    err = s["counters"]["recording"]["error"]
    assert err and "recording stopped" in err and s["exit_code"] == 3
    assert "recording stopped" in p.stderr and "acquisition and publishing continue" in p.stderr
    # Said once by the recorder and once by the daemon, not once per failed message.
    assert "AttemptedWriteAfterFailure" not in p.stderr
    assert p.stderr.count("recording stopped") == 2


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_zenoh_peers_coming_and_going_do_not_disturb_acquisition(tmp_path: Path,
                                                                  free_port: int):
    ep = f"tcp/127.0.0.1:{free_port}"
    res: dict = {}
    th = threading.Thread(target=lambda: res.update(run_virtual_rig(8.0, tmp_path,
                                                                    zenoh_listen=[ep])))
    th.start()
    wait_port(free_port, th.is_alive)     # readiness: the daemon's endpoint listens
    got = 0
    for i in range(12):                     # twelve clients and peers, each for ~0.4 s
        mode = "client" if i % 2 else "peer"
        conf = ZenohConfig(mode=mode, listen=[], connect=[ep])
        s = zenoh.open(zenoh_config(conf))
        seen: list = []
        sub = s.declare_subscriber("ergorig/virtual/**", seen.append)
        time.sleep(0.4)
        if i % 3:                           # some leave politely, some just vanish
            sub.undeclare()
        s.close()
        got += len(seen)
    th.join(timeout=60)
    assert got > 0
    assert res["samples"] == 8000 and res["drops"] == 0


class _FlakyBus:
    """A python-can bus that fails like a controller in bus-off for a while."""

    def __init__(self, channel: str, fail_from: int, fail_for: int):
        import can

        self.inner = can.Bus(interface="virtual", channel=channel, rx_queue_size=0)
        self.calls = 0
        self.fail_from, self.fail_for = fail_from, fail_for

    def recv(self, timeout=None):
        import can

        self.calls += 1
        if self.fail_from <= self.calls < self.fail_from + self.fail_for:
            raise can.CanOperationError("Bus-off (simulated)")
        return self.inner.recv(timeout)

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def shutdown(self):
        self.inner.shutdown()


def test_bus_errors_are_survived_and_reported(tmp_path: Path):
    """A bus that raises for a while (as python-can does while a controller is
    bus-off) is counted, reported as bus_error then bus_recovered, and acquisition
    resumes with every frame that arrives after."""
    import can

    from rig.config import RigConfig
    from rig.session import daemon_session
    from rig.virtual import load_sim_config
    from sim_hw.rig import VirtualRig
    from tests.helpers import mcap_channel

    ch = "flaky-" + tmp_path.name[-8:]
    bus = _FlakyBus(ch, fail_from=200, fail_for=30)
    tx = can.Bus(interface="virtual", channel=ch)
    cfg = RigConfig(zenoh={"enabled": False}, recording={"directory": str(tmp_path)},
                    bus={"send_status": False})
    frames = VirtualRig(load_sim_config(None), keep_truth=False).step_block(2000)
    for f in frames:
        tx.send(f)
    try:
        with daemon_session(cfg, bus, None) as s:  # type: ignore[arg-type]
            s.daemon.run(duration_s=3.0)
            summ = s.daemon.summary()
            path = s.recorder.path  # type: ignore[union-attr]
    finally:
        tx.shutdown()
        bus.shutdown()
    assert summ["counters"]["bus_errors"] == 30
    assert summ["frames"] == len(frames) and summ["samples"] == 2000
    kinds = [e.get("event") for e in mcap_channel(path, "/events")]
    assert kinds.index("bus_error") < kinds.index("bus_recovered")


def _hang(started: str) -> None:
    Path(started).touch()
    time.sleep(3600)


def test_a_pool_left_by_an_exception_stops_its_hung_worker(tmp_path: Path):
    """A test's timeout or Ctrl-C raised while a worker hangs: the pool terminates
    the worker instead of waiting for it at shutdown (which, in ``reproduce``, waited
    for ever once a worker had deadlocked)."""
    import multiprocessing

    from contract.pools import process_pool

    started = tmp_path / "started"
    with pytest.raises(RuntimeError, match="stopped"), \
            process_pool(1, multiprocessing.get_context("spawn")) as pool:
        pool.submit(_hang, str(started))
        while not started.exists():        # the worker is in the call
            time.sleep(0.01)
        workers = list(pool._processes.values())
        raise RuntimeError("stopped")
    assert workers
    for p in workers:
        p.join()
        assert p.exitcode is not None and p.exitcode < 0       # terminated, not finished


def test_discoverys_independent_work_runs_in_workers_and_comes_back_in_order():
    """``each`` of :func:`fit_in_processes`: closures (not picklable) run in forked
    workers that inherit them, results in the tasks' order, equal to running them
    here; an exception in one reaches the caller."""
    import functools
    import os

    from discovery_service.parallel import fit_in_processes
    from pipeline.discovery.judging import fit_serially

    data = np.random.default_rng(3).normal(size=(6, 1000))

    def work(i: int) -> tuple[int, float]:
        return os.getpid(), float(np.linalg.norm(data[i]) ** 2)

    tasks = [functools.partial(work, i) for i in range(6)]
    par, ser = fit_in_processes(2).each(tasks), fit_serially.each(tasks)
    assert [v for _, v in par] == [v for _, v in ser]          # the same to the last bit
    assert {pid for pid, _ in par} - {os.getpid()}             # in other processes
    assert {pid for pid, _ in ser} == {os.getpid()}

    def fails() -> None:
        raise ValueError("task 1")

    with pytest.raises(ValueError, match="task 1"):
        fit_in_processes(2).each([tasks[0], fails])
