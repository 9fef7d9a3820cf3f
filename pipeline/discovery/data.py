"""A recording as a batch of crank cycles, for vectorised simulation.

Each cycle is one row of a ``(C, L)`` matrix (padded, with a mask).  Its
angle is taken relative to the cycle's first sample, and its time from that
sample.  Cycles are grouped into blocks of consecutive revolutions that
alternate between fitting and validation, so both sets cover every cadence
plateau and condition.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np
from scipy.ndimage import uniform_filter1d

from contract.errors import AnalysisError
from pipeline import cycles as cy
from pipeline.recording import Recording

TWO_PI = 2 * math.pi
#: The band over which :func:`wiener_gain` estimates the signal's power, Hz.
WIENER_WIDTH_HZ = 0.5
#: A bin this many times the noise's power is a line, smoothed on its own.
LINE_POWER = 10.0


@dataclass
class CycleBatch:
    t: np.ndarray          # (C, L) s from the cycle's first sample
    theta: np.ndarray      # (C, L) measured angle relative to the first sample, rad
    phase: np.ndarray      # (C, L) crank angle from TDC, rad in [0, 2π)
    torque: np.ndarray     # (C, L) measured torque, N·m
    index: np.ndarray      # (C, L) sample index into the recording
    mask: np.ndarray       # (C, L) True for real samples
    cadence: np.ndarray    # (C,) rpm
    omega: np.ndarray      # (C,) mean crank speed, rad/s
    k: np.ndarray          # (C,) revolution number
    fold: np.ndarray       # (C,) 0 = fit, 1 = validation
    dt: float
    full_torque: np.ndarray
    source: str
    speed: np.ndarray | None = None   # (C, L) smoothed measured crank speed, rad/s
    cut: float = 0.0                  # crank angle where cycles start, rad
    sigma_theta: float = 0.0          # white angle noise, rad
    sigma_torque: float = 0.0         # white torque noise, N·m
    noise_gain: np.ndarray | None = None  # per rfft bin: the smoother the torque went through

    @property
    def n(self) -> int:
        return self.t.shape[0]

    def torque_shifted(self, delay_s: float) -> np.ndarray:
        """Torque at t + delay: what the angle saw if the channel lags by ``delay_s`` (a
        low-passed channel is modelled on the simulated angle: ``models.mismatch``)."""
        if delay_s == 0:
            return self.torque
        return np.where(self.mask, self.torque_at(self.index + delay_s / self.dt), 0.0)

    def torque_at(self, x: np.ndarray) -> np.ndarray:
        """The recording's torque at fractional sample indices ``x`` (any shape; linear
        between samples, held beyond the ends)."""
        full = self.full_torque
        return np.interp(x.ravel(), np.arange(len(full)), full).reshape(np.shape(x))


def reversal_share(b: CycleBatch, smooth_s: float = 0.02) -> float:
    """The share of samples at which the measured crank torque, averaged over
    ``smooth_s`` (so that its noise does not cross zero for it), is negative."""
    n = max(1, round(smooth_s / b.dt))
    sm = uniform_filter1d(b.full_torque[np.isfinite(b.full_torque)], n, mode="nearest")
    return float((sm < 0).mean()) if len(sm) else 0.0


def cut_angle(rec: Recording) -> float:
    """The crank angle (rad) where the mean torque peaks.  Cycles for discovery
    start there: the clutch is surely engaged and the drive in its most
    predictable state, unlike at TDC where a freewheel may be slipping."""
    ok = np.isfinite(rec.angle) & np.isfinite(rec.torque)
    ph = np.mod(rec.angle[ok], TWO_PI)
    bins = np.minimum((ph / TWO_PI * 72).astype(int), 71)
    s = np.bincount(bins, rec.torque[ok], 72)
    n = np.bincount(bins, minlength=72)
    prof = s / np.maximum(n, 1)
    return float((np.argmax(prof) + 0.5) * TWO_PI / 72)


def build(rec: Recording, block: int = 3, min_cycles: int = 12) -> CycleBatch:
    """Segment ``rec`` into complete cycles (from :func:`cut_angle`) with finite torque."""
    torque = rec.torque
    cut = cut_angle(rec)
    cycles = [c for c in cy.segment_cycles(rec.t, rec.angle - cut)
              if np.isfinite(torque[c.i0:c.i1 + 1]).all()]
    # A revolution taking more than twice the median period is a stall, not
    # pedalling; it would also set the padded length of every row.
    if cycles:
        med = float(np.median([c.period for c in cycles]))
        cycles = [c for c in cycles if c.period <= 2.0 * med]
    if len(cycles) < min_cycles:
        raise AnalysisError(f"{rec.source}: {len(cycles)} complete cycles, need {min_cycles} "
                            "for discovery")
    lens = np.array([c.i1 - c.i0 + 1 for c in cycles])
    C, L = len(cycles), int(lens.max())
    idx = np.zeros((C, L), np.int64)
    mask = np.zeros((C, L), bool)
    for i, c in enumerate(cycles):
        n = lens[i]
        idx[i, :n] = np.arange(c.i0, c.i0 + n)
        idx[i, n:] = c.i0 + n - 1
        mask[i, :n] = True
    t = np.where(mask, rec.t[idx] - rec.t[idx[:, :1]], 0.0)
    theta = np.where(mask, rec.angle[idx] - rec.angle[idx[:, :1]], 0.0)
    ks = np.array([c.k for c in cycles])
    phase = np.mod(rec.angle[idx], TWO_PI)
    # Alternate blocks of consecutive revolutions between fit and validation.
    fold = ((ks - ks[0]) // block) % 2
    periods = np.array([c.period for c in cycles])
    omega = TWO_PI / periods
    return CycleBatch(t=t, theta=theta, phase=phase, torque=np.where(mask, torque[idx], 0.0),
                      index=idx, mask=mask, cadence=60.0 / periods, omega=omega,
                      k=ks, fold=fold, dt=1.0 / rec.sample_rate_hz, full_torque=torque,
                      source=rec.source, speed=smooth_speed(t, theta, mask, omega),
                      cut=cut, sigma_theta=white_noise(theta, mask),
                      sigma_torque=white_noise(np.where(mask, torque[idx], 0.0), mask))


def white_noise(y: np.ndarray, mask: np.ndarray) -> float:
    """White measurement noise of a signal (quantisation, sensor noise) without
    any drive model: the robust scale of its 4th differences, which pass white
    noise with variance 70·σ² and suppress the drive's content (crank harmonics,
    the drivetrain's tens-of-hertz ringing) by orders of magnitude."""
    d4 = y[:, 4:] - 4 * y[:, 3:-1] + 6 * y[:, 2:-2] - 4 * y[:, 1:-3] + y[:, :-4]
    ok = mask[:, 4:] & mask[:, :-4]
    v = d4[ok]
    if v.size == 0:
        return 0.0
    mad = float(np.median(np.abs(v - np.median(v))))
    return 1.4826 * mad / float(np.sqrt(70.0))


