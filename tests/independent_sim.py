"""A compliant-truth recorder written independently of sim_hw: its own ODE
(scipy's solve_ivp on eq. 2 typed in again here), its own rider, its own noise,
writing the interchange CSV + sidecar as another lab would.

The ODE takes seconds; a recording asked for again with the same arguments (in
the same test process) is written from the first one's text."""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml
from scipy.integrate import solve_ivp


def record(path: Path, *, I_Eff: float, K: float, C: float, I_crk: float = 0.08,
           rpm: float = 60.0, T_res: float = 18.0, seconds: float = 25.0, seed: int = 3,
           counts: int = 10000, torque_noise: float = 0.4) -> Path:
    csv, sidecar = _texts(I_Eff, K, C, I_crk, rpm, T_res, seconds, seed, counts, torque_noise)
    path.write_text(csv)
    path.with_suffix(".yaml").write_text(sidecar)
    return path


@lru_cache(maxsize=16)
def _texts(I_Eff: float, K: float, C: float, I_crk: float, rpm: float, T_res: float,
           seconds: float, seed: int, counts: int, torque_noise: float) -> tuple[str, str]:
    rng = np.random.default_rng(seed)
    I_ref = I_Eff - I_crk
    w_t = rpm * 2 * math.pi / 60
    # A rider whose torque has its own shape: peak near 85°, some 1st harmonic.
    def torque(th: float, w1: float) -> float:
        x = th - 1.5
        return (T_res * (1 + 0.62 * math.cos(2 * x) + 0.08 * math.cos(x) + 0.05 * math.cos(4 * x))
                + 2.0 * I_Eff * (w_t - w1))

    def f(t: float, s: np.ndarray) -> list[float]:
        th1, th2, w1, w2 = s
        spring = K * (th1 - th2) + C * (w1 - w2)
        return [w1, w2, (torque(th1, w1) - spring) / I_crk, (spring - T_res) / I_ref]

    s0 = [0.0, -T_res / K, w_t, w_t]
    warm = solve_ivp(f, (0, 6.0), s0, max_step=1e-3, rtol=1e-8, atol=1e-10)
    t = np.arange(0, seconds, 1e-3)
    sol = solve_ivp(f, (0, seconds), warm.y[:, -1], t_eval=t, max_step=1e-3, rtol=1e-8,
                    atol=1e-10)
    th = sol.y[0] - sol.y[0][0] + 0.1
    tq = np.array([torque(a, w) for a, w in zip(th + sol.y[0][0] - 0.1, sol.y[2], strict=True)])
    ang = (np.floor(th / (2 * math.pi) * counts) / counts * 360.0) % 360.0
    tq_meas = tq + rng.normal(0, torque_noise, len(tq))
    rows = "".join(f"{a:.4f},{b:.5f},{c:.4f}\n" for a, b, c in zip(t, ang, tq_meas, strict=True))
    return "t_s,crank_angle_deg,crank_torque_Nm\n" + rows, yaml.safe_dump({
        "sample_rate_hz": 1000,
        "model": {"kind": "rigid", "I_Eff": I_Eff, "T_Eff": T_res, "I_Crk": I_crk}})
