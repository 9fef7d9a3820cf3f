"""Fitting calibrations (pure): the potentiometer → T_Eff curve, its inverse,
the locked-wheel drivetrain stiffness, and the steady-state torque balance.

The wizard (``ergorig calibrate``) collects the points; this module decides.

* T_Eff at a brake setting is measured as the paper did: the mean bilateral
  crank torque over whole cycles at steady cadence, corrected for any change
  in cadence — ``T_Eff = mean(T_c) − I_Eff·mean(θ̈)`` (:func:`torque_balance`).
* Candidate curve forms (:data:`pipeline.potcurve.FORMS`) are compared by
  leave-one-out error, so a form is chosen for how well it predicts a point
  it did not see, not for how well it fits; a more complex form must beat a
  simpler one by 10 % of the held-out error, and each term it adds must be
  significant (|t| ≥ 3), to be chosen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from contract.errors import CalibrationError
from pipeline import potcurve
from pipeline.cycles import Cycle

TWO_PI = 2 * math.pi


def torque_balance(t: np.ndarray, torque: np.ndarray, cycles: list[Cycle], I_Eff: float
                   ) -> tuple[float, float, float]:
    """``(T_Eff, mean cadence rpm, cadence change rpm)`` over whole cycles.

    The cadence change between the first and last cycle gives the mean
    angular acceleration that the inertia absorbed.
    """
    if len(cycles) < 2:
        raise CalibrationError("torque balance needs at least two whole cycles")
    sl = slice(cycles[0].i0, cycles[-1].i1)
    w_first = TWO_PI / cycles[0].period
    w_last = TWO_PI / cycles[-1].period
    span = (cycles[-1].t0 + cycles[-1].t1) / 2 - (cycles[0].t0 + cycles[0].t1) / 2
    alpha = (w_last - w_first) / span if span > 0 else 0.0
    T = float(np.mean(torque[sl])) - I_Eff * alpha
    cad = float(np.mean([c.cadence_rpm for c in cycles]))
    return T, cad, (w_last - w_first) * 60 / TWO_PI


@dataclass
class CurveFit:
    form: str
    coefficients: list[float]
    r2: float
    stderr_Nm: float
    validation_error_pct_fs: float      # leave-one-out rms, % of full scale
    validation_max_pct_fs: float
    n_points: int
    full_scale_Nm: float
    valid_range_V: tuple[float, float]
    residuals_Nm: list[float]
    candidates: dict[str, float] = field(default_factory=dict)   # form → LOO rms % FS


def _lstsq(form: str, V: np.ndarray, w: np.ndarray, T: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(potcurve.design(form, V, w), T, rcond=None)[0]


TERMS = {"linear": ("1", "V"), "quadratic": ("1", "V", "V2"),
         "linear+cadence2": ("1", "V", "w2"), "quadratic+cadence2": ("1", "V", "V2", "w2")}


def _t_stats(form: str, V: np.ndarray, w: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Each coefficient over its standard error (ordinary least squares)."""
    X = potcurve.design(form, V, w)
    c, *_ = np.linalg.lstsq(X, T, rcond=None)
    r = T - X @ c
    dof = max(len(T) - X.shape[1], 1)
    cov = float(r @ r) / dof * np.linalg.pinv(X.T @ X)
    se = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    return np.asarray(c / se)


