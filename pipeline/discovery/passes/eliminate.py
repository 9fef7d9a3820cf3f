"""Backward elimination: an effect accepted early that later ones make redundant is
taken out, with what sat in it."""

from __future__ import annotations

import math
from typing import Any

from pipeline.discovery import data as dd
from pipeline.discovery.fitting import MIN_IMPROVEMENT, MIN_Z, Fit, FitMany, paired_gain
from pipeline.discovery.judging import judged_fit, plausible_fit
from pipeline.discovery.models import (
    Spec,
    effect_params,
)
from pipeline.discovery.passes.floor import brings_to_floor, floor_and_lines, line_earns


def prune(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch, fit_all: FitMany,
           steps: list[dict[str, Any]]) -> tuple[Fit, list[dict[str, Any]]]:
    """Backward elimination: an effect accepted early may be made redundant by
    later ones (a stand-in for a delay before the delay was found).  Refit the
    final model without each effect; drop it if the model without it is not
    significantly worse, or if its own parameters no longer say anything."""
    changed = True
    while changed and len(accepted) > 1:
        changed = False
        effects = current.spec.effects
        reduced = [current.spec.without(e) for e in effects]
        fits = fit_all(reduced, b, judge=False)     # weighed on held-out error alone
        for e, f in zip(effects, fits, strict=True):
            gain, z = paired_gain(f.val_mse_per_cycle, current.val_mse_per_cycle)
            rel = 1.0 - math.exp(-gain)
            ok, why = plausible_fit(e, current, b, own=True)
            if not ok or z < MIN_Z or (rel < MIN_IMPROVEMENT
                                        and not line_earns(e, f, current, b)
                                        and not brings_to_floor(f, floor_and_lines(f, b)[0], current, b)):
                steps.append({"pruned": e, "z_without": z, "relative_improvement": rel,
                              "note": why or "not needed once the others are in"})
                current = f
                accepted = kept_effects(accepted, f.spec)
                for a in accepted:
                    a["fit"] = f
                changed = True
                break
    return current, accepted


def kept_effects(accepted: list[dict[str, Any]], spec: Spec) -> list[dict[str, Any]]:
    """The accepted effects still in ``spec``: an effect taken out takes with it what
    sat in it (free play goes with the compliance it was play in, ``Spec.without``)."""
    return [a for a in accepted if a["name"] in spec.effects]


def take_out(current: Fit, accepted: list[dict[str, Any]], name: str, b: dd.CycleBatch
              ) -> tuple[Fit, list[dict[str, Any]], dict[str, float]]:
    """``name`` taken out of the model: the model refitted without it, the accepted
    effects it leaves, and the parameters it had (for the report)."""
    own = {p.name for p in effect_params(name, current.spec.nominal)}
    params = {k: v for k, v in current.spec.values.items() if k in own}
    current = judged_fit(current.spec.without(name), b)
    return current, kept_effects(accepted, current.spec), params
