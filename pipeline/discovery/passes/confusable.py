"""Confusable pairs: each accepted effect against its counterpart (``Effect.confusable``),
swapped in where it fits better, kept as an alternative where the two fit alike,
with the experiment that would part them; and a scale effect refused where it stands
in for physics the library lacks."""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from contract import paper
from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import (
    CONFUSABLE_TEST,
    DETECTABLE,
    MAX_SCALE,
    MIN_Z,
    SWAP_GAIN,
    Fit,
    FitMany,
    Trial,
    equal_words,
    paired_gain,
    ridden_faster,
    rms_apart,
    told_apart,
)
from pipeline.discovery.judging import fit_one, plausible_fit
from pipeline.discovery.models import (
    Spec,
)
from pipeline.discovery.passes.debiasing import final_debias

ADDED_INERTIA = (0.1, 0.25, 0.5, 1.0, 2.0)   # known inertia to add, share of nominal
HANGING_MASS_KG = 10.0    # the separating static-torque check
STATIC_S = 10.0           # ... held this long
STATIC_FLOOR_NM = 0.2     # ... and trusted to no better than this


def _counterpart(effect: str) -> str | None:
    return fx.get(effect).confusable


def scale_of(effect: str, spec: Spec) -> float:
    """The scale an inertia error or torque gain puts on the rigid response."""
    return fx.get(effect).scale_of(spec)


def _scale_pair(e: str, other: str) -> tuple[str, str]:
    """The pair's plant scale (an inertia) and its sensor scale (a gain)."""
    return (other, e) if fx.get(e).scale == "sensor" else (e, other)


def stand_in_reason(tr: Trial, current: Fit, b: dd.CycleBatch, fit_all: FitMany,
                    by_effect: dict[str, Trial]) -> str:
    """Why a scale effect beyond ±MAX_SCALE is refused ('' if it is not): unless its
    counterpart fits the held-out cycles significantly worse, the two are the same
    signature, and neither an inertia nor a calibrated dynamometer is that far off —
    the scale is standing in for physics the library does not have."""
    e = tr.effect
    if tr.joint is not None or not fx.get(e).scale:
        return ""
    other = _counterpart(e)
    s = scale_of(e, tr.fit.spec)
    if other is None or abs(s - 1) <= MAX_SCALE:
        return ""
    rival = by_effect.get(other)
    rf = rival.fit if rival is not None else fit_all([current.spec.plus(other)], b)[0]
    _, z = paired_gain(rf.val_mse_per_cycle, tr.fit.val_mse_per_cycle)
    if z >= MIN_Z:
        return ""           # the counterpart cannot match: the scale has its own evidence
    return (f"{e.replace('_', ' ')} of {100 * (s - 1):+.0f} % is no better than "
            f"{other.replace('_', ' ')} ({100 * (scale_of(other, rf.spec) - 1):+.0f} %; paired "
            f"z = {z:.1f}); neither is credible beyond ±{100 * MAX_SCALE:.0f} %: a stand-in "
            "for physics the library does not have")


def _added_inertia(final: Fit, alt: Fit, dI: float, b: dd.CycleBatch) -> float:
    """How far apart (rms, deg) the two fitted models put the residual once a known
    ``dI`` is added at the load: an inertia error keeps its kg·m², so its share
    shrinks; a torque gain keeps its share.  Driven by the recorded torque."""
    nom = final.spec.nominal

    def heavier(f: Fit) -> Spec:
        extra = {"I_Eff": f.spec.values["I_Eff"] + dI} if "I_Eff" in f.spec.values else {}
        return Spec({**nom, "I_Eff": nom["I_Eff"] + dI}, f.spec.effects,
                    {**f.spec.values, **extra})

    return rms_apart(heavier(final), heavier(alt), b)


