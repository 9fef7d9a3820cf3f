"""How much a recording loses to ``kill -9``: the virtual rig as its own process,
killed at a random moment, then ``ergorig recover``; the loss is the samples the live
stream had published that the recovered file does not hold.

Run: .venv/bin/python -m benchmarks.kill9_loss [--runs 8] [--flush 1.0] [--load] [--json]

``--load`` runs two busy loops beside it, as ``make test-loaded`` does.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zenoh

from daq.config import ZenohConfig
from daq.publisher import zenoh_config
from pipeline.mcap_file import messages
from rig.session import free_loopback_port


@contextlib.contextmanager
def busy_loops(on: bool) -> Iterator[None]:
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)] \
        if on else []
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def one(workdir: Path, flush_s: float, kill_after: int) -> float:
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    rig_yaml = workdir / "rig.yaml"
    rig_yaml.write_text(yaml.safe_dump({"recording": {"flush_interval_s": flush_s}}))
    p = subprocess.Popen([sys.executable, "-m", "ergorig.main", "virtual-rig", "--duration",
                          "120", "--out", str(workdir), "--config", str(rig_yaml),
                          "--zenoh-listen", ep, "--no-progress"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seen: list[int] = []
    lock = threading.Lock()

    def on(s: zenoh.Sample) -> None:
        with lock:
            seen.extend(json.loads(s.payload.to_bytes())["seq"])

    try:
        while True:
            try:
                zs = zenoh.open(zenoh_config(ZenohConfig(mode="client", listen=[],
                                                         connect=[ep])))
                break
            except zenoh.ZError:
                if p.poll() is not None:
                    raise RuntimeError("the virtual rig exited early") from None
                time.sleep(0.05)
        with zs:
            sub = zs.declare_subscriber("ergorig/virtual/crank/sample", on)
            while True:
                with lock:
                    if len(seen) >= kill_after:
                        last = max(seen)
                        break
                time.sleep(0.002)
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
            sub.undeclare()
    finally:
        if p.poll() is None:
            p.kill()
        p.wait()
    (src,) = workdir.glob("*.mcap")
    out = workdir / "recovered.mcap"
    subprocess.run([sys.executable, "-m", "ergorig.main", "recover", str(src), "-o",
                    str(out), "--json"], check=True, capture_output=True)
    recovered = max((d["seq"] for _, _, d in messages(out, ["/crank/sample"])), default=-1)
    return (last - recovered) / 1000.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--flush", type=float, default=1.0, help="recording.flush_interval_s")
    ap.add_argument("--load", action="store_true", help="two busy loops beside it")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    losses = []
    with busy_loops(args.load), tempfile.TemporaryDirectory() as d:
        for i in range(args.runs):
            w = Path(d) / str(i)
            w.mkdir()
            losses.append(one(w, args.flush, rng.randint(3000, 6000)))
            if not args.json:
                print(f"run {i + 1}: lost {losses[-1]:.3f} s", flush=True)
    a = np.array(losses)
    out: dict[str, Any] = {"flush_interval_s": args.flush, "load": args.load,
                           "runs": len(a), "lost_s": losses, "median_s": float(np.median(a)),
                           "max_s": float(a.max()), "min_s": float(a.min())}
    print(json.dumps(out) if args.json else
          f"flush {args.flush} s, {'loaded' if args.load else 'quiet'}: lost "
          f"{a.min():.2f}–{a.max():.2f} s, median {np.median(a):.2f} s over {len(a)} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
