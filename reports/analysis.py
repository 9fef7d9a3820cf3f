"""Figures like the paper's: Figs. 3/4 (trajectories) and Fig. 5 (Bode).

Drawn with matplotlib's Agg backend into PNG files.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pipeline.analyze import Analysis, model_bode_curves
from pipeline.transfer import RAD2DEG, transition_rpm

STYLE = {"measured": dict(color="black", lw=2.0, label="experiment"),
         "rigid": dict(color="tab:red", ls=":", lw=2.0, label="noncompliant model"),
         "compliant": dict(color="tab:blue", ls="--", lw=2.0, label="compliant model")}


def trajectories(a: Analysis, path: Path, title: str) -> Path:
    """Crank torque on top, crank-angle residual below (the paper's Figs. 3/4)."""
    rc = a.rc
    ang = rc.tau * 360.0
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    ax1.plot(ang, rc.torque_smooth, **STYLE["measured"])
    ax1.fill_between(ang, rc.torque - rc.torque_sd, rc.torque + rc.torque_sd, color="0.85",
                     label="±1 sd over cycles")
    ax1.plot(ang, a.rigid.torque, **STYLE["rigid"])
    ax1.plot(ang, a.compliant.torque, **STYLE["compliant"])
    ax1.set_ylabel("crank torque (N·m)")
    # Legends beside the axes: inside they covered the second torque peak.
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=8)
    ax2.plot(ang, rc.residual_smooth * RAD2DEG, **STYLE["measured"])
    ax2.plot(ang, a.rigid.residual * RAD2DEG,
             **{**STYLE["rigid"], "label": f"noncompliant, rms {a.rigid.rms_deg:.3f}°"})
    ax2.plot(ang, a.compliant.residual * RAD2DEG,
             **{**STYLE["compliant"], "label": f"compliant, rms {a.compliant.rms_deg:.3f}°"})
    ax2.set_ylabel("crank angle residual (deg)")
    ax2.set_xlabel("crank angle from TDC (deg)")
    ax2.set_xticks(range(0, 361, 90))
    ax2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=8)
    fig.suptitle(f"{title}\n{rc.cadence_rpm:.1f} rpm, mean torque {rc.torque.mean():.1f} N·m, "
                 f"10 cycles")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _pm(value: float, se: float | None, fmt: str) -> str:
    """``value ± se`` (the standard error when the fit gave one)."""
    return f"{value:{fmt}}" + (f" ± {se:{fmt}}" if se is not None and np.isfinite(se) else "")


def bode(analyses: list[tuple[str, Analysis]], path: Path) -> Path:
    """Gain and phase of residual/torque against cadence (the paper's Fig. 5)."""
    fig, axes = plt.subplots(2, len(analyses), figsize=(6 * len(analyses), 7), squeeze=False,
                             sharex=True)
    top = max([120.0] + [1.05 * float(a.response.cadence_rpm.max())
                         for _, a in analyses if len(a.response.cadence_rpm)])
    rpm = np.linspace(10, top, 400)
    for col, (title, a) in enumerate(analyses):
        curves = model_bode_curves(a, rpm)
        g_ax, p_ax = axes[0, col], axes[1, col]
        pts = a.response
        sel = pts.harmonic == 2
        g_ax.plot(pts.cadence_rpm[sel], pts.gain_db[sel], "k^", ms=6, label="experiment")
        p_ax.plot(pts.cadence_rpm[sel], pts.phase_deg[sel], "k^", ms=6)
        for name in ("rigid", "compliant"):
            g, ph = curves[name]
            st = {k: v for k, v in STYLE[name].items() if k != "label"}
            g_ax.plot(rpm, g, **st, label=STYLE[name]["label"])
            p_ax.plot(rpm, ph, **st)
        cp = a.compliant.params
        wz = transition_rpm(cp.K_Eff, cp.I_Eff)
        for ax in (g_ax, p_ax):
            ax.axvline(wz, color="0.6", lw=1, label=f"ω_z ≈ {wz:.0f} rpm (eq. 7, fitted K, I)")
        p_ax.annotate(f"ω_z ≈ {wz:.0f} rpm", (wz, 10), xytext=(4, 0), textcoords="offset points",
                      fontsize=8, color="0.4", va="center")
        se = a.response_fit.stderr
        g_ax.set_title(f"{title}\nfit: I = {_pm(cp.I_Eff, se.get('I_Eff'), '.2f')} kg·m², "
                       f"K = {_pm(cp.K_Eff, se.get('K_Eff'), '.0f')} N·m/rad,\n"
                       f"C = {_pm(cp.C_Eff, se.get('C_Eff'), '.2f')} N·m·s/rad", fontsize=10)
        g_ax.set_ylabel("gain (dB re 1°/N·m)")
        p_ax.set_ylabel("phase (deg)")
        p_ax.set_ylim(-200, 20)
        p_ax.set_xlabel("cadence (rpm)")
        g_ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
