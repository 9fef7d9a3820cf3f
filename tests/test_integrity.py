"""Integrity, round two (issue #40): every number a calibration holds is finite and in
range, configurations nested absurdly deep are named, a killed calibration write
leaves nothing behind the next run, a file is not a recordings directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from calibration.files import load_calibration
from calibration.wizard import clean_stale_writes
from contract.config import read_yaml
from contract.errors import CalibrationError, ConfigError, RecordingError
from ergorig.main import main

GOOD = {"schema_version": 1, "rig_id": "virtual", "date": "2026-12-24T00:00:00+00:00",
        "operator": "test",
        "pot": {"form": "quadratic", "coefficients": [1.5, 8.0, 0.4], "valid_range_V": [0, 6]},
        "tare": {"offsets_N": [0.0, 0.0, 0.0, 0.0]}}


def _with(path: Path, section: str, key: str, value) -> Path:
    doc = yaml.safe_load(yaml.safe_dump(GOOD))
    doc[section][key] = value
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


@pytest.mark.parametrize("section,key,value,field", [
    ("tare", "offsets_N", [float("nan"), 0.0, 0.0, 0.0], "tare.offsets_N.0"),
    ("tare", "offsets_N", [0.0, 1e6, 0.0, 0.0], "tare.offsets_N.1"),
    ("pot", "coefficients", [1.5, float("nan"), 0.4], "pot.coefficients.1"),
    ("pot", "coefficients", [1.5, 8.0, 1e308], "pot.coefficients.2"),
    ("pot", "coefficients", [float("inf"), 8.0, 0.4], "pot.coefficients.0"),
])
def test_a_calibration_number_that_is_not_finite_or_in_range_is_refused_at_load(
        tmp_path: Path, section, key, value, field):
    p = _with(tmp_path / "cal.yaml", section, key, value)
    with pytest.raises(CalibrationError) as e:
        load_calibration(p, require_pot=False)
    assert str(p) in str(e.value) and field in str(e.value)


def test_plan_ergometer_refuses_a_nan_calibration(tmp_path: Path, capsys):
    cal = _with(tmp_path / "cal.yaml", "pot", "coefficients", [1.5, float("nan"), 0.4])
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"calibration": {"file": str(cal)}}), encoding="utf-8")
    code = main(["plan", "ergometer", "--config", str(rig), "--gear", "52/17", "--cadence", "60"])
    assert code == 2
    assert "pot.coefficients.1" in capsys.readouterr().err


def test_a_nan_in_any_typed_config_is_refused(tmp_path: Path):
    from contract.config import load_config
    from rig.config import RigConfig

    p = tmp_path / "rig.yaml"
    p.write_text("drive:\n  I_Eff: .nan\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"drive\.I_Eff"):
        load_config(RigConfig, str(p))


def test_yaml_nested_thousands_deep_is_named_not_a_traceback(tmp_path: Path):
    p = tmp_path / "deep.yaml"
    p.write_text("a: " + "[" * 5000 + "]" * 5000 + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="nested too deeply") as e:
        read_yaml(p)
    assert str(p) in str(e.value)
    with pytest.raises(CalibrationError, match="nested") as e2:
        load_calibration(p, require_pot=False)
    assert str(p) in str(e2.value)


def test_what_a_killed_calibration_write_left_is_removed_at_the_next_run(tmp_path: Path):
    target = tmp_path / "calibration-virtual.yaml"
    # A writer killed mid-write (its process is gone), and one still writing (this one).
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    left = tmp_path / f".{target.name}.{dead.stdout.strip()}.abc123.tmp"
    left.write_text("half a file")
    live = tmp_path / f".{target.name}.{os.getpid()}.def456.tmp"
    live.write_text("being written")
    other = tmp_path / ".another.yaml.1.x.tmp"
    other.write_text("not ours")
    assert clean_stale_writes(target) == [left]
    assert not left.exists() and live.exists() and other.exists()


def test_a_file_given_as_the_recordings_directory_is_named_as_such(tmp_path: Path):
    from daq.recorder import Recorder

    f = tmp_path / "hostname"
    f.write_text("not a directory")
    with pytest.raises(RecordingError, match="is not a directory"):
        Recorder(f / "rig_20261224.mcap", {}, {})


INJECTOR = """
import can, sys, time
bus = can.Bus(interface="remote", channel=sys.argv[1])
now = time.time()
try:
    # Four frames stamped as no adapter can stamp, between the simulator's frames...
    for ts in (float("inf"), 1e18, now + 3600.0, -1e9):
        bus.send(can.Message(timestamp=ts, arbitration_id=0x7F0, data=b"\\x01\\x02",
                             is_extended_id=False))
        time.sleep(0.2)
    # ...then a second sender's storm, on a clock 32.7 h ahead.
    for i in range(2000):
        bus.send(can.Message(timestamp=now + 117720.0 + i * 1e-3, arbitration_id=0x7F1,
                             data=bytes(8), is_extended_id=False))
    print("sent", flush=True)
