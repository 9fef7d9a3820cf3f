"""The session's one log clock: the time base of every message the daemon logs.

Owned by the daemon and read by the decode stage (frame timestamps), the output
stage (sample times) and the status part (statuses and events)."""

from __future__ import annotations

import time

import numpy as np


class LogClock:
    """The session's log-time base: adapter timestamps and sample times → ns."""

    def __init__(self) -> None:
        self.t0_ns: int | None = None
        self.ts0: float | None = None
        # The newest log time given out, and the wall clock's reading when it was.
        self._newest: tuple[int, int] | None = None

    def start(self, ts0: float) -> None:
        if self.ts0 is None:
            self.ts0 = ts0
            self.t0_ns = time.time_ns()

    def of_t(self, t: np.ndarray) -> np.ndarray:
        """Log times of session times ``t`` (s since the first sample)."""
        base = self.t0_ns if self.t0_ns is not None else time.time_ns()
        return self._seen(base + np.rint(np.asarray(t) * 1e9).astype(np.int64))

    def of_ts(self, ts: np.ndarray) -> np.ndarray:
        """Log times of (repaired) adapter timestamps."""
        base = self.t0_ns if self.t0_ns is not None else time.time_ns()
        ts0 = self.ts0 if self.ts0 is not None else float(ts[0])
        return self._seen(base + np.rint((ts - ts0) * 1e9).astype(np.int64))

    def _seen(self, ns: np.ndarray) -> np.ndarray:
        if ns.size:
            top = int(ns.max())
            newest = self._newest
            if newest is None or top > newest[0]:
                self._newest = (top, time.time_ns())
        return ns

    def now_ns(self) -> int:
        """Now, on the data's clock: the newest log time given out plus the wall time
        since.  A status or event is stamped with it, not with the wall clock, so that
        it sits beside the samples it was raised with: in a session processed faster
        than real time (a virtual rig, a replay) the wall clock falls seconds behind
        the samples' times, and an adapter's clock drifts from the PC's.  Through a
        bus outage the stamps still advance."""
        newest = self._newest
        if newest is None:
            return time.time_ns()
        return newest[0] + time.time_ns() - newest[1]
