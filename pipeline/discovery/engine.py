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


def discover(rec: Recording, candidates: tuple[str, ...] = EFFECTS, max_effects: int = 3,
             progress: Callable[[str], None] | None = None, fit_all: FitMany = fit_serially
             ) -> Discovery:
    """``fit_all`` fits each step's candidates (the caller's to parallelise: pipeline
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
    current = fit(base_spec, b)
    base = current

    steps: list[dict[str, Any]] = []
    accepted: list[dict[str, Any]] = []
    white = noise_floor(base.spec, b)
    while len(accepted) < max_effects and cand:
        trials: list[dict[str, Any]] = []
        first, current = worth_trying(cand, current, b)
        say(f"testing {', '.join(first)}")
        specs = [current.spec.with_effect(e) for e in first]
        fits = fit_all(specs, b, judge=False, against=current.val_mse_per_cycle)
        for e, sp, f in zip(first, specs, fits, strict=True):
            tr = trial_of(e, f, current, b)
            if len(sp.effects) > len(current.spec.effects) + 1:
                tr.update(effect="+".join(sp.effects[len(current.spec.effects):]),
                          joint=sp.effects[len(current.spec.effects):])
            trials.append(tr)
        trials += after_trials(trials, cand, current, b, fit_all, say)
        by_effect = {tr["effect"]: tr for tr in trials}
        for tr in trials:
            if tr["ok"]:
                why = stand_in_reason(tr, current, b, fit_all, by_effect)
                if why:
                    tr["ok"], tr["why"] = False, why
        trials += relieved_trials(trials, current, cand, b, fit_all, say)
        for tr in trials:
            if tr["ok"] and tr["z"] >= MIN_Z and tr["rel"] < MIN_IMPROVEMENT \
                    and "joint" not in tr and line_earns(tr["effect"], current, tr["fit"], b):
                tr["line_removed"] = True
                tr["why"] = ("short of the 20 % cut in held-out error, but it takes away the "
                             "mismatch's non-synchronous line, its own signature")
        before_floor: float | None = None
        for tr in trials:
            if not (tr["ok"] and tr["z"] >= MIN_Z and tr["rel"] < MIN_IMPROVEMENT
                    and not tr.get("line_removed")):
                continue
            if before_floor is None:
                before_floor = floor_and_lines(current, b)[0]
            if brings_to_floor(current, before_floor, tr["fit"], b):
                tr["to_floor"] = True
                tr["why"] = ("short of the 20 % cut in held-out error, but it takes the "
                             "mismatch from beyond the noise floor's bar to within it, "
                             "with most of what was left above the floor")
        trials.sort(key=lambda tr: -tr["gain"])
        step = {"before_rms_deg": current.val_rms_deg,
                "incoherent_deg": incoherent(current.mism, b),
                "candidates": [candidate_row(tr) for tr in trials]}
        steps.append(step)
        good = [tr for tr in trials if tr["ok"] and tr["z"] >= MIN_Z
                and (tr["rel"] >= MIN_IMPROVEMENT or tr.get("line_removed")
                     or tr.get("to_floor"))]
        if not good and len(accepted) + 2 <= max_effects:
            pairs = joint_pair_trials(trials, current, b, fit_all, say)
            step["joint_pairs"] = [candidate_row(tr) for tr in pairs]
            good = [tr for tr in pairs if tr["ok"]]
        if not good:
            back = backed_out_trial(trials, current, b, fit_all, say)
            if back is not None:
                step["backed_out"] = {k: v for k, v in back.items() if k != "fit"}
            if back is None or not back["ok"]:
                step["accepted"] = None
                break
            step["accepted"] = back["effect"]
            current = back["fit"]
            cand.remove(back["effect"])
            accepted = [x for x in accepted if x["name"] in current.spec.effects]
            accepted.append({"name": back["effect"], "fit": current, "z": back["own_z"],
                             "step_rms_deg": current.val_rms_deg, "rel": back["own_rel"],
                             "rival": None, "before_rms_deg": step["before_rms_deg"]})
            continue
        best = good[0]
        # A rival is another explanation, not one of the accepted joint trial's members.
        mine = set(best.get("joint", (best["effect"],)))
        rival = next((tr for tr in good[1:] if tr["gain"] >= 0.9 * best["gain"]
                      and not set(tr.get("joint", (tr["effect"],))) <= mine), None)
        step["accepted"] = best["effect"]
        current = best["fit"]
        for name in best.get("joint", (best["effect"],)):
            if name in cand:
                cand.remove(name)
            accepted.append({"name": name, "fit": best["fit"], "z": best["z"],
                             "step_rms_deg": best["fit"].val_rms_deg,
                             "rel": best["rel"], "rival": rival["effect"] if rival else None,
                             "before_rms_deg": step["before_rms_deg"]})
    current, accepted = prune(current, accepted, b, fit_all, steps)
    n_steps = len(steps)
    current, accepted, tried, final = prefer_counterparts(current, accepted, b, fit_all,
                                                           steps)
    if any("swapped" in st for st in steps[n_steps:]):
        # An effect accepted to stand in for the difference between the swapped-out
        # effect and its counterpart (an inertia error beside a delay that was a
        # low-pass) is pruned again against the model as it now is.
        kept = len(accepted)
        current, accepted = prune(current, accepted, b, fit_all, steps)
        if len(accepted) < kept:
            current, accepted, tried, final = prefer_counterparts(current, accepted, b,
                                                                   fit_all, steps)
    # After the swaps, which weigh least-squares fits against each other.
    kept = len(accepted)
    current, accepted = debiased_final(current, accepted, b, steps, final)
    if len(accepted) < kept:
        tried = counterpart_fits(current, accepted, b, fit_all)
    for a in accepted:        # parameters as in the final model
        a["fit"] = current
    current, split = split_resistance(current, accepted, b, floor_and_lines(current, b)[0],
                                       fit_all, steps)
    current, accepted, drifting = drifting_effects(current, accepted, b, steps, fit_all)
    current, accepted, unfollowed = unfollowed_effects(current, accepted, b, steps)
    if drifting or unfollowed:
        split = [a for a in split if a["instead_of"] in {x["name"] for x in accepted}]
    noise, ns = floor_and_lines(current, b)
    # Adjacent revolutions' differences /√2 can exceed a signal's rms by √2 at most
    # (alternating revolutions), and noise makes them equal.  A floor twice the
    # held-out mismatch means a few revolutions carry structure (a coast, a slip) and
    # the floor measures them, not noise.  Then nothing is "explained".
    floor_valid = noise <= FLOOR_MAX_RATIO * current.val_rms_deg
    explained = (current.val_rms_deg <= NOISE_RATIO * noise and not ns["lines"]
                 and floor_valid and not drifting and not unfollowed)
    partial: list[dict[str, Any]] = list(unfollowed)
    if not explained:
        current, accepted, more = partial_fit_effects(current, accepted, b, noise, steps)
        partial += more
        if partial:
            split = [a for a in split if a["instead_of"] in {x["name"] for x in accepted}]
            noise, ns = floor_and_lines(current, b)
            explained = False
    if drifting or partial:
        # An effect was taken out: the counterparts were fitted beside it, and an
        # alternative would still carry it.
        tried = counterpart_fits(current, accepted, b, fit_all)
    white_final = noise_floor(current.spec, b)
    beyond_noise = white_final > 0 and noise > FLOOR_WHITE_RATIO * white_final
    explained = explained and not beyond_noise
    loc_before = locate(b, base.mism, base.spec)
    loc_after = locate(b, current.mism, current.spec)
    limits = detection_limits(current, b) if explained else []
    effects = [describe_effect(a, b, noise) for a in accepted]
    for eff in effects:
        zr = damping_range(current, b, fit_all) if fx.get(eff["name"]).spring \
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
    for a, eff in zip(accepted, effects, strict=True):
        # The evidence that each is the cause (FOLLOW_MIN), on the final model.
        on, f = a.get("follows", (None, None))
        eff["follows_prediction"] = f if on is current else \
            follows_prediction(eff["name"], current, b)
    alternatives = confusable_alternatives(current, accepted, b, noise, tried) + split
    for eff in effects:
        alts = [a for a in alternatives if a["instead_of"] == eff["name"]]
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
    # What the recording leaves open along the gain and the inertia, the rest refitted:
    # a named parameter is identified only where it does not move along them
    # (profiles.py).
    if pr.applies(current.spec):
        say("profiling the dynamometers' gain and the inertia, the rest refitted")
    profiled, edges = pr.profiles(current, b, fit_all)
    pr.apply(profiled, effects, current.spec)
    if profiled:
        # Their limits held the rest of the model; the profiles refitted it.
        limits = [x for x in limits if x["effect"] not in {p["effect"] for p in profiled}]
    unexplained = None if explained else {
        **({"clipped": clipped} if clipped is not None else {}),
        "rms_deg": current.val_rms_deg, "noise_floor_deg": noise, **loc_after["dominant"],
        "crank_orders": sorted(({"harmonic": h["harmonic"],
                                 "amplitude_deg": h["mismatch_amplitude_deg"]}
                                for h in loc_after["harmonics"]),
                               key=lambda h: -h["amplitude_deg"])[:3],
        "non_synchronous": ns["lines"],
        "partial_fits": partial,
        "drifting": drifting,
        "by_cadence_rpm": loc_after["by_cadence_rpm"]}
    if unexplained is not None and not floor_valid:
        unexplained["floor_unreliable"] = (
            f"adjacent revolutions differ by {noise:.3f}° rms (/√2), over {FLOOR_MAX_RATIO:g}× "
            f"the held-out mismatch itself ({current.val_rms_deg:.3f}°): some revolutions "
            "differ in kind (a coast, a slip, a disturbance), and nothing is claimed "
            "explained")
    elif unexplained is not None and beyond_noise:
        unexplained["floor_unreliable"] = (
            f"adjacent revolutions differ by {noise:.3f}° rms (/√2), "
            f"{noise / white_final:.0f}× what the recording's measurement noise leaves "
            f"through the model ({white_final:.4f}°): the mismatch changes from one "
            "revolution to the next in a way the model does not follow, which is "
            "structure, not noise, and nothing is claimed explained")
    return Discovery(source=rec.source, base=base, final=current, noise_floor_deg=noise,
                     steps=steps, effects=effects, residual_explained=explained,
                     unexplained=unexplained, location_before=loc_before,
                     location_after=loc_after, batch=b,
                     elapsed_s=time.perf_counter() - t_start, white_noise_deg=white,
                     input_warnings=warnings, alternatives=alternatives,
                     non_synchronous=ns, detection_limits=limits,
                     profiles=profiled, profile_edges=edges)
