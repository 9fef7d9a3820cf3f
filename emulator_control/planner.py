"""The dynamic-equivalence planner.

``plan_road`` gives a road-riding situation's I_Eff, T_Eff, work rate and
speed from the paper's simplified eqs. 5/6, the physical eq. 4, or the
Martin et al. road-load model.  It also gives the road drivetrain stiffness
for that gear and the transition frequency, which tells whether the rigid
model is adequate.  ``plan_equivalent`` goes the other way, from a lab setup
to the road situation it emulates.  ``plan_ergometer`` turns a road
situation into this rig's concrete settings: flywheel stage, chain, and the
brake potentiometer setpoint.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from contract import paper
from contract.errors import CalibrationError, ConfigError
from contract.limits import RANGES
from emulator_control.config import ErgometerConfig
from pipeline import calfit, roadload
from pipeline import equivalence as eq
from pipeline.transfer import transition_rpm

# The paper measured 3000 N·m/rad at 52/18 (rear wheel locked) and computed
# 8650 N·m/rad for the chain alone.  The chain part scales with the
# chainring radius squared; the rest (sprockets, axles, frame) is taken as
# fixed about the crank.
K_ROAD_52_18 = paper.K_EFF_CHAIN
K_CHAIN_52 = 8650.0
K_OTHER = 1.0 / (1.0 / K_ROAD_52_18 - 1.0 / K_CHAIN_52)


def road_stiffness(chainring_teeth: int = 52) -> float:
    """Approximate road-bicycle K_Eff about the crank (N·m/rad)."""
    k_chain = K_CHAIN_52 * (chainring_teeth / 52) ** 2
    return 1.0 / (1.0 / k_chain + 1.0 / K_OTHER)


MAX_RIDER_POWER_W = 2500.0    # beyond a sprinter's peak: a plan asking more is a typo


def check_rider_can(p: RoadPlan) -> RoadPlan:
    """Refuse a road situation no rider could ride (a user's plan; the control loop,
    which follows a rider wherever they go, does not call this)."""
    if p.work_rate_W > MAX_RIDER_POWER_W:
        raise ConfigError(f"this situation needs {p.work_rate_W:.0f} W at the crank "
                          f"({p.T_Eff:.0f} N·m), more than a rider produces (at most about "
                          f"{MAX_RIDER_POWER_W:.0f} W): check the grade, the wind and the gear")
    return p


def check_range(name: str, value: float) -> float:
    lo, hi, unit = RANGES[name]
    if not lo <= value <= hi:
        raise ConfigError(f"{name} {value:g} {unit}: expected {lo:g} … {hi:g} {unit}")
    return value


@dataclass
class RoadPlan:
    model: str
    gear: str
    gear_ratio: float
    cadence_rpm: float
    I_Eff: float
    T_Eff: float
    work_rate_W: float
    speed_mps: float
    K_Eff_road: float
    transition_rpm: float
    rigid_model_adequate: bool
    note: str
    terms_W: dict[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _teeth(gear: str) -> tuple[int | None, float]:
    g = eq.parse_gear(gear)
    if "/" in str(gear):
        return int(str(gear).split("/")[0]), g
    return None, g


def plan_road(gear: str, cadence: float, *, model: Literal["eq5", "eq4", "martin"] = "eq5",
              rider_mass: float = 77.8, bike_mass: float = 12.3, wheel_radius: float | None = None,
              grade: float = 0.0, wind_mps: float = 0.0, CdA: float = 0.5, Crr: float = 0.0045,
              ) -> RoadPlan:
    check_range("cadence", cadence)
    check_range("rider_mass", rider_mass)
    check_range("bike_mass", bike_mass)
    check_range("grade", grade)
    check_range("wind_mps", wind_mps)
    if wheel_radius is not None:
        check_range("wheel_radius", wheel_radius)
    front, g = _teeth(gear)
    R = eq.WHEEL_RADIUS if wheel_radius is None else wheel_radius
    speed = eq.road_speed(g, cadence) * R / eq.WHEEL_RADIUS
    w = eq.rpm_to_rad_s(cadence)
    terms = None
    if model == "eq5":
        if grade or wind_mps or wheel_radius or rider_mass != 77.8 or bike_mass != 12.3:
            raise ConfigError("plan road --model eq5 is the paper's nominal situation; use "
                              "--model eq4 or martin for masses, wheel radius, grade or wind")
        I, T = eq.road_I_eff(g), eq.road_T_eff(g, cadence)
        W = eq.road_work_rate(g, cadence)
    else:
        # eq. 4's inertia with explicit masses (wheels 1.2 kg, I_D 0.08 kg·m² each)
        bike = eq.RoadBicycle(m_B=bike_mass - 2 * 1.2 - 0.9 - 0.3, m_C=rider_mass, m_D=1.2,
                              m_F=0.9, m_G=0.3, I_D=0.08, I_F=eq.I_EFF_0, I_G=0.0, R_D=R)
        I = bike.I_eff(g)
        x = roadload.MartinInputs(V_g=speed, mass=rider_mass + bike_mass, CdA=CdA, Crr=Crr,
                                  rho=eq.AIR_DENSITY, grade=grade, V_w=wind_mps, D_w=0.0,
                                  D_b=0.0, r_wheel=R, efficiency=eq.DRIVETRAIN_EFFICIENCY)
        terms = roadload.martin_terms(x)
        W = terms["total"]
        T = W / w
    K = road_stiffness(front or 52)
    wz = transition_rpm(K, I)
    adequate = cadence < 0.5 * wz
    note = (f"the cadence is well below ω_z ≈ {wz:.0f} rpm: the rigid model is adequate"
            if adequate else
            f"the cadence is not well below ω_z ≈ {wz:.0f} rpm: drivetrain compliance shifts "
            "the crank-angle response (use the compliant model)")
    return RoadPlan(model=model, gear=str(gear), gear_ratio=g, cadence_rpm=cadence, I_Eff=I,
                    T_Eff=T, work_rate_W=W, speed_mps=speed, K_Eff_road=K, transition_rpm=wz,
                    rigid_model_adequate=adequate, note=note, terms_W=terms)


def plan_equivalent(inertia: float, cadence: float, power: float) -> dict[str, Any]:
    """The road situation a lab setup emulates (the paper's discussion example)."""
    check_range("inertia", inertia)
    check_range("cadence", cadence)
    check_range("power", power)
    g = eq.gear_for_inertia(inertia)
    front, back = eq.nearest_teeth(g)
    T_lab = power / eq.rpm_to_rad_s(cadence)
    T_road = eq.road_T_eff(g, cadence)
    wind = eq.headwind_for_torque(g, cadence, T_lab)
    return {"I_Eff": inertia, "cadence_rpm": cadence, "power_W": power, "gear_ratio": g,
            "gear": f"{front}/{back}", "T_Eff_lab": T_lab, "T_Eff_road": T_road,
            "headwind_mps": wind, "speed_mps": eq.road_speed(g, cadence)}


def martin_example() -> dict[str, float]:
    """The worked example in the project's golden numbers."""
    x = roadload.MartinInputs(V_g=8.36, mass=90, CdA=0.2565, F_w=0.0044, Crr=0.0032,
                              rho=1.225, grade=0.003, V_w=2.94, D_w=310, D_b=340,
                              I_wheels=0.14, r_wheel=0.311, V_i=8.28, V_f=8.45, dt=56.42,
                              efficiency=0.976)
    return roadload.martin_terms(x)



def plan_ergometer(rig: ErgometerConfig, gear: str, cadence: float, *,
                   model: Literal["eq5", "eq4", "martin"] = "eq5",
                   pot_curve: tuple[str, list[float], tuple[float, float]] | None = None,
                   **road: Any) -> dict[str, Any]:
    """The concrete settings that make this rig emulate a road situation.

    * the flywheel stage whose I_Eff = I_crank + I_fly·ratio² is nearest the road's;
    * the chain whose drivetrain stiffness is nearest the road's K_Eff;
    * the brake potentiometer setpoint for the road's T_Eff, through the
      calibration inverse (``pot_curve`` = form, coefficients, valid range).
    """
    rp = plan_road(gear, cadence, model=model, **road)
    options = [(st, rig.crank_side_inertia_kgm2 + rig.flywheel_inertia_kgm2 * st.ratio ** 2)
               for st in rig.stages]
    stage, I_ach = min(options, key=lambda o: abs(o[1] - rp.I_Eff))
    chain = min(rig.chains, key=lambda c: abs(c.K_Eff_Nm_per_rad - rp.K_Eff_road))
    K_ach = chain.K_Eff_Nm_per_rad
    out: dict[str, Any] = {
        "gear": gear, "cadence_rpm": cadence, "model": model,
        "I_Eff_desired": rp.I_Eff, "I_Eff_achieved": I_ach, "stage": stage.name,
        "stage_ratio": stage.ratio, "I_Eff_error_pct": 100 * (I_ach - rp.I_Eff) / rp.I_Eff,
        "K_Eff_target": rp.K_Eff_road, "chain": chain.name, "K_Eff_achieved": K_ach,
        "T_Eff": rp.T_Eff, "work_rate_W": rp.work_rate_W, "speed_mps": rp.speed_mps,
        "transition_rpm": transition_rpm(K_ach, I_ach),
        "stages_considered": {st.name: I for st, I in options},
        "pot_setpoint_V": None, "pot_note": "no calibration given",
    }
    if pot_curve is not None:
        form, coef, rng = pot_curve
        w = eq.rpm_to_rad_s(cadence)
        try:
            out["pot_setpoint_V"] = calfit.inverse(form, coef, rp.T_Eff, w, rng)
            out["pot_note"] = f"{form} curve, valid {rng[0]:.2f}–{rng[1]:.2f} V"
        except CalibrationError as e:
            out["pot_note"] = str(e)
    return out
