"""The daemon's control part: the road-load loop, the brake watchdog, the flywheel servo.

Part: control (beside the stages).  Thread ownership: the receive thread runs
the loop (every potentiometer frame, no slice delay), the watchdog and the
servo (every complete sample from the live path).  The slice thread tells it
each completed cycle's cadence by message (:meth:`ControlPart.post_cadence`,
drained on the receive thread).  An e-stop or a resume may come from any
thread (a signal, the control API): commands are sent under one lock, so the
e-stop never waits for the loop.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import can
import numpy as np

from contract import streams as S
from contract.errors import ConfigError, ProtocolError
from daq import codec as C
from daq.derive import POT_CONNECTED_V, TEffCalibration
from daq.output import Output

log = logging.getLogger(__name__)
TWO_PI = 2 * math.pi
DATA_IDS = frozenset({C.ENCODER, C.PEDAL_R, C.PEDAL_L})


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

    def set_target(self, I_Eff: float) -> None:
        """The inertia to feel from now on (raises ConfigError outside its range)."""
        ...


class BrakeLimits(Protocol):
    """The brake's safe range and the watchdog's timeout (``control`` in rig.yaml)."""

    @property
    def position_min_pct(self) -> float: ...

    @property
    def position_max_pct(self) -> float: ...

    @property
    def frame_timeout_s(self) -> float: ...


class Sender:
    """Our frames onto the bus; a failure is counted and logged, never fatal."""

    def __init__(self, bus: can.BusABC | None, codec: C.Codec):
        self.bus = bus
        self.codec = codec
        self.errors = 0

    def send(self, name: str, frame_id: int, fields: dict[str, Any]) -> None:
        if self.bus is None:
            return
        data = self.codec.encode(name, fields)
        try:
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False),
                          timeout=0.01)
        except can.CanError as e:
            self.errors += 1
            log.warning("cannot send 0x%03X: %s", frame_id, e)


class ControlPart:
    def __init__(self, cfg: BrakeLimits | None, dt: float, codec: C.Codec, sender: Sender,
                 out: Output, cal: TEffCalibration | None, control: LoadControl | None,
                 servo: ServoControl | None, clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg
        self.dt = dt
        self.codec = codec
        self.sender = sender
        self.out = out
        self.cal = cal
        self.control = control
        self.servo = servo
        self.clock = clock
        self.index0: Callable[[], int | None] = lambda: None   # the live path's first sample
        self._inbox: queue.SimpleQueue[float] = queue.SimpleQueue()
        self._omega = math.nan
        self._last_data: float | None = None     # when the last encoder/pedal frame came
        self._ctrl_seq: int | None = None
        self._t = 0.0                            # the pot's sample clock, s
        self._cmd_seq = 0
        self._lock = threading.RLock()

    # ---------------------------------------------------------------- messages in
    def post_cadence(self, rpm: float) -> None:
        """A completed cycle's cadence (slice thread → receive thread)."""
        self._inbox.put(rpm)

    def _drain(self) -> None:
        while not self._inbox.empty():
            rpm = self._inbox.get_nowait()
            self._omega = rpm * TWO_PI / 60
            if self.control is not None:
                self.control.on_cadence(rpm)
            if self.servo is not None:
                self.servo.start(self._omega)     # only the first call starts it

    # ---------------------------------------------------------------- receive thread
    def frame(self, m: can.Message) -> None:
        """Per frame: the watchdog's clock, and the loop on every potentiometer frame."""
        if m.is_extended_id or m.is_remote_frame or m.is_error_frame:
            return        # never data (counted by the slice path)
        fid = m.arbitration_id
        if fid in DATA_IDS:
            self._last_data = self.clock()
            return
        self._drain()
        if fid != C.BRAKE_POT or self.control is None or self.cal is None:
            return
        try:
            v = self.codec.decode(fid, bytes(m.data))
        except ProtocolError:
            return        # counted by the slice path
        seq = int(v["Seq"])
        if self._ctrl_seq is not None:
            self._t += ((seq - self._ctrl_seq) & 0xFFFF) * self.dt
        self._ctrl_seq = seq
        if not math.isfinite(self._omega):
            return
        lo, hi = POT_CONNECTED_V
        if not lo <= v["PotVoltage"] <= hi:      # disconnected: hold, never act on it
            self.control.update(self._t, math.nan)
            return
        t_eff = float(self.cal.t_eff(np.array([v["PotVoltage"]]), np.array([self._omega]))[0])
        cmd = self.control.update(self._t, t_eff)
        if cmd is not None:
            self._command(cmd)

    def watchdog(self) -> None:
        """Release the brake when the data frames have stopped for ``frame_timeout_s``."""
        self._drain()
        ctl = self.control
        if ctl is None or ctl.released or self._last_data is None or self.cfg is None:
            return
        gap = self.clock() - self._last_data
        if gap > self.cfg.frame_timeout_s:
            self.safety_release(f"encoder/pedal frames stopped for {gap * 1e3:.0f} ms",
                                since_last_frame_ms=gap * 1e3)

    def servo_sample(self, i: int, torque: float, samples: int) -> None:
        """Per complete sample (the live path): the plant's speed to the flywheel servo."""
        assert self.servo is not None
        self._drain()
        sp = self.servo.update(torque, samples)
        if sp is None:
            return
        self.sender.send("SERVO_CMD", C.SERVO_CMD, {"Seq": (i + (self.index0() or 0)) & 0xFFFF,
                                                   "SpeedSetpoint": sp, "Mode": 1})

    # ---------------------------------------------------------------- any thread
    def safety_release(self, reason: str, **info: Any) -> None:
        """Release the brake (latched) and say so everywhere."""
        if self.control is None:
            return
        log.warning("brake released: %s", reason)
        with self._lock:
            self._command(self.control.release(self._t, reason))
        self.out.event("brake_released", reason=reason, **info)

    def set_inertia(self, I_Eff: float) -> None:
        """The servo's emulated inertia from now on, and say so everywhere."""
        if self.servo is None:
            raise ConfigError("inertia emulation is not enabled on this rig "
                              "(emulation.enabled)")
        with self._lock:
            self.servo.set_target(I_Eff)
        log.warning("emulated inertia set to %g kg·m²", I_Eff)
        self.out.event("emulated_inertia", I_Eff_target=I_Eff)

    def resume(self) -> None:
        """After an e-stop or a watchdog release: the brake back where the loop had it
        (the controller's resume command, sent at once), and say so everywhere."""
        if self.control is None:
            return
        with self._lock:
            cmd = self.control.resume(self._t)
            self._command(cmd)
        assert self.cfg is not None
        if float(cmd.position_pct) <= self.cfg.position_min_pct:
            # The loop was at its lower limit (in its first second, before it had lifted
            # the brake): there the potentiometer may read below its connected range, and
            # the loop never acts on a disconnected pot.  Said, not claimed as working.
            log.warning("brake control resumed at the lower limit (%.1f %%): if T_Eff stays "
                        "null, the loop holds the brake there; release it and set a "
                        "setpoint or scenario again", cmd.position_pct)
            self.out.event("brake_resumed", at_lower_limit=True)
            return
        log.warning("brake control resumed")
        self.out.event("brake_resumed")

    def _command(self, cmd: Any) -> None:
        with self._lock:      # the loop and a control request may both command
            c = self.cfg
            assert c is not None, "a brake controller needs its limits"
            pos, mode = float(cmd.position_pct), int(cmd.mode)
            if mode != 0 and not (math.isfinite(pos) and c.position_min_pct <= pos
                                  <= c.position_max_pct):
                # Never send it: release instead (the controller clips, so this is a bug).
                assert self.control is not None
                self.out.event("command_out_of_range", position_pct=pos)
                cmd = self.control.release(self._t, f"command {pos} % out of range")
                pos, mode = 0.0, 0
            self.sender.send("BRAKE_CMD", C.BRAKE_CMD, {"Seq": self._cmd_seq & 0xFFFF,
                                                       "Position": pos, "Mode": mode})
            self._cmd_seq += 1
        self.out.obj(S.CONTROL_BRAKE, {
            "t": cmd.t, "position_pct": pos, "mode": mode, "target_Nm": cmd.target_Nm,
            "measured_Nm": None if not math.isfinite(cmd.measured_Nm) else cmd.measured_Nm,
            "reason": cmd.reason})

    def status(self) -> tuple[dict[str, Any], dict[str, Any]]:
        return (self.control.status() if self.control is not None else {"enabled": False},
                self.servo.status() if self.servo is not None else {"enabled": False})
