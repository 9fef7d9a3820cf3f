"""Sequence counters that lie, and a bus that falls silent (docs/faults.md).

The rule (:mod:`daq.sequence`) alone, then the faults injected by a simulator
in its own process onto a bus server, with the daemon and an independent
Zenoh subscriber in theirs: the live ``crank/sample`` and the batched
``crank/angle`` must agree sample by sample, and no good sample may be lost.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from daq.assembler import ENC, PL, PR, SampleAssembler
from daq.sequence import NODE_NAMES, SeqClock
from rig.virtual import load_sim_config, write_virtual_calibration
from tests.helpers import Processes, until_samples, wait_port

DT = 0.001


def _feed_sample(c: SeqClock, k: int, seq: dict[int, int]) -> dict[int, list[int]]:
    """The three frames of sample ``k``, each node with its own counter value."""
    out: dict[int, list[int]] = {}
    for node in (ENC, PR, PL):
        out[node] = [a for a, _ in c.feed(node, seq.get(node, k) & 0xFFFF)]
    return out


def test_one_outlier_counter_does_not_move_the_clock():
    c = SeqClock(window=20)
    placed: dict[int, list[int]] = {ENC: [], PR: [], PL: []}
    for k in range(200):
        got = _feed_sample(c, k, {ENC: k + 500} if k == 100 else {})
        for node, idx in got.items():
            placed[node].extend(idx)
    assert placed[PR] == placed[PL] == list(range(200))
    assert placed[ENC] == [k for k in range(200) if k != 100]      # refused, not moved
    assert c.outliers == 1 and c.realigned["encoder"] == 0
    assert [e.kind for e in c.events] == ["seq_outlier"]
    assert c.events[0].info == {"node": "encoder", "seq": [600], "expected_seq": 100}


def test_a_node_that_restarts_at_zero_is_reindexed_within_a_few_frames():
    c = SeqClock(window=20)
    placed: dict[int, list[int]] = {ENC: [], PR: [], PL: []}
    for k in range(12_000, 12_400):
        seq = {PR: k - 12_200} if k >= 12_200 else {}
        for node, idx in _feed_sample(c, k, seq).items():
            placed[node].extend(idx)
    assert placed[PR] == placed[ENC] == list(range(12_000, 12_400))   # nothing lost
    assert c.realigned == {"encoder": 0, "pedal_r": 1, "pedal_l": 0} and c.outliers == 0
    ev = c.events[0]
    assert ev.kind == "seq_realigned" and ev.info["node"] == "pedal_r"
    assert ev.info["reason"] == "counter reset" and ev.info["index_shift"] == 12_200


def test_every_node_restarting_together_carries_on_after_the_last_sample():
    c = SeqClock(window=20)
    placed = []
    for k in range(300):
        seq = {n: k - 150 for n in (ENC, PR, PL)} if k >= 150 else {}
        placed.append(_feed_sample(c, k, seq))
    idx = [i for p in placed for i in p[ENC]]
    assert idx == list(range(300)) and sum(c.realigned.values()) == 3


def test_every_node_jumping_together_is_a_gap_not_a_resync():
    c = SeqClock(window=20)
    got = []
    for k in [*range(100), *range(2100, 2200)]:
        got.append(_feed_sample(c, k, {})[PL])
    assert [i for g in got for i in g] == [*range(100), *range(2100, 2200)]
    assert c.outliers == 0 and sum(c.realigned.values()) == 0 and not c.events


@pytest.mark.parametrize("node", [ENC, PR, PL])
def test_a_node_that_jumped_alone_lands_on_its_own_samples(node: int):
    """Whichever node comes first on the bus, it lands on the samples the others are
    at (no one-sample slip), and its held frames are not lost."""
    c = SeqClock(window=20)
    placed: dict[int, list[int]] = {ENC: [], PR: [], PL: []}
    for k in range(400):
        for n_, idx in _feed_sample(c, k, {node: k + 7000} if k >= 200 else {}).items():
            placed[n_].extend(idx)
    assert placed[node] == list(range(400)) and c.realigned[NODE_NAMES[node]] == 1


def test_the_assembler_and_the_live_path_agree_frame_for_frame():
    """The slice path (vector and frame-by-frame steps) and the live path's frames,
    through one rule: the same indices for a reset, outliers and a gap."""
    rng = np.random.default_rng(3)
    n = 4000
    seq = {ENC: np.arange(n), PR: np.arange(n), PL: np.arange(n)}
    seq[ENC][rng.choice(2900, 6, replace=False)] += 500        # outliers
    seq[PR][2000:] -= 2000                                     # pedal_r power-cycles
    keep = np.ones(n, bool)
    keep[3000:3400] = False                                    # a 0.4 s outage, every node
    ks = np.flatnonzero(keep)
    one = SeqClock(20)
    want: dict[int, list[int]] = {ENC: [], PR: [], PL: []}
    for k in ks.tolist():
        for node in (ENC, PR, PL):
            want[node].extend(a for a, _ in one.feed(node, int(seq[node][k]) & 0xFFFF))
    asm = SampleAssembler(window=20)
    got: dict[int, list[int]] = {ENC: [], PR: [], PL: []}
    names = ((ENC, "crank_deg"), (PR, "fn_r"), (PL, "fn_l"))

    def collect(s) -> None:
        for node, name in names:
            got[node].extend(s.index[np.isfinite(s.values[name])].tolist())

    for sl in np.array_split(ks, 53):
        parts = [(node, seq[node][sl] & 0xFFFF, (sl.astype(float), sl * 0.0, sl * 0.0),
                  sl * DT, np.arange(len(sl)) * 3 + j) for j, node in enumerate((ENC, PR, PL))]
        asm.add_frames(parts)
        collect(asm.pop_ready())
    collect(asm.pop_ready(force=True))
    for node in (ENC, PR, PL):
        assert sorted(want[node]) == got[node], node
    assert asm.seq.outliers == one.outliers == 6
    assert asm.seq.realigned == one.realigned == {"encoder": 0, "pedal_r": 1, "pedal_l": 0}
    assert want[PR] == ks.tolist()                               # nothing lost to the reset


def test_a_late_frame_of_the_old_sequence_does_not_spoil_a_new_one():
    """After an outage, a frame held back from before it (a reorder) arrives among
    the first new frames: it is late, and the new sequence is still confirmed."""
    c = SeqClock(window=20)
    placed = []
    for k in range(100):
        placed += [a for a, _ in c.feed(PR, k)]
    for seq in (2100, 98, 2101, 2102, 2103):
        placed += [a for a, _ in c.feed(PR, seq)]
    assert placed[-4:] == [2100, 2101, 2102, 2103] and 98 in placed[100:]
    assert c.outliers == 0


def test_an_outlier_among_a_new_sequences_first_frames_is_the_only_loss():
    c = SeqClock(window=20)
    placed = []
    for k in range(100):
        placed += [a for a, _ in c.feed(ENC, k)]
    for seq in (2100, 2101 + 18_667, 2102, 2103):
        placed += [a for a, _ in c.feed(ENC, seq & 0xFFFF)]
    assert placed[100:] == [2100, 2102, 2103] and c.outliers == 1


class _StallingBus(can.BusABC):
    """A bus whose sender stalls once, as a process on a loaded machine does: the
    simulator falls behind its schedule just before an outage."""

    def __init__(self, stall_at: int, stall_s: float):
        super().__init__(channel="stall")
        self.stall_at, self.stall_s, self.sent = stall_at, stall_s, []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if len(self.sent) == self.stall_at:
            time.sleep(self.stall_s)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_an_outage_is_a_silence_of_its_length_after_the_simulator_fell_behind():
    """A real-time simulator 0.6 s behind at a 0.5 s outage sends the frames after it
    no sooner than 0.5 s later: the daemon sees a silence as long as the samples lost,
    and counts one outage, not a clock jump."""
    from daq import codec as C
    from sim_hw.rig import VirtualRig
    from sim_hw.runner import SimRunner

    sim = load_sim_config(None, {"faults": {"outages": [{"at_s": 1.0, "duration_s": 0.5}]}})
    bus = _StallingBus(stall_at=3 * 800, stall_s=0.6)     # at sample 800 of 2,000
    rig = VirtualRig(sim, keep_truth=False)
    r = SimRunner(rig, bus, realtime=True, duration_s=2.0)
    r.run()
    assert r.error is None and r.outages == 1
    enc = [(m.timestamp, rig.codec.decode(C.ENCODER, bytes(m.data))["Seq"]) for m in bus.sent
           if m.arbitration_id == C.ENCODER]
    ts, seq = np.array([e[0] for e in enc]), np.array([e[1] for e in enc])
    j = int(np.argmax(np.diff(seq)))
    assert seq[j + 1] - seq[j] == 501
    gap_samples = (ts[j + 1] - ts[j]) / 1e-3
    # No shorter than it held.  How much longer is the machine's wake-up latency (the
    # frames are stamped as they go out, as a user-space adapter stamps them): a
    # wall-time bound, so not asserted here (the daemon's decode allows OUTAGE_SLACK).
    assert gap_samples >= 500


def test_a_gated_simulator_goes_on_when_its_consumer_lost_what_was_sent():
    """The calibration's virtual rig is gated on what the wizard has received.  A wizard
    that subscribed after the first 2,000 samples were published never saw one, and
    both waited for the other (a reproduce run hung for 30 minutes).  The simulator now
    goes on a block at a time while the gate stands still, and finishes."""
    from sim_hw.rig import VirtualRig
    from sim_hw.runner import GATE_LEAD, SimRunner

    bus = _StallingBus(stall_at=-1, stall_s=0.0)
    r = SimRunner(VirtualRig(load_sim_config(None), keep_truth=False), bus, realtime=False,
                  duration_s=(GATE_LEAD + 60) / 1000, block=20, gate=lambda: -1)
    r.run()
    assert r.error is None
    assert len(bus.sent) >= 3 * (GATE_LEAD + 60)     # every sample's three frames, at least


# Written against zenoh's own API only, as another lab tool would be.
SUBSCRIBER = textwrap.dedent("""
    import json, sys, zenoh
    ep, rig = sys.argv[1], sys.argv[2]
    conf = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": [ep]},
        "scouting": {"multicast": {"enabled": False}}}))
    live, batch, events = {}, {}, []
    def cb(s):
        topic = str(s.key_expr).split("/", 2)[2]
        d = json.loads(s.payload.to_bytes())
        if topic == "crank/sample":
            for k, v, f in zip(d["seq"], d["angle"], d["flags"]):
                live[k] = (v, f)
        elif topic == "crank/angle":
            for k, v, f in zip(d["seq"], d["value"], d["flags"]):
                batch[k] = (v, f)
        elif "event" in d:
            events.append(d["event"])
        else:
            print("samples", d["samples"], flush=True)
    with zenoh.open(conf) as s:
        subs = [s.declare_subscriber(f"ergorig/{rig}/" + t, cb)
                for t in ("crank/sample", "crank/angle", "status")]
        sys.stdin.read()   # until the test closes our stdin
        for sub in subs:
            sub.undeclare()
    print(json.dumps({"live": live, "batch": batch, "events": events}), flush=True)