def _separation(final: Fit, alt: Fit, e: str, b: dd.CycleBatch,
                noise: float) -> list[dict[str, Any]]:
    """The experiments that tell an inertia error from a torque-sensor gain, with the
    difference each predicts, derived from the two fitted models: the smallest known
    inertia whose predicted difference is DETECTABLE noise floors, and a static
    torque check."""
    I_nom = final.spec.nominal["I_Eff"]
    dI, rms = 0.0, 0.0
    for share in ADDED_INERTIA:
        dI, rms = share * I_nom, _added_inertia(final, alt, share * I_nom, b)
        if rms >= DETECTABLE * noise:
            break
    plant, sensor = _scale_pair(e, _counterpart(e) or "")
    g = scale_of(sensor, final.spec if e == sensor else alt.spec)
    tau = HANGING_MASS_KG * 9.80665 * paper.CRANK_LENGTH_M
    # The static reading's mean over STATIC_S at 1 kHz, with the torque channel's own
    # noise; never finer than STATIC_FLOOR_NM (a tare or a mass known no better).
    static_se = max(b.sigma_torque / math.sqrt(STATIC_S * 1000.0), STATIC_FLOOR_NM / DETECTABLE)
    return [
        {"experiment": "known_added_inertia",
         "change": f"add a known {dI:.2f} kg·m² at the load (another flywheel stage, or the "
                   "servo's emulated inertia) and record again",
         "why": "an inertia error keeps its kg·m² and so shrinks as a share; a torque gain "
                "keeps its share",
         "added_kgm2": dI, "predicted_difference_deg": rms, "noise_floor_deg": noise,
         "detectable": rms >= DETECTABLE * noise},
        {"experiment": "known_static_torque",
         "change": f"hang {HANGING_MASS_KG:.0f} kg from the pedal of the locked, horizontal "
                   f"crank ({tau:.1f} N·m at {paper.CRANK_LENGTH_M} m)",
         "why": "checks the dynamometers' gain directly",
         "predicted_reading_Nm": {plant: tau, sensor: g * tau},
         "torque_Nm": tau, "seconds": STATIC_S,
         "predicted_difference_Nm": abs(g - 1) * tau, "reading_se_Nm": static_se,
         "detectable": abs(g - 1) * tau >= DETECTABLE * static_se},
    ]


def _separate_lag(final: Fit, alt: Fit, b: dd.CycleBatch, noise: float
                  ) -> list[dict[str, Any]]:
    """A delay and a low-pass part where the filter's gain falls: at a higher cadence.
    The smallest factor whose predicted difference is DETECTABLE noise floors."""
    cad = float(np.median(b.cadence))
    k, rms = 1.0, 0.0
    for k in (1.5, 2.0, 2.5):
        rms = rms_apart(final.spec, alt.spec, ridden_faster(b, k))
        if rms >= DETECTABLE * noise:
            break
    return [{"experiment": "higher_cadence",
             "change": f"record at {k * cad:.0f} rpm ({k:g}× the median cadence, "
                       f"{cad:.0f} rpm)",
             "why": "a delay keeps the torque's amplitude at every harmonic; a low-pass "
                    "cuts the higher ones, more so the faster the crank turns",
             "cadence_rpm": k * cad, "predicted_difference_deg": rms,
             "noise_floor_deg": noise, "detectable": rms >= DETECTABLE * noise}]


def _words_scale(e: str, other: str, final: Fit, alt: Fit, z: float, gain: float,
                 sep: list[dict[str, Any]], noise: float) -> str:
    s_e, s_o = scale_of(e, final.spec), scale_of(other, alt.spec)
    plant, sensor = _scale_pair(e, other)
    g_pct = 100 * ((s_o if other == sensor else s_e) - 1)
    inert, static = sep
    if inert["detectable"]:
        first = (f"{inert['change'].capitalize()}: the two predict residuals "
                 f"{inert['predicted_difference_deg']:.3f}° rms apart (noise floor "
                 f"{noise:.3f}°). Or ")
    else:
        first = (f"A known inertia added at the load would not separate them here (even "
                 f"{inert['added_kgm2']:.1f} kg·m² puts the two "
                 f"{inert['predicted_difference_deg']:.3f}° apart, against a noise floor "
                 f"of {noise:.3f}°). Instead, ")
    reading = static["predicted_reading_Nm"]
    return (f"But {e.replace('_', ' ')} ({100 * (s_e - 1):+.1f} %) and "
            f"{other.replace('_', ' ')} ({100 * (s_o - 1):+.1f} %) fit the held-out cycles "
            f"alike ({equal_words(z, gain)}): "
            "this recording cannot tell them apart, at any cadence or brake load. "
            f"{first}{static['change']}: it reads {reading[plant]:.1f} N·m if "
            f"the sensor is right, {reading[sensor]:.1f} N·m if it reads "
            f"{g_pct:+.1f} %.")


def _words_lag(e: str, other: str, final: Fit, alt: Fit, z: float, gain: float,
               sep: list[dict[str, Any]], noise: float) -> str:
    def said(f: Fit, name: str) -> str:
        return fx.get(name).said(f.spec)
    x = sep[0]
    how = (f"{x['change'].capitalize()}: the two predict residuals "
           f"{x['predicted_difference_deg']:.3f}° rms apart (noise floor {noise:.3f}°)."
           if x["detectable"] else
           f"Even {x['change']} would put them only {x['predicted_difference_deg']:.3f}° "
           f"apart, against a noise floor of {noise:.3f}°: a longer recording or a torque "
           "channel checked against a reference is needed.")
    return (f"But {said(final, e)} and {said(alt, other)} on the torque channel fit the "
            f"held-out cycles alike ({equal_words(z, gain)}): at these cadences the "
            f"filter's lag looks like a delay. {how}")


