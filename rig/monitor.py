"""The model monitor on a running rig (``ergorig monitor --rig ID``): the daemon's
complete, flagged streams (crank angle, crank torque, the potentiometer's T_Eff)
read over Zenoh, checked against the daemon's signature, and fed to
:class:`pipeline.monitor.ModelMonitor` in its own process, never on the
daemon's 1 kHz path.

The streams arrive one slice (100 ms) at a time, a little late; the monitor
takes every sample up to the last one both the angle and the torque have
delivered, with a gap (a lost slice) as flagged samples, and the resistance held
from one potentiometer reading to the next.  An event's diagnosis (a second or
two of fitting) runs in a worker process of its own, so that the cycles go on
being judged meanwhile.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

import numpy as np

from calibration.files import load_calibration
from calibration.wizard import RigLink
from contract import streams as S
from contract.config import load_config
from contract.errors import LinkError
from contract.signing import Verifier
from daq.config import ZenohConfig
from daq.datakey import client_key
from daq.publisher import open_session
from pipeline.monitor import (
    CycleMismatch,
    DiagnosisInput,
    ModelDiagnosis,
    ModelEvent,
    ModelMonitor,
    MonitorSettings,
    diagnose,
    drive_params,
)
from pipeline.recording import hold_last
from rig.config import RigConfig
from rig.session import nominal_drive


class LiveMonitor:
    """The monitor over one rig's :class:`calibration.wizard.RigLink`."""

    def __init__(self, link: RigLink, monitor: ModelMonitor, nominal: Any = None):
        self.link = link
        self.monitor = monitor
        self.nominal = nominal      # the NominalDrive the monitor's drive came from
        self.next_seq = 0
        self._t_eff = math.nan
        self.samples = 0
        self._pool: ProcessPoolExecutor | None = None
        self._diagnoses: list[Future[ModelDiagnosis]] = []

    def poll(self) -> list[CycleMismatch | ModelEvent | ModelDiagnosis]:
        """Feed the monitor what has arrived since the last poll; with it, the
        diagnoses finished since."""
        out: list[CycleMismatch | ModelEvent | ModelDiagnosis] = []
        for x in self._feed():
            if isinstance(x, DiagnosisInput):
                if self._pool is None:      # spawned: a fork would copy Zenoh's threads
                    self._pool = ProcessPoolExecutor(
                        1, mp_context=multiprocessing.get_context("spawn"))
                self._diagnoses.append(self._pool.submit(
                    diagnose, x, self.monitor.settings))
            else:
                out.append(x)
        return out + self._finished(wait=False)

    def _finished(self, wait: bool) -> list[ModelDiagnosis]:
        done = [f for f in self._diagnoses if wait or f.done()]
        self._diagnoses = [f for f in self._diagnoses if f not in done]
        return [f.result() for f in done]

    def finish(self) -> list[ModelDiagnosis]:
        """The diagnoses still being worked out, waited for."""
        return self._finished(wait=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _feed(self) -> list[CycleMismatch | ModelEvent | DiagnosisInput]:
        ang = self.link.arrays(S.CRANK_ANGLE.topic, self.next_seq)
        tq = self.link.arrays(S.CRANK_TORQUE.topic, self.next_seq)
        if not ang or not tq or not len(ang["seq"]) or not len(tq["seq"]):
            return []
        up_to = int(min(ang["seq"].max(), tq["seq"].max()))
        if up_to < self.next_seq:
            return []
        seqs = np.arange(self.next_seq, up_to + 1)
        n = len(seqs)

        def on_grid(d: dict[str, np.ndarray], key: str, fill: float) -> np.ndarray:
            out = np.full(n, fill)
            k = d["seq"].astype(np.int64) - self.next_seq
            keep = (k >= 0) & (k < n)
            out[k[keep]] = d[key][keep]
            return out

        angle, torque = on_grid(ang, "value", math.nan), on_grid(tq, "value", math.nan)
        t = on_grid(ang, "t", math.nan)
        t = np.where(np.isfinite(t), t, on_grid(tq, "t", math.nan))
        if not np.isfinite(t).all():     # a lost sample: its time from its number
            base = np.nanmedian(t - seqs * self.monitor.dt)
            t = np.where(np.isfinite(t), t, base + seqs * self.monitor.dt)
        flags = on_grid(ang, "flags", 1.0).astype(np.int64) | on_grid(tq, "flags", 1.0).astype(
            np.int64)
        pot = self.link.arrays(S.LOAD_T_EFF.topic, 0, up_to + 1)
        t_eff = (hold_last(pot["seq"], pot["value"], seqs, self._t_eff)
                 if pot and len(pot.get("seq", ())) else np.full(n, self._t_eff))
        self._t_eff = float(t_eff[-1])
        self.next_seq = up_to + 1
        self.samples += n
        self.link.forget_before(self.next_seq)
        return self.monitor.add(t, angle, torque, t_eff, ok=flags == 0)


@contextlib.contextmanager
def live_monitors(rig_ids: list[str], *, config: str | None, connect: str | None,
                  settings: MonitorSettings) -> Iterator[list[LiveMonitor]]:
    """A :class:`LiveMonitor` for each of ``rig_ids``, all on one Zenoh session: at
    ``connect`` (default the rig config's first listen endpoint; a router's, for rigs
    behind one), each rig keyed by its id.  Each nominal drive comes from the rig config
    and its calibration file (a stiffness the wizard measured makes it compliant), as
    the daemon's recordings have it; the data key from its ``zenoh.data_key_file``
    (one lab key for rigs behind a router), or the daemon's runtime key for the
    endpoint."""
    mons: list[LiveMonitor] = []
    cfgs = [load_config(RigConfig, config, env_prefix="ERGORIG_", overrides={"rig_id": r})
            for r in rig_ids]
    ep = connect or cfgs[0].zenoh.listen[0]
    keys = [client_key(c.zenoh.data_key_file, c.rig_id, ep) for c in cfgs]
    session = open_session(ZenohConfig(mode="client", listen=[], connect=[ep]))
    try:
        for cfg, key in zip(cfgs, keys, strict=True):
            cal = None
            if cfg.calibration.file:
                cal = load_calibration(cfg.calibration.file, rig_id=cfg.rig_id,
                                       require_pot=False)
            nominal = nominal_drive(cfg, cal)
            link = RigLink(session, cfg.rig_id, verifier=Verifier(key))
            mons.append(LiveMonitor(link, ModelMonitor(drive_params(nominal),
                                                       1.0 / cfg.sample_rate_hz, settings),
                                    nominal))
        yield mons
    finally:
        for m in mons:
            m.close()
            m.link.close()
        session.close()


@contextlib.contextmanager
def live_monitor(rig_id: str, *, config: str | None, connect: str | None,
                 settings: MonitorSettings) -> Iterator[LiveMonitor]:
    """:func:`live_monitors` of one rig."""
    with live_monitors([rig_id], config=config, connect=connect, settings=settings) as m:
        yield m[0]


def watch(mon: LiveMonitor, *, duration_s: float | None, on: Callable[[Any], None],
          no_data_s: float = 5.0, poll_s: float = 0.2) -> None:
    """:func:`watch_all` of one rig (``on`` gets each cycle and event)."""
    watch_all([mon], duration_s=duration_s, on=lambda _rig, x: on(x), no_data_s=no_data_s,
              poll_s=poll_s)


def watch_all(mons: list[LiveMonitor], *, duration_s: float | None,
              on: Callable[[str, Any], None], no_data_s: float = 5.0,
              poll_s: float = 0.2) -> None:
    """Poll every rig until each has had ``duration_s`` of its samples judged (None:
    until interrupted), handing each cycle, event and diagnosis to ``on(rig_id, x)``.
    A rig that sends nothing for ``no_data_s`` is a :class:`LinkError`, naming it."""
    last = {id(m): time.monotonic() for m in mons}
    need = None if duration_s is None else round(duration_s / mons[0].monitor.dt)
    while need is None or any(m.samples < need for m in mons):
        busy = False
        for m in mons:
            if need is not None and m.samples >= need:
                continue
            got = m.poll()
            busy |= bool(got)
            for x in got:
                on(m.link.rig_id, x)
            if m.link.last_data > last[id(m)]:
                last[id(m)] = m.link.last_data
            elif time.monotonic() - last[id(m)] > no_data_s:
                raise LinkError(f"rig {m.link.rig_id!r}: no samples for {no_data_s:g} s "
                                "(is its daemon running, and publishing on this endpoint?)")
        if not busy:
            # Waiting on one rig's data, a short while each, so that none waits long.
            waiting = [m for m in mons if need is None or m.samples < need]
            for m in waiting:
                m.link.wait_for(m.next_seq, poll_s / len(waiting))
    for m in mons:
        for d in m.finish():
            on(m.link.rig_id, d)