def wiener_gain(x: np.ndarray, sigma: float, dt: float, width_hz: float = WIENER_WIDTH_HZ
                ) -> np.ndarray:
    """The zero-phase Wiener smoother's gain per ``rfft`` bin of ``x``, against white
    noise of standard deviation ``sigma``: 1 − N·σ²/P, clipped to [0, 1], with P the
    signal's power averaged over ``width_hz`` (at least 21 bins), or a line's own
    power where it stands clear of the noise (:data:`LINE_POWER`).  The smoothed
    signal is the conditional mean of the true one given the measured one, so its
    error is uncorrelated with it: a model driven by it is fitted without the
    errors-in-variables bias, where driven by a plain low-pass it is not (the
    low-pass deletes true content and the fit makes up for it)."""
    n = len(x)
    X = np.fft.rfft(x - x.mean())
    bins = max(21, 2 * round(width_hz * n * dt / 2) + 1)
    X2 = np.abs(X) ** 2
    lam = n * sigma ** 2
    tiny = np.finfo(float).tiny
    H = np.clip(1.0 - lam / np.maximum(uniform_filter1d(X2, bins, mode="nearest"), tiny), 0.0, 1.0)
    # A line (a crank harmonic) is diluted by the average; a bin LINE_POWER times
    # the noise's mean power is content beyond doubt (noise reaches it with odds
    # e^-LINE_POWER) and keeps its own gain.
    H = np.where(X2 > LINE_POWER * lam, np.maximum(H, 1.0 - lam / np.maximum(X2, tiny)), H)
    H[0] = 1.0
    return H


