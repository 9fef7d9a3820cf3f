"""Typed configuration of the virtual rig (``ergorig sim run --sim-config sim.yaml``).

Every field is documented in ``docs/simulator.md``.  Presets name the paper's
two Table 1 configurations; a preset fills the ``drive`` section and any
field given explicitly wins.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from contract import paper
from contract.config import StrictModel


class DriveConfig(StrictModel):
    I_Eff: float = Field(paper.I_EFF_ROAD, gt=0, le=500, description="total inertia, kg m^2")
    I_Crk: float = Field(0.06, gt=0, le=5, description="crank-side inertia, kg m^2")
    K_Eff: float | None = Field(paper.K_EFF_CHAIN, gt=0, le=1e7,
                                description="drivetrain stiffness, N m/rad; null = rigid")
    C_Eff: float = Field(2.0, ge=0, le=1e4, description="drivetrain damping, N m s/rad")
    wind_c2: float = Field(0.0, ge=0, le=1.0,
                           description="flywheel wind friction, N m s^2/rad^2 (crank axis)")
    viscous_c1: float = Field(0.0, ge=0, le=10.0, description="viscous bearing drag, N m s/rad")
    freewheel: bool = Field(False, description="one-way clutch between crank and load")
    freewheel_threshold_Nm: float = Field(0.0, ge=-5, le=5, description="contact torque at "
                                                                      "which the clutch slips")
    backlash_deg: float = Field(0.0, ge=0, le=20, description="concealed: the chain's total "
                                "free play at the crank, deg (a dead zone of ± half of it in "
                                "the spring); 0 = none")

    @model_validator(mode="after")
    def _crk_below_total(self) -> DriveConfig:
        if self.I_Crk >= self.I_Eff:
            raise ValueError(f"I_Crk={self.I_Crk} must be below I_Eff={self.I_Eff}")
        if self.backlash_deg and (self.K_Eff is None or self.freewheel):
            raise ValueError(f"backlash_deg={self.backlash_deg} needs a compliant drive "
                             "(K_Eff set) without a freewheel")
        return self

    @property
    def K(self) -> float:
        return math.inf if self.K_Eff is None else self.K_Eff


class BrakeConfig(StrictModel):
    T_Eff: float = Field(paper.T_EFF_60RPM, ge=0, le=100, description="resistance set by the band brake, N m")
    # The true potentiometer curve T_band = a0 + a1 V + a2 V^2 (V in volts).
    pot_curve: tuple[float, float, float] = (1.5, 8.0, 0.4)
    pot_noise_V: float = Field(0.002, ge=0, le=0.5)
    pot_rate_hz: float = Field(100.0, gt=0, le=1000)
    level_Nm: float = Field(3.0, gt=0, le=20, description="band friction per brake level, as a "
                            "calibration plan's operator sets it (N m at the crank)")
    # The motorised band-brake actuator, engaged by the first BRAKE_CMD frame.
    actuator_max_Nm: float = Field(45.0, gt=0, le=200, description="band friction at 100 %")
    actuator_exponent: float = Field(1.3, ge=0.5, le=3, description="friction ∝ position^this")
    actuator_tau_s: float = Field(0.08, gt=0, le=5, description="position response time")
    actuator_rate_pct_per_s: float = Field(150.0, gt=0, le=5000, description="slew limit")


class Segment(StrictModel):
    """One piece of the cadence plan: a plateau (``rpm``) or a ramp (``rpm`` → ``to_rpm``)."""

    rpm: float = Field(gt=5, le=200)
    duration_s: float = Field(gt=0, le=36000)
    to_rpm: float | None = Field(None, gt=5, le=200)
    T_Eff: float | None = Field(None, ge=0, le=100, description="brake setting for this segment")


# Shipped simulator configs: labs of different tidiness (docs/simulator.md, Profiles).
PROFILES = Path(__file__).parent / "profiles"


class RiderConfig(StrictModel):
    mean_torque_shape: tuple[float, float, float] = Field(
        (1.0, 0.70, 0.10), description="per-leg [a1, a2, a4] relative harmonic amplitudes")
    peak_angle_deg: float = Field(100.0, ge=0, le=360)
    asymmetry: float = Field(0.04, ge=-0.5, le=0.5, description="right leg stronger by this fraction")
    variability_Nm: float = Field(0.3, ge=0, le=20, description="cycle-to-cycle mean-torque sd, N m")
    shape_variability: float = Field(0.08, ge=0, le=0.5, description="relative sd of a2 per cycle")
    peak_jitter_deg: float = Field(3.0, ge=0, le=30, description="sd of the peak angle per cycle")
    shape_effort_exponent: float = Field(0.0, ge=0, le=2, description="a2 grows as (mean "
                                         "torque / shape_reference_Nm)^this: a harder effort "
                                         "is a choppier one (0 = the shape is fixed)")
    shape_reference_Nm: float = Field(20.7, gt=0, le=300)
    effort_drift_Nm: float = Field(0.0, ge=0, le=20, description="sd of a slow wander of the "
                                   "rider's effort (mean torque), N m; 0 = none")
    cadence_wander_rpm: float = Field(0.0, ge=0, le=20, description="sd of a slow wander of the "
                                      "cadence the rider aims at, rpm; 0 = none")
    wander_time_s: float = Field(8.0, gt=0.5, le=600, description="correlation time of both "
                                 "wanders (first-order, re-drawn each half revolution)")
    speed_reflex_time_s: float | None = Field(None, gt=0.05, le=5, description="a rider "
                                              "pushes harder when the crank slows within a "
                                              "revolution: the time constant of that push, s "
                                              "(null = no reflex)")
    speed_reflex_deadband: float = Field(0.15, ge=0, le=0.9, description="the reflex acts "
                                         "below (1 − this) × the cadence aimed at")
    speed_reflex_lag_s: float = Field(0.1, gt=0.001, le=1, description="the speed the reflex "
                                      "feels: first-order, this time constant")
    ankle_amplitude_deg: float = Field(12.0, ge=0, le=45)
    cadence_time_constant_s: float = Field(2.0, gt=0.2, le=30)
    warmup_s: float = Field(8.0, ge=0, le=120, description="pedalling before the recording starts")
    max_mean_torque_Nm: float = Field(70.0, gt=0, le=300, description="the rider's strength")
    plan: list[Segment] = Field(default_factory=lambda: [Segment(rpm=60, duration_s=3600)])


class SensorConfig(StrictModel):
    encoder_counts: int = Field(16384, ge=256, le=65536)
    tdc_offset_deg: float = Field(0.0, ge=-180, le=180, description="encoder reading at true TDC, deg")
    force_noise_N: float = Field(1.0, ge=0, le=100)
    force_noise_colored_N: float = Field(0.0, ge=0, le=100, description="sd of a first-order "
                                         "(red) noise on each force channel, N; 0 = none")
    force_noise_corner_hz: float = Field(2.0, gt=0.01, le=400, description="its corner: flat "
                                         "below, falling 20 dB/decade above")
    force_offset_N: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    force_drift_N_per_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    torque_delay_s: float = Field(0.0, ge=0, le=0.05, description="concealed: force channel lag")
    torque_gain: float = Field(1.0, ge=0.3, le=3.0, description="concealed: both dynamometers "
                               "read this × the true force (1.0 = none); measured ÷ true")
    torque_lowpass_hz: float | None = Field(None, gt=0.5, le=500, description="concealed: a "
                                            "first-order low-pass on the torque sensor, "
                                            "cut-off Hz (null = none)")
    clock_drift_ppm: float = Field(0.0, ge=0, le=200, description="concealed: the "
                                   "dynamometers' clock runs fast against the encoder's by "
                                   "this many parts per million, so the force channels' lag "
                                   "grows by as many µs per s of recording (0 = none)")
    force_crosstalk: float = Field(0.0, ge=-0.2, le=0.2, description="concealed: each "
                                   "dynamometer's tangential channel also reads this "
                                   "fraction of its normal force (0 = none)")
    encoder_eccentricity_deg: float = Field(0.0, ge=0, le=5, description="encoder mounted off "
                                            "centre: reading error amplitude at 1/rev")
    encoder_eccentricity_phase_deg: float = Field(0.0, ge=-360, le=360)


class ServoConfig(StrictModel):
    """A servo motor on the flywheel (its torque acts at the load, through the
    compliant drivetrain), with its drive's own PI speed loop at 1 kHz."""

    enabled: bool = False
    kp_Nms_per_rad: float = Field(1200.0, ge=0, le=1e5, description="speed-loop gain, "
                                  "crank-side N m per rad/s")
    ki_Nm_per_rad: float = Field(24000.0, ge=0, le=1e7)
    torque_limit_Nm: float = Field(150.0, gt=0, le=2000, description="crank-side")
    torque_time_constant_s: float = Field(0.002, gt=0, le=0.1, description="current-loop lag "
                                          "(its bandwidth is 1/(2π·this))")
    rider_feels_I_Eff: float | None = Field(None, gt=0, le=500, description="the inertia the "
                                            "rider's cadence control adapts to once the servo "
                                            "is on (the emulated one); default: unchanged")


