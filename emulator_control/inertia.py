"""Inertia emulation by model following (beyond the paper).

The paper notes that electronically braked ergometers shape T_Eff only;
emulating I_Eff needs a motor with feedback.  Here a servo on the flywheel
makes a light rig (e.g. the 5.2 kg·m² Monark-like configuration) feel like a
heavy one (101.6 kg·m²):

* a virtual plant — the target rigid drive, ``I_target·ω̇_v = T_c − T_target`` —
  is integrated every sample from the *measured* crank torque (the pedal
  dynamometers), never from a differentiated encoder;
* its speed ``ω_v`` is sent to the servo drive (SERVO_CMD, 1 kHz), whose own
  speed loop makes the flywheel follow it.

The drivetrain's own compliance stays physical: the crank still turns
against the real chain's K_Eff, so the emulated rig keeps its two-mass
dynamics (the paper's compliant model) with the target inertia.  The speed
loop's stability against that two-mass resonance is analysed in
:func:`pipeline.servo.speed_loop_margins` (docs/control.md).
"""

from __future__ import annotations

import math

from contract.errors import ConfigError
from emulator_control.config import MAX_EMULATED_KGM2, EmulationConfig


class ModelFollowing:
    def __init__(self, cfg: EmulationConfig, dt: float = 0.001):
        self.cfg = cfg
        self.dt = dt
        self.omega_v = math.nan      # rad/s at the crank; NaN until started
        self.samples = 0
        self.I_target = cfg.I_Eff_target   # changed at run time by set_target

    def set_target(self, I_Eff: float) -> None:
        """Feel ``I_Eff`` from the next sample on (a known inertia change, e.g. for
        active discovery); the virtual plant keeps its speed, so the change is
        bumpless."""
        if not (math.isfinite(I_Eff) and 0 < I_Eff <= MAX_EMULATED_KGM2):
            raise ConfigError(f"inertia: I_Eff_target {I_Eff!r} outside 0–"
                              f"{MAX_EMULATED_KGM2:g} kg·m²")
        self.I_target = float(I_Eff)

    def start(self, omega: float) -> None:
        """Bumpless start at the measured crank speed (from a whole cycle's period);
        once started, later calls do nothing."""
        if math.isnan(self.omega_v):
            self.omega_v = omega

    def update(self, crank_torque: float, samples: int = 1) -> float | None:
        """``samples`` sample periods since the last update (more than one when a
        sample was lost): the speed setpoint (rad/s), or None before the start."""
        if math.isnan(self.omega_v):
            return None
        if math.isfinite(crank_torque):   # a missing sample holds the virtual plant's speed
            self.omega_v += (samples * self.dt * (crank_torque - self.cfg.T_Eff_target)
                             / self.I_target)
        self.samples += 1
        return self.omega_v

    def status(self) -> dict[str, object]:
        return {"enabled": True, "I_Eff_target": self.I_target,
                "omega_v": None if math.isnan(self.omega_v) else self.omega_v,
                "samples": self.samples}
