"""One validation on both paths: a glitched encoder reading is nulled and flagged
on ``crank/sample`` exactly as on ``crank/angle``."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from daq.assembler import FLAG_ENC_GLITCH
from daq.config import ZenohConfig
from daq.publisher import zenoh_config
from daq.validate import EncoderGlitches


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


def test_glitches_are_flagged_on_the_live_stream_too(tmp_path: Path, free_port: int):
    from ergorig.virtual_rig import run_virtual_rig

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
        while "session" not in box:             # readiness: the daemon listens
            try:
                box["session"] = zenoh.open(zenoh_config(ZenohConfig(
                    mode="client", listen=[], connect=[ep])))
            except zenoh.ZError:
                time.sleep(0.05)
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
