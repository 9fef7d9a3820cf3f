"""Forward selection of physical effects, validated on held-out cycles.

1. Simulate the nominal model (T_Eff refitted as a nuisance level) and
   measure the mismatch per cycle.
2. Fit every remaining candidate effect on the fitting cycles (by
   simulating the extended model), score it on the validation cycles, and
   accept the best one only if it (a) improves the validation error per
   cycle by a paired test at ≥ 3 standard errors, (b) by more than 20 %,
   (c) with physically plausible parameters not pinned at a bound.
3. Repeat until nothing earns its place.
4. Noise floor: the incoherent part of the final mismatch, from differences
   of adjacent revolutions (one estimate per cycle, never per sample).  The
   residual is explained when the held-out mismatch is within
   ``NOISE_RATIO`` of it; otherwise what is left is reported as unexplained
   structure, with where it is.

The passes, each in its own module, are listed in :mod:`pipeline.discovery.passes`;
this module runs them in order.  The effects they weigh are objects, one module each,
in :mod:`pipeline.discovery.effects`, with a lab's own added by entry point.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.discovery import clipping
from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery import profiles as pr
from pipeline.discovery.describe import (
    describe_damping_range,
    describe_effect,
    describe_lag_range,
    locate,
    summary_text,
)
from pipeline.discovery.fitting import (
    MIN_IMPROVEMENT,
    MIN_Z,
    NOISE_RATIO,
    Fit,
    FitMany,
    Trial,
    fit,
    incoherent,
    noise_floor,
    subset_batch,
)
from pipeline.discovery.judging import damping_range, fit_serially
from pipeline.discovery.models import (
    EFFECTS,
    HINTS,
    Spec,
)
from pipeline.discovery.passes.checks import (
    drifting_effects,
    follows_prediction,
    partial_fit_effects,
    unfollowed_effects,
)
from pipeline.discovery.passes.confusable import (
    confusable_alternatives,
    counterpart_fits,
    prefer_counterparts,
    stand_in_reason,
)
from pipeline.discovery.passes.debiasing import debiased_final
from pipeline.discovery.passes.eliminate import prune
from pipeline.discovery.passes.floor import (
    FLOOR_MAX_RATIO,
    FLOOR_WHITE_RATIO,
    brings_to_floor,
    floor_and_lines,
    line_earns,
)
from pipeline.discovery.passes.limits import detection_limits
from pipeline.discovery.passes.resistance import split_resistance
from pipeline.discovery.passes.search import (
    after_trials,
    backed_out_trial,
    candidate_row,
    joint_pair_trials,
    relieved_trials,
    trial_of,
    worth_trying,
)
from pipeline.recording import Recording, check_torque_scale


@dataclass
class Discovery:
    source: str
    base: Fit
    final: Fit
    noise_floor_deg: float
    steps: list[dict[str, Any]]
    effects: list[dict[str, Any]]
    residual_explained: bool
    unexplained: dict[str, Any] | None
    location_before: dict[str, Any]
    location_after: dict[str, Any]
    batch: dd.CycleBatch = field(repr=False)
    elapsed_s: float = 0.0
    white_noise_deg: float = 0.0
    input_warnings: list[str] = field(default_factory=list)   # samples left out, and why
    alternatives: list[dict[str, Any]] = field(default_factory=list)
    non_synchronous: dict[str, Any] = field(default_factory=dict)
    detection_limits: list[dict[str, Any]] = field(default_factory=list)
    profiles: list[dict[str, Any]] = field(default_factory=list)   # profiles.profiles
    #: Per profiled effect, the fits ±NARROW from its reference (for active design).
    profile_edges: dict[str, tuple[Fit, Fit]] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        nom = self.base.spec.nominal
        return {
            "source": self.source,
            "base_model": {"kind": "rigid" if math.isinf(nom.get("K_Eff", math.inf))
                           else "compliant", **{k: (None if v == math.inf else v)
                                                for k, v in nom.items()
                                                if k not in HINTS},
                           "T_Eff_refit": self.base.spec.value("T0")},
            "cycles": {"total": int(self.batch.n), "fit": int((self.batch.fold == 0).sum()),
                       "validation": int((self.batch.fold == 1).sum())},
            "noise_floor_deg": self.noise_floor_deg,
            "non_synchronous": self.non_synchronous,
            "white_noise_floor_deg": self.white_noise_deg,
            "rms_before_deg": self.base.val_rms_deg,
            "rms_after_deg": self.final.val_rms_deg,
            "effects": self.effects,
            "alternatives": [{k: v for k, v in a.items() if k != "words"}
                             for a in self.alternatives],
            "residual_explained": self.residual_explained,
            "unexplained": self.unexplained,
            "detection_limits": self.detection_limits,
            "profiles": self.profiles,
            "summary": summary_text(self),
            "location_before": self.location_before,
            "location_after": self.location_after,
            "steps": self.steps,
            "elapsed_s": self.elapsed_s,
            "warnings": self.input_warnings,
        }


def _refused_clipped(rec: Recording, spec: Spec, b: dd.CycleBatch, clipped: dict[str, Any],
                     warnings: list[str], t_start: float) -> Discovery:
    """A recording whose torque is clipped in too many revolutions: the nominal model
    only, nothing named, and why (clipping.py)."""
    base = fit(spec, b)
    noise, ns = floor_and_lines(base, b)
    loc = locate(b, base.mism, base.spec)
    unexplained = {"clipped": clipped, "rms_deg": base.val_rms_deg, "noise_floor_deg": noise,
                   **loc["dominant"], "crank_orders": [], "non_synchronous": ns["lines"],
                   "partial_fits": [], "drifting": [], "by_cadence_rpm": loc["by_cadence_rpm"]}
    return Discovery(source=rec.source, base=base, final=base, noise_floor_deg=noise,
                     steps=[{"refused": "clipped torque channel"}], effects=[],
                     residual_explained=False, unexplained=unexplained,
                     location_before=loc, location_after=loc, batch=b,
                     elapsed_s=time.perf_counter() - t_start,
                     white_noise_deg=noise_floor(base.spec, b), input_warnings=warnings,
                     non_synchronous=ns)


@dataclass
class Run:
    """One discovery's state as its passes hand it on: the batch, the model as it now
    is, the effects accepted, every step's record, and what each pass found."""

    rec: Recording
    b: dd.CycleBatch
    base: Fit
    current: Fit
    cand: list[str]
    fit_all: FitMany
    say: Callable[[str], None]
    max_effects: int
    t_start: float
    warnings: list[str]
    clipped: dict[str, Any] | None
    white: float
    steps: list[dict[str, Any]] = field(default_factory=list)
    accepted: list[dict[str, Any]] = field(default_factory=list)
    #: Each accepted effect's counterpart as fitted, and the final debiasing made beside
    #: them (confusable).
    tried: dict[str, tuple[Fit, float, float]] = field(default_factory=dict)
    final: Fit | None = None
    split: list[dict[str, Any]] = field(default_factory=list)
    drifting: list[dict[str, Any]] = field(default_factory=list)
    unfollowed: list[dict[str, Any]] = field(default_factory=list)
    partial: list[dict[str, Any]] = field(default_factory=list)
    noise: float = 0.0
    ns: dict[str, Any] = field(default_factory=dict)
    floor_valid: bool = True
    explained: bool = False
    white_final: float = 0.0
    beyond_noise: bool = False
    loc_before: dict[str, Any] = field(default_factory=dict)
    loc_after: dict[str, Any] = field(default_factory=dict)
    limits: list[dict[str, Any]] = field(default_factory=list)
    effects: list[dict[str, Any]] = field(default_factory=list)
    alternatives: list[dict[str, Any]] = field(default_factory=list)
    profiled: list[dict[str, Any]] = field(default_factory=list)
    edges: dict[str, tuple[Fit, Fit]] = field(default_factory=dict)


