"""How the per-sample channels are encoded in a recording: ROS 2 CDR.

``/crank/sample`` and ``/crank/residual`` hold one MCAP message per 1 kHz
sample, ``/load/t_eff`` one per pot frame, and ``/can/frames`` one message of
arrays per processing slice (:class:`Arrays`).  They are written as ROS 2
messages (``ros2msg`` schema, ``cdr`` message encoding, little-endian, plain
CDR), the encoding of every ROS 2 bag: Foxglove plots them
(``/crank/sample.torque``), ``mcap-ros2-support`` and ``rosbags`` decode them,
and a message is a fixed-size row that numpy packs for a whole slice at once.
Measured against the JSON rows they replaced, in docs/performance.md.

A layout lists its fields widest type first, so that every field lies on its
natural alignment with no padding.  A missing value is NaN (JSON wrote
``null``); readers give ``None`` for it, as they did for JSON.

Pure: no I/O.  Other channels stay JSON (:func:`decode` reads either).
"""

from __future__ import annotations

import functools
import math
import re
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from contract.errors import InputDataError

# ROS 2 type → (struct code, numpy dtype, size in bytes).
TYPES = {"float64": ("d", "<f8", 8), "int64": ("q", "<i8", 8),
         "uint32": ("I", "<u4", 4), "int32": ("i", "<i4", 4),
         "uint8": ("B", "<u1", 1), "bool": ("?", "?", 1)}
# The CDR encapsulation header: representation CDR_LE, no options.
HEADER = b"\x00\x01\x00\x00"
_HEADER_U32 = int.from_bytes(HEADER, "little")
# A ROS 2 field name (rosidl's rule, which mcap-ros2-support enforces).
_ROS_NAME = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
_KNOWN: dict[str, Layout | Arrays] = {}     # the table's layouts by message name


def ros_name(field: str) -> str:
    """A stream field's name in the ROS 2 message: itself, or without its unit suffix
    where the unit is not lower case (``normal_r_N`` → ``normal_r``; the unit goes in
    the schema's comment)."""
    if _ROS_NAME.match(field):
        return field
    head, _sep, _unit = field.rpartition("_")
    if head and _ROS_NAME.match(head):
        return head
    raise ValueError(f"{field!r} has no ROS 2 field name")


@dataclass(frozen=True)
class Layout:
    """One message type: ``name`` (``ergorig/msg/CrankSample``) and its fields as
    (field, ROS 2 type), widest first."""

    name: str
    fields: tuple[tuple[str, str], ...]

    def __post_init__(self) -> None:
        sizes = [TYPES[t][2] for _f, t in self.fields]
        if sizes != sorted(sizes, reverse=True):
            raise ValueError(f"{self.name}: fields must be widest first (no CDR padding)")
        ros = [ros_name(f) for f in self.names]
        if len(set(ros)) != len(ros):
            raise ValueError(f"{self.name}: two fields share a ROS 2 name")

    def register(self) -> Layout:
        """Make this the layout that recordings' ``name`` messages are read by (their
        ROS 2 field names mapped back to the stream's)."""
        _KNOWN[self.name] = self
        return self

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f for f, _t in self.fields)

    def msgdef(self) -> bytes:
        """The ``ros2msg`` schema text (a renamed field's stream name in its comment)."""
        return "".join(f"{t} {ros_name(f)}" + (f"  # {f}" if ros_name(f) != f else "") + "\n"
                       for f, t in self.fields).encode()

    @functools.cached_property
    def dtype(self) -> np.dtype:
        return np.dtype([("_cdr", "<u4")] + [(f, TYPES[t][1]) for f, t in self.fields])

    @functools.cached_property
    def _struct(self) -> struct.Struct:
        return struct.Struct("<4x" + "".join(TYPES[t][0] for _f, t in self.fields))

    def pack(self, columns: dict[str, Any], n: int) -> list[bytes]:
        """``n`` messages from equal-length columns (a scalar is repeated); a missing
        column or an integer column holding NaN is an error, not a silent zero."""
        rows = np.empty(n, dtype=self.dtype)
        rows["_cdr"] = _HEADER_U32
        for f, t in self.fields:
            v = np.asarray(columns[f])
            if t != "float64" and v.dtype.kind == "f" and not np.isfinite(v).all():
                raise ValueError(f"{self.name}.{f}: an integer field holds NaN")
            rows[f] = v
        blob = rows.tobytes()
        s = self.dtype.itemsize
        return [blob[i:i + s] for i in range(0, len(blob), s)]

    def unpack(self, data: bytes) -> dict[str, Any]:
        """One message → its fields (NaN → ``None``, as JSON's ``null`` read)."""
        _check(self.name, data[:4])
        if len(data) < self._struct.size:
            raise InputDataError(f"{self.name}: a message of {len(data)} bytes, expected "
                                 f"{self._struct.size}")
        vals = self._struct.unpack(data[:self._struct.size])
        return {f: (None if isinstance(v, float) and math.isnan(v) else v)
                for f, v in zip(self.names, vals, strict=True)}

    def unpack_many(self, datas: list[bytes]) -> np.ndarray:
        """Many messages → one structured array (NaN stays NaN)."""
        if any(len(d) != self.dtype.itemsize for d in datas):
            raise InputDataError(f"{self.name}: messages of other than {self.dtype.itemsize} "
                                 "bytes")
        rows = np.frombuffer(b"".join(datas), dtype=self.dtype)
        if len(rows) and not (rows["_cdr"] == _HEADER_U32).all():
            _check(self.name, next(d[:4] for d in datas if d[:4] != HEADER))
        return rows


