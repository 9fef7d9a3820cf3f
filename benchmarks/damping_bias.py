"""Damping from discovery against the truth, at two torque-noise levels.

``python -m benchmarks.damping_bias [--noise 1.7,8.3] [--seeds 30 33]``: concealed
road-emulator compliance cases (``sim_hw.concealed``), each force channel's
noise set to the given N (1.7 N ≈ 0.4 N·m, 8.3 N ≈ 2 N·m of crank-torque noise);
prints the true and discovered damping ratio and K.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from discovery_service.parallel import fit_in_processes
from pipeline.discovery import discover
from pipeline.recording import read_mcap
from rig.virtual import record_scenario
from sim_hw.concealed import scenario


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.damping_bias")
    ap.add_argument("--noise", default="1.7,8.3", help="force noise per channel, N (comma list)")
    ap.add_argument("--seeds", type=int, nargs=2, default=(30, 33), metavar=("FIRST", "END"))
    a = ap.parse_args()
    print("noise_N seed zeta_true zeta_found K_true K_found effects")
    for noise in (float(x) for x in a.noise.split(",")):
        for seed in range(*a.seeds):
            sc = scenario(("drivetrain_compliance",), seed, preset="road")
            sc.sim["sensors"]["force_noise_N"] = noise
            d = sc.sim["drive"]
            z = sc.truth["damping_ratio"]
            with tempfile.TemporaryDirectory() as t:
                r = discover(read_mcap(record_scenario(sc, Path(t))),
                             fit_all=fit_in_processes()).to_dict()
            e = {x["name"]: x["params"] for x in r["effects"]}.get("drivetrain_compliance", {})
            print(f"{noise:7.1f} {seed:4d} {z:9.3f} {e.get('damping_ratio', float('nan')):10.3f} "
                  f"{d['K_Eff']:6.0f} {e.get('K_Eff', float('nan')):7.0f} "
                  f"{[x['name'] for x in r['effects']]}", flush=True)


if __name__ == "__main__":
    main()