def _search(run: Run) -> None:
    """Forward selection (passes.search): step by step, the candidates worth trying are
    fitted, scored on held-out cycles, and the best that passes the acceptance test is
    accepted, until none does or ``max_effects`` are in."""
    b, fit_all, say = run.b, run.fit_all, run.say
    current, cand, steps, accepted = run.current, run.cand, run.steps, run.accepted
    while len(accepted) < run.max_effects and cand:
        trials: list[Trial] = []
        first, current = worth_trying(cand, current, b)
        say(f"testing {', '.join(first)}")
        specs = [current.spec.with_effect(e) for e in first]
        fits = fit_all(specs, b, judge=False, against=current.val_mse_per_cycle)
        for e, sp, f in zip(first, specs, fits, strict=True):
            tr = trial_of(e, f, current, b)
            if len(sp.effects) > len(current.spec.effects) + 1:
                tr.effect = "+".join(sp.effects[len(current.spec.effects):])
                tr.joint = sp.effects[len(current.spec.effects):]
            trials.append(tr)
        trials += after_trials(trials, cand, current, b, fit_all, say)
        by_effect = {tr.effect: tr for tr in trials}
        for tr in trials:
            if tr.ok:
                why = stand_in_reason(tr, current, b, fit_all, by_effect)
                if why:
                    tr.ok, tr.why = False, why
        trials += relieved_trials(trials, current, cand, b, fit_all, say)
        for tr in trials:
            if tr.ok and tr.z >= MIN_Z and tr.rel < MIN_IMPROVEMENT \
                    and tr.joint is None and line_earns(tr.effect, current, tr.fit, b):
                tr.line_removed = True
                tr.why = ("short of the 20 % cut in held-out error, but it takes away the "
                             "mismatch's non-synchronous line, its own signature")
        before_floor: float | None = None
        for tr in trials:
            if not (tr.ok and tr.z >= MIN_Z and tr.rel < MIN_IMPROVEMENT
                    and not tr.line_removed):
                continue
            if before_floor is None:
                before_floor = floor_and_lines(current, b)[0]
            if brings_to_floor(current, before_floor, tr.fit, b):
                tr.to_floor = True
                tr.why = ("short of the 20 % cut in held-out error, but it takes the "
                             "mismatch from beyond the noise floor's bar to within it, "
                             "with most of what was left above the floor")
        trials.sort(key=lambda tr: -tr.gain)
        step = {"before_rms_deg": current.val_rms_deg,
                "incoherent_deg": incoherent(current.mism, b),
                "candidates": [candidate_row(tr) for tr in trials]}
        steps.append(step)
        good = [tr for tr in trials if tr.ok and tr.z >= MIN_Z
                and (tr.rel >= MIN_IMPROVEMENT or tr.line_removed
                     or tr.to_floor)]
        if not good and len(accepted) + 2 <= run.max_effects:
            pairs = joint_pair_trials(trials, current, b, fit_all, say)
            step["joint_pairs"] = [candidate_row(tr) for tr in pairs]
            good = [tr for tr in pairs if tr.ok]
        if not good:
            back = backed_out_trial(trials, current, b, fit_all, say)
            if back is not None:
                step["backed_out"] = back.row()
            if back is None or not back.ok:
                step["accepted"] = None
                break
            step["accepted"] = back.effect
            current = back.fit
            cand.remove(back.effect)
            accepted = [x for x in accepted if x["name"] in current.spec.effects]
            accepted.append({"name": back.effect, "fit": current, "z": back.own_z,
                             "step_rms_deg": current.val_rms_deg, "rel": back.own_rel,
                             "rival": None, "before_rms_deg": step["before_rms_deg"]})
            continue
        best = good[0]
        # A rival is another explanation, not one of the accepted joint trial's members.
        mine = set(best.members)
        rival = next((tr for tr in good[1:] if tr.gain >= 0.9 * best.gain
                      and not set(tr.members) <= mine), None)
        step["accepted"] = best.effect
        current = best.fit
        for name in best.members:
            if name in cand:
                cand.remove(name)
            accepted.append({"name": name, "fit": best.fit, "z": best.z,
                             "step_rms_deg": best.fit.val_rms_deg,
                             "rel": best.rel, "rival": rival.effect if rival else None,
                             "before_rms_deg": step["before_rms_deg"]})
    run.current, run.accepted = current, accepted


