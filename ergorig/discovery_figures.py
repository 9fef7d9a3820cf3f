"""Plots of a discovery: mismatch vs crank angle, harmonics, and the fit."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pipeline.discovery import Discovery
from pipeline.discovery import data as dd
from pipeline.discovery.describe import detrended_grid

DEG = 180 / math.pi


def _grid(d: Discovery, y: np.ndarray) -> np.ndarray:
    return detrended_grid(d.batch, y, 360) * DEG


def report(d: Discovery, out: Path) -> dict[str, str]:
    out.mkdir(parents=True, exist_ok=True)
    b = d.batch
    val = b.fold == 1
    stem = Path(d.source).stem
    paths = {}
    # Mismatch vs crank angle.  Cycles start where the mean torque peaks; map
    # the grid back onto crank angle from TDC.
    cut_deg = float(np.degrees(b.cut))
    ang = (np.arange(360) + cut_deg) % 360
    order = np.argsort(ang)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, m, color in (("nominal model", d.base.mism, "tab:red"),
                            ("with discovered effects", d.final.mism, "tab:blue")):
        g = _grid(d, m)[val]
        mu, sd = g.mean(axis=0)[order], g.std(axis=0)[order]
        ax.plot(ang[order], mu, color=color, label=f"{label}: rms {np.sqrt(np.mean(g ** 2)):.3f}°")
        ax.fill_between(ang[order], mu - sd, mu + sd, alpha=0.2, color=color)
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_xlabel("crank angle from TDC (deg)")
    ax.set_ylabel("mismatch, recorded − simulated (deg)")
    ax.set_xticks(range(0, 361, 45))
    ax.set_title(f"{stem}: held-out mismatch (mean ± sd over cycles)")
    ax.legend()
    fig.tight_layout()
    paths["mismatch"] = str(out / f"{stem}-mismatch.png")
    fig.savefig(paths["mismatch"], dpi=110)
    plt.close(fig)
    # Harmonic gain and phase errors, before and after.
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for label, loc, mk in (("nominal", d.location_before, "o-"),
                           ("discovered", d.location_after, "s-")):
        h = loc["harmonics"]
        n = [x["harmonic"] for x in h]
        a1.plot(n, [x["model_gain_error_db"] or 0 for x in h], mk, label=label)
        a2.plot(n, [x["model_phase_error_deg"] or 0 for x in h], mk, label=label)
    a1.set_ylabel("gain, recorded/model (dB)")
    a2.set_ylabel("phase, recorded − model (deg)")
    a2.set_xlabel("harmonic of the crank revolution")
    for a in (a1, a2):
        a.axhline(0, color="0.5", lw=0.8)
        a.legend()
    a1.set_title(f"{stem}: harmonic errors of the crank-angle response")
    fig.tight_layout()
    paths["harmonics"] = str(out / f"{stem}-harmonics.png")
    fig.savefig(paths["harmonics"], dpi=110)
    plt.close(fig)
    # Trajectory fit, as in the paper's Fig. 3: measured residual vs models.
    meas = _grid(d, np.where(b.mask, b.theta, 0.0))[val].mean(axis=0)[order]
    base = _grid(d, np.where(b.mask, b.theta - d.base.mism, 0.0))[val].mean(axis=0)[order]
    fin = _grid(d, np.where(b.mask, b.theta - d.final.mism, 0.0))[val].mean(axis=0)[order]
    tq = dd.on_phase_grid(b, b.torque, 360)[val].mean(axis=0)[order]
    fig, (t1, t2) = plt.subplots(2, 1, figsize=(7, 7), sharex=True)
    t1.plot(ang[order], tq, "k")
    t1.set_ylabel("crank torque (N·m)")
    t2.plot(ang[order], meas, "k", lw=2, label="recorded")
    t2.plot(ang[order], base, ":", color="tab:red", lw=2, label="nominal model")
    t2.plot(ang[order], fin, "--", color="tab:blue", lw=2, label="with discovered effects")
    t2.set_ylabel("crank angle variation (deg)")
    t2.set_xlabel("crank angle from TDC (deg)")
    t2.set_xticks(range(0, 361, 45))
    t2.legend()
    t1.set_title(f"{stem}: averaged held-out cycle")
    fig.tight_layout()
    paths["trajectories"] = str(out / f"{stem}-trajectories.png")
    fig.savefig(paths["trajectories"], dpi=110)
    plt.close(fig)
    return paths
