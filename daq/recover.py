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

A channel's schema and channel records stand in the first chunk that used it,
so a corrupt first chunk used to take every later message of those channels
with it.  They are found again where the file repeats them (its summary, when
it was finalised); otherwise a message on a channel no record names is
identified from its content: which of the stream table's streams
(:mod:`contract.streams`) its first messages decode as, with plausible values,
and that stream's channel is rebuilt.  What cannot be identified is counted.
"""

from __future__ import annotations

import io
import math
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import orjson
from mcap import records as R
from mcap.exceptions import EndOfFile
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from contract import cdr
from contract import streams as S
from contract.errors import InputDataError
from pipeline.mcap_file import MCAP_MAGIC, NOT_MCAP

IDENTIFY_WITH = 16       # messages of an unnamed channel read before it is identified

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
    per_channel: dict[str, int] = field(default_factory=dict)   # messages recovered
    rebuilt_channels: list[str] = field(default_factory=list)   # identified by content
    unidentified_messages: int = 0      # on a channel no record named, nor its content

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


def _plausible(x: Any) -> bool:
    """A decoded value a recording of ours can hold: an integer of a sample's range,
    or a float that is NaN or a sane magnitude (an integer misread as a float is a
    denormal; a float misread as an integer is huge)."""
    if isinstance(x, int):
        return abs(x) < 10**12
    if isinstance(x, float):
        return math.isnan(x) or x == 0.0 or 1e-12 < abs(x) < 1e12
    return x is None


def identify(datas: list[bytes]) -> S.Stream | None:
    """The recorded stream whose messages ``datas`` are, from their content alone: the
    one stream of the table they all decode as with plausible values, else None."""
    if not datas:
        return None
    found = []
    for st in S.STREAMS:
        if st.channel is None:
            continue
        try:
            if st.cdr is None:
                rows = [orjson.loads(d) for d in datas]
                props = set(st.schema.get("properties", {}))
                need = set(st.schema.get("required", props))
                ok = all(isinstance(r, dict) for r in rows) and (
                    all(need <= set(r) <= props for r in rows) if props else False)
            elif isinstance(st.cdr, cdr.Arrays):
                cols = [st.cdr.unpack(d) for d in datas]
                ok = all(len({len(v) for v in c.values()}) == 1 for c in cols)
            else:
                ok = all(len(d) == st.cdr.dtype.itemsize for d in datas) and all(
                    all(map(_plausible, st.cdr.unpack(d).values())) for d in datas)
        except (ValueError, KeyError, TypeError, InputDataError, struct.error):
            ok = False
        if ok:
            found.append(st)
    if len(found) == 1:
        return found[0]
    # Status and events have no fixed fields: an object with "event" is an event.
    if not found and all(d[:1] == b"{" for d in datas):
        try:
            rows = [orjson.loads(d) for d in datas]
        except ValueError:
            return None
        if all(isinstance(r, dict) and "event" in r for r in rows):
            return S.EVENTS
        if all(isinstance(r, dict) and "samples" in r and "state" in r for r in rows):
            return S.STATUS
    return None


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
            raise InputDataError(f"{src}: {NOT_MCAP}")
        data: Any = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            return _walk(src, dst, data, size)
        finally:
            data.close()


def _summary_records(src: Path) -> list[Any]:
    """The schemas and channels of the file's summary, when it has one (a finalised
    file): they repeat those of the data section's chunks."""
    from mcap.reader import make_reader

    try:
        with open(src, "rb") as fh:
            summ = make_reader(fh).get_summary()
    except Exception:           # no footer, or a damaged summary: the chunks' own
        return []
    if summ is None:
        return []
    return [*summ.schemas.values(), *summ.channels.values()]


class _Channels:
    """The recovered file's channels: those the source's records name, and those
    rebuilt from the stream table for messages whose channel record was lost."""

    def __init__(self, w: Writer):
        self.w = w
        self.schemas: dict[int, int] = {}
        self.ids: dict[int, int] = {}        # source channel id → recovered channel id
        self.topic_of: dict[int, str] = {}
        self.waiting: dict[int, list[Any]] = {}
        self.rebuilt: list[str] = []
        self.unidentified = 0
        self.dropped: set[int] = set()

    def schema(self, rec: Any) -> None:
        if rec.id not in self.schemas:
            self.schemas[rec.id] = self.w.register_schema(rec.name, rec.encoding, rec.data)

    def channel(self, rec: Any) -> None:
        if rec.id not in self.ids:
            self.ids[rec.id] = self.w.register_channel(
                rec.topic, rec.message_encoding, self.schemas.get(rec.schema_id, 0), rec.metadata)
            self.topic_of[rec.id] = rec.topic

    def message(self, rec: Any, write: Any) -> None:
        cid = rec.channel_id
        if cid in self.ids:
            write(self.ids[cid], rec)
        elif cid in self.dropped:
            self.unidentified += 1
        else:
            self.waiting.setdefault(cid, []).append(rec)
            if len(self.waiting[cid]) >= IDENTIFY_WITH:
                self._settle(cid, write)

    def _settle(self, cid: int, write: Any) -> None:
        recs = self.waiting.pop(cid)
        st = identify([r.data for r in recs])
        if st is None or st.ch in self.topic_of.values():
            self.dropped.add(cid)
            self.unidentified += len(recs)
            return
        name, encoding, data = st.mcap_schema()
        sid = self.w.register_schema(name, encoding, data)
        self.ids[cid] = self.w.register_channel(st.ch, st.message_encoding, sid, {})
        self.topic_of[cid] = st.ch
        self.rebuilt.append(st.ch)
        for r in recs:
            write(self.ids[cid], r)

    def finish(self, write: Any) -> None:
        for cid in list(self.waiting):
            self._settle(cid, write)


def _walk(src: Path, dst: Path, data: Any, size: int) -> Recovered:
    n = meta = att = 0
    first = last = None
    why = "the file ends after its last complete record (it was never finalised)"
    damaged: list[Damage] = []
    per_channel: dict[int, int] = {}
    with open(dst, "xb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="ergorig recover")
        chans = _Channels(w)

        def write(channel: int, rec: Any) -> None:
            nonlocal n, first, last
            w.add_message(channel, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            per_channel[channel] = per_channel.get(channel, 0) + 1
            n += 1
            first = rec.log_time if first is None else min(first, rec.log_time)
            last = rec.log_time if last is None else max(last, rec.log_time)

        for rec in _summary_records(src):
            if isinstance(rec, R.Schema):
                chans.schema(rec)
        for rec in _summary_records(src):
            if isinstance(rec, R.Channel):
                chans.channel(rec)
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
                    chans.schema(rec)
                elif isinstance(rec, R.Channel):
                    chans.channel(rec)
                elif isinstance(rec, R.Message):
                    chans.message(rec, write)
                elif isinstance(rec, R.Metadata):
                    w.add_metadata(rec.name, rec.metadata)
                    meta += 1
                elif isinstance(rec, R.Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                     rec.data)
                    att += 1
            pos = end
        chans.finish(write)
        w.finish()
    if n == 0 and not chans.ids and not meta and not att:
        dst.unlink(missing_ok=True)
        raise InputDataError(f"{src}: no MCAP records could be recovered ({why})")
    topic = {out_id: chans.topic_of[src_id] for src_id, out_id in chans.ids.items()}
    return Recovered(n, len(chans.ids), meta, att, last, first, why, damaged,
                     {topic[c]: k for c, k in sorted(per_channel.items())}, chans.rebuilt,
                     chans.unidentified)