def _eliminate(run: Run) -> None:
    """Backward elimination (passes.eliminate)."""
    run.current, run.accepted = prune(run.current, run.accepted, run.b, run.fit_all, run.steps)


def _confusable(run: Run) -> None:
    """Each accepted effect against its confusable counterpart (passes.confusable)."""
    b, fit_all, steps = run.b, run.fit_all, run.steps
    n_steps = len(steps)
    run.current, run.accepted, run.tried, run.final = prefer_counterparts(
        run.current, run.accepted, b, fit_all, steps)
    if any("swapped" in st for st in steps[n_steps:]):
        # An effect accepted to stand in for the difference between the swapped-out
        # effect and its counterpart (an inertia error beside a delay that was a
        # low-pass) is pruned again against the model as it now is.
        kept = len(run.accepted)
        _eliminate(run)
        if len(run.accepted) < kept:
            run.current, run.accepted, run.tried, run.final = prefer_counterparts(
                run.current, run.accepted, b, fit_all, steps)


def _debiasing(run: Run) -> None:
    """The damping debiased, after the swaps, which weigh least-squares fits against
    each other (passes.debiasing)."""
    kept = len(run.accepted)
    run.current, run.accepted = debiased_final(run.current, run.accepted, run.b, run.steps,
                                               run.final)
    if len(run.accepted) < kept:
        run.tried = counterpart_fits(run.current, run.accepted, run.b, run.fit_all)
    for a in run.accepted:        # parameters as in the final model
        a["fit"] = run.current


