"""The daemon's fault-detection stage: the nodes' heartbeats.

Stage: detect faults.  Thread ownership: the slice thread only.

A node is lost when it has been silent for the timeout by the data's own
clock (the other nodes' samples go on), or by the wall clock while the whole
bus is quiet (a dead bus has no data clock).  A slow machine, or a replay
slower than real time whose frames keep coming, loses no heartbeat.  The
other fault rules live where their data is: frame faults in
:mod:`daq.decode`, sample faults in :mod:`daq.validate`, sequence faults in
:mod:`daq.sequence`, an unplugged potentiometer in :mod:`daq.derive`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from daq import codec as C

Events = list[tuple[str, dict[str, Any]]]


class HeartbeatWatch:
    def __init__(self, timeout_s: float):
        self.timeout = timeout_s
        self.last: dict[int, tuple[float, float]] = {}   # id → (wall, data time) last seen
        self.lost_now: set[int] = set()
        self.lost: dict[str, int] = {n: 0 for n in C.HEARTBEATS.values()}

    def seen(self, fid: int, data_t: np.ndarray, wall: float) -> Events:
        """Heartbeat frames of node ``fid``, at these places on the data clock."""
        events: Events = []
        name = C.HEARTBEATS[fid]
        seen = self.last.get(fid)
        if seen is not None and fid not in self.lost_now:
            # A silence longer than the timeout by the data's clock, begun and ended
            # within what one slice brought (a large slice, a loaded machine), is
            # a loss all the same.
            gaps = np.diff(np.concatenate([[seen[1]], data_t]))
            if (gaps > self.timeout).any():
                self._lose(fid, events)
        self.last[fid] = (wall, float(data_t[-1]))
        if fid in self.lost_now:
            self.lost_now.discard(fid)
            events.append(("heartbeat_restored", {"node": name}))
        return events

    def check(self, wall: float, data_now: float, quiet: bool) -> Events:
        """Every node against the timeout, now (``quiet``: the bus brought nothing for
        the timeout, so the wall clock judges)."""
        events: Events = []
        for fid in C.HEARTBEATS:
            seen = self.last.get(fid)
            if seen is None or fid in self.lost_now:
                continue
            w, d = seen
            if data_now - d > self.timeout or (quiet and wall - w > self.timeout):
                self._lose(fid, events)
        return events

    def bus_silent(self, seconds: float) -> Events:
        """The whole bus was silent this long (a bus outage): every node seen before
        that is not already lost has lost its heartbeat, whichever slice the silence
        fell in (placing heartbeats inside one slice could hide it)."""
        events: Events = []
        if seconds > self.timeout:
            for fid in self.last:
                if fid not in self.lost_now:
                    self._lose(fid, events)
        return events

    def _lose(self, fid: int, events: Events) -> None:
        name = C.HEARTBEATS[fid]
        self.lost_now.add(fid)
        self.lost[name] += 1
        events.append(("heartbeat_lost", {"node": name}))
