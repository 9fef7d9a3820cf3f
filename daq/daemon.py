"""The 1 kHz acquisition daemon.

Stages: receive (the receive loop's thread) → decode → assemble and validate →
derive → detect faults → output (the slice thread, ``daq-slices``); control and
status beside them.  Thread ownership: the receive thread owns the live path and
the control frames; the slice thread owns everything else; values cross as
slices through a bounded queue, and commands through ``_cmd_lock``.

Receive loop: one ``recv`` per frame, nothing else per frame.  When
publishing, each frame first goes to the low-latency
:class:`~daq.livepath.LivePath`, which publishes a sample's torque and angle
on ``crank/sample`` as soon as its last frame is in.  Frames are then
gathered into slices of ``slice_s`` (100 ms) and handed to the slice thread
(``daq-slices``) for the vectorised path, whose fixed cost per call (a few
hundred µs) is then paid 10 times a second rather than 1000, and whose
milliseconds of work never hold up the receive loop's next frame:

1. every raw frame goes to the recorder;
2. frames are grouped by id and decoded in one vectorised call per id;
   bad checksums, wrong DLCs, unknown ids and error frames are counted;
3. encoder and pedal frames are assembled into samples by sequence counter;
4. crank angle, crank torque and, per completed cycle, the residual and the
   cadence are derived; T_Eff comes from the potentiometer through the
   calibration;
5. the results are published on Zenoh (one put per signal per slice) and
   queued for the recorder (serialised on its own thread).

The daemon never fills a gap: a missing frame leaves NaN (JSON null) in the
affected fields and sets the sample's flags.
"""

from __future__ import annotations

import itertools
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np

from contract import streams as S
from contract.errors import ProtocolError
from contract.streams import FLAG_ENC_GLITCH, FLAG_SATURATED, FLAG_STUCK
from daq import codec as C
from daq.assembler import ENC, PL, PR, SampleAssembler
from daq.config import RigConfig
from daq.derive import AngleUnwrapper, CycleTracker, TEffCalibration, apply_tare, torque_of
from daq.livepath import LivePath
from daq.publisher import Publisher
from daq.recorder import Columns, Event, Frames, Recorder
from daq.validate import EncoderGlitches, StuckChannels

log = logging.getLogger(__name__)
TWO_PI = 2 * math.pi


_STOP = object()    # ends the slice thread
SLICE_BACKLOG = 4   # slices queued for the slice thread at most (0.4 s in real time)


#: The slice thread hands the GIL over after holding it this long (see Daemon._yield).
_YIELD_S = 0.0003


def _payload_matrix(datas: list[bytes], dlc: np.ndarray) -> np.ndarray:
    """The payloads as an ``(N, 8)`` uint8 matrix, zero-padded: joined per length in C
    rather than padded frame by frame."""
    n = len(datas)
    if bool((dlc == 8).all()):
        return np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, 8)
    mat = np.zeros((n, 8), dtype=np.uint8)
    for length in sorted(set(dlc.tolist())):
        if length == 0:
            continue
        sel = dlc == length
        rows = np.frombuffer(b"".join(itertools.compress(datas, sel.tolist())),
                             dtype=np.uint8).reshape(-1, length)
        w = min(length, 8)
        mat[sel, :w] = rows[:, :w]
    return mat


class LoadControl(Protocol):
    """What the daemon needs of a brake controller (see ``emulator_control``)."""

    released: bool

    def on_cadence(self, rpm: float) -> None: ...

    def update(self, t: float, measured: float) -> Any:
        """A command (``position_pct``, ``mode``, ``target_Nm``...) or None."""
        ...

    def release(self, t: float, reason: str) -> Any: ...

    def resume(self, t: float) -> Any:
        """Out of a release: the command that puts the brake back (bumpless)."""
        ...

    def status(self) -> dict[str, Any]: ...


class ServoControl(Protocol):
    """What the daemon needs of an inertia emulation (see ``emulator_control.inertia``)."""

    def start(self, omega: float) -> None:
        """Start at this crank speed; later calls do nothing."""
        ...

    def update(self, crank_torque: float, samples: int = 1) -> float | None: ...

    def status(self) -> dict[str, Any]: ...


class LiveSink(Protocol):
    """A live viewer fed from the slices (see ``daq.liveview``)."""

    def columns(self, channel: str, log_ns: np.ndarray, fields: dict[str, Any]) -> None: ...

    def event(self, channel: str, log_ns: int, obj: dict[str, Any]) -> None: ...


DATA_IDS = frozenset({C.ENCODER, C.PEDAL_R, C.PEDAL_L})
# A connected potentiometer reads inside this; below it floats low, above it is shorted.
POT_CONNECTED_V = (0.02, 6.5)