def _resistance(run: Run) -> None:
    """A speed-dependent resistance's kind (passes.resistance)."""
    run.current, run.split = split_resistance(run.current, run.accepted, run.b,
                                              floor_and_lines(run.current, run.b)[0],
                                              run.fit_all, run.steps)


def _kept_split(run: Run) -> None:
    names = {x["name"] for x in run.accepted}
    run.split = [a for a in run.split if a["instead_of"] in names]


def _checks(run: Run) -> None:
    """Constants constant, and each effect followed by the mismatch (passes.checks)."""
    run.current, run.accepted, run.drifting = drifting_effects(
        run.current, run.accepted, run.b, run.steps, run.fit_all)
    run.current, run.accepted, run.unfollowed = unfollowed_effects(
        run.current, run.accepted, run.b, run.steps)
    if run.drifting or run.unfollowed:
        _kept_split(run)


def _floor(run: Run) -> None:
    """The noise floor and whether the residual is explained, with partial fits where it
    is not (passes.floor, passes.checks)."""
    b = run.b
    run.noise, run.ns = floor_and_lines(run.current, b)
    # Adjacent revolutions' differences /√2 can exceed a signal's rms by √2 at most
    # (alternating revolutions), and noise makes them equal.  A floor twice the
    # held-out mismatch means a few revolutions carry structure (a coast, a slip) and
    # the floor measures them, not noise.  Then nothing is "explained".
    run.floor_valid = run.noise <= FLOOR_MAX_RATIO * run.current.val_rms_deg
    run.explained = (run.current.val_rms_deg <= NOISE_RATIO * run.noise and not run.ns["lines"]
                     and run.floor_valid and not run.drifting and not run.unfollowed)
    run.partial = list(run.unfollowed)
    if not run.explained:
        run.current, run.accepted, more = partial_fit_effects(run.current, run.accepted, b,
                                                              run.noise, run.steps)
        run.partial += more
        if run.partial:
            _kept_split(run)
            run.noise, run.ns = floor_and_lines(run.current, b)
            run.explained = False
    if run.drifting or run.partial:
        # An effect was taken out: the counterparts were fitted beside it, and an
        # alternative would still carry it.
        run.tried = counterpart_fits(run.current, run.accepted, b, run.fit_all)
    run.white_final = noise_floor(run.current.spec, b)
    run.beyond_noise = run.white_final > 0 and run.noise > FLOOR_WHITE_RATIO * run.white_final
    run.explained = run.explained and not run.beyond_noise


def _limits(run: Run) -> None:
    """Where the mismatch was and is, and what an explained recording could not have
    shown (passes.limits)."""
    run.loc_before = locate(run.b, run.base.mism, run.base.spec)
    run.loc_after = locate(run.b, run.current.mism, run.current.spec)
    run.limits = detection_limits(run.current, run.b) if run.explained else []


