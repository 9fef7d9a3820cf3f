"""The daemon's one output: (stream, batch) → Zenoh, the recording and the live view.

Stage: output.  Thread ownership: called from the slice thread (batches,
status, events) and from the receive thread (brake commands and their
events); the publisher, the recorder's queue and the live view take either.

Which of them a stream goes to is the stream table's
(:mod:`contract.streams`): a stream with a key suffix is published, one
with an MCAP channel is recorded (and offered to the live view).  A stream
that the low-latency path publishes sample by sample (``live``) is only
recorded here while that path runs.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Protocol

import numpy as np

from contract import streams as S
from contract.streams import Stream
from daq.clock import LogClock
from daq.publisher import Publisher
from daq.recorder import Recorder
from daq.records import Columns, Event, Frames

log = logging.getLogger(__name__)


class LiveSink(Protocol):
    """A live viewer fed from the slices (see ``daq.liveview``)."""

    def columns(self, channel: str, log_ns: np.ndarray, fields: dict[str, Any]) -> None: ...

    def event(self, channel: str, log_ns: int, obj: dict[str, Any]) -> None: ...


class Output:
    def __init__(self, publisher: Publisher | None, recorder: Recorder | None,
                 view: LiveSink | None, clock: LogClock, live_path: bool = False):
        self.pub = publisher
        self.rec = recorder
        self.view = view
        self.clock = clock
        self.live_path = live_path      # the low-latency path publishes the live streams

    @property
    def recording(self) -> bool:
        return self.rec is not None or self.view is not None

    def batch(self, stream: Stream, fields: dict[str, Any], t: np.ndarray,
              publish: dict[str, Any] | None = None) -> None:
        """Equal-length columns of one stream at session times ``t`` (s); ``publish`` is
        the Zenoh payload where it differs (a cycle's number once, not per sample)."""
        if self.pub is not None and stream.suffix is not None and \
                not (stream.live and self.live_path):
            self.pub.put_batch(stream.suffix, fields if publish is None else publish)
        if stream.channel is not None and self.recording:
            self._record(Columns(stream.channel, self.clock.of_t(t), fields))

    def obj(self, stream: Stream, obj: dict[str, Any], publish: Any = None) -> None:
        """One JSON object now (a status, a command); ``publish`` is what goes on Zenoh
        if it differs from what is recorded."""
        if stream.channel is not None and self.recording:
            self._record(Event(stream.channel, self.clock.now_ns(), obj))
        if self.pub is not None and stream.suffix is not None:
            self.pub.put_json(stream.suffix, obj if publish is None else publish)

    def event(self, kind: str, **info: Any) -> None:
        """A state change: recorded on ``/events``, published on ``status``."""
        log.info("event %s %s", kind, info)
        obj = {"event": kind, **info, "t": time.time()}
        if self.recording:
            self._record(Event(S.EVENTS.ch, self.clock.now_ns(), obj))
        if self.pub is not None:
            self.pub.put_json(S.STATUS.topic, {"event": obj})

    def frames(self, raw: Frames) -> None:
        if self.rec is not None:
            self.rec.put(raw)

    def commit(self) -> None:
        if self.rec is not None:
            self.rec.commit()    # the slice's recordings, in one hand-over

    def _record(self, item: Columns | Event) -> None:
        """To the recorder, and (decimated) to the live view."""
        if self.rec is not None:
            self.rec.put(item)
        v = self.view
        if v is not None:
            if isinstance(item, Columns):
                v.columns(item.channel, item.log_time_ns, item.fields)
            else:
                v.event(item.channel, item.log_time_ns, item.obj)
