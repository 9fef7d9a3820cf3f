"""The model monitor's figures for docs/monitor.md: how soon each change is told, and
how often an unchanged rig raises an event.

``python -m benchmarks.monitor_figures [--minutes M] [--seeds N] [--workers W]``:

* **detection**: the virtual rig (preset ``road``, 60 rpm) recorded through the
  daemon's decode, derive and record path against the compliant nominal, each change
  at 30 s (the chain's K_Eff 3000 → 2000, the dynamometers' gain 1.06, a torque lag of
  8 ms, a wind c2 of 0.3); the monitor replayed over it as it runs live.  Prints when
  the event and the diagnosis came, after the change, and what the diagnosis said.
* **false events**: ``M`` minutes in all (default 30) of the same rig unchanged, in
  ``N`` recordings of its own seed each (default 6); prints the cycles judged, the
  events, and the events per hour.

Recordings are made ``W`` at a time (default 2) in worker processes.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

DRIVE = {"kind": "compliant", "I_Eff": 101.6, "T_Eff": 20.7, "I_Crk": 0.06, "K_Eff": 3000.0,
         "C_Eff": 2.0}
CHANGE_AT = 30.0
CHANGES = {"K_Eff 3000 → 2000 N·m/rad": {"drive.K_Eff": 2000.0},
           "torque gain 1.00 → 1.06": {"sensors.torque_gain": 1.06},
           "torque lag 0 → 8 ms": {"sensors.torque_delay_s": 0.008},
           "wind c2 0 → 0.3": {"drive.wind_c2": 0.3}}


def _judged(seconds: float, seed: int, change: dict[str, Any] | None) -> dict[str, Any]:
    from pipeline.monitor import replay
    from pipeline.recording import read_mcap, read_t_eff
    from rig.virtual import load_sim_config, record_simulation

    sim = {"preset": "road", "seed": seed}
    if change:
        sim["changes"] = [{"at_s": CHANGE_AT, "set": change}]
    with tempfile.TemporaryDirectory() as d:
        path = record_simulation(load_sim_config(None, sim), Path(d), seconds, nominal=DRIVE)
        rec = read_mcap(path)
        out = replay(rec, read_t_eff(path, len(rec.t)))
    out.pop("cycles")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    each = 60.0 * a.minutes / a.seeds
    with ProcessPoolExecutor(a.workers) as pool:
        changed = {k: pool.submit(_judged, CHANGE_AT + 15.0, 1, v) for k, v in CHANGES.items()}
        quiet = [pool.submit(_judged, each, 100 + s, None) for s in range(a.seeds)]
        detection = []
        for name, f in changed.items():
            o = f.result()
            ev = [e for e in o["events"] if e["kind"] == "mismatch"]
            dg = o["diagnoses"]
            detection.append({
                "change": name, "events": len(ev),
                "event_began_s": ev[0]["began_s"] if ev else None,
                "event_after_s": ev[0]["t"] - CHANGE_AT if ev else None,
                "diagnosis_after_s": dg[0]["t"] - CHANGE_AT if dg else None,
                "verdict": dg[0]["verdict"] if dg else None,
                "effect": dg[0]["effect"] if dg else None, "params": dg[0]["params"] if dg else None})
        runs = [f.result() for f in quiet]
    judged = sum(r["cycles_judged"] for r in runs)
    events = sum(sum(e["kind"] == "mismatch" for e in r["events"]) for r in runs)
    hours = judged / 3600.0          # one cycle a second at 60 rpm
    print(json.dumps({
        "detection": detection,
        "unchanged": {"recordings": a.seeds, "seconds_each": each, "cycles_judged": judged,
                      "events": events, "events_per_hour": events / hours if hours else None,
                      "per_recording": [{"cycles_judged": r["cycles_judged"],
                                         "events": len(r["events"]),
                                         "floor_deg": r["floor_deg"]} for r in runs]},
    }, indent=2))


if __name__ == "__main__":
    main()
