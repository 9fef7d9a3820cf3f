"""Candidate effects as model extensions, and their vectorised simulation.

A :class:`Spec` is the nominal model plus a set of effects.  Its parameters
are physical, each with bounds.  :func:`mismatch` simulates the model driven
by the recorded torque over every cycle at once, removes each cycle's own
initial-condition response (the nuisance parameters: position and speed,
and for a compliant model the spring's state) by least squares, and returns
what is left: the mismatch in crank angle, rad.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from pipeline import backlash as bl
from pipeline import freewheel as fw
from pipeline.discovery import effects as fx
from pipeline.discovery.data import CycleBatch, filtered_white, keep
from pipeline.discovery.effects import Param
from pipeline.models import DriveParams, damping_for_ratio, damping_ratio, foh_matrices, reduced_inertia

#: Every effect's name, in the order discovery tries them (the registry's).
EFFECTS = fx.names()
#: ``nominal`` keys an effect's gate may set for its parameters to start from.
HINTS = tuple(h for n in EFFECTS for h in fx.get(n).hints)
#: Fitted parameters that a torque gain scales (:meth:`Spec.swap`): the resistance's
#: level T0, and every effect's torques and the stiffness and inertia that turn a
#: torque into motion (``Param.torque_scaled``).
TORQUE_SCALED = ("T0", *dict.fromkeys(p.name for n in EFFECTS
                                      for p in fx.get(n).params({"I_Eff": 1.0})
                                      if p.torque_scaled))


def effect_params(effect: str, nominal: dict[str, float]) -> list[Param]:
    return fx.get(effect).params(nominal)


@dataclass
class Spec:
    """The nominal model plus effects, with current parameter values."""

    nominal: dict[str, float]            # I_Eff, I_Crk, T_Eff, K_Eff (inf = rigid), C_Eff
    effects: tuple[str, ...] = ()
    values: dict[str, float] = field(default_factory=dict)
    fixed: tuple[str, ...] = ()          # parameters held at their value, not fitted

    def value(self, name: str) -> float:
        if name in self.values:
            return self.values[name]
        return {"delay_s": 0.0, "c1": 0.0, "c2": 0.0, "threshold_Nm": 0.0, "gain": 1.0}.get(
            name, self.nominal.get(name, 0.0))

    def params(self) -> list[Param]:
        ps = [Param("T0", 0.0, 500.0, start=(self.nominal["T_Eff"],))]
        for e in self.effects:
            ps += [p for p in effect_params(e, self.nominal) if p.name not in self.fixed]
        return ps

    def with_values(self, vals: dict[str, float]) -> Spec:
        return Spec(self.nominal, self.effects, {**self.values, **vals}, self.fixed)

    def holding(self, vals: dict[str, float]) -> Spec:
        """The same model with ``vals`` fixed (not fitted)."""
        return Spec(self.nominal, self.effects, {**self.values, **vals},
                    tuple(dict.fromkeys((*self.fixed, *vals))))

    def plus(self, effect: str) -> Spec:
        return Spec(self.nominal, (*self.effects, effect), dict(self.values), self.fixed)

    def with_effect(self, effect: str) -> Spec:
        """The model with ``effect``, and with what it sits in (``Effect.needs``) when
        the model has none."""
        need = fx.get(effect).needs
        s = self.plus(need) if need is not None and not self._has(need) else self
        return s.plus(effect)

    def _has(self, need: str) -> bool:
        # Only the spring is needed so far: a compliant nominal drive has one.
        return need in self.effects or (fx.get(need).spring
                                        and math.isfinite(self.nominal.get("K_Eff", math.inf)))

    def swap(self, effect: str, other: str) -> Spec:
        """The model with ``other`` in place of ``effect``.  A delay and a first-order
        low-pass swapped for each other start at the same low-frequency lag, τ =
        1/(2π·f_c): fitted from the grid alone, with the rest of the model left where
        the other had it, the low-pass was seen to settle at a cut-off and damping
        far from both the truth and the delay's fit."""
        s = self.without(effect).plus(other)
        fe, fo = fx.get(effect), fx.get(other)
        if fe.scale and fo.scale and fe.scale != fo.scale and effect in self.effects:
            return s.with_values(self._rescaled(effect))
        if not (fe.lag and fo.lag and fe.lag != fo.lag) or effect not in self.effects:
            return s
        x = self.value(fe.lag)
        if x <= 0:
            return s
        p = next(q for q in effect_params(other, self.nominal) if q.name == fo.lag)
        return s.with_values({p.name: min(max(1.0 / (2 * math.pi * x), p.lo), p.hi)})

    def _rescaled(self, effect: str) -> dict[str, float]:
        """The fitted values an inertia error's or a torque gain's counterpart starts
        from.  A gain g is the model seeing τ/g: the same motion as every torque-scaled
        parameter (T0, the resistance's c1 and c2, a clutch's threshold, a wheel load,
        K, and the fitted crank-side inertia I_Crk) times g with I_Eff·g.  Started with
        them at the nominal scale, the counterpart was seen to leave I_Crk ×1.06 where
        it had been fitted with a 1.06 inertia error (a freewheel, seed 1050)."""
        e = fx.get(effect)
        plant = e.scale == "plant"
        scale = e.scale_of(self)
        k = 1.0 / scale if plant else scale
        out = {n: v * k for n, v in self.values.items() if n in TORQUE_SCALED}
        # The counterpart's own scale: a gain of ``scale``, or the inertia times it.
        assert e.confusable is not None, effect
        other = fx.get(e.confusable).scale_param
        out[other] = scale if plant else self.nominal[other] * scale
        return out

    def without(self, effect: str) -> Spec:
        """The model without ``effect`` and its parameters, and without any effect that
        sat in it (``Effect.needs``) and is left with nothing to sit in."""
        s = self._drop({effect})
        orphans = {e for e in s.effects
                   if (need := fx.get(e).needs) is not None and not s._has(need)}
        return s._drop(orphans) if orphans else s

    def _drop(self, gone: set[str]) -> Spec:
        drop = {p.name for e in gone for p in effect_params(e, self.nominal)}
        return Spec(self.nominal, tuple(e for e in self.effects if e not in gone),
                    {k: v for k, v in self.values.items() if k not in drop},
                    tuple(f for f in self.fixed if f not in drop))

    # -- physical quantities ---------------------------------------------------
    @property
    def K(self) -> float:
        return self.value("K_Eff") if fx.any_role(self.effects, lambda e: e.spring) \
            else self.nominal.get("K_Eff", math.inf)

    @property
    def C(self) -> float:
        if not fx.any_role(self.effects, lambda e: e.spring):
            return self.nominal.get("C_Eff", 0.0)
        return damping_for_ratio(self.value("zeta"), self.K, self.I_Crk, self.I_Eff)

    @property
    def I_Eff(self) -> float:
        return self.value("I_Eff") if fx.any_role(self.effects, lambda e: e.scale == "plant") \
            else self.nominal["I_Eff"]

    @property
    def I_Crk(self) -> float:
        return self.value("I_Crk") if fx.any_role(self.effects, lambda e: e.clutch) \
            else self.nominal["I_Crk"]

    def resistance(self, omega: np.ndarray) -> np.ndarray:
        """Resistance (N·m) at crank speed ``omega`` (any shape)."""
        T0 = self.value("T0") if "T0" in self.values else self.nominal["T_Eff"]
        if not fx.any_role(self.effects, lambda e: e.variants):
            return np.full(np.shape(omega), T0)
        return T0 + self.value("c1") * omega + self.value("c2") * omega ** 2


