"""Active discovery on the lab path, as ``tests/test_active_lab.py`` runs it.

``python -m benchmarks.active_lab HIDDEN.yaml [HIDDEN.yaml ...]``: for each hidden
truth in ``deploy/discover/``, a virtual lab rig (the simulator and the real daemon
publishing on a loopback port), a virtual operator that does what the prompts say,
and the active loop on the daemon's live stream with 75 s recordings, the baseline
at 65 and 75 rpm on a Monark-like nominal.  Prints one JSON line per truth: the
experiment's cadences, the predicted and observed difference, each model's rms, the
noise floor, the paired z, the decision, the final parameters and the wall time:
the figures behind the lab table in docs/discovery.md.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from contract import paper
from discovery_service.active import active_loop
from discovery_service.lab import LabActiveRig, VirtualOperator
from rig.virtual import calibration_rig

HIDDEN = Path(__file__).resolve().parents[1] / "deploy" / "discover"
MONARK = {"kind": "rigid", "I_Eff": 5.2, "T_Eff": 20.7, "I_Crk": 0.06}


def run(hidden: str, work: Path) -> dict[str, Any]:
    t0 = time.monotonic()
    with calibration_rig(str(HIDDEN / hidden), "lab1", work / "rig", "pot") as (ep, act, rig, gate), \
            LabActiveRig("lab1", ep, 1000.0, paper.CRANK_LENGTH_M, MONARK, VirtualOperator(act, rig),
                         baseline_cadences=(65.0, 75.0), max_seconds=75.0) as lab:
        gate[0] = lambda: lab.watermark
        out = active_loop(lab, MONARK, 75.0, work / "out")
    wall = time.monotonic() - t0
    row: dict[str, Any] = {"hidden": hidden, "summary": out["summary"], "wall_s": round(wall, 1)}
    for x in out["experiments"]:
        row.update({k: x.get(k) for k in ("experiment", "cadences_rpm", "cadence_rpm",
                                          "predicted_difference_deg",
                                          "observed_difference_deg", "rms_deg",
                                          "noise_floor_deg", "z", "decided")})
    row["effects"] = {e["name"]: e["params"] for e in out["effects"]}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.active_lab")
    ap.add_argument("hidden", nargs="+", help="a file in deploy/discover/")
    a = ap.parse_args()
    for h in a.hidden:
        with tempfile.TemporaryDirectory() as d:
            print(json.dumps(run(h, Path(d))), flush=True)


if __name__ == "__main__":
    main()
