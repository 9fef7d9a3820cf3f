"""The paper's analyses on one recording.

1. cycle segmentation at TDC (:mod:`pipeline.cycles`);
2. selection of the ten consecutive cycles whose mean cadence is closest to
   a target;
3. averaging, normalised to the cycle;
4. Fourier smoothing: 10 harmonics for torque, 4 for the residual, with the
   share of AC signal power each keeps;
5. simulation with parameter optimisation (:func:`fit_cycle`): adjust the
   crank torque (within an rms budget, 1 N·m as in the paper) and the
   initial conditions so that the model reproduces the measured residual.
   The models are linear, so the simulated residual is an affine function
   of the adjustments and the optimum is an exact (regularised) linear
   least-squares solution, not a local search;
6. experimental frequency response from harmonics (:func:`cycle_harmonics`,
   :func:`sweep_points`);
7. model frequency response (:func:`pipeline.transfer.bode`);
8. least-squares refinement of I_Eff, K_Eff, C_Eff against it
   (:func:`fit_frequency_response`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from contract import paper
from contract.errors import AnalysisError
from pipeline import cycles as cy
from pipeline import fourier
from pipeline.models import DriveParams, simulate_lti, simulate_lti_angle
from pipeline.recording import Recording
from pipeline.transfer import RAD2DEG, g2

TWO_PI = 2 * math.pi


# ---------------------------------------------------------------- 1–4

@dataclass
class RepresentativeCycle:
    """The averaged, smoothed cycle of one condition (the paper's data set)."""

    cadence_rpm: float
    period_s: float
    tau: np.ndarray                 # normalised time, N points
    torque: np.ndarray              # mean torque, N·m
    torque_sd: np.ndarray
    residual: np.ndarray            # mean residual, rad
    residual_sd: np.ndarray
    torque_smooth: np.ndarray
    residual_smooth: np.ndarray
    torque_power: float             # share of AC power kept
    residual_power: float
    smoothing_rms_deg: float        # rms(smoothed − unsmoothed residual)
    # The paper's "signal power captured": the share of the power of the selected
    # cycles themselves (mean included) that the smoothed average reproduces.
    torque_power_cycles: float
    residual_power_cycles: float
    cycles: list[cy.Cycle]
    all_cycles: list[cy.Cycle] = field(repr=False, default_factory=list)

    @property
    def t(self) -> np.ndarray:
        return self.tau * self.period_s


def representative_cycle(rec: Recording, target_rpm: float | None = None, n_cycles: int = 10,
                         torque_harmonics: int = 10, residual_harmonics: int = 4
                         ) -> RepresentativeCycle:
    """Steps 1–4 on a recording.  ``target_rpm`` defaults to the median cadence."""
    cycles = cy.segment_cycles(rec.t, rec.angle)
    # Cycles with a missing torque sample cannot be averaged honestly.
    cycles = [c for c in cycles if np.isfinite(rec.torque[max(c.i0 - 1, 0):c.i1 + 1]).all()]
    if len(cycles) < n_cycles:
        raise AnalysisError(f"{rec.source}: {len(cycles)} complete cycles, need {n_cycles}")
    cad = np.array([c.cadence_rpm for c in cycles])
    target = float(np.median(cad)) if target_rpm is None else float(target_rpm)
    start = cy.select_consecutive(cycles, target, n_cycles)
    sel = cycles[start:start + n_cycles]
    period = float(np.mean([c.period for c in sel]))
    npts = max(64, round(period * rec.sample_rate_hz))
    res = cy.residual_trace(rec.t, rec.angle, sel)
    tq_m, tq_sd = cy.average_cycles(rec.t, rec.torque, sel, npts)
    # The residual is defined inside each cycle; average it there.
    stack = []
    for c in sel:
        lo = max(c.i0 - 1, 0)
        tt = (rec.t[lo:c.i1 + 1] - c.t0) / c.period
        r = res[lo:c.i1 + 1].copy()
        if lo < c.i0:
            r[0] = cy.residual(rec.t[lo:lo + 1], rec.angle[lo:lo + 1], c.t0, c.t1, c.k)[0]
        r[-1] = cy.residual(rec.t[c.i1:c.i1 + 1], rec.angle[c.i1:c.i1 + 1], c.t0, c.t1, c.k)[0]
        stack.append(np.interp(cy.normalised_grid(npts), tt, r))
    st = np.vstack(stack)
    tq_st = np.vstack([cy.resample_cycle(rec.t, rec.torque, c, npts) for c in sel])
    r_m, r_sd = st.mean(axis=0), st.std(axis=0, ddof=1)
    tq_s, tq_p = fourier.smooth(tq_m, torque_harmonics)
    r_s, r_p = fourier.smooth(r_m, residual_harmonics)
    return RepresentativeCycle(
        cadence_rpm=60.0 / period, period_s=period, tau=cy.normalised_grid(npts),
        torque=tq_m, torque_sd=tq_sd, residual=r_m, residual_sd=r_sd,
        torque_smooth=tq_s, residual_smooth=r_s, torque_power=tq_p, residual_power=r_p,
        smoothing_rms_deg=float(np.sqrt(np.mean((r_s - r_m) ** 2)) * RAD2DEG),
        torque_power_cycles=fourier.captured(tq_st, tq_s),
        residual_power_cycles=fourier.captured(st, r_s),
        cycles=sel, all_cycles=cycles)


# ---------------------------------------------------------------- 5

@dataclass
class CycleFit:
    """A model fitted to the representative cycle by simulation."""

    model: str
    params: DriveParams
    residual: np.ndarray         # simulated residual on the grid, rad
    torque: np.ndarray           # adjusted torque input, N·m
    rms_deg: float               # against the smoothed measured residual
    rms_raw_deg: float           # against the unsmoothed mean residual
    torque_change_rms: float     # N·m
    initial_state: np.ndarray
    noise_deg: float = 0.0       # standard error of the averaged residual


def _residual_op(theta: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """θ_r = θ − θ(0) − (θ(T) − θ(0))·τ on the grid (θ has N+1 points)."""
    return theta[:-1] - theta[0] - np.outer(tau, theta[-1] - theta[0]).reshape(
        theta[:-1].shape)


def fit_cycle(rc: RepresentativeCycle, p: DriveParams, torque_budget: float = 1.0,
              harmonics: int = 10, name: str | None = None) -> CycleFit:
    """Simulate ``p`` driven by the smoothed torque, adjusting the torque
    (rms change ≤ ``torque_budget`` N·m, in its first ``harmonics``
    harmonics) and the initial conditions to reproduce the smoothed residual.
    """
    n = len(rc.tau)
    T = rc.period_s
    dt = T / n
    tau1 = np.arange(n + 1) / n
    u = np.append(rc.torque_smooth, rc.torque_smooth[0])
    T_res = float(np.mean(rc.torque_smooth))
    p = replace(p, T_Eff=T_res, c2=0.0)
    w0 = TWO_PI / T
    if p.rigid:
        x0 = np.array([0.0, w0])
        ic_dirs = [np.array([0.0, 1.0])]
    else:
        x0 = np.array([0.0, -T_res / p.K_Eff, w0, w0])
        ic_dirs = [np.array([0.0, 0.0, 1.0, 1.0]),       # common speed
                   np.array([0.0, -1e-3, 0.0, 0.0]),     # spring deflection (mrad)
                   np.array([0.0, 0.0, 0.0, 1e-2])]      # relative speed
    cols_u = [np.ones(n + 1)]
    for k in range(1, harmonics + 1):
        cols_u += [np.cos(TWO_PI * k * tau1), np.sin(TWO_PI * k * tau1)]
    base = simulate_lti(u, dt, p, x0)[:, 0]
    zero_p = replace(p, T_Eff=0.0)
    resp = [simulate_lti(c, dt, zero_p, np.zeros_like(x0))[:, 0] for c in cols_u]
    resp += [simulate_lti(np.zeros(n + 1), dt, zero_p, d)[:, 0] for d in ic_dirs]
    R = np.column_stack([_residual_op(r, rc.tau) for r in resp]) * RAD2DEG
    y = (rc.residual_smooth - _residual_op(base, rc.tau)) * RAD2DEG
    # Mean cadence must stay the measured one: θ(T) − θ(0) = 2π.
    crow = np.array([r[-1] - r[0] for r in resp]) * RAD2DEG
    ctarget = (TWO_PI - (base[-1] - base[0])) * RAD2DEG
    Phi = np.column_stack(cols_u)[:-1] / math.sqrt(n)   # rms(ΔT) = ||Φ a||
    nq = len(cols_u)
    P = R.shape[1]

    def solve(lam: float) -> np.ndarray:
        Q = np.zeros((n, P))
        Q[:, :nq] = Phi * math.sqrt(lam)
        A = np.vstack([R, Q, 1e4 * crow[None, :]])
        b = np.concatenate([y, np.zeros(n), [1e4 * ctarget]])
        return np.linalg.lstsq(A, b, rcond=None)[0]

    def change(sol: np.ndarray) -> float:
        return float(np.linalg.norm(Phi @ sol[:nq]))

    def err(sol: np.ndarray) -> float:
        return float(np.sqrt(np.mean((R @ sol - y) ** 2)))

    # "As little as possible": the least torque change whose fit is within the
    # measurement noise of the averaged residual (discrepancy principle),
    # never more than the budget.
    noise = max(float(np.sqrt(np.mean(rc.residual_sd ** 2)) / math.sqrt(len(rc.cycles)))
                * RAD2DEG, 1e-3)
    lo, hi = -12.0, 12.0  # log10 λ
    if change(solve(10 ** lo)) > torque_budget:
        for _ in range(50):  # smallest λ that respects the budget
            mid = 0.5 * (lo + hi)
            if change(solve(10 ** mid)) > torque_budget:
                lo = mid
            else:
                hi = mid
        lam_min = hi
    else:
        lam_min = lo
    lam = lam_min
    if err(solve(10 ** lam_min)) <= noise:
        lo, hi = lam_min, 12.0
        for _ in range(50):  # largest λ (least change) that still fits within noise
            mid = 0.5 * (lo + hi)
            if err(solve(10 ** mid)) <= noise:
                lo = mid
            else:
                hi = mid
        lam = lo
    sol = solve(10 ** lam)
    a = sol[:nq]
    du = np.column_stack(cols_u) @ a
    x_ic = x0 + sum(s * d for s, d in zip(sol[nq:], ic_dirs, strict=True))
    sim = simulate_lti(u + du, dt, p, x_ic)[:, 0]
    r_sim = _residual_op(sim, rc.tau)
    rms = float(np.sqrt(np.mean((r_sim - rc.residual_smooth) ** 2)) * RAD2DEG)
    rms_raw = float(np.sqrt(np.mean((r_sim - rc.residual) ** 2)) * RAD2DEG)
    return CycleFit(model=name or ("rigid" if p.rigid else "compliant"), params=p,
                    residual=r_sim, torque=(u + du)[:-1], rms_deg=rms, rms_raw_deg=rms_raw,
                    torque_change_rms=change(sol), initial_state=x_ic, noise_deg=noise)


# ---------------------------------------------------------------- 6–8

@dataclass
class ResponsePoints:
    """Experimental frequency response: residual over torque at each point."""

    omega: np.ndarray        # rad/s of the harmonic
    cadence_rpm: np.ndarray
    harmonic: np.ndarray
    H: np.ndarray            # complex, deg per N·m
    torque_amp: np.ndarray   # N·m, the weight of each point

    @property
    def gain_db(self) -> np.ndarray:
        return 20 * np.log10(np.abs(self.H))

    @property
    def phase_deg(self) -> np.ndarray:
        from pipeline.transfer import wrap_phase_below_zero
        return wrap_phase_below_zero(np.degrees(np.angle(self.H)))


def cycle_harmonics(rc: RepresentativeCycle, harmonics: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
                    ) -> ResponsePoints:
    """Residual/torque ratio at each harmonic of the averaged (unsmoothed) cycle."""
    nmax = max(harmonics)
    ct = fourier.coefficients(rc.torque, nmax)
    cr = fourier.coefficients(rc.residual * RAD2DEG, nmax)
    h = np.array(harmonics)
    w0 = TWO_PI / rc.period_s
    return ResponsePoints(omega=h * w0, cadence_rpm=np.full(len(h), rc.cadence_rpm),
                          harmonic=h, H=cr[h] / ct[h], torque_amp=2 * np.abs(ct[h]))


def _detrended_harmonic(t: np.ndarray, y: np.ndarray, w0: float, n: int, order: int,
                        nh: int = 6) -> complex:
    """Harmonic ``n`` of y(t) by least squares with a polynomial trend of ``order``
    (so a cadence ramp's parabola does not leak into the harmonics)."""
    tt = t - t.mean()
    cols = [tt ** k for k in range(order + 1)]
    for k in range(1, nh + 1):
        cols += [np.cos(k * w0 * t), np.sin(k * w0 * t)]
    sol, *_ = np.linalg.lstsq(np.column_stack(cols), y, rcond=None)
    i = order + 1 + 2 * (n - 1)
    return complex(sol[i], -sol[i + 1])


# A group's point is its cycles' mean: their cadences may spread this much (peak to peak,
# a fraction of the mean).  The model's correction below takes out what the spread and
# any unsteadiness do to the extraction, so the bound only keeps a plateau's cycles
# together; docs/analysis.md compares 3, 5 and 10 % over ten seeds.
SWEEP_MAX_SPREAD = 0.05
# The model's simulation starts this long before a group, so that its spring mode has
# settled from the guessed initial deflection.
PREROLL_S = 2.0


def sweep_groups(rec: Recording, cycles_per_point: int = 4,
                 max_spread: float = SWEEP_MAX_SPREAD) -> list[list[cy.Cycle]]:
    """Groups of ``cycles_per_point`` consecutive complete cycles whose cadences spread
    by at most ``max_spread`` of their mean (a step between plateaus is not a point)."""
    cycles = [c for c in cy.segment_cycles(rec.t, rec.angle)
              if np.isfinite(rec.torque[c.i0:c.i1]).all()]
    out = []
    for g in range(0, len(cycles) - cycles_per_point + 1, cycles_per_point):
        grp = cycles[g:g + cycles_per_point]
        if grp[-1].k - grp[0].k != cycles_per_point - 1:
            continue
        cads = np.array([c.cadence_rpm for c in grp])
        if np.ptp(cads) <= max_spread * cads.mean():
            out.append(grp)
    return out


def _model_angle(rec: Recording, i0: int, i1: int, p: DriveParams) -> tuple[int, np.ndarray]:
    """The crank angle ``p`` would give, driven by the measured torque from ``PREROLL_S``
    before sample ``i0`` to ``i1``; the resistance is taken as that span's mean torque."""
    dt = 1.0 / rec.sample_rate_hz
    a0 = max(i0 - round(PREROLL_S * rec.sample_rate_hz), 1)
    if not np.isfinite(rec.angle[a0 - 1:a0 + 2]).all():
        a0 = max(i0, 1)          # a gap in the angle before the group: start at it
    tq = rec.torque[a0:i1 + 1]
    ok = np.isfinite(tq)
    R = float(np.mean(tq[ok]))
    tq = np.where(ok, tq, R)
    w0 = float(rec.angle[a0 + 1] - rec.angle[a0 - 1]) / (2 * dt)
    th0 = float(rec.angle[a0])
    if p.rigid:
        x0 = [th0, w0]
    else:
        x0 = [th0, th0 - R / p.K_Eff, w0, w0]
        # The guessed initial deflection starts the spring mode ringing.  It must have
        # died out (e⁻⁵) by the group: an undamped fit (C pinned at 0) would ring on.
        # Any model serves the correction; its error is second order in the model's.
        c_min = 2 * 5 / PREROLL_S * p.I_Crk * p.I_Ref / p.I_Eff
        p = replace(p, C_Eff=max(p.C_Eff, c_min))
    return a0, simulate_lti_angle(tq, dt, replace(p, T_Eff=R, c2=0.0), np.array(x0))


def sweep_points(rec: Recording, cycles_per_point: int = 4, harmonic: int = 2,
                 min_torque_amp: float = 1.0, max_spread: float = SWEEP_MAX_SPREAD,
                 model: DriveParams | None = None) -> ResponsePoints:
    """Experimental frequency response across a cadence sweep (the paper's
    Fig. 5 triangles), from the dominant harmonic of groups of consecutive cycles.

    Each cycle's angle is fitted with a quadratic trend plus harmonics, the
    torque with a linear trend plus harmonics; the complex amplitudes are
    averaged over the group and divided.

    That ratio is the transfer function only for a steady periodic input.  A rider's
    torque is not one: it changes from one revolution to the next and steps at each
    half-revolution decision, and the angle's response to what the torque's basis
    cannot hold lands partly on the angle's harmonic.  Given ``model``, the same
    extraction is applied to the angle the model gives for the measured torque, and
    what it finds beyond the model's own response is taken off:

        H = H_measured − (H_model,extracted − G_model(jω)).

    The error left is second order in how far ``model`` is from the truth; iterate
    with the fitted model (:func:`pipeline.analyze.analyze` does, twice).
    """
    out: dict[str, list] = {k: [] for k in ("omega", "cadence_rpm", "harmonic", "H", "torque_amp")}
    for grp in sweep_groups(rec, cycles_per_point, max_spread):
        th_a, tq_a, sim_a = [], [], []
        if model is not None:
            a0, th_model = _model_angle(rec, grp[0].i0, grp[-1].i1, model)
        for c in grp:
            sl = slice(c.i0, c.i1)
            w0 = TWO_PI / c.period
            t = rec.t[sl] - c.t0
            th_a.append(_detrended_harmonic(t, rec.angle[sl] * RAD2DEG, w0, harmonic, 2))
            tq_a.append(_detrended_harmonic(t, rec.torque[sl], w0, harmonic, 1))
            if model is not None:
                sim_a.append(_detrended_harmonic(t, th_model[c.i0 - a0:c.i1 - a0] * RAD2DEG,
                                                 w0, harmonic, 2))
        T2 = complex(np.mean(tq_a))
        if abs(T2) < min_torque_amp:
            continue
        period = float(np.mean([c.period for c in grp]))
        omega = harmonic * TWO_PI / period
        H = complex(np.mean(th_a)) / T2
        if model is not None:
            H -= complex(np.mean(sim_a)) / T2 - complex(g2(1j * omega, model)) * RAD2DEG
        out["omega"].append(omega)
        out["cadence_rpm"].append(60.0 / period)
        out["harmonic"].append(harmonic)
        out["H"].append(H)
        out["torque_amp"].append(abs(T2))
    return ResponsePoints(**{k: np.array(v) for k, v in out.items()})


@dataclass
class ResponseFit:
    params: DriveParams
    stderr: dict[str, float]
    rms_error: float           # deg per N·m, weighted
    n_points: int


def fit_frequency_response(pts: ResponsePoints, p0: DriveParams,
                           free: tuple[str, ...] = ("K_Eff", "C_Eff")) -> ResponseFit:
    """Least-squares refinement of the compliant model's I_Eff, K_Eff, C_Eff
    (any subset) against experimental frequency-response points.

    Residuals are the complex errors weighted by the torque amplitude of each
    point (its signal-to-noise).  Standard errors are the sandwich (heteroscedasticity-
    consistent, HC1) ones: the points' errors are not equal across cadences, and the
    plain s²(JᵀJ)⁻¹ understated the Monark's I_Eff scatter 2.5-fold (docs/analysis.md).
    """
    if len(pts.H) < 1:
        raise AnalysisError("no frequency-response points to fit")
    start = {"I_Eff": p0.I_Eff,
             "K_Eff": p0.K_Eff if math.isfinite(p0.K_Eff) else paper.K_EFF_CHAIN,
             "C_Eff": max(p0.C_Eff, 0.5)}

    def build(x: np.ndarray) -> DriveParams:
        v = dict(start)
        for name, xi in zip(free, x, strict=True):
            v[name] = math.exp(xi) if name != "C_Eff" else xi
        return DriveParams.from_total(v["I_Eff"], p0.I_Crk, K_Eff=v["K_Eff"], C_Eff=v["C_Eff"])

    w = pts.torque_amp / pts.torque_amp.max()

    def resid(x: np.ndarray) -> np.ndarray:
        h = np.asarray(g2(1j * pts.omega, build(x))) * RAD2DEG
        e = (h - pts.H) * w
        return np.concatenate([e.real, e.imag])

    x0 = np.array([math.log(start[f]) if f != "C_Eff" else start[f] for f in free])
    lo = np.array([math.log(1e-3) if f != "C_Eff" else 0.0 for f in free])
    hi = np.array([math.log(1e8) if f != "C_Eff" else 1e4 for f in free])
    sol = least_squares(resid, x0, bounds=(lo, hi), x_scale="jac")
    m, k = 2 * len(pts.H), len(free)
    dof = max(m - k, 1)
    s2 = float(sol.fun @ sol.fun) / dof
    n = len(pts.H)
    r2 = (sol.fun[:n] ** 2 + sol.fun[n:] ** 2) / 2      # one variance per point, re and im
    r2 = np.concatenate([r2, r2]) * m / dof
    try:
        bread = np.linalg.inv(sol.jac.T @ sol.jac)
        cov = bread @ (sol.jac.T * r2) @ sol.jac @ bread
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    p = build(sol.x)
    stderr = {}
    for i, f in enumerate(free):
        sd = math.sqrt(max(cov[i, i], 0.0))
        stderr[f] = getattr(p, f) * sd if f != "C_Eff" else sd  # delta method on log
    return ResponseFit(params=p, stderr=stderr, rms_error=math.sqrt(s2), n_points=len(pts.H))
