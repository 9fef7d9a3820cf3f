"""kill -9 during a recording, then ``ergorig recover``: all but about the last second."""

from __future__ import annotations

import io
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
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel
from mcap.stream_reader import StreamReader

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
    recovered = [m["seq"] for m in mcap_channel(out, "/crank/sample")]
    assert recovered == list(range(recovered[0], recovered[-1] + 1))   # nothing invented
    assert recovered[-1] >= last_published - 1000          # the promise: at most 1 s lost


def _top_records(data: bytes) -> list[tuple[int, int, int]]:
    import struct

    pos, out = 8, []
    while pos + 9 <= len(data):
        op = data[pos]
        ln = struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((op, pos, ln))
        if op == 0x02:
            break
        pos += 9 + ln
    return out


def _channels_in(record: bytes) -> list[Channel]:
    """The channel records inside one top-level MCAP record (a chunk), read by mcap."""
    out = []
    try:
        for x in StreamReader(io.BytesIO(record), skip_magic=True, emit_chunks=False).records:
            if isinstance(x, Channel):
                out.append(x)
    except EndOfFile:
        pass                  # a chunk on its own has no footer after it
    return out


@pytest.fixture(scope="module")
def session_25s(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from rig.virtual import run_virtual_rig

    d = tmp_path_factory.mktemp("rec25")
    s = run_virtual_rig(25.0, d, realtime=False, overrides={"zenoh": {"enabled": False},
                                                            "recording": {"chunk_size": 65536}})
    return Path(s["mcap"])


def _count(path: Path) -> int:
    with open(path, "rb") as fh:
        return sum(1 for _ in make_reader(fh).iter_messages())


@pytest.mark.parametrize("where", ["payload", "length"])
def test_one_flipped_byte_loses_only_its_chunk(session_25s: Path, tmp_path: Path, where: str,
                                               capsys):
    """A byte flipped in the middle chunk's data (its CRC fails) or in its length
    field (the framing is lost): every intact chunk after it is recovered, and the
    loss is reported with the time span it held."""
    data = bytearray(session_25s.read_bytes())
    chunks = [r for r in _top_records(bytes(data)) if r[0] == 0x06]
    assert len(chunks) >= 8
    _op, pos, ln = chunks[len(chunks) // 2]
    at = pos + 9 + ln // 2 if where == "payload" else pos + 3
    data[at] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(bad), "-o", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    total = _count(session_25s)
    assert r["messages"] == _count(out)
    assert len(r["damaged"]) == 1 and r["damaged"][0]["offset"] == pos
    assert r["warnings"] and f"offset {pos}" in r["warnings"][0]
    # One chunk of many is lost, nothing else (was: everything after the flip): at most
    # the messages whose log times fall in that chunk's span.
    with open(session_25s, "rb") as fh:
        reader = make_reader(fh)
        summ = reader.get_summary()
        assert summ is not None
        ci = next(c for c in summ.chunk_indexes if c.chunk_start_offset == pos)
        held = sum(1 for _s, _c, m in reader.iter_messages(
            log_time_order=True, starting_at=ci.message_start_time,
            ending_at=ci.message_end_time))
    assert total - held <= r["messages"] < total
    assert held < total / 8
    assert r["span_s"] > 24.0
    if where == "payload":
        d = r["damaged"][0]
        # The lost chunk's log times, inside the recording's (how long a chunk spans
        # depends on the flush interval and on how loaded the machine was).
        assert r["first_log_time_ns"] <= d["from_ns"] < d["to_ns"] <= r["last_log_time_ns"]


def _per_channel(path: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    with open(path, "rb") as fh:
        for _s, c, _m in make_reader(fh).iter_messages():
            out[c.topic] = out.get(c.topic, 0) + 1
    return out


@pytest.mark.parametrize("chunk", [0, 1])
@pytest.mark.parametrize("finalised", [True, False])
def test_a_corrupt_first_chunk_loses_its_own_messages_not_its_channels(
        session_25s: Path, tmp_path: Path, capsys, chunk: int, finalised: bool):
    """Issue #40, item 7: chunk 0 or 1 holds channel records; it used to take
    18,986 of 20,000 /crank/sample messages, or all of /crank/residual, with it, and to
    say that −1.00–0.01 s was lost.  The channels come back from the summary (a
    finalised file) or from what their messages are (a killed one), and the loss said is
    the chunk's own span, from the recording's start."""
    data = bytearray(session_25s.read_bytes())
    recs = _top_records(bytes(data))
    chunks = [r for r in recs if r[0] == 0x06]
    _op, pos, ln = chunks[chunk]
    data[pos + 9 + ln // 2] ^= 0x5A
    if not finalised:                     # a killed session: no summary, no footer
        data = data[:chunks[-1][1] + 9 + chunks[-1][2]]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(bad), "-o", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    whole, got = _per_channel(session_25s), _per_channel(out)
    assert set(got) == set(whole)
    assert got["/crank/sample"] > 0.85 * whole["/crank/sample"]
    assert got["/crank/residual"] > 0.7 * whole["/crank/residual"]
    assert r["unidentified_messages"] == 0
    assert r["per_channel"] == got
    # Which channels the chunk declared depends on when each topic first wrote (the
    # machine's load): a killed file rebuilds them only if it held some.
    held = _channels_in(session_25s.read_bytes()[pos:pos + 9 + ln])
    assert (r["rebuilt_channels"] != []) is (not finalised and bool(held))
    (d,) = r["damaged"]
    assert d["offset"] == pos
    spans = [w for w in r["warnings"] if "s into the recording" in w]
    assert spans and "–" in spans[0] and "-" not in spans[0].split("log times ")[1]


def test_a_file_killed_before_its_first_chunk_keeps_its_metadata(session_25s: Path,
                                                                  tmp_path: Path, capsys):
    data = session_25s.read_bytes()
    first_chunk = next(pos for op, pos, _ in _top_records(data) if op == 0x06)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:first_chunk + 100])
    out = tmp_path / "meta.mcap"
    assert main(["recover", str(cut), "-o", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["messages"], r["metadata"], r["attachments"]) == (0, 1, 2)
    assert "never finalised" in r["stopped_because"] and r["damaged"] == []
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        assert [m.name for m in reader.iter_metadata()] == ["ergorig"]
        assert {a.name for a in reader.iter_attachments()} >= {"ergorig.dbc"}


def test_a_status_sits_beside_the_samples_it_was_published_with(session_25s: Path):
    """This session ran faster than real time, and its statuses were once stamped with
    the wall clock: seconds behind the samples.  A status at wall time 0.9 s sat in a
    chunk whose samples were at 9 s, and that chunk's time span held a third of the
    session.  A status is now stamped on the data's clock.  Its ``samples`` count says
    where: the newest sample was the one before it."""
    with open(session_25s, "rb") as fh:
        msgs = [(c.topic, m.log_time, m.data) for _s, c, m in
                make_reader(fh).iter_messages(topics=["/crank/sample", "/status"])]
    samples = sorted(lt for topic, lt, _ in msgs if topic == "/crank/sample")
    statuses = [(lt, json.loads(d)) for topic, lt, d in msgs if topic == "/status"]
    assert statuses
    for lt, st in statuses:
        if st["samples"]:
            newest = samples[min(st["samples"], len(samples)) - 1]
            assert abs(lt - newest) < 1e9, ((lt - samples[0]) / 1e9, st["samples"])
