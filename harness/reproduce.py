"""``ergorig reproduce``: the paper's experiments on the virtual rig.

Four Table 1 conditions and the 20–100 rpm frequency-response sweep for
both drive configurations, recorded through the daemon's real path and
analysed with :mod:`pipeline.analyze`.  The paper's findings become checks.

The analysis is told what a lab would know, never the simulator's truth: the
nominal I_Eff comes from the planner's equation for the configured flywheel
stage (I_crank + I_fly·ratio², ``emulator_control.config.ErgometerConfig``),
K_Eff and I_Crk are the rig config's, T_Eff is Table 1's.  The simulator may
differ from all of them (``sim_overrides``); the checks then judge what was
measured.

The simulated lab is the paper's, not a tidy one: ``PAPER_LAB`` (a profile of
simulator options, ``sim_hw/profiles/paper-lab.yaml``) gives the rider the
cycle-to-cycle variation of torque shape and timing the paper reports (±4 N·m)
and the sensors coloured force noise and a coarser encoder.  The checks include
the paper's statistics of its own data, so a rig that is tidier, or untidier,
than the paper's lab fails them.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from contract import paper
from contract.config import deep_merge, read_yaml
from contract.errors import CalibrationError
from contract.pools import as_done, process_pool
from emulator_control.config import ErgometerConfig
from pipeline.analysis import fit_cycle
from pipeline.analyze import Analysis, analyze
from pipeline.recording import read_mcap
from pipeline.transfer import RAD2DEG, omega_z, transition_rpm
from rig.config import RigConfig
from rig.virtual import PAPER_LAB, load_sim_config, record_simulation


@dataclass(frozen=True)
class Condition:
    name: str
    title: str
    preset: str
    T_Eff: float
    rpm: float
    seconds: float = 25.0


CASES = (
    Condition("road-60", "Road bicycle 52/17, 60 rpm / 130 W", "road", paper.T_EFF_60RPM, 60),
    Condition("monark-60", "Monark ergometer, 60 rpm / 130 W", "monark", paper.T_EFF_60RPM, 60),
    Condition("road-75", "Road bicycle 52/17, 75 rpm / 225 W", "road", paper.T_EFF_75RPM, 75),
    Condition("monark-75", "Monark ergometer, 75 rpm / 225 W", "monark", paper.T_EFF_75RPM, 75),
)
# The paper's subject pedalled 20–100 rpm.  Each drive's sweep brackets its transition
# with at least two plateaus either side: the road's (25.9 rpm by eq. 7) from 15 rpm,
# the Monark's (114.7) up to 130.
SWEEP_RPM = {"road": (15, 20, 25, 30, 40, 50, 60, 75, 90, 100),
             "monark": (20, 25, 30, 40, 50, 60, 75, 90, 100, 110, 120, 130)}


def sweep_plan(preset: str, settle_s: float = 6.0, cycles: int = 8) -> list[dict[str, float]]:
    return [{"rpm": r, "duration_s": settle_s + cycles * 60.0 / r} for r in SWEEP_RPM[preset]]


# The configured flywheel stage of each drive (ErgometerConfig's defaults).
STAGE_RATIO = {"road": 16.4, "monark": 3.7}


# Flywheel wind friction, N·m·s²/rad² at the flywheel; at the crank it is this × the
# stage ratio³ (0.0088 on the road stage, 1.0e-4 on the Monark's).  The paper's reason
# for the potentiometer: with a large ratio "flywheel wind friction effects become
# important".  The simulated rigs have it; the analysis is never told it.
FLYWHEEL_WIND_C2 = 2.0e-6


def wind_c2(preset: str) -> float:
    return FLYWHEEL_WIND_C2 * STAGE_RATIO[preset] ** 3


@dataclass(frozen=True)
class LabValues:
    """What the lab measured or knows of one drive configuration."""

    K_Eff: float
    sources: dict[str, str]
    calibration: str | None = None          # the wizard's file, used by the daemon
    pot: dict[str, Any] | None = None       # the wizard's pot fit (form, coefficients, …)
    true_pot_curve: tuple[float, float, float] | None = None   # the operator's hand
    K_tol: float = 0.10     # how far a measured K may be from it: 10 %, or the bound the
                            # stiffness step's encoder quantisation allows, if wider


def configured(preset: str) -> LabValues:
    """Without the wizard: the rig config's chain stiffness, the brake set directly."""
    erg = ErgometerConfig()
    return LabValues(K_Eff=erg.chains[0].K_Eff_Nm_per_rad,
                     sources={**_fixed_sources(preset),
                              "K_Eff": f"configured: {erg.chains[0].name}",
                              "T_Eff": "Table 1, set on the simulated brake directly"})


