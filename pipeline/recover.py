"""Recover a recording that was never finalised (``kill -9``, power loss).

The recorder finishes a chunk at least every ``flush_interval_s``, so the
file holds every complete chunk up to about the last second, but no summary
section or footer.  :func:`recover` streams the records that are intact,
stops at the first truncated or corrupt one, and writes a new, indexed MCAP
with the same schemas, channels, metadata and attachments.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap import records as R
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from pipeline.errors import InputDataError
from pipeline.recording import MCAP_MAGIC


@dataclass
class Recovered:
    messages: int
    channels: int
    metadata: int
    attachments: int
    last_log_time_ns: int | None
    first_log_time_ns: int | None
    stopped_because: str


def recover(src: Path, dst: Path) -> Recovered:
    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise InputDataError(f"{dst}: exists; recover writes a new file")
    try:
        fh = open(src, "rb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise InputDataError(f"{src}: cannot read: {e.strerror}") from None
    if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        fh.close()
        raise InputDataError(f"{src}: not an MCAP file (no MCAP magic at the start)")
    fh.seek(0)
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    n = meta = att = 0
    first = last = None
    why = "end of file"
    with fh, open(dst, "xb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="ergorig recover")
        try:
            for rec in StreamReader(fh, emit_chunks=False, validate_crcs=True).records:
                if isinstance(rec, R.Schema):
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, R.Channel):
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
                elif isinstance(rec, R.Footer):
                    why = "the file was complete"
                    break
        except Exception as e:  # a truncated or corrupt record ends what can be trusted
            why = ("the file ends inside a record (it was never finalised)"
                   if type(e).__name__ == "EndOfFile" else
                   f"a corrupt record ({str(e) or type(e).__name__})")
        w.finish()
    if n == 0 and not channels:
        dst.unlink(missing_ok=True)
        raise InputDataError(f"{src}: no MCAP records could be recovered ({why})")
    return Recovered(n, len(channels), meta, att, last, first, why)
