"""The fault matrix: each fault injected alone on the virtual rig, counted by the daemon.

Run: .venv/bin/python -m benchmarks.fault_matrix   (prints the table in docs/faults.md;
it lives here, not in benchmarks/, because the tests run it too)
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
    "extended-id spoofs of 0x100": ({"kind": "extended_spoof", "probability": 0.005},
                                    "extended_frames", False),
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
    "jumped sequence counter (+500)": ({"kind": "seq_jump", "node": "encoder",
                                        "probability": 0.0005, "seq_offset": 500},
                                       "seq_outliers", True),
    "node counter reset (pedal_r)": ({"kind": "seq_reset", "node": "pedal_r", "at_s": 3.0},
                                     "seq_realigned.pedal_r", False),
    "bus outage (2 s)": ({"outage": {"at_s": 2.0, "duration_s": 2.0}}, "bus_outages", True),
}


def counter(counters: dict[str, Any], name: str) -> int:
    if name == "missing_frames":
        return int(sum(counters["missing_frames"].values()))
    if "." in name:
        a, b = name.split(".")
        return int(counters[a][b])
    return int(counters[name])


def run_case(name: str, workdir: Path) -> dict[str, Any]:
    from rig.virtual import run_virtual_rig

    fault, key, loses = CASES[name]
    faults: dict[str, Any] = ({"outages": [fault["outage"]]} if "outage" in fault
                              else {"inject": [fault]})
    s = run_virtual_rig(SECONDS, workdir, realtime=False,
                        overrides={"zenoh": {"enabled": False}},
                        sim_overrides={"faults": {**faults, "seed": 11}})
    c = s["counters"]
    injected = int(s.get("injected", {}).get(fault.get("kind", "outage"), 0))
    affected = int(s.get("affected_samples", 0)) if loses else 0
    lost_good = N - s["samples"] + (s["dropped_samples"] + s["incomplete_samples"] - affected)
    events, flags = _events_and_flags(Path(s["mcap"]))
    return {"fault": name, "kind": fault.get("kind", "outage"), "injected": injected,
            "counted": counter(c, key), "counter": key, "events": events, "flags": flags,
            "affected_samples": affected, "lost_good_samples": lost_good,
            "samples": s["samples"]}


def _events_and_flags(mcap: Path) -> tuple[list[str], list[int]]:
    """The events the daemon raised, and the flag bits set on ``/crank/sample``."""
    from contract import streams as S
    from pipeline.mcap_file import messages

    events: set[str] = set()
    bits = 0
    for topic, _, d in messages(mcap, [S.EVENTS.ch, S.CRANK_SAMPLE.ch]):
        if topic == S.EVENTS.ch:
            events.add(d["event"])
        else:
            bits |= int(d["flags"])
    return sorted(events), [b for b in (1, 2, 4, 8, 16, 32) if bits & b]


def table(rows: list[dict[str, Any]]) -> list[str]:
    """The matrix as docs/faults.md prints it (the test compares the two)."""
    out = ["| fault | kind | injected | counted | counter | events | flags | samples hit "
           "| good samples lost |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ev = ", ".join(f"`{e}`" for e in r["events"]) or "—"
        fl = ", ".join(str(b) for b in r["flags"]) or "—"
        out.append(f"| {r['fault']} | `{r['kind']}` | {r['injected']} | {r['counted']} | "
                   f"`{r['counter']}` | {ev} | {fl} | {r['affected_samples']} | "
                   f"{r['lost_good_samples']} |")
    return out


def main() -> int:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for i, name in enumerate(CASES):
            rows.append(run_case(name, Path(d) / str(i)))
    print("\n".join(table(rows)))
    return 0 if all(r["injected"] == r["counted"] and r["lost_good_samples"] == 0
                    for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
