"""Where a mismatch is, and what to call it in plain words."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.discovery import data as dd
from pipeline.discovery import effects as fx
from pipeline.discovery.models import Spec

if TYPE_CHECKING:
    from pipeline.discovery.engine import Discovery

DEG = 180.0 / math.pi
NH = 6


def _harm(g: np.ndarray) -> np.ndarray:
    return 2 * (np.fft.rfft(g, axis=1) / g.shape[1])[:, 1:NH + 1]


def locate(b: dd.CycleBatch, mism: np.ndarray, spec: Spec) -> dict[str, Any]:
    """Describe a mismatch: crank-angle profile, harmonics, conditions."""
    E = dd.detrended_grid(b, mism)                     # mismatch, rad
    S = dd.detrended_grid(b, np.where(b.mask, b.theta - mism, 0.0))  # model's own prediction
    Tq = dd.detrended_grid(b, b.torque)
    En, Sn, Tn = _harm(E), _harm(S), _harm(Tq)
    mean_E = E.mean(axis=0)
    bins = 36
    prof = mean_E.reshape(bins, -1).mean(axis=1) * DEG
    per_h: list[dict[str, Any]] = []
    for n in range(NH):
        ratio = (Sn[:, n] + En[:, n]).mean() / Sn[:, n].mean() if abs(Sn[:, n].mean()) > 0 else 0
        # Does the mismatch at this harmonic follow the torque cycle by cycle,
        # or stay put at a fixed crank angle?  Regress E_n on T_n across cycles.
        X = np.column_stack([Tn[:, n], np.ones(b.n)])
        coef, *_ = np.linalg.lstsq(X, En[:, n], rcond=None)
        fit_t = X[:, 0] * coef[0]
        locked = abs(coef[1]) ** 2
        torque_part = float(np.mean(np.abs(fit_t) ** 2))
        per_h.append({
            "harmonic": n + 1,
            "mismatch_amplitude_deg": float(abs(En[:, n].mean()) * DEG),
            # What noise alone would leave at this harmonic in the mean over the
            # revolutions: the standard error of the mean of its per-revolution values.
            "noise_amplitude_deg": float(np.sqrt(np.mean(np.abs(En[:, n] - En[:, n].mean()) ** 2)
                                                 / max(b.n - 1, 1)) * DEG),
            "model_gain_error_db": float(20 * np.log10(abs(ratio))) if ratio else None,
            "model_phase_error_deg": float(np.degrees(np.angle(ratio))) if ratio else None,
            "locked_to": "crank angle" if locked > 2 * torque_part else "torque",
        })
    strongest = max(per_h, key=lambda h: float(h["mismatch_amplitude_deg"] or 0.0))
    # Conditions: cadence groups (5 rpm) and low-torque phases.
    cad_groups = {}
    for g in np.unique(np.round(b.cadence / 5) * 5):
        sel = np.abs(b.cadence - g) < 2.5
        cad_groups[f"{g:.0f}"] = float(np.sqrt(np.mean(E[sel] ** 2)) * DEG)
    low = Tq + np.nanmean(dd.on_phase_grid(b, b.torque), axis=1, keepdims=True) < 2.0
    low_share = float(low.mean())
    d_E = np.abs(np.diff(E, axis=1, append=E[:, :1]))
    low_power = float((d_E[low] ** 2).sum() / max((d_E ** 2).sum(), 1e-30)) if low.any() else 0.0
    return {
        "rms_deg": float(np.sqrt(np.mean(E ** 2)) * DEG),
        "crank_angle_profile_deg": {"bin_deg": 10, "mean_mismatch": prof.tolist()},
        "peak_crank_angle_deg": float((np.argmax(np.abs(prof)) + 0.5) * 10),
        "harmonics": per_h,
        "by_cadence_rpm": cad_groups,
        "low_torque": {"share_of_cycle": low_share, "share_of_mismatch_change": low_power},
        "dominant": {"harmonic": strongest["harmonic"],
                     "amplitude_deg": strongest["mismatch_amplitude_deg"],
                     "crank_angle_deg": float((np.argmax(np.abs(prof)) + 0.5) * 10),
                     "locked_to": strongest["locked_to"]},
    }


#: The unit of every parameter an effect reports (``describe_effect``'s ``params``).
PARAM_UNITS = {"K_Eff": "N·m/rad", "C_Eff": "N·m·s/rad", "damping_ratio": "",
               "threshold_Nm": "N·m", "I_Crk": "kg·m²", "backlash_deg": "°", "T0": "N·m",
               "c1": "N·m·s/rad", "c2": "N·m·s²/rad²", "I_Eff": "kg·m²", "gain": "×",
               "cutoff_hz": "Hz", "amplitude_Nm": "N·m", "order": "× crank",
               "phase_deg": "°", "delay_s": "s"}


def describe_effect(a: dict[str, Any], b: dd.CycleBatch, noise: float) -> dict[str, Any]:
    """An accepted effect as reported: its parameters, their standard errors, what it
    did to the held-out error, and the evidence in words (``Effect.describe``)."""
    f = a["fit"]
    name = a["name"]
    se = f.stderr
    effect = fx.get(name)
    params, evidence = effect.describe(f, b)
    undetermined = effect.undetermined(f)
    out = {"name": name, "params": params,
           "stderr": {k: se[k] for k in params if k in se},
           **({"undetermined": undetermined} if undetermined else {}),
           "rms_before_deg": a["before_rms_deg"],
           "rms_after_deg": a.get("step_rms_deg", f.val_rms_deg),
           "z": a["z"], "relative_improvement": a["rel"], "evidence": evidence}
    if a.get("rival") and effect.confusable != a["rival"]:
        # A confusable pair is weighed, and its alternative named, by the engine.
        out["ambiguous_with"] = a["rival"]
        out["evidence"] += (f"; {a['rival']} fits almost as well (a confusable pair): a recording "
                            "at another cadence or inertia would separate them")
    return out


def describe_damping_range(zr: dict[str, Any], zeta: float) -> str:
    """An undetermined damping ratio (judging.damping_range), in words."""
    lo, hi = zr["range"]
    lag = zr.get("lag_range")
    again = ""
    if zr.get("beside") == "delay_s" and lag:
        again = f", with the delay chosen again at each ({1e3 * lag[0]:.1f}–{1e3 * lag[1]:.1f} ms)"
    elif zr.get("beside") == "cutoff_hz" and lag:
        again = f", with the low-pass chosen again at each ({lag[0]:.1f}–{lag[1]:.1f} Hz)"
    return (f"; its damping ratio ζ {zeta:.3f} is not determined by this recording: any ζ "
            f"from {lo:.3f} to {hi:.3f} fits it as well{again} (paired per-cycle test, "
            "z < 3, on the noise-compensated cost). Below the chain's mode a damping "
            "trades against a torque lag; a recording at a cadence nearer the mode, or "
            "with less torque noise, narrows it")


def describe_lag_range(zr: dict[str, Any]) -> str:
    """A torque lag left open by an undetermined damping (judging.damping_range)."""
    lo, hi = zr["lag_range"]
    span = (f"{1e3 * lo:.1f}–{1e3 * hi:.1f} ms" if zr["beside"] == "delay_s"
            else f"{lo:.1f}–{hi:.1f} Hz")
    return (f"; with the chain's damping undetermined it is not determined apart from it "
            f"either: {span} along the trade fits as well")


def _a(effect: str) -> str:
    """The effect's name in words, with its article."""
    name = effect.replace("_", " ")
    return f"{'an' if name[0] in 'aeiou' else 'a'} {name}"


