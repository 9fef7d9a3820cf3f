"""The model monitor's science (pure): each crank cycle's mismatch between the rig
and its nominal model, a noise floor, and the events it raises.

For every completed crank cycle (TDC to TDC of the measured angle), the nominal
drive is simulated on the measured crank torque and the resistance (the
potentiometer's T_Eff), over a window of the last few cycles, so that the
initial conditions, fitted by least squares to the measured angle, settle.  The
cycle's **mismatch** is the measured angle less the simulated one over its last
cycle, in degrees: its rms and its harmonics 1–4 in crank angle.

The rig's static balance is learnt first: over the reference cycles (the first
``reference_cycles``) a constant torque bias is fitted with the initial
conditions, and its median is added to the model's resistance from then on (a
potentiometer calibration off by a few tenths of a N·m would otherwise drift the
simulated crank away as fast as a dynamometer's gain error does).  The noise
floor is the median rms of those cycles and its spread (a scaled median absolute
deviation); a cycle is **above** when its rms exceeds
``floor + k_sigma · spread`` and ``min_ratio · floor``.  The floor then follows
the cycles that are not above, so that a rig that is slowly getting quieter or
noisier moves it, and a change does not.

An **event** is raised when ``consecutive`` cycles in a row are above: it says
when the first of them began, how large the mismatch is, in which harmonic it
mostly lives and where in the cycle it peaks, and how far the torque balance has
moved from the reference (a dynamometer's gain moves it; a chain's stiffness or
a lag does not).  A second event says the rig is back within its model after
``clear_cycles`` cycles in a row that are not above.

Units: SI inside, degrees of crank angle in what is reported.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from typing import Any, Literal

import numpy as np

from contract.errors import ConfigError
from pipeline.models import DriveParams, simulate_lti_angle

TWO_PI = 2 * math.pi
HARMONICS = (1, 2, 3, 4)
GRID = np.linspace(0.0, TWO_PI, 360, endpoint=False)    # a cycle's shape, 1° apart


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean((x - x.mean()) ** 2)))


@dataclass(frozen=True)
class MonitorSettings:
    """How the monitor judges (docs/monitor.md says why each is what it is)."""

    window_cycles: int = 4          # cycles simulated together (initial conditions settle)
    reference_cycles: int = 20      # cycles that learn the balance and the noise floor
    consecutive: int = 3            # cycles above the floor in a row: an event
    clear_cycles: int = 5           # cycles not above in a row: back within the model
    k_sigma: float = 6.0            # above: floor + k_sigma × spread …
    min_ratio: float = 1.5          # … and min_ratio × floor
    floor_memory: int = 60          # cycles not above that the running floor follows
    diagnosis_cycles: int = 5       # cycles after an event's first that the diagnosis fits
    explain_ratio: float = 1.3      # a candidate explains: rms within this × the reference's
    distinct_ratio: float = 1.25    # … and is told from another that leaves this × its rms

    def __post_init__(self) -> None:
        for name in ("window_cycles", "reference_cycles", "consecutive", "clear_cycles",
                     "floor_memory", "diagnosis_cycles"):
            if getattr(self, name) < 1:
                raise ConfigError(f"monitor setting {name}={getattr(self, name)!r}: "
                                  "expected a whole number >= 1")
        if self.reference_cycles < 5:
            raise ConfigError(f"monitor setting reference_cycles={self.reference_cycles}: "
                              "expected >= 5 (a floor needs a spread)")
        if not (self.k_sigma > 0 and self.min_ratio >= 1):
            raise ConfigError("monitor settings: expected k_sigma > 0 and min_ratio >= 1")
        for name in ("explain_ratio", "distinct_ratio"):
            if not getattr(self, name) >= 1:
                raise ConfigError(f"monitor setting {name}={getattr(self, name)!r}: "
                                  "expected >= 1")


@dataclass(frozen=True)
class CycleMismatch:
    """One crank cycle against the model."""

    cycle: int                      # counted from the monitor's start
    t_start: float                  # s, the cycle's first sample
    t_end: float
    cadence_rpm: float
    rms_deg: float                  # the mismatch against the model
    change_deg: float | None        # … against the reference's (None while it is learnt)
    harmonics_deg: tuple[float, ...]     # amplitude of orders 1–4 in crank angle
    phases_deg: tuple[float, ...]        # m ≈ A_h cos(h·θ − φ_h)
    peak_at_deg: float              # crank angle (from TDC) where |mismatch| is largest
    balance_Nm: float               # torque balance against the reference's
    floor_deg: float | None         # None while the reference is being learnt
    threshold_deg: float | None
    above: bool

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ModelEvent:
    """The rig left its model (``kind`` ``mismatch``) or came back (``within``)."""

    kind: Literal["mismatch", "within"]
    t: float                        # s, the sample that decided it
    began_s: float                  # the first cycle above (mismatch) or within (within)
    cycles: int                     # cycles in a row that decided it
    rms_deg: float                  # the mean mismatch of those cycles, against the model
    change_deg: float               # … and against the reference
    floor_deg: float
    dominant_harmonic: int          # the order with the largest amplitude
    peak_at_deg: float
    balance_shift_Nm: float         # the torque balance against the reference's

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        if self.kind == "within":
            return (f"back within the model since t = {self.began_s:.1f} s (change "
                    f"{self.change_deg:.3f}° rms, floor {self.floor_deg:.3f}°)")
        return (f"the rig left its model at t = {self.began_s:.1f} s: a change of "
                f"{self.change_deg:.3f}° rms from the reference against a floor of "
                f"{self.floor_deg:.3f}° (mismatch {self.rms_deg:.3f}°), mostly order "
                f"{self.dominant_harmonic}, peaking {self.peak_at_deg:.0f}° after TDC; torque "
                f"balance moved {self.balance_shift_Nm:+.2f} N·m")


@lru_cache(maxsize=16)
def _bases(p: DriveParams, dt: float, n: int) -> np.ndarray:
    """(n, states + 1): the angle's free response to each unit initial state, and
    its response to a unit constant torque surplus (the balance term)."""
    z = np.zeros(n)
    cols = [simulate_lti_angle(z, dt, p, x0=np.eye(len(_state0(p)))[j], resist=z)
            for j in range(len(_state0(p)))]
    cols.append(simulate_lti_angle(np.ones(n), dt, p, resist=z))
    out = np.column_stack(cols)
    out.setflags(write=False)
    return out


def _state0(p: DriveParams) -> list[float]:
    return [0.0, 0.0] if p.rigid else [0.0, 0.0, 0.0, 0.0]


def cycle_mismatch(angle_rad: np.ndarray, torque: np.ndarray, resist: np.ndarray,
                   p: DriveParams, dt: float, last: int, ok: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """The mismatch (rad) over the last ``last`` samples of a window: the unwrapped
    measured ``angle_rad`` less the nominal model ``p`` driven by ``torque`` and
    ``resist`` (N·m per sample), its initial conditions fitted on the ``ok`` samples
    of the whole window; the same with a constant torque surplus fitted too; and
    that surplus (N·m: the torque balance)."""
    n = len(angle_rad)
    forced = simulate_lti_angle(torque, dt, p, resist=resist)
    long = 1 << max(n - 1, 1).bit_length()            # cached by a power of two
    B = _bases(replace(p, T_Eff=0.0), dt, long)[:n]
    r = angle_rad - forced
    use = np.ones(n, bool) if ok is None else ok
    coef, *_ = np.linalg.lstsq(B[use, :-1], r[use], rcond=None)
    m = r - B[:, :-1] @ coef
    with_balance, *_ = np.linalg.lstsq(B[use], r[use], rcond=None)
    mb = r - B @ with_balance
    return m[n - last:], mb[n - last:], float(with_balance[-1])


def harmonics(m: np.ndarray, theta: np.ndarray) -> tuple[list[float], list[float]]:
    """Amplitudes and phases (deg) of orders 1–4 of ``m`` (deg) in the crank angle
    ``theta`` (rad from the cycle's TDC), by least squares on the cycle."""
    cols = [np.ones_like(theta)]
    for h in HARMONICS:
        cols += [np.cos(h * theta), np.sin(h * theta)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), m, rcond=None)
    amp, ph = [], []
    for i in range(len(HARMONICS)):
        a, b = coef[1 + 2 * i], coef[2 + 2 * i]
        amp.append(float(math.hypot(a, b)))
        ph.append(float(math.degrees(math.atan2(b, a))))
    return amp, ph


