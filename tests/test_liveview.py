"""The live view: a real WebSocket client receives the Foxglove channels."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time
from pathlib import Path

import pytest
import websockets

from rig.virtual import run_virtual_rig


async def _client(port: int, want: set[str], seconds: float) -> dict[str, list[dict]]:
    got: dict[str, list[dict]] = {t: [] for t in want}
    async with websockets.connect(f"ws://127.0.0.1:{port}",
                                  subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]
                                  ) as ws:
        by_id: dict[int, str] = {}
        end = time.monotonic() + seconds
        subscribed = False
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    for c in m["channels"]:
                        by_id[c["id"]] = c["topic"]
                    if not subscribed and want <= set(by_id.values()):
                        subs = [{"id": i, "channelId": cid} for i, (cid, t) in
                                enumerate(by_id.items()) if t in want]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        sub_topic = {s["id"]: by_id[s["channelId"]] for s in subs}
                        subscribed = True
            elif msg[0] == 1 and subscribed:   # messageData: op, sub id, timestamp, payload
                sid, _ts = struct.unpack_from("<IQ", msg, 1)
                got[sub_topic[sid]].append(json.loads(msg[13:]))
    return got


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_live_view_streams_decimated_channels(tmp_path: Path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res: dict = {}
    th = threading.Thread(target=lambda: res.update(run_virtual_rig(
        8.0, tmp_path, overrides={"zenoh": {"enabled": False},
                                  "live_view": {"enabled": True, "port": port}})))
    th.start()
    want = {"/crank/sample", "/crank/cadence", "/load/t_eff", "/crank/residual"}
    while True:                           # readiness: the live view accepts a client
        assert th.is_alive(), "the virtual rig stopped before its live view listened"
        try:
            got = asyncio.run(_client(port, want, 5.0))
            break
        except OSError:
            time.sleep(0.05)
    th.join(timeout=60)
    assert res["drops"] == 0                         # a viewer never costs a sample
    for t in want:
        assert got[t], t
    seqs = [m["seq"] for m in got["/crank/sample"]]
    assert all(q % 20 == 0 for q in seqs)            # 50 Hz of the 1 kHz stream
    # In order, each once; how many arrive in the client's 5 s is the machine's
    # (a loaded one paces the rig behind the wall clock), so only a floor: half a second.
    assert seqs == sorted(set(seqs)) and len(seqs) >= 25
    assert 40 < got["/crank/cadence"][-1]["value"] < 80