def _partial(u: dict[str, Any]) -> str:
    """Library effects that would take a part of the unexplained mismatch, in words."""
    ps = u.get("partial_fits") or []
    if not ps:
        return ""
    def one(p: dict[str, Any]) -> str:
        head = f"{_a(p['effect'])} (" + ", ".join(f"{k} {v:.4g}" for k, v in p["params"].items())
        if p.get("slope") is not None:
            return (head + ") would take a share that stays put more than it follows its "
                    f"own prediction from one revolution to the next (slope "
                    f"{p['slope']:.2f} ± {p['slope_se']:.2f}; the cause gives 1, a mismatch "
                    "locked to the crank angle 0)")
        return head + f") would take {100 * p['share_of_mismatch']:.0f} % of it, less than is left"

    said = "; ".join(one(p) for p in ps)
    return (f" Fitted to it, {said}: so not named — it fits a part of something the library "
            "does not hold.")


def _drift(u: dict[str, Any]) -> str:
    """Library effects whose constants drift through the recording, in words."""
    ds = u.get("drifting") or []
    if not ds:
        return ""
    said = "; ".join(_one_drift(d) for d in ds)
    return (f" {said[0].upper()}{said[1:]}: a constant of the drive or its sensors does not "
            "change through a recording or with cadence, so it is not named (a clock "
            "drifting, a part warming up, or a mismatch locked to the crank angle, such as "
            "a crosstalk between force channels or an eccentric encoder, which a delay or "
            "a low-pass mimics at one cadence).")


def _one_drift(d: dict[str, Any]) -> str:
    head = f"{_a(d['effect'])} would fit, but its {d['param']} is "
    if d.get("against") == "cadence":
        vals = ", ".join(f"{v:.4g}" for v in d["values"])
        cads = ", ".join(f"{c:.0f}" for c in d["cadence_rpm"])
        return (f"{head}{vals} at {cads} rpm (it scales as cadence^{d['slope']:.2f} ± "
                f"{d['slope_se']:.2f})")
    return (f"{head}{d['first_half']:.4g} over the recording's first half "
            f"({d['cadence_rpm'][0]:.0f} rpm) and {d['second_half']:.4g} over its second "
            f"({d['cadence_rpm'][1]:.0f} rpm), z {d['z']:.1f}")


