"""How long after the last data frame the brake is released, in real time.

Run: .venv/bin/python -m benchmarks.brake_release [--runs N] [--json]

Each run is a 5 s real-time virtual rig with the road-load loop on and a 0.5 s frame
outage at 3 s (as ``tests/test_control.py`` sets it up); it prints the watchdog's
``since_last_frame_ms`` at the release.  The watchdog's timeout is 70 ms and the
issue's bound 100 ms; how far past the timeout a release comes depends on how
soon the machine runs the watchdog, so the figure is printed, not asserted (the test
asserts that the release comes after the timeout and within the outage).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from contract import streams as S
from pipeline.mcap_file import messages
from rig.virtual import run_virtual_rig


def _events(path: Path) -> list[dict]:
    return [d for _, _, d in messages(path, [S.EVENTS.ch])]


def one(out: Path) -> float:
    res = run_virtual_rig(
        5.0, out, realtime=True,
        overrides={"zenoh": {"enabled": False},
                   "control": {"enabled": True, "T_Eff_setpoint_Nm": 18.0}},
        sim_overrides={"faults": {"outages": [{"at_s": 3.0, "duration_s": 0.5}]}})
    ev = [e for e in _events(Path(res["mcap"])) if e.get("event") == "brake_released"]
    return float(ev[0]["since_last_frame_ms"])


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.brake_release")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    got = []
    for _ in range(a.runs):
        with tempfile.TemporaryDirectory() as d:
            got.append(one(Path(d)))
    if a.json:
        print(json.dumps({"since_last_frame_ms": got, "max_ms": max(got)}))
    else:
        print("since_last_frame_ms at release: " + ", ".join(f"{x:.1f}" for x in got)
              + f"  (max {max(got):.1f} ms; timeout 70 ms, bound 100 ms)")


if __name__ == "__main__":
    main()
