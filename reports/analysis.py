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


def second_harmonic_cadence(omega: np.ndarray) -> np.ndarray:
    """The cadence (rpm) whose 2nd harmonic is at ``omega`` (rad/s).  The models are
    linear, so a point of the h-th harmonic at cadence c sits on Fig. 5's axis at
    c·h/2: a single-cadence recording's 2nd, 4th and 6th harmonics are three points."""
    return np.asarray(omega, float) * 60.0 / (2 * 2 * np.pi)


def bode(analyses: list[tuple[str, Analysis]], path: Path) -> Path:
    """Gain and phase of residual/torque against cadence (the paper's Fig. 5)."""
    fig, axes = plt.subplots(2, len(analyses), figsize=(max(6 * len(analyses), 7.5), 8),
                             squeeze=False, sharex=True)
    top = max([120.0] + [1.05 * float(second_harmonic_cadence(a.response.omega).max())
                         for _, a in analyses if len(a.response.cadence_rpm)])
    rpm = np.linspace(10, top, 400)
    marks = {2: ("k^", "experiment, 2nd harmonic"), 4: ("ks", "experiment, 4th harmonic"),
             6: ("kD", "experiment, 6th harmonic")}
    for col, (title, a) in enumerate(analyses):
        curves = model_bode_curves(a, rpm)
        g_ax, p_ax = axes[0, col], axes[1, col]
        pts = a.response
        x = second_harmonic_cadence(a.response.omega)
        for h in sorted(set(pts.harmonic.tolist())):
            sel = pts.harmonic == h
            mk, label = marks.get(h, ("ko", f"experiment, harmonic {h}"))
            g_ax.plot(x[sel], pts.gain_db[sel], mk, ms=6, mfc="none" if h != 2 else "k",
                      label=label + (f" (at {h}/2 × cadence)" if h != 2 else ""))
            # Phase shown in [-200°, 160°): -339.6° is +20.4°, not off the axes.
            p_ax.plot(x[sel], (pts.phase_deg[sel] + 200.0) % 360.0 - 200.0, mk, ms=6,
                      mfc="none" if h != 2 else "k")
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
        i_text = (f"{_pm(cp.I_Eff, se['I_Eff'], '.2f')} kg·m²" if "I_Eff" in se
                  else f"{cp.I_Eff:.2f} kg·m² (given, not fitted)")
        g_ax.set_title(f"{title}\nfit: I = {i_text}, "
                       f"K = {_pm(cp.K_Eff, se.get('K_Eff'), '.0f')} N·m/rad,\n"
                       f"C = {_pm(cp.C_Eff, se.get('C_Eff'), '.2f')} N·m·s/rad", fontsize=10)
        g_ax.set_ylabel("gain (dB re 1°/N·m)")
        p_ax.set_ylabel("phase (deg)")
        shown = (np.asarray(pts.phase_deg) + 200.0) % 360.0 - 200.0
        p_ax.set_ylim(-200, max(20.0, float(shown.max(initial=0.0)) + 15.0))
        p_ax.set_xlabel("cadence (rpm) whose 2nd harmonic has the frequency")
    # One legend under the plots, covering none of the data.
    handles, labels = axes[0, -1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.11, 1, 1))
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