def _where(u: dict[str, Any]) -> str:
    """Where unexplained structure lives, in words: non-crank lines first (they are
    what the noise floor would otherwise hide), then the crank orders."""
    out = ""
    lines = u.get("non_synchronous") or []
    if lines:
        ls = ", ".join(f"{ln['order']:.2f} (≈ {ln['amplitude_deg']:.3f}°)" for ln in lines[:3])
        out += (f" It holds line(s) at {ls} crank orders, which are not locked to the crank: "
                "a load turning with another part of the drive (a wheel, a flywheel) at that "
                "many turns per crank turn.")
    out += (f" Its synchronous part is strongest at harmonic {u.get('harmonic')} "
            f"(≈ {u.get('amplitude_deg', 0):.3f}°), peaks near "
            f"{u.get('crank_angle_deg', 0):.0f}° of crank angle and is locked to "
            f"{u.get('locked_to')}.")
    return out


def summary_text(d: Discovery) -> str:
    return _summary(d) + _limits(d.detection_limits) + _profiled(d.profiles)


def _profiled(ps: list[dict[str, Any]]) -> str:
    """Each profiled quantity's two sides (pipeline.discovery.profiles): what the
    recording rules out with the rest of the model refitted."""
    def share(p: dict[str, Any], v: float) -> str:
        return f"{100 * (v / p['nominal'] - 1):+.0f} %"

    said = []
    for p in ps:
        lo, hi = p["interval"]
        what = "a torque-sensor gain error" if p["param"] == "gain" else "an inertia error"
        if p["told"]:
            said.append(f"{what} beyond ±2 % is ruled out")
        elif lo is None and hi is None:
            said.append(f"{what} is not bounded within the profile's −20 % to +25 %")
        else:
            sides = " or ".join(x for x in (
                (f"at {share(p, lo)} or below" if lo is not None else ""),
                (f"at {share(p, hi)} or above" if hi is not None else "")) if x)
            said.append(f"{what} is ruled out only {sides}")
    if not said:
        return ""
    return (" With the rest of the model refitted at each size (a profile): "
            + "; ".join(said) + ".")


def _limits(ls: list[dict[str, Any]]) -> str:
    """What an explained recording could not have shown, in words."""
    if not ls:
        return ""
    said = ", ".join(fx.get(x["effect"]).limit_words(x["limit"]) for x in ls)
    cut = 100 * ls[0]["needs_cut"]
    return (f" Being explained does not rule out smaller effects: this recording could not "
            f"have shown {said} (each "
            f"would change the mismatch by less than the acceptance test's {cut:.0f} % cut "
            "needs, even with the rest of the model held; the true limits lie beyond).")


def _summary(d: Discovery) -> str:
    before, after, noise = d.base.val_rms_deg, d.final.val_rms_deg, d.noise_floor_deg
    clip = (d.unexplained or {}).get("clipped")
    if clip is not None and clip["refused"]:
        return clip["words"]
    if not d.effects:
        if d.residual_explained:
            return (f"The nominal model matches the recording to {before:.3f}° rms on held-out "
                    f"cycles, at the noise floor ({noise:.3f}°): no effect is claimed.")
        u = d.unexplained or {}
        if u.get("floor_unreliable"):
            return (f"The nominal model misses {before:.3f}° rms on held-out cycles, and no "
                    f"noise floor can be given: {u['floor_unreliable']}." + _where(u) + _drift(u))
        if before <= 1.35 * noise and u.get("non_synchronous"):
            return (f"The nominal model matches the crank-synchronous content ({before:.3f}° rms "
                    f"on held-out cycles, noise floor {noise:.3f}°), but the recording holds "
                    "structure that no effect in the library explains." + _where(u) + _drift(u))
        return (f"The nominal model misses structure ({before:.3f}° rms against a noise floor of "
                f"{noise:.3f}°) that no effect in the library explains." + _where(u)
                + _drift(u) + _partial(u))
    parts = []
    for e in d.effects:
        maybe = "" if e.get("identified", True) or not e.get("confusable_with") else \
            " (or its confusable alternative, below)"
        parts.append(f"{e['name'].replace('_', ' ')}{maybe}: {e['evidence']}")
    alt = "".join(" " + a["words"] for a in d.alternatives)
    verb = "Together they cut" if len(d.effects) > 1 else "It cuts"
    tail = (f"{verb} the held-out mismatch from {before:.3f}° to {after:.3f}° rms"
            + (f", which is at the noise floor ({noise:.3f}°)." if d.residual_explained
               else f"; the noise floor is {noise:.3f}°."))
    if not d.residual_explained and d.unexplained:
        if d.unexplained.get("floor_unreliable"):
            tail = (f"{verb} the held-out mismatch from {before:.3f}° to {after:.3f}° rms, but "
                    f"no noise floor can be given: {d.unexplained['floor_unreliable']}.")
        tail += (" Structure remains that the library does not explain." + _where(d.unexplained)
                 + _drift(d.unexplained) + _partial(d.unexplained))
    return "The nominal model is missing " + "; ".join(parts) + ". " + tail + alt
