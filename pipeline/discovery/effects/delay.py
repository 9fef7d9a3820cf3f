"""A delay in the torque channel against the angle channel."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pipeline.discovery.effects.base import Effect, Param

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit
    from pipeline.discovery.models import Spec


class Delay(Effect):
    name = "sensor_delay"
    lag = "delay_s"
    # A first-order low-pass lags the crank's low harmonics by about 1/(2π f_c), as a
    # delay does; the two part only where the filter's gain falls.
    confusable = "sensor_lowpass"
    absent_at = ("delay_s", "lower")
    probe = ("delay_s", 0.005, "size")
    probe_rank = 2

    def params(self, nominal: dict[str, float]) -> list[Param]:
        return [Param("delay_s", 0.0, 0.05, start=(0.002, 0.008, 0.02))]

    def plausible(self, f: Fit, b: CycleBatch, debiased: bool) -> tuple[bool, str]:
        if f.spec.values.get("delay_s", 0) < 1e-3:
            return False, ("with the damping debiased, " if debiased else "") + \
                "delay below one sample (1 ms): not resolvable"
        return True, ""

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v, se = f.spec.values, f.stderr
        return {"delay_s": v["delay_s"]}, (
            "a phase error that grows linearly with harmonic number, gain unchanged: the "
            f"torque channel lags the angle channel by {1e3 * v['delay_s']:.1f} "
            f"± {1e3 * se.get('delay_s', 0):.1f} ms")

    def limit_words(self, x: float) -> str:
        return f"a torque-channel delay under {1e3 * x:.1f} ms"

    def said(self, spec: Spec) -> str:
        return f"a {1e3 * spec.value('delay_s'):.1f} ms delay"
