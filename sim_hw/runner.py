"""Drive a :class:`~sim_hw.rig.VirtualRig` onto a python-can bus.

Real-time mode paces frames on the 1 kHz sample clock (frames of sample k
are sent at t_start + (k+1)·1 ms, as hardware sends a sample once it has
been measured).  As-fast-as-possible mode sends blocks back to back with
simulated timestamps; a bounded receive queue on the daemon's side gives
back-pressure; ``pace`` caps it at that many times real time, and ``gate``
(the last sample a consumer downstream has seen) holds it at most
``GATE_LEAD`` samples ahead of that consumer: the calibration wizard's live
subscription sees every batch, and nothing queues up for it.

:meth:`SimRunner.at` schedules what an operator does for a given sample: it takes
effect exactly there, however fast the simulator runs.  With a gate and no
patience (``patience_s=None``) the simulator never steps a sample at or beyond
``gate() + GATE_LEAD``, so a change scheduled at ``gate() + GATE_LEAD`` is never in
the past: the virtual lab's decisions depend on its data, not on the wall clock.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from contract.errors import ProtocolError
from daq import codec as C
from sim_hw.faults import FaultInjector
from sim_hw.rig import DT, VirtualRig

log = logging.getLogger(__name__)

GATE_LEAD = 2000    # samples the simulator may run ahead of a gated consumer
GATE_PATIENCE_S = 1.0   # ... and after this long without it moving, one block more


class SimRunner(threading.Thread):
    def __init__(self, rig: VirtualRig, bus: can.BusABC, *, realtime: bool = True,
                 duration_s: float | None = None, stop: threading.Event | None = None,
                 block: int | None = None, pace: float | None = None,
                 gate: Callable[[], int] | None = None,
                 patience_s: float | None = GATE_PATIENCE_S):
        super().__init__(name="virtual-rig", daemon=True)
        self.pace = pace
        self.gate = gate
        self.patience_s = patience_s
        self._actions: list[tuple[int, int, Callable[[], Any]]] = []   # (sample, order, what)
        self._order = itertools.count()
        self._actions_lock = threading.Lock()
        self.rig = rig
        self.bus = bus
        self.realtime = realtime
        self.duration = duration_s
        self.stop_event = stop or threading.Event()
        self.block = block or (1 if realtime else 100)
        self.done = threading.Event()
        self.sent = 0
        self.error: BaseException | None = None
        self.late_ms_max = 0.0
        self.commands = 0
        self.suppressed = 0        # frames an outage kept off the bus
        self.silent_samples = 0    # samples they belonged to
        self.outages = 0           # episodes
        self.injector = (FaultInjector(rig.cfg.faults, rig.codec) if rig.cfg.faults.inject
                         else None)
        self.bad_commands = 0

    def run(self) -> None:
        try:
            self._run()
        except BaseException as e:  # surfaced by the composition, never silently lost
            self.error = e
            log.exception("virtual rig stopped")
        finally:
            self.done.set()

    def _run(self) -> None:
        n_total = None if self.duration is None else round(self.duration / DT)
        k = 0
        start = time.perf_counter()
        wall0 = time.time()
        send = self.bus.send
        was_silent = False
        silent_from, silent_n = 0.0, 0
        while not self.stop_event.is_set() and (n_total is None or k < n_total):
            n = self.block if n_total is None else min(self.block, n_total - k)
            if not self.realtime:
                if self.gate is not None and self.patience_s is None:
                    n = self._within_gate(k, n)
                    if n == 0:
                        continue        # stopped while held
                n = self._until_next_action(k, n)
            if self.realtime:
                due = start + (k + n) * DT
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:
                    self.late_ms_max = max(self.late_ms_max, -delay * 1e3)
                frames = self.rig.step_block(n, t_wall0=wall0 + k * DT)
            else:
                # A consumer that lost what was sent (it subscribed late, or its link
                # dropped a batch) would wait for samples the gate holds back: after
                # GATE_PATIENCE_S without it moving, the simulator goes on a block.
                held_since, seen = time.perf_counter(), None
                while self.gate is not None and self.patience_s is not None \
                        and self.gate() < k - GATE_LEAD and not self.stop_event.is_set():
                    now_seen = self.gate()
                    if now_seen != seen:
                        held_since, seen = time.perf_counter(), now_seen
                    elif time.perf_counter() - held_since > self.patience_s:
                        break
                    time.sleep(0.005)
                if self.pace is not None:
                    ahead = start + (k + n) * DT / self.pace - time.perf_counter()
                    if ahead > 0:
                        time.sleep(ahead)
                frames = self.rig.step_block(n)
            silent = self._silent(k, n)
            if self.injector is not None and not silent:   # what never reaches the bus
                frames = self.injector.apply(frames, k)    # is not injected into
            if silent:
                self.suppressed += len(frames)
                self.silent_samples += n
                if not was_silent:
                    self.outages += 1
                    silent_from, silent_n = time.perf_counter(), 0
                silent_n += n
                was_silent = True
                frames = []
            else:
                if self.realtime:
                    if was_silent:
                        # An outage is a silence on the wire as long as the samples it
                        # held, even where the simulator had fallen behind its schedule
                        # (a loaded machine): the frames after it come no sooner.
                        rest = silent_from + silent_n * DT - time.perf_counter()
                        if rest > 0:
                            time.sleep(rest)
                    # On the bus now: stamped as they go out, as an adapter stamps a
                    # frame it receives (the schedule above is when they were due).
                    shift = time.time() - (n - 1) * DT - (wall0 + k * DT)
                    for f in frames:
                        f.timestamp += shift
                was_silent = False
            for f in frames:
                send(f)
            self.sent += len(frames)
            k += n
            self._commands()

    def at(self, k: int, action: Callable[[], Any]) -> int:
        """Run ``action`` (a change to the rig) just before sample ``k`` is stepped, or
        before the next block if the simulator is already past it; returns ``k``."""
        with self._actions_lock:
            heapq.heappush(self._actions, (k, next(self._order), action))
        return k

    def _until_next_action(self, k: int, n: int) -> int:
        """Run the actions due at ``k``; the block's length, cut at the next one."""
        while True:
            with self._actions_lock:
                if not self._actions or self._actions[0][0] > k:
                    nxt = self._actions[0][0] if self._actions else None
                    break
                _, _, action = heapq.heappop(self._actions)
            action()
        return n if nxt is None else min(n, nxt - k)

    def _within_gate(self, k: int, n: int) -> int:
        """Wait until the block of ``n`` samples from ``k`` is inside the gate (every
        sample ``< gate() + GATE_LEAD``); ``n``, or 0 if stopped while held.  Whole
        blocks only: where a block ends decides the order of the rig's random draws,
        so it must not depend on when the gate moved."""
        assert self.gate is not None
        while not self.stop_event.is_set():
            if self.gate() + GATE_LEAD - k >= n:
                return n
            time.sleep(0.002)
        return 0

    def fault_report(self) -> dict[str, Any]:
        """What was injected, exactly, and how many samples it removed or spoiled
        (empty when nothing was)."""
        inj = self.injector
        if inj is None and not self.outages:
            return {}
        return {"injected": {**(dict(inj.injected) if inj is not None else {}),
                             **({"outage": self.outages} if self.outages else {})},
                "affected_samples": (len(inj.affected) if inj is not None else 0)
                + self.silent_samples}

    def _silent(self, k: int, n: int) -> bool:
        """Whether samples k … k+n fall in an injected outage (the whole block is)."""
        t = k * DT
        return any(o.at_s <= t < o.at_s + o.duration_s for o in self.rig.cfg.faults.outages)

    def _commands(self) -> None:
        """Act on the daemon's BRAKE_CMD frames (the brake node's job)."""
        bus, codec = self.bus, self.rig.codec
        while True:
            m = bus.recv(timeout=0)
            if m is None:
                return
            fid = m.arbitration_id
            if fid not in (C.BRAKE_CMD, C.SERVO_CMD):
                continue
            try:
                v = codec.decode(fid, bytes(m.data))
            except ProtocolError:
                self.bad_commands += 1
                continue
            if fid == C.BRAKE_CMD:
                self.rig.command_brake(v["Position"], int(v["Mode"]))
            else:
                self.rig.command_servo(v["SpeedSetpoint"], int(v["Mode"]))
            self.commands += 1