@dataclass
class Counters:
    frames: int = 0
    by_kind: dict[str, int] = field(default_factory=lambda: {
        "encoder": 0, "pedal_r": 0, "pedal_l": 0, "brake_pot": 0, "heartbeat": 0, "other": 0})
    unknown_id: int = 0
    bad_dlc: int = 0
    bad_checksum: int = 0
    error_frames: int = 0
    extended_frames: int = 0      # 29-bit ids: never data here, whatever their number
    remote_frames: int = 0        # RTR: no payload to decode
    bus_errors: int = 0
    samples: int = 0
    cycles: int = 0
    cycles_with_gaps: int = 0
    heartbeat_lost: dict[str, int] = field(default_factory=lambda: {n: 0 for n in
                                                                    C.HEARTBEATS.values()})
    encoder_glitches: int = 0
    stuck_episodes: int = 0
    saturated_samples: int = 0
    pot_out_of_range: int = 0
    timestamp_jumps: int = 0
    bus_outages: int = 0


# A silence of the whole bus at least this long, which the sample counter shows too,
# is an outage (counted, an event); a shorter one is only the samples it lost.
OUTAGE_MIN_S = 0.1

# The data frames' node in the assembler, and the fields it takes from each.
_KIND_OF = {C.ENCODER: ENC, C.PEDAL_R: PR, C.PEDAL_L: PL}
_NAME_OF = {C.ENCODER: "encoder", C.PEDAL_R: "pedal_r", C.PEDAL_L: "pedal_l"}
_FIELDS_OF = {C.ENCODER: ("CrankAngle", "PedalAngleR", "PedalAngleL"),
              C.PEDAL_R: ("ForceNormal", "ForceTangential", "Status"),
              C.PEDAL_L: ("ForceNormal", "ForceTangential", "Status")}


