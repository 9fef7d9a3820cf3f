"""The nominal inertia I_Eff wrong: a scale on the whole rigid response."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pipeline.discovery.effects.base import Effect, Param, fmt

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit
    from pipeline.discovery.models import Spec


class Inertia(Effect):
    name = "inertia_error"
    # With T_Eff refitted, an inertia error and a torque-sensor gain give the same
    # recording on a rigid model (the model sees τ/g with I, or τ with g·I).
    scale = "plant"
    scale_param = "I_Eff"
    direction_words = "the inertia I_Eff"
    confusable = "torque_sensor_gain"
    probe = ("I_Eff", 0.10, "share")
    probe_rank = 0

    def params(self, nominal: dict[str, float]) -> list[Param]:
        I = nominal["I_Eff"]
        return [Param("I_Eff", 0.3 * I, 3.0 * I, log=True, start=(I,))]

    def scale_of(self, spec: Spec) -> float:
        return spec.value("I_Eff") / spec.nominal["I_Eff"]

    def plausible(self, f: Fit, b: CycleBatch, debiased: bool) -> tuple[bool, str]:
        if abs(f.spec.values["I_Eff"] / f.spec.nominal["I_Eff"] - 1) < 0.005:
            return False, "inertia within 0.5 % of nominal"
        return True, ""

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v, se = f.spec.values, f.stderr
        ratio = v["I_Eff"] / f.spec.nominal["I_Eff"]
        return {"I_Eff": v["I_Eff"]}, (
            "the mismatch is proportional to the model's own prediction, the same at "
            "every harmonic with no phase error: I_Eff is "
            f"{fmt(v['I_Eff'], se.get('I_Eff'), 'kg·m²', 3)}, "
            f"{100 * (ratio - 1):+.1f} % from nominal")

    def limit_words(self, x: float) -> str:
        return f"an inertia error under {100 * x:.0f} %"
