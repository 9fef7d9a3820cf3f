"""Dynamic equivalence between a road bicycle and an ergometer (eqs. 3–6).

The physical forms (eq. 3, ergometer; eq. 4, road bicycle) take explicit
masses, inertias and radii.  The simplified forms (eqs. 5, 6) depend only on
the gear ratio ``g_r`` (chainring teeth / freewheel teeth) and cadence (rpm);
they embody the paper's nominal rider (77.8 kg) on a Trek 560 (12.3 kg),
Cd·A = 1.0 × 0.5 m², 0.5 MPa tyres and a 95 % efficient transmission.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from contract import paper
from contract.errors import ConfigError

# Eq. (5)/(6) coefficients, verbatim from the paper.
I_EFF_0 = 3.456e-2         # kg m²
I_EFF_G2 = 10.442          # kg m² per g_r²
T_EFF_G1 = 2.125           # N m per g_r
T_EFF_G3RPM2 = 1.379e-4    # N m per (g_r³ rpm²)
SPEED_PER_G_RPM = 3.591e-2  # m/s per (g_r rpm)

# The constants behind the aerodynamic term of eq. (5) (paper and its ref. [34]).
AIR_DENSITY = 1.185        # kg/m³, consistent with 1.379e-4 given the others
CD_A_TOURIST = 1.0 * 0.5   # m²
DRIVETRAIN_EFFICIENCY = 0.95
WHEEL_RADIUS = SPEED_PER_G_RPM * 60.0 / (2 * math.pi)  # ≈ 0.343 m

MONARK_GEAR = 52 / 14      # the Monark's fixed 3.7:1
MONARK_I_EFF = paper.I_EFF_MONARK   # kg m² (Table 1/2)


def rpm_to_rad_s(rpm: float) -> float:
    return rpm * 2 * math.pi / 60.0


def parse_gear(gear: str | float) -> float:
    """``"52/17"`` → 3.0588; a number is returned as is.  Raises ConfigError."""
    if isinstance(gear, int | float):
        g = float(gear)
    else:
        try:
            if "/" in gear:
                a, b = gear.split("/")
                g = float(a) / float(b)
            else:
                g = float(gear)
        except (ValueError, ZeroDivisionError) as e:
            raise ConfigError(f"gear {gear!r}: expected CHAINRING/COG like 52/17 or a ratio") from e
    if not 0.2 <= g <= 10:
        raise ConfigError(f"gear ratio {g:.3f}: expected 0.2 … 10")
    return g


# ---------------------------------------------------------------- eq. (5), (6)

def road_I_eff(g_r: float) -> float:
    """Eq. (5): road-riding effective inertia (kg·m²)."""
    return I_EFF_0 + I_EFF_G2 * g_r * g_r


def road_T_eff(g_r: float, rpm: float) -> float:
    """Eq. (5): road-riding effective resistance torque (N·m), still air."""
    return T_EFF_G1 * g_r + T_EFF_G3RPM2 * g_r ** 3 * rpm * rpm


def road_work_rate(g_r: float, rpm: float) -> float:
    """Eq. (6): work rate (W)."""
    return 2.225e-1 * g_r * rpm + 1.444e-5 * g_r ** 3 * rpm ** 3


def road_speed(g_r: float, rpm: float) -> float:
    """Eq. (6): road speed (m/s)."""
    return SPEED_PER_G_RPM * g_r * rpm


def gear_for_inertia(I_eff: float) -> float:
    """Invert eq. (5): the road gear ratio whose I_Eff equals ``I_eff``."""
    if I_eff <= I_EFF_0:
        raise ConfigError(f"inertia {I_eff} kg·m²: expected > {I_EFF_0} (the crank alone)")
    return math.sqrt((I_eff - I_EFF_0) / I_EFF_G2)


def nearest_teeth(g_r: float, chainrings: range = range(24, 54),
                  cogs: range = range(11, 41)) -> tuple[int, int]:
    """The chainring/cog pair (in realistic ranges) closest to ``g_r``."""
    best = min((abs(a / b - g_r), a, b) for a in chainrings for b in cogs)
    return best[1], best[2]


def headwind_for_torque(g_r: float, rpm: float, T_target: float) -> float:
    """Headwind (m/s) that raises eq. (5)'s road T_Eff to ``T_target``.

    Uses the aerodynamic part of eq. (5) with the relative air speed
    ``v + w``: ``T = 2.125 g + ½ρ CdA (v+w)² · g R / η``.
    """
    v = road_speed(g_r, rpm)
    k = 0.5 * AIR_DENSITY * CD_A_TOURIST * g_r * WHEEL_RADIUS / DRIVETRAIN_EFFICIENCY
    aero = T_target - T_EFF_G1 * g_r
    if aero < k * v * v:
        return -(v - math.sqrt(max(aero, 0.0) / k))  # a tailwind would be needed
    return math.sqrt(aero / k) - v


# ---------------------------------------------------------------- eq. (3), (4)

@dataclass(frozen=True)
class Ergometer:
    """Eq. (3) quantities of a flywheel ergometer (Fig. 1a)."""

    I_X: float     # chainring, pedals, cranks about the crank axis, kg m²
    I_Y: float     # freewheel, kg m²
    I_Z: float     # flywheel, kg m²
    gear: float    # R_X / R_Y
    R_Z: float     # flywheel radius, m

    def I_eff(self) -> float:
        return self.I_X + self.gear ** 2 * (self.I_Y + self.I_Z)

    def T_eff(self, F_Z: float) -> float:
        """Resistance torque (N·m) for band-brake force ``F_Z`` (N)."""
        return self.gear * self.R_Z * F_Z


@dataclass(frozen=True)
class RoadBicycle:
    """Eq. (4) quantities of a road bicycle and rider (Fig. 1b)."""

    m_B: float   # frame, kg
    m_C: float   # rider, kg
    m_D: float   # each wheel, kg
    m_F: float   # chainrings + cranks + pedals, kg
    m_G: float   # freewheel, kg
    I_D: float   # each wheel about its axle, kg m²
    I_F: float   # chainrings + cranks + pedals about the crank axis, kg m²
    I_G: float   # freewheel, kg m²
    R_D: float   # wheel radius, m

    def I_eff(self, g_r: float) -> float:
        m = self.m_B + self.m_C + 2 * self.m_D + self.m_F + self.m_G
        return self.I_F + g_r ** 2 * (self.R_D ** 2 * m + 2 * self.I_D + self.I_G)

    def T_eff(self, g_r: float, F_C: float) -> float:
        """Resistance torque (N·m) for total opposing force ``F_C`` (N)."""
        return g_r * self.R_D * F_C


# ---------------------------------------------------------------- Table 2

@dataclass(frozen=True)
class LabSituation:
    """``I_Eff(g) = a + b·g²`` for a laboratory pedaling situation."""

    name: str
    a: float
    b: float
    fixed_gear: float | None = None

    def I_eff(self, g_r: float) -> float:
        g = self.fixed_gear if self.fixed_gear is not None else g_r
        return self.a + self.b * g * g


#: The Velodyne's share of road-riding inertia in the same gear (the paper's "68
#: percent"), as its Table 2 values imply (see LAB_SITUATIONS).
VELODYNE_RATIO = 0.6804


def _two_point(name: str, lo: float, hi: float) -> LabSituation:
    # Solve a + b g² through the paper's Table 2 endpoints (42/28 and 52/13).
    g_lo, g_hi = 42 / 28, 52 / 13
    b = (hi - lo) / (g_hi ** 2 - g_lo ** 2)
    return LabSituation(name, lo - b * g_lo ** 2, b)


LAB_SITUATIONS: tuple[LabSituation, ...] = (
    LabSituation("Monark ergometer", MONARK_I_EFF, 0.0, fixed_gear=MONARK_GEAR),
    # Rollers: the paper cites [35] without the physical values; the quadratic
    # is the one passing through its Table 2 values.
    _two_point("Bicycle on rollers", 2.0, 13.9),
    # Velodyne: "68 percent of the inertia of road riding in the same gear".  Table 2
    # prints 16.0 and 113.7; 0.68 × 167.1 is 113.6, so the paper's ratio was not 0.68
    # exactly: 113.7 (113.65–113.75) at 52/13 needs 0.6801–0.6807, and 16.0 at 42/28
    # is then 16.0 as well.  VELODYNE_RATIO is the middle of that range.
    LabSituation("Velodyne trainer", VELODYNE_RATIO * I_EFF_0, VELODYNE_RATIO * I_EFF_G2),
    LabSituation("Road bicycle", I_EFF_0, I_EFF_G2),
)


def table2() -> list[dict[str, float | str]]:
    """The paper's Table 2: I_Eff min (42/28) and max (52/13) per situation."""
    return [
        {"situation": s.name, "I_Eff_min": s.I_eff(42 / 28), "I_Eff_max": s.I_eff(52 / 13)}
        for s in LAB_SITUATIONS
    ]

