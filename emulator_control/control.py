"""Closed-loop road-load control: make the band brake's T_Eff follow the road.

Once per crank cycle the target T_Eff is recomputed for the current cadence
from the scenario (:func:`emulator_control.planner.plan_road`: the paper's
eq. 5/6, eq. 4 or the Martin et al. road model, with grade and wind).  On
every potentiometer frame (100 Hz) a PI controller moves the brake actuator
so that the *calibrated* T_Eff tracks it:

* the integrator carries the position (bumpless start from the minimum);
* anti-windup by conditional integration: the integrator does not run
  further into a limit it is already pushing against;
* the command is clipped to ``[position_min, position_max]`` and rate-limited;
* a non-finite measurement holds the position (no integration on nothing).

Releasing (mode 0, position 0) is latched: the daemon releases on a frame
outage, an out-of-range command or an e-stop, and the loop stays released
until :meth:`RoadLoadController.resume`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from contract.errors import ConfigError
from emulator_control.config import ControlConfig, Scenario
from emulator_control.planner import plan_road

MODE_RELEASE, MODE_POSITION = 0, 1


@dataclass(frozen=True)
class Command:
    t: float                 # s, session time of the potentiometer sample it answers
    position_pct: float
    mode: int
    target_Nm: float
    measured_Nm: float
    reason: str = ""


class RoadLoadController:
    def __init__(self, cfg: ControlConfig):
        if cfg.position_min_pct >= cfg.position_max_pct:
            raise ConfigError(f"control.position_min_pct {cfg.position_min_pct} must be below "
                              f"position_max_pct {cfg.position_max_pct}")
        self.cfg = cfg
        self.position = cfg.position_min_pct
        self.integral = cfg.position_min_pct
        self._before_release = (self.position, self.integral)
        self.target = math.nan
        self.rpm = math.nan
        self.last_t: float | None = None
        self.released = False
        self.reason = ""
        self.commands = 0

    def target_for(self, rpm: float) -> float:
        """The road's T_Eff (N·m) at this cadence (or the fixed setpoint)."""
        c = self.cfg
        if c.T_Eff_setpoint_Nm is not None:
            return c.T_Eff_setpoint_Nm
        s = c.scenario
        kw = {} if s.model == "eq5" else {"rider_mass": s.rider_mass_kg,
                                         "bike_mass": s.bike_mass_kg, "grade": s.grade,
                                         "wind_mps": s.wind_mps}
        return plan_road(s.gear, min(max(rpm, 10.0), 200.0), model=s.model, **kw).T_Eff

    def set_setpoint(self, T_Eff_Nm: float | None) -> None:
        """A fixed target (N·m), or None to follow the scenario again."""
        self.cfg = self.cfg.model_copy(update={"T_Eff_setpoint_Nm": T_Eff_Nm})
        self.on_cadence(self.rpm)

    def set_scenario(self, scenario: Scenario | dict[str, Any]) -> None:
        """A new road to emulate (a ``Scenario``, or its fields as sent over the control
        API); refused (ValidationError, ConfigError) if invalid or if the planner
        refuses it."""
        if not isinstance(scenario, Scenario):
            scenario = Scenario.model_validate(scenario)
        trial = self.cfg.model_copy(update={"scenario": scenario, "T_Eff_setpoint_Nm": None})
        probe = RoadLoadController(trial)
        probe.target_for(self.rpm if math.isfinite(self.rpm) else 60.0)   # raises if invalid
        self.cfg = trial
        self.on_cadence(self.rpm)

    def on_cadence(self, rpm: float) -> None:
        """A cycle completed at ``rpm``: recompute the target."""
        if math.isfinite(rpm) and rpm > 0:
            self.rpm = rpm
            self.target = self.target_for(rpm)

    def update(self, t: float, measured: float) -> Command | None:
        """One potentiometer sample: the next actuator command, or None."""
        c = self.cfg
        if self.released or not math.isfinite(self.target):
            self.last_t = t
            return None
        dt = 0.0 if self.last_t is None else min(max(t - self.last_t, 0.0), 0.1)
        self.last_t = t
        if not math.isfinite(measured):
            return None
        e = self.target - measured
        lo, hi = c.position_min_pct, c.position_max_pct
        trial = self.integral + c.ki_pct_per_Nm_s * e * dt
        u_raw = trial + c.kp_pct_per_Nm * e
        # Conditional integration: not further into a limit already reached.
        if not ((u_raw > hi and e > 0) or (u_raw < lo and e < 0)):
            self.integral = min(max(trial, lo), hi)
        u = min(max(self.integral + c.kp_pct_per_Nm * e, lo), hi)
        step = c.rate_limit_pct_per_s * dt
        u = min(max(u, self.position - step), self.position + step)
        self.position = u
        self.commands += 1
        return Command(t, u, MODE_POSITION, self.target, measured)

    def release(self, t: float, reason: str) -> Command:
        """Brake off, latched until :meth:`resume`."""
        if not self.released:      # the first release keeps where the loop was
            self._before_release = (self.position, self.integral)
        self.released = True
        self.reason = reason
        self.position = 0.0
        self.integral = self.cfg.position_min_pct
        return Command(t, 0.0, MODE_RELEASE, self.target, math.nan, reason)

    def resume(self, t: float = 0.0) -> Command:
        """Back in control, bumplessly: the actuator returns to where the loop held it
        before the release, and the loop goes on from there toward the target in
        force.  The returned command must be sent: with the brake released the
        potentiometer reads below its connected range (T_Eff null), so no
        measurement would ever restart the loop by itself."""
        self.released = False
        self.reason = ""
        self.last_t = None
        self.position, self.integral = self._before_release
        return Command(t, self.position, MODE_POSITION, self.target, math.nan, "resumed")

    def status(self) -> dict[str, object]:
        return {"enabled": True, "released": self.released, "reason": self.reason,
                "target_Nm": None if math.isnan(self.target) else self.target,
                "position_pct": self.position, "cadence_rpm": None if math.isnan(self.rpm)
                else self.rpm, "commands": self.commands}