def _describe(run: Run) -> None:
    """Each accepted effect in words, with its damping's range, the evidence that it is
    the cause, and its confusable alternatives (describe, passes.confusable)."""
    b, current = run.b, run.current
    effects = run.effects = [describe_effect(a, b, run.noise) for a in run.accepted]
    for eff in effects:
        zr = damping_range(current, b, run.fit_all) if fx.get(eff["name"]).spring \
            else None
        if zr is not None:
            eff["damping_ratio_range"] = zr["range"]
            if not zr["determined"]:
                eff["undetermined"] = [*eff.get("undetermined", []), "damping_ratio"]
                eff["evidence"] += describe_damping_range(zr, eff["params"]["damping_ratio"])
                lag = next((n for n in fx.names() if fx.get(n).lag == zr["beside"]), None)
                for lag_eff in effects:
                    if lag_eff["name"] == lag and zr["lag_range"] is not None:
                        # The lag moves with the damping along the trade: its own stderr,
                        # at the fitted damping, says less than the recording leaves open.
                        lag_eff[f"{zr['beside']}_range"] = zr["lag_range"]
                        lag_eff["evidence"] += describe_lag_range(zr)
    for a, eff in zip(run.accepted, effects, strict=True):
        # The evidence that each is the cause (FOLLOW_MIN), on the final model.
        on, f = a.get("follows", (None, None))
        eff["follows_prediction"] = f if on is current else \
            follows_prediction(eff["name"], current, b)
    run.alternatives = confusable_alternatives(current, run.accepted, b, run.noise,
                                               run.tried) + run.split
    for eff in effects:
        alts = [a for a in run.alternatives if a["instead_of"] == eff["name"]]
        eff["identified"] = not alts
        if alts:
            # What each alternative has in this effect's place (not the rest of the model).
            eff["confusable_with"] = [
                f"{eff['name']} ({a['variant']})" if "variant" in a else x for a in alts
                for x in (a["effects"] if "variant" not in a else [eff["name"]])
                if "variant" in a or x not in current.spec.effects]
            if any("variant" in a for a in alts):
                eff["variant"] = next(a["kept_variant"] for a in alts if "variant" in a)
            eff.pop("ambiguous_with", None)


def _profiles(run: Run) -> None:
    """What the recording leaves open along the gain and the inertia, the rest refitted:
    a named parameter is identified only where it does not move along them (profiles)."""
    if pr.applies(run.current.spec):
        run.say("profiling the dynamometers' gain and the inertia, the rest refitted")
    run.profiled, run.edges = pr.profiles(run.current, run.b, run.fit_all)
    pr.apply(run.profiled, run.effects, run.current.spec)
    if run.profiled:
        # Their limits held the rest of the model; the profiles refitted it.
        profiled = {p["effect"] for p in run.profiled}
        run.limits = [x for x in run.limits if x["effect"] not in profiled]


#: Discovery's passes, in the order they run on a recording's batch.
PASSES: tuple[tuple[str, Callable[[Run], None]], ...] = (
    ("search", _search), ("eliminate", _eliminate), ("confusable", _confusable),
    ("debiasing", _debiasing), ("resistance", _resistance), ("checks", _checks),
    ("floor", _floor), ("limits", _limits), ("describe", _describe),
    ("profiles", _profiles))


def _unexplained(run: Run) -> dict[str, Any] | None:
    """What is left when the residual is not explained, and why not."""
    if run.explained:
        return None
    loc, noise = run.loc_after, run.noise
    out = {
        **({"clipped": run.clipped} if run.clipped is not None else {}),
        "rms_deg": run.current.val_rms_deg, "noise_floor_deg": noise, **loc["dominant"],
        "crank_orders": sorted(({"harmonic": h["harmonic"],
                                 "amplitude_deg": h["mismatch_amplitude_deg"]}
                                for h in loc["harmonics"]),
                               key=lambda h: -h["amplitude_deg"])[:3],
        "non_synchronous": run.ns["lines"],
        "partial_fits": run.partial,
        "drifting": run.drifting,
        "by_cadence_rpm": loc["by_cadence_rpm"]}
    if not run.floor_valid:
        out["floor_unreliable"] = (
            f"adjacent revolutions differ by {noise:.3f}° rms (/√2), over {FLOOR_MAX_RATIO:g}× "
            f"the held-out mismatch itself ({run.current.val_rms_deg:.3f}°): some revolutions "
            "differ in kind (a coast, a slip, a disturbance), and nothing is claimed "
            "explained")
    elif run.beyond_noise:
        out["floor_unreliable"] = (
            f"adjacent revolutions differ by {noise:.3f}° rms (/√2), "
            f"{noise / run.white_final:.0f}× what the recording's measurement noise leaves "
            f"through the model ({run.white_final:.4f}°): the mismatch changes from one "
            "revolution to the next in a way the model does not follow, which is "
            "structure, not noise, and nothing is claimed explained")
    return out