def _fixed_sources(preset: str) -> dict[str, str]:
    erg = ErgometerConfig()
    return {"I_Eff": f"planner: I_crank {erg.crank_side_inertia_kgm2} + I_fly "
                     f"{erg.flywheel_inertia_kgm2} kg·m² × {STAGE_RATIO[preset]}² (the "
                     "configured stage)",
            "I_Crk": "configured: the rig config's drive.I_Crk"}


def nominal(preset: str, T_Eff: float, lab: LabValues | None = None) -> dict[str, Any]:
    """What the analysis is told of a drive: I_Eff by the planner's equation for its
    stage, the rig config's I_Crk, K_Eff as the lab measured (or configured) it, and
    Table 1's T_Eff."""
    erg, rig = ErgometerConfig(), RigConfig()
    lab = lab or configured(preset)
    ratio = STAGE_RATIO[preset]
    return {"kind": "compliant", "T_Eff": T_Eff, "I_Crk": rig.drive.I_Crk,
            "I_Eff": erg.crank_side_inertia_kgm2 + erg.flywheel_inertia_kgm2 * ratio ** 2,
            "K_Eff": lab.K_Eff,
            "K_Eff_source": "measured" if lab.calibration is not None else "configured"}


def _calibrate(job: tuple[str, dict[str, Any], str]) -> tuple[str, LabValues]:
    """The lab's procedure on one drive, with the wizard as CI runs it (``--scripted``
    on the virtual rig, the shipped plans): the pot → T_Eff curve at 60 and 90 rpm,
    then the stiffness step on the locked rear wheel, into one calibration file."""
    from rich.console import Console

    from rig import calibrate

    preset, sim_dict, workdir = job
    d = Path(workdir)
    d.mkdir(parents=True, exist_ok=True)
    sim_file = d / f"rig-{preset}.yaml"
    sim_file.write_text(yaml.safe_dump(sim_dict, sort_keys=False), encoding="utf-8")
    cal_file = d / f"calibration-{preset}.yaml"
    quiet = Console(quiet=True)
    # The stiffness step held to 100 N·m (a rider's weight on the pedal), not the
    # shipped plan's 50: on the paper-lab encoder 50 N·m deflects the chain by about
    # 5 encoder steps, and the wizard's warning says to hold larger torques.
    st_plan = d / "stiffness-plan.yaml"
    st_plan.write_text(yaml.safe_dump({"kind": "stiffness", "points": [
        {"torque_Nm": t} for t in (0, 20, 40, 60, 80, 100, 80, 60, 40, 20, 0)]}),
        encoding="utf-8")
    out: dict[str, dict[str, Any]] = {}
    for kind in ("pot", "stiffness"):
        out[kind] = calibrate.run(kind, rig_id="virtual", config=None, out=str(cal_file),
                                  plan_path=str(st_plan) if kind == "stiffness" else None,
                                  operator_name="ergorig reproduce",
                                  scripted=True, virtual=True, sim_config=str(sim_file),
                                  connect=None, new=kind == "pot", report=None,
                                  console=quiet, log=lambda _m: None)
    pot, st = out["pot"], out["stiffness"]
    sim = load_sim_config(str(sim_file))
    srcs = {**_fixed_sources(preset),
            "K_Eff": f"stiffness step (wizard, {len(st['points'])} held torques on the locked "
                     f"rear wheel): {st['K_Eff']:.0f} N·m/rad, r² {st['r2']:.4f}",
            "T_Eff": f"Table 1, set through the wizard's pot calibration ({pot['form']}, "
                     f"{pot['n_points']} points at 60 and 90 rpm, held-out error "
                     f"{pot['validation_error_pct_fs']:.2f} % FS)",
            "calibration_file": str(cal_file)}
    if st.get("K_quantisation_pct"):
        srcs["K_Eff"] += (f"; the encoder's {st['angle_step_deg']:.4f}° steps allow "
                          f"±{st['K_quantisation_pct']:.0f} %")
    return preset, LabValues(K_Eff=float(st["K_Eff"]), sources=srcs, calibration=str(cal_file),
                             K_tol=max(0.10, float(st.get("K_quantisation_pct") or 0) / 100),
                             pot={k: pot[k] for k in ("form", "coefficients", "valid_range_V",
                                                      "validation_error_pct_fs")},
                             true_pot_curve=tuple(sim.brake.pot_curve))  # type: ignore[arg-type]


