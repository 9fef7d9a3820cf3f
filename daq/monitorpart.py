"""The model monitor beside the daemon (``--monitor``; docs/monitor.md).

Stage: beside output.  The slice thread hands each slice's samples (time, crank
angle, torque, flags) and potentiometer readings to a worker process of its
own, through a bounded queue it never waits on: the monitor's simulations and
diagnoses never run on the daemon's 1 kHz path, nor hold its GIL.  The worker
runs :class:`pipeline.monitor.ModelMonitor` and each event's diagnosis, and
sends back plain dicts; the slice thread publishes them (signed, as all the
daemon's data) on ``model/mismatch`` and ``model/events``, records them on
``/model/mismatch`` and ``/model/events``, and logs one line per event and
diagnosis for the operator's terminal.

A slice the queue has no room for is counted (``monitor.dropped_samples`` in
the status) and reaches the monitor as flagged samples, never as a gap in the
clock.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing
import os
import queue
import signal
from typing import TYPE_CHECKING, Any

import numpy as np

from contract import streams as S
from daq.output import Output

if TYPE_CHECKING:
    from pipeline.models import DriveParams
    from pipeline.monitor import MonitorSettings

log = logging.getLogger(__name__)

#: Slices (100 ms each) the queue to the worker holds: five minutes, far more than a
#: diagnosis (a second) keeps it from reading.
QUEUE_SLICES = 3000
#: How long the daemon waits, at its stop, for the worker to judge what it was sent, by
#: default (``monitor.finish_s`` in the rig config).
FINISH_S = 60.0
#: The worker's niceness above the daemon's.
NICE = 10
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _worker(params: DriveParams, dt: float, settings: MonitorSettings, inq: Any,
            outq: Any) -> None:
    """The monitor's process: samples in, cycles, events and diagnoses out."""
    from pipeline.monitor import ModelMonitor

    signal.signal(signal.SIGINT, signal.SIG_IGN)    # the daemon stops it, when it stops
    # Background work: where the cores are short, the scheduler serves the daemon first.
    with contextlib.suppress(OSError):
        os.nice(NICE)
    try:
        _judge_all(ModelMonitor(params, dt, settings), settings, inq, outq)
    except Exception as e:          # said where the operator reads, then the worker ends
        outq.put(("error", {"description": f"{type(e).__name__}: {e}"}))
    outq.put(None)


def _judge_all(mon: Any, settings: MonitorSettings, inq: Any, outq: Any) -> None:
    from pipeline.monitor import CycleMismatch, DiagnosisInput, ModelEvent, diagnose
    from pipeline.recording import hold_last

    pot_seq = np.zeros(0, np.int64)
    pot_val = np.zeros(0)
    last = math.nan
    nxt: int | None = None       # the sample expected next
    while (m := inq.get()) is not None:
        if m[0] == "pot":
            pot_seq = np.concatenate([pot_seq, m[1]])
            pot_val = np.concatenate([pot_val, m[2]])
            continue
        _, idx, t, angle, torque, ok = m
        if not len(idx):
            continue
        if nxt is not None and idx[0] > nxt:
            # A slice the queue had no room for: its samples, flagged, on the clock.
            gap = np.arange(nxt, idx[0])
            nan = np.full(len(gap), math.nan)
            idx = np.concatenate([gap, idx])
            t = np.concatenate([t[0] - (idx[len(gap)] - gap) * mon.dt, t])
            angle, torque = np.concatenate([nan, angle]), np.concatenate([nan, torque])
            ok = np.concatenate([np.zeros(len(gap), bool), ok])
        nxt = int(idx[-1]) + 1
        t_eff = hold_last(pot_seq, pot_val, idx, last) if len(pot_seq) else np.full(
            len(idx), last)
        if len(pot_seq):            # only the newest reading is needed from here on
            keep = pot_seq <= idx[-1]
            if keep.any():
                last = float(pot_val[keep][np.argmax(pot_seq[keep])])
            pot_seq, pot_val = pot_seq[~keep], pot_val[~keep]
        for x in mon.add(t, angle, torque, t_eff, ok):
            if isinstance(x, CycleMismatch):
                outq.put(("cycle", x.to_dict()))
            elif isinstance(x, ModelEvent):
                outq.put(("event", {**x.to_dict(), "description": x.describe()}))
            elif isinstance(x, DiagnosisInput):
                d = diagnose(x, settings)
                outq.put(("event", {"kind": "diagnosis", **d.to_dict(),
                                    "description": d.describe()}))


