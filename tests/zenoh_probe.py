"""Two processes a hostile neighbour and a lab client would run against a rig's data
endpoint, for tests/test_forgery.py (``python tests/zenoh_probe.py forge|listen ...``).

``forge MODE CONNECT SECONDS KEY...``: a session in ``client`` or ``peer`` mode that, for
``SECONDS``, puts, deletes and publishes through declared publishers on every KEY (a
key expression, wildcards included), and answers queries on each with a forged reply.
Every forged payload holds ``FORGED``.  It prints ``forging`` once it has started.

``verified peer CONNECT LISTEN RIG``: ergorig's own client of the stream (checking the
daemon's signature) beside a raw subscriber, in a peer that listens on LISTEN, so that a
forger can link to it around the daemon; prints what each took in.

``listen MODE CONNECT [LISTEN]``: a session in ``client`` mode (or ``peer``, listening
on LISTEN) subscribed, as the README's subscriber is, on exactly
``ergorig/virtual/crank/sample`` and ``ergorig/virtual/status``, that also queries
``ergorig/virtual/status`` every 0.2 s.  It prints ``subscribed``, then, when a line
comes on stdin, one JSON object: the genuine and the forged samples, deletes and
replies it received.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import zenoh


def _config(mode: str, connect: str, listen: str | None = None) -> zenoh.Config:
    conf: dict = {"mode": mode, "connect": {"endpoints": [connect]},
                  "scouting": {"multicast": {"enabled": False}}}
    if listen:
        conf["listen"] = {"endpoints": [listen]}
    elif mode == "peer":
        conf["listen"] = {"endpoints": []}
    return zenoh.Config.from_json5(json.dumps(conf))


def forge(mode: str, connect: str, seconds: float, keys: list[str]) -> None:
    payload = json.dumps({"seq": [10**9], "t": [0.0], "torque": [9999.0], "angle": [0.0],
                          "flags": [0], "value": [9999.0], "samples": 10**9,
                          "note": "FORGED"}).encode()
    with zenoh.open(_config(mode, connect)) as s:
        queryables = [s.declare_queryable(k, lambda q: q.reply(q.key_expr, payload))
                      for k in keys]
        publishers = [s.declare_publisher(k) for k in keys]
        print("forging", flush=True)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for k, p in zip(keys, publishers, strict=True):
                s.put(k, payload)
                s.delete(k)
                p.put(payload)
            time.sleep(0.05)
        for x in (*queryables, *publishers):
            x.undeclare()


def listen(mode: str, connect: str, listen_ep: str | None) -> None:
    counts = {"genuine": 0, "forged": 0, "deletes": 0, "genuine_replies": 0,
              "forged_replies": 0}
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        with lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                counts["deletes"] += 1
            elif b"FORGED" in sample.payload.to_bytes():
                counts["forged"] += 1
            else:
                counts["genuine"] += 1

    with zenoh.open(_config(mode, connect, listen_ep)) as s:
        subs = [s.declare_subscriber(k, on) for k in ("ergorig/virtual/crank/sample",
                                                       "ergorig/virtual/status")]
        print("subscribed", flush=True)
        stop = threading.Event()

        def query() -> None:
            while not stop.wait(0.2):
                for r in s.get("ergorig/virtual/status", timeout=0.5):
                    if r.ok is None:
                        continue
                    with lock:
                        forged = b"FORGED" in r.ok.payload.to_bytes()
                        counts["forged_replies" if forged else "genuine_replies"] += 1

        th = threading.Thread(target=query, daemon=True)
        th.start()
        sys.stdin.readline()
        stop.set()
        th.join()
        for x in subs:
            x.undeclare()
    print(json.dumps(counts), flush=True)


def verified(connect: str, listen_ep: str, rig: str) -> None:
    """A peer listening on ``listen_ep`` and connected to the daemon at ``connect``, with
    ergorig's own client (the wizard's RigLink, checking the daemon's signature with the
    key it left for this endpoint) beside a raw subscriber on the same key."""
    from calibration.wizard import RigLink
    from contract.signing import Verifier
    from daq.datakey import client_key

    raw = {"forged": 0, "genuine": 0}

    def on(sample: zenoh.Sample) -> None:
        raw["forged" if b"FORGED" in sample.payload.to_bytes() else "genuine"] += 1

    with zenoh.open(_config("peer", connect, listen_ep)) as s:
        link = RigLink(s, rig, verifier=Verifier(client_key(None, rig, connect)))
        sub = s.declare_subscriber(f"ergorig/{rig}/crank/torque", on)
        print("subscribed", flush=True)
        sys.stdin.readline()
        sub.undeclare()
        link.close()
        torque = link.arrays("crank/torque")
        print(json.dumps({"raw": raw, "latest_seq": link.latest_seq(),
                          "refused": link.refused(),
                          "max_value": float(max(torque["value"], default=0.0))
                          if torque else 0.0}), flush=True)


if __name__ == "__main__":
    what, mode, connect, *rest = sys.argv[1:]
    if what == "forge":
        forge(mode, connect, float(rest[0]), rest[1:])
    elif what == "verified":
        verified(connect, rest[0], rest[1])
    else:
        listen(mode, connect, rest[0] if rest else None)
