"""The fault matrix: each fault injected alone on the virtual rig, counted by the daemon.

Run: .venv/bin/python -m benchmarks.fault_matrix   (prints the table in docs/faults.md)
``tests/test_faults.py`` runs the same cases and demands exact counts.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

SECONDS = 6.0
N = round(SECONDS * 1000)

# name → (fault, the daemon's counter for it, frame loss: do its samples go incomplete?)
CASES: dict[str, tuple[dict[str, Any], str, bool]] = {
    "random frame loss": ({"kind": "drop", "probability": 0.002}, "missing_frames", True),
    "burst loss (25 samples)": ({"kind": "burst", "at_s": 2.0, "samples": 25},
                                "dropped_samples", True),
    "duplicated frames": ({"kind": "duplicate", "probability": 0.002}, "duplicates", False),
    "reordering": ({"kind": "reorder", "probability": 0.002}, "reordered_frames", False),
    "corrupted checksum": ({"kind": "corrupt", "probability": 0.002}, "bad_checksum", True),
    "unknown ids": ({"kind": "unknown_id", "probability": 0.005}, "unknown_id", False),
    "wrong DLC": ({"kind": "wrong_dlc", "probability": 0.002}, "bad_dlc", True),
    "error frames": ({"kind": "error_frame", "probability": 0.005}, "error_frames", False),
    "stuck force channel": ({"kind": "stuck", "at_s": 2.0, "duration_s": 1.0},
                            "stuck_episodes", False),
    "saturated force channel": ({"kind": "saturate", "at_s": 2.0, "duration_s": 0.5},
                                "saturated_samples", False),
    "encoder glitch": ({"kind": "encoder_glitch", "probability": 0.002}, "encoder_glitches",
                       False),
    "potentiometer disconnected": ({"kind": "pot_disconnect", "at_s": 2.0, "duration_s": 1.0},
                                   "pot_out_of_range", False),
    "heartbeat lost (brake node)": ({"kind": "heartbeat_loss", "node": "brake", "at_s": 2.0,
                                     "duration_s": 2.0}, "heartbeat_lost.brake", False),
    "adapter clock jump (+5 s)": ({"kind": "clock_jump", "at_s": 3.0, "jump_s": 5.0},
                                  "timestamp_jumps", False),
}


def counter(counters: dict[str, Any], name: str) -> int:
    if name == "missing_frames":
        return int(sum(counters["missing_frames"].values()))
    if "." in name:
        a, b = name.split(".")
        return int(counters[a][b])
    return int(counters[name])


def run_case(name: str, workdir: Path) -> dict[str, Any]:
    from ergorig.virtual_rig import run_virtual_rig

    fault, key, loses = CASES[name]
    s = run_virtual_rig(SECONDS, workdir, realtime=False,
                        overrides={"zenoh": {"enabled": False}},
                        sim_overrides={"faults": {"inject": [fault], "seed": 11}})
    c = s["counters"]
    injected = int(s.get("injected", {}).get(fault["kind"], 0))
    affected = int(s.get("affected_samples", 0)) if loses else 0
    lost_good = N - s["samples"] + (s["dropped_samples"] + s["incomplete_samples"] - affected)
    return {"fault": name, "injected": injected, "counted": counter(c, key), "counter": key,
            "affected_samples": affected, "lost_good_samples": lost_good,
            "samples": s["samples"]}


def main() -> int:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for i, name in enumerate(CASES):
            rows.append(run_case(name, Path(d) / str(i)))
    print("| fault | injected | counted | counter | samples hit | good samples lost |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['fault']} | {r['injected']} | {r['counted']} | `{r['counter']}` | "
              f"{r['affected_samples']} | {r['lost_good_samples']} |")
    return 0 if all(r["injected"] == r["counted"] and r["lost_good_samples"] == 0
                    for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