# --------------------------------------------------------------- simulation

@lru_cache(maxsize=64)
def _ic_bases_lti(p: DriveParams, dt: float, L: int) -> np.ndarray:
    """θ1 responses to each unit initial state, ``(L, n)``: read-only, as it is
    cached (a fit's steps in a parameter other than the drive's, and the noise's
    responses beside its mismatch, share the drive and so these)."""
    phi, _, _ = foh_matrices(p, dt)
    n = phi.shape[0]
    X = np.eye(n)
    out = np.empty((L, n))
    for k in range(L):
        out[k] = X[0]
        X = phi @ X
    out.flags.writeable = False
    return out


def _forced_lti(p: DriveParams, dt: float, torque: np.ndarray, resist: np.ndarray) -> np.ndarray:
    """θ1 from zero state for each cycle (row) — the FOH recurrence, vectorised.

    ``resist`` is per cycle ``(C,)`` or per sample ``(C, L)``.  The loop runs over
    time with each step's inputs and outputs contiguous (time-major), into two
    state buffers in turn: the arithmetic of the cycle-major loop, for less
    (docs/performance.md has the figures)."""
    phi, g0, g1 = foh_matrices(p, dt)
    C, L = torque.shape
    R = resist if resist.ndim == 2 else np.broadcast_to(resist[:, None], (C, L))
    U = np.stack([torque.T, R.T], axis=2)                                      # (L, C, 2)
    Un = np.concatenate([U[1:], U[-1:]], axis=0)
    D = U @ (g0 - g1).T + Un @ g1.T                                            # (L, C, n)
    X = np.zeros((C, phi.shape[0]))
    Y = np.empty_like(X)
    out = np.empty((L, C))
    phit = np.ascontiguousarray(phi.T)
    for k in range(L):
        out[k] = X[:, 0]
        np.matmul(X, phit, out=Y)
        Y += D[k]
        X, Y = Y, X
    return np.ascontiguousarray(out.T)