""")
ERGORIG = [sys.executable, "-m", "ergorig.main"]


@pytest.mark.slow
@pytest.mark.crossprocess
@pytest.mark.timeout(300)
def test_lying_counters_and_an_outage_from_another_process(tmp_path: Path, free_port: int):
    """Encoder glitches (#17 item 1), extended-id spoofs of 0x100 (2), a jumped
    counter (3), a node reset (4) and a 1 s outage (5), injected by a simulator in
    its own process: nothing good lost, nothing unflagged that is bad, the live and
    batch streams agree, and the raw frames' log times keep the gap."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        bus_port = int(s.getsockname()[1])
    ep, ws = f"tcp/127.0.0.1:{free_port}", f"ws://127.0.0.1:{bus_port}/"
    cal = write_virtual_calibration(load_sim_config(None), "seqrig", tmp_path)
    rig_yaml = tmp_path / "rig.yaml"
    rig_yaml.write_text(yaml.safe_dump({
        "rig_id": "seqrig", "bus": {"interface": "remote", "channel": ws},
        "zenoh": {"listen": [ep]}, "recording": {"directory": str(tmp_path / "rec")},
        "calibration": {"file": str(cal)}}))
    sim_yaml = tmp_path / "sim.yaml"
    sim_yaml.write_text(yaml.safe_dump({
        "rig_id": "seqrig", "bus": {"interface": "remote", "channel": ws},
        "faults": {"seed": 5, "outages": [{"at_s": 4.0, "duration_s": 1.0}], "inject": [
            {"kind": "seq_jump", "node": "encoder", "probability": 0.001, "seq_offset": 500},
            {"kind": "seq_reset", "node": "pedal_r", "at_s": 2.5},
            {"kind": "encoder_glitch", "probability": 0.002},
            {"kind": "extended_spoof", "probability": 0.002}]}}))
    with Processes(tmp_path) as procs:
        start = procs.start
        start([*ERGORIG, "bus-server", "--port", str(bus_port)])
        wait_port(bus_port)
        daemon = start([*ERGORIG, "daq", "run", "--config", str(rig_yaml), "--json"])
        wait_port(free_port)
        sub = start([sys.executable, "-c", SUBSCRIBER, ep, "seqrig"], stdin=subprocess.PIPE)
        # Readiness: the daemon's first status reached the subscriber.
        assert sub.stdout is not None and sub.stdout.readline().startswith("samples")
        sim = start([*ERGORIG, "sim", "run", "--sim-config", str(sim_yaml), "--duration", "7",
                     "--json"])
        sim_out, sim_err = sim.communicate()
        assert sim.returncode == 0, sim_err
        until_samples(sub, 6998)    # readiness: the daemon's status says it has every sample
        daemon.send_signal(signal.SIGTERM)
        d_out, d_err = daemon.communicate()
        assert daemon.returncode == 0, d_err
        sub_out, _ = sub.communicate(input="")
    summary = json.loads(d_out)
    c = summary["counters"]
    jumped = json.loads(sim_out)["injected"]["seq_jump"]
    assert jumped >= 3
    injected = json.loads(sim_out)["injected"]
    assert c["extended_frames"] == injected["extended_spoof"] > 0
    assert c["encoder_glitches"] == injected["encoder_glitch"] > 0
    assert c["seq_outliers"] == jumped and c["seq_realigned"]["pedal_r"] == 1
    assert c["bus_outages"] == 1 and c["timestamp_jumps"] == 0 and c["late_frames"] == 0
    # Lost: the 1,000 silent samples and the outliers' samples, nothing else.
    assert c["dropped_samples"] == 1000
    assert c["incomplete_samples"] == jumped
    got = json.loads(sub_out.strip().splitlines()[-1])
    kinds = [e["event"] for e in got["events"]]
    assert kinds.count("seq_outlier") == jumped and kinds.count("bus_outage") == 1
    assert [e["node"] for e in got["events"] if e["event"] == "seq_realigned"] == ["pedal_r"]
    live = {int(k): v for k, v in got["live"].items()}
    batch = {int(k): v for k, v in got["batch"].items()}
    assert len(live) > 5500
    glitched = 0
    for k, (angle, flags) in live.items():
        b_angle, b_flags = batch[k]
        assert flags == b_flags, k                      # flagged alike on both paths
        if flags:
            assert flags == 16 and angle is None and b_angle is None, k   # a glitch, nulled
            glitched += 1
        else:
            assert abs(b_angle - angle) < 1e-6, k       # the genuine reading, not a spoof
    assert glitched >= injected["encoder_glitch"] - 3
    # After the reset the live path went on at the session's index, not a stale one.
    assert max(live) > 6900 and all(0 <= k < 7000 for k in live)
    # The raw frames' log times keep the outage, on the derived channels' clock.
    mcap = Path(summary["mcap"])
    with open(mcap, "rb") as fh:
        times: dict[str, list[int]] = {"/can/frames": [], "/crank/sample": []}
        for _s, ch, m in make_reader(fh).iter_messages(topics=list(times)):
            times[ch.topic].append(m.log_time)
    fr = np.diff(np.array(times["/can/frames"])) / 1e9
    assert fr.max() == pytest.approx(1.0, abs=0.15)
    # Where the gap sits against the derived channels' sample clock is not asserted:
    # raw frames are stamped on arrival from another process, and how far their
    # arrival trails the sample clock is a timing figure of the machine (0.57 s
    # once on an unloaded 2-core run, 0.71 s loaded).
