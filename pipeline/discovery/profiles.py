"""Identifiability from the models: profiles of the directions a recording barely sees.

Two quantities carry the units of everything else the model is fitted in, and the
recording may hardly constrain either:

- **the dynamometers' gain** g (measured ÷ true).  Every torque-scaled parameter (the
  brake's level, a resistance's c1 and c2, a clutch's threshold, a wheel load, and the
  stiffness K and crank inertia I_Crk that turn a torque into motion,
  :data:`models.TORQUE_SCALED`) moves with it.  Only the nominal inertia I_Eff is held
  in SI units, so a recording tells g as far as the inertia shows in it: well on a
  rigid drive or below the compliant drive's transition ω_z; hardly at all above it,
  where the spring carries the response.  There K is known in the dynamometers' units,
  K_true = K_fitted / g.
- **the inertia** I_Eff, held at its nominal value: above ω_z an inertia error of 10 %
  barely shows.

Neither comes from a table.  Each is a *profile* of the held-out error over the
quantity, every other parameter refitted at each point (profile likelihood, as pyPESTO
and Data2Dynamics compute it for ODE models; Raue et al., Bioinformatics 2009), judged
by the test every claim of the engine is judged by (:func:`fitting.told_apart`).  A
point is ruled out when the held-out cycles tell it from the best; the quantity is
*told* when the points ±:data:`NARROW` from the best are both ruled out.  A named
parameter is identified only when it moves by no more than ±NARROW over what each
profile leaves open; otherwise the report gives its range and the direction in words,
and active discovery (:mod:`pipeline.discovery.active`) designs the experiment that
tells it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

from contract import paper
from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import (
    DETECTABLE,
    EQUAL_GAIN,
    MIN_Z,
    Fit,
    FitMany,
    fit,
    paired_gain,
    told_apart,
)
from pipeline.discovery.models import TORQUE_SCALED, Spec, effect_params
from pipeline.discovery.passes.confusable import HANGING_MASS_KG, STATIC_FLOOR_NM, STATIC_S

#: The profile's points, as factors of the value fitted free.  ±2 % is the narrowest
#: interval that counts as told (:data:`NARROW`); the outer points reach MAX_SCALE.
GRID = (0.80, 0.90, 0.95, 0.98, 1.02, 1.05, 1.10, 1.25)
#: Told within ±2 %: what a calibrated dynamometer's gain is trusted to, and what a
#: known static torque gives.
NARROW = 0.02
#: Not judged here: the damping ratio has its own range (judging.damping_range).
OWN_RANGE = ("zeta",)
UNITS = {"K_Eff": "N·m/rad", "c1": "N·m·s/rad", "c2": "N·m·s²/rad²", "threshold_Nm": "N·m",
         "I_Crk": "kg·m²", "load_a_Nm": "N·m", "load_b_Nm": "N·m", "delay_s": "s",
         "cutoff_hz": "Hz", "backlash_deg": "°", "load_order": ""}
TEST = (f"profile, every other parameter refitted at each point; a point is ruled out when "
        f"the held-out cycles tell it from the best (paired |z| ≥ {MIN_Z:g} and more than "
        f"{100 * EQUAL_GAIN:g} % apart); told when the points ±{100 * NARROW:g} % from "
        "the best are both ruled out")


@dataclass(frozen=True)
class Direction:
    """One quantity profiled: the absent effect that frees it, and its parameter."""

    effect: str
    param: str
    label: str

    def nominal(self, spec: Spec) -> float:
        return 1.0 if self.param == "gain" else spec.nominal[self.param]

    def at(self, spec: Spec, v: float) -> Spec:
        """``spec`` with the quantity held at ``v``, started on its valley: a gain g
        multiplies every torque-scaled value (the model then sees τ/g)."""
        s = spec.plus(self.effect)
        if self.param == "gain":
            s = s.with_values({n: x * v for n, x in spec.values.items()
                               if n in TORQUE_SCALED})
        return s.holding({self.param: v})


def _direction(scale: str) -> Direction:
    """The profile along the scale effect of this kind (``Effect.scale``)."""
    e = fx.get(fx.with_role(lambda x: x.scale == scale)[0])
    return Direction(e.name, e.scale_param, e.direction_words)


#: The dynamometers' gain first, then the inertia: the two quantities no fit names
#: unless an effect does, along which every torque-scaled parameter can move.
GAIN = _direction("sensor")
INERTIA = _direction("plant")
DIRECTIONS = (GAIN, INERTIA)


def judged_in(spec: Spec) -> list[str]:
    """The named effects' parameters whose identification is judged here."""
    own = {p.name for e in spec.effects for p in effect_params(e, spec.nominal)}
    return [n for n in spec.values if n in own and n not in OWN_RANGE]


