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
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np
from scipy.optimize import least_squares, minimize, minimize_scalar
from scipy.stats import rankdata

from contract import paper
from pipeline.discovery import clipping, spectrum
from pipeline.discovery import data as dd
from pipeline.discovery.describe import (
    describe_damping_range,
    describe_effect,
    describe_lag_range,
    detrended_grid,
    locate,
    summary_text,
)
from pipeline.discovery.models import (
    CONFUSABLE,
    EFFECTS,
    HINTS,
    LOAD_ORDER_HINT,
    NEEDS,
    RING_K_HINT,
    SCALE_EFFECTS,
    Param,
    Spec,
    effect_params,
    mismatch,
    noise_response,
    remove_initial_conditions,
    simulate_angle,
)
from pipeline.models import reduced_inertia
from pipeline.recording import Recording, check_torque_scale

DEG = 180.0 / math.pi
NOISE_RATIO = 1.35        # validation rms within this factor of the noise floor = explained
LINE_SHARE = 0.25         # a non-synchronous line this share of the floor (rms) counts
MIN_IMPROVEMENT = 0.20    # geometric-mean reduction of per-cycle validation mean-square error
MIN_Z = 3.0               # paired per-cycle test
EQUAL_Z = 2.0             # two models whose paired per-cycle test is below this are equal,
EQUAL_GAIN = 0.02         # ... or whose per-cycle errors differ by less than 2 % (the paired
                          # z of two identical models is noise of the optimiser: 1e-10 apart
                          # and z 2.2 was seen)
CRANK_ORDER_WIDTH = 0.05  # a load's order this near a crank harmonic is locked to the crank
SWAP_GAIN = 0.05          # a counterpart replaces an effect only if it is 5 % better too
MAX_SCALE = 0.25          # an inertia or torque gain further off than this is a stand-in
ADDED_INERTIA = (0.1, 0.25, 0.5, 1.0, 2.0)   # known inertia to add, share of nominal
DETECTABLE = 3.0          # a predicted difference this many noise floors is detectable
HANGING_MASS_KG = 10.0    # the separating static-torque check
STATIC_S = 10.0           # ... held this long
STATIC_FLOOR_NM = 0.2     # ... and trusted to no better than this


@dataclass
class Fit:
    spec: Spec
    train_rms_deg: float
    val_rms_deg: float
    val_mse_per_cycle: np.ndarray
    stderr: dict[str, float]
    at_bound: list[str]
    mism: np.ndarray = field(repr=False)
    #: This fit with its damping and delay debiased, which plausibility is judged
    #: on (:func:`judged`), if any.
    debiased: Fit | None = field(default=None, repr=False)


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


