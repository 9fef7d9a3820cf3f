"""The virtual rig: rider → drive → sensors → CAN frames, composed from its parts.

* :mod:`sim_hw.rider`: the rider's pedal forces and cadence holding;
* :mod:`sim_hw.plant`: the drive (the paper's compliant model, eq. 2, stepped
  exactly, or its nonlinear variants), and the locked rear wheel;
* :mod:`sim_hw.actuators`: the band brake with its motorised actuator and
  potentiometer, and the flywheel servo;
* :mod:`sim_hw.sensors`: encoder, dynamometers and potentiometer, with what
  hardware does to the truth and the concealed effects;
* :mod:`sim_hw.frames`: the CAN frames, through the daemon's own codec.

The resistance (band brake, the flywheel's wind friction, a load periodic in the
wheel's rotation, less the servo's torque) enters the drive as an input at the
load's speed.  The truth stays available in :attr:`VirtualRig.truth`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from daq import codec as C
from daq.codec import Codec
from pipeline.crank import DEFAULT_CRANK_LENGTH
from sim_hw.actuators import BandBrake, Servo, pot_voltage_for
from sim_hw.config import SimConfig
from sim_hw.frames import FrameEncoder
from sim_hw.plant import DT, Drive
from sim_hw.rider import Rider, plan_target
from sim_hw.sensors import Sensors

__all__ = ["DT", "Truth", "VirtualRig", "pot_voltage_for"]

TWO_PI = 2 * math.pi


@dataclass
class Truth:
    """Ground truth per sample, appended block by block."""

    t: list[np.ndarray] = field(default_factory=list)
    theta1: list[np.ndarray] = field(default_factory=list)
    theta2: list[np.ndarray] = field(default_factory=list)
    torque: list[np.ndarray] = field(default_factory=list)
    resist: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in vars(self).items()}


class VirtualRig:
    """Simulate the rig and emit the frames the real hardware would."""

    def __init__(self, cfg: SimConfig, codec: Codec | None = None,
                 crank_length: float = DEFAULT_CRANK_LENGTH, keep_truth: bool = True):
        self.cfg = cfg
        self.codec = codec or C.load_codec()
        self.rng = np.random.default_rng(cfg.seed)
        rpm0, _ = plan_target(cfg.rider.plan, 0.0)
        w0 = rpm0 * TWO_PI / 60
        self.brake = BandBrake(cfg.brake, cfg.rider.plan)
        self.servo = Servo(cfg.servo)
        self.rider = Rider(cfg.rider, I_feel=cfg.drive.I_Eff, T_guess=self._resist(w0, None),
                           rng=self.rng)
        self.drive = Drive(cfg.drive, w0, self._resist(w0, None))
        full = self.codec.by_name["PEDAL_R"].signal("ForceNormal").maximum or 1638.35
        self.sensors = Sensors(cfg.sensors, self.rng, full, crank_length)
        self.encoder = FrameEncoder(self.codec, cfg.brake.pot_rate_hz)
        self.k = 0
        self._t_int0 = 0.0
        self.keep_truth = keep_truth
        self.truth = Truth()
        # changes: (sample, values) in time order; each applied, with its time, to `changed`.
        self._changes = sorted(((round(c.at_s / DT), c.set) for c in cfg.changes),
                               key=lambda kc: kc[0])
        self.changed: list[tuple[float, dict[str, Any]]] = []
        self._warmup(cfg.rider.warmup_s)

    def _warmup(self, seconds: float) -> None:
        """Pedal unrecorded so that the record starts on the periodic orbit."""
        n = round(seconds / DT)
        self.rider.plan_offset = n * DT
        drive = self.drive
        for i in range(n):
            t = i * DT
            self.rider.update(t, drive.x[0])
            f = self.rider.forces(drive.x[0])
            self._advance(None, f[0] + f[3], self._resist(drive.load_speed, None))
        self._t_int0 = n * DT

    def _resist(self, w2: float, th2: float | None) -> float:
        """The load's resistance at load-side speed ``w2`` (and angle ``th2``, for a
        load periodic in the load's rotation), N·m at the crank."""
        r = self.brake.T_band + self.cfg.drive.wind_c2 * w2 * w2 - self.servo.T_motor
        ld = self.cfg.load
        if ld.periodic_Nm and th2 is not None:
            r += ld.periodic_Nm * math.sin(ld.periodic_order * th2
                                           + math.radians(ld.periodic_phase_deg))
        return r

    def _advance(self, t: float | None, u0: float, r0: float) -> None:
        self.brake.step(t)
        self.drive.advance(u0, r0, self.rider.total_torque, self._resist)

    # ------------------------------------------------------------------ what an operator,
    # the rider or a command frame does
    def command_servo(self, speed: float, mode: int) -> None:
        """A SERVO_CMD frame: track ``speed`` (rad/s at the crank), or torque off."""
        if self.servo.command(speed, mode) and self.cfg.servo.rider_feels_I_Eff:
            # Once the servo is on, the rider's cadence control is used to what it feels.
            self.rider.I_feel = self.cfg.servo.rider_feels_I_Eff

    def command_brake(self, position_pct: float, mode: int) -> None:
        """A BRAKE_CMD frame: the actuator heads for ``position_pct`` (mode 0: 0 %)."""
        self.brake.command(position_pct, mode)

    def set_brake(self, T_band: float) -> None:
        """Set the band-brake friction torque at the crank (N·m)."""
        self.brake.set(T_band)

    def set_brake_level(self, level: float) -> None:
        """What an operator does: turn the band brake to ``level``."""
        self.brake.set_level(level)

    def set_cadence(self, rpm: float) -> None:
        """Tell the rider to hold ``rpm``."""
        self.rider.target_override = rpm

    def hold(self, torque_Nm: float = 0.0, theta_rad: float | None = None) -> None:
        """Locked rear wheel: the rider is off and an operator holds the crank, pushing
        with ``torque_Nm`` on the right pedal (0: pedals unloaded); ``theta_rad`` puts
        the crank at that true angle first (e.g. 0 = TDC)."""
        self.drive.hold(torque_Nm, theta_rad)

    def release(self) -> None:
        """Back to riding (at the rider's plan)."""
        self.drive.release()

    def apply_change(self, values: dict[str, Any]) -> None:
        """Set ``{"section.field": value, …}`` now (a ``changes:`` entry): the
        configuration is validated again, and the drive, brake and sensors take their
        new values with their state kept."""
        self.cfg = self.cfg.changed(values)
        touched = {k.partition(".")[0] for k in values}
        if "drive" in touched:
            self.drive.retune(self.cfg.drive)
        if "brake" in touched:
            self.brake.retune(self.cfg.brake)
        if "sensors" in touched:
            self.sensors.cfg = self.cfg.sensors
        self.changed.append((self.k * DT, dict(values)))

    # ------------------------------------------------------------------ blocks
    def step_block(self, n: int, t_wall0: float | None = None) -> list[can.Message]:
        """Advance ``n`` samples; return their frames in transmission order.

        Frame timestamps are ``t_wall0 + k·dt`` when given, else simulated time.  A
        change due inside the block splits it there, so it takes effect on its sample.
        """
        frames: list[can.Message] = []
        while self._changes and self._changes[0][0] < self.k + n:
            at, values = self._changes.pop(0)
            m = max(at - self.k, 0)
            if m:
                frames += self._step(m, t_wall0)
                t_wall0 = None if t_wall0 is None else t_wall0 + m * DT
                n -= m
            self.apply_change(values)
        return frames + self._step(n, t_wall0) if n else frames

    def _step(self, n: int, t_wall0: float | None) -> list[can.Message]:
        k0 = self.k
        # Per step in Python lists (a numpy element store costs more than the
        # arithmetic here); the arrays are built once per block.
        th1_l: list[float] = []
        th2_l: list[float] = []
        tq_l: list[float] = []
        rs_l: list[float] = []
        forces_l: list[tuple[float, ...]] = []
        rider, drive, servo = self.rider, self.drive, self.servo
        for i in range(n):
            t = (k0 + i) * DT
            x = drive.x
            th1_l.append(x[0])
            th2_l.append(drive.load_angle)
            if drive.held is not None:
                th = x[0]
                T = drive.hold_torque
                forces_l.append((T, 0.0, math.pi / 2 - th, 0.0, 0.0, math.pi / 2 - th - math.pi))
                tq_l.append(T)
                rs_l.append(0.0)
                drive.advance_held()
                continue
            rider.update(t + self._t_int0, x[0])
            f = rider.forces(x[0])
            forces_l.append(f)
            servo.step(drive.load_speed)
            u = f[0] + f[3]
            r = self._resist(drive.load_speed, drive.load_angle)
            tq_l.append(u)
            rs_l.append(r)
            self._advance(t, u, r)
        th1 = np.array(th1_l, dtype=float)
        forces = np.array(forces_l, dtype=float).reshape(n, 6)
        self.k += n
        ts = (k0 + np.arange(n)) * DT
        if self.keep_truth:
            tr = self.truth
            tr.t.append(ts)
            tr.theta1.append(th1)
            tr.theta2.append(np.array(th2_l, dtype=float))
            tr.torque.append(np.array(tq_l, dtype=float))
            tr.resist.append(np.array(rs_l, dtype=float))
        readings = self.sensors.read(ts, th1, forces)
        # Every potentiometer frame of the block reads the friction at the block's end.
        true_V = self.brake.pot_voltage()
        noise_V = self.cfg.brake.pot_noise_V
        pot_V = [self.sensors.pot(true_V, noise_V) for _ in self.encoder.pot_samples(k0, n)]
        stamps = ts if t_wall0 is None else t_wall0 + (ts - ts[0])
        return self.encoder.frames(k0, stamps, readings, pot_V)