class Outage(StrictModel):
    at_s: float = Field(ge=0, le=86400, description="simulated time the bus goes silent")
    duration_s: float = Field(gt=0, le=3600)


FAULT_KINDS = ("drop", "burst", "duplicate", "reorder", "corrupt", "unknown_id", "wrong_dlc",
               "error_frame", "stuck", "saturate", "encoder_glitch", "pot_disconnect",
               "heartbeat_loss", "clock_jump", "seq_jump", "seq_reset", "extended_spoof")


class Fault(StrictModel):
    """One injected fault (docs/faults.md).  Rates apply per frame (or per sample
    for ``encoder_glitch``); windows are ``[at_s, at_s + duration_s)`` in simulated time."""

    kind: Literal["drop", "burst", "duplicate", "reorder", "corrupt", "unknown_id", "wrong_dlc",
                  "error_frame", "stuck", "saturate", "encoder_glitch", "pot_disconnect",
                  "heartbeat_loss", "clock_jump", "seq_jump", "seq_reset", "extended_spoof"]
    probability: float = Field(0.0, ge=0, le=0.2, description="per frame (per sample for "
                               "encoder_glitch, unknown_id, error_frame, extended_spoof)")
    at_s: float = Field(0.0, ge=0, le=86400)
    duration_s: float = Field(0.0, ge=0, le=3600)
    samples: int = Field(0, ge=0, le=100000, description="burst: consecutive samples lost")
    channel: Literal["pedal_r", "pedal_l"] = "pedal_r"
    node: Literal["encoder", "pedal_r", "pedal_l", "brake"] = "brake"
    jump_s: float = Field(5.0, ge=-1e6, le=1e6, description="clock_jump: adapter clock step")
    seq_offset: int = Field(500, ge=1, le=65535, description="seq_jump: added to one frame's "
                            "sequence counter (with a valid checksum)")

    @model_validator(mode="after")
    def _node_for_seq(self) -> Fault:
        if self.kind in ("seq_jump", "seq_reset") and self.node == "brake":
            raise ValueError(f"{self.kind}: node must be encoder, pedal_r or pedal_l "
                             "(the nodes whose frames carry a sample's counter)")
        return self


