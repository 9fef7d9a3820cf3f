"""Plots of a discovery: where the mismatch lives, and the fit.

* ``*-mismatch.png``: held-out mismatch against crank angle, before and after,
  over one revolution as discovery cuts it: from its cut (at the mean torque's
  peak) to the next, where each revolution's own initial state is removed, so
  the plot's ends, not its middle, are the cut;
* ``*-harmonics.png``: the mismatch's amplitude per crank harmonic against the
  noise floor, and the model's gain and phase errors;
* ``*-spectrum.png``: the final mismatch's spectrum in crank orders, crank
  orders and the lines away from them marked;
* ``*-conditions.png``: the mismatch per revolution against cadence, and per
  sample against the sign of the torque;
* ``*-trajectories.png``: the averaged held-out revolution, as the paper's Fig. 3;
* ``*-profiles.png`` (where profiles were taken): each profiled quantity (the
  dynamometers' gain, the inertia) against the held-out error with the rest refitted,
  the points the held-out test rules out marked, and a named parameter along it.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pipeline.discovery import Discovery
from pipeline.discovery import data as dd
from pipeline.discovery.spectrum import order_spectrum

DEG = 180 / math.pi


def _grid(d: Discovery, y: np.ndarray) -> np.ndarray:
    return dd.detrended_grid(d.batch, y, 360) * DEG


def spectrum_found(lines: list) -> str:
    """What the spectrum's title says it shows: red marks only where there are lines."""
    if not lines:
        return "no line away from the crank's orders found"
    return f"red: {len(lines)} line{'s' if len(lines) != 1 else ''} not locked to the crank"


def _crank_axis(ax: plt.Axes, cut_deg: float) -> None:
    """An x axis over one revolution from its cut, labelled in crank angle from TDC."""
    ticks = np.arange(math.ceil(cut_deg / 45) * 45, cut_deg + 360.1, 45)
    ax.set_xticks(ticks, [f"{t % 360:.0f}" for t in ticks])
    ax.set_xlim(cut_deg, cut_deg + 359)
    ax.set_xlabel(f"crank angle from TDC (deg)\none revolution as discovery cuts it: from "
                  f"{cut_deg:.0f}° (the torque's peak) round to it", fontsize=9)


