"""Stability of the flywheel servo's speed loop against the two-mass resonance (pure).

The servo's torque ``T_m`` acts on the load (flywheel) side of the compliant
drive; the crank, with the rider's torque as a disturbance, hangs on the
drivetrain spring.  From the load equations (paper eq. 2 with the crank free)

    G(s) = ω₂/T_m = 1 / ( s·[ I_L + I_c·(C s + K) / (I_c s² + C s + K) ] )

which is a single inertia ``I_c + I_L`` well below the two-mass frequency
``√(K/I_c)`` and ``I_L`` well above it, with an antiresonance/resonance pair
in between.  The loop is ``L = (K_p + K_i/s) · 1/(1 + s τ_m) · e^{−s T_d} · G``
(PI speed loop, current-loop lag, the delay of one 1 kHz sample).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Margins:
    crossover_hz: float
    phase_margin_deg: float
    gain_margin_db: float          # inf when the phase never reaches −180° below 500 Hz
    two_mass_hz: float             # √(K/I_c)/2π: the crank's mode against the spring
    loop_gain_at_two_mass_db: float


def speed_loop(s: np.ndarray, kp: float, ki: float, tau_m: float, delay: float, I_c: float,
               I_L: float, K: float, C: float) -> np.ndarray:
    G = 1.0 / (s * (I_L + I_c * (C * s + K) / (I_c * s * s + C * s + K)))
    return (kp + ki / s) / (1.0 + s * tau_m) * np.exp(-s * delay) * G


def speed_loop_margins(kp: float, ki: float, tau_m: float, I_c: float, I_L: float, K: float,
                       C: float, delay: float = 0.001) -> Margins:
    f = np.logspace(-1, np.log10(500.0), 200_000)
    L = speed_loop(2j * np.pi * f, kp, ki, tau_m, delay, I_c, I_L, K, C)
    mag = np.abs(L)
    ph = np.unwrap(np.angle(L))
    i = int(np.argmax(mag < 1.0))                       # first gain crossover
    pm = 180.0 + float(np.degrees(ph[i]))
    below = np.flatnonzero(np.degrees(ph) <= -180.0)
    gm = float("inf") if len(below) == 0 else -20 * float(np.log10(mag[below[0]]))
    f2 = float(np.sqrt(K / I_c) / (2 * np.pi))
    j = int(np.argmin(np.abs(f - f2)))
    return Margins(float(f[i]), pm, gm, f2, 20 * float(np.log10(mag[j])))
