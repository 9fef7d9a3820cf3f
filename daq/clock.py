"""The session's one log clock: the time base of every message the daemon logs.

Owned by the daemon and read by the decode stage (frame timestamps), the output
stage (sample times) and the status part (statuses and events)."""

from __future__ import annotations

import time

import numpy as np


class LogClock:
    """The session's log-time base: sample times → ns since the epoch.

    One clock for everything the daemon logs.  Samples are logged at the session's
    start (the wall time of its first frame) plus their own time on the 1 kHz
    sample clock; statuses, events and raw frames at :meth:`now_ns`, the data's now.
    An adapter's timestamps never set a log time: they are untrusted input (a frame
    stamped +inf, 1e18 or an hour ahead once moved every later status and frame, or
    stopped the recorder), and the sample clock is the one a single frame cannot
    move."""

    def __init__(self) -> None:
        self.t0_ns: int | None = None
        # The newest log time given out, and the wall clock's reading when it was.
        self._newest: tuple[int, int] | None = None
        self._last_now = 0

    def start(self) -> None:
        """The session's first frame is here: its wall time is the samples' origin."""
        if self.t0_ns is None:
            self.t0_ns = time.time_ns()

    def of_t(self, t: np.ndarray) -> np.ndarray:
        """Log times of session times ``t`` (s since the first sample)."""
        base = self.t0_ns if self.t0_ns is not None else time.time_ns()
        return self._seen(base + np.rint(np.asarray(t) * 1e9).astype(np.int64))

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
        bus outage the stamps still advance, and they never go back."""
        newest = self._newest
        now = time.time_ns() if newest is None else newest[0] + time.time_ns() - newest[1]
        # Never back: after a stall of the wall clock's side (a loaded machine, an
        # unpaced session) the wall time since the newest sample ran ahead of the
        # data, and the next slice's samples, newer, would give an earlier now.
        self._last_now = max(self._last_now, now)
        return self._last_now