class FaultConfig(StrictModel):
    """Injected faults (docs/simulator.md, docs/faults.md)."""

    outages: list[Outage] = Field(default_factory=list, description="no frames at all")
    inject: list[Fault] = Field(default_factory=list)
    seed: int = 7


class LoadConfig(StrictModel):
    """A load torque that is periodic in the load's own rotation, not the crank's (a
    rear wheel's out-of-round tyre or a rubbing brake at the wheel, a flywheel's
    imbalance): concealed from the nominal model."""

    periodic_Nm: float = Field(0.0, ge=0, le=20, description="amplitude at the crank, N m "
                               "(0 = none)")
    periodic_order: float = Field(3.06, gt=0.1, le=50, description="its frequency as a "
                                  "multiple of the crank's (a wheel at 52/17: 3.06)")
    periodic_phase_deg: float = Field(0.0, ge=-360, le=360)


# What a ``changes:`` entry may set in the middle of a run: physical and sensor fields
# whose change needs no new state (not the drive's kind: rigid or compliant, freewheel,
# free play; not the encoder's counts or the clock drift's history).
CHANGEABLE: dict[str, tuple[str, ...]] = {
    "drive": ("I_Eff", "I_Crk", "K_Eff", "C_Eff", "wind_c2", "viscous_c1"),
    "brake": ("T_Eff", "pot_noise_V"),
    "sensors": ("tdc_offset_deg", "force_noise_N", "force_offset_N", "torque_delay_s",
                "torque_gain", "torque_lowpass_hz", "force_crosstalk",
                "encoder_eccentricity_deg", "encoder_eccentricity_phase_deg"),
    "load": ("periodic_Nm", "periodic_order", "periodic_phase_deg"),
}