# ---------------------------------------------------------------------- diagnosis
# What can change on a rig in the middle of a session, each as one parameter of the
# nominal model: a change of the chain's stiffness, of the dynamometers' gain or zero,
# a resistance growing with speed (wind on the flywheel), or a lag in the torque
# channel.  Each is fitted alone, the rest held, to the cycles
# after an event; the one that brings the rig back to its reference is the diagnosis.
# (An inertia does not change mid-session, and the brake's T_Eff is read by the
# potentiometer, which the model follows.)  The names and parameters are discovery's
# where it has the effect (pipeline.discovery.models.EFFECTS).


@dataclass(frozen=True)
class Candidate:
    effect: str
    param: str
    unit: str
    lo: float
    hi: float
    log: bool            # searched in log space (a stiffness)
    what: str

    def apply(self, p: DriveParams, inp: DiagnosisInput, v: float
              ) -> tuple[DriveParams, np.ndarray, np.ndarray]:
        """The model, its input torque and its resistance with the parameter at ``v``."""
        tq, rs = inp.torque, inp.resist
        if self.effect == "drivetrain_compliance":
            return replace(p, K_Eff=v), tq, rs
        if self.effect == "torque_sensor_gain":        # the sensor reads g × the torque
            return p, tq / v, rs
        if self.effect == "torque_sensor_offset":      # … or the torque plus a zero shift
            return p, tq - v, rs
        if self.effect == "speed_dependent_resistance":     # c2 ω² at the crank axis
            return p, tq, rs + v * inp.omega ** 2
        return p, np.interp(inp.t + v, inp.t, tq), rs    # sensor_delay: read v late