class Daemon:
    def __init__(self, cfg: RigConfig, bus: can.BusABC | None, *,
                 calibration: TEffCalibration | None = None,
                 publisher: Publisher | None = None,
                 recorder: Recorder | None = None,
                 codec: C.Codec | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 control: LoadControl | None = None,
                 servo: ServoControl | None = None,
                 view: LiveSink | None = None):
        self.cfg = cfg
        self.bus = bus
        self.codec = codec or C.load_codec()
        self.cal = calibration
        self.pub = publisher
        self.rec = recorder
        self.clock = clock
        self.dt = 1.0 / cfg.sample_rate_hz
        self.L = cfg.crank_length_m
        self.asm = SampleAssembler(window=cfg.reorder_window)
        # The calibration file's TDC and tare win over the rig config's defaults.
        tdc = calibration.tdc_offset_deg() if calibration is not None else None
        self.unwrap_offset_deg = cfg.tdc_offset_deg if tdc is None else tdc
        self.unwrap = AngleUnwrapper(self.unwrap_offset_deg)
        self.tare = calibration.tare_offsets() if calibration is not None else None
        self.tracker = CycleTracker()
        self.control = control
        self.view = view
        self._sinks = recorder is not None or view is not None
        self._last_data: float | None = None     # wall time of the last encoder/pedal frame
        self._ctrl_seq: int | None = None
        self._ctrl_t = 0.0
        self._cmd_seq = 0
        self._cmd_lock = threading.RLock()
        self.servo = servo
        self.live: LivePath | None = None
        if (publisher is not None and cfg.live_path) or servo is not None:
            self.live = LivePath(self.codec, self.L, self.unwrap_offset_deg, self.tare, self.dt,
                                 publisher.put_batch if publisher is not None and cfg.live_path
                                 else None,
                                 self._servo_sample if servo is not None else None,
                                 window=cfg.reorder_window)
        self.n = Counters()
        self.index0: int | None = None
        self.t0_ns: int | None = None
        self.ts0: float | None = None
        self.last_omega = math.nan
        self._last_ts = 0.0
        self._last_rx: float | None = None   # when the slice thread last had frames
        self._last_enc: tuple[int, float] | None = None   # (Seq, ts) of the last encoder frame
        self._bus_down = False
        self._ts_corr: Any = 0.0
        self.glitches = EncoderGlitches()   # the slice thread's (the live path has its own)
        self.stuck = StuckChannels()        # likewise
        self.last_hb: dict[int, tuple[float, float]] = {}   # (wall, data time) last seen
        self.hb_lost: set[int] = set()
        self._next_status = clock() + cfg.status_interval_s
        # Summary accumulators.
        self.torque_sum = 0.0
        self.torque_n = 0
        self.cadences: list[float] = []
        self.res_min = math.inf
        self.res_max = -math.inf
        self.t_eff_last = math.nan
        self.state = "acquiring"
        self._recording_reported = False
        self._status_seq = 0
        self._started = clock()
        self._held_since = 0.0

    # ------------------------------------------------------------------ loop
    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Receive until ``stop`` is set or ``duration_s`` elapses, then finish."""
        if self.bus is None:
            raise RuntimeError("Daemon.run needs a bus")
        stop = stop or threading.Event()
        end = None if duration_s is None else self.clock() + duration_s
        bus = self.bus
        live = self.live
        slice_s = self.cfg.slice_s
        clock = self.clock
        control = self.control
        poll = 0.01 if control is not None else 0.05   # a brake to release needs a watchdog
        pending: list[can.Message] = []
        due = math.inf
        # Bounded: a slice thread that falls behind holds the receive loop back (and,
        # as fast as possible, the simulator through the bus queue) instead of letting
        # cycles, and so the road load's cadence, lag ever further behind the samples.
        slices: queue.Queue[Any] = queue.Queue(maxsize=SLICE_BACKLOG)
        worker_error: list[BaseException] = []
        worker = threading.Thread(target=self._slices, args=(slices, worker_error),
                                  name="daq-slices", daemon=True)
        worker.start()

        def put(item: Any) -> None:
            while worker.is_alive():          # a slice thread that died takes nothing more
                try:
                    slices.put(item, timeout=0.1)
                    return
                except queue.Full:
                    continue

        def hand_over(frames: list[can.Message]) -> None:
            if live is not None and self.index0 is None:
                self.index0 = live.index0     # the live path saw the session's first sample
            put(frames)

        while not stop.is_set():
            now = clock()
            if end is not None and now >= end:
                break
            timeout = min(max(due - now, 0.0), poll) if pending else poll
            try:
                m = bus.recv(timeout=timeout)
                idle = m is None
                if m is not None and self._bus_down:
                    self._bus_down = False
                    log.warning("bus recovered")
                    self.event("bus_recovered")
                while m is not None:
                    # Per frame: the live path, the controller, the slice.  Nothing else.
                    if live is not None:
                        live.feed_one(m)
                    if control is not None:
                        self._control_frame(m)
                    if not pending:
                        due = clock() + slice_s
                    pending.append(m)
                    if len(pending) >= 4096 or clock() >= due:
                        break
                    m = bus.recv(timeout=0.0)    # whatever else is waiting, without blocking
            except can.CanError as e:
                # Bus-off and friends: SocketCAN restarts the controller (restart-ms);
                # keep receiving, and say when the bus is back.
                self.n.bus_errors += 1
                if not self._bus_down:
                    self._bus_down = True
                    log.warning("bus error: %s — retrying", e)
                    self.event("bus_error", error=str(e))
                time.sleep(0.01)
                continue
            if control is not None:
                self._check_outage()
            if pending and (len(pending) >= 4096 or clock() >= due):
                hand_over(pending)
                pending = []
            elif idle and slices.empty():
                put(None)           # heartbeats and status while the bus is quiet
            if worker_error:
                break
        if pending:
            hand_over(pending)
        put(_STOP)
        worker.join()
        if worker_error:
            raise worker_error[0]
        self.finish()

    def _slices(self, q: queue.Queue[Any], errors: list[BaseException]) -> None:
        """The slice thread: the vectorised path and the housekeeping, off the receive loop."""
        while True:
            item = q.get()
            if item is _STOP:
                return
            try:
                if item:
                    self.process(item)
                self.tick()     # heartbeats and status: per slice, or when the bus is quiet
            except BaseException as e:   # re-raised by run()
                errors.append(e)
                return

    def _yield(self) -> None:
        """Hand the GIL to a thread waiting for it (the receive loop), once the slice
        work has held it for ``_YIELD_S``.

        The slice work is a few ms of Python and numpy per slice.  Measured
        here, a thread waiting for the GIL behind such a stretch is delayed up
        to 4–5 ms at the 99th percentile whatever ``sys.setswitchinterval``
        says; with the stretch cut into pieces of ≤ 0.2 ms and the GIL handed
        over between them, 1.2 ms (a 1 kHz sleeper beside a busy thread).  A
        hand-over that switches threads costs about 40 µs of CPU on this VM,
        so it happens after a stretch of ``_YIELD_S``, not at every call.
        """
        now = time.perf_counter()
        if now - self._held_since >= _YIELD_S:
            time.sleep(0)
            self._held_since = time.perf_counter()

    def tick(self) -> None:
        now = self.clock()
        self._check_heartbeats(now)
        if now >= self._next_status:
            self._next_status = now + self.cfg.status_interval_s
            self.publish_status()
            self._send_node_status(now)
            if self.rec is not None:
                self.rec.commit()

    # ------------------------------------------------------------------ batch
    def process(self, msgs: Sequence[can.Message]) -> None:
        n = len(msgs)
        if n == 0:
            return
        try:
            self._process(msgs, n)
        finally:
            if self.rec is not None:
                self.rec.commit()    # the slice's recordings, in one hand-over

    def _process(self, msgs: Sequence[can.Message], n: int) -> None:
        self._held_since = time.perf_counter()
        self._last_rx = self.clock()
        self.n.frames += n
        ids = np.fromiter((m.arbitration_id for m in msgs), dtype=np.int64, count=n)
        ts = np.fromiter((m.timestamp for m in msgs), dtype=np.float64, count=n)
        datas = [bytes(m.data) for m in msgs]
        dlc = np.fromiter((len(d) for d in datas), dtype=np.int64, count=n)
        err = np.fromiter((m.is_error_frame for m in msgs), dtype=bool, count=n)
        if self.ts0 is None:
            self.ts0 = float(ts[0])
            self.t0_ns = time.time_ns()
            self._last_ts = float(ts[0])
        # An adapter clock that jumps is counted, and the log times carry on smoothly.
        # A gap that the sample counter shows too is an outage, not a jump: it stays.
        d = np.diff(np.concatenate([[self._last_ts], ts]))
        jumps = (d > 1.0) | (d < -0.1)
        self._last_ts = float(ts[-1])
        gaps = d > OUTAGE_MIN_S
        if gaps.any():
            for j in np.flatnonzero(gaps).tolist():
                if self._is_outage(msgs, j, float(d[j])):
                    jumps[j] = False
        self._last_enc = self._enc_before(msgs, n) or self._last_enc
        if jumps.any():
            self.n.timestamp_jumps += int(jumps.sum())
            self._ts_corr = self._ts_corr + np.cumsum(np.where(jumps, d, 0.0))
            ts_log = ts - self._ts_corr
            self._ts_corr = float(self._ts_corr[-1])
        else:
            ts_log = ts - self._ts_corr
        if self.rec is not None:
            self.rec.put(Frames(ts, ids.tolist(), [m.is_extended_id for m in msgs], datas,
                                err.tolist(), self._log_ns_ts(ts_log)))
        if err.any():
            self.n.error_frames += int(err.sum())
        # Our DBC has 11-bit data frames only: an extended frame whose 29-bit id
        # equals one of ours (a spoof, or another network's traffic) and a remote
        # frame are counted on their own and never decoded.
        ext = np.fromiter((m.is_extended_id for m in msgs), dtype=bool, count=n) & ~err
        rtr = np.fromiter((m.is_remote_frame for m in msgs), dtype=bool, count=n) & ~err & ~ext
        self.n.extended_frames += int(ext.sum())
        self.n.remote_frames += int(rtr.sum())
        mat = _payload_matrix(datas, dlc)
        self._yield()
        ok = ~err & ~ext & ~rtr
        parts: list[Any] = []     # the data frames, for the assembler in one go
        others: list[Any] = []
        for fid in sorted(set(ids[ok].tolist())):
            sel = ok & (ids == fid)
            lay = self.codec.layouts.get(fid)
            if lay is None:
                self.n.unknown_id += int(sel.sum())
                continue
            good_len = sel & (dlc == lay.dlc)
            self.n.bad_dlc += int(sel.sum() - good_len.sum())
            if not good_len.any():
                continue
            vals, valid = self.codec.decode_batch(fid, mat[good_len, : lay.dlc])
            self.n.bad_checksum += int((~valid).sum())
            if not valid.all():
                vals = {k: v[valid] for k, v in vals.items()}
            fts = ts[good_len][valid]
            kind = _KIND_OF.get(fid)
            if kind is not None:
                self.n.by_kind[_NAME_OF[fid]] += len(fts)
                parts.append((kind, vals["Seq"], tuple(vals[f].astype(float) for f in _FIELDS_OF[fid]), fts,
                              np.flatnonzero(good_len)[valid]))
            else:
                others.append((fid, vals, fts, np.flatnonzero(good_len)[valid]))
            self._yield()
        # The samples first: a heartbeat or pot frame is then judged on this slice's
        # data clock, not the last one's.  A frame's place on it is interpolated by its
        # position in the slice (frames of the nodes are interleaved sample by sample).
        before = max(self.asm.newest, 0)
        self.asm.add_frames(parts)
        after = max(self.asm.newest, 0)
        for fid, vals, fts, pos in others:
            self._dispatch(fid, vals, fts, (before + (after - before) * pos / n) * self.dt)
        self._seq_events()
        self._emit(self.asm.pop_ready())

    def _seq_events(self) -> None:
        for e in self.asm.seq.events:
            self.event(e.kind, **e.info)
        self.asm.seq.events.clear()

    def _enc_at(self, m: can.Message) -> tuple[int, float] | None:
        """The sample counter and time of a valid encoder frame."""
        if m.arbitration_id != C.ENCODER or m.is_extended_id or m.is_remote_frame \
                or m.is_error_frame:
            return None
        try:
            return int(self.codec.decode(C.ENCODER, bytes(m.data))["Seq"]), float(m.timestamp)
        except ProtocolError:
            return None

    def _enc_before(self, msgs: Sequence[can.Message], j: int) -> tuple[int, float] | None:
        for i in range(j - 1, max(j - 16, 0) - 1, -1):
            e = self._enc_at(msgs[i])
            if e is not None:
                return e
        return None

    def _is_outage(self, msgs: Sequence[can.Message], j: int, gap_s: float) -> bool:
        """Whether a forward timestamp gap before frame ``j`` is the bus falling silent:
        the sample counter advanced by as much.  Counted, and said as an event."""
        before = self._enc_before(msgs, j) or self._last_enc
        after = next((e for e in map(self._enc_at, msgs[j:j + 16]) if e is not None), None)
        if before is None or after is None:
            return False
        dt_s = after[1] - before[1]
        k = round(dt_s / self.dt)
        if abs(((k - (after[0] - before[0])) + 32768) % 65536 - 32768) > 2 + 0.01 * k:
            return False
        self.n.bus_outages += 1
        self.event("bus_outage", duration_s=round(dt_s, 4), samples=k - 1)
        return True

    def _dispatch(self, fid: int, v: dict[str, np.ndarray], ts: np.ndarray,
                  data_t: np.ndarray | None = None) -> None:
        if len(ts) == 0:
            return
        k = self.n.by_kind
        if fid == C.BRAKE_POT:
            k["brake_pot"] += len(ts)
            self._pot(v, ts)
        elif fid in C.HEARTBEATS:
            k["heartbeat"] += len(ts)
            name = C.HEARTBEATS[fid]
            seen = self.last_hb.get(fid)
            d = data_t if data_t is not None else np.full(len(ts), self._data_now())
            if seen is not None and fid not in self.hb_lost:
                # A silence longer than the timeout by the data's clock, begun and ended
                # within what this slice brought (a large slice, a loaded machine), is
                # a loss all the same.
                gaps = np.diff(np.concatenate([[seen[1]], d]))
                if (gaps > self.cfg.heartbeat_timeout_s).any():
                    self.hb_lost.add(fid)
                    self.n.heartbeat_lost[name] += 1
                    self.event("heartbeat_lost", node=name)
            self.last_hb[fid] = (self.clock(), float(d[-1]))
            if fid in self.hb_lost:
                self.hb_lost.discard(fid)
                self.event("heartbeat_restored", node=C.HEARTBEATS[fid])
        else:
            k["other"] += len(ts)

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

    # ------------------------------------------------------------------ control
    def _control_frame(self, m: can.Message) -> None:
        """Per frame, when controlling: the watchdog's clock, and the loop on
        every potentiometer frame (no slice delay)."""
        if m.is_extended_id or m.is_remote_frame or m.is_error_frame:
            return        # never data (counted by the slice path)
        fid = m.arbitration_id
        if fid in DATA_IDS:
            self._last_data = self.clock()
            return
        if fid != C.BRAKE_POT or self.control is None or self.cal is None:
            return
        try:
            v = self.codec.decode(fid, bytes(m.data))
        except ProtocolError:
            return        # counted by the slice path
        seq = int(v["Seq"])
        if self._ctrl_seq is not None:
            self._ctrl_t += ((seq - self._ctrl_seq) & 0xFFFF) * self.dt
        self._ctrl_seq = seq
        if not math.isfinite(self.last_omega):
            return
        lo, hi = POT_CONNECTED_V
        if not lo <= v["PotVoltage"] <= hi:      # disconnected: hold, never act on it
            self.control.update(self._ctrl_t, math.nan)
            return
        t_eff = float(self.cal.t_eff(np.array([v["PotVoltage"]]),
                                     np.array([self.last_omega]))[0])
        cmd = self.control.update(self._ctrl_t, t_eff)
        if cmd is not None:
            self._command(cmd)

    def _servo_sample(self, i: int, torque: float, samples: int) -> None:
        """Per complete sample: the virtual plant's speed to the flywheel servo."""
        assert self.servo is not None
        sp = self.servo.update(torque, samples)
        if sp is None:
            return
        data = self.codec.encode("SERVO_CMD", {"Seq": (i + (self.index0 or 0)) & 0xFFFF,
                                              "SpeedSetpoint": sp, "Mode": 1})
        self._send(C.SERVO_CMD, data)

    def _send(self, frame_id: int, data: bytes) -> None:
        """One frame of ours onto the bus; a failure is counted and logged, never fatal."""
        if self.bus is None:
            return
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False),
                          timeout=0.01)
        except can.CanError as e:
            self.n.bus_errors += 1
            log.warning("cannot send 0x%03X: %s", frame_id, e)

    def _check_outage(self) -> None:
        ctl = self.control
        if ctl is None or ctl.released or self._last_data is None:
            return
        gap = self.clock() - self._last_data
        if gap > self.cfg.control.frame_timeout_s:
            self.safety_release(f"encoder/pedal frames stopped for {gap * 1e3:.0f} ms",
                                since_last_frame_ms=gap * 1e3)

    def safety_release(self, reason: str, **info: Any) -> None:
        """Release the brake (latched) and say so everywhere."""
        if self.control is None:
            return
        log.warning("brake released: %s", reason)
        self._command(self.control.release(self._ctrl_t, reason))
        self.event("brake_released", reason=reason, **info)

    def resume_control(self) -> None:
        """After an e-stop or a watchdog release: the brake back where the loop had it
        (the controller's resume command, sent at once), and say so everywhere."""
        if self.control is None:
            return
        self._command(self.control.resume(self._ctrl_t))
        log.warning("brake control resumed")
        self.event("brake_resumed")

    def _command(self, cmd: Any) -> None:
        with self._cmd_lock:      # the loop and a control request may both command
            self._command_locked(cmd)

    def _command_locked(self, cmd: Any) -> None:
        c = self.cfg.control
        pos, mode = float(cmd.position_pct), int(cmd.mode)
        if mode != 0 and not (math.isfinite(pos) and c.position_min_pct <= pos
                              <= c.position_max_pct):
            # Never send it: release instead (the controller clips, so this is a bug).
            assert self.control is not None
            self.event("command_out_of_range", position_pct=pos)
            cmd = self.control.release(self._ctrl_t, f"command {pos} % out of range")
            pos, mode = 0.0, 0
        data = self.codec.encode("BRAKE_CMD", {"Seq": self._cmd_seq & 0xFFFF,
                                              "Position": pos, "Mode": mode})
        self._cmd_seq += 1
        self._send(C.BRAKE_CMD, data)
        obj = {"t": cmd.t, "position_pct": pos, "mode": mode, "target_Nm": cmd.target_Nm,
               "measured_Nm": None if not math.isfinite(cmd.measured_Nm) else cmd.measured_Nm,
               "reason": cmd.reason}
        if self._sinks:
            self._record(Event(S.CONTROL_BRAKE.ch, time.time_ns(), obj))
        if self.pub is not None:
            self.pub.put_json(S.CONTROL_BRAKE.topic, obj)

    def _pot(self, v: dict[str, np.ndarray], ts: np.ndarray) -> None:
        if len(ts) == 0:   # every pot frame of this batch failed its checksum
            return
        volts = v["PotVoltage"]
        bad = (volts < POT_CONNECTED_V[0]) | (volts > POT_CONNECTED_V[1])
        if bad.any():
            self.n.pot_out_of_range += int(bad.sum())
            volts = np.where(bad, np.nan, volts)
        idx = self._rel_index(v["Seq"])
        t = idx * self.dt
        omega = np.full(len(volts), self.last_omega)
        # Before the first whole cycle the speed is unknown (NaN): a curve with a
        # cadence term then gives NaN, one without gives T_Eff at once.
        t_eff = (self.cal.t_eff(volts, omega) if self.cal is not None
                 else np.full(len(volts), np.nan))
        if len(t_eff):
            self.t_eff_last = float(t_eff[-1])
        fields = {"seq": idx, "t": t, "value": t_eff, "pot_V": volts}
        if self.pub is not None:
            self.pub.put_batch(S.LOAD_T_EFF.topic, fields)
        if self._sinks:
            self._record(Columns(S.LOAD_T_EFF.ch, self._log_ns(t), fields))

    def _rel_index(self, seq: np.ndarray) -> np.ndarray:
        # Pot frames carry the sample counter; place them on the session's index.
        absx = self.asm.unwrap(seq)
        base = self.index0 if self.index0 is not None else (self.asm.cursor or int(absx[0]))
        return absx - base

    # ------------------------------------------------------------------ samples
    def _emit(self, s: Any) -> None:
        if len(s) == 0:
            return
        if self.index0 is None:
            self.index0 = int(s.index[0])
        idx = s.index - self.index0
        t = idx * self.dt
        v = s.values
        if self.tare is not None:
            apply_tare(v, self.tare)
        glitch = self.glitches.mark(s.index, v["crank_deg"])
        self.n.encoder_glitches = self.glitches.count
        stuck = self.stuck.mark(v)
        self.n.stuck_episodes = self.stuck.episodes
        for pedal in self.stuck.new_episodes:
            self.event("sensor_stuck", pedal=pedal)
        self.stuck.new_episodes.clear()
        self._yield()
        theta = self.unwrap(v["crank_deg"])
        torque = torque_of(v, self.L)
        angle_deg = np.degrees(np.mod(theta, TWO_PI))
        flags = s.flags | np.where(glitch, FLAG_ENC_GLITCH, 0) | np.where(stuck, FLAG_STUCK, 0)
        self.n.saturated_samples += int(((flags & FLAG_SATURATED) != 0).sum())
        self.n.samples += len(idx)
        good = np.isfinite(torque)
        self.torque_sum += float(torque[good].sum())
        self.torque_n += int(good.sum())
        lt = self._log_ns(t)
        self._yield()
        pub = self.pub
        if pub is not None:
            pub.put_batch(S.CRANK_TORQUE.topic, {"seq": idx, "t": t, "value": torque, "flags": flags})
            pub.put_batch(S.CRANK_ANGLE.topic, {"seq": idx, "t": t, "value": angle_deg, "flags": flags})
        if self._sinks:
            self._record(Columns(S.CRANK_TORQUE.ch, lt, {"seq": idx, "t": t, "value": torque,
                                                  "flags": flags}))
            self._record(Columns(S.CRANK_ANGLE.ch, lt, {"seq": idx, "t": t, "value": angle_deg,
                                                 "flags": flags}))
        if pub is not None or self._sinks:
            pedals = {
                "seq": idx, "t": t,
                **{f"{q}_{sfx}{u}": v[k.format(sfx)] for sfx in ("r", "l")
                   for q, k, u in (("normal", "fn_{}", "_N"), ("tangential", "ft_{}", "_N"),
                                   ("angle", "phi_{}_deg", "_deg"))},
                "status_r": np.nan_to_num(v["st_r"], nan=-1).astype(np.int64),
                "status_l": np.nan_to_num(v["st_l"], nan=-1).astype(np.int64)}
            if pub is not None:
                pub.put_batch(S.PEDALS.topic, pedals)
            if self._sinks:
                self._record(Columns(S.PEDALS.ch, lt, pedals))
        self._yield()
        for c in self.tracker.feed(s.index, s.index * self.dt, theta):
            self._cycle(c)

    def _cycle(self, c: Any) -> None:
        self.n.cycles += 1
        if c.gaps:
            self.n.cycles_with_gaps += 1
        assert self.index0 is not None
        idx = c.index - self.index0
        t = c.t - self.index0 * self.dt
        res_deg = np.degrees(c.residual)
        rpm = c.cadence_rpm
        self.last_omega = rpm * TWO_PI / 60
        if self.control is not None:
            self.control.on_cadence(rpm)
        if self.servo is not None:
            self.servo.start(self.last_omega)     # only the first call starts it
        self.cadences.append(rpm)
        if len(res_deg):
            self.res_min = min(self.res_min, float(res_deg.min()))
            self.res_max = max(self.res_max, float(res_deg.max()))
        t1 = c.t1 - self.index0 * self.dt
        cyc = np.full(len(idx), c.k)
        if self.pub is not None:
            self.pub.put_batch(S.CRANK_RESIDUAL.topic, {"seq": idx, "t": t, "value": res_deg,
                                                  "cycle": c.k})
            self.pub.put_batch(S.CRANK_CADENCE.topic, {"seq": int(idx[-1]), "t": t1, "value": rpm,
                                                 "cycle": c.k})
        if self._sinks:
            self._record(Columns(S.CRANK_RESIDUAL.ch, self._log_ns(t),
                                 {"seq": idx, "t": t, "value": res_deg, "cycle": cyc}))
            self._record(Columns(S.CRANK_CADENCE.ch, self._log_ns(np.array([t1])),
                                 {"seq": np.array([idx[-1]]), "t": np.array([t1]),
                                  "value": np.array([rpm]), "cycle": np.array([c.k])}))

    # ------------------------------------------------------------------ status
    def _log_ns(self, t: np.ndarray) -> np.ndarray:
        base = self.t0_ns if self.t0_ns is not None else time.time_ns()
        return base + np.rint(np.asarray(t) * 1e9).astype(np.int64)

    def _log_ns_ts(self, ts: np.ndarray) -> np.ndarray:
        base = self.t0_ns if self.t0_ns is not None else time.time_ns()
        ts0 = self.ts0 if self.ts0 is not None else float(ts[0])
        return base + np.rint((ts - ts0) * 1e9).astype(np.int64)

    def _send_node_status(self, now: float) -> None:
        """The DAQ's own NODE_STATUS frame, for other nodes and bus monitors."""
        if self.bus is None or not self.cfg.bus.send_status:
            return
        errors = self.n.bad_checksum + self.n.bad_dlc + self.n.unknown_id + self.n.error_frames
        data = self.codec.encode("NODE_STATUS", {
            "Seq": self._status_seq & 0xFF, "NodeId": 0,
            "Uptime": min(int(now - self._started), (1 << 24) - 1),
            "TxErrors": 0, "RxErrors": min(errors, 255)})
        self._status_seq += 1
        try:
            self.bus.send(can.Message(arbitration_id=C.NODE_STATUS, data=data,
                                      is_extended_id=False), timeout=0.01)
        except can.CanError as e:
            self.n.bus_errors += 1
            log.warning("cannot send NODE_STATUS: %s", e)

    def _data_now(self) -> float:
        return max(self.asm.newest, 0) * self.dt

    def _check_heartbeats(self, now: float) -> None:
        """Lost when a node has been silent for the timeout by the data's own clock
        (the other nodes' samples go on), or by the wall clock while the whole bus is
        quiet (a dead bus has no data clock).  A slow machine or a replay slower than
        real time, whose frames keep coming, loses no heartbeat."""
        data_now = self._data_now()
        timeout = self.cfg.heartbeat_timeout_s
        quiet = self._last_rx is None or now - self._last_rx > timeout
        for fid, name in C.HEARTBEATS.items():
            seen = self.last_hb.get(fid)
            if seen is None or fid in self.hb_lost:
                continue
            wall, data = seen
            if data_now - data > timeout or (quiet and now - wall > timeout):
                self.hb_lost.add(fid)
                self.n.heartbeat_lost[name] += 1
                self.event("heartbeat_lost", node=name)

    def event(self, kind: str, **info: Any) -> None:
        log.info("event %s %s", kind, info)
        obj = {"event": kind, **info, "t": time.time()}
        if self._sinks:
            self._record(Event(S.EVENTS.ch, time.time_ns(), obj))
        if self.pub is not None:
            self.pub.put_json(S.STATUS.topic, {"event": obj})

    def status(self) -> dict[str, Any]:
        a = self.asm.counts
        st: dict[str, Any] = {
            "state": self.state,
            "rig_id": self.cfg.rig_id,
            "frames": self.n.frames,
            "frames_by_kind": dict(self.n.by_kind),
            "samples": self.n.samples,
            "dropped_samples": a.dropped_samples,
            "incomplete_samples": a.incomplete_samples,
            "missing_frames": dict(a.missing_frames),
            "duplicates": a.duplicates,
            "late_frames": a.late,
            "seq_resyncs": a.seq_resyncs,
            "seq_outliers": a.seq_outliers,
            "seq_realigned": dict(a.seq_realigned),
            "bus_outages": self.n.bus_outages,
            "reordered_frames": a.reordered,
            "encoder_glitches": self.n.encoder_glitches,
            "stuck_episodes": self.n.stuck_episodes,
            "saturated_samples": self.n.saturated_samples,
            "pot_out_of_range": self.n.pot_out_of_range,
            "timestamp_jumps": self.n.timestamp_jumps,
            "cut_at_stop": a.cut_at_stop,
            "unknown_id": self.n.unknown_id,
            "bad_dlc": self.n.bad_dlc,
            "bad_checksum": self.n.bad_checksum,
            "error_frames": self.n.error_frames,
            "extended_frames": self.n.extended_frames,
            "remote_frames": self.n.remote_frames,
            "bus_errors": self.n.bus_errors,
            "cycles": self.n.cycles,
            "cycles_with_gaps": self.n.cycles_with_gaps,
            "heartbeat_lost": dict(self.n.heartbeat_lost),
            "calibrated": self.cal is not None,
            "tdc_offset_deg": self.unwrap_offset_deg,
            "tare_N": list(self.tare) if self.tare is not None else None,
            "t_eff": None if math.isnan(self.t_eff_last) else self.t_eff_last,
            "cadence_rpm": self.cadences[-1] if self.cadences else None,
            "control": self.control.status() if self.control is not None else {"enabled": False},
            "emulation": self.servo.status() if self.servo is not None else {"enabled": False},
        }
        if self.rec is not None:
            st["recording"] = {"path": str(self.rec.path), "messages": self.rec.messages,
                               "error": self.rec.failed}
        return st

    def publish_status(self) -> None:
        st = self.status()
        if self.rec is not None and self.rec.failed and not self._recording_reported:
            self._recording_reported = True
            log.error("%s — acquisition and publishing continue", self.rec.failed)
        if self.pub is not None:
            self.pub.put_json(S.STATUS.topic, st)
        if self._sinks:
            self._record(Event(S.STATUS.ch, time.time_ns(), st))

    def finish(self) -> None:
        """Emit every pending sample (flagging what never arrived) and a final status.

        The newest sample may be cut by the stop itself (its last frames were still
        on the wire): that one is not a loss.  It is left out of the samples and
        counted as ``cut_at_stop`` by the assembler; its frames are in ``/can/frames``.
        """
        s = self.asm.pop_ready(force=True, at_stop=True)
        self._seq_events()
        self._emit(s)
        self.state = "stopped"
        self.publish_status()

    def summary(self) -> dict[str, Any]:
        st = self.status()
        cad = np.array(self.cadences)
        return {
            "samples": st["samples"],
            "frames": st["frames"],
            "drops": st["dropped_samples"] + st["incomplete_samples"],
            "dropped_samples": st["dropped_samples"],
            "incomplete_samples": st["incomplete_samples"],
            "cycles": st["cycles"],
            "mean_cadence_rpm": float(cad.mean()) if len(cad) else None,
            "mean_torque_Nm": self.torque_sum / self.torque_n if self.torque_n else None,
            "residual_range_deg": [self.res_min, self.res_max] if self.n.cycles else None,
            "mcap": str(self.rec.path) if self.rec is not None else None,
            "counters": st,
        }
