"""Soak: a long live virtual-rig session at 1 kHz (``make soak``; 30 min by default).

Reports lost samples, memory (RSS) growth after the first minute, and the
CPU fraction minute by minute.  Run:

    .venv/bin/python -m benchmarks.soak [--minutes 30] [--json]

Timings and figures live here, not in tests.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run(minutes: float) -> dict[str, Any]:
    from rig.virtual import run_virtual_rig

    samples: list[tuple[float, float, float]] = []   # (sim t, rss MiB, process CPU s)
    last = [-1e9]

    def progress(t: float, total: float, daemon: Any) -> None:
        if t - last[0] >= 10.0:
            last[0] = t
            samples.append((t, rss_mib(), time.process_time()))

    from rig.session import free_loopback_port

    port = free_loopback_port()
    with tempfile.TemporaryDirectory(prefix="ergorig-soak-") as d:
        summ = run_virtual_rig(minutes * 60, Path(d), progress=progress,
                               zenoh_listen=[f"tcp/127.0.0.1:{port}"])
        size = Path(summ["mcap"]).stat().st_size
    per_min = []
    for (t0, _, c0), (t1, _, c1) in zip(samples[::6], samples[6::6], strict=False):
        per_min.append((c1 - c0) / (t1 - t0))
    after_1min = [s for s in samples if s[0] >= 60.0]
    growth = after_1min[-1][1] - after_1min[0][1] if len(after_1min) > 1 else float("nan")
    return {
        "minutes": minutes, "samples": summ["samples"], "lost_samples": summ["drops"],
        "rss_mib_start": samples[0][1] if samples else None,
        "rss_mib_after_1min": after_1min[0][1] if after_1min else None,
        "rss_mib_end": samples[-1][1] if samples else None,
        "rss_growth_mib_after_1min": growth,
        "cpu_fraction_per_minute": per_min,
        "cpu_fraction_min_max": [min(per_min), max(per_min)] if per_min else None,
        "mcap_bytes": size, "note": "process CPU includes the simulator (same process)",
    }


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    out = run(a.minutes)
    print(json.dumps(out, indent=2) if a.json else out)