def brake_for(lab: LabValues, T_Eff: float, rpm: float) -> float:
    """The band friction the operator ends up with by turning the brake until the
    calibrated T_Eff at ``rpm`` reads ``T_Eff``: the pot voltage that gives it by the
    wizard's curve, and the band friction that voltage means on the real (simulated)
    brake.  The wind friction the simulator adds on top is what the curve allowed for."""
    if lab.calibration is None or lab.true_pot_curve is None:
        return T_Eff
    from calibration.files import load_calibration

    cal = load_calibration(lab.calibration, rig_id="virtual")
    lo, hi = cal.model.pot.valid_range_V if cal.model.pot else (0.0, 6.0)
    v = np.linspace(lo, hi, 4001)
    t = cal.t_eff(v, np.full_like(v, rpm * 2 * np.pi / 60))
    if not np.nanmin(t) <= T_Eff <= np.nanmax(t):
        raise CalibrationError(f"{lab.calibration}: T_Eff {T_Eff} N·m at {rpm} rpm is outside the "
                            f"calibrated range {np.nanmin(t):.1f}–{np.nanmax(t):.1f} N·m")
    V = float(np.interp(T_Eff, t, v))
    a0, a1, a2 = lab.true_pot_curve
    return a0 + a1 * V + a2 * V * V


Job = tuple[str, dict[str, Any], float, str, dict[str, Any], str | None]


def _simulate(job: Job) -> tuple[str, str]:
    name, sim_over, seconds, out, nom, cal = job
    sim = load_sim_config(None, sim_over)
    return name, str(record_simulation(sim, out, seconds, condition=name, nominal=nom,
                                       calibration=cal))


def lab_profile(path: str | Path | None = PAPER_LAB) -> dict[str, Any]:
    """The simulated lab's options (rider, sensors); ``None`` is the simulator's defaults."""
    if path is None:
        return {}
    data = read_yaml(str(path))
    # Validated here, so that a bad profile is named by its file before anything runs.
    load_sim_config(str(path))
    return data


def rig_dict(preset: str, seed: int, sim_overrides: dict[str, Any] | None,
             per_preset: dict[str, dict[str, Any]] | None,
             profile: dict[str, Any] | None) -> dict[str, Any]:
    """The simulated rig of one drive: its preset with wind friction, the lab's
    profile, then the overrides (the hidden truth; never what the analysis is told)."""
    base = {"preset": preset, "seed": seed, "drive": {"wind_c2": wind_c2(preset)}}
    return deep_merge(deep_merge(deep_merge(base, profile or {}), sim_overrides or {}),
                  (per_preset or {}).get(preset, {}))


def jobs(out: Path, seed: int = 1, sim_overrides: dict[str, Any] | None = None,
         sweeps: bool = True, per_preset: dict[str, dict[str, Any]] | None = None,
         profile: dict[str, Any] | None = None, labs: dict[str, LabValues] | None = None
         ) -> list[Job]:
    def lab_of(preset: str) -> LabValues:
        return (labs or {}).get(preset) or configured(preset)

    js: list[Job] = []
    for i, c in enumerate(CASES):
        lab = lab_of(c.preset)
        sim = deep_merge(rig_dict(c.preset, seed + i, sim_overrides, per_preset, profile),
                     {"brake": {"T_Eff": brake_for(lab, c.T_Eff, c.rpm)},
                      "rider": {"plan": [{"rpm": c.rpm, "duration_s": 3600}]}})
        js.append((c.name, sim, c.seconds, str(out / c.name), nominal(c.preset, c.T_Eff, lab),
                   lab.calibration))
    if not sweeps:
        return js
    for j, preset in enumerate(("road", "monark")):
        plan = sweep_plan(preset)
        dur = sum(p["duration_s"] for p in plan)
        lab = lab_of(preset)
        sim = deep_merge(rig_dict(preset, seed + 10 + j, sim_overrides, per_preset, profile),
                     {"brake": {"T_Eff": brake_for(lab, paper.T_EFF_60RPM, 60.0)},
                      "rider": {"plan": plan}})
        js.append((f"sweep-{preset}", sim, dur, str(out / f"sweep-{preset}"),
                   nominal(preset, paper.T_EFF_60RPM, lab), lab.calibration))
    return js


