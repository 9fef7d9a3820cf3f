"""The paper's measured 105 rpm against eq. 7's 114.7: what could move the Monark's
transition, and the measurements that tell the causes apart (docs/analysis.md).

Run: .venv/bin/python -m benchmarks.transition_105 [--report DIR] [--json]

Two virtual Monarks are set up so that their transition is 105 rpm, each by one
physical cause, while the analysis is told the nominal drive (I_Eff 5.17 by the
planner, K_Eff 3000):
- soft-chain: K_Eff 2486 N·m/rad (−17 %);
- heavy-flywheel: I_Eff 6.26 kg·m² (+21 % on the load side, e.g. a 4.06:1 stage
  for the nominal 3.7:1).
For each: the Monark sweep of ``ergorig reproduce`` (20–130 rpm) analysed by
``pipeline.analyze`` (the Bode fit frees I, K and C), and a 75 s ride at 65 then 85 rpm given to ``discover``.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path
from typing import Any

from contract import paper
from contract.config import deep_merge
from discovery_service.parallel import fit_in_processes
from harness import reproduce
from pipeline.analyze import analyze
from pipeline.discovery import discover
from pipeline.recording import read_mcap
from pipeline.transfer import transition_rpm
from rig.virtual import load_sim_config, record_simulation

TARGET_RPM = 105.0
I_CRK = 0.06          # the rig config's crank side


def causes() -> dict[str, dict[str, Any]]:
    """The simulator changes that put the transition at TARGET_RPM: the zero of the
    compliant model is ω_z = √(K/I_L), I_L = I_Eff − I_Crk the load side (eq. 7 takes
    I_L ≈ I_Eff).  A crank-side inertia (the legs) does not move it."""
    w = TARGET_RPM * math.pi / 15
    i_load = paper.I_EFF_MONARK - I_CRK
    return {"soft-chain": {"drive": {"K_Eff": round(w * w * i_load)}},
            "heavy-flywheel": {"drive": {"I_Eff": round(paper.K_EFF_CHAIN / w ** 2 + I_CRK, 2)}}}


def run(out: Path) -> dict[str, Any]:
    res: dict[str, Any] = {}
    nom = reproduce.nominal("monark", 20.7)
    plan = reproduce.sweep_plan("monark")
    analyses = []
    for name, over in causes().items():
        sim = load_sim_config(None, deep_merge(
            {"preset": "monark", "seed": 31, "rider": {"plan": plan}}, over))
        sweep = analyze(read_mcap(record_simulation(
            sim, out / f"sweep-{name}", sum(p["duration_s"] for p in plan),
            condition=f"sweep-{name}", nominal=nom)))
        label = ", ".join(f"{k} {v}" for k, v in over["drive"].items())
        analyses.append((f"{name.replace('-', ' ')} (true {label})", sweep))
        f = sweep.compliant.params
        ride = load_sim_config(None, deep_merge(
            {"preset": "monark", "seed": 32, "brake": {"T_Eff": 28.7},
             "rider": {"plan": [{"rpm": 65, "duration_s": 40}, {"rpm": 85, "duration_s": 3600}]}},
            over))
        d = discover(read_mcap(record_simulation(ride, out / f"ride-{name}", 75.0,
                                                 condition=f"ride-{name}", nominal=nom)),
                     fit_all=fit_in_processes()).to_dict()
        res[name] = {
            "truth": over["drive"],
            "eq7_nominal_rpm": transition_rpm(nom["K_Eff"], nom["I_Eff"]),
            "bode": {"I_Eff": f.I_Eff, "K_Eff": f.K_Eff, "C_Eff": f.C_Eff,
                     "stderr": sweep.response_fit.stderr, "points": len(sweep.response.H),
                     "transition_rpm": transition_rpm(f.K_Eff, f.I_Eff)},
            "discover": {"effects": [{"name": e["name"], "params": e["params"],
                                      "evidence": e.get("evidence")} for e in d["effects"]],
                         "residual_explained": d["residual_explained"],
                         "alternatives": d.get("alternatives")}}
    from reports import analysis as fg

    res["figure"] = str(fg.bode(analyses, out / "transition-105-bode.png"))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", metavar="DIR", help="keep the recordings and the figure here")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(a.report) if a.report else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        res = run(out)
    if a.json:
        print(json.dumps(res, indent=1, default=str))
        return
    for name, r in res.items():
        if name == "figure":
            continue
        b = r["bode"]
        print(f"{name} (truth {r['truth']}): Bode fit I {b['I_Eff']:.2f} kg·m², K "
              f"{b['K_Eff']:.0f} N·m/rad, ω_z {b['transition_rpm']:.1f} rpm "
              f"(eq. 7 on the nominal: {r['eq7_nominal_rpm']:.1f})")
        for e in r["discover"]["effects"]:
            print(f"  discover: {e['name']} {e['params']}")
    print(f"figure: {res['figure']}")


if __name__ == "__main__":
    main()