def _legend_below(fig: plt.Figure, ax: plt.Axes) -> None:
    """One legend under the plots, covering none of the data."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))


def report(d: Discovery, out: Path) -> dict[str, str]:
    out.mkdir(parents=True, exist_ok=True)
    b = d.batch
    val = b.fold == 1
    stem = Path(d.source).stem
    paths = {}
    # Mismatch vs crank angle, over a revolution as discovery cuts it (from where the
    # mean torque peaks to the next): continuous within, the cut at the plot's ends.
    cut_deg = float(np.degrees(b.cut))
    x = np.arange(360) + cut_deg
    fig, ax = plt.subplots(figsize=(8, 5))
    for label, m, color in (("nominal model", d.base.mism, "tab:red"),
                            ("with discovered effects", d.final.mism, "tab:blue")):
        g = _grid(d, m)[val]
        mu, sd = g.mean(axis=0), g.std(axis=0)
        ax.plot(x, mu, color=color, label=f"{label}: rms {np.sqrt(np.mean(g ** 2)):.3f}°")
        ax.fill_between(x, mu - sd, mu + sd, alpha=0.2, color=color)
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_ylabel("mismatch, recorded − simulated (deg)")
    _crank_axis(ax, cut_deg)
    ax.set_title(f"{stem}\nheld-out mismatch against crank angle (mean ± sd over revolutions)",
                 fontsize=10)
    _legend_below(fig, ax)
    paths["mismatch"] = str(out / f"{stem}-mismatch.png")
    fig.savefig(paths["mismatch"], dpi=110)
    plt.close(fig)
    # Harmonic gain and phase errors, before and after.
    fig, (a0, a1, a2) = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for label, loc, mk in (("nominal", d.location_before, "o-"),
                           ("discovered", d.location_after, "s-")):
        h = loc["harmonics"]
        n = [x["harmonic"] for x in h]
        a0.plot(n, [x["mismatch_amplitude_deg"] for x in h], mk, label=label)
        a1.plot(n, [x["model_gain_error_db"] or 0 for x in h], mk, label=label)
        a2.plot(n, [x["model_phase_error_deg"] or 0 for x in h], mk, label=label)
    hf = d.location_after["harmonics"]
    a0.plot([x["harmonic"] for x in hf], [x["noise_amplitude_deg"] for x in hf], "k--", lw=1,
            label="noise floor at each harmonic (s.e. of the mean over revolutions)")
    a0.set_ylabel("mismatch amplitude (deg)")
    a0.set_yscale("log")
    a1.set_ylabel("gain, recorded/model (dB)")
    a2.set_ylabel("phase, recorded − model (deg)")
    a2.set_xlabel("harmonic of the crank revolution")
    for a in (a1, a2):
        a.axhline(0, color="0.5", lw=0.8)
    for a in (a0, a1, a2):
        a.legend(fontsize=8)
    a0.set_title(f"{stem}\nthe mismatch per crank harmonic, and the model's errors", fontsize=10)
    fig.tight_layout()
    paths["harmonics"] = str(out / f"{stem}-harmonics.png")
    fig.savefig(paths["harmonics"], dpi=110)
    plt.close(fig)
    # The final mismatch in crank orders: what is locked to the crank, and what is not.
    orders, pw, _ = order_spectrum(b, d.final.mism)
    amp = np.sqrt(2 * pw) * DEG
    sel = (orders > 0) & (orders <= 12.5)
    fig, ax = plt.subplots(figsize=(8, 4.2))
    ax.semilogy(orders[sel], np.maximum(amp[sel], 1e-6), color="tab:blue", lw=0.8)
    for k in range(1, 13):
        ax.axvline(k, color="0.8", lw=0.8, zorder=0)
    lines = d.non_synchronous.get("lines", [])
    for ln in lines:
        ax.annotate(f"{ln['order']:.2f}", (ln["order"], ln["amplitude_deg"]),
                    textcoords="offset points", xytext=(4, 6), color="tab:red", fontsize=8)
        ax.plot([ln["order"]], [ln["amplitude_deg"]], "v", color="tab:red")
    ax.set_xlabel("crank order (grey: the crank's harmonics)")
    ax.set_ylabel("mismatch amplitude (deg)")
    ax.set_title(f"{stem}\nspectrum of the final mismatch ({spectrum_found(lines)})",
                 fontsize=10)
    fig.tight_layout()
    paths["spectrum"] = str(out / f"{stem}-spectrum.png")
    fig.savefig(paths["spectrum"], dpi=110)
    plt.close(fig)
    # Against conditions: cadence per revolution, torque sign per sample.
    fig, (c1, c2) = plt.subplots(1, 2, figsize=(10, 4))
    for label, m, color in (("nominal model", d.base.mism, "tab:red"),
                            ("with discovered effects", d.final.mism, "tab:blue")):
        per = np.sqrt((m ** 2).sum(axis=1) / b.mask.sum(axis=1)) * DEG
        c1.plot(b.cadence[val], per[val], "o", ms=3, color=color, label=label)
        neg = b.mask & (b.torque < 0)
        pos = b.mask & (b.torque >= 0)
        vals = [np.sqrt(np.mean(m[s_] ** 2)) * DEG if s_.any() else 0.0 for s_ in (neg, pos)]
        off = -0.2 if color == "tab:red" else 0.2
        c2.bar(np.arange(2) + off, vals, width=0.4, color=color, label=label)
    if not (b.mask & (b.torque < 0)).any():
        c2.text(0, 0, "no samples:\nthe torque never went negative", ha="center", va="bottom",
                fontsize=8)
    c1.axhline(d.noise_floor_deg, color="0.3", ls="--", lw=1, label="noise floor")
    c1.set_xlabel("cadence of the revolution (rpm)")
    c1.set_ylabel("held-out mismatch per revolution, rms (deg)")
    c1.set_title("mismatch against cadence")
    c2.set_xticks([0, 1], ["torque < 0", "torque ≥ 0"])
    c2.set_ylabel("mismatch, rms (deg)")
    c2.set_title("mismatch against the sign of the crank torque")
    for a in (c1, c2):
        a.legend(fontsize=8)
    fig.suptitle(stem)
    fig.tight_layout()
    paths["conditions"] = str(out / f"{stem}-conditions.png")
    fig.savefig(paths["conditions"], dpi=110)
    plt.close(fig)
    # Trajectory fit, as in the paper's Fig. 3: measured residual vs models.
    meas = _grid(d, np.where(b.mask, b.theta, 0.0))[val].mean(axis=0)
    base = _grid(d, np.where(b.mask, b.theta - d.base.mism, 0.0))[val].mean(axis=0)
    fin = _grid(d, np.where(b.mask, b.theta - d.final.mism, 0.0))[val].mean(axis=0)
    tq = dd.on_phase_grid(b, b.torque, 360)[val].mean(axis=0)
    fig, (t1, t2) = plt.subplots(2, 1, figsize=(7, 7.6), sharex=True)
    t1.plot(x, tq, "k")
    t1.set_ylabel("crank torque (N·m)")
    t2.plot(x, meas, "k", lw=2, label="recorded")
    t2.plot(x, base, ":", color="tab:red", lw=2, label="nominal model")
    t2.plot(x, fin, "--", color="tab:blue", lw=2, label="with discovered effects")
    t2.set_ylabel("crank angle variation (deg)")
    _crank_axis(t2, cut_deg)
    t1.set_title(f"{stem}\naveraged held-out revolution, recorded and modelled", fontsize=10)
    _legend_below(fig, t2)
    paths["trajectories"] = str(out / f"{stem}-trajectories.png")
    fig.savefig(paths["trajectories"], dpi=110)
    plt.close(fig)
    if d.profiles:
        paths["profiles"] = str(out / f"{stem}-profiles.png")
        profiles_figure(d.profiles, Path(paths["profiles"]), stem)
    return paths


def profiles_figure(ps: list, path: Path, title: str) -> None:
    """Per profiled quantity: the held-out rms against it (the rest refitted at each
    point; ruled-out points hollow) and, beneath, a named parameter along it."""
    fig, axes = plt.subplots(2, len(ps), figsize=(5.2 * len(ps), 6.4), sharex="col",
                             squeeze=False)
    for j, p in enumerate(ps):
        rows = p["profile"]
        v = np.array([r["value"] for r in rows])
        x = v if p["param"] == "gain" else v / p["nominal"]
        rms = np.array([r["val_rms_deg"] for r in rows])
        out = np.array([r["ruled_out"] for r in rows])
        top, bottom = axes[0, j], axes[1, j]
        top.plot(x, rms, "-", color="0.6", lw=1)
        top.plot(x[~out], rms[~out], "o", color="tab:blue", label="left open")
        top.plot(x[out], rms[out], "o", mfc="none", color="tab:red",
                 label="ruled out by the held-out test")
        ref = p["reference"] if p["param"] == "gain" else p["reference"] / p["nominal"]
        top.axvline(ref, color="k", lw=0.8, ls=":", label="the final model (reference)")
        top.set_ylabel("held-out mismatch rms (deg)")
        top.set_title(f"{p['of']}: " + ("told to ±2 %" if p["told"] else "not told to ±2 %"),
                      fontsize=10)
        names = list(rows[0]["params"])
        if names:
            n = "K_Eff" if "K_Eff" in names else names[0]
            y = np.array([r["params"][n] for r in rows])
            bottom.plot(x, y, "-", color="0.6", lw=1)
            bottom.plot(x[~out], y[~out], "o", color="tab:blue")
            bottom.plot(x[out], y[out], "o", mfc="none", color="tab:red")
            bottom.set_ylabel(f"{n} refitted")
        bottom.set_xlabel("gain g (measured ÷ true torque)" if p["param"] == "gain"
                          else "I_Eff ÷ its nominal")
    fig.suptitle(f"{title}\nprofiles: each point refits every other parameter", fontsize=10)
    _legend_below(fig, axes[0, 0])
    fig.savefig(path, dpi=110)
    plt.close(fig)
