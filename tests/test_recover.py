"""kill -9 during a recording, then ``ergorig recover``: all but about the last second."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from ergorig.main import main
from tests.helpers import client_when_listening, mcap_channel


@pytest.mark.timeout(120)
def test_kill_9_then_recover_loses_at_most_about_a_second(tmp_path: Path, free_port: int,
                                                          capsys):
    ep = f"tcp/127.0.0.1:{free_port}"
    p = subprocess.Popen([sys.executable, "-m", "ergorig.main", "virtual-rig", "--duration",
                          "60", "--out", str(tmp_path), "--zenoh-listen", ep, "--no-progress"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seen: list[int] = []
    lock = threading.Lock()

    def on(s: zenoh.Sample) -> None:
        with lock:
            seen.extend(json.loads(s.payload.to_bytes())["seq"])

    try:
        # Readiness, not a fixed sleep: connect once the daemon listens (the test's
        # timeout bounds one that never does), kill once 5 s of samples have arrived.
        with client_when_listening(ep, lambda: p.poll() is None) as zs:
            sub = zs.declare_subscriber("ergorig/virtual/crank/torque", on)
            while True:
                with lock:
                    if len(seen) >= 5000:
                        break
                assert p.poll() is None, "the virtual rig exited early"
                time.sleep(0.05)
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
            sub.undeclare()
    finally:
        if p.poll() is None:
            p.kill()
        p.wait()                  # always reaped, whatever failed above
    (src,) = tmp_path.glob("*.mcap")
    with open(src, "rb") as fh:
        try:                                          # not finalised: no usable summary
            summ0 = make_reader(fh).get_summary()
        except Exception:
            summ0 = None
    assert summ0 is None
    out = tmp_path / "recovered.mcap"
    assert main(["recover", str(src), "-o", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["metadata"] == 1 and rep["attachments"] >= 1
    with open(out, "rb") as fh:
        summ = make_reader(fh).get_summary()
    assert summ is not None and summ.statistics.message_count == rep["messages"]
    last_published = max(seen)
    recovered = [m["seq"] for m in mcap_channel(out, "/crank/torque")]
    assert recovered == list(range(recovered[0], recovered[-1] + 1))   # nothing invented
    assert recovered[-1] >= last_published - 1200                      # ≤ ~1 s + one slice