def candidates(p: DriveParams) -> tuple[Candidate, ...]:
    """The changes fitted against nominal ``p`` (a stiffness only where the model has
    one: a rigid model cannot say how much stiffer or softer a chain became)."""
    out = [Candidate("torque_sensor_gain", "gain", "", 0.8, 1.25, False,
                     "the dynamometers' gain"),
           Candidate("torque_sensor_offset", "offset_Nm", "N·m", -20.0, 20.0, False,
                     "the dynamometers' zero, or a resistance the potentiometer does not "
                     "see"),
           Candidate("speed_dependent_resistance", "c2", "N·m·s²/rad²", 0.0, 1.0, False,
                     "a resistance growing with the square of speed (wind)"),
           # Within a few cycles a delay and a first-order low-pass of the same time
           # constant drive the crank alike; the monitor names the lag, discovery on
           # the whole recording tells which.
           Candidate("sensor_delay", "delay_s", "s", 0.0, 0.03, False,
                     "a lag in the torque channel (a delay, or a low-pass of that time "
                     "constant)")]
    if not p.rigid:
        out.insert(0, Candidate("drivetrain_compliance", "K_Eff", "N·m/rad", 0.3 * p.K_Eff,
                                3.0 * p.K_Eff, True, "the chain's stiffness"))
    return tuple(out)


def segment_rms(p: DriveParams, t: np.ndarray, th: np.ndarray, torque: np.ndarray,
                resist: np.ndarray, theta: np.ndarray, ok: np.ndarray,
                ref_shape: np.ndarray) -> float:
    """The rms (deg) over a span of whole cycles of the measured angle ``th`` (rad,
    from the span's start) less model ``p`` driven by ``torque`` and ``resist``, its
    initial conditions fitted, less the reference's mismatch shape at each sample's
    crank angle ``theta``: 0 where the model, as it was in the reference, holds."""
    n = len(th)
    dt = float(t[1] - t[0]) if n > 1 else 1e-3
    forced = simulate_lti_angle(torque, dt, p, resist=resist)
    B = _bases(replace(p, T_Eff=0.0), dt, 1 << max(n - 1, 1).bit_length())[:n, :-1]
    r = th - forced
    coef, *_ = np.linalg.lstsq(B[ok], r[ok], rcond=None)
    d = np.degrees(r - B @ coef) - np.interp(theta, GRID, ref_shape, period=TWO_PI)
    d = d[ok] - d[ok].mean()
    return float(np.sqrt(np.mean(d ** 2)))


@dataclass(frozen=True)
class DiagnosisInput:
    """What :func:`diagnose` needs, cut by the monitor after an event (picklable, for
    a worker process): whole cycles after the event's first, the reference's shape and
    balance, and the same rms over the reference's own cycles."""

    began_s: float
    params: DriveParams
    t: np.ndarray
    th: np.ndarray               # rad, unwrapped, from the span's start
    theta: np.ndarray            # rad, each sample's crank angle from its cycle's TDC
    torque: np.ndarray
    resist: np.ndarray           # T_Eff plus the reference's balance, N·m
    ok: np.ndarray
    ref_shape: np.ndarray
    reference_rms_deg: float
    cycles: int

    @property
    def omega(self) -> np.ndarray:
        """The measured crank speed, rad/s (smoothed over 25 ms: the encoder's steps)."""
        w = np.gradient(self.th, self.t)
        k = np.ones(25) / 25
        return np.convolve(np.pad(w, 12, mode="edge"), k, mode="valid")


