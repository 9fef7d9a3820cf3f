"""``ergorig discover`` composition: run discovery on a file, or on a
concealed-effect recording made by the virtual rig (``--demo``)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from contract.config import deep_merge, load_config, read_yaml
from ergorig.parallel import fit_in_processes
from ergorig.virtual_rig import load_sim_config, record_simulation
from pipeline.discovery import Discovery, discover
from pipeline.recording import read, read_mcap
from sim_hw.concealed import Scenario, scenario


def record_scenario(sc: Scenario, out_dir: Path) -> Path:
    sim = load_sim_config(None, sc.sim)
    return record_simulation(sim, out_dir, sc.seconds, nominal=sc.nominal, condition=sc.name)


def run_file(path: str, sidecar: str | None, progress: Any = None) -> Discovery:
    return discover(read(path, sidecar), progress=progress, fit_all=fit_in_processes())


def run_demo(effect: str, seed: int, out_dir: Path | None, progress: Any = None
             ) -> tuple[Discovery, Scenario, Path]:
    effects: tuple[str, ...] | str = () if effect == "none" else tuple(effect.split("+"))
    if effect.startswith("outside"):
        effects = effect
    sc = scenario(effects, seed)
    d = out_dir or Path(tempfile.mkdtemp(prefix="ergorig-discover-"))
    if progress:
        progress(f"recording a {sc.seconds:.0f} s virtual-rig session hiding: {sc.name}")
    path = record_scenario(sc, d)
    return discover(read_mcap(path), progress=progress, fit_all=fit_in_processes()), sc, path


def _experiment_sim(hidden: dict[str, Any], nominal: dict[str, Any], exp: dict[str, Any],
                    seconds: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """The hidden simulator config and the nominal model for one experiment: what the
    operator changes (a flywheel stage, the cadence asked of the rider), nothing else."""
    if exp["experiment"] == "known_added_inertia":
        dI = float(exp["added_kgm2"])
        sim_I = load_sim_config(None, hidden).drive.I_Eff
        return (deep_merge(hidden, {"drive": {"I_Eff": sim_I + dI}}),
                {**nominal, "I_Eff": nominal["I_Eff"] + dI})
    if exp["experiment"] == "known_static_torque":
        return hidden, nominal
    if exp["experiment"] == "wider_cadence":
        lo, hi = (float(c) for c in exp["cadences_rpm"])
        return (deep_merge(hidden, {"rider": {"plan": [{"rpm": lo, "duration_s": seconds / 2},
                                                       {"rpm": hi, "duration_s": seconds / 2}]}}),
                nominal)
    if exp["experiment"] == "higher_cadence":
        return (deep_merge(hidden, {"rider": {"plan": [{"rpm": float(exp["cadence_rpm"]),
                                                     "duration_s": seconds}]}}), nominal)
    raise ValueError(f"no rig procedure for {exp['experiment']}")


def run_active(sim_config: str | None, rig_config: str | None, seconds: float,
               out_dir: Path | None, progress: Any = None) -> dict[str, Any]:
    """Active discovery on the virtual rig: record a baseline with the hidden simulator
    config, discover, and for each pair of models the baseline cannot tell apart, run
    the experiment that separates them (on the same hidden rig, with only the
    operator's change), record it, and decide between them on it.

    The nominal model is what the rig config says (``rig_config``, or the defaults);
    the simulator's config is never read by the analysis."""
    import time

    from ergorig.config import RigConfig
    from pipeline.discovery import active

    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    hidden = read_yaml(sim_config) if sim_config else {}
    load_sim_config(sim_config)                # a bad hidden config fails here, by file
    cfg = load_config(RigConfig, rig_config)
    nominal = cfg.drive.model_dump(exclude_none=True)
    nominal.pop("K_Eff_source", None)
    d = out_dir or Path(tempfile.mkdtemp(prefix="ergorig-active-"))
    say(f"recording a {seconds:.0f} s baseline on the virtual rig")
    base_path = record_simulation(load_sim_config(None, hidden), d / "baseline", seconds,
                                  nominal=nominal, condition="baseline")
    base = discover(read_mcap(base_path), progress=progress, fit_all=fit_in_processes())
    decisions: list[dict[str, Any]] = []
    not_run: list[dict[str, Any]] = []
    for k, p in enumerate(active.plan(base)):
        if p["experiment"] is None:
            not_run.append({"pair": p["pair"], "why": p["why_not"]})
            continue
        exp = p["experiment"]
        size = (f"{exp['predicted_difference_deg']:.3f}°" if "predicted_difference_deg" in exp
                else f"{exp['predicted_difference_Nm']:.2f} N·m")
        say(f"experiment {k + 1}: {exp['change']} (separates {p['pair'][0]} from "
            f"{p['pair'][1]}; predicted {size} apart)")
        h2, nom2 = _experiment_sim(hidden, nominal, exp, seconds)
        static = exp["experiment"] == "known_static_torque"
        path = record_simulation(load_sim_config(None, h2), d / f"experiment-{k + 1}",
                                 float(exp["seconds"]) if static else seconds, nominal=nom2,
                                 condition=exp["experiment"],
                                 hold_Nm=float(exp["torque_Nm"]) if static else None)
        decisions.append(active.decide(base, p, read_mcap(path)))
        say(f"decided: {decisions[-1]['decided'] or 'still undecided'}")
    effects = active.final_effects(base, decisions)
    return {"active": True, "rig": "virtual", "nominal": nominal,
            "baseline": base.to_dict(), "baseline_recording": str(base_path),
            "experiments": decisions, "not_run": not_run, "effects": effects,
            "identified": all(e["identified"] for e in effects),
            "residual_explained": base.residual_explained,
            "summary": active.summary(base, decisions, not_run, effects),
            "elapsed_s": time.perf_counter() - t0, "baseline_discovery": base}
