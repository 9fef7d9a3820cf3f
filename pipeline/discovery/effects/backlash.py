"""Free play in the chain's spring: a dead zone the crank side crosses on reversal."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pipeline.discovery import data as dd
from pipeline.discovery.effects.base import Effect, Param, fmt

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit

#: Backlash is tried only on recordings whose (smoothed) crank torque is negative for
#: at least this share of the samples.
REVERSAL_MIN_SHARE = 0.02


class Backlash(Effect):
    name = "drivetrain_backlash"
    stepper = True
    free_play = True
    # Free play is play in a spring: on a model without one (a rigid nominal drive, no
    # fitted compliance) it comes with a drivetrain compliance, is fitted with it, and
    # goes when the compliance goes.
    needs = "drivetrain_compliance"
    excludes = ("freewheel_decoupling",)

    def params(self, nominal: dict[str, float]) -> list[Param]:
        return [Param("backlash_deg", 0.05, 10.0, log=True, start=(0.3, 1.0, 3.0))]

    def gate(self, current: Fit, b: CycleBatch) -> dict[str, float] | None:
        # Free play shows only where the chain's torque reverses: without a reversal
        # the model is the compliant one, whatever the play.
        return {} if dd.reversal_share(b) >= REVERSAL_MIN_SHARE else None

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v, se = f.spec.values, f.stderr
        return ({"backlash_deg": v["backlash_deg"], "K_Eff": f.spec.K, "C_Eff": f.spec.C},
                f"the crank torque reverses ({100 * dd.reversal_share(b):.0f} % of the "
                "samples), and where it does the crank side crosses a free play of "
                f"{fmt(v['backlash_deg'], se.get('backlash_deg'), '°', 2)} in the chain "
                f"(a dead zone of ± half of it; stiffness {f.spec.K:.0f} N·m/rad outside "
                "it) on its own inertia before the load takes it up")