class Change(StrictModel):
    """A change in the middle of a run: at simulated time ``at_s`` (s from the start
    of the record) the named fields take these values, e.g. ``{"drive.K_Eff": 2000}``
    (a chain that loosens), ``{"sensors.torque_gain": 1.06}`` (a dynamometer's gain
    shifting).  Each value is checked against its field's own range."""

    at_s: float = Field(ge=0, le=86400, description="simulated time of the change, s")
    set: dict[str, Any] = Field(min_length=1, description="'section.field': value")

    @model_validator(mode="after")
    def _known_fields(self) -> Change:
        for key in self.set:
            section, _, name = key.partition(".")
            if name not in CHANGEABLE.get(section, ()):
                known = ", ".join(f"{s}.{f}" for s, fs in CHANGEABLE.items() for f in fs)
                raise ValueError(f"set {key!r}: not a field a change can set (one of {known})")
        return self


class SimConfig(StrictModel):
    preset: Literal["road", "monark", "custom"] = "road"
    seed: int = 1
    rig_id: str = Field("virtual", pattern=r"^[A-Za-z0-9_-]{1,32}$")
    drive: DriveConfig = DriveConfig()
    brake: BrakeConfig = BrakeConfig()
    rider: RiderConfig = RiderConfig()
    sensors: SensorConfig = SensorConfig()
    faults: FaultConfig = FaultConfig()
    servo: ServoConfig = ServoConfig()
    load: LoadConfig = LoadConfig()
    changes: list[Change] = Field(default_factory=list, description="fields that change "
                                  "at a simulated time (docs/simulator.md, Changes)")
    realtime: bool = True
    duration_s: float | None = Field(None, gt=0, le=86400)
    bus: dict[str, Any] = Field(
        default_factory=lambda: {"interface": "virtual", "channel": "ergorig"},
        description="keyword arguments of can.Bus")


    @model_validator(mode="after")
    def _changes_in_range(self) -> SimConfig:
        """Each change, applied in time order on top of the ones before, is a valid
        configuration; the message names the entry and its field."""
        state = self
        for i, ch in sorted(enumerate(self.changes), key=lambda ic: ic[1].at_s):
            try:
                state = state.changed(ch.set)
            except ValueError as e:
                raise ValueError(f"changes[{i}] (at_s {ch.at_s:g}): {e}") from None
        return self

    def changed(self, values: dict[str, Any]) -> SimConfig:
        """This configuration with ``values`` (``{"drive.K_Eff": 2000, …}``) set,
        validated section by section (ValueError naming the field)."""
        from pydantic import ValidationError

        sections: dict[str, dict[str, Any]] = {}
        for key, v in values.items():
            section, _, name = key.partition(".")
            sections.setdefault(section, {})[name] = v
        update: dict[str, Any] = {}
        for section, fields in sections.items():
            old = getattr(self, section)
            if section == "drive" and "K_Eff" in fields and (
                    (fields["K_Eff"] is None) != (old.K_Eff is None)):
                raise ValueError("drive.K_Eff: a change cannot make a rigid drive compliant "
                                 "or a compliant one rigid")
            if section == "sensors" and "torque_lowpass_hz" in fields and fields[
                    "torque_lowpass_hz"] is None and old.torque_lowpass_hz is not None:
                raise ValueError("sensors.torque_lowpass_hz: a change cannot remove the "
                                 "low-pass (set a high cut-off)")
            try:
                update[section] = type(old).model_validate({**old.model_dump(), **fields})
            except ValidationError as e:
                err = e.errors()[0]
                where = ".".join(str(x) for x in err["loc"]) or next(iter(fields))
                raise ValueError(f"{section}.{where}: {err['msg']}") from None
        return self.model_copy(update=update)


PRESETS: dict[str, dict[str, float]] = {
    # Table 1: the road-riding emulator (16.4:1 three-stage flywheel gearing).
    "road": {"I_Eff": paper.I_EFF_ROAD, "K_Eff": paper.K_EFF_CHAIN},
    # Table 1: the Monark-like configuration (3.7:1 single stage).
    "monark": {"I_Eff": paper.I_EFF_MONARK, "K_Eff": paper.K_EFF_CHAIN},
}


def with_preset(data: dict) -> dict:
    """Apply ``preset`` defaults beneath the explicit ``drive`` keys."""
    preset = data.get("preset", "road")
    if preset in PRESETS:
        drive: dict[str, Any] = dict(PRESETS[preset])
        drive.update(data.get("drive") or {})
        data = {**data, "drive": drive}
    return data