def applies(spec: Spec) -> bool:
    """Profiles are taken when an effect is named and no scale effect is fitted in the
    model (there the scale is free, and its confusable pair is judged by the engine; one
    held at a measured value, as active discovery holds a gain, is known)."""
    fitted = [e for e in spec.effects if fx.get(e).scale
              and not any(p.name in spec.fixed for p in effect_params(e, spec.nominal))]
    return bool(judged_in(spec)) and not fitted


def profiles(final: Fit, b: dd.CycleBatch, fit_all: FitMany,
             directions: tuple[Direction, ...] = DIRECTIONS, around_free: bool = False
             ) -> tuple[list[dict[str, Any]], dict[str, tuple[Fit, Fit]]]:
    """Each direction's profile on the final model (none where :func:`applies` is
    false, or its effect is already in the model), and per direction the two fits
    ±NARROW from the reference (what an experiment's predicted information comes
    from).  The reference is the final model, at the nominal value, or with
    ``around_free`` the fit with the quantity free (what an experiment measures it as)."""
    spec = final.spec
    dirs = tuple(d for d in directions if d.effect not in spec.effects)
    if not applies(spec) or not dirs:
        return [], {}
    refit = functools.partial
    free = fit_all.each([refit(fit, spec.plus(d.effect), b, False) for d in dirs])
    refs = [f.spec.value(d.param) if around_free else d.nominal(spec)
            for d, f in zip(dirs, free, strict=True)]
    grids = [sorted({round(v * r, 9) for r in GRID}) for v in refs]
    fits = fit_all.each([refit(fit, d.at(spec, v), b, False)
                         for d, grid in zip(dirs, grids, strict=True) for v in grid])
    out, edges = [], {}
    k = 0
    for d, f, grid in zip(dirs, free, grids, strict=True):
        at_nominal, at_free = (d.nominal(spec), final), (f.spec.value(d.param), f)
        pts = [*((at_free, at_nominal) if around_free else (at_nominal, at_free)),
               *zip(grid, fits[k:k + len(grid)], strict=True)]
        k += len(grid)
        p, near = _judge(d, pts, spec, at_free[0])
        out.append(p)
        edges[d.effect] = near
    return out, edges


def _judge(d: Direction, pts: list[tuple[float, Fit]], spec: Spec, free: float
           ) -> tuple[dict[str, Any], tuple[Fit, Fit]]:
    """The profile judged against its reference (the first point: the final model at
    the nominal, or the fit with the quantity free): a point is ruled out when the
    held-out cycles tell it from the reference and it is worse.  A point that fits
    better is kept, and flagged: it is a lead the acceptance test did not take, never a
    claim (the fit along a direction can also find another basin of a flat parameter,
    a clutch's threshold)."""
    names = judged_in(spec)
    v0, ref = pts[0]
    rows: list[dict[str, Any]] = []
    for v, f in pts:
        gain, z = paired_gain(ref.val_mse_per_cycle, f.val_mse_per_cycle)
        apart = f is not ref and told_apart(z, gain)
        rows.append({"value": v, "val_rms_deg": f.val_rms_deg, "z": z,
                     "ruled_out": apart and z < 0, "better": apart and z > 0,
                     "params": {n: f.spec.value(n) for n in names}})
    rows.sort(key=lambda r: r["value"])
    lo = max((r["value"] for r in rows if r["ruled_out"] and r["value"] < v0), default=None)
    hi = min((r["value"] for r in rows if r["ruled_out"] and r["value"] > v0), default=None)
    told = (lo is not None and hi is not None and lo >= v0 * (1 - NARROW) * (1 - 1e-6)
            and hi <= v0 * (1 + NARROW) * (1 + 1e-6))
    inside = [r for r in rows if not r["ruled_out"]]
    ranges = {n: [min(r["params"][n] for r in inside), max(r["params"][n] for r in inside)]
              for n in names}
    edge = (_fit_at(pts, round(v0 * (1 - NARROW), 9)), _fit_at(pts, round(v0 * (1 + NARROW), 9)))
    return ({"effect": d.effect, "param": d.param, "of": d.label,
             "nominal": d.nominal(spec), "reference": v0,
             "free": free,
             "interval": [lo, hi], "told": told,
             "better_than_reference": [r["value"] for r in rows if r["better"]],
             "ranges": ranges, "profile": rows, "test": TEST}, edge)


def _fit_at(pts: list[tuple[float, Fit]], v: float) -> Fit:
    return min(pts, key=lambda p: abs(p[0] - v))[1]


def open_in(p: dict[str, Any], name: str) -> bool:
    """Whether ``name`` moves by more than ±NARROW over what profile ``p`` leaves open
    (or the profile reaches its grid's end without ruling a side out)."""
    lo, hi = p["ranges"][name]
    mid = 0.5 * (abs(lo) + abs(hi))
    if mid == 0:
        return False
    return (hi - lo) / 2 > NARROW * mid or (not p["told"] and None in p["interval"]
                                           and hi - lo > 0)


