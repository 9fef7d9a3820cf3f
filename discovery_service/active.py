"""The active-discovery loop, whatever the rig: record a baseline, discover, run the
experiment that separates each confusable pair, record it, decide on it.

The rig is behind :class:`ActiveRig`: the virtual rig (``discovery_service.runs``, the
only one that wires in the simulator) or a lab rig (``discovery_service.lab``: its
daemon's live stream, the operator asked to make each change).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any, Protocol

from contract.pools import one_blas_thread
from discovery_service.parallel import fit_in_processes
from pipeline.discovery import discover
from pipeline.recording import read


class ActiveRig(Protocol):
    """Where the active loop records: the virtual rig (the hidden simulator config) or a
    lab rig (its daemon's live stream, the operator asked to make each change)."""

    name: str

    def record(self, out: Path, condition: str, seconds: float,
               exp: dict[str, Any] | None) -> Path:
        """Record ``seconds`` of the baseline (``exp`` None) or of one experiment, with
        only that experiment's change made; the recording's path."""
        ...



def believed_drive(cfg: Any) -> dict[str, Any]:
    """The rig config's drive as the nominal model's dictionary."""
    nominal: dict[str, Any] = cfg.drive.model_dump(exclude_none=True)
    nominal.pop("K_Eff_source", None)
    return nominal


def active_loop(rig: ActiveRig, nominal: dict[str, Any], seconds: float,
                out_dir: Path | None, progress: Any = None) -> dict[str, Any]:
    """Record a baseline on ``rig``, discover, and for each pair of models the baseline
    cannot tell apart run the experiment that separates them, record it, and decide
    between them on it."""
    import time

    from pipeline.discovery import active

    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    d = out_dir or Path(tempfile.mkdtemp(prefix="ergorig-active-"))
    say(f"recordings go to {d}")
    say(f"recording a {seconds:.0f} s baseline on the {rig.name} rig")
    base_path = rig.record(d / "baseline", "baseline", seconds, None)
    with one_blas_thread():
        base = discover(read(base_path), progress=progress, fit_all=fit_in_processes())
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
        path = rig.record(d / f"experiment-{k + 1}", exp["experiment"], seconds, exp)
        with one_blas_thread():
            decisions.append(active.decide(base, p, read(path), decisions))
        say(f"decided: {decisions[-1]['decided'] or 'still undecided'}")
    effects = active.final_effects(base, decisions)
    return {"active": True, "rig": rig.name, "nominal": nominal,
            "baseline": base.to_dict(), "baseline_recording": str(base_path),
            "experiments": decisions, "not_run": not_run, "effects": effects,
            "identified": all(e["identified"] for e in effects),
            "residual_explained": base.residual_explained,
            "summary": active.summary(base, decisions, not_run, effects),
            "elapsed_s": time.perf_counter() - t0, "baseline_discovery": base}
