"""MCAP recording, off the receive loop.

* Every raw CAN frame goes to ``/can/frames``, in columnar messages of one
  processing slice each (≈ 50 ms: equal-length arrays ``timestamp``, ``id``,
  ``data``...), which keeps the recorder's per-message cost off 3,100 frames
  a second.  Each derived signal gets its own channel with one message per
  sample (JSON Schema encoding, so Foxglove plots them).
* A metadata record ``ergorig`` holds the rig id, subject and condition,
  the config and the calibration with its hash; the DBC and the calibration
  file are attachments.
* Chunks are zstd-compressed and finished at least every
  ``flush_interval_s``, so a crash loses at most about that much.
* :meth:`Recorder.close` finalises the file (summary and indexes).

Work arrives on a queue from the daemon and is serialised here, on the
recorder's own thread.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

from daq.topics import SCHEMAS
from pipeline.errors import RecordingError

log = logging.getLogger(__name__)

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


@dataclass
class Columns:
    """One channel's batch: equal-length arrays, one MCAP message per row."""

    channel: str
    log_time_ns: np.ndarray
    fields: dict[str, Any]


@dataclass
class Frames:
    timestamp: np.ndarray
    ids: list[int]
    extended: list[bool]
    data: list[bytes]
    error: list[bool]
    log_time_ns: np.ndarray


@dataclass
class Event:
    channel: str
    log_time_ns: int
    obj: dict[str, Any]


class Recorder:
    def __init__(self, path: Path, metadata: dict[str, str],
                 attachments: dict[str, tuple[str, bytes]], chunk_size: int = 256 * 1024,
                 flush_interval_s: float = 1.0, compression: str = "zstd"):
        self.path = Path(path)
        self.flush_interval = flush_interval_s
        self._q: queue.Queue[Any] = queue.Queue()
        self.messages = 0
        self.frames = 0
        self.failed: str | None = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # A long-lived handle closed in close(); mode "x" never overwrites a recording.
            self._fh = open(self.path, "xb")  # noqa: SIM115
        except FileExistsError:
            raise RecordingError(f"{self.path}: exists; recordings are never overwritten") from None
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot create: {e.strerror}") from None
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._w.start(profile="", library="ergorig")
        self._chan: dict[str, int] = {}
        for topic, schema in SCHEMAS.items():
            sid = self._w.register_schema(name=topic.strip("/").replace("/", "."),
                                          encoding="jsonschema", data=orjson.dumps(schema))
            self._chan[topic] = self._w.register_channel(topic=topic, message_encoding="json",
                                                         schema_id=sid)
        now = time.time_ns()
        self._w.add_metadata("ergorig", metadata)
        for name, (media, data) in attachments.items():
            self._w.add_attachment(log_time=now, create_time=now, name=name, media_type=media,
                                   data=data)
        self._w.flush()
        self._last_flush = time.monotonic()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    # --------------------------------------------------------------- producer side
    def put(self, item: Columns | Frames | Event) -> None:
        if not self._closed:
            self._q.put(item)

    # --------------------------------------------------------------- writer thread
    def _run(self) -> None:
        while True:
            try:
                item = self._q.get(timeout=self.flush_interval / 4)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None and self.failed is None:
                try:
                    self._write(item)
                except OSError as e:
                    self._fail(e)
                # Hand the GIL back between items (each is one slice of one channel,
                # well under a millisecond of work), so that the receive loop never
                # waits a whole switch interval behind the recorder.
                time.sleep(0)
            if self.failed is None and time.monotonic() - self._last_flush >= self.flush_interval:
                try:
                    self._w.flush()
                except OSError as e:
                    self._fail(e)
                self._last_flush = time.monotonic()

    def _fail(self, e: OSError) -> None:
        what = "disk full" if e.errno == errno.ENOSPC else (e.strerror or str(e))
        self.failed = f"{self.path}: recording stopped: {what}"
        log.error(self.failed)

    def _write(self, item: Any) -> None:
        add = self._w.add_message
        if isinstance(item, Columns):
            ch = self._chan[item.channel]
            keys = list(item.fields)
            cols = [np.asarray(item.fields[k]).tolist() for k in keys]
            for i, lt in enumerate(item.log_time_ns.tolist()):
                row = {k: c[i] for k, c in zip(keys, cols, strict=True)}
                add(channel_id=ch, log_time=lt, publish_time=lt, data=_dumps(row))
            self.messages += len(item.log_time_ns)
        elif isinstance(item, Frames):
            if not item.ids:
                return
            lt = int(item.log_time_ns[0])
            row = {"timestamp": item.timestamp, "id": item.ids, "extended": item.extended,
                   "dlc": [len(d) for d in item.data], "data": [d.hex() for d in item.data],
                   "error": item.error}
            add(channel_id=self._chan["/can/frames"], log_time=lt, publish_time=lt,
                data=_dumps(row))
            self.messages += 1
            self.frames += len(item.ids)
        elif isinstance(item, Event):
            add(channel_id=self._chan[item.channel], log_time=item.log_time_ns,
                publish_time=item.log_time_ns, data=_dumps(item.obj))
            self.messages += 1

    def close(self) -> None:
        """Drain the queue and finalise the file (summary, indexes)."""
        if self._closed:
            return
        self._closed = True
        self._q.put(_STOP)
        self._thread.join()
        try:
            if self.failed is None:
                self._w.finish()
        except OSError as e:
            self._fail(e)
        finally:
            with contextlib.suppress(OSError):
                self._fh.close()


_STOP = object()


def _dumps(obj: dict[str, Any]) -> bytes:
    # NaN is not JSON: orjson writes null, which is how a missing value is recorded.
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