def run(report: Path | None = None, workers: int | None = None, progress: Any = None,
        seed: int = 1, sim_overrides: dict[str, Any] | None = None,
        sweeps: bool = True, per_preset: dict[str, dict[str, Any]] | None = None,
        profile: str | Path | None = PAPER_LAB, calibrate: bool = True,
        phase: Callable[[str], None] | None = None) -> dict[str, Any]:
    """``progress(i, n, what)`` is told each step done, ``phase(what)`` each stage begun.
    ``profile`` (a simulator config file: the lab's rider and sensors), then
    ``sim_overrides`` (every case) and ``per_preset`` (``road``/``monark`` cases)
    change the simulated rig, never what the analysis is told; ``sweeps`` False runs
    the four Table 1 cases only (no Bode fits).  ``calibrate``: first the lab's
    procedure on each drive (pot calibration and stiffness step by the wizard), whose
    results set the brake and tell the analysis K_Eff; otherwise the configured K_Eff
    and the brake set directly."""
    lab = lab_profile(profile)
    tmp = None
    if report is None:
        tmp = tempfile.TemporaryDirectory(prefix="ergorig-reproduce-")
        base = Path(tmp.name)
    else:
        base = Path(report)
        base.mkdir(parents=True, exist_ok=True)
    rec_dir = base / "recordings"
    try:
        presets = ("road", "monark")
        n_cases = len(CASES) + (2 if sweeps else 0)
        # Every stage reports: calibrations, simulations, analyses, then the figures.
        steps = (len(presets) if calibrate else 0) + 2 * n_cases + (1 if report is not None else 0)
        done = [0]

        def step(what: str) -> None:
            done[0] += 1
            if progress:
                progress(done[0], steps, what)

        def begin(what: str) -> None:
            if phase:
                phase(what)

        workers = workers or min(n_cases, os.cpu_count() or 1)
        labs: dict[str, LabValues] = {}
        paths: dict[str, str] = {}
        # Spawned, not forked: the calibrations open Zenoh sessions, whose runtime
        # threads a fork would copy in whatever state they were (a forked pool hung
        # here once a worker had opened a session before).
        with process_pool(workers, multiprocessing.get_context("spawn")) as pool:
            if calibrate:
                # The lab's engineer pedals the calibration, on cue and steadily: the
                # simulator's default rider on the lab's sensors and drives.
                engineer = {k: v for k, v in lab.items() if k != "rider"}
                cal_jobs = [(p, rig_dict(p, seed + 20 + i, sim_overrides, per_preset, engineer),
                             str(base / "calibration")) for i, p in enumerate(presets)]
                begin(f"calibrating {' and '.join(presets)} (pot curve, stiffness step)")
                # Unordered, to report each as it ends: the results are keyed, so
                # nothing downstream depends on the order.
                for preset, values in as_done(pool, _calibrate, cal_jobs):
                    labs[preset] = values
                    step(f"calibrated {preset} (pot curve, stiffness step)")
            todo = jobs(rec_dir, seed, sim_overrides, sweeps, per_preset, lab, labs)
            begin(f"simulating {len(todo)} recordings on {workers} worker(s)")
            for name, path in as_done(pool, _simulate, todo):
                paths[name] = path
                step(f"simulated {name}")
        analyses: dict[str, Analysis] = {}
        for c in CASES:
            begin(f"analysing {c.name}")
            analyses[c.name] = analyze(read_mcap(paths[c.name]), c.rpm)
            step(f"analysed {c.name}")
        for s in ("road", "monark") if sweeps else ():
            begin(f"analysing sweep-{s} (the Bode fit)")
            analyses[f"sweep-{s}"] = analyze(read_mcap(paths[f"sweep-{s}"]))
            step(f"analysed sweep-{s}")
        result = summarise(analyses, {p: labs.get(p) or configured(p) for p in presets})
        result["lab_profile"] = str(profile) if profile is not None else None
        # What "passed" does not cover, so that a partial run is never read as a whole one.
        result["not_checked"] = [] if sweeps else [
            "the frequency response: no sweeps were run, so no Bode fit, transition "
            "frequency or sweep bracket was checked"]
        result["calibrations"] = {p: {"K_Eff": v.K_Eff, "pot": v.pot,
                                      "file": v.calibration if report is not None else None}
                                  for p, v in labs.items()}
        if report is not None and sweeps:
            begin("drawing the figures")
            result["report"] = figures(analyses, base)
            table = base / "paper-vs-project.md"
            table.write_text(paper_table(result, seed), encoding="utf-8")
            result["report"]["table"] = str(table)
            step(f"figures and table in {base}")
        result["recordings"] = paths if report is not None else None
        return result
    finally:
        if tmp is not None:
            tmp.cleanup()


