"""A one-way clutch between crank and load that slips below a torque."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pipeline.discovery.effects.base import Effect, Param, fmt

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit


class Freewheel(Effect):
    name = "freewheel_decoupling"
    stepper = True
    clutch = True
    # A chain with free play or a one-way clutch: not both.
    excludes = ("drivetrain_backlash",)

    def params(self, nominal: dict[str, float]) -> list[Param]:
        return [Param("threshold_Nm", -3.0, 5.0, start=(0.0, 1.0), torque_scaled=True),
                Param("I_Crk", 0.02, 2.0, log=True, start=(0.1, 0.4), torque_scaled=True)]

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v, se = f.spec.values, f.stderr
        params = {"threshold_Nm": v["threshold_Nm"], "I_Crk": v["I_Crk"]}
        thr_se = se.get("threshold_Nm")
        if thr_se is not None and math.isfinite(thr_se):
            slips = f"that slips below {fmt(v['threshold_Nm'], thr_se, 'N·m', 2)} "
            unknown = ""
        else:
            # Its cost is flat over a wide range: fits from other starts leave it anywhere
            # in it at the same held-out error (docs/discovery.md, Limits).
            slips = ""
            unknown = (f"; the torque below which it slips is not determined by this "
                       f"recording (fitted at {v['threshold_Nm']:.2f} N·m, with no standard "
                       "error)")
        return params, ("the mismatch is confined to the low-torque phases near TDC/BDC: a "
                        f"one-way clutch {slips}with a crank-side inertia of "
                        f"{v['I_Crk']:.3f} kg·m² explains it{unknown}")

    def undetermined(self, f: Fit) -> list[str]:
        # A clutch's threshold without a standard error: a value, not a finding.
        return [] if math.isfinite(f.stderr.get("threshold_Nm", math.inf)) else ["threshold_Nm"]
