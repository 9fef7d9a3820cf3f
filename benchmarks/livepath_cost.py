"""The live path's cost per frame: 20,000 virtual-rig frames through
:meth:`daq.livepath.LivePath.feed_one`, best of 5 (docs/performance.md).

Run: .venv/bin/python -m benchmarks.livepath_cost   (PYTHONPATH=<an old checkout>
in front measures another version the same way, side by side)
"""

from __future__ import annotations

import time

import daq.livepath as L
from daq import codec as C
from rig.virtual import load_sim_config
from sim_hw.rig import VirtualRig


def main() -> None:
    codec = C.load_codec()
    frames = VirtualRig(load_sim_config(None), keep_truth=False).step_block(20000)
    best = []
    for _ in range(5):
        lp = L.LivePath(codec, 0.17, 0.0, None, 0.001, lambda t, d: None)
        t0 = time.perf_counter()
        for m in frames:
            lp.feed_one(m, m.timestamp)
        best.append((time.perf_counter() - t0) / len(frames) * 1e6)
    print(f"{L.__file__}: {min(best):.2f} µs per frame, best of 5 "
          f"({', '.join(f'{b:.2f}' for b in best)})")


if __name__ == "__main__":
    main()
