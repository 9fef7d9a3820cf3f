"""What the data session's access control costs a put: the daemon's session with
and without :func:`daq.publisher.data_acl`, side by side, three rounds, with a
client subscribed on loopback (docs/performance.md).

Run: .venv/bin/python -m benchmarks.acl_cost
"""

from __future__ import annotations

import json
import time

import zenoh

from daq.config import ZenohConfig
from daq.publisher import zenoh_config


def run(acl: bool, n: int = 20000, port: int = 17551) -> tuple[float, int]:
    ep = f"tcp/127.0.0.1:{port}"
    d = zenoh.open(zenoh_config(ZenohConfig(listen=[ep]), rig_id="virtual" if acl else None))
    c = zenoh.open(zenoh_config(ZenohConfig(mode="client", listen=[], connect=[ep])))
    got = [0]
    s = c.declare_subscriber("ergorig/virtual/**", lambda x: got.__setitem__(0, got[0] + 1))
    p = d.declare_publisher("ergorig/virtual/crank/sample")
    while not p.matching_status.matching:  # type: ignore[attr-defined]  # the stub says bool
        time.sleep(0.005)
    payload = json.dumps({"seq": [1], "t": [0.001], "torque": [20.0], "angle": [12.0],
                          "flags": [0], "t_rx": 1.0}).encode()
    t0, w0 = time.process_time(), time.perf_counter()
    for _ in range(n):
        p.put(payload)
    while got[0] < n * 0.99 and time.perf_counter() - w0 < 10:
        time.sleep(0.01)
    cpu = time.process_time() - t0
    s.undeclare()
    p.undeclare()
    c.close()
    d.close()
    return cpu / n * 1e6, got[0]


def main() -> None:
    from rig.session import free_loopback_port

    for _ in range(3):
        for acl in (False, True):
            us, got = run(acl, port=free_loopback_port())
            print(f"{'with ACL' if acl else 'no ACL  '}: {us:.2f} µs CPU per put "
                  f"(both sessions), {got} of 20000 received")


if __name__ == "__main__":
    main()
