"""The forward search, one step at a time: the trials and their acceptance test, a
pinned fit relieved by a joint trial, pairs fitted together, and a wrong step backed
out of."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pipeline.discovery import data as dd
from pipeline.discovery.fitting import (
    MAX_SCALE,
    MIN_IMPROVEMENT,
    MIN_Z,
    PAIR_Z,
    SWAP_GAIN,
    Fit,
    FitMany,
    paired_gain,
)
from pipeline.discovery.judging import ABSENT_AT, judged, no_effect_at, plausible_fit
from pipeline.discovery.models import (
    NEEDS,
    SCALE_EFFECTS,
    Spec,
)
from pipeline.discovery.passes.confusable import scale_of
from pipeline.discovery.passes.floor import line_earns


def trial_of(e: str, f: Fit, current: Fit, b: dd.CycleBatch) -> dict[str, Any]:
    """A candidate's score against the current model: paired z, relative improvement,
    plausibility.  ``f`` is judged (:func:`judged`) here if it was not and it helped
    enough to take part in any choice (z ≥ :data:`PAIR_Z`, the least that any asks):
    debiasing a compliance beside a delay is most of a step's cost, and a candidate
    that moved nothing is not accepted, paired or relieved whatever its damping."""
    gain, z = paired_gain(current.val_mse_per_cycle, f.val_mse_per_cycle)
    rel = 1.0 - math.exp(-gain)   # geometric-mean reduction of per-cycle mse
    if z >= PAIR_Z:
        f = judged(f, b)
    ok, why = plausible_fit(e, f, b)
    return {"effect": e, "fit": f, "gain": gain, "z": z, "rel": rel, "ok": ok, "why": why}


#: An effect whose fit pins a parameter at a bound is refitted together with these:
#: the effect whose signature the pinned parameter is absorbing (a compliance's
#: damping takes up a torque channel's lag, and pins at its largest ζ).
RELIEF = {"drivetrain_compliance": (("zeta",), ("sensor_delay", "sensor_lowpass"))}


def relieved_trials(trials: list[dict[str, Any]], current: Fit, cand: list[str], b: dd.CycleBatch,
              fit_all: FitMany, say: Callable[[str], None]) -> list[dict[str, Any]]:
    """Joint trials for candidates pinned at a bound: each with the effect that would
    relieve it (:data:`RELIEF`), fitted together; a joint trial counts as one step
    that accepts both, and only when both are plausible.  Only a candidate that
    would have been accepted but for the bound, and whose pinned parameters are
    all ones the relief can free, is tried (a compliance whose K pins too is not
    absorbing a lag)."""
    out = []
    for tr in trials:
        e = tr["effect"]
        pinned = set(tr["fit"].at_bound)
        if tr["ok"] or not pinned or e not in RELIEF or not pinned <= set(RELIEF[e][0]) \
                or tr["z"] < MIN_Z or tr["rel"] < MIN_IMPROVEMENT:
            continue
        for r in RELIEF[e][1]:
            if r not in cand:
                continue
            say(f"refitting {e} together with {r} ({', '.join(tr['fit'].at_bound)} pinned)")
            jf = fit_all([current.spec.plus(e).plus(r)], b)[0]
            jt = trial_of(e, jf, current, b)
            ok_r, why_r = plausible_fit(r, jf, b)
            if jt["ok"] and not ok_r:
                jt["ok"], jt["why"] = False, why_r
            jt.update(effect=f"{e}+{r}", joint=(e, r))
            out.append(jt)
            if jt["ok"]:
                break
    return out


def _absent(effect: str, spec: Spec) -> bool:
    """Whether ``effect``'s parameter in ``spec`` sits where it is no effect."""
    if effect not in ABSENT_AT or effect not in spec.effects or (
            effect == "drivetrain_compliance"
            and math.isfinite(spec.nominal.get("K_Eff", math.inf))):
        return False
    name, edge = no_effect_at(effect, spec.nominal)
    return math.isclose(spec.value(name), edge, rel_tol=1e-3, abs_tol=1e-6)


