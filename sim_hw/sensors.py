"""The virtual rig's sensors: what hardware does to the truth.

The encoder quantises the crank angle to its counts and reads ``tdc_offset_deg`` at
true TDC (and an eccentric mount adds a 1/rev error).  The two pedal dynamometers
report normal and tangential force on the pedal surface, with noise (white and
red), offsets, drift, a full scale at which they clip, and the concealed effects a
rig can hide: a lag of the whole dynamometer path (with a clock that drifts), a
low-pass, a gain error, a normal-to-tangential crosstalk.  The brake potentiometer
is noisy.  Every random draw comes from the rig's one generator, in a fixed order.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from pipeline.crank import pedal_forces
from sim_hw.config import SensorConfig
from sim_hw.plant import DT

TWO_PI = 2 * math.pi


@dataclass
class Readings:
    """One block of sensor readings, one row a sample."""

    crank_deg: np.ndarray       # the encoder's angle, deg in [0, 360)
    pedal_r_deg: np.ndarray     # pedal angles against the crank arms, deg
    pedal_l_deg: np.ndarray
    forces: np.ndarray          # (n, 4): normal and tangential, right then left, N
    saturated_r: np.ndarray     # 1.0 where a channel of that dynamometer clipped
    saturated_l: np.ndarray


class Sensors:
    """``full_scale_N``: what a dynamometer channel can report (its DBC range)."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, full_scale_N: float,
                 crank_length_m: float):
        self.cfg = cfg
        self.rng = rng
        self.full_scale_N = full_scale_N
        self.L = crank_length_m
        # The force channels' history, long enough for the largest lag and for an hour
        # of clock drift.
        self._keep = 64 + math.ceil(cfg.clock_drift_ppm * 3.6)
        self._history: deque[np.ndarray] = deque(maxlen=self._keep)
        self._lowpass_state: np.ndarray | None = None
        self._red_state: np.ndarray | None = None

    def read(self, t: np.ndarray, theta1: np.ndarray, forces: np.ndarray) -> Readings:
        """Readings of a block: times ``t`` (s), the true crank angle ``theta1`` (rad)
        and the rider's forces, ``(n, 6)`` rows of :meth:`sim_hw.rider.Rider.forces`
        (per leg: crank-frame torque components and the pedal angle)."""
        s, L = self.cfg, self.L
        meas = theta1 + math.radians(s.tdc_offset_deg)
        if s.encoder_eccentricity_deg:
            meas = meas + math.radians(s.encoder_eccentricity_deg) * np.sin(
                theta1 - math.radians(s.encoder_eccentricity_phase_deg))
        counts = np.floor(meas / TWO_PI * s.encoder_counts).astype(np.int64) % s.encoder_counts
        crank_deg = counts * (360.0 / s.encoder_counts)
        # A lagging torque channel: the whole dynamometer path (forces and the pedal
        # angles they are resolved with) lags the crank angle.
        forces = self._delayed(forces, t)
        if s.torque_lowpass_hz:
            # A concealed first-order filter on the crank-frame force components (the
            # pedal angles they are resolved with are not filtered), so the crank torque
            # the daemon computes is the true one filtered.
            forces = forces.copy()
            cols = [0, 1, 3, 4]
            forces[:, cols] = self._lowpass(forces[:, cols], s.torque_lowpass_hz)
        phi_r = np.degrees(np.mod(forces[:, 2], TWO_PI))
        phi_l = np.degrees(np.mod(forces[:, 5], TWO_PI))
        # Dynamometers: what the foot applies to the pedal surface.
        fn_r, ft_r = pedal_forces(forces[:, 0] / L, forces[:, 1] / L, forces[:, 2])
        fn_l, ft_l = pedal_forces(forces[:, 3] / L, forces[:, 4] / L, forces[:, 5])
        ch = np.column_stack([fn_r, ft_r, fn_l, ft_l])
        if s.force_crosstalk:
            ch[:, 1] += s.force_crosstalk * ch[:, 0]
            ch[:, 3] += s.force_crosstalk * ch[:, 2]
        if s.torque_gain != 1.0:
            ch = ch * s.torque_gain
        ch = ch + np.asarray(s.force_offset_N) + np.outer(t, s.force_drift_N_per_s)
        if s.force_noise_N > 0:
            ch = ch + self.rng.normal(0.0, s.force_noise_N, ch.shape)
        if s.force_noise_colored_N > 0:
            ch = ch + self.red_noise(len(t), s.force_noise_colored_N, s.force_noise_corner_hz)
        # A dynamometer beyond its range clips and says so (Status bit 0).
        full = self.full_scale_N
        sat_r = ((np.abs(ch[:, 0]) > full) | (np.abs(ch[:, 1]) > full)).astype(float)
        sat_l = ((np.abs(ch[:, 2]) > full) | (np.abs(ch[:, 3]) > full)).astype(float)
        return Readings(crank_deg, phi_r, phi_l, ch, sat_r, sat_l)

    def pot(self, true_V: float, noise_V: float) -> float:
        """One potentiometer reading of ``true_V``, within its ADC's 0–6.5 V."""
        v = true_V + (self.rng.normal(0.0, noise_V) if noise_V else 0.0)
        return min(max(v, 0.0), 6.5)

    def red_noise(self, n: int, sd: float, fc: float) -> np.ndarray:
        """First-order (red) noise of stationary ``sd`` on the four force channels:
        x[k] = a·x[k−1] + sd·√(1−a²)·w[k], a = exp(−2π·fc·dt), its state kept between
        blocks.  Strain-gauge amplifiers drift slowly and are white above their corner."""
        a = math.exp(-2 * math.pi * fc * DT)
        w = self.rng.normal(0.0, sd * math.sqrt(1 - a * a), (n, 4))
        if self._red_state is None:
            self._red_state = self.rng.normal(0.0, sd, 4)
        y, _ = lfilter([1.0], [1.0, -a], w, axis=0, zi=(a * self._red_state)[None, :])
        self._red_state = y[-1].copy()
        return np.asarray(y)

    def _lowpass(self, ch: np.ndarray, fc: float) -> np.ndarray:
        """y[k] = y[k−1] + a·(x[k] − y[k−1]), a = 1 − exp(−2π·fc·dt): the exact
        discretisation of a first-order low-pass, its state kept between blocks."""
        a = 1.0 - math.exp(-2 * math.pi * fc * DT)
        y = np.empty_like(ch)
        prev = ch[0].copy() if self._lowpass_state is None else self._lowpass_state
        for k in range(len(ch)):
            prev = prev + a * (ch[k] - prev)
            y[k] = prev
        self._lowpass_state = prev
        return y

    def _delayed(self, ch: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The force channels ``torque_delay_s`` late, and later by ``clock_drift_ppm``
        per second of recording (samples, fractional: linear interpolation)."""
        s = self.cfg
        d = (s.torque_delay_s + 1e-6 * s.clock_drift_ppm * t) / DT
        if not d.any():
            self._history.extend(ch[-self._keep:])   # a lag may start later
            return ch
        hist = np.array(self._history) if self._history else np.repeat(ch[:1], 0, axis=0)
        full = np.vstack([hist, ch]) if len(hist) else ch
        idx = np.arange(len(hist), len(full)) - d
        idx = np.clip(idx, 0, len(full) - 1)
        out = np.column_stack([np.interp(idx, np.arange(len(full)), full[:, j])
                               for j in range(full.shape[1])])
        self._history.extend(ch)
        return out