@dataclass(frozen=True)
class ModelDiagnosis:
    """The quick diagnosis after an event: each candidate change fitted alone, and the
    verdict.  ``identified``: the best candidate brings the rig back within
    ``explain_ratio`` of its reference, and every other leaves ``distinct_ratio`` ×
    its rms or more; ``ambiguous``: another comes closer than that (all such are
    named, none is chosen); ``unexplained``: none brings it back."""

    began_s: float
    t: float                     # s, the last sample used
    cycles: int
    verdict: Literal["identified", "ambiguous", "unexplained"]
    effect: str | None
    params: dict[str, float]
    rms_deg: float               # the span against the reference, before any change
    reference_rms_deg: float     # the same measure over the reference's cycles
    tolerance_deg: float
    fits: tuple[dict[str, Any], ...]    # every candidate: effect, param, value, rms_deg

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        head = (f"diagnosis of the change at t = {self.began_s:.1f} s ({self.cycles} cycles, "
                f"{self.rms_deg:.3f}° rms from the reference; it holds to "
                f"{self.reference_rms_deg:.3f}°)")
        ok = sorted((f for f in self.fits if f["rival"]), key=lambda f: f["rms_deg"])
        if self.verdict == "identified":
            f = ok[0]
            return f"{head}: {f['what']} changed, {_value(f)} (fit {f['rms_deg']:.3f}°)"
        if self.verdict == "ambiguous":
            return (f"{head}: ambiguous, any of " + "; ".join(
                f"{f['what']} at {_value(f)}" for f in ok) + " fits within "
                f"{self.tolerance_deg:.3f}°; none is claimed")
        best = min(self.fits, key=lambda f: f["rms_deg"])
        return (f"{head}: unexplained by the changes the monitor knows; the closest, "
                f"{best['what']} at {_value(best)}, leaves {best['rms_deg']:.3f}° against "
                f"a tolerance of {self.tolerance_deg:.3f}°")


def _value(f: dict[str, Any]) -> str:
    v, u = f["value"], f["unit"]
    if f["param"] == "delay_s":
        return f"{1e3 * v:.1f} ms"
    return f"{f['param']} {v:.4g}" + (f" {u}" if u else "")


def diagnose(inp: DiagnosisInput, settings: MonitorSettings | None = None) -> ModelDiagnosis:
    """Fit each of :func:`candidates` alone to the span (a bounded 1-D search), and
    judge: a candidate explains the change when its rms is within ``explain_ratio``
    of the reference's; the best is told from the rest when each of them leaves
    ``distinct_ratio`` × its rms or more (:class:`ModelDiagnosis`)."""
    from scipy.optimize import minimize_scalar

    p = replace(inp.params, T_Eff=0.0)

    def rms(q: DriveParams, tq: np.ndarray, rs: np.ndarray) -> float:
        return segment_rms(q, inp.t, inp.th, tq, rs, inp.theta, inp.ok, inp.ref_shape)

    s = settings or MonitorSettings()
    before = rms(p, inp.torque, inp.resist)
    tol = s.explain_ratio * inp.reference_rms_deg
    fits: list[dict[str, Any]] = []
    for c in candidates(p):
        def cost(x: float, c: Candidate = c) -> float:
            return rms(*c.apply(p, inp, math.exp(x) if c.log else x))

        lo, hi = (math.log(c.lo), math.log(c.hi)) if c.log else (c.lo, c.hi)
        r = minimize_scalar(cost, bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-4 * (hi - lo)})
        v = math.exp(float(r.x)) if c.log else float(r.x)
        fits.append({"effect": c.effect, "param": c.param, "value": v, "unit": c.unit,
                     "what": c.what, "rms_deg": float(r.fun),
                     "explains": bool(r.fun <= tol)})
    best = min(fits, key=lambda f: f["rms_deg"])
    for f in fits:      # the best, and any the data do not tell from it
        f["rival"] = bool(f["explains"] and f["rms_deg"] < s.distinct_ratio * best["rms_deg"])
    ok = [f for f in fits if f["rival"]]
    verdict: Literal["identified", "ambiguous", "unexplained"] = (
        "identified" if len(ok) == 1 else "ambiguous" if ok else "unexplained")
    one = ok[0] if len(ok) == 1 else None
    return ModelDiagnosis(
        began_s=inp.began_s, t=float(inp.t[-1]), cycles=inp.cycles, verdict=verdict,
        effect=one["effect"] if one else None,
        params={one["param"]: one["value"]} if one else {}, rms_deg=before,
        reference_rms_deg=inp.reference_rms_deg, tolerance_deg=tol, fits=tuple(fits))


