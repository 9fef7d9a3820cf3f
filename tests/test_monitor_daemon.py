"""``--monitor``: the daemon hosts the model monitor in a worker process of its own,
publishes its cycles and events (signed, as all its data) on ``model/mismatch`` and
``model/events``, records them, says each event on the terminal, and ``analyze`` and
``discover`` on the recording list them."""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from contract.signing import Verifier
from daq.config import ZenohConfig
from daq.datakey import client_key
from daq.publisher import zenoh_config
from ergorig.main import main
from pipeline.mcap_file import messages
from pipeline.recording import read_model_events
from tests.helpers import wait_port

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Monitored:
    """What one virtual-rig session with ``--monitor`` gave: its summary, every
    message on ``ergorig/virtual/model/**`` with its signature check, and what the
    daemon said on its terminal."""
    summary: dict
    got: list[tuple[str, dict, str | None]]
    said: list[str]


@pytest.fixture(scope="module")
def monitored(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Monitored]:
    """One session, shared by the fast test and the second tier's discover check: 27 s
    of the road drive against the compliant nominal, the chain loosened at 18 s."""
    from rig.session import free_loopback_port
    from rig.virtual import run_virtual_rig

    tmp_path = tmp_path_factory.mktemp("monitored")
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    got: list[tuple[str, dict, str | None]] = []
    lock = threading.Lock()
    result: dict = {}
    said: list[str] = []

    class Said(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            said.append(record.getMessage())

    handler = Said(level=logging.INFO)
    log = logging.getLogger("daq.monitorpart")
    log.addHandler(handler)

    def run() -> None:
        result.update(run_virtual_rig(
            27.0, tmp_path, config=str(ROOT / "deploy/config/virtual-compliant.yaml"),
            zenoh_listen=[ep], realtime=False,
            # No wall-time bound on the worker's last diagnosis (niced, beside busy loops).
            overrides={"monitor": {"enabled": True, "reference_cycles": 10, "finish_s": 3600}},
            sim_overrides={"preset": "road",
                           "changes": [{"at_s": 18.0, "set": {"drive.K_Eff": 2000.0}}]}))

    th = threading.Thread(target=run)
    th.start()
    try:
        wait_port(port, th.is_alive)            # readiness: the daemon's endpoint listens
        verifier = Verifier(client_key(None, "virtual", ep))

        def on_sample(s: zenoh.Sample) -> None:
            payload = s.payload.to_bytes()
            why = verifier.check(str(s.key_expr), payload,
                                 s.attachment.to_bytes() if s.attachment is not None else None)
            with lock:
                got.append((str(s.key_expr), json.loads(payload), why))

        with zenoh.open(zenoh_config(ZenohConfig(mode="client", listen=[], connect=[ep]))) as zs:
            sub = zs.declare_subscriber("ergorig/virtual/model/**", on_sample)
            th.join()
            sub.undeclare()
    finally:
        th.join()
        log.removeHandler(handler)
    with lock:
        yield Monitored(result, list(got), said)


def test_the_daemon_publishes_records_and_says_what_its_monitor_found(
        monitored: Monitored, capsys):
    s = monitored.summary
    # The summary and the terminal: one event, then its diagnosis, the chain named.
    kinds = [e["kind"] for e in s["model_events"]]
    assert kinds == ["mismatch", "diagnosis"], kinds
    d = s["model_events"][1]
    assert d["verdict"] == "identified" and d["effect"] == "drivetrain_compliance", d
    assert d["params"]["K_Eff"] == pytest.approx(2000.0, rel=0.10)
    assert s["monitor"]["dropped_samples"] == 0 and s["monitor"]["cycles"] >= 20
    # The chain stays loose to the end: out of its model, though a diagnosis came last.
    assert s["monitor"]["out_of_model"] is True and s["monitor"]["events"] == 1
    said = monitored.said
    assert len(said) == 2 and "chain's stiffness changed" in said[1], said
    # On Zenoh, every message signed by the daemon.
    got = monitored.got
    events = [o for k, o, _ in got if k.endswith("model/events")]
    assert all(why is None for _, _, why in got), [w for *_, w in got if w]
    assert [e["kind"] for e in events] == kinds
    assert sum(k.endswith("model/mismatch") for k, _, _ in got) >= 15
    # In the recording, and listed by analyze.
    rec = s["mcap"]
    assert read_model_events(rec) == json.loads(json.dumps(s["model_events"]))
    cycles = [m for _, _, m in messages(rec, ["/model/mismatch"])]
    assert len(cycles) == s["monitor"]["cycles"] and cycles[-1]["above"] in (True, False)
    capsys.readouterr()
    assert main(["analyze", rec]) == 0
    assert "model monitor, t = 24" in capsys.readouterr().out


@pytest.mark.slow
def test_discover_on_a_monitored_recording_lists_its_events(monitored: Monitored, capsys):
    """The whole discovery (about 10 s) on the same recording, in the second tier."""
    kinds = [e["kind"] for e in monitored.summary["model_events"]]
    assert main(["discover", monitored.summary["mcap"], "--json"]) == 0
    assert [e["kind"] for e in json.loads(capsys.readouterr().out)["model_events"]] == kinds


def test_a_slice_the_worker_never_got_is_flagged_samples_not_a_jump():
    """The daemon drops a slice its full queue cannot take; the worker puts that slice's
    samples back on the clock as flagged ones, so the crank does not seem to jump a
    second ahead, and no event is raised for it."""
    import queue

    import numpy as np

    from daq.monitorpart import _judge_all
    from pipeline.monitor import ModelMonitor, MonitorSettings
    from tests.test_monitor_core import ROAD, _ride

    t, angle, torque, t_eff = _ride(45.0)
    idx = np.arange(len(t))
    settings = MonitorSettings()
    inq: queue.Queue = queue.Queue()
    outq: queue.Queue = queue.Queue()
    inq.put(("pot", idx[::10], t_eff[::10]))
    for i in range(0, len(t), 100):
        if 30_000 <= i < 31_000:
            continue                    # a second of slices that never reached the worker
        sl = slice(i, i + 100)
        inq.put(("s", idx[sl], t[sl], angle[sl], torque[sl], np.ones(len(t[sl]), bool)))
    inq.put(None)
    _judge_all(ModelMonitor(ROAD, 0.001, settings), settings, inq, outq)
    got = [outq.get() for _ in range(outq.qsize())]
    assert not [o for k, o in got if k == "event"], got
    cycles = [o for k, o in got if k == "cycle"]
    assert len(cycles) >= 38                         # cycles through the gap are skipped
    assert max(c["t_end"] for c in cycles) > 43.0
