"""The final model's damping chosen again without the errors-in-variables bias, and a
lag the debiased choice takes to no lag taken out."""

from __future__ import annotations

import math
from typing import Any

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import Fit
from pipeline.discovery.judging import debias_damping, no_effect_at
from pipeline.discovery.passes.eliminate import take_out


def final_debias(current: Fit, b: dd.CycleBatch) -> Fit:
    """:func:`debias_damping` on every cycle, from the candidate's own debiased choice."""
    return debias_damping(current, b, start=current.debiased.spec
                          if current.debiased is not None else None)


def debiased_final(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
              steps: list[dict[str, Any]], done: Fit | None = None
              ) -> tuple[Fit, list[dict[str, Any]]]:
    """The final model's damping debiased (:func:`final_debias`; ``done`` when it
    was already made, beside the counterparts' fits); a lag that the debiased
    choice takes to no lag is taken out."""
    current = done if done is not None else final_debias(current, b)
    for lag in fx.with_role(lambda e: e.lag is not None):
        name, free = no_effect_at(lag, current.spec.nominal)
        if lag in current.spec.effects and fx.any_role(current.spec.effects, lambda e: e.spring) \
                and math.isclose(current.spec.value(name), free, rel_tol=1e-3, abs_tol=1e-6):
            steps.append({"pruned": lag, "note": f"with the damping debiased, its {name} "
                                                 f"went to {free:g}: no lag"})
            current, accepted, _ = take_out(current, accepted, lag, b)
            current = debias_damping(current, b)
    for a in accepted:
        a["fit"] = current
    return current, accepted
