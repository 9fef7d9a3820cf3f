"""The daemon's receive stage: the bus → the live path, the control part and slices.

Stage: receive.  Thread ownership: :meth:`Receiver.run` is the receive
thread; it starts the slice thread (``daq-slices``) and hands it work only
as messages through a bounded queue: a :class:`Slice` of frames (with the
live path's first sample index), or ``None`` (the bus is quiet: do the
housekeeping).

One ``recv`` per frame, nothing else per frame: each frame goes to the
low-latency live path (:class:`daq.livepath.LivePath`) and the control part,
then into the current slice.  A slice is handed over after ``slice_s`` or
4,096 frames, so the slice path's fixed cost per call is paid 10 times a
second rather than 1,000, and its milliseconds of work never hold up the
next frame.  Bus errors (bus-off and friends: SocketCAN restarts the
controller) are counted and said once; the loop keeps receiving.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from daq.controlpart import ControlPart
from daq.livepath import LivePath

log = logging.getLogger(__name__)

SLICE_BACKLOG = 4   # slices queued for the slice thread at most (0.4 s in real time)
MAX_SLICE = 4096    # frames
_STOP = object()    # ends the slice thread


@dataclass
class Slice:
    frames: list[can.Message]
    index0: int | None         # the live path's first sample, once it has one


class Receiver:
    def __init__(self, bus: can.BusABC, slice_s: float, clock: Callable[[], float],
                 live: LivePath | None, control: ControlPart | None,
                 on_slice: Callable[[Slice | None], None],
                 event: Callable[..., None]):
        self.bus = bus
        self.slice_s = slice_s
        self.clock = clock
        self.live = live
        self.control = control if control is not None and control.control is not None else None
        self.on_slice = on_slice          # runs on the slice thread
        self.event = event
        self.bus_errors = 0
        self._down = False

    def run(self, stop: threading.Event, end: float | None) -> None:
        """Receive until ``stop`` is set or the clock passes ``end``."""
        slices: queue.Queue[Any] = queue.Queue(maxsize=SLICE_BACKLOG)
        # Bounded: a slice thread that falls behind holds the receive loop back (and,
        # as fast as possible, the simulator through the bus queue) instead of letting
        # cycles, and so the road load's cadence, lag ever further behind the samples.
        errors: list[BaseException] = []
        worker = threading.Thread(target=self._slices, args=(slices, errors),
                                  name="daq-slices", daemon=True)
        worker.start()

        def put(item: Any) -> None:
            while worker.is_alive():          # a slice thread that died takes nothing more
                try:
                    slices.put(item, timeout=0.1)
                    return
                except queue.Full:
                    continue

        live, ctl, clock, slice_s, bus = self.live, self.control, self.clock, self.slice_s, \
            self.bus
        poll = 0.01 if ctl is not None else 0.05   # a brake to release needs a watchdog
        pending: list[can.Message] = []
        due = math.inf
        while not stop.is_set():
            now = clock()
            if end is not None and now >= end:
                break
            timeout = min(max(due - now, 0.0), poll) if pending else poll
            try:
                m = bus.recv(timeout=timeout)
                idle = m is None
                if m is not None and self._down:
                    self._down = False
                    log.warning("bus recovered")
                    self.event("bus_recovered")
                while m is not None:
                    if live is not None:
                        live.feed_one(m)
                    if ctl is not None:
                        ctl.frame(m)
                    if not pending:
                        due = clock() + slice_s
                    pending.append(m)
                    if len(pending) >= MAX_SLICE or clock() >= due:
                        break
                    m = bus.recv(timeout=0.0)    # whatever else is waiting, without blocking
            except can.CanError as e:
                self.bus_errors += 1
                if not self._down:
                    self._down = True
                    log.warning("bus error: %s — retrying", e)
                    self.event("bus_error", error=str(e))
                time.sleep(0.01)
                continue
            if ctl is not None:
                ctl.watchdog()
            if pending and (len(pending) >= MAX_SLICE or clock() >= due):
                put(Slice(pending, live.index0 if live is not None else None))
                pending = []
            elif idle and slices.empty():
                put(None)           # heartbeats and status while the bus is quiet
            if errors:
                break
        if pending:
            put(Slice(pending, live.index0 if live is not None else None))
        put(_STOP)
        worker.join()
        if errors:
            raise errors[0]

    def _slices(self, q: queue.Queue[Any], errors: list[BaseException]) -> None:
        """The slice thread: the vectorised path and the housekeeping."""
        while True:
            item = q.get()
            if item is _STOP:
                return
            try:
                self.on_slice(item)
            except BaseException as e:   # re-raised by run()
                errors.append(e)
                return