def per_cycle_mse(m: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return (m ** 2).sum(axis=1) / mask.sum(axis=1) * DEG ** 2


def noise_floor(spec: Spec, b: dd.CycleBatch) -> float:
    """rms mismatch that white measurement noise alone leaves (deg), estimated
    without any drive model and propagated through ``spec``."""
    return rms_deg(noise_response(spec, b), b)


def rms_deg(m: np.ndarray, b: dd.CycleBatch) -> float:
    """rms (deg) of a per-cycle angle array ``m`` (rad) over ``b``'s valid samples."""
    return float(np.sqrt((np.where(b.mask, m, 0.0) ** 2).sum() / b.mask.sum()) * DEG)


def incoherent(m: np.ndarray, b: dd.CycleBatch) -> float:
    """rms of the mismatch's incoherent part: adjacent revolutions' differences / √2."""
    g = dd.on_phase_grid(b, m)
    adj = np.flatnonzero(np.diff(b.k) == 1)
    if len(adj) == 0:
        return float("nan")
    d = g[adj + 1] - g[adj]
    return float(np.sqrt(np.mean(d ** 2) / 2) * DEG)


#: Parameters whose model is not smooth at a finite-difference step (the free play's
#: dead zone moves its engagement within a sample): the optimiser sees no gradient and
#: stays where it started.  After it, each is scanned on its own, the others held.
SCANNED = ("backlash_deg",)


def _scan(sol: Any, i: int, resid: Callable[[np.ndarray], np.ndarray], lo: np.ndarray,
          hi: np.ndarray) -> Any:
    """A bounded scalar search on parameter ``i`` of ``sol`` (the others held), then a
    short joint polish from there; ``sol`` unchanged unless the cost falls."""
    x0 = sol.x.copy()

    def cost(v: float) -> float:
        x = x0.copy()
        x[i] = v
        r = resid(x)
        return float(r @ r)

    # Within a factor of e either way of where the optimiser stopped (log parameters).
    a, b_ = max(lo[i], x0[i] - 1.0), min(hi[i], x0[i] + 1.0)
    res = minimize_scalar(cost, bounds=(a, b_), method="bounded",
                          options={"xatol": 0.01, "maxiter": 25})
    if not res.success or res.fun >= 2 * sol.cost * (1 - 1e-6):
        return sol
    x = x0.copy()
    x[i] = res.x
    new = least_squares(resid, x, bounds=(lo, hi), x_scale="jac", diff_step=1e-4, max_nfev=15)
    return new if new.cost < sol.cost else sol


#: Coarse starts refined for a spring beside a nonlinear stepper (see :func:`fit`).
RINGING_STARTS = 3


#: Parameters whose lower bound, 0, is a value (no damping, no lag), not a pin.
FREE_AT_ZERO = ("zeta", "c1", "c2", "delay_s")


def fit(spec: Spec, b: dd.CycleBatch, starts: bool = True) -> Fit:
    """Fit ``spec``'s parameters on the fitting cycles; score on validation."""
    params: list[Param] = spec.params()
    order = next((p for p in params if p.name == "load_order"), None)
    if order is not None and "load_a_Nm" not in spec.values:
        # A wheel load's order has a basin about 1/(revolutions) wide: from a zero
        # amplitude its first step can leave it.  Its amplitude is fitted first with
        # the order held where the spectrum put it, then everything together.
        at = spec.value("load_order") if "load_order" in spec.values else order.start[0]
        pre = fit(spec.holding({"load_order": at}), b, starts)
        spec = dataclasses.replace(pre.spec, fixed=spec.fixed)
    train = b.fold == 0
    sub = _subset(b, train)

    def unpack(x: np.ndarray) -> dict[str, float]:
        return {p.name: (math.exp(v) if p.log else v) for p, v in zip(params, x, strict=True)}

    def resid(x: np.ndarray) -> np.ndarray:
        m = mismatch(spec.with_values(unpack(x)), sub)
        return m[sub.mask] * DEG

    def pack(vals: dict[str, float]) -> np.ndarray:
        return np.array([math.log(vals[p.name]) if p.log else vals[p.name] for p in params])

    lo = np.array([math.log(p.lo) if p.log else p.lo for p in params])
    hi = np.array([math.log(p.hi) if p.log else p.hi for p in params])
    # Coarse starts over the candidates' grids (one evaluation each), then refine.
    cands: list[dict[str, float]] = [{p.name: spec.value(p.name) if p.name in spec.values
                                      else p.start[0] for p in params}]
    defaults = {p.name: p.start[0] for p in params}
    if starts:
        # Restart the earlier effects too: a parameter that absorbed another
        # effect's signature (damping for a delay) must be free to let go.
        cands.append(defaults)
        for p in params:
            for s in p.start[1:]:
                cands.append({**cands[0], p.name: s})
                cands.append({**defaults, p.name: s})
    if "T0" in cands[0] and {"c1", "c2"} & set(cands[0]):
        # Every start keeps the mean resistance of the first: a speed term started
        # from zero or from its grid with T0 where it was would load the recording's
        # mean speed by c1·ω + c2·ω² more, and behind a clutch, whose model is not
        # smooth in them, T0 and c2 do not find their way back along their valley.
        w1, w2 = float(np.mean(b.omega)), float(np.mean(b.omega ** 2))
        mean_r = cands[0]["T0"] + cands[0].get("c1", 0.0) * w1 + cands[0].get("c2", 0.0) * w2
        cands = [{**c, "T0": max(mean_r - c.get("c1", 0.0) * w1 - c.get("c2", 0.0) * w2, 0.0)}
                 for c in cands]
    coarse: list[tuple[float, np.ndarray]] = []
    for c in cands:
        x = np.clip(pack(c), lo, hi)
        r = resid(x)
        coarse.append((float(r @ r), x))
    coarse.sort(key=lambda cx: cx[0])
    # A lightly damped spring fitted behind a clutch or in free play rings from each
    # engagement: its cost has a basin per ringing phase, and the best coarse start
    # is often a stiff chain's (seed 997's compliance + freewheel refined from it to
    # K 9,400 and zeta 0.70 against 5,800 and 0.025).  The best few are refined.
    ringing = "drivetrain_compliance" in spec.effects and (
        "freewheel_decoupling" in spec.effects or "drivetrain_backlash" in spec.effects)
    sol = None
    for _, x in coarse[:RINGING_STARTS if ringing else 1]:
        s = least_squares(resid, x, bounds=(lo, hi), x_scale="jac", diff_step=1e-4,
                          max_nfev=40)
        if sol is None or s.cost < sol.cost:
            sol = s
    assert sol is not None
    for i, p in enumerate(params):
        if p.name in SCANNED:
            sol = _scan(sol, i, resid, lo, hi)
    vals = unpack(sol.x)
    final = spec.with_values(vals)
    m_all = mismatch(final, b)
    mse = per_cycle_mse(m_all, b.mask)
    cov = _cluster_cov(sol.jac, sol.fun, sub.mask.sum(axis=1))
    stderr, at_bound = {}, []
    for i, p in enumerate(params):
        sd = math.sqrt(max(cov[i, i], 0.0))
        stderr[p.name] = vals[p.name] * sd if p.log else sd
        span = hi[i] - lo[i]
        if p.name != "T0" and (sol.x[i] - lo[i] < 1e-3 * span or hi[i] - sol.x[i] < 1e-3 * span) \
                and not (p.name in FREE_AT_ZERO and sol.x[i] - lo[i] < 1e-3 * span):
            at_bound.append(p.name)
    return Fit(spec=final,
               train_rms_deg=float(np.sqrt(mse[train].mean())),
               val_rms_deg=float(np.sqrt(mse[~train].mean())),
               val_mse_per_cycle=mse[~train], stderr=stderr, at_bound=at_bound, mism=m_all)


def _cluster_cov(jac: np.ndarray, r: np.ndarray, per_cycle: np.ndarray) -> np.ndarray:
    """Parameter covariance, robust to the mismatch's correlation within a cycle: the
    sandwich with each cycle one cluster, (JᵀJ)⁻¹ (Σ_c J_cᵀ r_c r_cᵀ J_c) (JᵀJ)⁻¹ × G/(G−1).
    Samples within a revolution are far from independent, and cycles are the
    independent unit (one estimate per cycle, as the noise floor is).  ``jac`` and
    ``r`` are over the masked samples, cycle after cycle; ``per_cycle`` counts them.

    A parameter whose column is zero moved nothing at the finite-difference step (a
    clutch's threshold where no engagement changes within it): it has no standard
    error (inf), and the others' are given with it held: locally its zero column
    couples it to nothing, though along a flat valley (the threshold's, seed 1051)
    a fit from another start may move them further.  Left in, its column made the
    whole matrix singular, and no parameter beside a freewheel had a standard
    error."""
    k = jac.shape[1]
    cov = np.full((k, k), np.inf)
    live = np.flatnonzero(np.any(jac != 0.0, axis=0))
    J = jac[:, live]
    try:
        bread = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return cov
    counts = per_cycle[per_cycle > 0]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    g = np.add.reduceat(J * r[:, None], starts, axis=0)        # one score per cycle
    G = len(g)
    meat = g.T @ g * (G / max(G - 1, 1))
    cov[np.ix_(live, live)] = bread @ meat @ bread
    return cov


def _subset(b: dd.CycleBatch, sel: np.ndarray) -> dd.CycleBatch:
    return dd.CycleBatch(t=b.t[sel], theta=b.theta[sel], phase=b.phase[sel], torque=b.torque[sel],
                         index=b.index[sel], mask=b.mask[sel], cadence=b.cadence[sel],
                         omega=b.omega[sel], k=b.k[sel], fold=b.fold[sel], dt=b.dt,
                         full_torque=b.full_torque, source=b.source,
                         speed=None if b.speed is None else b.speed[sel], cut=b.cut,
                         sigma_theta=b.sigma_theta, sigma_torque=b.sigma_torque,
                         noise_gain=b.noise_gain)


def torque_balance(b: dd.CycleBatch, I_Eff: float) -> np.ndarray:
    """Each cycle's measured resistance: mean(T_c) − I_Eff·(mean angular acceleration)."""
    n = b.mask.sum(axis=1)
    mean_t = (b.torque * b.mask).sum(axis=1) / n
    assert b.speed is not None
    last = b.speed[np.arange(b.n), n - 1]
    T = b.t[np.arange(b.n), n - 1]
    return mean_t - I_Eff * (last - b.speed[:, 0]) / T


#: Backlash is tried only on recordings whose (smoothed) crank torque is negative for
#: at least this share of the samples.
REVERSAL_MIN_SHARE = 0.02


def _balance_agrees(f: Fit, b: dd.CycleBatch) -> tuple[bool, str]:
    """The signature of speed-dependent resistance: the cycle-mean torque
    balance drifts with cadence as the fitted curve says.  Content locked to
    crank angle can mimic it in the simulation fit, but not in the balance."""
    bal = torque_balance(b, f.spec.I_Eff)
    w = b.omega
    X = np.column_stack([np.ones_like(w), w * w])
    coef, *_ = np.linalg.lstsq(X, bal, rcond=None)
    resid = bal - X @ coef
    se_slope = float(np.sqrt(resid @ resid / max(len(w) - 2, 1) /
                             max(((w * w - (w * w).mean()) ** 2).sum(), 1e-12)))
    span = float(w.max() ** 2 - w.min() ** 2)
    model = f.spec.resistance(np.array([w.min(), w.max()]))
    d_model = float(model[1] - model[0])
    d_bal = float(coef[1]) * span
    if abs(d_model - d_bal) > 0.5 * abs(d_model) + 3 * se_slope * span:
        return False, (f"the cycle-mean torque balance changes by {d_bal:.2f} N·m over the "
                       f"cadence range, the fitted curve by {d_model:.2f} N·m")
    return True, ""


def _plausible(effect: str, f: Fit, b: dd.CycleBatch, own: bool = False
               ) -> tuple[bool, str]:
    """Whether ``effect``'s parameters in ``f`` are physical.  A trial is judged on the
    whole model it makes (a candidate that pins an accepted effect's parameter is not
    plausible); with ``own``, only ``effect``'s own parameters count as pinned (pruning
    asks of each effect in a model, and another's pinned damping is not its fault)."""
    debiased = f.debiased is not None
    f = f.debiased or f
    v = f.spec.values
    pinned = f.at_bound
    if own:
        names = {p.name for p in effect_params(effect, f.spec.nominal)}
        pinned = [n for n in pinned if n in names]
    if pinned:
        return False, f"parameter(s) {', '.join(pinned)} pinned at a bound"
    if effect == "speed_dependent_resistance":
        ok, why = _balance_agrees(f, b)
        if not ok:
            return False, why
    if effect == "speed_dependent_resistance" and v.get("c1", 0) <= 0 and v.get("c2", 0) <= 0:
        return False, "no speed dependence"
    if effect == "sensor_delay" and v.get("delay_s", 0) < 1e-3:
        return False, ("with the damping debiased, " if debiased else "") + \
            "delay below one sample (1 ms): not resolvable"
    if effect == "sensor_lowpass" and v.get("cutoff_hz", 0) > 100:
        return False, "cut-off above 100 Hz: its lag is below a sample at the crank's harmonics"
    if effect == "periodic_load":
        order = v["load_order"]
        if abs(order - round(order)) < CRANK_ORDER_WIDTH:
            return False, (f"order {order:.2f} is a crank harmonic: content locked to the "
                           "crank, not a load turning with the wheel")
    if effect == "drivetrain_compliance":
        # The chain's mode must lie below the recording's Nyquist frequency: a spring
        # ringing above it shows in the samples only as an alias of the model's own
        # discretisation (a stiff, undamped "chain" fitted a crank-locked load at 200 Hz).
        mode_hz = math.sqrt(f.spec.K / reduced_inertia(f.spec.I_Crk, f.spec.I_Eff)) \
            / (2 * math.pi)
        nyquist_hz = 0.5 / b.dt
        if mode_hz >= nyquist_hz:
            return False, (f"the chain's mode at {mode_hz:.0f} Hz lies above the recording's "
                           f"Nyquist frequency ({nyquist_hz:.0f} Hz): not a spring its "
                           "samples can show")
    if effect == "inertia_error":
        ratio = v["I_Eff"] / f.spec.nominal["I_Eff"]
        if abs(ratio - 1) < 0.005:
            return False, "inertia within 0.5 % of nominal"
    return True, ""


def paired_gain(old: np.ndarray, new: np.ndarray) -> tuple[float, float]:
    """Mean log reduction of validation mse per cycle, and its paired z (one
    data point per cycle; scale-free, so a plateau or a single odd cycle with a
    larger mismatch does not dominate).

    The z is the paired t statistic's, or the signed-rank test's where the two agree
    in sign and that one is larger.  An effect whose evidence sits in a few cycles
    (an inertia error shows where the cadence changes) improves those by far more
    than the rest, and their spread sinks t: on seed 990 all 39 held-out cycles of
    a compliance + inertia error improved with the inertia, at t = 2.4.  The ranks
    see 39 of 39."""
    d = np.log(old) - np.log(new)
    mean = float(d.mean())
    se = float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else math.inf
    z = mean / se if se > 0 else math.inf
    zr = _signed_rank_z(d)
    if zr * z > 0 and abs(zr) > abs(z):
        z = zr
    return mean, z


def _signed_rank_z(d: np.ndarray) -> float:
    """Wilcoxon's signed-rank statistic of ``d`` as a normal z (0 under six pairs)."""
    d = d[d != 0]
    n = len(d)
    if n < 6:
        return 0.0
    ranks = rankdata(np.abs(d))
    w = float(ranks[d > 0].sum())
    return (w - n * (n + 1) / 4) / math.sqrt(n * (n + 1) * (2 * n + 1) / 24)


_T = TypeVar("_T")


#: Fits candidate models on one batch, each as :func:`judged_fit`, and runs other
#: independent pieces of work (:meth:`each`): the caller may run them in parallel
#: (``discovery_service.parallel.fit_in_processes``); by default one after another.  Either way
#: each result is the same to the last bit: the work is the same, only where it runs
#: differs.
#: With ``judge`` false and ``against`` a model's held-out errors, a fit is judged only
#: where it helps against them enough to take part in a choice (:func:`fit_to_try`).
class FitMany(Protocol):
    def __call__(self, specs: list[Spec], b: dd.CycleBatch, judge: bool = True,
                 against: np.ndarray | None = None) -> list[Fit]: ...

    def each(self, tasks: list[Callable[[], _T]]) -> list[_T]: ...


def fit_one(spec: Spec, b: dd.CycleBatch, judge: bool = True,
            against: np.ndarray | None = None) -> Fit:
    """One fit as :class:`FitMany` makes it."""
    if judge:
        return judged_fit(spec, b)
    return fit(spec, b) if against is None else fit_to_try(spec, b, against)


class _Serially:
    def __call__(self, specs: list[Spec], b: dd.CycleBatch, judge: bool = True,
                 against: np.ndarray | None = None) -> list[Fit]:
        return [fit_one(s, b, judge, against) for s in specs]

    def each(self, tasks: list[Callable[[], _T]]) -> list[_T]:
        return [t() for t in tasks]


fit_serially: FitMany = _Serially()


def _prune(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch, fit_all: FitMany,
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
            ok, why = _plausible(e, current, b, own=True)
            if not ok or z < MIN_Z or (rel < MIN_IMPROVEMENT
                                        and not _line_earns(e, f, current, b)
                                        and not _to_floor(f, _floor(f, b)[0], current, b)):
                steps.append({"pruned": e, "z_without": z, "relative_improvement": rel,
                              "note": why or "not needed once the others are in"})
                current = f
                accepted = _kept(accepted, f.spec)
                for a in accepted:
                    a["fit"] = f
                changed = True
                break
    return current, accepted


def _kept(accepted: list[dict[str, Any]], spec: Spec) -> list[dict[str, Any]]:
    """The accepted effects still in ``spec``: an effect taken out takes with it what
    sat in it (free play goes with the compliance it was play in, ``Spec.without``)."""
    return [a for a in accepted if a["name"] in spec.effects]


def _take_out(current: Fit, accepted: list[dict[str, Any]], name: str, b: dd.CycleBatch
              ) -> tuple[Fit, list[dict[str, Any]], dict[str, float]]:
    """``name`` taken out of the model: the model refitted without it, the accepted
    effects it leaves, and the parameters it had (for the report)."""
    own = {p.name for p in effect_params(name, current.spec.nominal)}
    params = {k: v for k, v in current.spec.values.items() if k in own}
    current = judged_fit(current.spec.without(name), b)
    return current, _kept(accepted, current.spec), params


def _counterpart(effect: str) -> str | None:
    return CONFUSABLE.get(effect)


def _scale_of(effect: str, spec: Spec) -> float:
    """The scale an inertia error or torque gain puts on the rigid response."""
    if effect == "inertia_error":
        return spec.value("I_Eff") / spec.nominal["I_Eff"]
    return spec.value("gain")


def _stand_in(tr: dict[str, Any], current: Fit, b: dd.CycleBatch, fit_all: FitMany,
              by_effect: dict[str, dict[str, Any]]) -> str:
    """Why a scale effect beyond ±MAX_SCALE is refused ('' if it is not): unless its
    counterpart fits the held-out cycles significantly worse, the two are the same
    signature, and neither an inertia nor a calibrated dynamometer is that far off —
    the scale is standing in for physics the library does not have."""
    e = tr["effect"]
    if e not in SCALE_EFFECTS:
        return ""
    other = _counterpart(e)
    s = _scale_of(e, tr["fit"].spec)
    if other is None or abs(s - 1) <= MAX_SCALE:
        return ""
    rival = by_effect.get(other)
    rf = rival["fit"] if rival is not None else fit_all([current.spec.plus(other)], b)[0]
    _, z = paired_gain(rf.val_mse_per_cycle, tr["fit"].val_mse_per_cycle)
    if z >= MIN_Z:
        return ""           # the counterpart cannot match: the scale has its own evidence
    return (f"{e.replace('_', ' ')} of {100 * (s - 1):+.0f} % is no better than "
            f"{other.replace('_', ' ')} ({100 * (_scale_of(other, rf.spec) - 1):+.0f} %; paired "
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
    g = _scale_of("torque_sensor_gain", final.spec if e == "torque_sensor_gain" else alt.spec)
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
         "predicted_reading_Nm": {"inertia_error": tau, "torque_sensor_gain": g * tau},
         "torque_Nm": tau, "seconds": STATIC_S,
         "predicted_difference_Nm": abs(g - 1) * tau, "reading_se_Nm": static_se,
         "detectable": abs(g - 1) * tau >= DETECTABLE * static_se},
    ]


def _faster(b: dd.CycleBatch, k: float) -> dd.CycleBatch:
    """The same revolutions ridden ``k`` times faster: the torque profile per crank angle
    kept, the clock compressed (a prediction of a recording at a higher cadence)."""
    return dataclasses.replace(b, t=b.t / k, dt=b.dt / k, omega=b.omega * k,
                               cadence=b.cadence * k,
                               speed=None if b.speed is None else b.speed * k)


def _difference(s1: Spec, s2: Spec, b: dd.CycleBatch) -> np.ndarray:
    """The two models' residuals' difference per cycle on batch ``b`` (rad)."""
    sim_a, bases = simulate_angle(s1, b)
    sim_b, _ = simulate_angle(s2, b)
    return remove_initial_conditions(np.where(b.mask, sim_a - sim_b, 0.0), bases, b.mask)


def rms_apart(s1: Spec, s2: Spec, b: dd.CycleBatch) -> float:
    """How far apart (rms, deg) two models put the residual on batch ``b``."""
    return rms_deg(_difference(s1, s2, b), b)


def _separate_lag(final: Fit, alt: Fit, b: dd.CycleBatch, noise: float
                  ) -> list[dict[str, Any]]:
    """A delay and a low-pass part where the filter's gain falls: at a higher cadence.
    The smallest factor whose predicted difference is DETECTABLE noise floors."""
    cad = float(np.median(b.cadence))
    k, rms = 1.0, 0.0
    for k in (1.5, 2.0, 2.5):
        rms = rms_apart(final.spec, alt.spec, _faster(b, k))
        if rms >= DETECTABLE * noise:
            break
    return [{"experiment": "higher_cadence",
             "change": f"record at {k * cad:.0f} rpm ({k:g}× the median cadence, "
                       f"{cad:.0f} rpm)",
             "why": "a delay keeps the torque's amplitude at every harmonic; a low-pass "
                    "cuts the higher ones, more so the faster the crank turns",
             "cadence_rpm": k * cad, "predicted_difference_deg": rms,
             "noise_floor_deg": noise, "detectable": rms >= DETECTABLE * noise}]


def _equal_words(z: float, gain: float) -> str:
    if abs(z) < EQUAL_Z:
        return f"paired per-cycle test, |z| = {abs(z):.1f} < {EQUAL_Z:.0f}"
    if abs(gain) < EQUAL_GAIN:
        return (f"their per-cycle held-out errors within {100 * EQUAL_GAIN:g} % of each "
                f"other, though consistently so, |z| = {abs(z):.1f}")
    return (f"one fits {100 * abs(gain):.0f} % better, "
            f"short of the {MIN_Z:g} standard errors a claim needs (paired per-cycle "
            f"|z| = {abs(z):.1f})")


def _told_apart(z: float, gain: float) -> bool:
    """Two models are told apart by the acceptance test's own standard: a paired
    per-cycle z of MIN_Z, and per-cycle errors more than EQUAL_GAIN apart.  Short of
    that, neither explanation is established over the other."""
    return abs(z) >= MIN_Z and abs(gain) >= EQUAL_GAIN


#: What ``alternatives[].test`` says of every confusable pair.
CONFUSABLE_TEST = (f"paired per-cycle held-out mean-square error: told apart only at "
                   f"|z| ≥ {MIN_Z:g} with the two more than {100 * EQUAL_GAIN:g} % apart")


def _words_scale(e: str, other: str, final: Fit, alt: Fit, z: float, gain: float,
                 sep: list[dict[str, Any]], noise: float) -> str:
    s_e, s_o = _scale_of(e, final.spec), _scale_of(other, alt.spec)
    g_pct = 100 * ((s_o if other == "torque_sensor_gain" else s_e) - 1)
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
            f"alike ({_equal_words(z, gain)}): "
            "this recording cannot tell them apart, at any cadence or brake load. "
            f"{first}{static['change']}: it reads {reading['inertia_error']:.1f} N·m if "
            f"the sensor is right, {reading['torque_sensor_gain']:.1f} N·m if it reads "
            f"{g_pct:+.1f} %.")