@dataclass
class ModelMonitor:
    """Feed it the rig's samples (:meth:`add`); it returns each completed cycle's
    :class:`CycleMismatch` and any :class:`ModelEvent`.  ``params``: the nominal
    drive (its ``T_Eff`` is not used: the resistance comes with the samples)."""

    params: DriveParams
    dt: float = 0.001
    settings: MonitorSettings = field(default_factory=MonitorSettings)

    def __post_init__(self) -> None:
        if self.params.c2:
            raise ConfigError("monitor: the nominal drive must be linear (c2 = 0)")
        self._t = np.zeros(0)
        self._th = np.zeros(0)           # unwrapped, rad
        self._tq = np.zeros(0)
        self._rs = np.zeros(0)
        self._ok = np.zeros(0, bool)
        self._bounds: list[int] = []     # sample indices (into the buffers) of TDCs
        self._last_wrapped: float | None = None
        self._turns = 0
        self._cycle = 0
        self._ref: list[tuple[np.ndarray, float]] = []    # reference cycles: shape, balance
        self._ref_shape: np.ndarray | None = None
        self._quiet: list[float] = []
        self.bias_Nm = 0.0           # the reference's torque balance, once learnt
        self._run: list[tuple[CycleMismatch, np.ndarray]] = []   # deciding the next event
        self.out_of_model = False
        self._offset = 0                 # samples trimmed from the buffers' front so far
        self._spans: dict[int, tuple[int, int]] = {}   # cycle → its samples (absolute)
        self.reference_rms_deg: float | None = None    # segment_rms over the reference
        self._pending: tuple[int, float] | None = None  # first cycle above, its start

    # ------------------------------------------------------------------ input
    def add(self, t: np.ndarray, angle_deg: np.ndarray, torque: np.ndarray,
            t_eff: np.ndarray, ok: np.ndarray | None = None
            ) -> list[CycleMismatch | ModelEvent | DiagnosisInput]:
        """Samples in order: time (s), the crank angle as the daemon reports it (deg,
        0–360), crank torque and the resistance T_Eff (N·m); ``ok`` false where a
        sample is flagged (its values are bridged, and it is not judged)."""
        t = np.asarray(t, float)
        a = np.radians(np.asarray(angle_deg, float))
        tq = np.asarray(torque, float)
        rs = np.asarray(t_eff, float)
        good = np.isfinite(a) & np.isfinite(tq) & np.isfinite(rs)
        if ok is not None:
            good &= np.asarray(ok, bool)
        if not len(t):
            return []
        a, tq, rs = (_bridge(x, np.isfinite(x)) for x in (a, tq, rs))
        # Unwrap, continuing from the last sample: whole turns counted where the angle
        # wraps (the crank moves far less than half a turn in a millisecond), so the
        # unwrapped angle is the same however the samples are split into blocks.
        prev_a = a[0] if self._last_wrapped is None else self._last_wrapped
        step = np.diff(np.concatenate([[prev_a], a]))
        turns = self._turns + np.cumsum((step < -math.pi).astype(int)
                                        - (step > math.pi).astype(int))
        prev_th = TWO_PI * self._turns + prev_a
        th = TWO_PI * turns + a
        self._turns = int(turns[-1])
        self._last_wrapped = float(a[-1])
        base = len(self._th)
        self._t = np.concatenate([self._t, t])
        self._th = np.concatenate([self._th, th])
        self._tq = np.concatenate([self._tq, tq])
        self._rs = np.concatenate([self._rs, rs])
        self._ok = np.concatenate([self._ok, good])
        # TDCs: the samples where the unwrapped angle has passed another whole turn.
        passed = np.floor(np.concatenate([[prev_th], th]) / TWO_PI)
        self._bounds += [base + int(i) for i in np.nonzero(np.diff(passed) > 0)[0]]
        out: list[CycleMismatch | ModelEvent | DiagnosisInput] = []
        W = self.settings.window_cycles
        while len(self._bounds) > W:
            out += self._judge(self._bounds[0], self._bounds[W], self._bounds[W - 1])
            self._bounds.pop(0)
        self._trim()
        return out

    # ------------------------------------------------------------------ judging
    def _judge(self, i0: int, i1: int, c0: int
               ) -> list[CycleMismatch | ModelEvent | DiagnosisInput]:
        """The window of samples [i0, i1) whose last cycle is [c0, i1)."""
        s, p = self.settings, self.params
        sl = slice(i0, i1)
        th, tq, rs, ok = self._th[sl], self._tq[sl], self._rs[sl], self._ok[sl]
        last = i1 - c0
        cut = _after_last_gap(ok)
        if cut > len(ok) - last:
            return []               # a gap in the cycle itself: it is not judged
        if cut:
            # The model is not driven across a gap (its bridged torque is a guess): the
            # window starts after it, its initial conditions fitted there.
            th, tq, rs, ok = th[cut:], tq[cut:], rs[cut:], ok[cut:]
        ref = self._ref_shape is None
        m, m_balanced, surplus = cycle_mismatch(th - th[0], tq, rs + self.bias_Nm, p,
                                                self.dt, last, ok)
        use = ok[-last:]
        if use.sum() < 0.5 * last:
            return []                           # too little of the cycle is usable
        # While the reference is learnt the balance is fitted in each window; after,
        # the reference's is held and a change of it shows as mismatch.
        mm = np.degrees(m_balanced if ref else m)
        mm = mm - mm[use].mean()
        rms = float(np.sqrt(np.mean(mm[use] ** 2)))
        theta = th[-last:] - th[-last]
        amp, ph = harmonics(mm[use], theta[use])
        k = int(np.argmax(np.abs(mm) * use))
        shape = np.interp(GRID, theta[use], mm[use])
        t0, t1 = float(self._t[c0]), float(self._t[i1 - 1])
        cadence = float((th[-1] - th[-last]) / max(t1 - t0, self.dt) * 60 / TWO_PI)
        balance = -surplus      # what the dynamometers read beyond the balance, N·m
        self._cycle += 1
        self._spans[self._cycle] = (c0 + self._offset, i1 + self._offset)
        if ref:
            self._ref.append((shape, balance))
            if len(self._ref) >= s.reference_cycles:
                self.bias_Nm = float(np.median([b for _, b in self._ref]))
                self._ref_shape = np.mean([sh for sh, _ in self._ref], axis=0)
                self._quiet = [_rms(sh - self._ref_shape) for sh, _ in self._ref]
                self.reference_rms_deg = self._reference_rms()
            return [CycleMismatch(self._cycle, t0, t1, cadence, rms, None, tuple(amp),
                                  tuple(ph), math.degrees(theta[k]), 0.0, None, None, False)]
        assert self._ref_shape is not None
        dev = shape - self._ref_shape
        change = _rms(dev)
        floor, spread, thr = self._floor()
        above = change > thr
        c = CycleMismatch(self._cycle, t0, t1, cadence, rms, change, tuple(amp), tuple(ph),
                          math.degrees(theta[k]), balance - self.bias_Nm, floor, thr, above)
        out: list[CycleMismatch | ModelEvent | DiagnosisInput] = [c]
        if self._pending and self._cycle - self._pending[0] >= s.diagnosis_cycles:
            out.append(self._diagnosis_input(self._pending[0] + 1, self._cycle,
                                             self._pending[1]))
            self._pending = None
        if change <= floor + 2 * spread:
            # Only cycles typical of the floor follow it: those between it and the
            # threshold may be a change too small to raise yet, and would widen it.
            self._quiet = [*self._quiet, change][-s.floor_memory:]
        if above != self.out_of_model:
            self._run.append((c, dev))
        else:
            self._run = []
        need = s.consecutive if not self.out_of_model else s.clear_cycles
        if len(self._run) >= need:
            out.append(self._event(floor))
            if not self.out_of_model:
                # Diagnosed on the cycles after the first above (that one may hold the
                # moment of the change, part before it and part after).
                self._pending = (self._run[0][0].cycle, self._run[0][0].t_start)
            self.out_of_model = not self.out_of_model
            self._run = []
        return out

    def _arrays(self, first: int, last: int) -> tuple[np.ndarray, ...]:
        """Cycles ``first``..``last``: time, angle from the span's start, crank angle
        from TDC, torque, resistance with the reference's balance, and ok."""
        a0 = self._spans[first][0] - self._offset
        a1 = self._spans[last][1] - self._offset
        sl = slice(a0, a1)
        th = self._th[sl]
        return (self._t[sl], th - th[0], np.mod(th, TWO_PI), self._tq[sl],
                self._rs[sl] + self.bias_Nm, self._ok[sl])

    def _reference_rms(self) -> float:
        """The diagnosis's measure over the reference itself, in spans as long as the
        diagnosis's, one starting at each cycle: the median of those (the rig as it
        was, against its shape)."""
        assert self._ref_shape is not None
        D = self.settings.diagnosis_cycles
        first = self._cycle - len(self._ref) + 1
        got = []
        for c in range(first, self._cycle - D + 2):
            t, th, theta, tq, rs, ok = self._arrays(c, c + D - 1)
            got.append(segment_rms(self.params, t, th, tq, rs, theta, ok, self._ref_shape))
        return float(np.median(got))

    def _diagnosis_input(self, first: int, last: int, began_s: float) -> DiagnosisInput:
        assert self._ref_shape is not None and self.reference_rms_deg is not None
        t, th, theta, tq, rs, ok = self._arrays(first, last)
        return DiagnosisInput(began_s, self.params, t, th, theta, tq, rs, ok,
                              self._ref_shape, self.reference_rms_deg, last - first + 1)

    def _floor(self) -> tuple[float, float, float]:
        """The floor (median change of the quiet cycles), its spread (a scaled median
        absolute deviation) and the threshold above which a cycle is out."""
        q = np.asarray(self._quiet)
        floor = float(np.median(q))
        spread = 1.4826 * float(np.median(np.abs(q - floor)))
        s = self.settings
        return floor, spread, max(floor + s.k_sigma * spread, s.min_ratio * floor)

    def _event(self, floor: float) -> ModelEvent:
        cycles = [c for c, _ in self._run]
        dev = np.mean([d for _, d in self._run], axis=0)     # where the change lives
        amp, _ph = harmonics(dev, GRID)
        return ModelEvent(
            kind="within" if self.out_of_model else "mismatch", t=cycles[-1].t_end,
            began_s=cycles[0].t_start, cycles=len(cycles),
            rms_deg=float(np.mean([c.rms_deg for c in cycles])),
            change_deg=float(np.mean([c.change_deg or 0.0 for c in cycles])), floor_deg=floor,
            dominant_harmonic=HARMONICS[int(np.argmax(amp))],
            peak_at_deg=float(np.degrees(GRID[int(np.argmax(np.abs(dev)))])),
            balance_shift_Nm=float(np.mean([c.balance_Nm for c in cycles])))

    def _trim(self) -> None:
        """Keep the samples from the oldest TDC still needed."""
        # With no TDC to go by (a crank standing still), a minute.  The reference's
        # cycles are kept until it is learnt, and the last cycles a diagnosis needs.
        keep = self._bounds[0] if self._bounds else max(len(self._t) - 60_000, 0)
        if self._ref_shape is None:
            if len(self._t) > 600_000 and self._ref:
                # Ten minutes without the reference complete (a crank standing): it
                # starts again when the rider does, rather than holding all of it.
                self._ref, self._spans = [], {}
            keep = keep if not self._ref else 0
        else:
            need = self._cycle - self.settings.diagnosis_cycles - 1
            if self._pending:
                need = min(need, self._pending[0] + 1)
            self._spans = {c: v for c, v in self._spans.items() if c >= need}
            if self._spans:
                keep = min(keep, min(a for a, _ in self._spans.values()) - self._offset)
        if keep > 0:
            for name in ("_t", "_th", "_tq", "_rs", "_ok"):
                setattr(self, name, getattr(self, name)[keep:])
            self._bounds = [b - keep for b in self._bounds]
            self._offset += keep


