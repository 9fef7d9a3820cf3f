"""A speed-dependent resistance's kind: its one-term variants weighed against each
other and against both terms, with the cadences that would part them."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import (
    CONFUSABLE_TEST,
    DEG,
    DETECTABLE,
    EQUAL_GAIN,
    MIN_Z,
    Fit,
    FitMany,
    equal_words,
    paired_gain,
    residual_difference,
    ridden_faster,
    subset_batch,
    told_apart,
)
from pipeline.discovery.models import (
    Spec,
)


def split_resistance(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                      noise: float, fit_all: FitMany, steps: list[dict[str, Any]]
                      ) -> tuple[Fit, list[dict[str, Any]]]:
    """c1 against c2.  Over a narrow cadence range c1·ω and c2·ω² are nearly the same
    function, so the resistance's curve is fitted well and its split is not.  Both
    one-term models are fitted.  The two-term model stays only if it fits the
    held-out cycles better than the better one-term model by the acceptance test
    (paired z ≥ MIN_Z).  Otherwise the better one-term model becomes the model: on
    its own when it beats the other by that test too, else with the other as its
    alternative (short of MIN_Z is not told apart, the claim's own standard), and
    the wider cadence range that separates them."""
    split = fx.with_role(lambda x: len(x.variants) == 2, current.spec.effects)
    if not split:
        return current, []
    e = split[0]
    variants = fx.get(e).variants
    k1, k2 = variants           # the lower-order term first (c1·ω, then c2·ω²)
    visc, aero = fit_all([current.spec.holding({k2: 0.0}),
                          current.spec.holding({k1: 0.0})], b, judge=False)
    g, z = paired_gain(visc.val_mse_per_cycle, aero.val_mse_per_cycle)     # > 0: aero better
    (best, kb), (other, ko) = ((aero, k2), (visc, k1)) if g > 0 else \
        ((visc, k1), (aero, k2))
    g_full, z_full = paired_gain(best.val_mse_per_cycle, current.val_mse_per_cycle)
    if z_full >= MIN_Z and g_full >= EQUAL_GAIN:
        steps.append({"resistance_split": "both terms", "z_against_one_term": z_full})
        return current, []          # both terms are needed
    for a in accepted:
        a["fit"] = best
    if told_apart(z, g):
        # One term is told from the other at the acceptance test's strength: it is the
        # model (its kind named by its zero), with nothing confusable.
        steps.append({"resistance_split": variants[kb], "z": z})
        return best, []
    steps.append({"resistance_split": "undecided", "kept": variants[kb],
                  "alternative": variants[ko], "z": z})
    sep = _separate_resistance(best, other, b, noise)
    x = sep[0]
    lo, hi = float(np.min(b.cadence)), float(np.max(b.cadence))
    how = (f"{x['change'].capitalize()}: the two predict residuals "
           f"{x['predicted_difference_deg']:.3f}° rms apart (noise floor {noise:.3f}°)."
           if x["detectable"] else
           f"Even {x['change']} would put them only {x['predicted_difference_deg']:.3f}° apart "
           f"against a noise floor of {noise:.3f}°.")
    words = (f"But a {variants[kb]} and a {variants[ko]} resistance fit "
             f"the held-out cycles alike ({equal_words(z, g)}) over these cadences "
             f"({lo:.0f}–{hi:.0f} rpm): the resistance's curve is known there, its kind is "
             f"not. {how}")
    return best, [{"instead_of": e, "kept_variant": variants[kb],
                   "variant": variants[ko], "effects": list(other.spec.effects),
                   "params": {k: v for k, v in other.spec.values.items() if k != "T0"},
                   "val_rms_deg": other.val_rms_deg, "z": z,
                   "test": CONFUSABLE_TEST,
                   "separating_experiments": sep, "words": words}]


#: The cadences a separating resistance experiment may ask for, as factors of the
#: baseline's steady cadence (a pair is as far as its largest factor either way).
CADENCE_FACTORS = (0.6, 0.7, 0.8, 1.0, 1.25, 1.4, 1.6)
STEADY_BAND = 0.03        # a baseline cycle within ±3 % of the median cadence is steady


def steady_cycles(b: dd.CycleBatch) -> dd.CycleBatch:
    """The baseline's cycles at its median cadence (within STEADY_BAND; at least a
    third of them, the nearest), the revolutions an experiment's steady half rides."""
    cad = float(np.median(b.cadence))
    off = np.abs(b.cadence / cad - 1.0)
    sel = off <= STEADY_BAND
    if sel.sum() < max(3, b.n // 3):
        sel = off <= np.sort(off)[max(3, b.n // 3) - 1]
    return subset_batch(b, np.flatnonzero(sel))


def _differences(best: Spec, other: Spec, b: dd.CycleBatch) -> tuple[np.ndarray, np.ndarray]:
    """The two models' residual difference on ``b`` (deg, valid samples) and how it
    moves per N·m more of the other's T_Eff (the level any recording refits)."""
    d0 = residual_difference(best, other, b)[b.mask] * DEG
    d1 = residual_difference(best, other.with_values({"T0": other.value("T0") + 1.0}), b)
    return d0, d1[b.mask] * DEG - d0


def _separate_resistance(best: Fit, other: Fit, b: dd.CycleBatch, noise: float
                         ) -> list[dict[str, Any]]:
    """How far apart the two resistance models put the residual when the rider holds
    one steady cadence for half the recording and another for the other half.

    The two one-term models were fitted to agree over the baseline's cadences: their
    curves touch there, and their difference is a parabola about it.  Any recording
    refits the brake's level, which takes out the difference at one cadence; two
    cadences symmetric about the touching point differ by the same amount and are
    taken out together (a widening 0.8× and 1.25× a 70 rpm baseline told nothing).
    So each half is predicted at one steady cadence (the baseline's steady
    revolutions, the clock scaled as :func:`ridden_faster`), the level refitted on both
    halves together, and the pair chosen that asks the rider to go least far from
    the baseline's cadence for a difference of DETECTABLE noise floors (the largest
    difference among pairs as far)."""
    steady = steady_cycles(b)
    cad = float(np.median(steady.cadence))
    diffs = {k: _differences(best.spec, other.spec, ridden_faster(steady, k))
             for k in CADENCE_FACTORS}

    def apart(k_lo: float, k_hi: float) -> float:
        d = np.concatenate([diffs[k_lo][0], diffs[k_hi][0]])
        u = np.concatenate([diffs[k_lo][1], diffs[k_hi][1]])
        shift = -float(u @ d) / float(u @ u) if float(u @ u) > 0 else 0.0
        return float(np.sqrt(np.mean((d + shift * u) ** 2)))

    scored = [(max(hi, 1.0 / lo), apart(lo, hi), lo, hi) for lo in CADENCE_FACTORS
              for hi in CADENCE_FACTORS if lo < hi and lo <= 1.0 <= hi]
    ok = [x for x in scored if x[1] >= DETECTABLE * noise]
    far = min(x[0] for x in ok) if ok else max(x[0] for x in scored)
    _, rms, k_lo, k_hi = max((x for x in (ok or scored) if x[0] == far),
                             key=lambda x: x[1])
    lo, hi = k_lo * cad, k_hi * cad
    return [{"experiment": "wider_cadence",
             "change": f"record at {lo:.0f} and at {hi:.0f} rpm, half the time each",
             "why": "a viscous and an aerodynamic resistance were fitted to agree over the "
                    "recorded cadences; away from them they part, the quadratic faster, "
                    "and two cadences not symmetric about them show it after the brake's "
                    "level is refitted",
             "cadences_rpm": [lo, hi], "predicted_difference_deg": rms,
             "noise_floor_deg": noise, "detectable": rms >= DETECTABLE * noise}]
