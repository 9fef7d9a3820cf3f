"""Road load: Martin et al. (1998), the precise road power model the paper names.

    P_total = (P_aero + P_rolling + P_bearings + P_potential + P_kinetic) / η

with the air speed along the direction of travel
``V_a = V_g + V_w·cos(D_w − D_b)``: the wind's component along the bearing
of travel adds to the ground speed, as in the public implementations of the
model.  SI units, angles in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.80665  # standard gravity, as in the published worked example


@dataclass(frozen=True)
class MartinInputs:
    V_g: float                 # ground speed, m/s
    mass: float                # rider + bike, kg
    CdA: float = 0.2565        # m²
    F_w: float = 0.0044        # spoke drag area, m²
    Crr: float = 0.0032
    rho: float = 1.225         # kg/m³
    grade: float = 0.0         # rise/run
    V_w: float = 0.0           # wind speed, m/s
    D_w: float = 0.0           # wind direction, deg
    D_b: float = 0.0           # direction of travel, deg
    I_wheels: float = 0.14     # kg m²
    r_wheel: float = 0.311     # m
    V_i: float | None = None   # speed change for the kinetic term, m/s
    V_f: float | None = None
    dt: float | None = None    # over this time, s
    efficiency: float = 0.976


def air_speed(x: MartinInputs) -> float:
    return x.V_g + x.V_w * math.cos(math.radians(x.D_w - x.D_b))


def martin_terms(x: MartinInputs) -> dict[str, float]:
    """Each power term (W) and the total at the pedals."""
    Va = air_speed(x)
    slope = math.atan(x.grade)
    aero = 0.5 * x.rho * (x.CdA + x.F_w) * Va * abs(Va) * x.V_g
    rolling = x.V_g * math.cos(slope) * x.Crr * x.mass * G
    bearings = x.V_g * (91 + 8.7 * x.V_g) * 1e-3
    potential = x.V_g * x.mass * G * math.sin(slope)
    kinetic = 0.0
    if x.V_i is not None and x.V_f is not None and x.dt:
        kinetic = 0.5 * (x.mass + x.I_wheels / x.r_wheel ** 2) * (x.V_f ** 2 - x.V_i ** 2) / x.dt
    net = aero + rolling + bearings + potential + kinetic
    return {"air_speed": Va, "aero": aero, "rolling": rolling, "bearings": bearings,
            "potential": potential, "kinetic": kinetic, "total": net / x.efficiency}
