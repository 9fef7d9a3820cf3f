"""Checks on the final model that an effect is what it says: its constants constant
across the recording and across cadences, the mismatch following its own prediction
revolution by revolution, and partial fits where the residual is not explained."""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.fitting import MIN_Z, Fit, FitMany, fit, subset_batch
from pipeline.discovery.judging import fit_serially, spring_beside_delay
from pipeline.discovery.models import (
    Spec,
    effect_params,
    mismatch,
)
from pipeline.discovery.passes.eliminate import take_out


def partial_fit_effects(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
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
        current, accepted, params = take_out(current, accepted, a["name"], b)
        out.append({"effect": a["name"], "params": params,
                    "share_of_mismatch": took / (took + left),
                    "why": "took less of the mismatch than is left unexplained"})
        steps.append({"partial_fit": a["name"], "took_deg2": took, "left_deg2": left})
    for a in accepted:
        a["fit"] = current
    return current, accepted, out


#: Revolutions a recording needs for the checks that an effect is a constant and follows
#: its own prediction (:func:`drifting_effects`, :func:`follows_prediction`).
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
    if part.sigma_torque > 0 and spring_beside_delay(spec):
        spec = spec.holding({"zeta": spec.value("zeta")})
    return fit(spec, part, starts=False)


def _refit_on(spec: Spec, b: dd.CycleBatch, sel: np.ndarray) -> Fit:
    return _refit_part(spec, subset_batch(b, sel))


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


def drifting_effects(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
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
            current, accepted, _ = take_out(current, accepted, a["name"], b)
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
FOLLOW_HARMONICS = 4


def _per_revolution(b: dd.CycleBatch, m: np.ndarray) -> np.ndarray:
    """Crank harmonics 1–4 of each revolution's detrended ``m``, with what a smooth
    function of cadence (1, ω, ω²) explains across revolutions taken out."""
    g = dd.detrended_grid(b, m)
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
    return f["slope"] < FOLLOW_MIN and (not fx.get(effect).weak_follow
                                        or f["slope"] <= 1 - FOLLOW_Z * f["slope_se"])


def unfollowed_effects(current: Fit, accepted: list[dict[str, Any]], b: dd.CycleBatch,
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
        current, accepted, params = take_out(current, accepted, a["name"], b)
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