def apply(ps: list[dict[str, Any]], effects: list[dict[str, Any]], spec: Spec) -> None:
    """Each named effect with a parameter open along a profile: not identified, with
    its ranges and the words for each direction."""
    for eff in effects:
        # A parameter the engine already gives as undetermined (a flat clutch threshold)
        # is said so there.
        own = [n for n in judged_in(spec)
               if n in {q.name for q in effect_params(eff["name"], spec.nominal)}
               and n not in eff.get("undetermined", [])]
        weak = [(p, [n for n in own if open_in(p, n)]) for p in ps]
        weak = [(p, ns) for p, ns in weak if ns]
        if not weak:
            continue
        eff["identified"] = False
        eff["weak_directions"] = [p["effect"] for p, _ in weak]
        eff["profile_range"] = {n: [min(p["ranges"][n][0] for p, ns in weak if n in ns),
                                    max(p["ranges"][n][1] for p, ns in weak if n in ns)]
                                for n in {n for _, ns in weak for n in ns}}
        if any(p["effect"] == GAIN.effect for p, _ in weak):
            eff["in_torque_units"] = next(ns for p, ns in weak if p["effect"] == GAIN.effect)
        eff["evidence"] = eff["evidence"].rstrip(". ") + "".join(
            words(p, ns, spec, first=i == 0) for i, (p, ns) in enumerate(weak))


def static_check(b: dd.CycleBatch, p: dict[str, Any]) -> dict[str, Any]:
    """A known torque on the locked crank reads the gain directly; its information on
    the gain is its standard error's (the tare and the mass known to STATIC_FLOOR_NM)."""
    tau = HANGING_MASS_KG * 9.80665 * paper.CRANK_LENGTH_M
    se = max(b.sigma_torque / math.sqrt(STATIC_S * 1000.0),
             STATIC_FLOOR_NM / DETECTABLE)
    z = NARROW * p["reference"] * tau / se
    return {"experiment": "known_static_torque",
            "change": f"hang {HANGING_MASS_KG:.0f} kg from the pedal of the locked, "
                      f"horizontal crank ({tau:.1f} N·m at {paper.CRANK_LENGTH_M} m)",
            "why": "reads the dynamometers' gain directly",
            "torque_Nm": tau, "seconds": STATIC_S, "reading_se_Nm": se, "gain_se": se / tau,
            "predicted_difference_Nm": NARROW * p["reference"] * tau,
            "predicted_z": z, "information_per_min": z * z * 60.0 / STATIC_S,
            "detectable": z >= DETECTABLE}


def _ruled(p: dict[str, Any]) -> str:
    lo, hi = p["interval"]
    sym = "g" if p["param"] == "gain" else "I_Eff"
    fmt = (lambda v: f"{v:.2f}") if p["param"] == "gain" else (lambda v: f"{v:.1f} kg·m²")
    a = f"{sym} ≤ {fmt(lo)}" if lo is not None else None
    z = f"{sym} ≥ {fmt(hi)}" if hi is not None else None
    if a and z:
        return f"only {a} and {z}"
    return f"only {a or z}" if (a or z) else "nothing on the profile"


def words(p: dict[str, Any], own: list[str], spec: Spec, first: bool = True) -> str:
    said = []
    gain = p["param"] == "gain"
    for n in own:
        v = spec.value(n)
        lo, hi = p["ranges"][n]
        label = "K" if n == "K_Eff" else n
        unit = f" {UNITS.get(n, '')}".rstrip()
        if gain and n in TORQUE_SCALED:
            said.append(f"{label} {v:.4g}{unit} is in the dynamometers' torque units (with a "
                        f"gain g, {label} = {v:.4g}/g; {lo:.4g}–{hi:.4g} over the gains this "
                        "recording leaves open)")
        else:
            said.append(f"{label} {v:.4g}{unit} moves with {p['of']} ({lo:.4g}–{hi:.4g} over "
                        "what this recording leaves open)")
    unit = "" if gain else " kg·m²"
    better = p["better_than_reference"]
    off = (f"; {min(better):.4g}–{max(better):.4g}{unit} fit better, short of a claim"
           if len(better) > 1 else f"; {better[0]:.4g}{unit} fits better, short of a claim"
           if better else "")
    why = ("the inertia, the one parameter in SI units, shows too little at these cadences"
           if gain else "the inertia shows too little at these cadences")
    how = ("a known static torque reads g" if gain else
           "a cadence plateau below the transition ω_z shows the inertia")
    return (f"; {'but' if first else 'and'} {'; '.join(said)}: this recording cannot tell {p['of']} to "
            f"±{100 * NARROW:g} %, since {why}. With the rest refitted it rules out "
            f"{_ruled(p)}{off}; {how}")
