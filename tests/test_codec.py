"""The wire format: the DBC loads in cantools, our codec round-trips, agrees
with cantools' own decoder, and the checksum catches corruption."""

from __future__ import annotations

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.errors import DecodeError
from daq import codec as C

CODEC = C.load_codec()


def _signal_values(lay: C.MessageLayout):
    fields = {}
    for s in lay.signals:
        if s.name == "Checksum":
            continue
        lo = -(1 << (s.length - 1)) if s.signed else 0
        hi = (1 << (s.length - 1)) - 1 if s.signed else (1 << s.length) - 1
        fields[s.name] = st.integers(lo, hi).map(lambda r, s=s: r * s.scale + s.offset)
    return st.fixed_dictionaries(fields)


def test_dbc_loads_in_cantools_with_every_frame():
    db = cantools.database.load_file(str(C.DBC_PATH))
    names = {m.name for m in db.messages}
    assert {"ENCODER", "PEDAL_R", "PEDAL_L", "BRAKE_POT", "BRAKE_CMD"} <= names
    assert any(n.startswith("HEARTBEAT") for n in names) and "NODE_STATUS" in names
    for m in db.messages:
        assert {"Seq", "Checksum"} <= {s.name for s in m.signals}, m.name


@pytest.mark.parametrize("name", sorted(CODEC.by_name))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip_and_cantools_agree(name, data):
    lay = CODEC.by_name[name]
    values = data.draw(_signal_values(lay))
    raw = CODEC.encode(name, values)
    assert len(raw) == lay.dlc
    ours = CODEC.decode(lay.frame_id, raw)
    theirs = CODEC.db.get_message_by_name(name).decode(raw, scaling=True, decode_choices=False)
    for k, v in values.items():
        s = lay.signal(k)
        assert ours[k] == pytest.approx(v, abs=s.scale / 2)
        assert float(theirs[k]) == pytest.approx(ours[k], abs=1e-9)
    # the batch path gives the same values
    vals, valid = CODEC.decode_batch(lay.frame_id, np.frombuffer(raw, np.uint8).reshape(1, -1))
    assert valid.all()
    for k in values:
        assert float(vals[k][0]) == pytest.approx(ours[k], abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(byte=st.integers(0, 7), bit=st.integers(0, 7), seq=st.integers(0, 65535))
def test_checksum_detects_every_single_bit_flip(byte, bit, seq):
    raw = bytearray(CODEC.encode("ENCODER", {"Seq": seq, "CrankAngle": 123.0}))
    raw[byte] ^= 1 << bit
    with pytest.raises(DecodeError, match="checksum"):
        CODEC.decode(C.ENCODER, raw)


def test_checksum_covers_the_frame_id():
    raw = CODEC.encode("PEDAL_R", {"Seq": 7, "ForceNormal": 100.0})
    with pytest.raises(DecodeError, match="checksum"):
        CODEC.decode(C.PEDAL_L, raw)  # same layout, other id


def test_batch_encode_matches_single_encode():
    rng = np.random.default_rng(0)
    n = 50
    vals = {"Seq": np.arange(n), "ForceNormal": rng.uniform(-800, 800, n),
            "ForceTangential": rng.uniform(-300, 300, n)}
    batch = CODEC.encode_batch("PEDAL_L", vals)
    for i in range(n):
        single = CODEC.encode("PEDAL_L", {k: float(v[i]) for k, v in vals.items()})
        assert bytes(batch[i]) == single


@settings(max_examples=200, deadline=None)
@given(vals=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=24,
                     max_size=24),
       name=st.sampled_from(["ENCODER", "PEDAL_R", "PEDAL_L", "BRAKE_POT", "BRAKE_CMD"]))
def test_few_rows_encode_exactly_as_the_vectorised_path(vals, name):
    # The simulator's real-time path (a row at a time, integer work) and the
    # vectorised one give the same bytes: rounding, clipping, non-finite values.
    lay = CODEC.by_name[name]
    sigs = [s.name for s in lay.signals if s.name != "Checksum"]
    n = 6
    cols = {s: np.array([(vals[(i * 7 + j * 3) % 24] if s != "Seq" else i) for i in range(n)])
            for j, s in enumerate(sigs)}
    many = CODEC.encode_batch(name, cols)
    for i in range(n):
        one = CODEC.encode_batch(name, {k: v[i:i + 1] for k, v in cols.items()})
        assert bytes(one[0]) == bytes(many[i])


@settings(max_examples=200, deadline=None)
@given(data=st.data(), fid=st.sampled_from(sorted(CODEC.layouts)))
def test_few_rows_decode_exactly_as_the_vectorised_path(data, fid):
    # Heartbeats arrive one per slice and take the few-row path; both paths must
    # agree on every value and on the checksum verdict, for any bytes at all.
    lay = CODEC.layouts[fid]
    rows = data.draw(st.lists(st.binary(min_size=lay.dlc, max_size=lay.dlc), min_size=1,
                              max_size=C._SCALAR_ROWS))
    good = data.draw(st.booleans())
    if good:   # half the time, frames with a valid checksum
        rows = [r[:lay.checksum_byte] + bytes([C.crc8(fid, r, lay.checksum_byte)])
                + r[lay.checksum_byte + 1:] for r in rows]
    mat = np.frombuffer(b"".join(rows), np.uint8).reshape(len(rows), lay.dlc)
    few, few_ok = CODEC.decode_batch(fid, mat)
    pad = np.vstack([mat] * (C._SCALAR_ROWS + 1))          # enough rows for numpy's path
    many, many_ok = CODEC.decode_batch(fid, pad)
    n = len(rows)
    np.testing.assert_array_equal(few_ok, many_ok[:n])
    assert few_ok.all() if good else True
    assert few.keys() == many.keys()
    for k in few:
        assert few[k].dtype == many[k].dtype, k
        np.testing.assert_array_equal(few[k], many[k][:n])


@settings(max_examples=300, deadline=None)
@given(data=st.data(), fid=st.sampled_from(sorted(CODEC.layouts)))
def test_generated_frame_decoder_agrees_with_decode_on_any_bytes(data, fid):
    # The live path's straight-line decoder, generated from the DBC: the same
    # values as Codec.decode, and None exactly where decode raises.
    lay = CODEC.layouts[fid]
    names = [s.name for s in lay.signals]
    dec = CODEC.frame_decoder(fid, names)
    n = data.draw(st.sampled_from([lay.dlc, lay.dlc, lay.dlc - 1, lay.dlc + 1]))
    raw = bytearray(data.draw(st.binary(min_size=n, max_size=n)))
    if n == lay.dlc and data.draw(st.booleans()):
        raw[lay.checksum_byte] = C.crc8(fid, raw, lay.checksum_byte)
    try:
        want = CODEC.decode(fid, raw)
    except DecodeError:
        assert dec(raw) is None
    else:
        assert dec(raw) == tuple(want[k] for k in names)
        assert dec(bytes(raw)) == dec(raw)


def test_bad_lengths_and_ids_are_clear_errors():
    with pytest.raises(DecodeError, match="DLC"):
        CODEC.decode(C.ENCODER, b"\0" * 7)
    with pytest.raises(DecodeError, match="unknown frame id 0x7FF"):
        CODEC.decode(0x7FF, b"\0" * 8)


def test_bus_load_at_1_mbit_is_at_most_half():
    nominal = C.bus_load(1_000_000)["load"]
    worst = C.bus_load(1_000_000, stuffing=True)["load"]
    assert 0.30 < nominal < worst <= 0.50