#: Flagged samples in a row that make a gap (20 ms): shorter runs are bridged.
GAP_SAMPLES = 20


def _after_last_gap(ok: np.ndarray) -> int:
    """The index just after the last run of :data:`GAP_SAMPLES` or more flagged samples
    in ``ok`` (0 when there is none)."""
    bad = np.concatenate([[0], (~ok).astype(np.int8), [0]])
    d = np.diff(bad)
    starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
    long = ends - starts >= GAP_SAMPLES
    return int(ends[long][-1]) if long.any() else 0


def _bridge(x: np.ndarray, good: np.ndarray) -> np.ndarray:
    """``x`` with its non-finite samples replaced by linear interpolation."""
    if good.all() or not good.any():
        return np.where(good, x, 0.0) if not good.any() else x
    idx = np.arange(len(x))
    return np.interp(idx, idx[good], x[good])


def drive_params(nominal: Any) -> DriveParams:
    """The monitor's drive from a recording's nominal model
    (:class:`contract.drive.NominalDrive`): rigid, or compliant with its K_Eff and
    C_Eff (0 when it gives none)."""
    if nominal.kind == "compliant" and nominal.K_Eff:
        return DriveParams.from_total(nominal.I_Eff, nominal.I_Crk, K_Eff=nominal.K_Eff,
                                      C_Eff=nominal.C_Eff or 0.0)
    return DriveParams.from_total(nominal.I_Eff, nominal.I_Crk)