class MonitorPart:
    """The worker process, its two queues, and what comes back."""

    def __init__(self, params: DriveParams, dt: float, settings: MonitorSettings,
                 out: Output, finish_s: float = FINISH_S):
        self.finish_s = finish_s
        ctx = multiprocessing.get_context("spawn")    # a fork would copy Zenoh's threads
        self.out = out
        self._in = ctx.Queue(QUEUE_SLICES)
        self._out = ctx.Queue()
        self._proc = ctx.Process(target=_worker, args=(params, dt, settings, self._in,
                                                       self._out),
                                 name="ergorig-monitor", daemon=True)
        # One BLAS thread in the worker: its pool's threads are made as numpy is imported,
        # before the worker can lower its priority, and would compete with the daemon on
        # every core at its own.  A spawned child takes the environment it starts with.
        saved = {k: os.environ.get(k) for k in BLAS_THREADS}
        os.environ.update(dict.fromkeys(BLAS_THREADS, "1"))
        try:
            self._proc.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self.dropped = 0
        self.cycles = 0
        self.events: list[dict[str, Any]] = []
        self.error: str | None = None
        self._closed = False
        self._finished = False      # the worker's last message (None) has been read

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    # ----------------------------------------------------------- slice thread
    def samples(self, idx: np.ndarray, t: np.ndarray, angle_deg: np.ndarray,
                torque: np.ndarray, flags: np.ndarray) -> None:
        self._send(("s", np.asarray(idx, np.int64), np.asarray(t, float),
                    np.asarray(angle_deg, float), np.asarray(torque, float),
                    np.asarray(flags) == 0), len(idx))

    def pot(self, idx: np.ndarray, t_eff: np.ndarray) -> None:
        self._send(("pot", np.asarray(idx, np.int64), np.asarray(t_eff, float)), 0)

    def _send(self, m: tuple, n: int) -> None:
        if self._closed:
            return
        try:
            self._in.put_nowait(m)
        except queue.Full:
            self.dropped += n

    def poll(self) -> None:
        """Publish and record whatever the worker has sent back."""
        while True:
            try:
                m = self._out.get_nowait()
            except queue.Empty:
                return
            if m is None:
                self._finished = True
                return
            self._emit(*m)

    def _emit(self, kind: str, obj: dict[str, Any]) -> None:
        if kind == "error":
            self.error = obj["description"]
            log.error("model monitor: its worker failed (%s); acquisition goes on without "
                      "it", self.error)
            return
        if kind == "cycle":
            self.cycles += 1
            self.out.obj(S.MODEL_MISMATCH, obj)
            return
        self.events.append(obj)
        self.out.obj(S.MODEL_EVENTS, obj)
        log.warning("model monitor: %s", obj["description"])

    @property
    def out_of_model(self) -> bool:
        """The last change of state was a mismatch (a diagnosis changes no state)."""
        states = [e["kind"] for e in self.events if e["kind"] in ("mismatch", "within")]
        return bool(states) and states[-1] == "mismatch"

    def status(self) -> dict[str, Any]:
        return {"cycles": self.cycles, "dropped_samples": self.dropped,
                "events": sum(e["kind"] == "mismatch" for e in self.events),
                "out_of_model": self.out_of_model,
                "worker_alive": self._proc.is_alive(), "error": self.error}

    # ----------------------------------------------------------- the stop
    def close(self) -> None:
        """Let the worker judge what it was sent (up to ``finish_s``), publish what
        it sends back, and reap it."""
        if self._closed:
            return
        self._closed = True
        if not self._finished:
            with contextlib.suppress(queue.Full):
                self._in.put(None, timeout=self.finish_s)
        waited = 0.0
        while not self._finished:
            try:
                m = self._out.get(timeout=1.0)
            except queue.Empty:
                waited += 1.0
                if not self._proc.is_alive():
                    log.error("model monitor: its worker ended before it had judged all "
                              "it was sent")
                    break
                if waited >= self.finish_s:
                    log.error("model monitor: its worker did not finish in %g s; stopped",
                              waited)
                    break
                continue
            if m is None:
                break
            self._emit(*m)
        self._finished = True
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()
        for q in (self._in, self._out):
            q.close()
            q.join_thread()