def confusable_alternatives(final: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                  noise: float, tried: dict[str, tuple[Fit, float, float]]
                  ) -> list[dict[str, Any]]:
    """Models that fit the held-out cycles as well as the final one: each accepted
    effect that has a confusable counterpart swapped for it, unless the counterpart is
    implausible or :func:`told_apart` from it and worse (had it been better by that
    test, :func:`prefer_counterparts` would have swapped it in).  ``tried`` holds
    each effect's counterpart as :func:`prefer_counterparts` fitted it."""
    out = []
    for a in accepted:
        e = a["name"]
        other = _counterpart(e)
        if other is None or e not in tried:
            continue
        alt, z, gain = tried[e]
        if (told_apart(z, gain) and z < 0) or not plausible_fit(other, alt, b)[0]:
            continue
        if fx.get(e).scale:
            sep = _separation(final, alt, e, b, noise)
            words = _words_scale(e, other, final, alt, z, gain, sep, noise)
        else:
            sep = _separate_lag(final, alt, b, noise)
            words = _words_lag(e, other, final, alt, z, gain, sep, noise)
        out.append({"instead_of": e, "effects": list(alt.spec.effects),
                    "params": {k: v for k, v in alt.spec.values.items() if k != "T0"},
                    "val_rms_deg": alt.val_rms_deg, "z": z,
                    "test": CONFUSABLE_TEST,
                    "separating_experiments": sep, "words": words})
    return out


def counterpart_fits(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                      fit_all: FitMany) -> dict[str, tuple[Fit, float, float]]:
    """Each accepted effect's confusable counterpart fitted in its place in ``current``,
    with the paired gain and z against it (for :func:`confusable_alternatives`)."""
    tried: dict[str, tuple[Fit, float, float]] = {}
    for a in accepted:
        other = _counterpart(a["name"])
        if other is not None and other not in current.spec.effects:
            alt = fit_all([current.spec.swap(a["name"], other)], b)[0]
            g, z = paired_gain(current.val_mse_per_cycle, alt.val_mse_per_cycle)
            tried[a["name"]] = (alt, z, g)
    return tried


def prefer_counterparts(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                         fit_all: FitMany, steps: list[dict[str, Any]]
                         ) -> tuple[Fit, list[dict[str, Any]],
                                    dict[str, tuple[Fit, float, float]], Fit | None]:
    """Each accepted effect with a confusable counterpart (``Effect.confusable``) against
    that counterpart in its place: where the counterpart fits the held-out cycles
    significantly better (paired z ≥ MIN_Z) and is plausible, it replaces the effect
    (the search may have met only one of the two, or met the other before an effect
    that tells them apart was in the model).  Also returns, per kept effect, its
    counterpart's fit and paired z (for :func:`confusable_alternatives`), and the model's
    final debiasing (:func:`final_debias`) when no effect was swapped.

    The counterparts' fits against the model as it came and that debiasing are
    independent of each other, so they are made together (``fit_all.each``); after a
    swap, the rest are fitted against the model as it then is."""
    start = current
    pairs = [(a["name"], other) for a in accepted
             if (other := _counterpart(a["name"])) is not None
             and other not in start.spec.effects]
    done = fit_all.each([*(functools.partial(fit_one, start.spec.swap(e, o), b)
                           for e, o in pairs),
                         functools.partial(final_debias, start, b)])
    ahead = dict(zip(pairs, done, strict=False))
    tried: dict[str, tuple[Fit, float, float]] = {}
    for a in list(accepted):
        e = a["name"]
        other = _counterpart(e)
        if other is None or other in current.spec.effects:
            continue
        alt = ahead[(e, other)] if current is start else \
            fit_all([current.spec.swap(e, other)], b)[0]
        gain, z = paired_gain(current.val_mse_per_cycle, alt.val_mse_per_cycle)
        ok, _why = plausible_fit(other, alt, b)
        if z >= MIN_Z and gain >= SWAP_GAIN and ok:
            steps.append({"swapped": e, "for": other, "z": z,
                          "relative_improvement": 1.0 - math.exp(-gain)})
            current = alt
            a.update(name=other, rival=None)
        else:
            tried[e] = (alt, z, gain)
    if any("swapped" in st for st in steps):
        # The counterparts tried before a swap were fitted beside the old model: again.
        tried = counterpart_fits(current, accepted, b, fit_all)
    for a in accepted:
        a["fit"] = current
    return current, accepted, tried, done[-1] if current is start else None