# The paper's statistics of its own data (methods and discussion; docs/analysis.md).
RESIDUAL_POWER_4H_PCT = (72.0, 88.0)
TORQUE_POWER_10H_PCT = 99.0
SMOOTHING_RMS_MAX_DEG = 0.03
TORQUE_SD_NM = (3.0, 5.0)   # "±4 N·m of variability" (1 sd) over the four cases: near it
ROAD_MINUS_ERGO_DEG = {60: 0.63, 75: 0.80}
ROAD_MINUS_ERGO_TOL_DEG = 0.15
T_EFF_SET_TOL = 0.01        # the road stage's wind friction is 1.9 % of 28.7 N·m at 75 rpm
COMPLIANT_MAX_DEG = 0.05    # "within 0.05°": the compliant model's fit, in and out of sample


def held_out(fitted: Analysis, other: Analysis) -> dict[str, float]:
    """The K/C one recording's single-cadence fit found, used on the other cadence's
    averaged cycle: how well they predict a residual they were not fitted to."""
    p = fitted.response_fit.params
    fit = fit_cycle(other.rc, p)
    return {"K_Eff": p.K_Eff, "C_Eff": p.C_Eff, "rms_deg": fit.rms_deg,
            "own_fit_rms_deg": other.compliant.rms_deg}


def case_statistics(a: Analysis) -> dict[str, float]:
    """What the paper reports of its own averaged data, measured the same way."""
    rc = a.rc
    return {"residual_power_4h_pct": 100 * rc.residual_power_cycles,
            "residual_power_4h_mean_curve_pct": 100 * rc.residual_power,
            "torque_power_10h_pct": 100 * rc.torque_power,
            "torque_power_10h_cycles_pct": 100 * rc.torque_power_cycles,
            "torque_sd_Nm": float(np.sqrt(np.mean(rc.torque_sd ** 2))),
            "smoothing_rms_deg": rc.smoothing_rms_deg}


def bode_points(a: Analysis) -> list[dict[str, float]]:
    r = a.response
    return [{"cadence_rpm": float(c), "harmonic": int(h), "omega_rad_s": float(w),
             "gain_db": float(g), "phase_deg": float(ph)}
            for c, h, w, g, ph in zip(r.cadence_rpm, r.harmonic, r.omega, r.gain_db, r.phase_deg,
                                      strict=True)]


def bracket(a: Analysis) -> dict[str, Any]:
    """How the sweep's points lie about the fitted model's transition (its zero,
    √(K/I_Ref)): the points and the plateaus (cadences to the nearest 5 rpm) below and
    above it."""
    wz = omega_z(a.compliant.params.K_Eff, a.compliant.params.I_Ref)
    r = a.response
    out: dict[str, Any] = {"omega_z_rad_s": wz}
    for side, sel in (("below", r.omega < wz), ("above", r.omega > wz)):
        out[f"points_{side}_omega_z"] = int(sel.sum())
        out[f"plateaus_{side}_omega_z"] = sorted({int(5 * round(c / 5)) for c in r.cadence_rpm[sel]})
    return out


