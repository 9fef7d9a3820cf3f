"""The damping ratio each compliance case of a discovery benchmark run found,
against the truth.

``python -m benchmarks.zeta_of_run RUN.json [RUN.json ...]``: for every row of a
``benchmarks.discovery_seeds --json`` run whose case conceals a compliance and
whose findings name one, the true ζ (from the seed's scenario, as the simulator
was configured) and the found ``damping_ratio``, and how many are within 0.05.
"""

from __future__ import annotations

import argparse
import json

from sim_hw.concealed import scenario

TOLERANCE = 0.05


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.zeta_of_run")
    ap.add_argument("runs", nargs="+", metavar="RUN.json")
    a = ap.parse_args()
    n = ok = 0
    print("case seed zeta_true zeta_found")
    for path in a.runs:
        with open(path) as f:
            rows = json.load(f)
        for r in rows:
            found = r["params"].get("drivetrain_compliance")
            if found is None or "drivetrain_compliance" not in r["case"]:
                continue
            sc = scenario(tuple(r["case"].split("+")), r["seed"], seconds=r["seconds"])
            true = sc.truth["damping_ratio"]
            n += 1
            ok += abs(found["damping_ratio"] - true) <= TOLERANCE
            print(f"{r['case']} {r['seed']} {true:.3f} {found['damping_ratio']:.3f}")
    print(f"within {TOLERANCE}: {ok}/{n}")


if __name__ == "__main__":
    main()