def _words_lag(e: str, other: str, final: Fit, alt: Fit, z: float, gain: float,
               sep: list[dict[str, Any]], noise: float) -> str:
    def said(f: Fit, name: str) -> str:
        if name == "sensor_delay":
            return f"a {1e3 * f.spec.value('delay_s'):.1f} ms delay"
        return f"a {f.spec.value('cutoff_hz'):.1f} Hz low-pass"
    x = sep[0]
    how = (f"{x['change'].capitalize()}: the two predict residuals "
           f"{x['predicted_difference_deg']:.3f}° rms apart (noise floor {noise:.3f}°)."
           if x["detectable"] else
           f"Even {x['change']} would put them only {x['predicted_difference_deg']:.3f}° "
           f"apart, against a noise floor of {noise:.3f}°: a longer recording or a torque "
           "channel checked against a reference is needed.")
    return (f"But {said(final, e)} and {said(alt, other)} on the torque channel fit the "
            f"held-out cycles alike ({_equal_words(z, gain)}): at these cadences the "
            f"filter's lag looks like a delay. {how}")


def _alternatives(final: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                  noise: float, tried: dict[str, tuple[Fit, float, float]]
                  ) -> list[dict[str, Any]]:
    """Models that fit the held-out cycles as well as the final one: each accepted
    effect that has a confusable counterpart swapped for it, unless the counterpart is
    implausible or :func:`_told_apart` from it and worse (had it been better by that
    test, :func:`_prefer_counterparts` would have swapped it in).  ``tried`` holds
    each effect's counterpart as :func:`_prefer_counterparts` fitted it."""
    out = []
    for a in accepted:
        e = a["name"]
        other = _counterpart(e)
        if other is None or e not in tried:
            continue
        alt, z, gain = tried[e]
        if (_told_apart(z, gain) and z < 0) or not _plausible(other, alt, b)[0]:
            continue
        if e in SCALE_EFFECTS:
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


RESISTANCE_VARIANTS = {"c1": "viscous (c1·ω)", "c2": "aerodynamic (c2·ω²)"}


