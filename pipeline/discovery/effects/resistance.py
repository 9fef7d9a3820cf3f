"""A resistance that rises with speed: T_Eff = T0 + c1·ω + c2·ω² (viscous, aerodynamic)."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

from pipeline.discovery.effects.base import Effect, Param

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit


def torque_balance(b: CycleBatch, I_Eff: float) -> np.ndarray:
    """Each cycle's measured resistance: mean(T_c) − I_Eff·(mean angular acceleration)."""
    n = b.mask.sum(axis=1)
    mean_t = (b.torque * b.mask).sum(axis=1) / n
    assert b.speed is not None
    last = b.speed[np.arange(b.n), n - 1]
    T = b.t[np.arange(b.n), n - 1]
    return mean_t - I_Eff * (last - b.speed[:, 0]) / T


def balance_agrees(f: Fit, b: CycleBatch) -> tuple[bool, str]:
    """The signature of speed-dependent resistance: the cycle-mean torque
    balance drifts with cadence as the fitted curve says.  Content locked to
    crank angle can mimic it in the simulation fit, but not in the balance."""
    bal = torque_balance(b, f.spec.I_Eff)
    w = b.omega
    X = np.column_stack([np.ones_like(w), w * w])
    coef, *_ = np.linalg.lstsq(X, bal, rcond=None)
    resid = bal - X @ coef
    se_slope = float(np.sqrt(resid @ resid / max(len(w) - 2, 1) /
                             max(((w * w - (w * w).mean()) ** 2).sum(), 1e-12)))
    span = float(w.max() ** 2 - w.min() ** 2)
    model = f.spec.resistance(np.array([w.min(), w.max()]))
    d_model = float(model[1] - model[0])
    d_bal = float(coef[1]) * span
    if abs(d_model - d_bal) > 0.5 * abs(d_model) + 3 * se_slope * span:
        return False, (f"the cycle-mean torque balance changes by {d_bal:.2f} N·m over the "
                       f"cadence range, the fitted curve by {d_model:.2f} N·m")
    return True, ""


class SpeedResistance(Effect):
    name = "speed_dependent_resistance"
    variants: ClassVar[dict[str, str]] = {"c1": "viscous (c1·ω)", "c2": "aerodynamic (c2·ω²)"}
    weak_follow = True

    def params(self, nominal: dict[str, float]) -> list[Param]:
        return [Param("c1", 0.0, 20.0, start=(0.0,), torque_scaled=True),
                Param("c2", 0.0, 2.0, start=(0.0, 0.05), torque_scaled=True)]

    def plausible(self, f: Fit, b: CycleBatch, debiased: bool) -> tuple[bool, str]:
        ok, why = balance_agrees(f, b)
        if not ok:
            return False, why
        v = f.spec.values
        if v.get("c1", 0) <= 0 and v.get("c2", 0) <= 0:
            return False, "no speed dependence"
        return True, ""

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v = f.spec.values
        kind = "aerodynamic (quadratic)" if v["c2"] * 40 > v["c1"] * 6 else "viscous (linear)"
        return {"T0": v["T0"], "c1": v["c1"], "c2": v["c2"]}, (
            "the cycle-mean torque balance drifts with cadence; T_Eff = "
            f"{v['T0']:.2f} + {v['c1']:.3f}·ω + {v['c2']:.4f}·ω² N·m fits it ({kind})")
