"""The rider's display: a page served on localhost by the session.

Cadence against target in large type on a colour band (green on target,
amber/red off it), the elapsed and remaining time of the trial, and power.
It updates live from the daemon's Zenoh data (``crank/cadence``,
``crank/torque``) through Server-Sent Events: plain HTML and a few lines of
JavaScript, no framework.  Open ``http://127.0.0.1:8080/`` on the
handlebar tablet (or forward the port).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import orjson

from contract import streams as S
from contract.signing import Verifier

log = logging.getLogger(__name__)

PAGE = """<!doctype html><html><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>ergorig — rider</title>
<style>
 body{margin:0;font-family:sans-serif;background:#111;color:#eee;text-align:center}
 #band{padding:4vh 0;transition:background .3s}
 #band.on{background:#1b7f3a} #band.near{background:#b7791f} #band.off{background:#a12a2a}
 #band.idle{background:#333}
 #cadence{font-size:28vh;font-weight:bold;line-height:1}
 #unit{font-size:4vh} #target{font-size:6vh;margin-top:1vh}
 #times{font-size:6vh;margin-top:3vh} #power{font-size:5vh;margin-top:2vh;color:#9cf}
 #title{font-size:3.5vh;color:#aaa;margin-top:2vh}
</style></head><body>
<div id="band" class="idle"><div id="cadence">--</div><div id="unit">rpm</div>
<div id="target">target --</div></div>
<div id="times"><span id="elapsed">0:00</span> / <span id="remaining">-:--</span> left</div>
<div id="power">-- W</div><div id="title">waiting for the session</div>
<script>
function mmss(s){if(s==null||s<0)return"-:--";s=Math.round(s);
  return Math.floor(s/60)+":"+String(s%60).padStart(2,"0")}
const es=new EventSource("/events");
es.onmessage=e=>{const s=JSON.parse(e.data);
  const c=document.getElementById("cadence");
  c.textContent=s.cadence_rpm==null?"--":s.cadence_rpm.toFixed(0);
  document.getElementById("target").textContent=s.target_rpm==null?"target --":
    "target "+s.target_rpm.toFixed(0);
  document.getElementById("band").className=s.band;
  document.getElementById("elapsed").textContent=mmss(s.elapsed_s);
  document.getElementById("remaining").textContent=mmss(s.remaining_s);
  document.getElementById("power").textContent=s.power_W==null?"-- W":s.power_W.toFixed(0)+" W";
  document.getElementById("title").textContent=s.title||"";};
</script></body></html>"""


class RiderDisplay:
    def __init__(self, host: str = "127.0.0.1", port: int = 8080, tolerance_rpm: float = 2.0):
        self.tolerance = tolerance_rpm
        self._lock = threading.Lock()
        self.state: dict[str, Any] = {"cadence_rpm": None, "target_rpm": None, "band": "idle",
                                      "elapsed_s": None, "remaining_s": None, "power_W": None,
                                      "title": "waiting for the session", "phase": "idle"}
        self._t0: float | None = None
        self._duration = math.nan
        self._sub: Any = None
        self._torque: deque[float] = deque(maxlen=1000)
        display = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, fmt: str, *args: Any) -> None:
                log.debug("display: " + fmt, *args)

            def do_GET(self) -> None:
                if self.path == "/":
                    body = PAGE.encode()
                    self.send_response(200)
                    self.send_header("Content-Type", "text/html; charset=utf-8")
                    self.send_header("Content-Length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)
                elif self.path == "/state.json":
                    body = orjson.dumps(display.snapshot())
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.end_headers()
                    self.wfile.write(body)
                elif self.path == "/events":
                    self.send_response(200)
                    self.send_header("Content-Type", "text/event-stream")
                    self.send_header("Cache-Control", "no-cache")
                    self.end_headers()
                    try:
                        while not display._closed:
                            self.wfile.write(b"data: " + orjson.dumps(display.snapshot())
                                             + b"\n\n")
                            self.wfile.flush()
                            time.sleep(0.25)
                    except (BrokenPipeError, ConnectionResetError):
                        return
                else:
                    self.send_error(404)

        self._closed = False
        self._srv = ThreadingHTTPServer((host, port), Handler)
        self._srv.daemon_threads = True
        self.port = self._srv.server_address[1]
        self.url = f"http://{host}:{self.port}/"
        self._th = threading.Thread(target=self._srv.serve_forever, name="rider-display",
                                    daemon=True)
        self._th.start()

    # -- session side
    def trial(self, title: str, target_rpm: float, duration_s: float) -> None:
        with self._lock:
            self.state.update(title=title, target_rpm=target_rpm, phase="warm-up",
                              cadence_rpm=None, power_W=None)
            self._torque.clear()
            self._duration = duration_s
            self._t0 = None

    def recording(self) -> None:
        with self._lock:
            self.state["phase"] = "recording"
            self._t0 = time.monotonic()

    def finished(self, note: str) -> None:
        with self._lock:
            self.state.update(phase="done", title=note)
            self._t0 = None

    def follow(self, session: Any, rig_id: str, verifier: Verifier | None = None) -> None:
        """Subscribe to the daemon's data on an open Zenoh session; with ``verifier``,
        only what the daemon signed is shown (the rest is counted in it)."""
        self.unfollow()

        def on(s: Any) -> None:
            key = str(s.key_expr)
            payload = s.payload.to_bytes()
            if verifier is not None and verifier.check(
                    key, payload, s.attachment.to_bytes() if s.attachment is not None
                    else None) is not None:
                return
            msg = json.loads(payload)
            with self._lock:
                if key == cadence_key:
                    self.state["cadence_rpm"] = msg["value"]
                elif key == torque_key:
                    # Power over the last second (about a crank cycle), not one batch.
                    self._torque.extend(x for x in msg["value"] if x is not None)
                    c = self.state["cadence_rpm"]
                    if self._torque and c:
                        self.state["power_W"] = (sum(self._torque) / len(self._torque)
                                                 * c * 2 * math.pi / 60)

        cadence_key, torque_key = S.CRANK_CADENCE.key(rig_id), S.CRANK_TORQUE.key(rig_id)
        self._sub = [session.declare_subscriber(k, on) for k in (cadence_key, torque_key)]

    def unfollow(self) -> None:
        for s in self._sub or []:
            try:
                s.undeclare()
            except Exception:  # the session may be gone already
                log.debug("undeclare failed", exc_info=True)
        self._sub = None

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            st = dict(self.state)
            t0 = self._t0
        if t0 is not None:
            el = time.monotonic() - t0
            st["elapsed_s"], st["remaining_s"] = el, max(self._duration - el, 0.0)
        c, tg = st["cadence_rpm"], st["target_rpm"]
        if c is None or tg is None:
            st["band"] = "idle"
        else:
            err = abs(c - tg)
            st["band"] = "on" if err <= self.tolerance else "near" if err <= 2 * self.tolerance \
                else "off"
        return st

    def close(self) -> None:
        self._closed = True
        self.unfollow()
        self._srv.shutdown()
        self._srv.server_close()
