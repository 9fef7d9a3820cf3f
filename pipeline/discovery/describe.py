"""Where a mismatch is, and what to call it in plain words."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.discovery import data as dd
from pipeline.discovery.models import Spec
from pipeline.transfer import transition_rpm

if TYPE_CHECKING:
    from pipeline.discovery.engine import Discovery

DEG = 180.0 / math.pi
NH = 6


def detrended_grid(b: dd.CycleBatch, y: np.ndarray, npts: int = 360) -> np.ndarray:
    g = dd.on_phase_grid(b, y, npts)
    tau = np.arange(npts) / npts
    X = np.column_stack([np.ones(npts), tau])
    coef, *_ = np.linalg.lstsq(X, g.T, rcond=None)
    return g - (X @ coef).T


def _harm(g: np.ndarray) -> np.ndarray:
    return 2 * (np.fft.rfft(g, axis=1) / g.shape[1])[:, 1:NH + 1]


def locate(b: dd.CycleBatch, mism: np.ndarray, spec: Spec) -> dict[str, Any]:
    """Describe a mismatch: crank-angle profile, harmonics, conditions."""
    E = detrended_grid(b, mism)                     # mismatch, rad
    S = detrended_grid(b, np.where(b.mask, b.theta - mism, 0.0))  # model's own prediction
    Tq = detrended_grid(b, b.torque)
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


def _fmt(v: float, se: float | None, unit: str, digits: int = 0) -> str:
    if se is not None and math.isfinite(se) and se > 0:
        return f"{v:.{digits}f} ± {se:.{digits}f} {unit}"
    return f"{v:.{digits}f} {unit}"


def describe_effect(a: dict[str, Any], b: dd.CycleBatch, noise: float) -> dict[str, Any]:
    f = a["fit"]
    name = a["name"]
    v = f.spec.values
    se = f.stderr
    params: dict[str, float] = {}
    if name == "drivetrain_compliance":
        params = {"K_Eff": v["K_Eff"], "C_Eff": f.spec.C, "damping_ratio": v["zeta"]}
        wz = transition_rpm(v["K_Eff"], f.spec.I_Eff)
        above = float(np.median(b.cadence)) > wz
        change = "flips from 180° to 0°" if above else "keeps 180° but its gain falls"
        k_nom = f.spec.nominal.get("K_Eff", math.inf)
        k_se = se.get("K_Eff") or 0.0
        if math.isfinite(k_nom) and abs(v["K_Eff"] - k_nom) <= max(2 * k_se, 0.01 * k_nom):
            c_nom = f.spec.nominal.get("C_Eff", 0.0)
            evidence = (f"the drivetrain's damping is {_fmt(f.spec.C, None, 'N·m·s/rad', 2)}, not "
                        f"the nominal {c_nom:.2f} (damping ratio {v['zeta']:.3f}); its stiffness "
                        f"is the nominal one ({_fmt(v['K_Eff'], se.get('K_Eff'), 'N·m/rad')})")
        elif math.isfinite(k_nom):
            wz0 = transition_rpm(k_nom, f.spec.I_Eff)
            evidence = (f"the drivetrain's stiffness is "
                        f"{_fmt(v['K_Eff'], se.get('K_Eff'), 'N·m/rad')}, not the nominal "
                        f"{k_nom:.0f}: the transition ω_z moves from {wz0:.0f} to {wz:.0f} rpm "
                        f"(cadence {np.median(b.cadence):.0f} rpm)")
        else:
            evidence = (f"the residual's phase against torque {change}"
                        f" (transition ω_z ≈ {wz:.0f} rpm, cadence {np.median(b.cadence):.0f} "
                        f"rpm); a torsional compliance of "
                        f"{_fmt(v['K_Eff'], se.get('K_Eff'), 'N·m/rad')} between crank and load "
                        "explains it")
    elif name == "freewheel_decoupling":
        params = {"threshold_Nm": v["threshold_Nm"], "I_Crk": v["I_Crk"]}
        thr_se = se.get("threshold_Nm")
        if thr_se is not None and math.isfinite(thr_se):
            slips = f"that slips below {_fmt(v['threshold_Nm'], thr_se, 'N·m', 2)} "
            unknown = ""
        else:
            # Its cost is flat over a wide range: fits from other starts leave it anywhere
            # in it at the same held-out error (docs/discovery.md, Limits).
            slips = ""
            unknown = (f"; the torque below which it slips is not determined by this "
                       f"recording (fitted at {v['threshold_Nm']:.2f} N·m, with no standard "
                       "error)")
        evidence = ("the mismatch is confined to the low-torque phases near TDC/BDC: a one-way "
                    f"clutch {slips}with a crank-side inertia of {v['I_Crk']:.3f} kg·m² "
                    f"explains it{unknown}")
    elif name == "drivetrain_backlash":
        params = {"backlash_deg": v["backlash_deg"], "K_Eff": f.spec.K, "C_Eff": f.spec.C}
        evidence = (f"the crank torque reverses ({100 * dd.reversal_share(b):.0f} % of the "
                    "samples), and where it does the crank side crosses a free play of "
                    f"{_fmt(v['backlash_deg'], se.get('backlash_deg'), '°', 2)} in the chain "
                    f"(a dead zone of ± half of it; stiffness {f.spec.K:.0f} N·m/rad outside "
                    "it) on its own inertia before the load takes it up")
    elif name == "speed_dependent_resistance":
        params = {"T0": v["T0"], "c1": v["c1"], "c2": v["c2"]}
        kind = "aerodynamic (quadratic)" if v["c2"] * 40 > v["c1"] * 6 else "viscous (linear)"
        evidence = ("the cycle-mean torque balance drifts with cadence; T_Eff = "
                    f"{v['T0']:.2f} + {v['c1']:.3f}·ω + {v['c2']:.4f}·ω² N·m fits it ({kind})")
    elif name == "inertia_error":
        ratio = v["I_Eff"] / f.spec.nominal["I_Eff"]
        params = {"I_Eff": v["I_Eff"]}
        evidence = (f"the mismatch is proportional to the model's own prediction, the same at "
                    "every harmonic with no phase error: I_Eff is "
                    f"{_fmt(v['I_Eff'], se.get('I_Eff'), 'kg·m²', 3)}, "
                    f"{100 * (ratio - 1):+.1f} % from nominal")
    elif name == "torque_sensor_gain":
        params = {"gain": v["gain"]}
        evidence = (f"the mismatch is proportional to the model's own prediction, the same at "
                    "every harmonic with no phase error: the torque channel reads "
                    f"{_fmt(v['gain'], se.get('gain'), '×', 3)} the true torque "
                    f"({100 * (v['gain'] - 1):+.1f} %)")
    elif name == "sensor_lowpass":
        params = {"cutoff_hz": v["cutoff_hz"]}
        evidence = ("a phase error that grows with harmonic number while the gain falls: the "
                    "torque channel is low-passed (first order) at "
                    f"{_fmt(v['cutoff_hz'], se.get('cutoff_hz'), 'Hz', 1)}")
    elif name == "periodic_load":
        amp = math.hypot(v["load_a_Nm"], v["load_b_Nm"])
        params = {"amplitude_Nm": amp, "order": v["load_order"],
                  "phase_deg": math.degrees(math.atan2(v["load_b_Nm"], v["load_a_Nm"]))}
        evidence = (f"a line at crank order {v['load_order']:.3f}, not a crank harmonic, that "
                    "runs on from one revolution to the next: a load periodic in the wheel's "
                    f"(or flywheel's) rotation, {amp:.2f} N·m at the crank, explains it "
                    f"(wheel-to-crank ratio {v['load_order']:.3f})")
    elif name == "sensor_delay":
        params = {"delay_s": v["delay_s"]}
        evidence = ("a phase error that grows linearly with harmonic number, gain unchanged: the "
                    f"torque channel lags the angle channel by {1e3 * v['delay_s']:.1f} "
                    f"± {1e3 * se.get('delay_s', 0):.1f} ms")
    else:
        evidence = ""
    out = {"name": name, "params": params,
           "stderr": {k: se[k] for k in params if k in se},
           # A clutch's threshold without a standard error: a value, not a finding.
           **({"undetermined": ["threshold_Nm"]} if name == "freewheel_decoupling" and not
              math.isfinite(se.get("threshold_Nm", math.inf)) else {}),
           "rms_before_deg": a["before_rms_deg"],
           "rms_after_deg": a.get("step_rms_deg", f.val_rms_deg),
           "z": a["z"], "relative_improvement": a["rel"], "evidence": evidence}
    if a.get("rival") and {name, a["rival"]} not in ({"inertia_error", "torque_sensor_gain"},
                                                      {"sensor_delay", "sensor_lowpass"}):
        out["ambiguous_with"] = a["rival"]
        out["evidence"] += (f"; {a['rival']} fits almost as well (a confusable pair): a recording "
                            "at another cadence or inertia would separate them")
    return out


def describe_damping_range(zr: dict[str, Any], zeta: float) -> str:
    """An undetermined damping ratio (engine.damping_range), in words."""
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
    """A torque lag left open by an undetermined damping (engine.damping_range)."""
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


LIMIT_WORDS = {
    "inertia_error": lambda x: f"an inertia error under {100 * x:.0f} %",
    "torque_sensor_gain": lambda x: f"a torque-sensor gain error under {100 * x:.1f} %",
    "sensor_delay": lambda x: f"a torque-channel delay under {1e3 * x:.1f} ms",
    "sensor_lowpass": lambda x: f"a torque-channel low-pass above {x:.0f} Hz",
    "drivetrain_compliance": lambda x: f"a chain compliance stiffer than {x:.0f} N·m/rad",
}


def _limits(ls: list[dict[str, Any]]) -> str:
    """What an explained recording could not have shown, in words."""
    if not ls:
        return ""
    said = ", ".join(LIMIT_WORDS[x["effect"]](x["limit"]) for x in ls)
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
