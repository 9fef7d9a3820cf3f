"""How each constant of a discovered model follows the cadence.

``python -m benchmarks.cadence_slopes CASE:SEED [CASE:SEED ...]``: records each seeded
scenario (``CASE`` as ``benchmarks.discovery_seeds --case`` takes it: effects joined
by '+', or ``outside:NAME``), runs ``discover``, and refits the model it found on the
recording's consecutive blocks (``passes.checks.cadence_scaling``, from the final model's
values; a constant the check took out is shown as the check measured it).  Prints, per constant, its
log-log slope against the blocks' median cadences with its standard error, and the
block values: the figures behind the lag constants' line in docs/discovery.md.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from discovery_service.parallel import fit_in_processes
from pipeline.discovery import discover
from pipeline.discovery.passes.checks import STATIONARY, cadence_scaling
from pipeline.recording import read_mcap
from rig.virtual import record_scenario
from sim_hw.concealed import scenario


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.cadence_slopes")
    ap.add_argument("cases", nargs="+", metavar="CASE:SEED")
    a = ap.parse_args()
    print("case seed constant slope slope_se values@rpm")
    for item in a.cases:
        case, _, seed = item.rpartition(":")
        effects = case if case.startswith("outside") else tuple(case.split("+"))
        sc = scenario(effects, int(seed))
        with tempfile.TemporaryDirectory() as d:
            rec = read_mcap(record_scenario(sc, Path(d)))
        found = discover(rec, fit_all=fit_in_processes())
        spec = found.final.spec
        rows = {n: v for n, v in cadence_scaling(
            spec, [n for n in STATIONARY if n in spec.values], found.batch).items()}
        # A constant the check took out: its slope as the check measured it.
        rows.update({st["param"]: st for st in found.steps
                     if st.get("against") == "cadence"})
        for n, v in rows.items():
            vals = ", ".join(f"{x:.4g}@{c:.0f}" for x, c in zip(v["values"], v["cadence_rpm"],
                                                                strict=True))
            print(f"{sc.name} {seed} {n} {v['slope']:+.3f} {v['slope_se']:.3f} {vals}",
                  flush=True)

if __name__ == "__main__":
    main()
