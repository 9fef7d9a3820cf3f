"""Why the slice thread hands the GIL over: a 1 kHz sleeper beside a busy Python thread.

    .venv/bin/python -m benchmarks.gil_handover [--seconds 3] [--switch-interval S] [--json]

The sleeper stands in for the daemon's receive loop (it wakes every 1 ms and
needs the GIL at once); the other thread for the slice work (about 5 ms of
Python, then a 2 ms pause).  Three cases, side by side in one run:

* ``none``: no busy thread: the floor of this machine's timer;
* ``busy``: the work in one stretch, left to the interpreter's switch interval;
* ``handover``: the same work cut into pieces of about 0.2 ms with
  ``time.sleep(0)`` between them, as :meth:`daq.daemon.Daemon._yield` does.

It prints the sleeper's period (p50, p99, max).  Timing lives here, never in a
test.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import numpy as np

from ergorig.cli_util import number


def _work(mode: str, stop: threading.Event) -> None:
    while not stop.is_set():
        if mode == "busy":
            x = 0
            for i in range(100_000):
                x += i
        elif mode == "handover":
            for _ in range(25):
                x = 0
                for i in range(4_000):
                    x += i
                time.sleep(0)
        else:
            stop.wait(0.01)
        time.sleep(0.002)


def period_ms(mode: str, seconds: float) -> dict[str, float]:
    stop = threading.Event()
    th = threading.Thread(target=_work, args=(mode, stop), name=f"gil-{mode}")
    th.start()
    gaps = []
    try:
        t = time.perf_counter()
        for _ in range(round(seconds * 1000)):
            time.sleep(0.001)
            n = time.perf_counter()
            gaps.append(n - t)
            t = n
    finally:
        stop.set()
        th.join()
    g = np.array(gaps) * 1e3
    return {"p50_ms": float(np.percentile(g, 50)), "p99_ms": float(np.percentile(g, 99)),
            "max_ms": float(g.max())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.gil_handover",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=number(float, above=0), default=3.0,
                   help="per case (default 3)")
    p.add_argument("--switch-interval", type=number(float, above=0), default=None,
                   help="sys.setswitchinterval for the run, s (default: the interpreter's)")
    p.add_argument("--json", action="store_true", help="print JSON")
    a = p.parse_args(argv)
    if a.switch_interval is not None:
        sys.setswitchinterval(a.switch_interval)
    res = {m: period_ms(m, a.seconds) for m in ("none", "busy", "handover")}
    res["switch_interval_s"] = sys.getswitchinterval()   # type: ignore[assignment]
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"a 1 kHz sleeper's period (switch interval {sys.getswitchinterval() * 1e3:g} ms)")
        for m in ("none", "busy", "handover"):
            r = res[m]
            print(f"  {m:9s} p50 {r['p50_ms']:.2f}  p99 {r['p99_ms']:.2f}  max {r['max_ms']:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