def wiener_smoothed(b: CycleBatch) -> CycleBatch:
    """The batch driven by its Wiener-smoothed torque (:func:`wiener_gain`), carrying
    the gain; samples without a torque are bridged linearly for the transform only."""
    x = np.asarray(b.full_torque, float).copy()
    bad = ~np.isfinite(x)
    if bad.all():
        raise AnalysisError(f"{b.source}: no finite torque to smooth")
    if bad.any():
        i = np.arange(len(x))
        x[bad] = np.interp(i[bad], i[~bad], x[~bad])
    H = wiener_gain(x, b.sigma_torque, b.dt)
    sm = np.fft.irfft(H * np.fft.rfft(x - x.mean()), len(x)) + x.mean()
    sm[bad] = np.nan
    return replace(b, full_torque=sm, torque=np.where(b.mask, sm[b.index], 0.0),
                   noise_gain=H)


_K = TypeVar("_K")
_V = TypeVar("_V")


def keep(cache: dict[_K, _V], key: _K, value: _V, most: int) -> _V:
    """``value``, stored under ``key`` in a small cache of at most ``most`` entries,
    the oldest taken out (tolerating another thread's doing the same)."""
    while len(cache) >= most:
        try:
            del cache[next(iter(cache))]
        except (KeyError, StopIteration, RuntimeError):
            break
    cache[key] = value
    return value


_DRAWS: dict[tuple[bytes, float, int, int], np.ndarray] = {}
_DRAWS_KEPT = 8


def filtered_white(H: np.ndarray, sigma: float, n: int, seed: int) -> np.ndarray:
    """White noise of standard deviation ``sigma`` and length ``n`` through the gain
    ``H`` (per ``rfft`` bin): what a smoother of that gain leaves of the noise.
    Read-only: the last few draws are kept, as every evaluation of a debiased cost
    draws the same two (judging.debias_damping)."""
    key = (hashlib.blake2b(np.ascontiguousarray(H).tobytes(), digest_size=16).digest(),
           float(sigma), int(n), int(seed))
    hit = _DRAWS.get(key)
    if hit is not None:
        return hit
    w = np.random.default_rng(seed).normal(0.0, sigma, n)
    out = np.fft.irfft(H * np.fft.rfft(w), n)
    out.flags.writeable = False
    return keep(_DRAWS, key, out, _DRAWS_KEPT)


def smooth_speed(t: np.ndarray, theta: np.ndarray, mask: np.ndarray, omega: np.ndarray,
                 nh: int = 8) -> np.ndarray:
    """Crank speed per cycle from a least-squares fit of the angle with a
    quadratic trend and ``nh`` harmonics (never by differencing the encoder)."""
    out = np.zeros_like(t)
    for i in range(t.shape[0]):
        m = mask[i]
        tt = t[i, m]
        w = omega[i]
        cols = [np.ones_like(tt), tt, tt * tt]
        dcols = [np.zeros_like(tt), np.ones_like(tt), 2 * tt]
        for n in range(1, nh + 1):
            cols += [np.cos(n * w * tt), np.sin(n * w * tt)]
            dcols += [-n * w * np.sin(n * w * tt), n * w * np.cos(n * w * tt)]
        coef, *_ = np.linalg.lstsq(np.column_stack(cols), theta[i, m], rcond=None)
        out[i, m] = np.column_stack(dcols) @ coef
    return out


def on_phase_grid(batch: CycleBatch, y: np.ndarray, npts: int = 120) -> np.ndarray:
    """Resample each cycle's ``y`` onto a normalised-time grid, ``(C, npts)``."""
    grid = np.arange(npts) / npts
    out = np.empty((batch.n, npts))
    for i in range(batch.n):
        m = batch.mask[i]
        tt = batch.t[i, m] / batch.t[i, m][-1]
        out[i] = np.interp(grid, tt, y[i, m])
    return out


def detrended_grid(b: CycleBatch, y: np.ndarray, npts: int = 360) -> np.ndarray:
    """Each cycle's ``y`` on ``npts`` points of normalised time, less its own straight
    line (the drift a revolution's initial conditions leave), ``(C, npts)``."""
    g = on_phase_grid(b, y, npts)
    tau = np.arange(npts) / npts
    X = np.column_stack([np.ones(npts), tau])
    coef, *_ = np.linalg.lstsq(X, g.T, rcond=None)
    return g - (X @ coef).T