def loo_errors(form: str, V: np.ndarray, w: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Leave-one-out prediction errors (N·m) of a form."""
    n = len(V)
    out = np.empty(n)
    for i in range(n):
        m = np.arange(n) != i
        c = _lstsq(form, V[m], w[m], T[m])
        out[i] = float(potcurve.evaluate(form, c, V[i:i + 1], w[i:i + 1])[0]) - T[i]
    return out


def fit_pot(V: np.ndarray, omega: np.ndarray, T: np.ndarray,
            forms: tuple[str, ...] = tuple(potcurve.FORMS), full_scale: float | None = None
            ) -> CurveFit:
    """Fit every form that the points can support and choose by held-out error."""
    V, omega, T = (np.asarray(x, float) for x in (V, omega, T))
    n = len(V)
    if n < 4:
        raise CalibrationError(f"{n} calibration points: need at least 4 (more brake settings)")
    fs = float(full_scale or max(T.max(), 1e-9))
    scores: dict[str, float] = {}
    for f in forms:
        k = potcurve.FORMS[f]
        if n < k + 2:
            continue
        if "cadence" in f and np.ptp(omega) < 0.15 * omega.mean():
            continue  # all points at one cadence: a cadence term is not identifiable
        e = loo_errors(f, V, omega, T)
        scores[f] = float(np.sqrt(np.mean(e ** 2)) / fs * 100)
    if not scores:
        raise CalibrationError("too few points for any curve form")
    order = sorted(scores, key=lambda f: potcurve.FORMS[f])
    best = order[0]
    for f in order[1:]:
        # A more complex form must predict held-out points 10 % better, and every term
        # it adds must be significant (|t| ≥ 3): a chance improvement is not physics.
        new = [i for i, term in enumerate(TERMS[f]) if term not in TERMS[best]]
        if scores[f] < 0.9 * scores[best] and all(abs(t) >= 3.0 for t in
                                                   _t_stats(f, V, omega, T)[new]):
            best = f
    c = _lstsq(best, V, omega, T)
    pred = potcurve.evaluate(best, c, V, omega)
    res = pred - T
    ss_res = float(res @ res)
    ss_tot = float(((T - T.mean()) ** 2).sum())
    k = potcurve.FORMS[best]
    loo = loo_errors(best, V, omega, T)
    return CurveFit(form=best, coefficients=[float(x) for x in c],
                    r2=1 - ss_res / ss_tot if ss_tot > 0 else 1.0,
                    stderr_Nm=math.sqrt(ss_res / max(n - k, 1)),
                    validation_error_pct_fs=scores[best],
                    validation_max_pct_fs=float(np.abs(loo).max() / fs * 100),
                    n_points=n, full_scale_Nm=fs,
                    valid_range_V=(float(V.min()), float(V.max())),
                    residuals_Nm=[float(x) for x in res], candidates=scores)


def monotonic(form: str, coefficients: list[float], valid_range: tuple[float, float],
              omega: float = 0.0) -> bool:
    """True if T_Eff rises with the pot voltage across the valid range."""
    v = np.linspace(valid_range[0], valid_range[1], 200)
    T = potcurve.evaluate(form, coefficients, v, omega)
    return bool(np.all(np.diff(T) > 0))


def inverse(form: str, coefficients: list[float], T_target: float, omega: float,
            valid_range: tuple[float, float]) -> float:
    """The pot voltage that gives ``T_target`` at crank speed ``omega``."""
    lo, hi = valid_range
    if not monotonic(form, coefficients, valid_range, omega):
        raise CalibrationError("the calibration curve is not monotonic over its valid range")
    f_lo = float(potcurve.evaluate(form, coefficients, np.array([lo]), omega)[0])
    f_hi = float(potcurve.evaluate(form, coefficients, np.array([hi]), omega)[0])
    if not f_lo <= T_target <= f_hi:
        raise CalibrationError(f"T_Eff target {T_target:.2f} N·m is outside the calibrated "
                               f"range {f_lo:.2f} … {f_hi:.2f} N·m at this cadence")
    a, b = lo, hi
    for _ in range(60):   # bisection on a monotonic curve
        m = 0.5 * (a + b)
        if float(potcurve.evaluate(form, coefficients, np.array([m]), omega)[0]) < T_target:
            a = m
        else:
            b = m
    return 0.5 * (a + b)


@dataclass
class StiffnessFit:
    K_Eff: float
    r2: float
    hysteresis_Nm: float
    n_points: int


def fit_stiffness(deflection_rad: np.ndarray, torque: np.ndarray) -> StiffnessFit:
    """Locked-wheel stiffness: torque = K·deflection + offset, with r² and the
    hysteresis (largest torque gap between loading and unloading at equal
    deflection)."""
    d, T = np.asarray(deflection_rad, float), np.asarray(torque, float)
    if len(d) < 5 or np.ptp(d) <= 0:
        raise CalibrationError("stiffness needs at least 5 points over a range of deflection")
    X = np.column_stack([d, np.ones_like(d)])
    (K, off), *_ = np.linalg.lstsq(X, T, rcond=None)
    res = T - X @ np.array([K, off])
    r2 = 1 - float(res @ res) / float(((T - T.mean()) ** 2).sum())
    # Split into loading (deflection increasing) and unloading branches.
    dd = np.gradient(d)
    up, down = dd > 0, dd < 0
    hyst = 0.0
    if up.sum() >= 2 and down.sum() >= 2:
        grid = np.linspace(max(d[up].min(), d[down].min()), min(d[up].max(), d[down].max()), 20)
        iu, idn = np.argsort(d[up]), np.argsort(d[down])
        tu = np.interp(grid, d[up][iu], T[up][iu])
        td = np.interp(grid, d[down][idn], T[down][idn])
        hyst = float(np.abs(tu - td).max())
    if K <= 0:
        raise CalibrationError(f"stiffness fit gives K = {K:.0f} N·m/rad: torque must rise with "
                               "deflection (check the wheel is locked and the sign of the angle)")
    return StiffnessFit(K_Eff=float(K), r2=float(r2), hysteresis_Nm=hyst, n_points=len(d))
