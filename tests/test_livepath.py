"""The daemon's low-latency path: exactly the complete, intact samples, at once."""

from __future__ import annotations

import math

import can

from daq import codec as C
from daq.livepath import LivePath
from pipeline.crank import crank_torque


def frames(codec: C.Codec, seq: int, crank: float = 30.0) -> list[can.Message]:
    enc = codec.encode("ENCODER", {"Seq": seq, "CrankAngle": crank, "PedalAngleR": 60.0,
                                   "PedalAngleL": 250.0})
    pr = codec.encode("PEDAL_R", {"Seq": seq, "ForceNormal": 300.0, "ForceTangential": 20.0})
    pl = codec.encode("PEDAL_L", {"Seq": seq, "ForceNormal": 40.0, "ForceTangential": -5.0,
                                  "Status": 1})
    return [can.Message(arbitration_id=i, data=d, is_extended_id=False)
            for i, d in ((C.ENCODER, enc), (C.PEDAL_R, pr), (C.PEDAL_L, pl))]


def _feed(lp: LivePath, msgs: list[can.Message], t_rx: float) -> None:
    for m in msgs:
        lp.feed_one(m, t_rx)


def test_complete_samples_only_once_with_the_shared_physics():
    codec = C.load_codec()
    out: list[tuple[str, dict]] = []
    lp = LivePath(codec, 0.17, 10.0, (1.0, 2.0, 3.0, 4.0), 0.001,
                  lambda topic, d: out.append((topic, d)))
    f0, f1, f2, f3 = (frames(codec, s) for s in (65534, 65535, 0, 1))   # across the wrap
    _feed(lp, f0, 100.0)
    # Sample 1: the right pedal's frame is corrupted → never published here.
    bad = bytearray(f1[1].data)
    bad[2] ^= 0x40
    _feed(lp, [f1[0], can.Message(arbitration_id=C.PEDAL_R, data=bad), f1[2]], 100.001)
    # Sample 2: its frames interleaved with a duplicate of sample 0 and an unknown id.
    _feed(lp, [f2[0], f0[1], can.Message(arbitration_id=0x555, data=bytes(8)), f2[1]], 100.002)
    _feed(lp, [f2[2]], 100.0025)
    # Sample 3: wrong DLC on the encoder frame.
    _feed(lp, [can.Message(arbitration_id=C.ENCODER, data=f3[0].data[:7]), f3[1], f3[2]], 100.003)
    assert [t for t, _ in out] == ["crank/sample", "crank/sample"]
    (_, a), (_, b) = out
    assert a["seq"] == [0] and b["seq"] == [2]          # indices past the 16-bit wrap
    assert b["t"] == [0.002] and b["t_rx"] == 100.002  # the first frame's arrival
    e, r, left = (codec.decode(m.arbitration_id, m.data) for m in f2)   # as quantised
    want = crank_torque(r["ForceNormal"] - 1.0, r["ForceTangential"] - 2.0,
                        math.radians(e["PedalAngleR"]), left["ForceNormal"] - 3.0,
                        left["ForceTangential"] - 4.0, math.radians(e["PedalAngleL"]), 0.17)
    assert b["torque"][0] == float(want)
    assert abs(b["angle"][0] - (e["CrankAngle"] - 10.0)) < 1e-9   # TDC offset 10°
    assert b["flags"] == [8]                             # left pedal saturated
    assert lp.samples == 2
