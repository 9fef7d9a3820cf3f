"""Both dynamometers reading a share off the true torque: measured ÷ true, g."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pipeline.discovery.effects.base import Effect, Param, fmt

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit
    from pipeline.discovery.models import Spec


class Gain(Effect):
    name = "torque_sensor_gain"
    # The same recording as an inertia error on a rigid model: there only the inertia
    # is searched, and the swap after selection fits the gain in its place.
    scale = "sensor"
    scale_param = "gain"
    direction_words = "the dynamometers' gain g"
    confusable = "inertia_error"
    probe = ("gain", 0.05, "share")
    probe_rank = 1

    def params(self, nominal: dict[str, float]) -> list[Param]:
        # Measured ÷ true torque of both dynamometers (the simulator's sensors.torque_gain).
        return [Param("gain", 0.3, 3.0, log=True, start=(1.0,))]

    def scale_of(self, spec: Spec) -> float:
        return spec.value("gain")

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v, se = f.spec.values, f.stderr
        return {"gain": v["gain"]}, (
            "the mismatch is proportional to the model's own prediction, the same at "
            "every harmonic with no phase error: the torque channel reads "
            f"{fmt(v['gain'], se.get('gain'), '×', 3)} the true torque "
            f"({100 * (v['gain'] - 1):+.1f} %)")

    def limit_words(self, x: float) -> str:
        return f"a torque-sensor gain error under {100 * x:.1f} %"
