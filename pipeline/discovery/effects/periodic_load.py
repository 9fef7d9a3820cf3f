"""A load periodic in the wheel's (or flywheel's) rotation, not the crank's."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pipeline.discovery import spectrum
from pipeline.discovery.effects.base import Effect, Param

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit
    from pipeline.discovery.models import Spec

#: ``nominal`` key: the crank order of the mismatch's strongest non-crank line, where a
#: periodic load's order starts (discovery tries the effect only when there is one).
LOAD_ORDER_HINT = "load_order_hint"
#: A load's order this near a crank harmonic is locked to the crank.
CRANK_ORDER_WIDTH = 0.05


class PeriodicLoad(Effect):
    name = "periodic_load"
    line_signature = True
    hints = (LOAD_ORDER_HINT,)

    def params(self, nominal: dict[str, float]) -> list[Param]:
        # a·sin + b·cos of its order times the crank angle (the chain locks the two), at
        # the crank, N·m.
        hint = nominal.get(LOAD_ORDER_HINT, 3.0)
        return [Param("load_a_Nm", -20.0, 20.0, start=(0.0,), torque_scaled=True),
                Param("load_b_Nm", -20.0, 20.0, start=(0.0,), torque_scaled=True),
                Param("load_order", max(0.3, 0.8 * hint), min(20.0, 1.25 * hint),
                      start=(hint,))]

    def gate(self, current: Fit, b: CycleBatch) -> dict[str, float] | None:
        # A load turning with the wheel shows as a line at a non-crank order: tried only
        # in a step whose mismatch has one, starting from its order.  Only from a line a
        # load could have: not one beside a crank harmonic (a sideband of it), where the
        # fitted load would be refused as crank-locked.
        found = [ln for ln in spectrum.lines(b, current.mism)["lines"]
                 if abs(ln["order"] - round(ln["order"])) >= CRANK_ORDER_WIDTH]
        if not found:
            return None
        return {LOAD_ORDER_HINT: max(found, key=lambda ln: ln["amplitude_deg"])["order"]}

    def plausible(self, f: Fit, b: CycleBatch, debiased: bool) -> tuple[bool, str]:
        order = f.spec.values["load_order"]
        if abs(order - round(order)) < CRANK_ORDER_WIDTH:
            return False, (f"order {order:.2f} is a crank harmonic: content locked to the "
                           "crank, not a load turning with the wheel")
        return True, ""

    def load(self, spec: Spec, b: CycleBatch, R: np.ndarray) -> np.ndarray:
        # Its phase runs on from one revolution to the next: the absolute crank angle.
        ph = spec.value("load_order") * (b.cut + 2 * math.pi * b.k[:, None] + b.theta)
        per = spec.value("load_a_Nm") * np.sin(ph) + spec.value("load_b_Nm") * np.cos(ph)
        return np.where(b.mask, (R if R.ndim == 2 else R[:, None]) + per, 0.0)

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v = f.spec.values
        amp = math.hypot(v["load_a_Nm"], v["load_b_Nm"])
        return ({"amplitude_Nm": amp, "order": v["load_order"],
                 "phase_deg": math.degrees(math.atan2(v["load_b_Nm"], v["load_a_Nm"]))},
                f"a line at crank order {v['load_order']:.3f}, not a crank harmonic, that "
                "runs on from one revolution to the next: a load periodic in the wheel's "
                f"(or flywheel's) rotation, {amp:.2f} N·m at the crank, explains it "
                f"(wheel-to-crank ratio {v['load_order']:.3f})")
