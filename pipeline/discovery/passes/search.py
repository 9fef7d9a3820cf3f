"""The forward search, one step at a time: which candidates a step fits (each
effect's gate), the trials and their acceptance test, an effect tried after another,
a pinned fit relieved by a joint trial, pairs fitted together, and a wrong step
backed out of."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import (
    MAX_SCALE,
    MIN_IMPROVEMENT,
    MIN_Z,
    PAIR_Z,
    SWAP_GAIN,
    BackedOut,
    Fit,
    FitMany,
    Trial,
    paired_gain,
)
from pipeline.discovery.judging import judged, no_effect_at, plausible_fit
from pipeline.discovery.models import (
    Spec,
)
from pipeline.discovery.passes.confusable import scale_of
from pipeline.discovery.passes.floor import line_earns


def trial_of(e: str, f: Fit, current: Fit, b: dd.CycleBatch) -> Trial:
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
    return Trial(effect=e, fit=f, gain=gain, z=z, rel=rel, ok=ok, why=why)


def relievers(effect: str) -> tuple[str, ...]:
    """The effects ``effect`` is refitted beside when its fit pins one of its
    ``Effect.relief`` parameters: those whose signature the pinned parameter is
    absorbing (a compliance's damping takes up a torque channel's lag, and pins at
    its largest ζ)."""
    role = fx.get(effect).relieved_by
    return fx.with_role(lambda x: getattr(x, role)) if role else ()


def relieved_trials(trials: list[Trial], current: Fit, cand: list[str], b: dd.CycleBatch,
              fit_all: FitMany, say: Callable[[str], None]) -> list[Trial]:
    """Joint trials for candidates pinned at a bound: each with the effect that would
    relieve it (:func:`relievers`), fitted together; a joint trial counts as one step
    that accepts both, and only when both are plausible.  Only a candidate that
    would have been accepted but for the bound, and whose pinned parameters are
    all ones the relief can free, is tried (a compliance whose K pins too is not
    absorbing a lag)."""
    out = []
    for tr in trials:
        e = tr.effect
        pinned = set(tr.fit.at_bound)
        if tr.ok or not pinned or tr.joint is not None or not relievers(e) \
                or not pinned <= set(fx.get(e).relief) \
                or tr.z < MIN_Z or tr.rel < MIN_IMPROVEMENT:
            continue
        for r in relievers(e):
            if r not in cand:
                continue
            say(f"refitting {e} together with {r} ({', '.join(tr.fit.at_bound)} pinned)")
            jf = fit_all([current.spec.plus(e).plus(r)], b)[0]
            jt = trial_of(e, jf, current, b)
            ok_r, why_r = plausible_fit(r, jf, b)
            if jt.ok and not ok_r:
                jt.ok, jt.why = False, why_r
            jt.effect, jt.joint = f"{e}+{r}", (e, r)
            out.append(jt)
            if jt.ok:
                break
    return out


def _absent(effect: str, spec: Spec) -> bool:
    """Whether ``effect``'s parameter in ``spec`` sits where it is no effect."""
    if fx.get(effect).absent_at is None or effect not in spec.effects or (
            fx.get(effect).spring and math.isfinite(spec.nominal.get("K_Eff", math.inf))):
        return False
    name, edge = no_effect_at(effect, spec.nominal)
    return math.isclose(spec.value(name), edge, rel_tol=1e-3, abs_tol=1e-6)


def backed_out_trial(trials: list[Trial], current: Fit, b: dd.CycleBatch,
                fit_all: FitMany, say: Callable[[str], None]) -> BackedOut | None:
    """A wrong step backed out of.  A candidate that, added, takes an accepted effect to
    where it is no effect (``Effect.absent_at``) says the accepted one stood in for it (a
    stiff chain and a delay can take an inertia error and a low-pass together; beside
    them the inertia error sends the chain to rigid).  The candidate is fitted in the
    accepted effect's place; it replaces it when the swapped model fits the held-out
    cycles better with fewer parameters (held-out error with a penalty for
    parameters), or with as many by the swap's own test (:func:`prefer_counterparts`),
    is plausible, and the candidate passes the acceptance test against the model
    without either."""
    pairs = [(tr.effect, a) for tr in trials if tr.joint is None
             and fx.get(tr.effect).needs is None
             for a in current.spec.effects if _absent(a, tr.fit.spec)]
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
    ok = better and own.ok and own.z >= MIN_Z and own.rel >= MIN_IMPROVEMENT \
        and all(plausible_fit(x, swapped, b)[0] for x in swapped.spec.effects)
    return BackedOut(effect=e, instead_of=a, fit=swapped, gain=gain, z=z, own_z=own.z,
                     own_rel=own.rel, ok=ok)


PAIR_TOP = 3