#: The last few (bases, mask) pairs' normalised bases and Gram matrices
#: (:func:`remove_initial_conditions`), for bases that are cached themselves (read-only).
_GRAMS: dict[tuple[int, bytes], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
_GRAMS_KEPT = 16


def _gram(B: np.ndarray, W: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``B`` normalised by column and its per-cycle weighted Gram matrices, kept for
    read-only (cached) bases: the same bases meet the same mask in every step of a
    fit in a parameter other than the drive's."""
    key = (id(B), hashlib.blake2b(mask.tobytes(), digest_size=16).digest()) \
        if not B.flags.writeable else None
    hit = _GRAMS.get(key) if key is not None else None
    if hit is not None and hit[0] is B:
        return hit[1], hit[2]
    scale = np.abs(B).max(axis=0)
    Bn = B / np.where(scale > 0, scale, 1.0)
    G = np.einsum("ck,ki,kj->cij", W, Bn, Bn) + 1e-12 * np.eye(B.shape[1])
    if key is not None:
        keep(_GRAMS, key, (B, Bn, G), _GRAMS_KEPT)    # B held: its id is not reused
    return Bn, G


_UNFILTERED: dict[tuple[int, float], tuple[np.ndarray, np.ndarray]] = {}


def _unfiltered_bases(B: np.ndarray, a: float) -> np.ndarray:
    """:func:`_unfiltered` on the bases' columns; for cached (read-only) bases, kept
    and read-only too, so that their Gram matrices are kept (:func:`_gram`): a
    low-pass's mismatch and its noise's responses share them."""
    if B.flags.writeable:
        return _unfiltered(B.T, a).T
    key = (id(B), a)
    hit = _UNFILTERED.get(key)
    if hit is not None and hit[0] is B:
        return hit[1]
    out = _unfiltered(B.T, a).T
    out.flags.writeable = False
    return keep(_UNFILTERED, key, (B, out), _GRAMS_KEPT)[1]


def remove_initial_conditions(r: np.ndarray, B: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-cycle least-squares removal of the initial-condition responses ``B``."""
    W = mask.astype(float)
    Bn, G = _gram(B, W, mask)
    h = np.einsum("ck,ck,ki->ci", W, r, Bn)
    a = np.linalg.solve(G, h[..., None])[..., 0]
    return np.where(mask, r - a @ Bn.T, 0.0)


def simulate_angle(spec: Spec, b: CycleBatch) -> tuple[np.ndarray, np.ndarray]:
    """Simulated crank angle per cycle from zero (or steady) state, and the
    initial-condition bases to remove, ``(C, L)`` and ``(L, m)``."""
    # A low-passed torque channel is modelled on the angle (mismatch), not here.
    torque = b.torque_shifted(spec.value("delay_s")) / spec.value("gain")
    # The load's resistance follows its speed through the cycle; the measured
    # (smoothed) speed stands in for it, which is exact to first order while crank and
    # load turn together.  Behind a one-way clutch they do not: the load coasts
    # faster than the crank, and its speed term follows its own speed in the stepper.
    freewheel = fx.any_role(spec.effects, lambda e: e.clutch)
    speed_term = fx.any_role(spec.effects, lambda e: e.variants)
    if freewheel and speed_term:
        R = spec.resistance(np.zeros(b.n))     # T0: the stepper adds the speed's part
    elif speed_term and b.speed is not None:
        R = np.where(b.mask, spec.resistance(b.speed), 0.0)
    else:
        R = spec.resistance(b.omega)
    for e in spec.effects:
        # A load an effect adds at the crank (a wheel's periodic load, a lab's own).
        loaded = fx.get(e).load(spec, b, R)
        if loaded is not None:
            R = loaded
    I, Ic = spec.I_Eff, spec.I_Crk
    L = b.t.shape[1]
    if freewheel:
        fp = fw.FreewheelParams(I_Crk=Ic, I_Ref=max(I - Ic, 1e-3),
                                threshold_Nm=spec.value("threshold_Nm"), K_Eff=spec.K,
                                C_Eff=spec.C)
        Rk = R if R.ndim == 2 else np.broadcast_to(R[:, None], b.t.shape)
        c1, c2 = (spec.value("c1"), spec.value("c2")) if speed_term else (0.0, 0.0)
        s = fw.FreewheelState.steady(b.omega.copy(),
                                     Rk[:, 0] + c1 * b.omega + c2 * b.omega ** 2, fp)
        if math.isfinite(fp.K_Eff):
            # A spring behind the clutch rings from a wrong start as the free play's
            # does: the same pre-roll on the torque measured before each cycle.
            fw.run(s, _preroll(spec, b, fp), Rk[:, :1], fp, b.dt, substeps=2, c1=c1, c2=c2)
            s.th1 = np.zeros(b.n)
        out, _ = fw.run(s, torque, Rk, fp, b.dt, substeps=2, c1=c1, c2=c2)
        tt = np.arange(L) * b.dt
        return out, np.column_stack([np.ones(L), tt])
    if fx.any_role(spec.effects, lambda e: e.free_play):
        bp = bl.BacklashParams(I_Crk=Ic, I_Ref=max(I - Ic, 1e-3), K_Eff=spec.K, C_Eff=spec.C,
                               backlash_rad=math.radians(spec.value("backlash_deg")))
        Rk = R if R.ndim == 2 else np.broadcast_to(R[:, None], b.t.shape)
        # The spring's state at a cycle's start is the ringing that the last reversals
        # left, which the rigid initial-condition bases cannot remove: each cycle starts
        # a pre-roll earlier, on the torque measured before it, long enough for a
        # lightly damped chain's ringing from a wrong start to die away (e^-3).
        pre = _preroll(spec, b, bp)
        sb = bl.BacklashState.steady(b.omega.copy(), Rk[:, 0], bp, T=pre[:, 0])
        bl.run(sb, pre, Rk[:, :1], bp, b.dt)
        sb.th1 = np.zeros(b.n)
        out = bl.run(sb, torque, Rk, bp, b.dt)
        tt = np.arange(L) * b.dt
        return out, np.column_stack([np.ones(L), tt])
    p = DriveParams.from_total(I, min(Ic, 0.99 * I), K_Eff=spec.K, C_Eff=spec.C)
    return _forced_lti(p, b.dt, torque, R), _ic_bases_lti(p, b.dt, L)


def _preroll(spec: Spec, b: CycleBatch, bp: bl.BacklashParams | fw.FreewheelParams
             ) -> np.ndarray:
    """The torque the model sees (delay and gain applied) over the samples before each
    cycle, ``(C, P)``: 3/(ζ·ω) of the chain's mode, at most a second."""
    w = math.sqrt(bp.K_Eff / reduced_inertia(bp.I_Crk, bp.I_Eff))
    zeta = max(damping_ratio(bp.C_Eff, bp.K_Eff, bp.I_Crk, bp.I_Eff), 0.01)
    P = max(1, round(min(3.0 / (zeta * w), 1.0) / b.dt))
    x = b.index[:, :1] - np.arange(P, 0, -1)[None, :] + spec.value("delay_s") / b.dt
    return b.torque_at(x) / spec.value("gain")


def noise_response(spec: Spec, b: CycleBatch, seed: int = 0, angle: bool = True) -> np.ndarray:
    """The mismatch that the batch's white measurement noise alone would leave
    with this model: angle noise (unless ``angle`` is false) plus torque noise
    propagated through the model, with the same per-cycle initial-condition
    removal (rad).  The torque noise is white of the batch's level, through the
    smoother's gain when the batch's torque was smoothed."""
    rng = np.random.default_rng(seed)
    I, Ic = spec.I_Eff, spec.I_Crk
    p = DriveParams.from_total(I, min(Ic, 0.99 * I), K_Eff=spec.K, C_Eff=spec.C)
    if b.noise_gain is not None:
        nT = filtered_white(b.noise_gain, b.sigma_torque, len(b.full_torque), seed)[b.index]
    else:
        nT = rng.normal(0.0, b.sigma_torque, b.t.shape)
    nT = np.where(b.mask, nT, 0.0)
    # Without the angle's noise, no draw (the last from ``rng``): zeros, exactly as drawn.
    nth = np.where(b.mask, rng.normal(0.0, b.sigma_theta, b.t.shape), 0.0) if angle else \
        np.zeros(b.t.shape)
    L = b.t.shape[1]
    forced, B = _forced_lti(p, b.dt, nT, np.zeros(b.n)), _ic_bases_lti(p, b.dt, L)
    if fx.any_role(spec.effects, lambda e: e.filters_angle):
        # The model undoes the channel's low-pass on its angle (mismatch), and so
        # amplifies the torque noise's response above the cut-off.
        a = _lowpass_a(spec.value("cutoff_hz"), b.dt)
        forced, B = _unfiltered(forced, a), _unfiltered_bases(B, a)
    return remove_initial_conditions(np.where(b.mask, nth - forced, 0.0), B, b.mask)


def mismatch(spec: Spec, b: CycleBatch) -> np.ndarray:
    """Recorded minus simulated crank angle per cycle, after removing each
    cycle's own initial-condition response (rad, ``(C, L)``, 0 where masked)."""
    sim, B = simulate_angle(spec, b)
    if fx.any_role(spec.effects, lambda e: e.filters_angle):
        a = _lowpass_a(spec.value("cutoff_hz"), b.dt)
        sim, B = _unfiltered(sim, a), _unfiltered_bases(B, a)
    return remove_initial_conditions(np.where(b.mask, b.theta - sim, 0.0), B, b.mask)


def _lowpass_a(cutoff_hz: float, dt: float) -> float:
    """The simulator's first-order low-pass, y[k] = y[k−1] + a·(x[k] − y[k−1])."""
    return 1.0 - math.exp(-2 * math.pi * cutoff_hz * dt)


def _unfiltered(y: np.ndarray, a: float) -> np.ndarray:
    """The low-pass undone along the last axis: x[k] = (y[k] − (1−a)·y[k−1]) / a, the
    sample before the first extrapolated.

    A low-passed torque channel is modelled on the simulated angle, not on the
    torque.  The drive is linear and time-invariant, so the model driven by the
    filtered (measured) torque turns the filtered true angle; undoing the filter
    on that simulated angle, which the drive has integrated twice and so is
    smooth, gives the true angle to compare with the recorded one.  Undoing it on
    the measured torque instead (a derivative) multiplied the sensor's noise
    about threefold; filtering the recorded angle would hide its noise and flatter
    the fit."""
    prev = np.concatenate([2 * y[..., :1] - y[..., 1:2], y[..., :-1]], axis=-1)
    return (y - (1.0 - a) * prev) / a
