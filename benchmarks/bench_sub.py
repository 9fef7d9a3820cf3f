"""The benchmark's separate Zenoh subscriber process (``python -m benchmarks.bench_sub``).

It connects to the daemon's loopback endpoint, subscribes to a key, and for
every message that carries ``t_rx`` (the per-sample stream) (the wall time the sample's first frame
reached the daemon) records ``receipt − t_rx``.  It prints ``ready`` once
subscribed and, when its stdin closes, one JSON line with the latencies
and the sample indices it saw.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import orjson
import zenoh


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_sub")
    p.add_argument("--connect", required=True, help="zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--key", required=True)
    a = p.parse_args(argv)
    conf = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": [a.connect]},
        "scouting": {"multicast": {"enabled": False}}}))
    lat: list[float] = []
    seqs: list[int] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        now = time.time()
        msg = orjson.loads(s.payload.to_bytes())
        if "t_rx" not in msg:      # a batched topic: not a latency sample
            return
        with lock:
            seqs.extend(msg.get("seq", []))
            lat.append(now - msg["t_rx"])

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(a.key, on_sample)
        print("ready", flush=True)
        sys.stdin.read()          # the parent closes stdin to end the run
        sub.undeclare()
    with lock:
        print(json.dumps({"latency_s": lat, "seq": seqs}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