finally:
    bus.shutdown()
"""


@pytest.mark.slow
@pytest.mark.crossprocess
@pytest.mark.timeout(300)
def test_bad_stamps_from_another_sender_move_no_log_time_and_stop_no_recording(
        tmp_path: Path, free_port: int):
    """Items 4–6: frames stamped +inf, 1e18, an hour ahead and −1e9, and a storm of
    2,000 frames on a clock 32.7 h ahead, sent by a second process on the bus.  The
    recording keeps going (no error), no outage is invented, the bad stamps are
    counted, and every status, event and raw frame sits on the samples' clock."""
    import json
    import signal
    import socket
    import time

    from pipeline.mcap_file import raw_messages
    from rig.virtual import load_sim_config, write_virtual_calibration
    from tests.helpers import Processes, client_when_listening, wait_port

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        bus_port = int(s.getsockname()[1])
    ws = f"ws://127.0.0.1:{bus_port}/"
    cal = write_virtual_calibration(load_sim_config(None), "tsrig", tmp_path)
    rig_yaml = tmp_path / "rig.yaml"
    rig_yaml.write_text(yaml.safe_dump({
        "rig_id": "tsrig", "bus": {"interface": "remote", "channel": ws},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port}"]},
        "recording": {"directory": str(tmp_path / "rec")}, "calibration": {"file": str(cal)}}))
    sim_yaml = tmp_path / "sim.yaml"
    sim_yaml.write_text(yaml.safe_dump({"rig_id": "tsrig",
                                        "bus": {"interface": "remote", "channel": ws}}))
    ergorig = [sys.executable, "-m", "ergorig.main"]
    with Processes(tmp_path) as procs:
        procs.start([*ergorig, "bus-server", "--port", str(bus_port)])
        wait_port(bus_port)
        daemon = procs.start([*ergorig, "daq", "run", "--config", str(rig_yaml), "--json"])
        wait_port(free_port)
        sim = procs.start([*ergorig, "sim", "run", "--sim-config", str(sim_yaml), "--duration",
                           "6", "--json"])
        # Readiness: the daemon is acquiring the simulator's samples (the second sender
        # comes during a session, as on a rig's bus).
        with client_when_listening(f"tcp/127.0.0.1:{free_port}") as zs:
            got: list[int] = []
            sub = zs.declare_subscriber("ergorig/tsrig/status", lambda s: got.append(
                json.loads(s.payload.to_bytes()).get("samples", 0)))
            while not got or max(got) < 500:
                assert sim.poll() is None, "the simulator ended first"
                time.sleep(0.05)
            sub.undeclare()
        inj = procs.start([sys.executable, "-c", INJECTOR, ws])
        inj_out, inj_err = inj.communicate()
        assert inj.returncode == 0 and "sent" in inj_out, inj_err
        _, sim_err = sim.communicate()
        assert sim.returncode == 0, sim_err
        daemon.send_signal(signal.SIGTERM)
        d_out, d_err = daemon.communicate()
        assert daemon.returncode == 0, d_err
    summary = json.loads(d_out)
    c = summary["counters"]
    assert c["recording"]["error"] is None
    # No outage invented by a bad stamp: one is counted only where the simulator's
    # encoder counter says its frames really stopped (a loaded machine's bus server or
    # simulator can stall), for as long as a stall lasts, never the hour, 1e18 s or
    # 32.7 h the injected stamps claim.
    outages = [json.loads(m.data) for _s, ch, m in raw_messages(summary["mcap"])
               if ch.topic == "/events" and b"bus_outage" in m.data]
    assert c["bus_outages"] == len(outages)
    for o in outages:
        assert 0 < o["duration_s"] < 5 and o["samples"] >= 1, o
    assert c["bad_timestamps"] >= 4
    assert c["samples"] > 3000
    span: dict[str, list[int]] = {}
    for _s, ch, m in raw_messages(summary["mcap"]):
        span.setdefault(ch.topic, []).append(m.log_time)
    lo, hi = min(span["/crank/sample"]), max(span["/crank/sample"])
    assert span.get("/status") and span.get("/can/frames")
    for topic in ("/status", "/events", "/can/frames"):
        times = span.get(topic, [lo])       # no event at all: none invented
        # Ahead of the samples by no more than a status interval; behind them only by
        # the statuses the daemon logged before the simulator's first frame (on a
        # loaded machine its start can take seconds), never by the −1e9 s stamp.
        assert lo - 60e9 <= min(times) and max(times) <= hi + 2e9, (
            topic, (min(times) - lo) / 1e9, (max(times) - hi) / 1e9)