def summarise(an: dict[str, Analysis], labs: dict[str, LabValues] | None = None
              ) -> dict[str, Any]:
    """The cases, the Bode fits (when the sweeps ran) and the checks, from what was
    measured and what the lab was told (never the simulator's truth)."""
    labs = labs or {p: configured(p) for p in ("road", "monark")}
    cases: list[dict[str, Any]] = []
    for c in CASES:
        a = an[c.name]
        cp = a.compliant.params
        cases.append({
            "name": c.name, "title": c.title, "I_Eff": a.nominal["I_Eff"], "T_Eff": c.T_Eff,
            "K_Eff_told": a.nominal["K_Eff"],
            "T_Eff_measured_Nm": float(np.mean(a.rc.torque)),
            "calibrated_from": labs[c.preset].sources,
            "cadence_rpm": a.rc.cadence_rpm,
            "rigid_rms_deg": a.rigid.rms_deg, "compliant_rms_deg": a.compliant.rms_deg,
            "phase_inverted": a.phase_inverted,
            "rigid_torque_change_Nm": a.rigid.torque_change_rms,
            "compliant_torque_change_Nm": a.compliant.torque_change_rms,
            "compliant_K_Eff": cp.K_Eff, "compliant_C_Eff": cp.C_Eff,
            "residual_peak_to_peak_deg": float(np.ptp(a.rc.residual_smooth) * RAD2DEG),
            **case_statistics(a),
        })
    # Each case's single-cadence K/C, tried on the same drive's other cadence.
    for c, case in zip(CASES, cases, strict=True):
        other = next(o.name for o in CASES if o.preset == c.preset and o is not c)
        case["held_out"] = {"predicts": other, **held_out(an[c.name], an[other])}
    bode: dict[str, Any] = {}
    for s in ("road", "monark"):
        if f"sweep-{s}" not in an:
            continue
        a = an[f"sweep-{s}"]
        p, nom = a.compliant.params, a.nominal
        bode[s] = {"fitted": {"I_Eff": p.I_Eff, "K_Eff": p.K_Eff, "C_Eff": p.C_Eff},
                   "stderr": a.response_fit.stderr,
                   "nominal": {"I_Eff": nom["I_Eff"], "K_Eff": nom["K_Eff"]},
                   "transition_rpm": transition_rpm(p.K_Eff, p.I_Eff),
                   "eq7_nominal_rpm": transition_rpm(nom["K_Eff"], nom["I_Eff"]),
                   "n_points": len(a.response.H), "points": bode_points(a),
                   **bracket(a)}
    diff = {}
    for rpm in (60, 75):
        road_rc, erg_rc = an[f"road-{rpm}"].rc, an[f"monark-{rpm}"].rc
        erg_on_road = np.interp(road_rc.tau, erg_rc.tau, erg_rc.residual_smooth)
        diff[f"{rpm}rpm"] = float(np.sqrt(np.mean((road_rc.residual_smooth - erg_on_road) ** 2))
                                  * RAD2DEG)
    by = {c["name"]: c for c in cases}
    checks = []

    def check(name: str, ok: bool, detail: str) -> None:
        checks.append({"check": name, "passed": bool(ok), "detail": detail})

    for rpm in (60, 75):
        r = by[f"road-{rpm}"]
        check(f"rigid model fails for emulated road riding at {rpm} rpm, phase inverted",
              r["phase_inverted"] and r["rigid_rms_deg"] > 0.1
              and r["rigid_rms_deg"] > 3 * r["compliant_rms_deg"],
              f"rigid {r['rigid_rms_deg']:.3f}° (paper {0.22 if rpm == 60 else 0.41}°), "
              f"compliant {r['compliant_rms_deg']:.3f}°")
        m = by[f"monark-{rpm}"]
        check(f"rigid model is close for the ergometer at {rpm} rpm",
              not m["phase_inverted"] and m["rigid_rms_deg"] <= 0.25,
              f"rigid {m['rigid_rms_deg']:.3f}° (paper {0.12 if rpm == 60 else 0.22}°), "
              "same phase")
    # The brake was set through the pot calibration; the rider's mean torque at a steady
    # cadence is the resistance actually there (band friction plus wind).
    dev = {c["name"]: c["T_Eff_measured_Nm"] / c["T_Eff"] - 1 for c in cases}
    check(f"T_Eff as set is Table 1's within {100 * T_EFF_SET_TOL:.0f} % in all four cases",
          all(abs(v) <= T_EFF_SET_TOL for v in dev.values()),
          ", ".join(f"{c['name']} {c['T_Eff_measured_Nm']:.2f} N·m ({100 * dev[c['name']]:+.1f} %)"
                    for c in cases))
    worst = max(float(c["compliant_rms_deg"]) for c in cases)
    check(f"compliant model within {COMPLIANT_MAX_DEG}° rms in all four cases",
          worst <= COMPLIANT_MAX_DEG, f"worst {worst:.4f}°")
    # Held out: K and C from one cadence must predict the other's residual.  A model
    # that only fits (a wrong K soaked up by the torque adjustment) fails here.
    ho = {c["name"]: c["held_out"] for c in cases}
    worst_ho = max(h["rms_deg"] for h in ho.values())
    check(f"K/C fitted at one cadence predict the other's residual within {COMPLIANT_MAX_DEG}° "
          "(held out)", worst_ho <= COMPLIANT_MAX_DEG,
          ", ".join(f"{k} → {h['predicts']} {h['rms_deg']:.4f}° (K {h['K_Eff']:.0f}, "
                    f"C {h['C_Eff']:.2f}; its own fit {h['own_fit_rms_deg']:.4f}°)"
                    for k, h in ho.items()))
    # The data are as untidy as the paper's: neither cleaner nor noisier.
    lo, hi = RESIDUAL_POWER_4H_PCT
    p4 = {c["name"]: c["residual_power_4h_pct"] for c in cases}
    check(f"4 harmonics keep {lo:.0f}–{hi:.0f} % of the residual's power in all four cases",
          all(lo <= v <= hi for v in p4.values()),
          ", ".join(f"{k} {v:.1f} %" for k, v in p4.items()) + " (of the ten cycles averaged)")
    t10 = min(c["torque_power_10h_pct"] for c in cases)
    check(f"10 harmonics keep {TORQUE_POWER_10H_PCT:.0f} % of the torque's power in all four "
          "cases", t10 >= TORQUE_POWER_10H_PCT, f"least {t10:.2f} % (of the averaged cycle)")
    sm = max(c["smoothing_rms_deg"] for c in cases)
    check(f"smoothing changes the residual by less than {SMOOTHING_RMS_MAX_DEG}° rms",
          sm < SMOOTHING_RMS_MAX_DEG, f"worst {sm:.4f}°")
    # The paper gives one figure for its four cases; a rider's variability grows with
    # the effort, so the mean over the cases is what is compared.
    lo, hi = TORQUE_SD_NM
    sd = {c["name"]: c["torque_sd_Nm"] for c in cases}
    mean_sd = float(np.mean(list(sd.values())))
    check(f"cycle-to-cycle torque variability near the paper's ±4 N·m (mean sd {lo:.0f}–{hi:.0f} "
          "N·m)", lo <= mean_sd <= hi,
          f"mean {mean_sd:.2f} N·m: " + ", ".join(f"{k} {v:.2f}" for k, v in sd.items()))
    for rpm, want in ROAD_MINUS_ERGO_DEG.items():
        got = diff[f"{rpm}rpm"]
        check(f"road − ergometer residual difference at {rpm} rpm within "
              f"{ROAD_MINUS_ERGO_TOL_DEG}° of the paper's {want}°",
              abs(got - want) <= ROAD_MINUS_ERGO_TOL_DEG, f"{got:.3f}° rms")
    if bode:
        wr, wm = bode["road"]["transition_rpm"], bode["monark"]["transition_rpm"]
        check("transition frequency ≈ 25 rpm for emulated road riding", 22 <= wr <= 30,
              f"{wr:.1f} rpm (paper 25 measured, 25.9 by eq. 7)")
        check("transition frequency ≈ 105–115 rpm for the ergometer", 100 <= wm <= 120,
              f"{wm:.1f} rpm (paper 105 measured, 114.7 by eq. 7)")
        for s in ("road", "monark"):
            b = bode[s]
            lo_p, hi_p = b["plateaus_below_omega_z"], b["plateaus_above_omega_z"]
            check(f"the {s} sweep brackets its transition: two plateaus or more either side",
                  len(lo_p) >= 2 and len(hi_p) >= 2,
                  f"{b['points_below_omega_z']} points below ω_z "
                  f"({b['omega_z_rad_s'] * 15 / math.pi:.1f} rpm) at "
                  f"{lo_p} rpm, {b['points_above_omega_z']} above at {hi_p} rpm")
        for s in ("road", "monark"):
            f, nm = bode[s]["fitted"], bode[s]["nominal"]
            okI = abs(f["I_Eff"] / nm["I_Eff"] - 1) <= 0.05
            ktol = labs[s].K_tol
            okK = abs(f["K_Eff"] / nm["K_Eff"] - 1) <= ktol
            okC = 0 <= f["C_Eff"] <= 20.0
            check(f"Bode fit agrees with what the lab knows of the rig ({s})", okI and okK and okC,
                  f"measured I {f['I_Eff']:.2f} (planner {nm['I_Eff']:.2f}, within 5 %), "
                  f"K {f['K_Eff']:.0f} (told {nm['K_Eff']:.0f}, within {100 * ktol:.0f} %), "
                  f"C {f['C_Eff']:.2f} N·m·s/rad (a chain: 0–20)")
    return {"cases": cases, "bode": bode, "road_minus_ergo_rms_deg": diff,
            "checks": checks, "passed": all(c["passed"] for c in checks)}