def replay(rec: Any, t_eff: np.ndarray | None, settings: MonitorSettings | None = None,
           block: int = 100) -> dict[str, Any]:
    """The monitor run over a finished recording (:class:`pipeline.recording.Recording`)
    as it would have run live, ``block`` samples at a time: every cycle judged and every
    event, with the nominal drive and the settings used.  ``t_eff``: the resistance per
    sample (the recorded potentiometer's); the nominal T_Eff when None."""
    p = drive_params(rec.nominal)
    mon = ModelMonitor(p, 1.0 / rec.sample_rate_hz, settings or MonitorSettings())
    n = len(rec.t)
    rs = np.full(n, float(rec.nominal.T_Eff)) if t_eff is None else \
        np.where(np.isfinite(t_eff), t_eff, float(rec.nominal.T_Eff))
    angle = np.degrees(rec.angle) % 360.0
    cycles: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    diagnoses: list[dict[str, Any]] = []
    for i in range(0, n, block):
        sl = slice(i, i + block)
        for x in mon.add(rec.t[sl], angle[sl], rec.torque[sl], rs[sl]):
            if isinstance(x, ModelEvent):
                events.append({**x.to_dict(), "description": x.describe()})
            elif isinstance(x, DiagnosisInput):
                d = diagnose(x, mon.settings)
                diagnoses.append({**d.to_dict(), "description": d.describe()})
            else:
                cycles.append(x.to_dict())
    judged = [c for c in cycles if c["change_deg"] is not None]
    return {
        "source": rec.source, "nominal": rec.nominal.model_dump(),
        "resistance": "recorded T_Eff" if t_eff is not None else "nominal T_Eff",
        "settings": asdict(mon.settings), "cycles_judged": len(judged),
        "reference_cycles": len(cycles) - len(judged),
        "floor_deg": judged[-1]["floor_deg"] if judged else None,
        "reference_rms_deg": mon.reference_rms_deg,
        "events": events, "diagnoses": diagnoses, "cycles": cycles,
        "summary": _summary(len(cycles), judged, events, diagnoses, mon.settings),
    }


def _summary(n: int, judged: list[dict[str, Any]], events: list[dict[str, Any]],
             diagnoses: list[dict[str, Any]], s: MonitorSettings) -> str:
    if not judged:
        return (f"{n} cycles: too few to judge (the reference needs {s.reference_cycles}, "
                f"after a window of {s.window_cycles})")
    left = [e for e in events if e["kind"] == "mismatch"]
    if not left:
        return (f"{len(judged)} cycles judged after {n - len(judged)} of reference: none "
                f"changed from it beyond the threshold ({judged[-1]['threshold_deg']:.3f}°, "
                f"floor {judged[-1]['floor_deg']:.3f}°)")
    said = (f"{len(judged)} cycles judged after {n - len(judged)} of reference: the rig left "
            f"its model {len(left)} time(s), first at t = {left[0]['began_s']:.1f} s")
    if not diagnoses:
        return said + " (too few cycles after it to diagnose)"
    d = diagnoses[0]
    return said + "; " + {"identified": "diagnosed as a change of " + (d["effect"] or ""),
                          "ambiguous": "its diagnosis is ambiguous",
                          "unexplained": "its diagnosis found no known change"}[d["verdict"]]
