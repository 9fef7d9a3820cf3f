"""The pure frame codec, compiled from the one DBC file.

Stage: decode.  Thread ownership: none (pure; its compiled tables are read-only).

No I/O, no bus: bytes ↔ typed values.  It is shared by the acquisition
daemon and the simulator.

cantools parses the DBC; from its signal definitions we compile, per message,
a flat layout (bit offset, width, sign, scale, offset) and decode whole
batches of frames with a handful of numpy operations on a ``(N, 8)`` uint8
matrix viewed as little-endian ``uint64`` — no per-signal Python work per
frame.  Single-frame ``encode``/``decode`` use the same layout.

Every frame carries ``Seq`` and ``Checksum``.  The checksum is
CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the id's low and
high byte followed by the payload without the checksum byte, so a frame with
a corrupted id also fails.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib.resources import files
from pathlib import Path
from typing import Any

import cantools
import numpy as np

from contract.errors import DecodeError, ProtocolError

DBC_PATH = Path(str(files("daq").joinpath("ergorig.dbc")))

# Frame ids, named once.
ENCODER = 0x100
PEDAL_R = 0x110
PEDAL_L = 0x111
BRAKE_POT = 0x120
BRAKE_CMD = 0x200
SERVO_CMD = 0x210
HEARTBEATS = {0x701: "encoder", 0x702: "pedal_r", 0x703: "pedal_l", 0x704: "brake"}
NODE_STATUS = 0x780


def _crc_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint8)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return table


CRC_TABLE = _crc_table()
_CRC_LIST = CRC_TABLE.tolist()
# Two bytes per lookup: CRC2[c, b0, b1] as a flat (65536 × 256) would be too big,
# so fold as CRC_PAIR[(c ^ b0) << 8 | b1] = T[T[c ^ b0] ^ b1].
CRC_PAIR = CRC_TABLE[(CRC_TABLE[np.arange(65536) >> 8].astype(np.uint16)
                      ^ (np.arange(65536) & 0xFF)).astype(np.uint8)]


def _crc_after_id(frame_id: int) -> int:
    c = 0xFF
    for b in (frame_id & 0xFF, (frame_id >> 8) & 0xFF):
        c = _CRC_LIST[c ^ b]
    return c


@dataclass(frozen=True)
class SignalLayout:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def raw_of(self, word: int) -> int:
        """This signal's raw integer in a frame's little-endian payload word."""
        raw = (word >> self.start) & self.mask
        if self.signed and raw >> (self.length - 1):
            raw -= 1 << self.length
        return raw

    @property
    def raw_range(self) -> tuple[int, int]:
        """The raw integer range the signal's bits can carry."""
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, self.mask


@dataclass(frozen=True)
class MessageLayout:
    frame_id: int
    name: str
    dlc: int
    signals: tuple[SignalLayout, ...]
    checksum_byte: int

    def signal(self, name: str) -> SignalLayout:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(name)


def crc8(frame_id: int, payload: bytes | bytearray, checksum_byte: int) -> int:
    """CRC-8/SAE-J1850 of a frame (the checksum byte itself excluded)."""
    c = 0xFF
    for b in (frame_id & 0xFF, (frame_id >> 8) & 0xFF):
        c = _CRC_LIST[c ^ b]
    for i, b in enumerate(payload):
        if i != checksum_byte:
            c = _CRC_LIST[c ^ b]
    return c ^ 0xFF


def crc8_batch(frame_id: int, data: np.ndarray, checksum_byte: int) -> np.ndarray:
    """Vectorised :func:`crc8` over the rows of a ``(N, dlc)`` uint8 matrix."""
    cols = [i for i in range(data.shape[1]) if i != checksum_byte]
    c = np.full(data.shape[0], _crc_after_id(frame_id), dtype=np.uint16)
    for j in range(0, len(cols) - 1, 2):
        c = CRC_PAIR[((c ^ data[:, cols[j]]).astype(np.uint16) << 8) | data[:, cols[j + 1]]]
    if len(cols) % 2:
        c = CRC_TABLE[c ^ data[:, cols[-1]]]
    return c.astype(np.uint8) ^ np.uint8(0xFF)


