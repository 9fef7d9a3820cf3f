"""Recover a recording that was never finalised or was damaged.

Stage: none (a file tool beside the recorder).  Thread ownership: the caller's.

The recorder finishes a chunk at least every ``flush_interval_s``, so a
killed session's file holds every complete chunk up to about the last
second, but no summary section or footer.  A flipped byte elsewhere spoils
one chunk (its CRC or its compression fails) or, if it hits a record's
length, the framing.  :func:`recover` walks the file record by record: a
record that does not check is skipped by its length; where the framing is
lost it searches forward for the next chunk that checks.  Every intact
record goes into a new, indexed MCAP with the same schemas, channels,
metadata and attachments, and what was lost is reported: where, how many
bytes, and the time span the lost chunks covered.  A file that holds only
its metadata and attachments (killed before the first chunk) is recovered
as such.
"""

from __future__ import annotations

import io
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap import records as R
from mcap.exceptions import EndOfFile
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from contract.errors import InputDataError
from pipeline.mcap_file import MCAP_MAGIC

_OPS = set(range(0x01, 0x10))      # the MCAP record opcodes
_CHUNK, _DATA_END, _FOOTER = 0x06, 0x0F, 0x02
_COMPRESSIONS = {b"", b"zstd", b"lz4"}


@dataclass
class Damage:
    offset: int                    # byte offset of what was skipped
    bytes: int
    reason: str
    from_ns: int | None = None     # the log times the lost chunk(s) held, when known
    to_ns: int | None = None


@dataclass
class Recovered:
    messages: int
    channels: int
    metadata: int
    attachments: int
    last_log_time_ns: int | None
    first_log_time_ns: int | None
    stopped_because: str
    damaged: list[Damage] = field(default_factory=list)

    @property
    def lost_bytes(self) -> int:
        return sum(d.bytes for d in self.damaged)


def _records(blob: bytes) -> list[Any]:
    """The records of one top-level record (a chunk's messages, with CRCs checked);
    raises if it does not check."""
    s = io.BytesIO(blob)
    out: list[Any] = []
    try:
        for r in StreamReader(s, skip_magic=True, emit_chunks=False, validate_crcs=True).records:
            out.append(r)
    except EndOfFile:
        if s.tell() != len(blob):
            raise
    return out


def _chunk_span(data: Any, pos: int) -> tuple[int | None, int | None]:
    try:
        start, end = struct.unpack_from("<QQ", data, pos + 9)
        return int(start), int(end)
    except struct.error:
        return None, None


def _plausible_chunk(data: Any, p: int, size: int) -> bool:
    """A cheap test before a full parse: a chunk's opcode, a length that fits, and a
    known compression name where the header puts it."""
    if data[p] != _CHUNK or p + 9 + 40 > size:
        return False
    ln = struct.unpack_from("<Q", data, p + 1)[0]
    if ln < 40 or p + 9 + ln > size:
        return False
    clen = struct.unpack_from("<I", data, p + 9 + 28)[0]
    if clen > 8:
        return False
    return bytes(data[p + 9 + 32: p + 9 + 32 + clen]) in _COMPRESSIONS


def recover(src: Path, dst: Path) -> Recovered:
    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise InputDataError(f"{dst}: exists; recover writes a new file")
    try:
        fh = open(src, "rb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise InputDataError(f"{src}: cannot read: {e.strerror}") from None
    with fh:
        size = fh.seek(0, 2)
        fh.seek(0)
        if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise InputDataError(f"{src}: not an MCAP file (no MCAP magic at the start)")
        data: Any = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            return _walk(src, dst, data, size)
        finally:
            data.close()


def _walk(src: Path, dst: Path, data: Any, size: int) -> Recovered:
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    n = meta = att = 0
    first = last = None
    why = "the file ends after its last complete record (it was never finalised)"
    damaged: list[Damage] = []
    with open(dst, "xb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="ergorig recover")
        pos = len(MCAP_MAGIC)
        while pos + 9 <= size:
            op = data[pos]
            ln = struct.unpack_from("<Q", data, pos + 1)[0]
            end = pos + 9 + ln
            if op in (_DATA_END, _FOOTER):
                why = "the file was complete"
                break
            recs = None
            if op in _OPS and end <= size:
                try:
                    recs = _records(bytes(data[pos:end]))
                except Exception as e:  # a record that does not check: skip it by its length
                    if op == _CHUNK:
                        a, b = _chunk_span(data, pos)
                        damaged.append(Damage(pos, end - pos,
                                              f"a corrupt chunk ({e or type(e).__name__})", a, b))
                        pos = end
                        continue
            if recs is None:
                # The framing is lost (or the file ends inside a record): the next chunk
                # that checks, if there is one.
                p = pos + 1
                found = None
                while p + 9 <= size:
                    p = data.find(bytes([_CHUNK]), p)
                    if p < 0:
                        break
                    if _plausible_chunk(data, p, size):
                        ln2 = struct.unpack_from("<Q", data, p + 1)[0]
                        try:
                            _records(bytes(data[p:p + 9 + ln2]))
                            found = p
                            break
                        except Exception:
                            pass
                    p += 1
                if found is None:
                    if op in _OPS and end > size:   # how a killed session's file ends
                        why = "the file ends inside a record (it was never finalised)"
                    else:
                        damaged.append(Damage(pos, size - pos, "unreadable to the end of the "
                                              "file"))
                        why = "no intact record after the damage"
                    break
                damaged.append(Damage(pos, found - pos, "the record framing was lost; "
                                      "resumed at the next intact chunk"))
                pos = found
                continue
            for rec in recs:
                if isinstance(rec, R.Schema):
                    if rec.id not in schemas:
                        schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, R.Channel):
                    if rec.id not in channels:
                        channels[rec.id] = w.register_channel(
                            rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0),
                            rec.metadata)
                elif isinstance(rec, R.Message):
                    if rec.channel_id not in channels:
                        continue
                    w.add_message(channels[rec.channel_id], rec.log_time, rec.data,
                                  rec.publish_time, rec.sequence)
                    n += 1
                    first = rec.log_time if first is None else min(first, rec.log_time)
                    last = rec.log_time if last is None else max(last, rec.log_time)
                elif isinstance(rec, R.Metadata):
                    w.add_metadata(rec.name, rec.metadata)
                    meta += 1
                elif isinstance(rec, R.Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                     rec.data)
                    att += 1
            pos = end
        w.finish()
    if n == 0 and not channels and not meta and not att:
        dst.unlink(missing_ok=True)
        raise InputDataError(f"{src}: no MCAP records could be recovered ({why})")
    return Recovered(n, len(channels), meta, att, last, first, why, damaged)
