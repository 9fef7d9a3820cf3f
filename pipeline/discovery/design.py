"""Active design from identifiability: for each direction a baseline leaves open
(:mod:`pipeline.discovery.profiles`), the experiment with the most predicted
information on it per minute, and what its recording then tells.

The candidates are the experiments the rig can run:

- a known static torque on the locked crank, which reads the dynamometers' gain;
- a steady cadence plateau, below or above the transition ω_z, which changes how
  much of the response the inertia carries.

Information is predicted from the baseline's own models: the two fits ±NARROW from
the profile's best (each with the rest refitted) are driven through the experiment
(for a plateau, the baseline's steady revolutions ridden at the new cadence,
:func:`fitting.ridden_faster`); the second is refitted, all but the profiled quantity, to the
first's response there, and the squared standard score of what stays apart over the
experiment's revolutions, divided by its minutes, is its information per minute.  A
static reading's score is NARROW of the torque over the reading's standard error.

Decisions are taken in order, each with what the earlier ones told: the gain first
(a static reading), then the inertia on a plateau with that gain held; the baseline is
then refitted with both held, so every parameter of the final model comes from all
recordings.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from contract.limits import CADENCE_MAX_RPM, CADENCE_MIN_RPM
from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery import profiles as pr
from pipeline.discovery.describe import describe_effect
from pipeline.discovery.engine import Discovery
from pipeline.discovery.fitting import DETECTABLE, MIN_Z, fit, ridden_faster, rms_deg
from pipeline.discovery.judging import fit_serially
from pipeline.discovery.models import Spec, _lowpass_a, _unfiltered, simulate_angle
from pipeline.discovery.passes.confusable import STATIC_FLOOR_NM
from pipeline.discovery.passes.debiasing import final_debias
from pipeline.discovery.passes.floor import floor_and_lines
from pipeline.discovery.passes.resistance import steady_cycles
from pipeline.recording import Recording
from pipeline.transfer import transition_rpm

STATIC_SETTLE_S = 1.0     # a static reading's first second is left out (the crank settles)
#: Plateau cadences tried, as factors of ω_z and of the baseline's cadence.
OF_TRANSITION = (0.5, 0.75)
OF_CADENCE = (0.5, 1.5, 2.0)


def plan(d: Discovery, seconds: float | None = None) -> list[dict[str, Any]]:
    """One experiment per open direction, the one with the most information per minute
    (every candidate listed with its prediction)."""
    out = []
    for p in d.profiles:
        if p["told"]:
            continue
        cands = _candidates(d, p, seconds)
        ok = [x for x in cands if x["detectable"]]
        best = max(ok, key=lambda x: x["information_per_min"]) if ok else None
        out.append({"pair": [f"{p['of']} as fitted", f"{p['of']} as the experiment tells it"],
                    "effect": None, "direction": p["effect"], "profile": p,
                    "experiment": best, "candidates": cands,
                    "why_not": None if best else
                    "no experiment the rig can run is predicted to tell it to "
                    f"±{100 * pr.NARROW:g} % (" + ", ".join(
                        f"{x['experiment']} z {x['predicted_z']:.1f}" for x in cands) + ")"})
    return out


def _candidates(d: Discovery, p: dict[str, Any], seconds: float | None
                ) -> list[dict[str, Any]]:
    b = d.batch
    out = [pr.static_check(b, p)] if p["param"] == "gain" else []
    lo_fit, hi_fit = d.profile_edges[p["effect"]]
    steady = steady_cycles(b)
    cad = float(np.median(b.cadence))
    spec = d.final.spec
    wz = transition_rpm(spec.K, spec.I_Eff) if math.isfinite(spec.K) else None
    lo_rpm, hi_rpm = CADENCE_MIN_RPM, CADENCE_MAX_RPM
    rpms = {round(f * cad) for f in OF_CADENCE}
    if wz is not None:
        rpms |= {round(f * wz) for f in OF_TRANSITION}
    dur = seconds if seconds is not None else float(b.n * 60.0 / cad)
    for rpm in sorted(r for r in rpms if lo_rpm <= r <= hi_rpm and abs(r / cad - 1) > 0.1):
        apart = _apart_refitted(lo_fit.spec, hi_fit.spec, ridden_faster(steady, rpm / cad))
        noise = d.noise_floor_deg
        revs = dur * rpm / 60.0
        z = math.sqrt(revs) * apart / noise if noise > 0 else 0.0
        where = "" if wz is None else (f" (below the transition ω_z ≈ {wz:.0f} rpm)"
                                       if rpm < wz else f" (above ω_z ≈ {wz:.0f} rpm)")
        out.append({"experiment": "cadence_plateau", "cadence_rpm": float(rpm),
                    "change": f"record {dur:.0f} s at a steady {rpm} rpm{where}",
                    "why": f"{p['of']} carries a different share of the response there",
                    "predicted_difference_deg": apart, "noise_floor_deg": noise,
                    "predicted_z": z, "information_per_min": z * z * 60.0 / dur,
                    "detectable": z >= DETECTABLE})
    return out


def _apart_refitted(s_lo: Spec, s_hi: Spec, b: dd.CycleBatch) -> float:
    """How far apart (rms, deg) the two models stay on batch ``b`` once the second has
    every parameter but the profiled one refitted to the first's response: what the
    experiment can tell of the direction, not what the rest of the model absorbs (above
    ω_z a gain goes into the stiffness on the plateau as on the baseline)."""
    sim, _ = simulate_angle(s_lo, b)
    if fx.any_role(s_lo.effects, lambda e: e.filters_angle):
        sim = _unfiltered(sim, _lowpass_a(s_lo.value("cutoff_hz"), b.dt))
    as_if = dataclasses.replace(b, theta=np.where(b.mask, sim, 0.0))
    f = fit(s_hi, as_if, False)
    return rms_deg(f.mism, as_if)


def static_reading(rec: Recording) -> tuple[float, float, int]:
    """The mean of a static recording's torque after the first second, its standard
    error from ten block means, and the samples it is of."""
    tq = rec.torque[rec.t >= STATIC_SETTLE_S]
    tq = tq[np.isfinite(tq)]
    blocks = np.array_split(tq, 10)
    se = max(float(np.std([x.mean() for x in blocks], ddof=1) / math.sqrt(len(blocks))), 1e-9)
    return float(tq.mean()), se, len(tq)


def _held(d: Discovery, earlier: list[dict[str, Any]]) -> Spec:
    """The baseline's final model with what the earlier decisions named held (one
    told to be its nominal stays the nominal)."""
    spec = d.final.spec
    for x in earlier:
        if x.get("direction") and x.get("named"):
            direction = pr.GAIN if x["direction"] == pr.GAIN.effect else pr.INERTIA
            spec = direction.at(spec, float(x["value"]))
    return spec


def decide(d: Discovery, planned: dict[str, Any], rec: Recording,
           earlier: list[dict[str, Any]]) -> dict[str, Any]:
    """What the experiment tells of its direction, and the baseline refitted with it
    (and the earlier decisions) held."""
    exp = planned["experiment"]
    held = _held(d, earlier)
    p = planned["profile"]
    direction = pr.GAIN if p["effect"] == pr.GAIN.effect else pr.INERTIA
    if exp["experiment"] == "known_static_torque":
        mean, se, n = static_reading(rec)
        tau = float(exp["torque_Nm"])
        # The mass and the tare are known no better than STATIC_FLOOR_NM.
        v, v_se = mean / tau, max(se, STATIC_FLOOR_NM / DETECTABLE) / tau
        told = MIN_Z * v_se <= pr.NARROW * v
        seen: dict[str, Any] = {"observed_reading_Nm": mean, "reading_se_Nm": se,
                                "samples": n, "torque_Nm": tau, "value_se": v_se}
        interval = [v - MIN_Z * v_se, v + MIN_Z * v_se]
    else:
        b2 = dd.build(rec)
        if b2.sigma_torque > 0:
            b2 = dd.wiener_smoothed(b2)
        on_it = fit(held, b2)
        ps, _ = pr.profiles(on_it, b2, fit_serially, (direction,), around_free=True)
        if not ps:
            raise ValueError(f"{rec.source}: nothing to profile {direction.param} on")
        q = ps[0]
        v, told, interval = q["free"], q["told"], q["interval"]
        seen = {"cycles": int(b2.n), "cadence_rpm": float(np.median(b2.cadence)),
                "profile": q["profile"], "noise_floor_deg": floor_and_lines(on_it, b2)[0]}
    nominal = direction.nominal(d.final.spec)
    named = told and abs(v / nominal - 1) > pr.NARROW and not (
        interval[0] is not None and interval[1] is not None
        and interval[0] < nominal < interval[1])
    if named:
        held = direction.at(held, v)
    # The final damping debiased for the torque's noise, as the baseline's was.
    refit = d.final if held is d.final.spec else final_debias(fit(held, d.batch),
                                                                  d.batch)
    return {
        "pair": list(planned["pair"]), "effect": None, "direction": p["effect"],
        "param": direction.param, "of": p["of"], "experiment": exp["experiment"],
        "change": exp["change"], "why": exp["why"], **seen,
        "value": v, "interval": interval, "told": told, "named": named, "nominal": nominal,
        "refit_params": {k: x for k, x in refit.spec.values.items() if k != "T0"},
        "refit_effects": {e["name"]: describe_effect(
            {"name": e["name"], "fit": refit, "before_rms_deg": d.final.val_rms_deg,
             "z": 0.0, "rel": 0.0}, d.batch, d.noise_floor_deg)["params"]
            for e in d.effects},
        "refit_val_rms_deg": refit.val_rms_deg,
        "test": _test(direction, exp["experiment"]),
        "decided": f"{p['of']} as the experiment tells it" if told else None,
        "recording": rec.source,
    }


def _test(direction: pr.Direction, kind: str) -> str:
    how = (f"the mean reading over its standard error (the tare and the mass known to "
           f"{STATIC_FLOOR_NM:g} N·m)" if kind == "known_static_torque" else pr.TEST)
    return (f"{direction.param} told when known to ±{100 * pr.NARROW:g} % ({how}); named when "
            f"told, off its nominal by more than ±{100 * pr.NARROW:g} % with the nominal "
            "outside what it leaves open; the baseline then refitted with it held")


def final_effects(d: Discovery, decisions: list[dict[str, Any]],
                  effects: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The effects after the directions' decisions: their parameters from the last
    refit, identified where every direction that left them open is now told, and each
    quantity named where it is off its nominal."""
    if not decisions:
        return effects
    last = decisions[-1]
    told = {x["direction"] for x in decisions if x["told"]}
    for e in effects:
        own = next((x for x in d.effects if x["name"] == e["name"]), {})
        weak = set(own.get("weak_directions", []))
        if e["name"] in last["refit_effects"]:
            e["params"] = last["refit_effects"][e["name"]]
        if not weak:
            continue
        other_open = bool(own.get("confusable_with")) and (
            e["decided_by"] is None or e["decided_by"].startswith("undecided"))
        e["identified"] = weak <= told and not other_open
        by = ", ".join(x["experiment"] for x in decisions if x["direction"] in weak)
        if e["decided_by"] is None:
            e["decided_by"] = by if e["identified"] else "undecided: " + by
    for x in decisions:
        if x["named"]:
            effects.append({"name": x["direction"], "params": {x["param"]: x["value"]},
                            "interval": x["interval"], "identified": x["told"],
                            "decided_by": x["experiment"]})
    return effects


def said(x: dict[str, Any]) -> str:
    """One decision in words."""
    lo, hi = x["interval"]
    span = f"{lo:.3g}–{hi:.3g}" if lo is not None and hi is not None else "open"
    head = f"{x['change'][0].upper()}{x['change'][1:]}: "
    if x["experiment"] == "known_static_torque":
        head += (f"it read {x['observed_reading_Nm']:.2f} ± {x['reading_se_Nm']:.2f} N·m, "
                 f"{x['of']} {x['value']:.3f} ± {x['value_se']:.3f}")
    else:
        head += f"{x['of']} {x['value']:.4g} (ruled out outside {span})"
    if not x["told"]:
        return head + f"; still not told to ±{100 * pr.NARROW:g} %."
    return head + ("; named, and the baseline refitted with it held." if x["named"] else
                   f"; within ±{100 * pr.NARROW:g} % of the nominal, held there.")
