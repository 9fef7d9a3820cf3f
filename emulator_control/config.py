"""Typed configuration of road-load control, inertia emulation and the ergometer
(their sections of ``rig.yaml``: ``control``, ``emulation``, ``ergometer``).

Read once at start-up; immutable models.  Every key is documented in
``docs/configuration.md``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from contract import paper
from contract.config import StrictModel


class Scenario(StrictModel):
    """The road situation the rig emulates (``ergorig plan road`` takes the same)."""

    gear: str = Field("52/17", pattern=r"^\d{1,3}/\d{1,3}$|^\d+(\.\d+)?$")
    model: Literal["eq5", "eq4", "martin"] = "eq5"
    rider_mass_kg: float = Field(77.8, gt=20, le=200)
    bike_mass_kg: float = Field(12.3, gt=3, le=50)
    grade: float = Field(0.0, ge=-0.3, le=0.3)
    wind_mps: float = Field(0.0, ge=-30, le=30)


class GearStage(StrictModel):
    name: str
    ratio: float = Field(gt=0, le=100, description="flywheel turns per crank turn")


class ChainOption(StrictModel):
    name: str
    K_Eff_Nm_per_rad: float = Field(gt=0, le=1e6, description="drivetrain stiffness with it, "
                                    "at the crank (measure with `ergorig calibrate stiffness`)")


def _paper_stages() -> list[GearStage]:
    return [GearStage(name="single stage 3.7:1 (Monark-like)", ratio=3.7),
            GearStage(name="three-stage 16.4:1 (the paper's emulator)", ratio=16.4)]


def _paper_chains() -> list[ChainOption]:
    return [ChainOption(name="standard 1/2-inch chain", K_Eff_Nm_per_rad=paper.K_EFF_CHAIN)]


class ErgometerConfig(StrictModel):
    """What this rig physically offers (``ergorig plan ergometer`` chooses from it)."""

    flywheel_inertia_kgm2: float = Field(0.3778, gt=0, le=50, description="the flywheel's own "
                                         "inertia; I_Eff = crank side + this × ratio²")
    crank_side_inertia_kgm2: float = Field(0.0, ge=0, le=10)
    stages: list[GearStage] = Field(default_factory=_paper_stages, min_length=1)
    chains: list[ChainOption] = Field(default_factory=_paper_chains, min_length=1)


class ControlConfig(StrictModel):
    """Closed-loop road-load control of the band brake (off by default)."""

    enabled: bool = False
    scenario: Scenario = Scenario()
    T_Eff_setpoint_Nm: float | None = Field(None, ge=0, le=100, description="a fixed target "
                                            "instead of the scenario's road load")
    kp_pct_per_Nm: float = Field(0.8, ge=0, le=50)
    ki_pct_per_Nm_s: float = Field(2.0, ge=0, le=100)
    rate_limit_pct_per_s: float = Field(40.0, gt=0, le=1000)
    position_min_pct: float = Field(0.0, ge=0, le=100)
    position_max_pct: float = Field(100.0, ge=0, le=100)
    frame_timeout_s: float = Field(0.07, gt=0.005, le=5.0, description="release the brake "
                                   "when encoder or pedal frames stop this long (checked every "
                                   "10 ms, so the release comes within 100 ms)")


MAX_EMULATED_KGM2 = 500.0     # the largest inertia the servo is asked to emulate


class EmulationConfig(StrictModel):
    """Inertia emulation with a servo motor on the flywheel (model following)."""

    enabled: bool = False
    I_Eff_target: float = Field(paper.I_EFF_ROAD, gt=0, le=MAX_EMULATED_KGM2,
                                description="the inertia to feel, kg m^2")
    T_Eff_target: float = Field(paper.T_EFF_60RPM, ge=0, le=200, description="the virtual plant's "
                                "resistance, N m (the physical brake should be set to it)")
