"""MCAP recording, off the receive loop.

Stage: output.  Thread ownership: the slice thread hands batches over; the
recorder's own writer thread owns the file.

* Every raw CAN frame goes to ``/can/frames``, in columnar messages of one
  processing slice each (``slice_s``, 100 ms: equal-length arrays
  ``timestamp``, ``id``, ``data``...), which keeps the recorder's
  per-message cost off 3,140 frames a second.  Each sample is one message
  on ``/crank/sample`` with every field, and the residual one per sample of
  a completed cycle on ``/crank/residual``, and T_Eff one per pot frame on
  ``/load/t_eff``: ROS 2 CDR messages (:mod:`contract.cdr`), packed a block
  at a time, as ``/can/frames`` is.  Cadence (per cycle), status and events
  are JSON (JSON Schema encoding).  Foxglove plots either.
* A metadata record ``ergorig`` holds the rig id, subject and condition,
  the config and the calibration with its hash; the DBC and the calibration
  file are attachments.
* Chunks are zstd-compressed and finished at least every
  ``flush_interval_s``, so a crash loses at most about that much.
* :meth:`Recorder.close` finalises the file (summary and indexes).

Work arrives on a queue from the daemon and is serialised here, on the
recorder's own thread.  The MCAP itself is written by foxglove-sdk's writer
(Rust: about 1.2 µs a message here, against 3.6 µs for the pure-Python
``mcap`` writer); files are read back with ``mcap``.  A write failure (a
full disk) surfaces at the next flush, within ``flush_interval_s``: the
recording stops with a clear status while acquisition goes on.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import orjson
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from contract import streams as S
from contract.errors import RecordingError
from contract.streams import CDR_LAYOUTS
from daq.records import Columns, Event, Frames

log = logging.getLogger(__name__)

_SDK_LOGGER = "foxglove.log_sink_set"    # where foxglove-sdk reports a failed write
_COMPRESSION = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


class Recorder:
    def __init__(self, path: Path, metadata: dict[str, str],
                 attachments: dict[str, tuple[str, bytes]], chunk_size: int = 256 * 1024,
                 flush_interval_s: float = 1.0, compression: str = "zstd",
                 hand_over: bool = True):
        self.path = Path(path)
        # Hand the GIL to the receive loop between blocks of work (``time.sleep(0)``,
        # which costs ~90 µs here: only worth it when there is a receive loop).
        self._hand_over: Callable[[], None] = (lambda: time.sleep(0)) if hand_over \
            else (lambda: None)
        self.flush_interval = flush_interval_s
        self._q: queue.Queue[Any] = queue.Queue()
        self.messages = 0
        self.frames = 0
        self.failed: str | None = None
        for d in (self.path.parent, *self.path.parent.parents):
            if d.exists():
                if not d.is_dir():
                    raise RecordingError(f"{d} [recording.directory]: exists and is not a "
                                         "directory; recordings go into a directory")
                break
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # Claim the name first: a recording is never overwritten.
            with open(self.path, "xb"):
                pass
        except FileExistsError:
            raise RecordingError(f"{self.path}: exists; recordings are never overwritten") from None
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot create: {e.strerror}") from None
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(compression=_COMPRESSION[compression], chunk_size=chunk_size,
                                profile="")
        try:
            self._w = foxglove.open_mcap(str(self.path), allow_overwrite=True, context=self._ctx,
                                         writer_options=opts)
        except Exception as e:  # foxglove raises its own error types
            raise RecordingError(f"{self.path}: cannot create: {e}") from None
        logging.getLogger(_SDK_LOGGER).addFilter(self._sdk_log)
        self._chan: dict[str, foxglove.Channel] = {}
        for st in S.STREAMS:
            if st.channel is None:
                continue
            name, encoding, data = st.mcap_schema()
            self._chan[st.channel] = foxglove.Channel(
                st.channel, message_encoding=st.message_encoding, context=self._ctx,
                schema=foxglove.Schema(name=name, encoding=encoding, data=data))
        # The SDK's Channel.log checks the message type on every call; its base
        # channel takes bytes directly (measured 0.5 against 1.0 µs a message).
        self._log: dict[str, Callable[[bytes, int], None]] = {
            t: c.base.log for t, c in self._chan.items()}
        now = time.time_ns()
        self._w.write_metadata("ergorig", metadata)
        for name, (media, data) in attachments.items():
            self._w.attach(log_time=now, create_time=now, name=name, media_type=media, data=data)
        self._w.flush()
        self._last_flush = time.monotonic()
        self._closed = False
        self._plock = threading.Lock()
        self._pending: list[Columns | Frames | Event] = []
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    # --------------------------------------------------------------- producer side
    def put(self, item: Columns | Frames | Event) -> None:
        """Add a batch.  It goes to the writer thread at the next :meth:`commit`, or
        by itself within ``flush_interval_s / 4``."""
        with self._plock:
            if not self._closed:
                self._pending.append(item)

    def commit(self) -> None:
        """Hand everything put so far to the writer thread in one wake-up (the daemon
        commits once per slice, not once per channel)."""
        items = self._take()
        if items:
            self._q.put(items)

    def _take(self) -> list[Columns | Frames | Event]:
        with self._plock:
            items, self._pending = self._pending, []
        return items

    def drain(self) -> None:
        """Commit, and wait until the writer thread has written (or failed on) all of it:
        then :attr:`failed` says whether the recording holds everything so far."""
        self.commit()
        if self._thread.is_alive():
            self._q.join()

    # --------------------------------------------------------------- writer thread
    def _run(self) -> None:
        while True:
            queued = True
            try:
                item = self._q.get(timeout=self.flush_interval / 4)
            except queue.Empty:
                item = self._take()      # put but never committed: written all the same
                queued = False
            try:
                if item is _STOP:
                    break
                try:
                    self._write_all(item)
                except Exception as e:     # the flush itself: the thread must not die
                    log.exception("the recorder's writer failed")
                    self._fail(f"the writer failed ({type(e).__name__}: {e})")
            finally:
                if queued:
                    self._q.task_done()

    def _write_all(self, items: list[Any]) -> None:
        """Write one commit's items, and flush when the interval is up."""
        for one in items:
            if self.failed is not None:
                break
            try:
                self._write(one)
            except (OSError, RuntimeError) as e:
                self._fail(e)
            except Exception as e:      # a bug, or a value no MCAP can hold
                # Never a dead thread behind a recording that looks healthy: the
                # recording stops, says why, and the daemon exits non-zero (3).
                log.exception("the recorder could not write a %s item",
                              type(one).__name__)
                self._fail(f"could not write a {type(one).__name__} item "
                           f"({type(e).__name__}: {e})")
            # Hand the GIL back between items (each is one slice of one channel,
            # well under a millisecond of work), so that the receive loop never
            # waits a whole switch interval behind the recorder.
            self._hand_over()
        if self.failed is None and time.monotonic() - self._last_flush >= self.flush_interval:
            try:
                self._w.flush()
            except (OSError, RuntimeError) as e:
                self._fail(e)
            self._last_flush = time.monotonic()

    def _fail(self, e: BaseException | str) -> None:
        if self.failed is not None:
            return                      # said once
        full = getattr(e, "errno", None) == errno.ENOSPC or "StorageFull" in str(e)
        with contextlib.suppress(OSError):
            st = os.statvfs(self.path.parent)
            full = full or st.f_bavail * st.f_frsize < 1 << 20
        self.failed = f"{self.path}: recording stopped: " + ("disk full" if full else str(e))
        log.error(self.failed)

    def _sdk_log(self, record: logging.LogRecord) -> bool:
        """The SDK reports a failed write as a warning per message (thousands a second
        once the disk is full): the first one stops the recording, with our one error
        line; none is passed on."""
        msg = record.getMessage()
        if "error logging message" not in msg:
            return True
        self._fail(msg.split("error logging message:", 1)[-1].strip())
        return False

    def _write(self, item: Any) -> None:
        if isinstance(item, Columns):
            log_ = self._log[item.channel]
            times = item.log_time_ns.tolist()
            n = len(times)
            lay = CDR_LAYOUTS.get(item.channel)
            # In blocks, handing the GIL back between them: a slice of a per-sample
            # channel is a millisecond or more of work, which the receive loop must
            # not wait behind.
            for a in range(0, n, _BLOCK):
                b = min(a + _BLOCK, n)
                block = item.fields if (a, b) == (0, n) else {
                    k: v[a:b] if np.ndim(v) else v for k, v in item.fields.items()}
                msgs = json_rows(block, b - a) if lay is None else lay.pack(block, b - a)
                for msg, lt in zip(msgs, times[a:b], strict=True):
                    log_(msg, lt)
                if b < n:
                    self._hand_over()
            self.messages += n
        elif isinstance(item, Frames):
            if not len(item.ids):
                return
            msg = S.CAN_FRAMES_CDR.pack({"timestamp": item.timestamp, "id": item.ids,
                                "extended": item.extended, "dlc": item.dlc, "data": item.data,
                                "error": item.error})
            self._log[S.CAN_FRAMES.ch](msg, int(item.log_time_ns[0]))
            self.messages += 1
            self.frames += len(item.ids)
        elif isinstance(item, Event):
            self._chan[item.channel].log(_dumps(item.obj), log_time=item.log_time_ns)
            self.messages += 1

    def close(self) -> None:
        """Drain the queue and finalise the file (summary, indexes)."""
        with self._plock:
            if self._closed:
                return
            self._closed = True
        self.commit()
        self._q.put(_STOP)
        self._thread.join()
        try:
            self._w.close()
        except (OSError, RuntimeError) as e:
            if self.failed is None:
                self._fail(e)
        for ch in self._chan.values():
            with contextlib.suppress(Exception):
                ch.close()
        logging.getLogger(_SDK_LOGGER).removeFilter(self._sdk_log)