def test_a_recorder_that_cannot_write_stops_loudly_never_silently(tmp_path: Path,
                                                                   monkeypatch, caplog):
    """A write that raises what no handler expected (OverflowError killed the thread
    once, and the recording stopped while its error stayed null): the recording stops
    with its reason, says so in the log, and the run exits 3."""
    from daq import recorder as rec_mod
    from rig.virtual import run_virtual_rig

    real = rec_mod.Recorder._write
    calls = {"n": 0}

    def flaky(self, item):
        calls["n"] += 1
        if calls["n"] == 10:
            raise OverflowError("can't convert negative int to unsigned")
        return real(self, item)

    monkeypatch.setattr(rec_mod.Recorder, "_write", flaky)
    summary = run_virtual_rig(4.0, tmp_path, realtime=False,
                              overrides={"zenoh": {"enabled": False}})
    err = summary["counters"]["recording"]["error"]
    assert err is not None and "OverflowError" in err
    assert summary["exit_code"] == 3
    assert any("OverflowError" in r.getMessage() for r in caplog.records)


@pytest.mark.crossprocess
@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", [pytest.param("discover", marks=pytest.mark.slow), "virtual-rig"])
def test_ctrl_c_pressed_again_and_again_still_exits_130(tmp_path: Path, free_port: int,
                                                        command: str):
    """A second Ctrl-C while the command wound down (threads, Zenoh, a pool) ended it
    by the signal itself: exit -2, not the documented 130."""
    import signal
    import time

    from tests.helpers import Processes, wait_port

    args = (["discover", "--demo"] if command == "discover" else
            ["virtual-rig", "--duration", "60", "--no-progress", "--out", str(tmp_path),
             "--zenoh-listen", f"tcp/127.0.0.1:{free_port}"])
    with Processes(tmp_path) as procs:
        p = procs.start([sys.executable, "-m", "ergorig.main", *args])
        assert p.stderr is not None
        if command == "discover":      # readiness: its first progress line
            assert p.stderr.readline(), "the command ended before it began"
        else:                          # readiness: the daemon listens
            wait_port(free_port, lambda: p.poll() is None)
        for _ in range(4):
            p.send_signal(signal.SIGINT)
            time.sleep(0.03)
        p.communicate()
        assert p.returncode == 130


@pytest.mark.parametrize("where", ["inside", "last of its slice", "first of its slice"])
def test_a_lone_bad_stamp_is_one_bad_stamp_wherever_it_falls(where: str):
    """The lone-frame rule needs both neighbours: one that ends its slice meets its next
    in the next slice, and is counted there as a bad stamp, not as two clock jumps."""
    import can

    from daq import codec as C
    from daq.clock import LogClock
    from daq.decode import FrameDecoder
    from rig.virtual import load_sim_config
    from sim_hw.rig import VirtualRig

    rig = VirtualRig(load_sim_config(None), keep_truth=False)
    a, b = rig.step_block(100, t_wall0=1000.0), rig.step_block(100)
    b = [can.Message(timestamp=m.timestamp + 1000.0 - 0.1, arbitration_id=m.arbitration_id,
                     data=m.data, is_extended_id=False) for m in b]
    odd = can.Message(timestamp=1000.0 + 3600.0, arbitration_id=0x7F0, data=b"\x01",
                      is_extended_id=False)
    if where == "inside":
        a.insert(50, odd)
    elif where == "last of its slice":
        a.append(odd)
    else:
        b.insert(0, odd)
    dec = FrameDecoder(C.load_codec(), 0.001, LogClock())
    dec.decode(a)
    dec.decode(b)
    assert dec.n.bad_timestamps == 1 and dec.n.timestamp_jumps == 0
    assert dec.n.bus_outages == 0
