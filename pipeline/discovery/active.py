"""Active discovery: choose the experiment that separates two confusable models,
then decide between them on its recording.

Pure: the caller (``discovery_service.virtual.run_active``) runs the experiment on a rig
and hands the recording back.  The loop is

1. :func:`plan`: for each confusable alternative of a discovery
   (:attr:`Discovery.alternatives`), its first separating experiment that is
   predicted to be detectable (a known added inertia, a higher cadence);
2. the caller records it;
3. :func:`decide`: both models, with every parameter as fitted on the baseline
   and only the experiment's *known* change applied (an inertia error keeps
   its kg·m² when a flywheel stage is added; a gain keeps its share), predict
   the new recording.  Only the resistance level T_Eff is refitted on it (a
   nuisance the brake sets).  The one whose per-cycle error is lower by a
   paired test at ≥ 3 standard errors wins; otherwise the pair stays
   undecided and says so.

Predicted against observed: the baseline predicted how far apart the two
models would put the residual in the experiment (``predicted_difference_deg``,
from :mod:`pipeline.discovery.engine`); the experiment measures it on its own
torque (``observed_difference_deg``) and how far each is from the recording.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from pipeline.discovery import data as dd
from pipeline.discovery import design
from pipeline.discovery import effects as fx
from pipeline.discovery.engine import Discovery
from pipeline.discovery.fitting import DEG, MIN_Z, incoherent, paired_gain, per_cycle_mse, rms_apart
from pipeline.discovery.models import Spec, effect_params, mismatch
from pipeline.recording import Recording

#: The experiments the loop can run on a rig, in order of preference.
RUNNABLE = ("known_added_inertia", "known_static_torque", "higher_cadence", "wider_cadence",
            "cadence_plateau")
PREDICTS = 1.5            # a winner's rms on the experiment within this × the baseline's
STATIC_SETTLE_S = 1.0     # a static reading's first second is left out (the crank settles)


def plan(d: Discovery) -> list[dict[str, Any]]:
    """One experiment per confusable alternative: the first runnable one predicted to
    be detectable; an alternative with none is listed with ``experiment: None``."""
    out = []
    for a in d.alternatives:
        pair = _pair(a, d)
        exps = [x for x in a["separating_experiments"]
                if x["experiment"] in RUNNABLE and x.get("detectable")]
        chosen = exps[0] if exps else None
        out.append({"pair": pair, "effect": a["instead_of"], "alternative": a,
                    "experiment": chosen,
                    "why_not": None if chosen else
                    "no runnable experiment is predicted to separate them above the noise "
                    "floor (" + ", ".join(x["experiment"] for x in a["separating_experiments"])
                    + " considered)"})
    return out + design.plan(d)


def _pair(a: dict[str, Any], d: Discovery) -> list[str]:
    """The two explanations' names: effects, or one effect's two variants (c1, c2)."""
    if "variant" in a:
        return [f"{a['instead_of']} ({a['kept_variant']})", f"{a['instead_of']} ({a['variant']})"]
    return [a["instead_of"], _swapped_in(a, d)]


def _swapped_in(a: dict[str, Any], d: Discovery) -> str:
    extra = [e for e in a["effects"] if e not in d.final.spec.effects]
    return extra[0] if extra else a["instead_of"]


def alternative_spec(d: Discovery, a: dict[str, Any]) -> Spec:
    """The alternative model as a :class:`Spec` (its parameters as fitted)."""
    vals = dict(a["params"])
    vals["T0"] = d.final.spec.value("T0")
    return Spec(d.final.spec.nominal, tuple(a["effects"]), vals)


def with_change(spec: Spec, experiment: dict[str, Any]) -> Spec:
    """``spec`` as it predicts the experiment: a known inertia added at the load adds to
    the nominal I_Eff and to a fitted one alike (the error stays in kg·m²); a higher
    cadence changes no parameter."""
    if experiment["experiment"] == "known_added_inertia":
        dI = float(experiment["added_kgm2"])
        vals = dict(spec.values)
        if "I_Eff" in vals:
            vals["I_Eff"] += dI
        return Spec({**spec.nominal, "I_Eff": spec.nominal["I_Eff"] + dI}, spec.effects, vals)
    return spec


def _level_refit(spec: Spec, b: dd.CycleBatch) -> tuple[Spec, np.ndarray]:
    """Refit only T_Eff (the brake's level) on every cycle; the per-cycle mse."""
    def resid(x: np.ndarray) -> np.ndarray:
        return mismatch(spec.with_values({"T0": float(x[0])}), b)[b.mask] * DEG

    sol = least_squares(resid, [spec.value("T0") if "T0" in spec.values
                                else spec.nominal["T_Eff"]], bounds=([0.0], [500.0]))
    s = spec.with_values({"T0": float(sol.x[0])})
    return s, per_cycle_mse(mismatch(s, b), b.mask)


def decide(d: Discovery, planned: dict[str, Any], rec: Recording,
           earlier: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Both models of one confusable pair against the experiment's recording; for a
    direction (:mod:`pipeline.discovery.design`), what it tells given the ``earlier``
    decisions."""
    if planned.get("direction"):
        return design.decide(d, planned, rec, earlier or [])
    if planned["experiment"]["experiment"] == "known_static_torque":
        return decide_static(planned, rec)
    exp = planned["experiment"]
    a = planned["alternative"]
    kept, other = planned["pair"]
    b = dd.build(rec)
    s_kept, mse_kept = _level_refit(with_change(d.final.spec, exp), b)
    s_other, mse_other = _level_refit(with_change(alternative_spec(d, a), exp), b)
    gain, z = paired_gain(mse_kept, mse_other)     # > 0: the alternative fits better
    winner = other if z >= MIN_Z else kept if z <= -MIN_Z else None
    floor = incoherent(mismatch(s_kept if winner != other else s_other, b), b)
    rms = {kept: float(np.sqrt(mse_kept.mean())), other: float(np.sqrt(mse_other.mean()))}
    # The better of two is not enough: the winner must predict the new recording about
    # as well as the baseline's model fitted the baseline, else something else changed.
    bar = PREDICTS * max(d.final.val_rms_deg, floor)
    note = None
    if winner is not None and rms[winner] > bar:
        note = (f"{winner} fits better but leaves {rms[winner]:.3f}° rms, over {bar:.3f}° "
                f"({PREDICTS:g} × the baseline's {d.final.val_rms_deg:.3f}° or the floor): "
                "neither model predicts the experiment; not decided")
        winner = None
    return {
        "pair": [kept, other], "effect": planned["effect"], "experiment": exp["experiment"],
        "change": exp["change"], "why": exp["why"],
        **({"added_kgm2": exp["added_kgm2"]} if "added_kgm2" in exp else {}),
        **({"cadences_rpm": exp["cadences_rpm"]} if "cadences_rpm" in exp else {}),
        **({"cadence_rpm": exp["cadence_rpm"]} if "cadence_rpm" in exp else {}),
        "predicted_difference_deg": exp["predicted_difference_deg"],
        "observed_difference_deg": rms_apart(s_kept, s_other, b),
        "rms_deg": rms, "noise_floor_deg": floor,
        "cycles": int(b.n), "z": z,
        "relative_improvement": 1.0 - math.exp(-abs(gain)),
        "test": f"paired per-cycle mean-square error of the two predictions, |z| ≥ {MIN_Z:g}, "
                f"the winner within {PREDICTS:g} × the baseline's held-out rms (or the floor)",
        "decided": winner, "note": note,
        "recording": rec.source,
    }


def decide_static(planned: dict[str, Any], rec: Recording) -> dict[str, Any]:
    """A known torque on the locked crank against what each model says the
    dynamometers read: the sensor right (an inertia error) or off by its gain.

    The reading is the mean of the recorded torque after the first second; its
    standard error from ten block means.  Decided when the reading is nearer one
    prediction by ≥ 3 standard errors and within a quarter of the two
    predictions' distance of it."""
    exp = planned["experiment"]
    kept, other = planned["pair"]
    pred = {k: float(v) for k, v in exp["predicted_reading_Nm"].items()}
    mean, se, samples = design.static_reading(rec)
    err = {k: mean - v for k, v in pred.items()}
    apart = abs(pred[kept] - pred[other])
    near, far = sorted((kept, other), key=lambda k: abs(err[k]))
    margin = (abs(err[far]) - abs(err[near])) / se
    winner = near if margin >= MIN_Z and abs(err[near]) <= 0.25 * apart else None
    return {
        "pair": [kept, other], "effect": planned["effect"], "experiment": exp["experiment"],
        "change": exp["change"], "why": exp["why"], "torque_Nm": exp["torque_Nm"],
        "predicted_reading_Nm": pred, "predicted_difference_Nm": apart,
        "observed_reading_Nm": mean, "reading_se_Nm": se, "samples": samples,
        "observed_gain": mean / float(exp["torque_Nm"]),
        "z": margin,
        "test": f"the mean reading nearer one prediction by ≥ {MIN_Z:g} standard errors "
                "(of ten block means), and within a quarter of their distance of it",
        "decided": winner, "recording": rec.source,
    }


def final_effects(d: Discovery, decisions: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The baseline's effects with each decided pair's winner in its place (with the
    parameters the baseline fitted to it)."""
    params = {e["name"]: dict(e["params"]) for e in d.effects}
    out: list[dict[str, Any]] = []
    directions = [x for x in decisions if x.get("direction")]
    decisions = [x for x in decisions if not x.get("direction")]
    for e in d.effects:
        name = e["name"]
        dec = next((x for x in decisions if x["effect"] == name), None)
        if dec is None or dec["decided"] is None:
            out.append({"name": name, "params": params[name],
                        "identified": dec is None and e.get("identified", True),
                        "decided_by": None if dec is None else "undecided: "
                        + dec["experiment"]})
            continue
        kept = dec["pair"][0]
        alt = next(a for a in d.alternatives if a["instead_of"] == name)
        if dec["decided"] == kept:
            win, wp = name, params[name]
        else:
            win = dec["decided"] if "variant" not in alt else name
            names = {p.name for p in effect_params(win, d.final.spec.nominal)}
            wp = {k: v for k, v in alt["params"].items() if k in names}
        row = {"name": win, "params": wp, "identified": True, "decided_by": dec["experiment"]}
        if "variant" in alt:
            row["variant"] = alt["kept_variant"] if dec["decided"] == kept else alt["variant"]
        out.append(row)
    return design.final_effects(d, directions, out)


def summary(d: Discovery, decisions: list[dict[str, Any]], not_run: list[dict[str, Any]],
            effects: list[dict[str, Any]]) -> str:
    """What the loop did and found, in words."""
    names = ", ".join(e["name"] for e in effects) or "nothing beyond the nominal model"
    first = ", ".join(e["name"] for e in d.effects) or "nothing beyond the nominal model"
    weak = [p["of"] for p in d.profiles if not p["told"]]
    parts = [f"Baseline: {first if not d.alternatives else 'confusable explanations'}"
             f" ({len(d.alternatives)} confusable pair(s)"
             + (f"; not told: {', '.join(weak)}" if weak else "") + ")."]
    for x in decisions:
        kept, other = x["pair"]
        if x.get("direction"):
            parts.append(design.said(x))
            continue
        if x["experiment"] == "known_static_torque":
            r = {fx.get(n).scale: v for n, v in x["predicted_reading_Nm"].items()}
            parts.append(
                f"{x['change'][0].upper()}{x['change'][1:]}: it read "
                f"{x['observed_reading_Nm']:.2f} ± {x['reading_se_Nm']:.2f} N·m against "
                f"{r['plant']:.2f} (sensor right) or {r['sensor']:.2f} "
                f"(gain as fitted). " + (f"Decided: {x['decided']}." if x["decided"] else
                                        "Still undecided."))
            continue
        head = (f"{x['change'][0].upper()}{x['change'][1:]}: predicted "
                f"{x['predicted_difference_deg']:.3f}° apart, observed "
                f"{x['observed_difference_deg']:.3f}°; {kept} leaves "
                f"{x['rms_deg'][kept]:.3f}° rms, {other} {x['rms_deg'][other]:.3f}° "
                f"(noise floor {x['noise_floor_deg']:.3f}°, paired z = {x['z']:+.1f}). ")
        parts.append(head + (f"Decided: {x['decided']}." if x["decided"] else
                             f"Still undecided: {x['note']}." if x.get("note") else
                             "Still undecided: the experiment did not separate them."))
    for n in not_run:
        parts.append(f"{n['pair'][0]} against {n['pair'][1]}: not run, {n['why']}.")
    parts.append(f"Final: {names}" + ("" if all(e["identified"] for e in effects)
                                      else " (not every effect identified)") + ".")
    return " ".join(parts)