def joint_pair_trials(trials: list[Trial], current: Fit, b: dd.CycleBatch,
                 fit_all: FitMany, say: Callable[[str], None]) -> list[Trial]:
    """Two effects whose mismatches overlap can each fall short of the acceptance test
    alone while together they explain it: a wheel load at an order near the crank's
    beats against it, and a speed term takes part of the same revolutions.  When no
    single candidate passes, the :data:`PAIR_TOP` plausible ones that helped most
    (paired z ≥ :data:`PAIR_Z`) are fitted in pairs.  A pair passes when it passes the
    acceptance test against the current model and each member earns its place: the
    pair beats each member alone by the same test, and both are plausible in it."""
    singles = [tr for tr in trials if tr.ok and tr.joint is None and tr.z >= PAIR_Z]
    singles = sorted(singles, key=lambda tr: -tr.gain)[:PAIR_TOP]
    combos = [(x, y) for i, x in enumerate(singles) for y in singles[i + 1:]]
    if not combos:
        return []
    say("fitting " + ", ".join(f"{x.effect}+{y.effect}" for x, y in combos) + " jointly")
    fits = fit_all([current.spec.plus(x.effect).plus(y.effect) for x, y in combos], b)
    out = []
    for (x, y), f in zip(combos, fits, strict=True):
        jt = trial_of(x.effect, f, current, b)
        jt.effect, jt.joint = f"{x.effect}+{y.effect}", (x.effect, y.effect)
        for member in (x, y):
            ok, why = plausible_fit(member.effect, f, b)
            if ok and fx.get(member.effect).scale \
                    and abs(scale_of(member.effect, f.spec) - 1) > MAX_SCALE:
                ok, why = False, (f"{member.effect.replace('_', ' ')} beyond "
                                  f"±{100 * MAX_SCALE:.0f} % in a pair: a stand-in")
            g, z = paired_gain(member.fit.val_mse_per_cycle, f.val_mse_per_cycle)
            other = y if member is x else x
            if not ok:
                jt.ok, jt.why = False, why
            elif z < MIN_Z or (1.0 - math.exp(-g) < MIN_IMPROVEMENT and
                               not line_earns(other.effect, member.fit, f, b)):
                jt.ok, jt.why = False, (
                    f"{other.effect} does not earn its place beside {member.effect} "
                    f"(paired z = {z:.1f})")
        if jt.ok and (jt.z < MIN_Z or jt.rel < MIN_IMPROVEMENT):
            jt.ok, jt.why = False, "together short of the acceptance test"
        out.append(jt)
    return sorted(out, key=lambda tr: -tr.gain)


def candidate_row(tr: Trial) -> dict[str, Any]:
    return {"effect": tr.effect, "val_rms_deg": tr.fit.val_rms_deg, "z": tr.z,
            "relative_improvement": tr.rel, "plausible": tr.ok, "note": tr.why,
            "params": {k: v for k, v in tr.fit.spec.values.items() if k != "T0"}}


def worth_trying(cand: list[str], current: Fit, b: dd.CycleBatch) -> tuple[list[str], Fit]:
    """The candidates a step fits, and the current model with the hints their gates
    set (``Effect.gate``): not one tried only after another (``Effect.after``), nor one
    that cannot share the model with an effect in it (``Effect.excludes``), nor one whose
    signature this step's mismatch lacks."""
    first = []
    have = current.spec.effects
    for c in cand:
        e = fx.get(c)
        if e.after is not None or any(c in fx.get(h).excludes or h in e.excludes
                                      for h in have):
            continue
        hints = e.gate(current, b)
        if hints is None:
            continue
        if hints:
            # On the current model's own nominal: a fit returned from another process
            # carries a copy, not the dict discovery started with.
            current = dataclasses.replace(current, spec=dataclasses.replace(
                current.spec, nominal={**current.spec.nominal, **hints}))
        first.append(c)
    return first, current


#: An effect tried after another (``Effect.after``) is tried when that one helped by
#: this paired z in the step.
AFTER_Z = 2.0


def after_trials(trials: list[Trial], cand: list[str], current: Fit,
                 b: dd.CycleBatch, fit_all: FitMany, say: Callable[[str], None]
                 ) -> list[Trial]:
    """The trials of effects tried after another (``Effect.after``: a low-pass after a
    delay).  Where the other helped in this step, started from its fit, swapped
    (:meth:`Spec.swap`); where it is already in the model, beside it, jointly refitted:
    it may carry this one's share as well as its own (a delay, a low-pass's lag)."""
    out = []
    for c in cand:
        a = fx.get(c).after
        if a is None:
            continue
        lead = next((tr for tr in trials if tr.effect == a), None)
        if lead is not None and lead.z >= AFTER_Z:
            say(f"testing {c}")
            sp = lead.fit.spec.swap(a, c)
        elif a in current.spec.effects:
            say(f"testing {c} beside {a}")
            sp = current.spec.with_effect(c)
        else:
            continue
        out.append(trial_of(c, fit_all([sp], b, judge=False)[0], current, b))
    return out
