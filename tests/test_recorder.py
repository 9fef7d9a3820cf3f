"""The recorder's row serialisation: exactly what per-row JSON would give, read back intact."""

from __future__ import annotations

import json

import numpy as np
import orjson
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from contract import cdr
from contract import streams as S
from daq.decode import payload_matrix as _payload_matrix
from daq.recorder import Recorder, json_rows
from daq.records import Columns

floats = st.floats(allow_nan=True, allow_infinity=False, width=64)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 40), data=st.data())
def test_rows_are_the_per_row_json(n, data):
    fields = {
        "seq": np.array(data.draw(st.lists(st.integers(-2**40, 2**40), min_size=n, max_size=n))),
        "t": np.array(data.draw(st.lists(floats, min_size=n, max_size=n))),
        "flags": np.array(data.draw(st.lists(st.integers(0, 255), min_size=n, max_size=n)),
                          dtype=np.uint8),
        "ok": np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n))),
    }
    lists = {k: v.tolist() for k, v in fields.items()}
    want = [orjson.dumps({k: c[i] for k, c in lists.items()}) for i in range(n)]
    assert json_rows(fields, n) == want


def test_non_numeric_columns_fall_back_row_by_row():
    rows = json_rows({"xy": np.array([[1, 2], [3, 4]]), "name": np.array(["a", "b"])}, 2)
    assert [json.loads(r) for r in rows] == [{"xy": [1, 2], "name": "a"},
                                             {"xy": [3, 4], "name": "b"}]


def test_columns_round_trip_through_the_file(tmp_path):
    path = tmp_path / "r.mcap"
    rec = Recorder(path, {"rig_id": "t"}, {})
    n = 250
    value = np.sin(np.arange(n) * 0.1)
    value[7] = np.nan                                  # a missing value is recorded as null
    t0 = 1_700_000_000_000_000_000
    rec.put(Columns("/crank/residual", t0 + np.arange(n) * 1_000_000,
                    {"seq": np.arange(n), "t": np.arange(n) * 0.001, "value": value,
                     "cycle": np.zeros(n, dtype=np.int64)}))
    rec.close()
    with open(path, "rb") as f:
        msgs = [(m.log_time, cdr.decode(sc, ch, m.data))
                for sc, ch, m in make_reader(f).iter_messages() if ch.topic == "/crank/residual"]
    assert [lt for lt, _ in msgs] == (t0 + np.arange(n) * 1_000_000).tolist()
    assert [d["seq"] for _, d in msgs] == list(range(n))
    assert msgs[7][1]["value"] is None
    got = np.array([np.nan if d["value"] is None else d["value"] for _, d in msgs])
    np.testing.assert_array_equal(got, value)        # bit-exact floats
    assert rec.messages == n


def test_per_sample_channels_are_ros2_cdr_that_foxgloves_decoder_reads(tmp_path):
    """/crank/sample is a ROS 2 message: Foxglove's own decoder (mcap-ros2-support)
    reads every field as ours does, NaN included."""
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / "s.mcap"
    rec = Recorder(path, {"rig_id": "t"}, {})
    n = 300
    rng = np.random.default_rng(3)
    cols: dict = {"seq": np.arange(n) + 2**40, "flags": rng.integers(0, 64, n),
                  "status_r": np.full(n, -1), "status_l": rng.integers(0, 4, n)}
    for f, t in S.CRANK_SAMPLE.cdr.fields:           # type: ignore[union-attr]
        if t == "float64":
            cols[f] = rng.normal(0, 100, n)
    cols["torque"][5] = np.nan
    rec.put(Columns(S.CRANK_SAMPLE.ch, np.arange(n) * 1_000_000, cols))
    rec.close()
    ours, theirs = [], []
    with open(path, "rb") as f:
        for sc, ch, m, dec in make_reader(f, decoder_factories=[DecoderFactory()]
                                          ).iter_decoded_messages(topics=[S.CRANK_SAMPLE.ch]):
            assert (ch.message_encoding, sc.encoding) == ("cdr", "ros2msg")
            ours.append(cdr.decode(sc, ch, m.data))
            theirs.append({k: getattr(dec, cdr.ros_name(k))
                           for k in S.CRANK_SAMPLE.cdr.names})  # type: ignore[union-attr]
    assert len(theirs) == n
    for o, t in zip(ours, theirs, strict=True):
        for k, v in t.items():
            assert (o[k] is None and np.isnan(v)) or o[k] == v, k
    assert theirs[5]["seq"] == 2**40 + 5 and np.isnan(theirs[5]["torque"])
    np.testing.assert_array_equal([t["status_l"] for t in theirs], cols["status_l"])


def test_payload_matrix_pads_every_length_as_frame_by_frame_padding_would():
    rng = np.random.default_rng(1)
    datas = [bytes(rng.integers(0, 256, n, dtype=np.uint8)) for n in rng.integers(0, 12, 400)]
    dlc = np.array([len(d) for d in datas])
    want = np.frombuffer(b"".join(d.ljust(8, b"\0")[:8] for d in datas),
                         dtype=np.uint8).reshape(-1, 8)
    np.testing.assert_array_equal(_payload_matrix(datas, dlc), want)
    eights = [bytes(range(i, i + 8)) for i in range(5)]
    np.testing.assert_array_equal(_payload_matrix(eights, np.full(5, 8)),
                                  np.array([list(range(i, i + 8)) for i in range(5)]))


def test_cdr_that_is_not_ours_is_refused_by_name():
    """Big-endian CDR, or a short message, is an error naming the message type, not a
    silent misreading."""
    import pytest

    from contract.errors import InputDataError

    lay = S.CRANK_RESIDUAL.cdr
    assert isinstance(lay, cdr.Layout)
    good = lay.pack({"seq": [1], "t": [0.0], "value": [0.5], "cycle": [0]}, 1)[0]
    assert lay.unpack(good)["value"] == 0.5
    with pytest.raises(InputDataError, match=r"CrankResidual: CDR encapsulation 00000000"):
        lay.unpack(b"\x00\x00\x00\x00" + good[4:])
    with pytest.raises(InputDataError, match="CrankResidual"):
        lay.unpack_many([good, good[:-1]])
    with pytest.raises(InputDataError, match="CanFrames"):
        S.CAN_FRAMES_CDR.unpack(b"\x00\x00\x00\x00")