def discover(rec: Recording, candidates: tuple[str, ...] = EFFECTS, max_effects: int = 3,
             progress: Callable[[str], None] | None = None, fit_all: FitMany = fit_serially
             ) -> Discovery:
    """Discovery on ``rec``: its batch prepared, then :data:`PASSES` in order.
    ``fit_all`` fits each step's candidates (the caller's to parallelise: pipeline
    starts no processes)."""
    t_start = time.perf_counter()
    say = progress or (lambda s: None)
    check_torque_scale(rec)
    b = dd.build(rec)
    warnings = list(rec.warnings)
    clipped = None
    tops = clipping.flat_tops(b.full_torque)
    if tops is not None:
        # A saturated channel is no effect of the library: its revolutions are left
        # out, or, where too few would be left, nothing is fitted (clipping.py).
        hit = clipping.clipped_cycles(b, tops)
        refuse = int((~hit).sum()) < max(clipping.MIN_KEPT, clipping.MIN_KEPT_SHARE * b.n)
        said = clipping.words(tops, int(hit.sum()), b.n, refuse)
        clipped = {k: v for k, v in tops.items() if k != "ranges"} | {
            "revolutions_hit": int(hit.sum()), "revolutions": int(b.n), "refused": refuse,
            "words": said}
        if not refuse:
            b = subset_batch(b, np.flatnonzero(~hit))
            warnings.append(said)
    if b.sigma_torque > 0:
        # Errors in variables: every model is driven by the Wiener-smoothed torque, not
        # the noisy measured one (see data.wiener_gain and debias_damping).
        b = dd.wiener_smoothed(b)
    nom = rec.nominal
    nominal = {"I_Eff": nom.I_Eff, "I_Crk": nom.I_Crk, "T_Eff": nom.T_Eff,
               "K_Eff": nom.K_Eff if nom.kind == "compliant" and nom.K_Eff else math.inf,
               "C_Eff": nom.C_Eff or 0.0}
    base_spec = Spec(nominal)
    if clipped is not None and clipped["refused"]:
        return _refused_clipped(rec, base_spec, b, clipped, warnings, t_start)
    # On a compliant nominal, the spring effect refits its stiffness and damping:
    # a chain softer or stiffer than the nominal one moves the transition, which an
    # inertia error (with a gain) would otherwise stand in for.
    cand = list(candidates)
    if math.isinf(nominal["K_Eff"]):
        # On a rigid model a torque gain is an inertia error exactly (τ/g with I, or τ
        # with g·I): only the inertia is searched, and the swap after selection fits the
        # gain in its place.
        cand = [c for c in cand if fx.get(c).scale != "sensor"]
    say("fitting the nominal model")
    base = fit(base_spec, b)
    run = Run(rec=rec, b=b, base=base, current=base, cand=cand, fit_all=fit_all, say=say,
              max_effects=max_effects, t_start=t_start, warnings=warnings, clipped=clipped,
              white=noise_floor(base.spec, b))
    for _name, step in PASSES:
        step(run)
    return Discovery(source=rec.source, base=base, final=run.current,
                     noise_floor_deg=run.noise, steps=run.steps, effects=run.effects,
                     residual_explained=run.explained, unexplained=_unexplained(run),
                     location_before=run.loc_before, location_after=run.loc_after, batch=b,
                     elapsed_s=time.perf_counter() - t_start, white_noise_deg=run.white,
                     input_warnings=warnings, alternatives=run.alternatives,
                     non_synchronous=run.ns, detection_limits=run.limits,
                     profiles=run.profiled, profile_edges=run.edges)
