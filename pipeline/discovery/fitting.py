"""Fitting one model to a cycle batch and scoring it on held-out cycles: the fit, its
standard errors, and the paired per-cycle test every claim is judged by."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np
from scipy.optimize import least_squares, minimize_scalar
from scipy.stats import rankdata

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.models import (
    Param,
    Spec,
    mismatch,
    noise_response,
    remove_initial_conditions,
    simulate_angle,
)

DEG = 180.0 / math.pi
NOISE_RATIO = 1.35        # validation rms within this factor of the noise floor = explained
LINE_SHARE = 0.25         # a non-synchronous line this share of the floor (rms) counts
MIN_IMPROVEMENT = 0.20    # geometric-mean reduction of per-cycle validation mean-square error
MIN_Z = 3.0               # paired per-cycle test
EQUAL_Z = 2.0             # two models whose paired per-cycle test is below this are equal,
EQUAL_GAIN = 0.02         # ... or whose per-cycle errors differ by less than 2 % (the paired
                          # z of two identical models is noise of the optimiser: 1e-10 apart
                          # and z 2.2 was seen)
SWAP_GAIN = 0.05          # a counterpart replaces an effect only if it is 5 % better too
MAX_SCALE = 0.25          # an inertia or torque gain further off than this is a stand-in
DETECTABLE = 3.0          # a predicted difference this many noise floors is detectable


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
class Trial:
    """A candidate's fit scored against the model it would extend: the paired per-cycle
    gain and z on held-out cycles, the relative improvement, and whether its values are
    plausible (``why`` if not, or why it earns its place short of the 20 % cut).  A
    joint trial (two effects fitted together) names both, ``"a+b"``, in ``joint``."""

    effect: str
    fit: Fit
    gain: float
    z: float
    rel: float
    ok: bool
    why: str
    joint: tuple[str, ...] | None = None
    #: Short of the 20 % cut, it takes away the mismatch's non-synchronous line.
    line_removed: bool = False
    #: Short of the 20 % cut, it takes the mismatch from beyond the floor's bar to it.
    to_floor: bool = False

    @property
    def members(self) -> tuple[str, ...]:
        """The effects it adds: both of a joint trial's, else its own."""
        return self.joint or (self.effect,)


@dataclass
class BackedOut:
    """A candidate fitted in an accepted effect's place (passes.search.backed_out_trial):
    against the current model (``gain``, ``z``) and, alone, against the model without
    either (``own_z``, ``own_rel``)."""

    effect: str
    instead_of: str
    fit: Fit
    gain: float
    z: float
    own_z: float
    own_rel: float
    ok: bool

    def row(self) -> dict[str, Any]:
        """As a step records it."""
        return {"effect": self.effect, "instead_of": self.instead_of, "gain": self.gain,
                "z": self.z, "own_z": self.own_z, "own_rel": self.own_rel, "ok": self.ok}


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
    sub = subset_batch(b, train)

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
    ringing = fx.any_role(spec.effects, lambda e: e.spring) \
        and fx.any_role(spec.effects, lambda e: e.stepper)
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
    cov = cluster_cov(sol.jac, sol.fun, sub.mask.sum(axis=1))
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


def cluster_cov(jac: np.ndarray, r: np.ndarray, per_cycle: np.ndarray) -> np.ndarray:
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


def subset_batch(b: dd.CycleBatch, sel: np.ndarray) -> dd.CycleBatch:
    return dd.CycleBatch(t=b.t[sel], theta=b.theta[sel], phase=b.phase[sel], torque=b.torque[sel],
                         index=b.index[sel], mask=b.mask[sel], cadence=b.cadence[sel],
                         omega=b.omega[sel], k=b.k[sel], fold=b.fold[sel], dt=b.dt,
                         full_torque=b.full_torque, source=b.source,
                         speed=None if b.speed is None else b.speed[sel], cut=b.cut,
                         sigma_theta=b.sigma_theta, sigma_torque=b.sigma_torque,
                         noise_gain=b.noise_gain)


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


def ridden_faster(b: dd.CycleBatch, k: float) -> dd.CycleBatch:
    """The same revolutions ridden ``k`` times faster: the torque profile per crank angle
    kept, the clock compressed (a prediction of a recording at a higher cadence)."""
    return dataclasses.replace(b, t=b.t / k, dt=b.dt / k, omega=b.omega * k,
                               cadence=b.cadence * k,
                               speed=None if b.speed is None else b.speed * k)


def residual_difference(s1: Spec, s2: Spec, b: dd.CycleBatch) -> np.ndarray:
    """The two models' residuals' difference per cycle on batch ``b`` (rad)."""
    sim_a, bases = simulate_angle(s1, b)
    sim_b, _ = simulate_angle(s2, b)
    return remove_initial_conditions(np.where(b.mask, sim_a - sim_b, 0.0), bases, b.mask)


def rms_apart(s1: Spec, s2: Spec, b: dd.CycleBatch) -> float:
    """How far apart (rms, deg) two models put the residual on batch ``b``."""
    return rms_deg(residual_difference(s1, s2, b), b)


def equal_words(z: float, gain: float) -> str:
    if abs(z) < EQUAL_Z:
        return f"paired per-cycle test, |z| = {abs(z):.1f} < {EQUAL_Z:.0f}"
    if abs(gain) < EQUAL_GAIN:
        return (f"their per-cycle held-out errors within {100 * EQUAL_GAIN:g} % of each "
                f"other, though consistently so, |z| = {abs(z):.1f}")
    return (f"one fits {100 * abs(gain):.0f} % better, "
            f"short of the {MIN_Z:g} standard errors a claim needs (paired per-cycle "
            f"|z| = {abs(z):.1f})")


def told_apart(z: float, gain: float) -> bool:
    """Two models are told apart by the acceptance test's own standard: a paired
    per-cycle z of MIN_Z, and per-cycle errors more than EQUAL_GAIN apart.  Short of
    that, neither explanation is established over the other."""
    return abs(z) >= MIN_Z and abs(gain) >= EQUAL_GAIN


#: What ``alternatives[].test`` says of every confusable pair.
CONFUSABLE_TEST = (f"paired per-cycle held-out mean-square error: told apart only at "
                   f"|z| ≥ {MIN_Z:g} with the two more than {100 * EQUAL_GAIN:g} % apart")


#: Candidates that each moved the mismatch this far on their own are fitted in pairs
#: when none passes alone.
PAIR_Z = 2.0
