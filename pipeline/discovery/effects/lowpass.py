"""A first-order low-pass on the torque channel (modelled on the simulated angle)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from pipeline.discovery.effects.base import Effect, Param, fmt

if TYPE_CHECKING:
    from pipeline.discovery.data import CycleBatch
    from pipeline.discovery.fitting import Fit
    from pipeline.discovery.models import Spec


class Lowpass(Effect):
    name = "sensor_lowpass"
    lag = "cutoff_hz"
    filters_angle = True
    confusable = "sensor_delay"
    # It looks first like a delay: tried only in a step where a delay helps, from the
    # delay's lag (the swap after selection weighs the two), or beside a delay already
    # in the model.  It is also the costliest candidate beside a freewheel.
    after = "sensor_delay"
    absent_at = ("cutoff_hz", "upper")
    probe = ("cutoff_hz", 30.0, "inverse")
    probe_rank = 3

    def params(self, nominal: dict[str, float]) -> list[Param]:
        return [Param("cutoff_hz", 2.0, 200.0, log=True, start=(8.0, 20.0, 60.0))]

    def plausible(self, f: Fit, b: CycleBatch, debiased: bool) -> tuple[bool, str]:
        if f.spec.values.get("cutoff_hz", 0) > 100:
            return False, ("cut-off above 100 Hz: its lag is below a sample at the crank's "
                           "harmonics")
        return True, ""

    def describe(self, f: Fit, b: CycleBatch) -> tuple[dict[str, float], str]:
        v, se = f.spec.values, f.stderr
        return {"cutoff_hz": v["cutoff_hz"]}, (
            "a phase error that grows with harmonic number while the gain falls: the "
            "torque channel is low-passed (first order) at "
            f"{fmt(v['cutoff_hz'], se.get('cutoff_hz'), 'Hz', 1)}")

    def limit_words(self, x: float) -> str:
        return f"a torque-channel low-pass above {x:.0f} Hz"

    def said(self, spec: Spec) -> str:
        return f"a {spec.value('cutoff_hz'):.1f} Hz low-pass"