class Codec:
    """Encode and decode the rig's frames.  Build with :func:`load_codec`."""

    def __init__(self, db: cantools.database.Database, source: Path):
        self.source = source
        self.db = db
        layouts: dict[int, MessageLayout] = {}
        for m in db.messages:
            sigs = []
            for s in m.signals:
                if s.byte_order != "little_endian":
                    raise ProtocolError(f"{source} [{m.name}.{s.name}]: expected Intel byte order")
                sigs.append(SignalLayout(s.name, s.start, s.length, s.is_signed,
                                         float(s.scale), float(s.offset), s.minimum, s.maximum))
            names = {s.name for s in sigs}
            if not {"Seq", "Checksum"} <= names:
                raise ProtocolError(f"{source} [{m.name}]: every frame needs Seq and Checksum")
            ck = next(s for s in sigs if s.name == "Checksum")
            if ck.start % 8 or ck.length != 8:
                raise ProtocolError(f"{source} [{m.name}.Checksum]: expected one whole byte")
            layouts[m.frame_id] = MessageLayout(m.frame_id, m.name, m.length, tuple(sigs),
                                                ck.start // 8)
        self.layouts = layouts
        self.by_name = {lay.name: lay for lay in layouts.values()}

    # ------------------------------------------------------------ single frames
    def layout(self, frame_id: int) -> MessageLayout:
        try:
            return self.layouts[frame_id]
        except KeyError:
            raise DecodeError(f"unknown frame id 0x{frame_id:03X}") from None

    def encode(self, name: str, values: Mapping[str, float]) -> bytes:
        """Encode physical values (missing signals are 0) and fill the checksum."""
        lay = self.by_name[name]
        word = 0
        for s in lay.signals:
            if s.name == "Checksum":
                continue
            raw = round((float(values.get(s.name, 0.0)) - s.offset) / s.scale)
            lo, hi = s.raw_range
            if not lo <= raw <= hi:
                raise ProtocolError(f"{name}.{s.name}={values.get(s.name)}: raw {raw} "
                                    f"outside [{lo}, {hi}]")
            word |= (raw & s.mask) << s.start
        payload = bytearray(word.to_bytes(8, "little")[: lay.dlc])
        payload[lay.checksum_byte] = crc8(lay.frame_id, payload, lay.checksum_byte)
        return bytes(payload)

    def decode(self, frame_id: int, data: bytes | bytearray) -> dict[str, float]:
        """Decode one frame; raises :class:`DecodeError` on a bad length or checksum."""
        lay = self.layout(frame_id)
        if len(data) != lay.dlc:
            raise DecodeError(f"{lay.name}: DLC {len(data)}, expected {lay.dlc}")
        if data[lay.checksum_byte] != crc8(frame_id, data, lay.checksum_byte):
            raise DecodeError(f"{lay.name}: checksum mismatch")
        word = int.from_bytes(data, "little")
        return {s.name: s.raw_of(word) * s.scale + s.offset for s in lay.signals}

    def frame_decoder(self, frame_id: int, names: Sequence[str]
                      ) -> Callable[[bytes | bytearray], tuple[float, ...] | None]:
        """A checked decoder of one frame's ``names``, generated from the DBC layout.

        It returns the physical values in the order of ``names`` (``raw * scale
        + offset``, as :meth:`decode`; an unscaled signal as its integer), or
        None when the length or the checksum is wrong.  The CRC lookups and each
        signal's shift, mask and sign are unrolled into straight-line Python
        compiled once per message, so a frame costs no per-signal loop: this is
        the live path's per-frame decode.
        """
        lay = self.layout(frame_id)
        sig = [lay.signal(n) for n in names]
        ck = lay.checksum_byte
        lines = ["def decode(d, T=T, from_bytes=int.from_bytes):",
                 f"    if len(d) != {lay.dlc}:",
                 "        return None",
                 f"    c = {_crc_after_id(frame_id)}"]
        lines += [f"    c = T[c ^ d[{i}]]" for i in range(lay.dlc) if i != ck]
        lines += [f"    if c ^ 0xFF != d[{ck}]:",
                  "        return None",
                  f"    w = from_bytes(d, {'little'!r})"]
        out = []
        for k, s in enumerate(sig):
            lines.append(f"    r{k} = (w >> {s.start}) & {s.mask:#x}")
            if s.signed:
                lines.append(f"    if r{k} >> {s.length - 1}:")
                lines.append(f"        r{k} -= {1 << s.length:#x}")
            unscaled = s.scale == 1.0 and s.offset == 0.0     # counters, states: the integer
            out.append(f"r{k}" if unscaled else f"r{k} * {s.scale!r} + {s.offset!r}")
        lines.append(f"    return ({', '.join(out)},)")
        scope: dict[str, Any] = {"T": _CRC_LIST}
        exec(compile("\n".join(lines), f"<{self.source.name}:{lay.name}>", "exec"), scope)
        fn: Callable[[bytes | bytearray], tuple[float, ...] | None] = scope["decode"]
        return fn

    # ------------------------------------------------------------ batches
    def decode_batch(self, frame_id: int, data: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Decode a ``(N, dlc)`` uint8 matrix of frames with one id.

        Returns the physical values per signal (float64, ``Seq`` as int64) and
        a boolean array, True where the checksum is valid.
        """
        lay = self.layout(frame_id)
        n, width = data.shape
        if width != lay.dlc:
            raise DecodeError(f"{lay.name}: batch of width {width}, expected {lay.dlc}")
        if n <= _SCALAR_ROWS:
            return self._decode_rows(lay, data)
        padded = np.zeros((n, 8), dtype=np.uint8)
        padded[:, :width] = data
        words = padded.view("<u8").ravel()
        out: dict[str, np.ndarray] = {}
        for s in lay.signals:
            raw = (words >> np.uint64(s.start)) & np.uint64((1 << s.length) - 1)
            if s.name in _INTEGER_SIGNALS:
                out[s.name] = raw.astype(np.int64)
                continue
            vals = raw.astype(np.int64)
            if s.signed:
                vals = np.where(vals >= (1 << (s.length - 1)), vals - (1 << s.length), vals)
            out[s.name] = vals * s.scale + s.offset
        valid = crc8_batch(frame_id, data, lay.checksum_byte) == data[:, lay.checksum_byte]
        return out, valid

    def _decode_rows(self, lay: MessageLayout, data: np.ndarray
                     ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """:meth:`decode_batch` for a few rows, in plain integer work (the heartbeats'
        one frame per slice): the same values, without numpy's per-call cost."""
        rows = [r.tobytes() for r in data]
        words = [int.from_bytes(r, "little") for r in rows]
        out: dict[str, np.ndarray] = {}
        for s in lay.signals:
            if s.name in _INTEGER_SIGNALS:     # raw and unsigned, as the batch path
                out[s.name] = np.array([(w >> s.start) & s.mask for w in words], dtype=np.int64)
            else:
                out[s.name] = (np.array([s.raw_of(w) for w in words], dtype=np.int64)
                               * s.scale + s.offset)
        ck = lay.checksum_byte
        valid = np.array([crc8(lay.frame_id, r, ck) == r[ck] for r in rows], dtype=bool)
        return out, valid

    def encode_batch(self, name: str, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """Vectorised :meth:`encode`: returns an ``(N, dlc)`` uint8 matrix.

        Values are rounded to the signal resolution and clipped to its raw
        range (a saturated sensor, as hardware would send it); NaN is sent as
        the bottom of the range.
        """
        lay = self.by_name[name]
        n = len(next(iter(values.values())))
        if n <= _SCALAR_ROWS:
            return self._encode_rows(lay, values, n)
        word = np.zeros(n, dtype=np.uint64)
        for s in lay.signals:
            if s.name == "Checksum" or s.name not in values:
                continue
            lo, hi = s.raw_range
            # Clipped before the integer conversion, so that a huge value saturates high;
            # NaN (no reading) goes to the bottom of the range.
            with np.errstate(over="ignore", invalid="ignore"):   # saturated just below
                x = np.rint((np.asarray(values[s.name], float) - s.offset) / s.scale)
            raw = np.clip(np.nan_to_num(x, nan=lo), lo, hi).astype(np.int64) & s.mask
            word |= raw.astype(np.uint64) << np.uint64(s.start)
        data = word.view(np.uint8).reshape(n, 8)[:, : lay.dlc].copy()
        data[:, lay.checksum_byte] = crc8_batch(lay.frame_id, data, lay.checksum_byte)
        return data

    def _encode_rows(self, lay: MessageLayout, values: Mapping[str, np.ndarray], n: int
                     ) -> np.ndarray:
        """:meth:`encode_batch` for a few rows, in plain integer work (the simulator's
        real-time path: one sample at a time, where numpy's per-call cost dominates).
        The same rounding (half to even), clipping and checksum."""
        cols = [(values[s.name], s.start, s.mask, s.scale, s.offset, *s.raw_range)
                for s in lay.signals if s.name != "Checksum" and s.name in values]
        ck, fid, dlc = lay.checksum_byte, lay.frame_id, lay.dlc
        out = bytearray()
        for i in range(n):
            word = 0
            for col, start, mask, scale, offset, lo, hi in cols:
                x = (float(col[i]) - offset) / scale
                if x != x:                  # NaN: the bottom of the range, as the batch path
                    raw = lo
                elif x >= hi:
                    raw = hi
                elif x <= lo:
                    raw = lo
                else:
                    raw = round(x)
                word |= (raw & mask) << start
            row = bytearray(word.to_bytes(8, "little")[:dlc])
            row[ck] = crc8(fid, row, ck)
            out += row
        return np.frombuffer(bytes(out), dtype=np.uint8).reshape(n, dlc).copy()


_SCALAR_ROWS = 4    # up to this many rows, plain integer work beats numpy's per-call cost
#: Signals decoded as their raw integer (counters, states, codes), not scaled.
_INTEGER_SIGNALS = frozenset({"Seq", "Checksum", "Status", "State", "ErrorCode", "Mode", "NodeId"})


@cache
def load_codec(path: str | None = None) -> Codec:
    """Load and compile the DBC (the packaged ``ergorig.dbc`` by default)."""
    p = Path(path) if path else DBC_PATH
    try:
        db = cantools.database.load_file(str(p))
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as e:
        raise ProtocolError(f"{p}: cannot load DBC: {e}") from e
    if not isinstance(db, cantools.database.can.Database):
        raise ProtocolError(f"{p}: not a CAN database")
    return Codec(db, p)


def frame_bits(dlc: int, stuffing: bool = False) -> float:
    """Bits on the wire for a classic 11-bit-id frame with ``dlc`` data bytes.

    44 framing bits (SOF, id, RTR, IDE, r0, DLC, CRC, delimiters, ACK, EOF),
    3 bits of interframe space, and the data.  With ``stuffing``, the
    worst case of one stuff bit per four bits over the stuffed region.
    """
    bits = 44 + 8 * dlc + 3
    if stuffing:
        bits += (34 + 8 * dlc - 1) // 4
    return float(bits)


#: The rig's frames on the bus at their nominal rates (Hz), as docs/wire-protocol.md
#: lists them (SERVO_CMD only runs with inertia emulation, so it is not counted).
NOMINAL_RATES_HZ: dict[int, float] = {
    ENCODER: 1000.0, PEDAL_R: 1000.0, PEDAL_L: 1000.0, BRAKE_POT: 100.0, BRAKE_CMD: 100.0,
    **{h: 10.0 for h in HEARTBEATS}, NODE_STATUS: 1.0}


def bus_load(bitrate: float = 1_000_000, stuffing: bool = False) -> dict[str, float]:
    """Bus load (fraction) of the rig's traffic at its nominal rates."""
    codec = load_codec()
    bps = sum(r * frame_bits(codec.layout(i).dlc, stuffing) for i, r in NOMINAL_RATES_HZ.items())
    return {"bits_per_s": bps, "load": bps / bitrate}


def received_frames_per_s() -> float:
    """Frames a second the daemon receives at the nominal rates: those that the DBC has
    another node than the DAQ send."""
    db = load_codec().db
    return sum(r for i, r in NOMINAL_RATES_HZ.items()
               if "DAQ" not in db.get_message_by_frame_id(i).senders)
