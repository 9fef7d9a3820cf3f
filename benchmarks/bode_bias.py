"""Is the Bode fit biased?  Its I_Eff, K_Eff and C_Eff against the simulator's truth
over many seeds, on the paper-lab profile, as ``reproduce`` records its sweeps.

Run: .venv/bin/python -m benchmarks.bode_bias [--seeds 20] [--first 1] [--json OUT]

For each drive it prints the mean error and its standard error over the seeds (the
bias, and how sure), the scatter across seeds against the standard error each fit
reports for itself (a ratio far above 1 means the fit is overconfident), and the
points per sweep.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from contract import paper
from contract.config import deep_merge
from harness import reproduce
from pipeline.analyze import analyze
from pipeline.recording import read_mcap
from rig.virtual import PAPER_LAB, load_sim_config, record_simulation

TRUTH = {"road": {"I_Eff": paper.I_EFF_ROAD, "K_Eff": paper.K_EFF_CHAIN, "C_Eff": 2.0},
         "monark": {"I_Eff": paper.I_EFF_MONARK, "K_Eff": paper.K_EFF_CHAIN, "C_Eff": 2.0}}


def one(job: tuple[str, int]) -> dict[str, Any]:
    preset, seed = job
    plan = reproduce.sweep_plan(preset)
    sim_d = deep_merge(reproduce.rig_dict(preset, seed, None, None,
                                                reproduce.lab_profile(PAPER_LAB)),
                             {"brake": {"T_Eff": paper.T_EFF_60RPM}, "rider": {"plan": plan}})
    sim = load_sim_config(None, sim_d)
    assert sim.drive.C_Eff == TRUTH[preset]["C_Eff"]
    with tempfile.TemporaryDirectory() as d:
        a = analyze(read_mcap(record_simulation(
            sim, Path(d), sum(p["duration_s"] for p in plan), condition=f"sweep-{preset}",
            nominal=reproduce.nominal(preset, paper.T_EFF_60RPM))))
    p = a.response_fit.params
    return {"preset": preset, "seed": seed, "points": len(a.response.H),
            "fit": {"I_Eff": p.I_Eff, "K_Eff": p.K_Eff, "C_Eff": p.C_Eff},
            "stderr": dict(a.response_fit.stderr)}


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for preset in ("road", "monark"):
        rs = [r for r in rows if r["preset"] == preset]
        s: dict[str, Any] = {"seeds": len(rs), "points": [r["points"] for r in rs]}
        for k in ("I_Eff", "K_Eff", "C_Eff"):
            t = TRUTH[preset][k]
            err = np.array([r["fit"][k] - t for r in rs])
            se = np.array([r["stderr"].get(k, math.nan) for r in rs])
            n = len(err)
            s[k] = {"truth": t, "mean_error": float(err.mean()),
                    "mean_error_pct": float(100 * err.mean() / t),
                    "stderr_of_mean": float(err.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
                    "scatter_sd": float(err.std(ddof=1)) if n > 1 else math.nan,
                    "reported_stderr_median": float(np.nanmedian(se)),
                    }
            s[k]["bias_z"] = s[k]["mean_error"] / s[k]["stderr_of_mean"]
            s[k]["scatter_over_reported"] = s[k]["scatter_sd"] / s[k]["reported_stderr_median"]
        out[preset] = s
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=1)
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args()
    jobs = [(p, s) for s in range(a.first, a.first + a.seeds) for p in ("road", "monark")]
    rows = []
    with ProcessPoolExecutor(2) as pool:
        for r in pool.map(one, jobs):
            rows.append(r)
            f = r["fit"]
            print(f"{r['preset']:7s} seed {r['seed']:3d}: I {f['I_Eff']:8.3f}  K {f['K_Eff']:6.0f}"
                  f"  C {f['C_Eff']:5.2f}  ({r['points']} points)", flush=True)
    s = summary(rows)
    for preset, v in s.items():
        print(f"\n{preset}: {v['seeds']} seeds")
        for k in ("I_Eff", "K_Eff", "C_Eff"):
            x = v[k]
            print(f"  {k}: bias {x['mean_error_pct']:+.2f} % ({x['mean_error']:+.3g} ± "
                  f"{x['stderr_of_mean']:.2g}, z {x['bias_z']:+.1f}); scatter {x['scatter_sd']:.3g}"
                  f" against a reported stderr of {x['reported_stderr_median']:.3g} "
                  f"({x['scatter_over_reported']:.1f}×)")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "summary": s}, indent=1))


if __name__ == "__main__":
    main()
