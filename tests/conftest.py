"""Shared fixtures.  Autouse leak checks fail the test that leaks a thread, a
python-can virtual bus, a Zenoh session, an open MCAP recorder or a changed SIGINT
handler."""

from __future__ import annotations

import os
import signal
import threading
import time
import weakref
from collections.abc import Iterator

import pytest

# Tests run side by side, each with its own rigs: an e-stop datagram port of their own
# (a free one), so that one test's e-stop can never reach another's daemon.
os.environ.setdefault("ERGORIG_ESTOP__PORT", "0")

# The default timeout (pyproject's 120 s) is a hang guard sized for the fast tier.  A
# slow-tier test is a whole session, calibration or discovery, and beside the tier's
# other test on a 2-core CI machine one took longer than 120 s without hanging; those
# that name no timeout of their own get this one.
SLOW_HANG_GUARD_S = 900


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("slow") and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SLOW_HANG_GUARD_S))


def _wait_threads(before: set[threading.Thread], timeout: float = 3.0) -> list[threading.Thread]:
    deadline = time.monotonic() + timeout
    while True:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()
                 # zenoh's Rust runtime and pyo3 keep their own pool threads; Dask
                 # distributed keeps one process-wide offload executor.
                 and not t.name.startswith(("pyo3", "zenoh", "rx-", "tx-", "acc-", "net-",
                                            "Dask-Offload"))]
        if not extra or time.monotonic() > deadline:
            return extra
        time.sleep(0.05)


@pytest.fixture(autouse=True)
def no_leaks(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    import can.interfaces.virtual as virtual
    import zenoh

    from daq import recorder as rec_mod

    # A SIGINT left ignored in this process is inherited by every process a later test
    # starts, which then cannot be interrupted (its Ctrl-C test exits 0, not 130).
    sigint_before = signal.getsignal(signal.SIGINT)
    threads_before = set(threading.enumerate())
    channels_before = {k: len(v) for k, v in virtual.channels.items()}
    sessions: list = []
    recorders: list = []
    real_open = zenoh.open

    def tracking_open(*a, **kw):
        s = real_open(*a, **kw)
        sessions.append(s)
        return s

    monkeypatch.setattr(zenoh, "open", tracking_open)
    real_init = rec_mod.Recorder.__init__

    def tracking_init(self, *a, **kw):
        real_init(self, *a, **kw)
        recorders.append(weakref.ref(self))

    monkeypatch.setattr(rec_mod.Recorder, "__init__", tracking_init)
    yield
    problems = []
    open_sessions = [s for s in sessions if not s.is_closed()]
    if open_sessions:
        problems.append(f"{len(open_sessions)} zenoh session(s) left open")
        for s in open_sessions:
            s.close()
    open_recs = [r() for r in recorders if r() is not None and not r()._closed]
    if open_recs:
        problems.append(f"{len(open_recs)} MCAP recorder(s) left open")
        for r in open_recs:
            r.close()
    leaked_ch = {k: len(v) - channels_before.get(k, 0) for k, v in virtual.channels.items()
                 if len(v) > channels_before.get(k, 0)}
    if leaked_ch:
        problems.append(f"python-can virtual bus(es) left open: {leaked_ch}")
    extra = _wait_threads(threads_before)
    if extra:
        problems.append(f"thread(s) left running: {[t.name for t in extra]}")
    sigint = signal.getsignal(signal.SIGINT)
    if sigint != sigint_before:
        problems.append(f"SIGINT's handler left changed ({sigint!r})")
        signal.signal(signal.SIGINT, sigint_before)
    if problems:
        pytest.fail("leak check: " + "; ".join(problems))


@pytest.fixture
def free_port() -> int:
    from rig.session import free_loopback_port

    return free_loopback_port()
