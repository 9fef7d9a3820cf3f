"""The virtual rig's actuators: the band brake (with its motorised actuator and the
potentiometer geared to its pendulum) and the flywheel servo.

Each acts once a sample and holds the torque it puts on the load, N·m at the crank:
:attr:`BandBrake.T_band` and :attr:`Servo.T_motor`.
"""

from __future__ import annotations

import math

from sim_hw.config import BrakeConfig, Segment, ServoConfig
from sim_hw.plant import DT
from sim_hw.rider import plan_target


def pot_voltage_for(T_band: float, curve: tuple[float, float, float]) -> float:
    """Invert the true curve ``T = a0 + a1 V + a2 V²`` (V ≥ 0)."""
    a0, a1, a2 = curve
    if a2 == 0:
        return max((T_band - a0) / a1, 0.0)
    disc = a1 * a1 + 4 * a2 * (T_band - a0)
    return max((-a1 + math.sqrt(max(disc, 0.0))) / (2 * a2), 0.0)


class BandBrake:
    """The band brake's friction: set by the rider's plan segment (a ``T_Eff`` of its
    own), by an operator (:meth:`set`, :meth:`set_level`), or, from the first BRAKE_CMD
    frame on, by the motorised actuator (:meth:`command`)."""

    def __init__(self, cfg: BrakeConfig, plan: list[Segment]):
        self.cfg = cfg
        self.plan = plan
        _, seg_T = plan_target(plan, 0.0)
        self.T_band = seg_T if seg_T is not None else cfg.T_Eff
        self.override: float | None = None
        self.actuator_pos: float | None = None     # %, None until the first BRAKE_CMD
        self.actuator_target = 0.0

    def retune(self, cfg: BrakeConfig) -> None:
        """A ``changes:`` entry: the brake's own setting moves (a band that heats), unless
        an operator, the actuator or the plan's segment sets the friction."""
        self.cfg = cfg
        if self.override is None and self.actuator_pos is None:
            self.T_band = cfg.T_Eff

    def set(self, T_band: float) -> None:
        """Set the band friction torque at the crank (N·m)."""
        self.override = T_band
        self.T_band = T_band

    def set_level(self, level: float) -> None:
        """What an operator does: turn the band brake to ``level``."""
        self.set(level * self.cfg.level_Nm)

    def command(self, position_pct: float, mode: int) -> None:
        """A BRAKE_CMD frame: the actuator heads for ``position_pct`` (mode 0: 0 %)."""
        b = self.cfg
        self.actuator_target = min(max(position_pct if mode else 0.0, 0.0), 100.0)
        if self.actuator_pos is None:
            self.actuator_pos = 100.0 * (self.T_band / b.actuator_max_Nm) ** (
                1 / b.actuator_exponent) if self.T_band > 0 else 0.0

    def step(self, t: float | None) -> None:
        """One sample on, to time ``t + DT`` (``t`` None: before the recording, where the
        plan does not apply)."""
        if self.actuator_pos is not None:
            b = self.cfg
            d = (self.actuator_target - self.actuator_pos) * min(DT / b.actuator_tau_s, 1.0)
            lim = b.actuator_rate_pct_per_s * DT
            self.actuator_pos += min(max(d, -lim), lim)
            self.T_band = b.actuator_max_Nm * (max(self.actuator_pos, 0.0) / 100.0
                                               ) ** b.actuator_exponent
        elif self.override is None and t is not None:
            _, seg_T = plan_target(self.plan, t + DT)
            if seg_T is not None:
                self.T_band = seg_T

    def pot_voltage(self) -> float:
        """The potentiometer's true voltage at the present friction."""
        return pot_voltage_for(self.T_band, self.cfg.pot_curve)


class Servo:
    """A servo motor on the flywheel, with its drive's PI speed loop and current-loop
    lag, commanded by SERVO_CMD frames."""

    def __init__(self, cfg: ServoConfig):
        self.cfg = cfg
        self.setpoint: float | None = None
        self.T_motor = 0.0
        self.integral = 0.0

    def command(self, speed: float, mode: int) -> bool:
        """Track ``speed`` (rad/s at the crank), or (mode 0) torque off; whether this
        turned the servo on."""
        if not self.cfg.enabled:
            return False
        engaged = bool(mode) and self.setpoint is None
        self.setpoint = speed if mode else None
        if not mode:
            self.T_motor = 0.0
            self.integral = 0.0
        return engaged

    def step(self, load_speed: float) -> None:
        """One sample of the speed loop (anti-windup: no integration into the limit)."""
        sv = self.cfg
        if self.setpoint is None:
            return
        err = self.setpoint - load_speed
        lim = sv.torque_limit_Nm
        trial = self.integral + sv.ki_Nm_per_rad * err * DT
        T_cmd = sv.kp_Nms_per_rad * err + trial
        if abs(T_cmd) < lim:
            self.integral = trial
        T_cmd = min(max(T_cmd, -lim), lim)
        self.T_motor += (T_cmd - self.T_motor) * min(DT / sv.torque_time_constant_s, 1.0)
