"""One validation on both paths: a glitched encoder reading is nulled and flagged
on ``crank/sample`` exactly as on ``crank/angle``."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.streams import FLAG_ENC_GLITCH
from daq.validate import EncoderGlitches
from tests.helpers import client_when_listening


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 3), st.floats(0, 359.99),
                          st.booleans(), st.booleans()), min_size=1, max_size=300))
def test_the_batch_and_the_one_sample_rule_agree(steps):
    """The slice path's vector form and the live path's per-sample form decide
    every reading alike, whatever the jumps, gaps and missing readings."""
    index, deg, a = [], [], 0.0
    i = 0
    for gap, target, jump, missing in steps:
        i += gap
        a = target if jump else (a + 0.36 * gap) % 360.0
        index.append(i)
        deg.append(np.nan if missing else a)
    idx, d = np.array(index), np.array(deg)
    one = EncoderGlitches()
    expected = np.array([one.is_glitch(int(k), float(x)) for k, x in zip(idx, d, strict=True)])
    batch = EncoderGlitches()
    got = np.zeros(len(d), dtype=bool)
    for lo in range(0, len(d), 37):            # in slices, as the slice thread sees them
        sl = slice(lo, lo + 37)
        dd = d[sl].copy()
        got[sl] = batch.mark(idx[sl], dd)
        assert np.all(np.isnan(dd[got[sl]]))
    assert (got == expected).all() and batch.count == one.count


@pytest.mark.slow
def test_glitches_are_flagged_on_the_live_stream_too(tmp_path: Path, free_port: int):
    from rig.virtual import run_virtual_rig

    ep = f"tcp/127.0.0.1:{free_port}"
    streams: dict[str, dict[int, tuple[object, int]]] = {"crank/sample": {}, "crank/angle": {}}
    lock = threading.Lock()
    box: dict = {}

    def on(s: zenoh.Sample) -> None:
        topic = str(s.key_expr).split("/", 2)[2]
        d = json.loads(s.payload.to_bytes())
        vals = d["angle"] if topic == "crank/sample" else d["value"]
        with lock:
            for k, v, f in zip(d["seq"], vals, d["flags"], strict=True):
                streams[topic][k] = (v, f)

    def started(daemon, stop) -> None:
        box["session"] = client_when_listening(ep)
        box["subs"] = [box["session"].declare_subscriber(f"ergorig/virtual/{t}", on)
                       for t in streams]

    try:
        res = run_virtual_rig(
            20.0, tmp_path, zenoh_listen=[ep], realtime=True, started=started,
            sim_overrides={"faults": {"inject": [{"kind": "encoder_glitch",
                                                  "probability": 0.004}]}})
    finally:
        for sub in box.get("subs", []):
            sub.undeclare()
        if "session" in box:
            box["session"].close()
    live, batch = streams["crank/sample"], streams["crank/angle"]
    common = sorted(set(live) & set(batch))
    assert len(common) > 10_000
    glitched = [k for k in common if batch[k][1] & FLAG_ENC_GLITCH]
    assert len(glitched) >= 20 and res["counters"]["encoder_glitches"] >= len(glitched)
    for k in common:
        (lv, lf), (bv, bf) = live[k], batch[k]
        assert bool(lf & FLAG_ENC_GLITCH) == bool(bf & FLAG_ENC_GLITCH), k
        assert (lv is None) == (bv is None), k


def test_extended_remote_and_error_frames_are_never_data(tmp_path: Path):
    """An extended frame whose 29-bit id equals ENCODER's (0x100), sent before the
    genuine frame, does not win: it, a remote frame and an error frame are each
    counted on their own, on both paths."""
    import can

    from daq import codec as C
    from daq.livepath import LivePath
    from rig.config import RigConfig
    from rig.session import daemon_session
    from tests.helpers import mcap_channel
    from tests.test_livepath import frames

    codec = C.load_codec()
    msgs: list[can.Message] = []
    for k in range(300):
        f = frames(codec, k, crank=(k * 0.36) % 360)
        if k == 100:
            spoof = codec.encode("ENCODER", {"Seq": k, "CrankAngle": 200.0, "PedalAngleR": 60.0,
                                             "PedalAngleL": 250.0})
            msgs.append(can.Message(arbitration_id=C.ENCODER, data=spoof, is_extended_id=True))
            msgs.append(can.Message(arbitration_id=C.ENCODER, is_remote_frame=True, dlc=8,
                                    is_extended_id=False))
            msgs.append(can.Message(arbitration_id=C.ENCODER, is_error_frame=True))
        msgs.extend(f)
    for i, m in enumerate(msgs):
        m.timestamp = 1000.0 + i * 1e-4
    live: list[dict] = []
    lp = LivePath(codec, 0.17, 0.0, None, 0.001, lambda t, d: live.append(d))
    for m in msgs:
        lp.feed_one(m, 1000.0)
    cfg = RigConfig(zenoh={"enabled": False}, live_path=False,
                    recording={"directory": str(tmp_path)})
    with can.Bus(interface="virtual", channel="ext-test") as bus, \
            daemon_session(cfg, bus, None) as s:
        s.daemon.process(msgs)
        s.daemon.finish()
        summary = s.daemon.summary()
        path = s.recorder.path if s.recorder is not None else None
    assert path is not None
    c = summary["counters"]
    assert (c["extended_frames"], c["remote_frames"], c["error_frames"]) == (1, 1, 1)
    assert c["encoder_glitches"] == 0 and c["unknown_id"] == 0 and c["bad_dlc"] == 0
    angle = {m["seq"]: m["angle"] for m in mcap_channel(path, "/crank/sample")}
    assert abs(angle[100] - 36.0) < 0.05                  # the genuine reading won
    by_seq = {d["seq"][0]: d["angle"][0] for d in live}
    assert abs(by_seq[100] - 36.0) < 0.05 and len(by_seq) == 300
