"""The 1 kHz acquisition daemon: the stages and parts, composed.

receive (:mod:`daq.receive`) → decode (:mod:`daq.decode`) → assemble and
validate (:mod:`daq.samples`) → derive (:mod:`daq.derive`) → detect faults
(:mod:`daq.health`; the frame, sample and sequence rules live in their
stages) → output (:mod:`daq.output`); beside them the control part
(:mod:`daq.controlpart`), the status part (:mod:`daq.status`) and the
low-latency live path (:mod:`daq.livepath`).

Thread ownership: the receive thread runs :class:`~daq.receive.Receiver`,
the live path and the control part's loop; the slice thread (``daq-slices``)
runs :meth:`Daemon.process` and :meth:`Daemon.tick`, and owns every stage
from decode on.  Values cross between them only as messages: slices (with
the live path's first sample index) one way, cadences to the control part
the other (:meth:`daq.controlpart.ControlPart.post_cadence`).

The daemon never fills a gap: a missing frame leaves NaN (JSON null) in the
affected fields and sets the sample's flags.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import can
import numpy as np

from contract import streams as S
from daq import codec as C
from daq.assembler import SampleAssembler
from daq.clock import LogClock
from daq.config import DaqConfig
from daq.controlpart import BrakeLimits, ControlPart, LoadControl, Sender, ServoControl
from daq.decode import FrameCounts, FrameDecoder
from daq.derive import CrankBatch, CrankDerive, LoadDerive, TEffCalibration
from daq.health import HeartbeatWatch
from daq.livepath import LivePath
from daq.monitorpart import MonitorPart
from daq.output import LiveSink, Output
from daq.publisher import Publisher
from daq.receive import Receiver, Slice
from daq.recorder import Recorder
from daq.samples import SampleStage, Validated
from daq.status import Tally, status_of, summary

log = logging.getLogger(__name__)
TWO_PI = 2 * math.pi

#: The slice thread hands the GIL over after holding it this long (see Daemon._yield).
_YIELD_S = 0.0003


class Daemon:
    def __init__(self, cfg: DaqConfig, bus: can.BusABC | None, *,
                 calibration: TEffCalibration | None = None,
                 publisher: Publisher | None = None,
                 recorder: Recorder | None = None,
                 codec: C.Codec | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 control: LoadControl | None = None,
                 brake_limits: BrakeLimits | None = None,
                 servo: ServoControl | None = None,
                 view: LiveSink | None = None,
                 monitor: tuple[Any, Any, float] | None = None):
        self.cfg = cfg
        self.bus = bus
        self.codec = codec or C.load_codec()
        self.cal = calibration
        self.rec = recorder
        self.clock = clock
        self.dt = dt = 1.0 / cfg.sample_rate_hz
        # The calibration file's TDC and tare win over the rig config's defaults.
        tdc = calibration.tdc_offset_deg() if calibration is not None else None
        self.tdc_deg = cfg.tdc_offset_deg if tdc is None else tdc
        self.tare = calibration.tare_offsets() if calibration is not None else None
        live_on = publisher is not None and cfg.live_path
        self.log_clock = LogClock()
        self.out = Output(publisher, recorder, view, self.log_clock, live_path=live_on)
        self.decoder = FrameDecoder(self.codec, dt, self.log_clock, self._yield)
        self.stage = SampleStage(cfg.reorder_window, self.tare)
        self.crank = CrankDerive(cfg.crank_length_m, dt, self.tdc_deg)
        self.load = LoadDerive(calibration, dt)
        self.heartbeats = HeartbeatWatch(cfg.heartbeat_timeout_s)
        self.tally = Tally()
        self.sender = Sender(bus, self.codec)
        if control is not None and brake_limits is None:
            raise ValueError("a brake controller needs brake_limits (rig.yaml's control)")
        self.ctl = ControlPart(brake_limits, dt, self.codec, self.sender, self.out, calibration,
                               control, servo, clock)
        self.live: LivePath | None = None
        if live_on or servo is not None:
            self.live = live = LivePath(
                self.codec, cfg.crank_length_m, self.tdc_deg, self.tare, dt,
                publisher.put_batch if live_on and publisher is not None else None,
                self.ctl.servo_sample if servo is not None else None,
                window=cfg.reorder_window)
            self.ctl.index0 = lambda: live.index0      # both on the receive thread
        self.receiver: Receiver | None = None
        self._omega = math.nan                # the last cycle's speed, for T_Eff
        self._last_rx: float | None = None    # when the slice thread last had frames
        #: Whether a bus quiet by the wall clock loses the nodes' heartbeats.  A rig's
        #: bus keeps time with the wall; an unpaced simulation's frames come as fast as
        #: its thread makes them, and a stall of that thread on a loaded machine is no
        #: silence of the bus: there the data clock alone judges (rig.virtual).
        self.wall_judges_silence = True
        self._next_status = clock() + cfg.status_interval_s
        self._status_seq = 0
        self._started = clock()
        self._held_since = 0.0
        self._recording_reported = False
        self.state = "acquiring"
        # What the composition adds beside the daemon (its control endpoint's guard),
        # each a section of the status.
        self.status_parts: dict[str, Callable[[], dict[str, Any]]] = {}
        #: The model monitor, in its worker process (``monitor``: the nominal drive's
        #: pipeline.models.DriveParams, the pipeline.monitor.MonitorSettings and how
        #: long its stop waits for the worker, s).
        self.monitor: MonitorPart | None = None
        if monitor is not None:
            self.monitor = MonitorPart(monitor[0], dt, monitor[1], self.out, monitor[2])
            self.status_parts["monitor"] = self.monitor.status

    # --------------------------------------------------------------- composition
    @property
    def control(self) -> LoadControl | None:
        return self.ctl.control

    @property
    def n(self) -> FrameCounts:
        return self.decoder.n

    @property
    def asm(self) -> SampleAssembler:
        return self.stage.asm

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Receive until ``stop`` is set or ``duration_s`` elapses, then finish."""
        if self.bus is None:
            raise RuntimeError("Daemon.run needs a bus")
        self.receiver = Receiver(self.bus, self.cfg.slice_s, self.clock, self.live, self.ctl,
                                 self._on_slice, self.event)
        end = None if duration_s is None else self.clock() + duration_s
        self.receiver.run(stop or threading.Event(), end)
        self.finish()

    def _on_slice(self, s: Slice | None) -> None:
        if s is not None:
            self.process(s.frames, s.index0)
        self.tick()     # heartbeats and status: per slice, or when the bus is quiet

    def _yield(self) -> None:
        """Hand the GIL to a thread waiting for it (the receive loop), once the slice
        work has held it for ``_YIELD_S``: a thread waiting behind a few ms of numpy
        is otherwise delayed 4–5 ms at the 99th percentile whatever
        ``sys.setswitchinterval`` says (docs/performance.md)."""
        if self.bus is None:
            return          # replaying frames: there is no receive loop to hand over to
        now = time.perf_counter()
        if now - self._held_since >= _YIELD_S:
            time.sleep(0)
            self._held_since = time.perf_counter()

    # --------------------------------------------------------------- slice thread
    def process(self, msgs: Sequence[can.Message], index0: int | None = None) -> None:
        """One slice of frames through every stage (``index0``: the live path's first
        sample, which starts the session's index)."""
        if not msgs:
            return
        try:
            self._held_since = time.perf_counter()
            self._last_rx = self.clock()
            self.stage.start_at(index0)
            d = self.decoder.decode(msgs)
            self.out.frames(d.raw)
            self._events(d.events + [e for k, i in d.events if k == "bus_outage"
                                     for e in self.heartbeats.bus_silent(i["duration_s"])])
            # The samples first: a heartbeat or pot frame is then judged on this slice's
            # data clock; a frame's place on it is interpolated by its position in the
            # slice (the nodes' frames are interleaved sample by sample).
            before = self.stage.newest
            self.stage.add(d.data)
            after = self.stage.newest
            for fid, vals, _ts, pos in d.others:
                if len(pos) == 0:
                    continue
                if fid == C.BRAKE_POT:
                    self._pot(vals)
                elif fid in C.HEARTBEATS:
                    place = (before + (after - before) * pos / d.n) * self.dt
                    self._events(self.heartbeats.seen(fid, place, self.clock()))
            self._samples(self.stage.pop())
        finally:
            self.out.commit()

    def _pot(self, vals: dict[str, np.ndarray]) -> None:
        idx = self.stage.session_index(vals["Seq"])
        b = self.load.derive(idx, vals["PotVoltage"], self._omega)
        self.tally.load(b)
        self.out.batch(S.LOAD_T_EFF, {"seq": idx, "t": b.t, "value": b.t_eff, "pot_V": b.volts},
                       b.t)
        if self.monitor is not None:
            self.monitor.pot(idx, b.t_eff)

    def _samples(self, v: Validated | None) -> None:
        if v is None:
            return
        self._events(v.events)
        if len(v) == 0:
            return
        self._yield()
        b = self.crank.derive(v.index, v.idx, v.values, v.flags)
        self.tally.crank(b)
        self._yield()
        self._emit(b)
        self._yield()
        for c in b.cycles:
            self._omega = c.cadence_rpm * TWO_PI / 60
            self.ctl.post_cadence(c.cadence_rpm)
            self.out.batch(S.CRANK_RESIDUAL, {"seq": c.idx, "t": c.t, "value": c.residual_deg,
                                              "cycle": np.full(len(c.idx), c.k)}, c.t,
                           publish={"seq": c.idx, "t": c.t, "value": c.residual_deg,
                                    "cycle": c.k})
            t1 = np.array([c.t1])
            self.out.batch(S.CRANK_CADENCE, {"seq": c.idx[-1:], "t": t1,
                                             "value": np.array([c.cadence_rpm]),
                                             "cycle": np.array([c.k])}, t1,
                           publish={"seq": int(c.idx[-1]), "t": c.t1, "value": c.cadence_rpm,
                                    "cycle": c.k})

    def _emit(self, b: CrankBatch) -> None:
        idx, t, v = b.idx, b.t, b.values
        pedals = {f"{q}_{sfx}{u}": v[k.format(sfx)] for sfx in ("r", "l")
                  for q, k, u in (("normal", "fn_{}", "_N"), ("tangential", "ft_{}", "_N"),
                                  ("angle", "phi_{}_deg", "_deg"))}
        status = {"status_r": np.nan_to_num(v["st_r"], nan=-1).astype(np.int64),
                  "status_l": np.nan_to_num(v["st_l"], nan=-1).astype(np.int64)}
        # Recorded: one message per sample with everything (the live path publishes it).
        self.out.batch(S.CRANK_SAMPLE, {"seq": idx, "t": t, "torque": b.torque,
                                        "angle": b.angle_deg, "flags": b.flags, **pedals,
                                        **status}, t)
        # Published: the complete, flagged streams a slice late.
        self.out.batch(S.CRANK_TORQUE, {"seq": idx, "t": t, "value": b.torque,
                                        "flags": b.flags}, t)
        self.out.batch(S.CRANK_ANGLE, {"seq": idx, "t": t, "value": b.angle_deg,
                                       "flags": b.flags}, t)
        self.out.batch(S.PEDALS, {"seq": idx, "t": t, **pedals, **status}, t)
        if self.monitor is not None:
            self.monitor.samples(idx, t, b.angle_deg, b.torque, b.flags)

    def _events(self, events: list[tuple[str, dict[str, Any]]]) -> None:
        for kind, info in events:
            self.event(kind, **info)

    def tick(self) -> None:
        """Housekeeping: heartbeats, and the status every ``status_interval_s``."""
        now = self.clock()
        quiet = self.wall_judges_silence and (
            self._last_rx is None or now - self._last_rx > self.cfg.heartbeat_timeout_s)
        self._events(self.heartbeats.check(now, self.stage.newest * self.dt, quiet))
        if self.monitor is not None:
            self.monitor.poll()
        if now >= self._next_status:
            self._next_status = now + self.cfg.status_interval_s
            self.publish_status()
            self._send_node_status(now)
            self.out.commit()

    def _send_node_status(self, now: float) -> None:
        """The DAQ's own NODE_STATUS frame, for other nodes and bus monitors."""
        if not self.cfg.bus.send_status:
            return
        n = self.decoder.n
        errors = n.bad_checksum + n.bad_dlc + n.unknown_id + n.error_frames
        self.sender.send("NODE_STATUS", C.NODE_STATUS, {
            "Seq": self._status_seq & 0xFF, "NodeId": 0,
            "Uptime": min(int(now - self._started), (1 << 24) - 1),
            "TxErrors": 0, "RxErrors": min(errors, 255)})
        self._status_seq += 1

    def finish(self) -> None:
        """Emit every pending sample (flagging what never arrived) and a final status.

        The newest sample may be cut by the stop itself (its last frames were still
        on the wire): that one is not a loss.  It is left out of the samples and
        counted as ``cut_at_stop`` by the assembler; its frames are in ``/can/frames``.
        """
        self._samples(self.stage.pop(at_stop=True))
        if self.monitor is not None:
            self.monitor.close()        # what it judged of the last samples, recorded
        self.state = "stopped"
        self.out.commit()
        if self.rec is not None:
            self.rec.drain()        # so that the final status says whether it all got in
        self.publish_status()

    # --------------------------------------------------------------- any thread
    def event(self, kind: str, **info: Any) -> None:
        self.out.event(kind, **info)

    def safety_release(self, reason: str, **info: Any) -> None:
        """Release the brake (latched) and say so everywhere."""
        self.ctl.safety_release(reason, **info)

    def resume_control(self) -> None:
        """Out of an e-stop or a watchdog release (see ControlPart.resume)."""
        self.ctl.resume()

    def set_inertia(self, I_Eff: float) -> None:
        """The servo's emulated inertia (see ControlPart.set_inertia)."""
        self.ctl.set_inertia(I_Eff)

    # --------------------------------------------------------------- status
    def status(self) -> dict[str, Any]:
        control, emulation = self.ctl.status()
        st = status_of(self.state, self.cfg.rig_id, self.decoder.n, self.stage, self.tally,
                       self.load.out_of_range, self.heartbeats.lost)
        st["bus_errors"] = self.sender.errors + (self.receiver.bus_errors if self.receiver
                                                 else 0)
        st.update({"calibrated": self.cal is not None, "tdc_offset_deg": self.tdc_deg,
                   "tare_N": list(self.tare) if self.tare is not None else None,
                   "control": control, "emulation": emulation})
        if self.rec is not None:
            st["recording"] = {"path": str(self.rec.path), "messages": self.rec.messages,
                               "error": self.rec.failed}
        for name, part in self.status_parts.items():
            st[name] = part()
        return st

    def publish_status(self) -> None:
        st = self.status()
        if self.rec is not None and self.rec.failed and not self._recording_reported:
            self._recording_reported = True
            log.error("%s — acquisition and publishing continue", self.rec.failed)
            self.event("recording_failed", reason=self.rec.failed)
        self.out.obj(S.STATUS, st)

    def summary(self) -> dict[str, Any]:
        out = summary(self.status(), self.tally,
                      str(self.rec.path) if self.rec is not None else None)
        if self.monitor is not None:
            out["monitor"] = self.monitor.status()
            out["model_events"] = list(self.monitor.events)
        return out
