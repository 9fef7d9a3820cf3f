"""The rider's display, verified in a real headless Chromium during a live session."""

from __future__ import annotations

import asyncio
import json
import shutil
import socket
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import pytest
import websockets
import yaml

from rig.trials import run_session
from study.rider_display import RiderDisplay

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _free() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _evaluate(ws_url: str, expr: str) -> object:
    async with websockets.connect(ws_url, max_size=None) as ws:
        await ws.send(json.dumps({"id": 1, "method": "Runtime.evaluate",
                                  "params": {"expression": expr, "returnByValue": True}}))
        while True:
            m = json.loads(await ws.recv())
            if m.get("id") == 1:
                return m["result"]["result"]["value"]


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (make test installs "
                                             "the distribution's package when it can)")
@pytest.mark.timeout(120)
def test_rider_page_in_headless_chromium_during_a_live_session(tmp_path: Path):
    proto = tmp_path / "p.yaml"
    proto.write_text(yaml.safe_dump({
        "study": "display", "subjects": {"ids": ["S01"]},
        "conditions": [{"name": "road60", "title": "road 60", "inertia_kgm2": 101.6,
                        "T_Eff_Nm": 20.7, "cadence_rpm": 60, "duration_s": 10,
                        "warmup_s": 8}]}))
    display = RiderDisplay(port=0)
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(run_session(
        str(proto), "S01", tmp_path / "st", virtual=True, operator="t", notes="", ask=None,
        log=lambda m: None, display=display)))
    th.start()
    port = _free()
    browser = subprocess.Popen([CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu",
                                f"--remote-debugging-port={port}", "--remote-allow-origins=*",
                                f"--user-data-dir={tmp_path / 'chrome'}", display.url],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        page = None
        for _ in range(100):
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
                page = next(t for t in tabs if t.get("type") == "page")
                break
            except (OSError, StopIteration):
                time.sleep(0.1)
        assert page is not None, "Chromium did not open the page"
        # Readiness, not a fixed wait: the page follows the recording trial over SSE;
        # read it once it shows a cadence and a running clock (the test's timeout
        # bounds a page that never does).
        shown = None
        while th.is_alive():
            try:
                shown = asyncio.run(_evaluate(page["webSocketDebuggerUrl"],
                                              """JSON.stringify({
                    cadence: document.getElementById('cadence').textContent,
                    target: document.getElementById('target').textContent,
                    band: document.getElementById('band').className,
                    elapsed: document.getElementById('elapsed').textContent,
                    remaining: document.getElementById('remaining').textContent,
                    power: document.getElementById('power').textContent})"""))
            except KeyError:          # the page's script has not run yet
                time.sleep(0.2)
                continue
            now = json.loads(shown)
            if now["cadence"].replace(".", "", 1).isdigit() and now["elapsed"] not in \
                    ("0:00", "0:01", "0:02") and now["power"].endswith(" W") \
                    and now["power"][:-2].replace(".", "", 1).isdigit():   # not "-- W"
                break
            time.sleep(0.2)
    finally:
        browser.terminate()
        browser.wait(timeout=20)
        th.join(timeout=60)
        display.close()
    s = json.loads(shown)  # type: ignore[arg-type]
    assert 57 <= float(s["cadence"]) <= 63, s
    assert s["target"] == "target 60" and s["band"] == "on", s
    assert s["elapsed"] != "0:00" and s["remaining"] != "-:--", s
    assert s["power"].endswith(" W") and 100 < float(s["power"][:-2]) < 170, s  # ≈ 130 W
    assert [t["accepted"] for t in out["trials"]] == [True]