def backed_out_trial(trials: list[dict[str, Any]], current: Fit, b: dd.CycleBatch,
                fit_all: FitMany, say: Callable[[str], None]) -> dict[str, Any] | None:
    """A wrong step backed out of.  A candidate that, added, takes an accepted effect to
    where it is no effect (:data:`ABSENT_AT`) says the accepted one stood in for it (a
    stiff chain and a delay can take an inertia error and a low-pass together; beside
    them the inertia error sends the chain to rigid).  The candidate is fitted in the
    accepted effect's place; it replaces it when the swapped model fits the held-out
    cycles better with fewer parameters (held-out error with a penalty for
    parameters), or with as many by the swap's own test (:func:`prefer_counterparts`),
    is plausible, and the candidate passes the acceptance test against the model
    without either."""
    pairs = [(tr["effect"], a) for tr in trials if "joint" not in tr
             and tr["effect"] not in NEEDS
             for a in current.spec.effects if _absent(a, tr["fit"].spec)]
    if not pairs:
        return None
    e, a = pairs[0]
    say(f"refitting with {e} in place of {a} (beside {e}, {a} is no effect)")
    bare, swapped = fit_all([current.spec.without(a), current.spec.without(a).with_effect(e)], b)
    gain, z = paired_gain(current.val_mse_per_cycle, swapped.val_mse_per_cycle)
    own = trial_of(e, swapped, bare, b)
    fewer = len(swapped.spec.values) < len(current.spec.values)
    better = (gain > 0 and fewer) or (z >= MIN_Z and gain >= SWAP_GAIN
                                      and len(swapped.spec.values) == len(current.spec.values))
    ok = better and own["ok"] and own["z"] >= MIN_Z and own["rel"] >= MIN_IMPROVEMENT \
        and all(plausible_fit(x, swapped, b)[0] for x in swapped.spec.effects)
    return {"effect": e, "instead_of": a, "fit": swapped, "gain": gain, "z": z,
            "own_z": own["z"], "own_rel": own["rel"], "ok": ok}


PAIR_TOP = 3


def joint_pair_trials(trials: list[dict[str, Any]], current: Fit, b: dd.CycleBatch,
                 fit_all: FitMany, say: Callable[[str], None]) -> list[dict[str, Any]]:
    """Two effects whose mismatches overlap can each fall short of the acceptance test
    alone while together they explain it: a wheel load at an order near the crank's
    beats against it, and a speed term takes part of the same revolutions.  When no
    single candidate passes, the :data:`PAIR_TOP` plausible ones that helped most
    (paired z ≥ :data:`PAIR_Z`) are fitted in pairs.  A pair passes when it passes the
    acceptance test against the current model and each member earns its place: the
    pair beats each member alone by the same test, and both are plausible in it."""
    singles = [tr for tr in trials if tr["ok"] and "joint" not in tr and tr["z"] >= PAIR_Z]
    singles = sorted(singles, key=lambda tr: -tr["gain"])[:PAIR_TOP]
    combos = [(x, y) for i, x in enumerate(singles) for y in singles[i + 1:]]
    if not combos:
        return []
    say("fitting " + ", ".join(f"{x['effect']}+{y['effect']}" for x, y in combos) + " jointly")
    fits = fit_all([current.spec.plus(x["effect"]).plus(y["effect"]) for x, y in combos], b)
    out = []
    for (x, y), f in zip(combos, fits, strict=True):
        jt = trial_of(x["effect"], f, current, b)
        jt.update(effect=f"{x['effect']}+{y['effect']}", joint=(x["effect"], y["effect"]))
        for member in (x, y):
            ok, why = plausible_fit(member["effect"], f, b)
            if ok and member["effect"] in SCALE_EFFECTS \
                    and abs(scale_of(member["effect"], f.spec) - 1) > MAX_SCALE:
                ok, why = False, (f"{member['effect'].replace('_', ' ')} beyond "
                                  f"±{100 * MAX_SCALE:.0f} % in a pair: a stand-in")
            g, z = paired_gain(member["fit"].val_mse_per_cycle, f.val_mse_per_cycle)
            other = y if member is x else x
            if not ok:
                jt["ok"], jt["why"] = False, why
            elif z < MIN_Z or (1.0 - math.exp(-g) < MIN_IMPROVEMENT and
                               not line_earns(other["effect"], member["fit"], f, b)):
                jt["ok"], jt["why"] = False, (
                    f"{other['effect']} does not earn its place beside {member['effect']} "
                    f"(paired z = {z:.1f})")
        if jt["ok"] and (jt["z"] < MIN_Z or jt["rel"] < MIN_IMPROVEMENT):
            jt["ok"], jt["why"] = False, "together short of the acceptance test"
        out.append(jt)
    return sorted(out, key=lambda tr: -tr["gain"])


def candidate_row(tr: dict[str, Any]) -> dict[str, Any]:
    return {"effect": tr["effect"], "val_rms_deg": tr["fit"].val_rms_deg, "z": tr["z"],
            "relative_improvement": tr["rel"], "plausible": tr["ok"], "note": tr["why"],
            "params": {k: v for k, v in tr["fit"].spec.values.items() if k != "T0"}}