@dataclass(frozen=True)
class Arrays:
    """A message of equal-length columns (``/can/frames``: one processing slice of raw
    frames), each an unbounded sequence ``type[] field``; ``width`` gives a column
    several values per row (a frame's 8 payload bytes), stored row-major."""

    name: str
    fields: tuple[tuple[str, str], ...]
    width: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        for f in self.names:
            ros_name(f)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f for f, _t in self.fields)

    def register(self) -> Arrays:
        """As :meth:`Layout.register`."""
        _KNOWN[self.name] = self
        return self

    def msgdef(self) -> bytes:
        w = dict(self.width)
        return "".join(f"{t}[] {ros_name(f)}" + (f"  # {w[f]} per row" if f in w else "")
                       + "\n" for f, t in self.fields).encode()

    def pack(self, columns: dict[str, Any]) -> bytes:
        """One message; every column as long as the first (times ``width``)."""
        w = dict(self.width)
        out = bytearray(HEADER)
        n = None
        for f, t in self.fields:
            a = np.ascontiguousarray(columns[f], dtype=TYPES[t][1]).reshape(-1)
            rows = len(a) // w.get(f, 1)
            if n is None:
                n = rows
            if rows != n or len(a) != n * w.get(f, 1):
                raise ValueError(f"{self.name}.{f}: {len(a)} values for {n} rows")
            _pad(out, 4)
            out += len(a).to_bytes(4, "little")
            _pad(out, TYPES[t][2])
            out += a.tobytes()
        return bytes(out)

    def unpack(self, data: bytes) -> dict[str, np.ndarray]:
        """One message → its columns as arrays (a ``width`` column as rows × width)."""
        _check(self.name, data[:4])
        w = dict(self.width)
        out: dict[str, np.ndarray] = {}
        pos = 4
        for f, t in self.fields:
            pos += -(pos - 4) % 4
            k = int.from_bytes(data[pos:pos + 4], "little")
            pos += 4
            size = TYPES[t][2]
            pos += -(pos - 4) % size
            a = np.frombuffer(data, dtype=TYPES[t][1], count=k, offset=pos)
            pos += k * size
            out[f] = a.reshape(-1, w[f]) if f in w else a
        return out


def _check(name: str, head: bytes) -> None:
    """Only plain little-endian CDR (what this module writes) is read."""
    if head != HEADER:
        raise InputDataError(f"{name}: CDR encapsulation {head.hex() or '(none)'}, expected "
                             f"{HEADER.hex()} (plain little-endian CDR)")


def _pad(buf: bytearray, align: int) -> None:
    """Pad ``buf`` (header included) to ``align`` bytes of CDR payload."""
    buf += bytes(-(len(buf) - 4) % align)


@functools.cache
def parse_msgdef(name: str, text: bytes) -> Layout:
    """A layout from a recording's ``ros2msg`` schema: any field order this module
    could have written (a recording need not be from today's table)."""
    fields = []
    for raw in text.decode().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("="):
            break                       # dependent definitions: ours have none
        parts = line.split()
        if len(parts) != 2 or parts[0] not in TYPES:
            raise InputDataError(f"schema {name}: field {line!r} is not one of "
                                 f"{', '.join(TYPES)} <name>")
        fields.append((parts[1], parts[0]))
    known = _KNOWN.get(name)
    if isinstance(known, Layout):
        back = {ros_name(f): f for f in known.names}
        fields = [(back.get(f, f), t) for f, t in fields]
    try:
        return Layout(name, tuple(fields))
    except ValueError as e:
        raise InputDataError(f"schema {name}: {e}") from None


def decode(schema: Any, channel: Any, data: bytes) -> dict[str, Any]:
    """One MCAP message of ours (``mcap`` reader's schema, channel, data) as a dict,
    whether JSON or CDR (a message of columns gives arrays)."""
    if channel.message_encoding == "cdr":
        if schema is None or schema.encoding != "ros2msg":
            raise InputDataError(f"{channel.topic}: CDR without a ros2msg schema")
        known = _KNOWN.get(schema.name)
        if isinstance(known, Arrays):
            if known.msgdef() != schema.data:
                raise InputDataError(f"{channel.topic}: schema {schema.name} is not "
                                     "the one this version writes")
            return known.unpack(data)
        return parse_msgdef(schema.name, schema.data).unpack(data)
    d: dict[str, Any] = orjson.loads(data)
    return d
