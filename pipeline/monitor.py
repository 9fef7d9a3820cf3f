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

    def __post_init__(self) -> None:
        for name in ("window_cycles", "reference_cycles", "consecutive", "clear_cycles",
                     "floor_memory"):
            if getattr(self, name) < 1:
                raise ConfigError(f"monitor setting {name}={getattr(self, name)!r}: "
                                  "expected a whole number >= 1")
        if self.reference_cycles < 5:
            raise ConfigError(f"monitor setting reference_cycles={self.reference_cycles}: "
                              "expected >= 5 (a floor needs a spread)")
        if not (self.k_sigma > 0 and self.min_ratio >= 1):
            raise ConfigError("monitor settings: expected k_sigma > 0 and min_ratio >= 1")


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

    # ------------------------------------------------------------------ input
    def add(self, t: np.ndarray, angle_deg: np.ndarray, torque: np.ndarray,
            t_eff: np.ndarray, ok: np.ndarray | None = None
            ) -> list[CycleMismatch | ModelEvent]:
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
        out: list[CycleMismatch | ModelEvent] = []
        W = self.settings.window_cycles
        while len(self._bounds) > W:
            out += self._judge(self._bounds[0], self._bounds[W], self._bounds[W - 1])
            self._bounds.pop(0)
        self._trim()
        return out

    # ------------------------------------------------------------------ judging
    def _judge(self, i0: int, i1: int, c0: int) -> list[CycleMismatch | ModelEvent]:
        """The window of samples [i0, i1) whose last cycle is [c0, i1)."""
        s, p = self.settings, self.params
        sl = slice(i0, i1)
        th, tq, rs, ok = self._th[sl], self._tq[sl], self._rs[sl], self._ok[sl]
        last = i1 - c0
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
        if ref:
            self._ref.append((shape, balance))
            if len(self._ref) >= s.reference_cycles:
                self.bias_Nm = float(np.median([b for _, b in self._ref]))
                self._ref_shape = np.mean([sh for sh, _ in self._ref], axis=0)
                self._quiet = [_rms(sh - self._ref_shape) for sh, _ in self._ref]
            return [CycleMismatch(self._cycle, t0, t1, cadence, rms, None, tuple(amp),
                                  tuple(ph), math.degrees(theta[k]), 0.0, None, None, False)]
        assert self._ref_shape is not None
        dev = shape - self._ref_shape
        change = _rms(dev)
        floor, spread, thr = self._floor()
        above = change > thr
        c = CycleMismatch(self._cycle, t0, t1, cadence, rms, change, tuple(amp), tuple(ph),
                          math.degrees(theta[k]), balance - self.bias_Nm, floor, thr, above)
        out: list[CycleMismatch | ModelEvent] = [c]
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
            self.out_of_model = not self.out_of_model
            self._run = []
        return out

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
        # With no TDC to go by (a crank standing still), a minute.
        keep = self._bounds[0] if self._bounds else max(len(self._t) - 60_000, 0)
        if keep:
            for name in ("_t", "_th", "_tq", "_rs", "_ok"):
                setattr(self, name, getattr(self, name)[keep:])
            self._bounds = [b - keep for b in self._bounds]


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
    for i in range(0, n, block):
        sl = slice(i, i + block)
        for x in mon.add(rec.t[sl], angle[sl], rec.torque[sl], rs[sl]):
            if isinstance(x, ModelEvent):
                events.append({**x.to_dict(), "description": x.describe()})
            else:
                cycles.append(x.to_dict())
    judged = [c for c in cycles if c["change_deg"] is not None]
    return {
        "source": rec.source, "nominal": rec.nominal.model_dump(),
        "resistance": "recorded T_Eff" if t_eff is not None else "nominal T_Eff",
        "settings": asdict(mon.settings), "cycles_judged": len(judged),
        "reference_cycles": len(cycles) - len(judged),
        "floor_deg": judged[-1]["floor_deg"] if judged else None,
        "events": events, "cycles": cycles,
        "summary": _summary(len(cycles), judged, events, mon.settings),
    }


def _summary(n: int, judged: list[dict[str, Any]], events: list[dict[str, Any]],
             s: MonitorSettings) -> str:
    if not judged:
        return (f"{n} cycles: too few to judge (the reference needs {s.reference_cycles}, "
                f"after a window of {s.window_cycles})")
    left = [e for e in events if e["kind"] == "mismatch"]
    if not left:
        return (f"{len(judged)} cycles judged after {n - len(judged)} of reference: none "
                f"changed from it beyond the threshold ({judged[-1]['threshold_deg']:.3f}°, "
                f"floor {judged[-1]['floor_deg']:.3f}°)")
    return (f"{len(judged)} cycles judged after {n - len(judged)} of reference: the rig left "
            f"its model {len(left)} time(s), first at t = {left[0]['began_s']:.1f} s")
