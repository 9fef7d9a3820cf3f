"""What the model monitor costs per crank cycle.

``python -m benchmarks.monitor_cost [--seconds S] [--rounds N]``: records S seconds
(default 120) of the virtual rig at 60 rpm against the compliant nominal
(deploy/discover/rig-road-compliant.yaml), then runs the monitor over it N times
(default 3), ``ergorig monitor``'s way: 100 samples at a time.  Prints the median
round's time per judged cycle and per second of recording (one cycle a second at
60 rpm: the fraction of one core the live monitor would take).  The chain loosens
10 s before the end (K_Eff 3000 → 2000), so that one event is diagnosed; the rounds
include that diagnosis once, and its own time is the median of N more runs of it.
docs/monitor.md and docs/performance.md quote it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from pipeline.monitor import DiagnosisInput, ModelMonitor, diagnose, drive_params, replay
from pipeline.recording import read_mcap, read_t_eff
from rig.virtual import run_virtual_rig

RIG = Path(__file__).resolve().parents[1] / "deploy" / "discover" / "rig-road-compliant.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        s = run_virtual_rig(a.seconds, d, config=str(RIG), realtime=False,
                            sim_overrides={"changes": [{"at_s": a.seconds - 10.0,
                                                        "set": {"drive.K_Eff": 2000.0}}]})
        rec = read_mcap(s["mcap"])
        t_eff = read_t_eff(s["mcap"], len(rec.t))
        rounds, out = [], {}
        for _ in range(a.rounds):
            t0 = time.perf_counter()
            out = replay(rec, t_eff)
            rounds.append(time.perf_counter() - t0)
    el = statistics.median(rounds)
    cycles = len(out["cycles"])
    mon = ModelMonitor(drive_params(rec.nominal), 1.0 / rec.sample_rate_hz)
    got = mon.add(rec.t, rec.angle * 57.29577951308232 % 360.0, rec.torque,
                  t_eff if t_eff is not None else rec.t * 0 + rec.nominal.T_Eff)
    inputs = [x for x in got if isinstance(x, DiagnosisInput)]
    diag_s = []
    for _ in range(a.rounds if inputs else 0):
        t0 = time.perf_counter()
        diagnose(inputs[0])
        diag_s.append(time.perf_counter() - t0)
    print(json.dumps({"recording_s": a.seconds, "cycles": cycles, "rounds_s": rounds,
                      "ms_per_cycle": 1000 * el / cycles,
                      "core_fraction_live": el / a.seconds, "events": len(out["events"]),
                      "diagnoses": [d["verdict"] + " " + str(d["effect"])
                                    for d in out["diagnoses"]],
                      "diagnosis_s": statistics.median(diag_s) if diag_s else None},
                     indent=2))


if __name__ == "__main__":
    main()
