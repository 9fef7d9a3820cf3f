"""How long `ergorig analyze` takes on a 60 s recording (issue: seconds, not minutes).

Run: .venv/bin/python -m benchmarks.bench_analyze
Prints the figures; asserts nothing (timings live here, not in tests).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from pipeline.analyze import analyze
from pipeline.recording import read_mcap
from rig.virtual import load_sim_config, record_simulation


def measure(seconds: float = 60.0) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        path = record_simulation(load_sim_config(None), Path(d), seconds)
        t1 = time.perf_counter()
        rec = read_mcap(path)
        t2 = time.perf_counter()
        a = analyze(rec)
        t3 = time.perf_counter()
    return {"recording_s": seconds, "record_s": t1 - t0, "read_mcap_s": t2 - t1,
            "analyze_s": t3 - t2, "read_and_analyze_s": t3 - t1,
            "compliant_K_Eff": a.compliant.params.K_Eff}


if __name__ == "__main__":
    print(json.dumps(measure(), indent=2))
