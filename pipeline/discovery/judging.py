"""What each fit is judged on: whether its effects' values are physical (each effect's
own test, ``Effect.plausible``, after pinned bounds), and its damping debiased
(errors in variables), with the range of damping the recording leaves open."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import (
    FREE_AT_ZERO,
    MIN_Z,
    PAIR_Z,
    Fit,
    FitMany,
    fit,
    paired_gain,
    per_cycle_mse,
    subset_batch,
)
from pipeline.discovery.models import (
    Spec,
    effect_params,
    mismatch,
    noise_response,
)

_T = TypeVar("_T")


def spring_beside_delay(spec: Spec) -> bool:
    """A fitted spring beside a delay (a lag on the torque, not a filter on the angle):
    the model whose damping and delay least squares trades (:func:`judged`)."""
    return fx.any_role(spec.effects, lambda e: e.spring) \
        and fx.any_role(spec.effects, lambda e: e.lag is not None and not e.filters_angle)


def plausible_fit(effect: str, f: Fit, b: dd.CycleBatch, own: bool = False
               ) -> tuple[bool, str]:
    """Whether ``effect``'s parameters in ``f`` are physical.  A trial is judged on the
    whole model it makes (a candidate that pins an accepted effect's parameter is not
    plausible); with ``own``, only ``effect``'s own parameters count as pinned (pruning
    asks of each effect in a model, and another's pinned damping is not its fault)."""
    debiased = f.debiased is not None
    f = f.debiased or f
    pinned = f.at_bound
    if own:
        names = {p.name for p in effect_params(effect, f.spec.nominal)}
        pinned = [n for n in pinned if n in names]
    if pinned:
        return False, f"parameter(s) {', '.join(pinned)} pinned at a bound"
    return fx.get(effect).plausible(f, b, debiased)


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

    if not fx.any_role(f.spec.effects, lambda e: e.spring) or b.sigma_torque <= 0:
        return f
    train = b.fold == 0
    # The final model's on every cycle: the compensated cost is a difference of two
    # noisy sums, flat near its minimum.  On seed 42 at 2 N·m the training fold's put
    # ζ at 0.014, the held-out fold's at 0.08 and both folds' at 0.07 (true 0.087).
    # One to three parameters chosen on hundreds of cycles leave the held-out error
    # honest.
    sub = b if every else subset_batch(b, train)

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
        if fx.any_role(sp.effects, lambda e: e.filters_angle):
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


def no_effect_at(effect: str, nominal: dict[str, float]) -> tuple[str, float]:
    """The parameter of ``effect`` and its value where it is no effect
    (``Effect.absent_at``: a rigid chain on a rigid nominal drive, no delay, a low-pass
    above the crank's harmonics)."""
    at = fx.get(effect).absent_at
    assert at is not None, effect
    name, end = at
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
    if not fx.any_role(f.spec.effects, lambda e: e.spring) or b.sigma_torque <= 0:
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
    plausibility is judged on that (:func:`plausible_fit`); its held-out error, which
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
            and spring_beside_delay(f.spec):
        return dataclasses.replace(f, debiased=debias_damping(f, b, every=False))
    return f


def judged_fit(spec: Spec, b: dd.CycleBatch) -> Fit:
    """:func:`fit`, as :func:`judged`: what every :data:`FitMany` returns."""
    return judged(fit(spec, b), b)


def fit_to_try(spec: Spec, b: dd.CycleBatch, against: np.ndarray) -> Fit:
    """:func:`fit`, judged as :func:`trial_of` would judge it against a model with
    held-out errors ``against``: done where the fit is made (a worker, beside the
    step's other candidates), not after all of them, one after another."""
    f = fit(spec, b)
    return judged(f, b) if paired_gain(against, f.val_mse_per_cycle)[1] >= PAIR_Z else f