PAPER_RIGID_DEG = {"road-60": 0.22, "monark-60": 0.12, "road-75": 0.41, "monark-75": 0.22}


def paper_table(res: dict[str, Any], seed: int) -> str:
    """Every number the paper reports beside this run's, as Markdown (``make reproduce``
    writes it to docs/reproduce-results.md)."""
    by = {c["name"]: c for c in res["cases"]}
    lo, hi = RESIDUAL_POWER_4H_PCT
    rows = [("case", "quantity", "paper", "ergorig")]
    for name, c in by.items():
        rows += [
            (name, "rigid model rms error", f"{PAPER_RIGID_DEG[name]:.2f}°",
             f"{c['rigid_rms_deg']:.3f}°" + (" (phase inverted)" if c["phase_inverted"] else "")),
            (name, "compliant model rms error", "≤ 0.05°", f"{c['compliant_rms_deg']:.4f}°"),
            (name, "optimiser's torque change (rigid / compliant)", "≤ 1 N·m",
             f"{c['rigid_torque_change_Nm']:.2f} / {c['compliant_torque_change_Nm']:.2f} N·m"
             + (" (the rigid fit is at the cap: this holds by construction)"
                if c["rigid_torque_change_Nm"] >= 0.999 else "")),
            (name, "T_Eff as set", f"{c['T_Eff']:.1f} N·m (Table 1)",
             f"{c['T_Eff_measured_Nm']:.2f} N·m"),
            (name, "residual power kept by 4 harmonics", f"{lo:.0f}–{hi:.0f} %",
             f"{c['residual_power_4h_pct']:.1f} %"),
            (name, "torque power kept by 10 harmonics", "99 %",
             f"{c['torque_power_10h_pct']:.2f} %"),
            (name, "rms change of the residual by smoothing", "< 0.03°",
             f"{c['smoothing_rms_deg']:.4f}°"),
            (name, "cycle-to-cycle torque variability", "±4 N·m", f"sd {c['torque_sd_Nm']:.2f} N·m"),
            (name, f"its K/C on {c['held_out']['predicts']} (held out)", "—",
             f"{c['held_out']['rms_deg']:.4f}° (K {c['held_out']['K_Eff']:.0f}, "
             f"C {c['held_out']['C_Eff']:.2f})"),
        ]
    d = res["road_minus_ergo_rms_deg"]
    rows += [("both", "road − ergometer residual, 60 rpm", "0.63°", f"{d['60rpm']:.3f}°"),
             ("both", "road − ergometer residual, 75 rpm", "0.80°", f"{d['75rpm']:.3f}°")]
    paper_wz = {"road": "25 rpm measured (25.9 by eq. 7)", "monark": "105 rpm measured (114.7 "
                "by eq. 7)"}
    paper_I = {"road": "101.6 kg·m²", "monark": "5.2 kg·m²"}
    for s, b in res["bode"].items():
        f, se = b["fitted"], b["stderr"]
        rows += [(f"sweep-{s}", "transition frequency ω_z", paper_wz[s],
                  f"{b['transition_rpm']:.1f} rpm"),
                 (f"sweep-{s}", "Bode fit I_Eff", paper_I[s],
                  f"{f['I_Eff']:.2f} ± {se.get('I_Eff', float('nan')):.2f} kg·m²"),
                 (f"sweep-{s}", "Bode fit K_Eff", "about 3000 N·m/rad",
                  f"{f['K_Eff']:.0f} ± {se.get('K_Eff', float('nan')):.0f} N·m/rad"),
                 (f"sweep-{s}", "Bode points (2nd harmonic)", "—", f"{b['n_points']}"),
                 (f"sweep-{s}", "plateaus below / above ω_z", "20–100 rpm swept",
                  f"{b['plateaus_below_omega_z']} / {b['plateaus_above_omega_z']} rpm")]
    failed = [c["check"] for c in res["checks"] if not c["passed"]]
    head = (f"# `ergorig reproduce`: the paper against this project\n\n"
            f"Written by `make reproduce` (seed {seed}, lab profile "
            f"`{Path(res['lab_profile']).name if res.get('lab_profile') else 'tidy defaults'}`). "
            f"{len(res['checks']) - len(failed)} of {len(res['checks'])} checks passed"
            + (": failed " + "; ".join(failed) if failed else "") + ". docs/analysis.md says "
            "how each number is measured.\n\n")
    out = [f"| {' | '.join(rows[0])} |", "|" + "---|" * len(rows[0])]
    out += [f"| {' | '.join(r)} |" for r in rows[1:]]
    return head + "\n".join(out) + "\n"


def figures(an: dict[str, Analysis], out: Path) -> dict[str, str]:
    from reports import analysis as fg

    paths = {}
    for c in CASES:
        paths[c.name] = str(fg.trajectories(an[c.name], out / f"fig-{c.name}.png", c.title))
    paths["fig5"] = str(fg.bode([("(a) emulated road riding", an["sweep-road"]),
                                 ("(b) standard ergometer pedaling", an["sweep-monark"])],
                                out / "fig5-bode.png"))
    return paths