_STOP = object()
_BLOCK = 256    # rows written between two hand-overs of the GIL


def json_rows(fields: dict[str, Any], n: int) -> list[bytes]:
    """One JSON object per row of equal-length columns.

    Numeric columns (the per-sample signals) are serialised in one orjson call
    per column, split into values and keyed row by row through a template:
    numbers, ``null`` and booleans hold no commas, so the split is exact.
    Anything else goes row by row.
    """
    if n == 0:
        return []
    keys = list(fields)
    cols = [np.asarray(fields[k]) for k in keys]
    if not all(c.ndim == 1 and len(c) == n and c.dtype.kind in "biuf" for c in cols):
        lists = [c.tolist() for c in cols]
        return [_dumps({k: c[i] for k, c in zip(keys, lists, strict=True)}) for i in range(n)]
    tmpl = _template(tuple(keys))
    return list(map(tmpl.__mod__, zip(*(_values(c) for c in cols), strict=True)))


def _values(col: np.ndarray) -> list[bytes]:
    """The JSON text of each value of a numeric column, as per-row orjson would write it."""
    if col.dtype in (np.float64, np.int64, np.bool_):
        blob = orjson.dumps(np.ascontiguousarray(col), option=orjson.OPT_SERIALIZE_NUMPY)
    else:   # other widths: through Python numbers, as the row-by-row path does
        blob = orjson.dumps(col.tolist())
    return blob[1:-1].split(b",")


@functools.cache
def _template(keys: tuple[str, ...]) -> bytes:
    return b"{" + b",".join(orjson.dumps(k) + b":%b" for k in keys) + b"}"


def _dumps(obj: dict[str, Any]) -> bytes:
    # NaN is not JSON: orjson writes null, which is how a missing value is recorded.
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