def _split_resistance(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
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
    e = "speed_dependent_resistance"
    if e not in current.spec.effects:
        return current, []
    visc, aero = fit_all([current.spec.holding({"c2": 0.0}),
                          current.spec.holding({"c1": 0.0})], b, judge=False)
    g, z = paired_gain(visc.val_mse_per_cycle, aero.val_mse_per_cycle)     # > 0: aero better
    (best, kb), (other, ko) = ((aero, "c2"), (visc, "c1")) if g > 0 else \
        ((visc, "c1"), (aero, "c2"))
    g_full, z_full = paired_gain(best.val_mse_per_cycle, current.val_mse_per_cycle)
    if z_full >= MIN_Z and g_full >= EQUAL_GAIN:
        steps.append({"resistance_split": "both terms", "z_against_one_term": z_full})
        return current, []          # both terms are needed
    for a in accepted:
        a["fit"] = best
    if _told_apart(z, g):
        # One term is told from the other at the acceptance test's strength: it is the
        # model (its kind named by its zero), with nothing confusable.
        steps.append({"resistance_split": RESISTANCE_VARIANTS[kb], "z": z})
        return best, []
    steps.append({"resistance_split": "undecided", "kept": RESISTANCE_VARIANTS[kb],
                  "alternative": RESISTANCE_VARIANTS[ko], "z": z})
    sep = _separate_resistance(best, other, b, noise)
    x = sep[0]
    lo, hi = float(np.min(b.cadence)), float(np.max(b.cadence))
    how = (f"{x['change'].capitalize()}: the two predict residuals "
           f"{x['predicted_difference_deg']:.3f}° rms apart (noise floor {noise:.3f}°)."
           if x["detectable"] else
           f"Even {x['change']} would put them only {x['predicted_difference_deg']:.3f}° apart "
           f"against a noise floor of {noise:.3f}°.")
    words = (f"But a {RESISTANCE_VARIANTS[kb]} and a {RESISTANCE_VARIANTS[ko]} resistance fit "
             f"the held-out cycles alike ({_equal_words(z, g)}) over these cadences "
             f"({lo:.0f}–{hi:.0f} rpm): the resistance's curve is known there, its kind is "
             f"not. {how}")
    return best, [{"instead_of": e, "kept_variant": RESISTANCE_VARIANTS[kb],
                   "variant": RESISTANCE_VARIANTS[ko], "effects": list(other.spec.effects),
                   "params": {k: v for k, v in other.spec.values.items() if k != "T0"},
                   "val_rms_deg": other.val_rms_deg, "z": z,
                   "test": CONFUSABLE_TEST,
                   "separating_experiments": sep, "words": words}]


#: The cadences a separating resistance experiment may ask for, as factors of the
#: baseline's steady cadence (a pair is as far as its largest factor either way).
CADENCE_FACTORS = (0.6, 0.7, 0.8, 1.0, 1.25, 1.4, 1.6)
STEADY_BAND = 0.03        # a baseline cycle within ±3 % of the median cadence is steady


def _steady(b: dd.CycleBatch) -> dd.CycleBatch:
    """The baseline's cycles at its median cadence (within STEADY_BAND; at least a
    third of them, the nearest), the revolutions an experiment's steady half rides."""
    cad = float(np.median(b.cadence))
    off = np.abs(b.cadence / cad - 1.0)
    sel = off <= STEADY_BAND
    if sel.sum() < max(3, b.n // 3):
        sel = off <= np.sort(off)[max(3, b.n // 3) - 1]
    return _subset(b, np.flatnonzero(sel))


def _differences(best: Spec, other: Spec, b: dd.CycleBatch) -> tuple[np.ndarray, np.ndarray]:
    """The two models' residual difference on ``b`` (deg, valid samples) and how it
    moves per N·m more of the other's T_Eff (the level any recording refits)."""
    d0 = _difference(best, other, b)[b.mask] * DEG
    d1 = _difference(best, other.with_values({"T0": other.value("T0") + 1.0}), b)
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
    revolutions, the clock scaled as :func:`_faster`), the level refitted on both
    halves together, and the pair chosen that asks the rider to go least far from
    the baseline's cadence for a difference of DETECTABLE noise floors (the largest
    difference among pairs as far)."""
    steady = _steady(b)
    cad = float(np.median(steady.cadence))
    diffs = {k: _differences(best.spec, other.spec, _faster(steady, k))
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


#: Damping ratios the bias-compensated cost is first evaluated at (debias_damping).
ZETA_GRID = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.45, 0.7)


#: The coarse grid the joint (ζ, lag) choice starts from: ζ, and the fitted lag scaled.
DEBIAS_ZETA_STARTS = (0.01, 0.1, 0.5)
DEBIAS_LAG_SCALES = (1.0, 0.5)


def _noise_share(spec: Spec, b: dd.CycleBatch) -> np.ndarray:
    """The part of each cycle's squared mismatch that the smoothed torque's noise alone
    is expected to leave through this model (two draws of :func:`noise_response`),
    which the bias-compensated cost subtracts (:func:`debias_damping`)."""
    return np.asarray(sum((np.where(b.mask, noise_response(spec, b, seed=s, angle=False),
                                    0.0) ** 2).sum(axis=1) for s in (1, 2)) / 2)


#: The scales damping and a lag are searched on (debias_damping, damping_range): ζ,
#: ln(cut-off / Hz) and the delay in ms, steps of one size in each.
DEBIAS_TO_X: dict[str, Callable[[float], float]] = {
    "zeta": float, "cutoff_hz": math.log, "delay_s": lambda v: 1e3 * v}
DEBIAS_OF_X: dict[str, Callable[[float], float]] = {
    "zeta": float, "cutoff_hz": math.exp, "delay_s": lambda v: 1e-3 * v}

#: Spacing in ζ of the noise's share interpolated in a joint choice (debias_damping).
ZETA_KNOT = 0.0025


def debias_damping(f: Fit, b: dd.CycleBatch, every: bool = True,
                   start: Spec | None = None) -> Fit:
    """The drivetrain's damping without the errors-in-variables bias.

    The measured torque drives the model, noise and all.  The noise never acted
    on the crank, but in simulation it excites the drivetrain's mode, and least
    squares against the recorded angle damps the mode to suppress it: ζ came out
    1.2–4× too high, worse with more noise.  Discovery therefore drives every model
    with the Wiener-smoothed torque (:func:`data.wiener_smoothed`), which keeps the
    torque's content and drops most of the noise.  What the smoother lets through
    still biases ζ, so after selection ζ is chosen again with the expected part of
    the cost that this noise alone contributes, Σ r(ζ)² with r the model's response
    to it (two draws through the smoother's gain), subtracted (bias-compensated
    least squares), with a torque-channel lag's parameter beside it.  K, T_Eff and
    the rest stay as fitted.  On every cycle, or with ``every`` false on the
    training fold only (a candidate's fit, which the held-out fold then judges).
    ``start`` gives the values a joint choice starts from (an earlier debiased
    choice), instead of the best of a coarse grid."""

    if "drivetrain_compliance" not in f.spec.effects or b.sigma_torque <= 0:
        return f
    train = b.fold == 0
    # The final model's on every cycle: the compensated cost is a difference of two
    # noisy sums, flat near its minimum.  On seed 42 at 2 N·m the training fold's put
    # ζ at 0.014, the held-out fold's at 0.08 and both folds' at 0.07 (true 0.087).
    # One to three parameters chosen on hundreds of cycles leave the held-out error
    # honest.
    sub = b if every else _subset(b, train)

    # A lag in the torque channel trades against the damping (a delay's or a
    # low-pass's phase, and ζ's, shape the response near the chain's mode): they are
    # chosen again together.  A low-pass's cut-off is searched on a log scale.
    params = {p.name: p for e in f.spec.effects for p in effect_params(e, f.spec.nominal)}
    lags = [n for n in ("cutoff_hz", "delay_s") if n in params]
    names = ["zeta", *lags]
    to_x, of_x = DEBIAS_TO_X, DEBIAS_OF_X
    lo, hi = (np.array([to_x[n](getattr(params[n], end)) for n in names])
              for end in ("lo", "hi"))

    def vals(x: np.ndarray) -> dict[str, float]:
        return {n: float(of_x[n](v)) for n, v in zip(names, x, strict=True)}

    # Without a low-pass the noise's share depends on ζ alone (not on a delay, T_Eff
    # or the rest, which stay put): it is interpolated between knots ZETA_KNOT apart,
    # each computed once.  The share is about 70 % of an evaluation's cost.
    knots: dict[int, float] = {}

    def share(sp: Spec) -> float:
        if "sensor_lowpass" in sp.effects:
            return float(_noise_share(sp, sub).sum())
        z = sp.value("zeta") / ZETA_KNOT
        i = math.floor(z)
        for k in (i, i + 1):
            if k not in knots:
                knots[k] = float(_noise_share(sp.with_values({"zeta": k * ZETA_KNOT}),
                                              sub).sum())
        return knots[i] + (z - i) * (knots[i + 1] - knots[i])

    def cost(x: np.ndarray) -> float:
        sp = f.spec.with_values(vals(x))
        return float((mismatch(sp, sub)[sub.mask] ** 2).sum()) - share(sp)

    if len(names) == 1:
        # The cost can have more than one minimum in ζ (a chain ringing behind a clutch:
        # seed 997's had one at the fitted 0.027 and another at the 0.7 bound, which a
        # search over the whole range found): a grid, then the bracket about its best.
        grid = sorted({*ZETA_GRID, f.spec.value("zeta")})
        costs = [cost(np.array([z])) for z in grid]
        i = int(np.argmin(costs))
        res = minimize_scalar(lambda z: cost(np.array([z])),
                              bounds=(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]),
                              method="bounded", options={"xatol": 1e-3})
        best = np.array([float(res.x) if res.fun <= costs[i] else grid[i]])
    else:
        # Nelder–Mead from a simplex of one step in each: the cost's valley runs along
        # the lag–damping trade, which Powell's line searches along the axes followed
        # in about 1,000 evaluations on seed 42 at 2 N·m, this in about 60.
        # From the best of a coarse grid along the trade (a lower ζ wants less lag): from
        # the fitted point, a 26.6 Hz low-pass beside an undamped chain (seed 1011,
        # fitted at ζ 0.7 and 13 Hz) went to a second minimum at ζ 0.64.
        fitted = {n: f.spec.value(n) for n in names}
        grid2 = [fitted] + [{"zeta": z, **{n: fitted[n] * k if n == "delay_s" else
                                           fitted[n] / k for n in lags}}
                            for z in DEBIAS_ZETA_STARTS for k in DEBIAS_LAG_SCALES]
        if start is not None:
            grid2 = [{n: start.value(n) for n in names}]
        xs = [np.clip(np.array([to_x[n](g[n]) for n in names]), lo, hi) for g in grid2]
        x0 = min(xs, key=cost) if len(xs) > 1 else xs[0]
        step = {"zeta": 0.05, "cutoff_hz": 0.3, "delay_s": 1.0}
        simplex = [x0, *(np.where(np.arange(len(names)) == i,
                                  x0 + (step[n] if x0[i] + step[n] <= hi[i] else -step[n]), x0)
                         for i, n in enumerate(names))]
        best = minimize(cost, x0, method="Nelder-Mead", bounds=list(zip(lo, hi, strict=True)),
                        options={"xatol": 5e-3, "fatol": 1e-5 * abs(cost(x0)),
                                 "initial_simplex": np.array(simplex)}).x
    spec = f.spec.with_values(vals(best))
    m_all = mismatch(spec, b)
    mse = per_cycle_mse(m_all, b.mask)
    # What pins now: the chosen parameters at their bounds, the rest as fitted.
    pinned = [n for n in f.at_bound if n not in names] + [
        n for n, x, a, z in zip(names, best, lo, hi, strict=True)
        if min(x - a, z - x) <= 1e-3 * (z - a)
        and not (n in FREE_AT_ZERO and x - a <= 1e-3 * (z - a))]
    return Fit(spec=spec, train_rms_deg=float(np.sqrt(mse[train].mean())),
               val_rms_deg=float(np.sqrt(mse[~train].mean())), val_mse_per_cycle=mse[~train],
               stderr=f.stderr, at_bound=pinned, mism=m_all)


#: An accepted effect's parameter at its bound where the effect is no effect: a rigid
#: chain (on a rigid nominal drive), no delay, a low-pass above the crank's harmonics.
ABSENT_AT = {"drivetrain_compliance": ("K_Eff", "upper"), "sensor_delay": ("delay_s", "lower"),
             "sensor_lowpass": ("cutoff_hz", "upper")}
#: The torque channel's lags.
LAGS = ("sensor_delay", "sensor_lowpass")


def no_effect_at(effect: str, nominal: dict[str, float]) -> tuple[str, float]:
    """The parameter of ``effect`` and its value where it is no effect (:data:`ABSENT_AT`)."""
    name, end = ABSENT_AT[effect]
    p = next(q for q in effect_params(effect, nominal) if q.name == name)
    return name, p.hi if end == "upper" else p.lo


#: How far the damping ratio may be from every value the recording cannot reject for
#: it to be reported as determined (the accuracy asked of it).
ZETA_DETERMINED = 0.05
#: The damping ratios damping_range walks through, outward from the fitted one.
ZETA_WALK = (0.0, 0.01, 0.03, 0.06, 0.1, 0.15, 0.2, 0.3, 0.45, 0.7)
#: How far a lag's best value moves from one point of the walk to the next, at most
#: (searched as debias_damping does: ms of delay, ln of a cut-off).
LAG_STEP = {"delay_s": 4.0, "cutoff_hz": 0.6}


def damping_range(f: Fit, b: dd.CycleBatch, run: FitMany = fit_serially
                  ) -> dict[str, Any] | None:
    """The damping ratios this recording cannot tell from the fitted one, on the
    bias-compensated cost that chose it (:func:`debias_damping`), with a torque
    channel's lag chosen again at each: the ζ of :data:`ZETA_WALK` whose per-cycle
    compensated cost is not worse than the fit's by the paired test at z ≥
    :data:`MIN_Z`, walked outward from the fit until one is.  Below the chain's mode
    a lower damping with a longer lag shapes the response nearly as a higher one
    with a shorter lag does, and with torque noise the cost is flat along that
    trade.  ``None`` without a compliance or without torque noise.  The walks down and
    up are independent (``run.each``)."""
    if "drivetrain_compliance" not in f.spec.effects or b.sigma_torque <= 0:
        return None
    lag = next((n for n in ("delay_s", "cutoff_hz") if n in f.spec.values), None)
    params = {p.name: p for e in f.spec.effects for p in effect_params(e, f.spec.nominal)}
    to_x, of_x = DEBIAS_TO_X, DEBIAS_OF_X

    def per_cycle(sp: Spec, share: np.ndarray | None = None) -> np.ndarray:
        m2 = (np.where(b.mask, mismatch(sp, b), 0.0) ** 2).sum(axis=1)
        return np.asarray(m2 - (share if share is not None else _noise_share(sp, b)))

    z0 = f.spec.value("zeta")
    best = per_cycle(f.spec)

    def at(z: float, x0: float | None) -> tuple[np.ndarray, float | None]:
        sp = f.spec.with_values({"zeta": z})
        if lag is None or x0 is None:
            return per_cycle(sp), None
        # A delay leaves the noise's share where it is; a low-pass does not.
        share = _noise_share(sp, b) if lag == "delay_s" else None
        lo_x, hi_x = to_x[lag](params[lag].lo), to_x[lag](params[lag].hi)
        seen: dict[float, np.ndarray] = {}

        def total(x: float) -> float:
            seen[x] = per_cycle(sp.with_values({lag: of_x[lag](x)}), share)
            return float(seen[x].sum())

        res = minimize_scalar(total, bounds=(max(x0 - LAG_STEP[lag], lo_x),
                                             min(x0 + LAG_STEP[lag], hi_x)),
                              method="bounded", options={"xatol": 0.05 * LAG_STEP[lag]})
        x = float(res.x)
        return (seen[x] if x in seen else per_cycle(sp.with_values({lag: of_x[lag](x)}),
                                                    share)), x

    def walk(zs: list[float]) -> list[tuple[float, float | None]]:
        x = to_x[lag](f.spec.value(lag)) if lag is not None else None
        out: list[tuple[float, float | None]] = []
        for z in zs:
            c, x = at(z, x)
            d = c - best
            se = float(d.std(ddof=1)) * math.sqrt(len(d))
            if se > 0 and float(d.sum()) / se >= MIN_Z:
                break
            out.append((z, of_x[lag](x) if lag is not None and x is not None else None))
        return out

    walks = (sorted((z for z in ZETA_WALK if z < z0), reverse=True),
             sorted(z for z in ZETA_WALK if z > z0))
    inside: list[tuple[float, float | None]] = [(z0, f.spec.value(lag) if lag else None)]
    for part in run.each([functools.partial(walk, zs) for zs in walks]):
        inside += part
    zs = [float(z) for z, _ in inside]
    lags = [float(v) for _, v in inside if v is not None]
    return {"range": [min(zs), max(zs)], "beside": lag,
            "lag_range": [min(lags), max(lags)] if lags else None,
            "determined": bool(z0 - min(zs) <= ZETA_DETERMINED
                               and max(zs) - z0 <= ZETA_DETERMINED)}


def judged(f: Fit, b: dd.CycleBatch) -> Fit:
    """``f`` with its debiased self beside it (:attr:`Fit.debiased`) when it is a
    compliance beside a sensor delay on a recording with torque noise: damping and
    delay chosen again on the training fold (:func:`debias_damping`).  Its
    plausibility is judged on that (:func:`_plausible`); its held-out error, which
    every comparison weighs, stays the least-squares fit's.

    Least squares with a noisy torque as input damps the chain's mode, and a lag
    lets it damp more: its phase stands in for what the extra damping takes from
    the response near the mode.  On seed 42 at 2 N·m a delay-free chain was fitted
    with ζ 0.64 (true 0.087) and a 6.6 ms delay, which cut the held-out mean square
    by 25 % at z 10.7; debiased, the delay went to 0.  On seed 1011 a true 13 ms
    delay pinned ζ at 0.7 and was refused for it; debiased, ζ was 0.03 (true 0.014).
    The held-out error stays least squares' because every other fit's is: a
    debiased fit weighed against least-squares ones lost a true 3.8 ms delay to the
    20 % bar (seed 1010).

    Not a low-pass: on seed 1011 at 2 N·m the compensated cost itself put a
    26.6 Hz low-pass beside an undamped chain at ζ 0.64 and 13 Hz, on both folds."""
    if f.debiased is None and b.sigma_torque > 0 \
            and {"drivetrain_compliance", "sensor_delay"} <= set(f.spec.effects):
        return dataclasses.replace(f, debiased=debias_damping(f, b, every=False))
    return f


def judged_fit(spec: Spec, b: dd.CycleBatch) -> Fit:
    """:func:`fit`, as :func:`judged`: what every :data:`FitMany` returns."""
    return judged(fit(spec, b), b)


def fit_to_try(spec: Spec, b: dd.CycleBatch, against: np.ndarray) -> Fit:
    """:func:`fit`, judged as :func:`_trial` would judge it against a model with
    held-out errors ``against``: done where the fit is made (a worker, beside the
    step's other candidates), not after all of them, one after another."""
    f = fit(spec, b)
    return judged(f, b) if paired_gain(against, f.val_mse_per_cycle)[1] >= PAIR_Z else f


def _final_debias(current: Fit, b: dd.CycleBatch) -> Fit:
    """:func:`debias_damping` on every cycle, from the candidate's own debiased choice."""
    return debias_damping(current, b, start=current.debiased.spec
                          if current.debiased is not None else None)


def _debiased(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
              steps: list[dict[str, Any]], done: Fit | None = None
              ) -> tuple[Fit, list[dict[str, Any]]]:
    """The final model's damping debiased (:func:`_final_debias`; ``done`` when it
    was already made, beside the counterparts' fits); a lag that the debiased
    choice takes to no lag is taken out."""
    current = done if done is not None else _final_debias(current, b)
    for lag in LAGS:
        name, free = no_effect_at(lag, current.spec.nominal)
        if lag in current.spec.effects and "drivetrain_compliance" in current.spec.effects \
                and math.isclose(current.spec.value(name), free, rel_tol=1e-3, abs_tol=1e-6):
            steps.append({"pruned": lag, "note": f"with the damping debiased, its {name} "
                                                 f"went to {free:g}: no lag"})
            current, accepted, _ = _take_out(current, accepted, lag, b)
            current = debias_damping(current, b)
    for a in accepted:
        a["fit"] = current
    return current, accepted


def _trial(e: str, f: Fit, current: Fit, b: dd.CycleBatch) -> dict[str, Any]:
    """A candidate's score against the current model: paired z, relative improvement,
    plausibility.  ``f`` is judged (:func:`judged`) here if it was not and it helped
    enough to take part in any choice (z ≥ :data:`PAIR_Z`, the least that any asks):
    debiasing a compliance beside a delay is most of a step's cost, and a candidate
    that moved nothing is not accepted, paired or relieved whatever its damping."""
    gain, z = paired_gain(current.val_mse_per_cycle, f.val_mse_per_cycle)
    rel = 1.0 - math.exp(-gain)   # geometric-mean reduction of per-cycle mse
    if z >= PAIR_Z:
        f = judged(f, b)
    ok, why = _plausible(e, f, b)
    return {"effect": e, "fit": f, "gain": gain, "z": z, "rel": rel, "ok": ok, "why": why}


#: An effect whose fit pins a parameter at a bound is refitted together with these:
#: the effect whose signature the pinned parameter is absorbing (a compliance's
#: damping takes up a torque channel's lag, and pins at its largest ζ).
RELIEF = {"drivetrain_compliance": (("zeta",), ("sensor_delay", "sensor_lowpass"))}


def _relieved(trials: list[dict[str, Any]], current: Fit, cand: list[str], b: dd.CycleBatch,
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
            jt = _trial(e, jf, current, b)
            ok_r, why_r = _plausible(r, jf, b)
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


def _backed_out(trials: list[dict[str, Any]], current: Fit, b: dd.CycleBatch,
                fit_all: FitMany, say: Callable[[str], None]) -> dict[str, Any] | None:
    """A wrong step backed out of.  A candidate that, added, takes an accepted effect to
    where it is no effect (:data:`ABSENT_AT`) says the accepted one stood in for it (a
    stiff chain and a delay can take an inertia error and a low-pass together; beside
    them the inertia error sends the chain to rigid).  The candidate is fitted in the
    accepted effect's place; it replaces it when the swapped model fits the held-out
    cycles better with fewer parameters (held-out error with a penalty for
    parameters), or with as many by the swap's own test (:func:`_prefer_counterparts`),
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
    own = _trial(e, swapped, bare, b)
    fewer = len(swapped.spec.values) < len(current.spec.values)
    better = (gain > 0 and fewer) or (z >= MIN_Z and gain >= SWAP_GAIN
                                      and len(swapped.spec.values) == len(current.spec.values))
    ok = better and own["ok"] and own["z"] >= MIN_Z and own["rel"] >= MIN_IMPROVEMENT \
        and all(_plausible(x, swapped, b)[0] for x in swapped.spec.effects)
    return {"effect": e, "instead_of": a, "fit": swapped, "gain": gain, "z": z,
            "own_z": own["z"], "own_rel": own["rel"], "ok": ok}


#: Candidates that each moved the mismatch this far on their own are fitted in pairs
#: when none passes alone.
PAIR_Z = 2.0
PAIR_TOP = 3


def _joint_pairs(trials: list[dict[str, Any]], current: Fit, b: dd.CycleBatch,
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
        jt = _trial(x["effect"], f, current, b)
        jt.update(effect=f"{x['effect']}+{y['effect']}", joint=(x["effect"], y["effect"]))
        for member in (x, y):
            ok, why = _plausible(member["effect"], f, b)
            if ok and member["effect"] in SCALE_EFFECTS \
                    and abs(_scale_of(member["effect"], f.spec) - 1) > MAX_SCALE:
                ok, why = False, (f"{member['effect'].replace('_', ' ')} beyond "
                                  f"±{100 * MAX_SCALE:.0f} % in a pair: a stand-in")
            g, z = paired_gain(member["fit"].val_mse_per_cycle, f.val_mse_per_cycle)
            other = y if member is x else x
            if not ok:
                jt["ok"], jt["why"] = False, why
            elif z < MIN_Z or (1.0 - math.exp(-g) < MIN_IMPROVEMENT and
                               not _line_earns(other["effect"], member["fit"], f, b)):
                jt["ok"], jt["why"] = False, (
                    f"{other['effect']} does not earn its place beside {member['effect']} "
                    f"(paired z = {z:.1f})")
        if jt["ok"] and (jt["z"] < MIN_Z or jt["rel"] < MIN_IMPROVEMENT):
            jt["ok"], jt["why"] = False, "together short of the acceptance test"
        out.append(jt)
    return sorted(out, key=lambda tr: -tr["gain"])


def _candidate_row(tr: dict[str, Any]) -> dict[str, Any]:
    return {"effect": tr["effect"], "val_rms_deg": tr["fit"].val_rms_deg, "z": tr["z"],
            "relative_improvement": tr["rel"], "plausible": tr["ok"], "note": tr["why"],
            "params": {k: v for k, v in tr["fit"].spec.values.items() if k != "T0"}}


def _counterpart_fits(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                      fit_all: FitMany) -> dict[str, tuple[Fit, float, float]]:
    """Each accepted effect's confusable counterpart fitted in its place in ``current``,
    with the paired gain and z against it (for :func:`_alternatives`)."""
    tried: dict[str, tuple[Fit, float, float]] = {}
    for a in accepted:
        other = _counterpart(a["name"])
        if other is not None and other not in current.spec.effects:
            alt = fit_all([current.spec.swap(a["name"], other)], b)[0]
            g, z = paired_gain(current.val_mse_per_cycle, alt.val_mse_per_cycle)
            tried[a["name"]] = (alt, z, g)
    return tried


def _prefer_counterparts(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                         fit_all: FitMany, steps: list[dict[str, Any]]
                         ) -> tuple[Fit, list[dict[str, Any]],
                                    dict[str, tuple[Fit, float, float]], Fit | None]:
    """Each accepted effect with a confusable counterpart (models.CONFUSABLE) against
    that counterpart in its place: where the counterpart fits the held-out cycles
    significantly better (paired z ≥ MIN_Z) and is plausible, it replaces the effect
    (the search may have met only one of the two, or met the other before an effect
    that tells them apart was in the model).  Also returns, per kept effect, its
    counterpart's fit and paired z (for :func:`_alternatives`), and the model's
    final debiasing (:func:`_final_debias`) when no effect was swapped.

    The counterparts' fits against the model as it came and that debiasing are
    independent of each other, so they are made together (``fit_all.each``); after a
    swap, the rest are fitted against the model as it then is."""
    start = current
    pairs = [(a["name"], other) for a in accepted
             if (other := _counterpart(a["name"])) is not None
             and other not in start.spec.effects]
    done = fit_all.each([*(functools.partial(fit_one, start.spec.swap(e, o), b)
                           for e, o in pairs),
                         functools.partial(_final_debias, start, b)])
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
        ok, _why = _plausible(other, alt, b)
        if z >= MIN_Z and gain >= SWAP_GAIN and ok:
            steps.append({"swapped": e, "for": other, "z": z,
                          "relative_improvement": 1.0 - math.exp(-gain)})
            current = alt
            a.update(name=other, rival=None)
        else:
            tried[e] = (alt, z, gain)
    if any("swapped" in st for st in steps):
        # The counterparts tried before a swap were fitted beside the old model: again.
        tried = _counterpart_fits(current, accepted, b, fit_all)
    for a in accepted:
        a["fit"] = current
    return current, accepted, tried, done[-1] if current is start else None


FLOOR_MAX_RATIO = 2.0
#: The adjacent-revolution floor is measurement noise only while the recording's own
#: white noise (:func:`noise_floor`, through the final model) accounts for it.  Where
#: the model reproduces the recording the two agree within a factor of about 2
#: (docs/discovery.md).  Beyond this factor the mismatch changes from one revolution
#: to the next in a way the model does not follow (free play crossed on the crank's
#: own inertia at each reversal, whose timing changes with the rider's torque), and
#: nothing is "explained" against it.
FLOOR_WHITE_RATIO = 4.0


def _floor(current: Fit, b: dd.CycleBatch) -> tuple[float, dict[str, Any]]:
    """The noise floor and the mismatch's non-synchronous lines.

    The floor must not absorb structure: a line at a non-crank order (a load turning
    with the wheel) differs from one revolution to the next and would pass for noise.
    Its share of the adjacent-revolution differences is taken out, and the
    non-synchronous content is judged on its own."""
    ns = spectrum.lines(b, current.mism)
    raw_noise = incoherent(current.mism, b)
    line_ms = sum((ln["amplitude_deg"] ** 2 / 2) * (1 - math.cos(2 * math.pi * ln["order"]))
                  for ln in ns["lines"])
    noise = math.sqrt(max(raw_noise ** 2 - line_ms, 0.1 * raw_noise ** 2))
    ns["lines"] = [ln for ln in ns["lines"]
                   if ln["amplitude_deg"] / math.sqrt(2) >= LINE_SHARE * noise]
    ns["rms_deg"] = math.sqrt(sum(ln["amplitude_deg"] ** 2 / 2 for ln in ns["lines"]))
    ns["adjacent_revolution_floor_deg"] = raw_noise
    return noise, ns


def _line_earns(effect: str, without: Fit, with_: Fit, b: dd.CycleBatch) -> bool:
    """A wheel load short of the 20 % cut in held-out error still earns its place when
    the model with it leaves none of the non-synchronous lines the model without it
    has (as the explained test counts them): a load small beside the noise is shown
    by its line, and the broadband error is no measure of it."""
    return effect == "periodic_load" and bool(_floor(without, b)[1]["lines"]) \
        and not _floor(with_, b)[1]["lines"]


def _to_floor(without: Fit, floor_without: float, with_: Fit, b: dd.CycleBatch) -> bool:
    """An effect short of the 20 % cut still earns its place when the mismatch is
    small beside the noise: without it the held-out mismatch is beyond the explained
    test's bar (NOISE_RATIO times the floor), with it within, and it took at least
    half of the mean square that was above the floor (the partial-fit rule's share).
    A second effect near the floor (a 5 % gain beside a chain) can take no more than
    the 20 % that the floor leaves."""
    floor_with = _floor(with_, b)[0]
    before, after = without.val_rms_deg, with_.val_rms_deg
    excess = before ** 2 - floor_without ** 2
    return (before > NOISE_RATIO * floor_without and after <= NOISE_RATIO * floor_with
            and excess > 0 and before ** 2 - after ** 2 >= 0.5 * excess)


def _partial_fits(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                  noise: float, steps: list[dict[str, Any]]
                  ) -> tuple[Fit, list[dict[str, Any]], list[dict[str, Any]]]:
    """With the residual left unexplained, an effect is named only if it took away at
    least as much of the mismatch (in mean square) as is still left above the floor.
    One that took less is fitting a part of something the library lacks (a delay
    takes the lag-like share of an off-centre encoder's once-per-revolution error):
    it is taken out of the model and reported as a partial fit, not a finding."""
    left = current.val_rms_deg ** 2 - noise ** 2
    out: list[dict[str, Any]] = []
    for a in list(accepted):
        took = a["before_rms_deg"] ** 2 - a["step_rms_deg"] ** 2
        if took >= left:
            continue
        current, accepted, params = _take_out(current, accepted, a["name"], b)
        out.append({"effect": a["name"], "params": params,
                    "share_of_mismatch": took / (took + left),
                    "why": "took less of the mismatch than is left unexplained"})
        steps.append({"partial_fit": a["name"], "took_deg2": took, "left_deg2": left})
    for a in accepted:
        a["fit"] = current
    return current, accepted, out


#: Revolutions a recording needs for the checks that an effect is a constant and follows
#: its own prediction (:func:`_drifting`, :func:`follows_prediction`).
CHECK_MIN_CYCLES = 12

#: Parameters that are constants of a drive or its sensors: fitted on the recording's
#: first and second halves, they must agree, and fitted at each of its cadences they
#: must not scale with the cadence.
STATIONARY = ("delay_s", "cutoff_hz", "K_Eff", "I_Eff", "gain", "backlash_deg")
DRIFT_Z = 4.0        # halves this many combined standard errors apart ...
DRIFT_REL = 0.25     # ... and by this share of the larger value: not a constant
CADENCE_BINS = 4     # consecutive blocks of the recording the constants are refitted on
MIN_CADENCE_SPAN = 1.15   # their median cadences span at least this ratio, or no test
#: |d log(constant) / d log(cadence)| at least this (and DRIFT_Z standard errors from 0):
#: the "constant" follows the operating point.  A mismatch locked to the crank angle
#: fits as a delay ∝ 1/cadence (slope −1) or a low-pass cut-off ∝ cadence (+1); a real
#: time constant has slope 0.  Half way is the line.
SCALING_MIN = 0.5
#: The slope a mismatch locked to the crank angle gives a lag constant.  A slope past
#: half way to it needs only the acceptance test's MIN_Z standard errors (not DRIFT_Z):
#: the alternative is then a definite one, and a lag "constant" that is not shown
#: constant is not named (docs/discovery.md gives true ones' slopes).
LOCKED_SLOPE = {"delay_s": -1.0, "cutoff_hz": 1.0}


def _refit_part(spec: Spec, part: dd.CycleBatch) -> Fit:
    """``spec`` refitted on part of a recording, from its values, for the constancy
    checks; beside a chain and a delay, with ζ held at ``spec``'s (the final model's,
    debiased).  Least squares trades each part's noisy damping against its delay
    differently: at 2 N·m a steady 13 ms delay came out 12.7 and 19.6 ms in the two
    halves (seed 1011), and a steady 14.5 ms delay rose from 13.3 to 20.7 ms over
    four cadence blocks (1022), and was taken for a mismatch locked to the crank.
    Debiasing each part put the delay right too, at a third of a compliance +
    delay + speed case's time."""
    if part.sigma_torque > 0 and {"drivetrain_compliance", "sensor_delay"} <= set(spec.effects):
        spec = spec.holding({"zeta": spec.value("zeta")})
    return fit(spec, part, starts=False)


def _refit_on(spec: Spec, b: dd.CycleBatch, sel: np.ndarray) -> Fit:
    return _refit_part(spec, _subset(b, sel))


def cadence_scaling(spec: Spec, names: list[str], b: dd.CycleBatch,
                    run: FitMany = fit_serially) -> dict[str, dict[str, Any]]:
    """Each constant in ``names`` refitted on each of :data:`CADENCE_BINS` consecutive
    blocks of the recording (from ``spec``'s values), and its log-log slope against
    the blocks' median cadences, with a standard error widened by the blocks' scatter
    about the line (the fits' own errors are too small when neighbouring cycles share
    structure).  Consecutive blocks keep a protocol's plateaus together; cadence
    quartiles would mix the transitions between plateaus into one bin.  Empty when the
    blocks' cadences span less than :data:`MIN_CADENCE_SPAN`."""
    blocks = _cadence_blocks(b) if names else None
    if blocks is None:
        return {}
    bins, cad = blocks
    return _slopes(names, run.each([functools.partial(_refit_on, spec, b, s) for s in bins]),
                   cad)


def _cadence_blocks(b: dd.CycleBatch) -> tuple[list[np.ndarray], np.ndarray] | None:
    """:func:`cadence_scaling`'s blocks (cycle selections) and their median cadences;
    ``None`` where there are too few cycles or too narrow a span."""
    if b.n < 6 * CADENCE_BINS:
        return None
    edges = np.quantile(b.k, np.linspace(0.0, 1.0, CADENCE_BINS + 1))
    idx = np.clip(np.searchsorted(edges, b.k, side="right") - 1, 0, CADENCE_BINS - 1)
    bins = [idx == j for j in range(CADENCE_BINS)]
    if min(int(s.sum()) for s in bins) < 6:
        return None
    cad = np.array([float(np.median(b.cadence[s])) for s in bins])
    if cad.max() / cad.min() < MIN_CADENCE_SPAN:
        return None
    return bins, cad


def _slopes(names: list[str], fits: list[Fit], cad: np.ndarray) -> dict[str, dict[str, Any]]:
    """Each constant's log-log slope against the blocks' cadences (:func:`cadence_scaling`)."""
    out: dict[str, dict[str, Any]] = {}
    x = np.log(cad)
    for n in names:
        v = np.array([f.spec.values[n] for f in fits])
        se = np.array([f.stderr.get(n, math.nan) for f in fits])
        if not (np.all(v > 0) and np.all(np.isfinite(se)) and np.all(se > 0)):
            continue
        y, w = np.log(v), (v / se) ** 2
        xm, ym = np.average(x, weights=w), np.average(y, weights=w)
        sxx = float((w * (x - xm) ** 2).sum())
        slope = float((w * (x - xm) * (y - ym)).sum() / sxx)
        chi2 = float((w * (y - ym - slope * (x - xm)) ** 2).sum())
        se_slope = math.sqrt(max(1.0, chi2 / (CADENCE_BINS - 2)) / sxx)
        out[n] = {"slope": slope, "slope_se": se_slope, "values": v.tolist(),
                  "cadence_rpm": cad.tolist()}
    return out


def _scaling_z(name: str, slope: float) -> float:
    """How many standard errors from 0 a constant's cadence slope must be to count."""
    locked = LOCKED_SLOPE.get(name)
    return MIN_Z if locked is not None and slope * locked > 0 else DRIFT_Z


def _drifting(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
              steps: list[dict[str, Any]], fit_all: FitMany
              ) -> tuple[Fit, list[dict[str, Any]], list[dict[str, Any]]]:
    """Each accepted effect's constants refitted on the first and on the second half of
    the recording, and on four consecutive blocks against their cadences (from the
    final model's values).  An
    effect whose constant differs between the halves (:data:`DRIFT_Z` and
    :data:`DRIFT_REL`), or scales with cadence (:data:`SCALING_MIN`), is not the
    library's effect: a delay that grows through a recording is a clock drifting, and
    a low-pass whose cut-off follows the cadence is a mismatch locked to the crank
    angle.  It is taken out of the model and reported, not named."""
    names = [n for n in STATIONARY if n in current.spec.values]
    if not names or b.n < CHECK_MIN_CYCLES:
        return current, accepted, []
    first = b.k < np.median(b.k)
    blocks = _cadence_blocks(b)
    # The halves' refits and the blocks', all independent of one another.
    parts = [first, ~first, *(blocks[0] if blocks is not None else [])]
    fits = fit_all.each([functools.partial(_refit_on, current.spec, b, sel) for sel in parts])
    halves = fits[:2]
    scaling = _slopes(names, fits[2:], blocks[1]) if blocks is not None else {}
    out: list[dict[str, Any]] = []
    for a in list(accepted):
        own = [p.name for p in effect_params(a["name"], current.spec.nominal) if p.name in names]
        for n in own:
            v1, v2 = halves[0].spec.values[n], halves[1].spec.values[n]
            se = math.hypot(halves[0].stderr.get(n, 0.0), halves[1].stderr.get(n, 0.0))
            z = abs(v1 - v2) / se if se > 0 else math.inf
            sc = scaling.get(n)
            row: dict[str, Any] | None = None
            if z >= DRIFT_Z and abs(v1 - v2) >= DRIFT_REL * max(abs(v1), abs(v2)):
                row = {"effect": a["name"], "param": n, "against": "time", "first_half": v1,
                       "second_half": v2, "z": z,
                       "cadence_rpm": [float(np.median(b.cadence[first])),
                                       float(np.median(b.cadence[~first]))]}
            elif sc is not None and abs(sc["slope"]) >= SCALING_MIN \
                    and abs(sc["slope"]) >= _scaling_z(n, sc["slope"]) * sc["slope_se"]:
                row = {"effect": a["name"], "param": n, "against": "cadence",
                       "z": abs(sc["slope"]) / sc["slope_se"], **sc}
            if row is None:
                continue
            out.append(row)
            steps.append({"drifting": a["name"],
                          **{k: v for k, v in row.items() if k != "effect"}})
            current, accepted, _ = _take_out(current, accepted, a["name"], b)
            break
    for a in accepted:
        a["fit"] = current
    return current, accepted, out


#: An effect's share of the mismatch must follow its own prediction from one revolution
#: to the next: regressed on it (cadence taken out), the slope is 1 for the cause and 0
#: for a stand-in that took the share of a mismatch staying put while the torque varies
#: (locked to the crank angle).  One whose slope is under FOLLOW_MIN, nearer the
#: stand-in's than the cause's, is not named: the data favour the stand-in (the
#: slopes measured are in docs/discovery.md, Method).
FOLLOW_MIN = 0.5
#: The speed term's prediction changes from one revolution to the next mostly with the
#: cadence, which the test takes out, so its slope is the least certain: it is taken
#: out only when its slope is also FOLLOW_Z standard errors below 1, evidence that it
#: does not follow.
FOLLOW_Z = 3.0
WEAK_FOLLOW = ("speed_dependent_resistance",)
FOLLOW_HARMONICS = 4


def _per_revolution(b: dd.CycleBatch, m: np.ndarray) -> np.ndarray:
    """Crank harmonics 1–4 of each revolution's detrended ``m``, with what a smooth
    function of cadence (1, ω, ω²) explains across revolutions taken out."""
    g = detrended_grid(b, m)
    Hm = 2 * np.fft.rfft(g, axis=1)[:, 1:FOLLOW_HARMONICS + 1] / g.shape[1]
    w = b.omega / max(float(b.omega.mean()), 1e-9)
    Z = np.column_stack([np.ones(b.n), w, w ** 2]).astype(complex)
    coef, *_ = np.linalg.lstsq(Z, Hm, rcond=None)
    return Hm - Z @ coef


def follows_prediction(effect: str, current: Fit, b: dd.CycleBatch) -> dict[str, float] | None:
    """Slope (and standard error) of the mismatch without ``effect`` regressed, revolution
    by revolution, on what ``effect`` changes in the model's angle (the others held):
    how far the data follow the effect's own prediction.  None without variation to
    regress on."""
    if b.n < CHECK_MIN_CYCLES:
        return None
    without = mismatch(current.spec.without(effect), b)
    Y = _per_revolution(b, without)
    X = Y - _per_revolution(b, current.mism)
    den = float(np.sum(np.abs(X) ** 2))
    if den <= 0:
        return None
    slope = float(np.real(np.sum(np.conj(X) * Y)) / den)
    r = Y - slope * X
    dof = max(2 * r.size - 3 * 2 * X.shape[1] - 1, 1)
    se = math.sqrt(float(np.sum(np.abs(r) ** 2)) / dof / den)
    return {"slope": slope, "slope_se": se}


def _unfollowed_slope(effect: str, f: dict[str, float]) -> bool:
    """Whether ``effect``'s revolution-by-revolution slope ``f`` keeps it from being named
    (:data:`FOLLOW_MIN`, :data:`FOLLOW_Z`)."""
    return f["slope"] < FOLLOW_MIN and (effect not in WEAK_FOLLOW
                                        or f["slope"] <= 1 - FOLLOW_Z * f["slope_se"])


def _unfollowed(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
                steps: list[dict[str, Any]]
                ) -> tuple[Fit, list[dict[str, Any]], list[dict[str, Any]]]:
    """Effects whose share of the mismatch does not follow their own prediction from
    one revolution to the next (:func:`follows_prediction`) are taken out and reported
    as partial fits: an inertia error that took the part of a crank-locked torque error
    in phase with the torque changes with each revolution's push; the data do not."""
    out: list[dict[str, Any]] = []
    for a in list(accepted):
        f = follows_prediction(a["name"], current, b)
        # Kept with the model it was computed on: the report reuses it if that is final.
        a["follows"] = (current, f)
        if f is None or not _unfollowed_slope(a["name"], f):
            continue
        took = a["before_rms_deg"] ** 2 - a["step_rms_deg"] ** 2
        current, accepted, params = _take_out(current, accepted, a["name"], b)
        out.append({"effect": a["name"], "params": params,
                    "share_of_mismatch": None, "took_deg2": took, **f,
                    "why": (f"its share of the mismatch stays put more than it follows its "
                            f"own prediction from one revolution to the next (slope "
                            f"{f['slope']:.2f} ± {f['slope_se']:.2f}: 1 for the cause, 0 for "
                            "a mismatch locked to the crank angle): it took the part of "
                            "something that stays put while the torque varies")})
        steps.append({"unfollowed": a["name"], **f})
    for a in accepted:
        a["fit"] = current
    return current, accepted, out


#: What the final model could have missed: each of these effects it lacks is added at a
#: probe size, the others held, and the change it makes to the mismatch is scaled to the
#: size that would have cut the held-out error by MIN_IMPROVEMENT (the acceptance test's
#: bar).  ``how``: the limit scales with the size ("size": a share or a value, below which
#: it is missed) or inversely ("inverse": a cut-off or a stiffness, above which it is).
PROBES = (("inertia_error", "I_Eff", 0.10, "share"),
          ("torque_sensor_gain", "gain", 0.05, "share"),
          ("sensor_delay", "delay_s", 0.005, "size"),
          ("sensor_lowpass", "cutoff_hz", 30.0, "inverse"),
          ("drivetrain_compliance", "K_Eff", 3000.0, "inverse"))


def detection_limits(current: Fit, b: dd.CycleBatch) -> list[dict[str, Any]]:
    """For each :data:`PROBES` effect the final model lacks: the size this recording
    could not have shown.  The other parameters are held, not refitted, so a limit is
    where a miss is certain, not where detection is: the true limit lies beyond it."""
    spec = current.spec
    bar = math.sqrt(MIN_IMPROVEMENT / (1.0 - MIN_IMPROVEMENT)) * current.val_rms_deg
    out: list[dict[str, Any]] = []
    for effect, param, probe, how in PROBES:
        if effect in spec.effects or (effect == "drivetrain_compliance"
                                      and math.isfinite(spec.K)):
            continue
        if how == "share":
            base = spec.I_Eff if param == "I_Eff" else 1.0
            vals = {param: base * (1.0 + probe)}
        else:
            vals = {param: probe}
        if effect == "drivetrain_compliance":
            vals["zeta"] = 0.1
        apart = rms_deg(mismatch(spec.plus(effect).with_values(vals), b) - current.mism, b)
        if not (apart > 0 and bar > 0):
            continue
        limit = probe * bar / apart if how != "inverse" else probe * apart / bar
        out.append({"effect": effect, "param": param, "how": how, "limit": limit,
                    "probe": probe, "probe_apart_deg": apart, "bar_deg": bar,
                    "needs_cut": MIN_IMPROVEMENT})
    return out


def _refused_clipped(rec: Recording, spec: Spec, b: dd.CycleBatch, clipped: dict[str, Any],
                     warnings: list[str], t_start: float) -> Discovery:
    """A recording whose torque is clipped in too many revolutions: the nominal model
    only, nothing named, and why (clipping.py)."""
    base = fit(spec, b)
    noise, ns = _floor(base, b)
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
            b = _subset(b, np.flatnonzero(~hit))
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
    # On a compliant nominal, "drivetrain_compliance" refits its stiffness and damping:
    # a chain softer or stiffer than the nominal one moves the transition, which an
    # inertia error (with a gain) would otherwise stand in for.
    cand = list(candidates)
    if math.isinf(nominal["K_Eff"]):
        # On a rigid model a torque gain is an inertia error exactly (τ/g with I, or τ
        # with g·I): one of the two is searched, and the swap after selection fits the
        # other in its place.
        cand = [c for c in cand if c != "torque_sensor_gain"]
    say("fitting the nominal model")
    current = fit(base_spec, b)
    base = current

    steps: list[dict[str, Any]] = []
    accepted: list[dict[str, Any]] = []
    white = noise_floor(base.spec, b)
    while len(accepted) < max_effects and cand:
        trials: list[dict[str, Any]] = []
        # A first-order low-pass looks first like a delay: it is tried only in a step
        # where a delay helps (the swap after selection weighs the two against each
        # other).  It is also the costliest candidate beside a freewheel.
        first = [c for c in cand if c != "sensor_lowpass"]
        if "periodic_load" in first:
            # A load turning with the wheel shows as a line at a non-crank order: tried
            # only in a step whose mismatch has one, starting from its order.
            # Only from a line a load could have: not one beside a crank harmonic (a
            # sideband of it), where the fitted load would be refused as crank-locked.
            found = [ln for ln in spectrum.lines(b, current.mism)["lines"]
                     if abs(ln["order"] - round(ln["order"])) >= CRANK_ORDER_WIDTH]
            if found:
                # On the current model's own nominal: a fit returned from another
                # process carries a copy, not the dict this function started with.
                hint = max(found, key=lambda ln: ln["amplitude_deg"])["order"]
                current = dataclasses.replace(current, spec=dataclasses.replace(
                    current.spec, nominal={**current.spec.nominal, LOAD_ORDER_HINT: hint}))
            else:
                first.remove("periodic_load")
        if "drivetrain_compliance" in first and "freewheel_decoupling" in current.spec.effects:
            # A chain behind the clutch rings at its mode after each engagement: where the
            # mismatch rings, the compliance's stiffness starts (its basins are narrow).
            ring = spectrum.ringing_hz(b, current.mism)
            if ring is not None:
                k_ring = reduced_inertia(current.spec.I_Crk, current.spec.I_Eff) \
                    * (2 * math.pi * ring) ** 2
                current = dataclasses.replace(current, spec=dataclasses.replace(
                    current.spec, nominal={**current.spec.nominal, RING_K_HINT: k_ring}))
        for have, other in (("freewheel_decoupling", "drivetrain_backlash"),
                            ("drivetrain_backlash", "freewheel_decoupling")):
            if have in current.spec.effects and other in first:
                first.remove(other)   # a chain with free play or a one-way clutch: not both
        if "drivetrain_backlash" in first and dd.reversal_share(b) < REVERSAL_MIN_SHARE:
            # Free play shows only where the chain's torque reverses: without a reversal
            # the model is the compliant one, whatever the play.
            first.remove("drivetrain_backlash")
        say(f"testing {', '.join(first)}")
        specs = [current.spec.with_effect(e) for e in first]
        fits = fit_all(specs, b, judge=False, against=current.val_mse_per_cycle)
        for e, sp, f in zip(first, specs, fits, strict=True):
            tr = _trial(e, f, current, b)
            if len(sp.effects) > len(current.spec.effects) + 1:
                tr.update(effect="+".join(sp.effects[len(current.spec.effects):]),
                          joint=sp.effects[len(current.spec.effects):])
            trials.append(tr)
        delay = next((tr for tr in trials if tr["effect"] == "sensor_delay"), None)
        if "sensor_lowpass" in cand and delay is not None and delay["z"] >= 2.0:
            say("testing sensor_lowpass")
            lp = delay["fit"].spec.swap("sensor_delay", "sensor_lowpass")
            trials.append(_trial("sensor_lowpass", fit_all([lp], b, judge=False)[0], current,
                                 b))
        elif "sensor_lowpass" in cand and "sensor_delay" in current.spec.effects:
            # A delay already in the model may carry a low-pass's lag as well as its own
            # (their sum): the low-pass beside it, jointly refitted, takes its share back.
            say("testing sensor_lowpass beside the delay")
            lp = current.spec.with_effect("sensor_lowpass")
            trials.append(_trial("sensor_lowpass", fit_all([lp], b, judge=False)[0], current,
                                 b))
        by_effect = {tr["effect"]: tr for tr in trials}
        for tr in trials:
            if tr["ok"]:
                why = _stand_in(tr, current, b, fit_all, by_effect)
                if why:
                    tr["ok"], tr["why"] = False, why
        trials += _relieved(trials, current, cand, b, fit_all, say)
        for tr in trials:
            if tr["ok"] and tr["z"] >= MIN_Z and tr["rel"] < MIN_IMPROVEMENT \
                    and _line_earns(tr["effect"], current, tr["fit"], b):
                tr["line_removed"] = True
                tr["why"] = ("short of the 20 % cut in held-out error, but it takes away the "
                             "mismatch's non-synchronous line, its own signature")
        before_floor: float | None = None
        for tr in trials:
            if not (tr["ok"] and tr["z"] >= MIN_Z and tr["rel"] < MIN_IMPROVEMENT
                    and not tr.get("line_removed")):
                continue
            if before_floor is None:
                before_floor = _floor(current, b)[0]
            if _to_floor(current, before_floor, tr["fit"], b):
                tr["to_floor"] = True
                tr["why"] = ("short of the 20 % cut in held-out error, but it takes the "
                             "mismatch from beyond the noise floor's bar to within it, "
                             "with most of what was left above the floor")
        trials.sort(key=lambda tr: -tr["gain"])
        step = {"before_rms_deg": current.val_rms_deg,
                "incoherent_deg": incoherent(current.mism, b),
                "candidates": [_candidate_row(tr) for tr in trials]}
        steps.append(step)
        good = [tr for tr in trials if tr["ok"] and tr["z"] >= MIN_Z
                and (tr["rel"] >= MIN_IMPROVEMENT or tr.get("line_removed")
                     or tr.get("to_floor"))]
        if not good and len(accepted) + 2 <= max_effects:
            pairs = _joint_pairs(trials, current, b, fit_all, say)
            step["joint_pairs"] = [_candidate_row(tr) for tr in pairs]
            good = [tr for tr in pairs if tr["ok"]]
        if not good:
            back = _backed_out(trials, current, b, fit_all, say)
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
    current, accepted = _prune(current, accepted, b, fit_all, steps)
    n_steps = len(steps)
    current, accepted, tried, final = _prefer_counterparts(current, accepted, b, fit_all,
                                                           steps)
    if any("swapped" in st for st in steps[n_steps:]):
        # An effect accepted to stand in for the difference between the swapped-out
        # effect and its counterpart (an inertia error beside a delay that was a
        # low-pass) is pruned again against the model as it now is.
        kept = len(accepted)
        current, accepted = _prune(current, accepted, b, fit_all, steps)
        if len(accepted) < kept:
            current, accepted, tried, final = _prefer_counterparts(current, accepted, b,
                                                                   fit_all, steps)
    # After the swaps, which weigh least-squares fits against each other.
    kept = len(accepted)
    current, accepted = _debiased(current, accepted, b, steps, final)
    if len(accepted) < kept:
        tried = _counterpart_fits(current, accepted, b, fit_all)
    for a in accepted:        # parameters as in the final model
        a["fit"] = current
    current, split = _split_resistance(current, accepted, b, _floor(current, b)[0],
                                       fit_all, steps)
    current, accepted, drifting = _drifting(current, accepted, b, steps, fit_all)
    current, accepted, unfollowed = _unfollowed(current, accepted, b, steps)
    if drifting or unfollowed:
        split = [a for a in split if a["instead_of"] in {x["name"] for x in accepted}]
    noise, ns = _floor(current, b)
    # Adjacent revolutions' differences /√2 can exceed a signal's rms by √2 at most
    # (alternating revolutions), and noise makes them equal.  A floor twice the
    # held-out mismatch means a few revolutions carry structure (a coast, a slip) and
    # the floor measures them, not noise.  Then nothing is "explained".
    floor_valid = noise <= FLOOR_MAX_RATIO * current.val_rms_deg
    explained = (current.val_rms_deg <= NOISE_RATIO * noise and not ns["lines"]
                 and floor_valid and not drifting and not unfollowed)
    partial: list[dict[str, Any]] = list(unfollowed)
    if not explained:
        current, accepted, more = _partial_fits(current, accepted, b, noise, steps)
        partial += more
        if partial:
            split = [a for a in split if a["instead_of"] in {x["name"] for x in accepted}]
            noise, ns = _floor(current, b)
            explained = False
    if drifting or partial:
        # An effect was taken out: the counterparts were fitted beside it, and an
        # alternative would still carry it.
        tried = _counterpart_fits(current, accepted, b, fit_all)
    white_final = noise_floor(current.spec, b)
    beyond_noise = white_final > 0 and noise > FLOOR_WHITE_RATIO * white_final
    explained = explained and not beyond_noise
    loc_before = locate(b, base.mism, base.spec)
    loc_after = locate(b, current.mism, current.spec)
    limits = detection_limits(current, b) if explained else []
    effects = [describe_effect(a, b, noise) for a in accepted]
    for eff in effects:
        zr = damping_range(current, b, fit_all) if eff["name"] == "drivetrain_compliance" \
            else None
        if zr is not None:
            eff["damping_ratio_range"] = zr["range"]
            if not zr["determined"]:
                eff["undetermined"] = [*eff.get("undetermined", []), "damping_ratio"]
                eff["evidence"] += describe_damping_range(zr, eff["params"]["damping_ratio"])
                lag = {"delay_s": "sensor_delay", "cutoff_hz": "sensor_lowpass"}.get(
                    zr["beside"] or "")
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
    alternatives = _alternatives(current, accepted, b, noise, tried) + split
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
    # (profiles.py, a pass above this module's fitting core, hence imported here).
    from pipeline.discovery import profiles as pr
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


