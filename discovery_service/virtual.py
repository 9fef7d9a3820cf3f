"""The virtual rig the active-discovery loop records on: the simulator hiding a config
(the truth, never read by the analysis), the nominal model what the rig config
says; an experiment changes only what an operator would."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from contract.config import deep_merge, load_config, read_yaml
from discovery_service.active import active_loop, believed_drive
from rig.virtual import load_sim_config, record_simulation


class VirtualActiveRig:
    """The virtual rig hiding ``hidden`` (a simulator config), its drive believed to be
    ``nominal``; an experiment changes only what an operator would."""

    name = "virtual"

    def __init__(self, hidden: dict[str, Any], nominal: dict[str, Any]):
        load_sim_config(None, hidden)          # a bad hidden config fails here
        self.hidden, self.nominal = hidden, nominal

    def record(self, out: Path, condition: str, seconds: float,
               exp: dict[str, Any] | None) -> Path:
        if exp is None:
            return record_simulation(load_sim_config(None, self.hidden), out, seconds,
                                     nominal=self.nominal, condition=condition)
        h2, nom2 = _experiment_sim(self.hidden, self.nominal, exp, seconds)
        static = exp["experiment"] == "known_static_torque"
        return record_simulation(load_sim_config(None, h2), out,
                                 float(exp["seconds"]) if static else seconds, nominal=nom2,
                                 condition=condition,
                                 hold_Nm=float(exp["torque_Nm"]) if static else None)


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
    if exp["experiment"] in ("higher_cadence", "cadence_plateau"):
        return (deep_merge(hidden, {"rider": {"plan": [{"rpm": float(exp["cadence_rpm"]),
                                                     "duration_s": seconds}]}}), nominal)
    raise ValueError(f"no rig procedure for {exp['experiment']}")


def run_active(sim_config: str | None, rig_config: str | None, seconds: float,
               out_dir: Path | None, progress: Any = None) -> dict[str, Any]:
    """Active discovery on the virtual rig: the baseline and every experiment recorded
    with the hidden simulator config (``sim_config``), only the operator's change made.

    The nominal model is what the rig config says (``rig_config``, or the defaults);
    the simulator's config is never read by the analysis."""
    from rig.config import RigConfig

    hidden = read_yaml(sim_config) if sim_config else {}
    load_sim_config(sim_config)                # a bad hidden config fails here, by file
    nominal = believed_drive(load_config(RigConfig, rig_config))
    return active_loop(VirtualActiveRig(hidden, nominal), nominal, seconds, out_dir, progress)
