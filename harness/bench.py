"""``ergorig bench``: the daemon's cost, measured side by side with the obvious way.

Every figure comes from one run on this machine (see docs/performance.md):

* live phases, each on the same seeded virtual-rig traffic paced at 1 kHz on
  an in-process python-can ``virtual`` channel: our daemon (with a separate
  Zenoh subscriber process measuring latency), our daemon recording only,
  the naive per-frame daemon (:mod:`harness.naive`), the floor (a
  loop that only receives each frame and puts each sample, which bounds the
  naive ÷ ours ratio any design can reach here), and python-can's own
  ``Notifier`` + ``Logger``; interleaved in rounds, each reported as its
  median round (:func:`combine_rounds`);
* CPU per phase is read per thread from ``/proc/self/task``: everything in
  the process except the simulator's thread and the benchmark's clock;
* the receive cost per frame of the virtual bus (to project SocketCAN);
* replay of a recorded candump log through decode → derive → record;
* the simulator as fast as possible; ``analyze`` and ``discover`` on a 60 s
  recording.

This is a composition module: it may import :mod:`sim_hw`.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np

from calibration.files import load_calibration
from contract import streams as S
from daq import codec as C
from rig.config import RigConfig
from rig.session import daemon_session, free_loopback_port
from rig.virtual import load_sim_config, record_simulation, write_virtual_calibration
from sim_hw.rig import VirtualRig
from sim_hw.runner import SimRunner

RIG = "bench"
TARGETS: dict[str, tuple[str, float]] = {
    "live_cpu_fraction": ("<=", 0.15),
    "naive_over_ours_cpu": (">=", 3.0),
    "replay_realtime_factor": (">=", 150.0),
    "latency_p99_ms": ("<=", 2.0),
    "lost_samples": ("<=", 0),
    "sim_realtime_factor": (">=", 50.0),
    "discover_s": ("<=", 60.0),
}
_TICK = os.sysconf("SC_CLK_TCK")


def thread_cpu() -> dict[int, float]:
    """CPU seconds (user + system) of every thread of this process, by native id."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat", "rb") as f:
                stat = f.read()
        except OSError:        # the thread ended meanwhile
            continue
        fields = stat[stat.rindex(b")") + 2:].split()
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / _TICK
    return out


def process_cpu(pid: int) -> float:
    """CPU seconds (user + system) of another process (NaN once it has gone)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return float("nan")
    fields = stat[stat.rindex(b")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def _comm(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return "?"


class Window:
    """Measure the CPU of all threads but the excluded ones over a wall-clock window."""

    def __init__(self, warmup: float, seconds: float, stop: threading.Event):
        self.warmup, self.seconds, self.stop = warmup, seconds, stop
        self.exclude: set[int] = set()
        #: Other processes measured over the same window, by name (not in ``cpu``).
        self.processes: dict[str, int] = {}
        self.process_fraction: dict[str, float] = {}
        self.cpu = float("nan")
        self.wall = float("nan")
        self.by_thread: dict[str, float] = {}
        self._t = threading.Thread(target=self._run, name="bench-clock", daemon=True)

    def start(self) -> None:
        self._t.start()

    def join(self) -> None:
        self._t.join()

    def _run(self) -> None:
        self.exclude.add(threading.get_native_id())
        if self.stop.wait(self.warmup):
            return
        p0 = {k: process_cpu(pid) for k, pid in self.processes.items()}
        c0, w0 = thread_cpu(), time.perf_counter()
        self.stop.wait(self.seconds)
        c1, w1 = thread_cpu(), time.perf_counter()
        self.process_fraction = {k: (process_cpu(pid) - p0[k]) / (w1 - w0)
                                 for k, pid in self.processes.items()}
        self.stop.set()
        names = {t.native_id: t.name for t in threading.enumerate()}
        d = {tid: c - c0.get(tid, 0.0) for tid, c in c1.items() if tid not in self.exclude}
        self.cpu = sum(d.values())
        self.wall = w1 - w0
        for tid, v in d.items():
            if v > 0:
                n = names.get(tid) or "native:" + _comm(tid)
                self.by_thread[n] = self.by_thread.get(n, 0.0) + v / self.wall

    @property
    def fraction(self) -> float:
        return self.cpu / self.wall


@contextlib.contextmanager
def _traffic(seed: int) -> Iterator[tuple[str, can.BusABC, SimRunner, threading.Event]]:
    """A paced 1 kHz virtual rig on a private virtual channel."""
    sim = load_sim_config(None, {"rig_id": RIG, "seed": seed})
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    sim_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    stop = threading.Event()
    runner = SimRunner(VirtualRig(sim, keep_truth=False), sim_bus, realtime=True, stop=stop)
    try:
        yield channel, sim_bus, runner, stop
    finally:
        stop.set()
        if runner.is_alive():
            runner.join()
        sim_bus.shutdown()


def live_phase(kind: str, seconds: float, warmup: float, seed: int, workdir: Path,
          log: Callable[[str], None]) -> dict[str, Any]:
    log(f"live phase '{kind}': {warmup:.0f} s warm-up + {seconds:.0f} s measured")
    port = free_loopback_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out: dict[str, Any] = {"kind": kind, "transport": "python-can virtual (in-process)"}
    with _traffic(seed) as (channel, _sim_bus, runner, stop):
        bus = can.Bus(interface="virtual", channel=channel, rx_queue_size=0)
        win = Window(warmup, seconds, stop)
        sub: subprocess.Popen[str] | None = None
        try:
            if kind in ("ours", "ours_record_only", "ours_monitor"):
                cfg = RigConfig(rig_id=RIG, zenoh={"enabled": kind != "ours_record_only",
                                                   "listen": [endpoint]},
                                recording={"directory": str(workdir / kind)},
                                bus={"send_status": False},
                                monitor={"enabled": kind == "ours_monitor"})
                sim = load_sim_config(None, {"rig_id": RIG})
                cal = load_calibration(write_virtual_calibration(sim, RIG, workdir / kind),
                                       rig_id=RIG)
                with daemon_session(cfg, bus, cal) as s:
                    if kind != "ours_record_only":
                        sub = _subscriber(endpoint)
                    if s.daemon.monitor is not None and s.daemon.monitor.pid is not None:
                        win.processes["monitor_worker"] = s.daemon.monitor.pid
                    runner.start()
                    win.exclude.add(_native_id(runner))
                    win.start()
                    dstop = _stop_when_drained(runner, lambda: s.daemon.n.frames, win)
                    s.daemon.run(stop=dstop)
                    summ = s.daemon.summary()
                out["lost_samples"] = summ["dropped_samples"] + summ["incomplete_samples"]
                out["samples"] = summ["samples"]
                out["bad_frames"] = (summ["counters"]["bad_checksum"]
                                     + summ["counters"]["bad_dlc"])
            elif kind in ("naive", "floor"):
                import zenoh

                from daq.config import ZenohConfig
                from daq.publisher import zenoh_config
                from harness.naive import FloorLoop, NaiveDaemon

                zs = zenoh.open(zenoh_config(ZenohConfig(listen=[endpoint])))
                try:
                    nd: NaiveDaemon | FloorLoop = (
                        NaiveDaemon(bus, zs, RIG, workdir / "naive.mcap") if kind == "naive"
                        else FloorLoop(bus, zs, RIG))
                    sub = _subscriber(endpoint)
                    runner.start()
                    win.exclude.add(_native_id(runner))
                    win.start()
                    nd.run(_stop_when_drained(runner, lambda: nd.frames, win))
                    nd.close()
                finally:
                    zs.close()
                out["samples"] = nd.samples
            elif kind == "can_logger":
                logger = can.Logger(str(workdir / "python-can.log"))
                notifier = can.Notifier(bus, [logger], timeout=0.05)
                runner.start()
                win.exclude.add(_native_id(runner))
                win.start()
                stop.wait()
                notifier.stop()
                logger.stop()
            else:
                raise ValueError(kind)
        finally:
            stop.set()
            win.join()
            if sub is not None:
                lat = _finish_subscriber(sub)
                out.update(lat)
            bus.shutdown()
    out["cpu_fraction"] = win.fraction
    out.update({f"{k}_cpu_fraction": v for k, v in win.process_fraction.items()})
    out["threads"] = {k: round(v, 4) for k, v in sorted(win.by_thread.items(),
                                                        key=lambda kv: -kv[1])}
    out["sim_late_ms_max"] = runner.late_ms_max
    return out


def _stop_when_drained(runner: SimRunner, received: Callable[[], int], win: Window
                       ) -> threading.Event:
    """An event set once the simulator has stopped and every frame it sent is in."""
    done = threading.Event()

    def watch() -> None:
        runner.done.wait()
        end = time.monotonic() + 5.0
        while received() < runner.sent and time.monotonic() < end:
            time.sleep(0.01)
        done.set()

    t = threading.Thread(target=watch, name="bench-drain", daemon=True)
    t.start()
    win.exclude.add(_native_id(t))
    return done


def _native_id(t: threading.Thread) -> int:
    for _ in range(200):
        if t.native_id is not None:
            return t.native_id
        time.sleep(0.001)
    raise RuntimeError("thread did not start")


def _subscriber(endpoint: str) -> subprocess.Popen[str]:
    p = subprocess.Popen([sys.executable, "-m", "benchmarks.bench_sub", "--connect", endpoint,
                          "--key", S.rig_wildcard(RIG, S.CRANK)],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    line = p.stdout.readline()
    if line.strip() != "ready":
        p.kill()
        raise RuntimeError(f"benchmark subscriber did not start: {line!r}")
    return p


def _finish_subscriber(p: subprocess.Popen[str]) -> dict[str, Any]:
    try:
        out, _ = p.communicate(input="", timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        return {"latency_error": "subscriber did not answer"}
    d = json.loads(out.strip().splitlines()[-1])
    lat = np.array(d["latency_s"]) * 1e3
    seq = np.array(sorted(set(d["seq"])))
    res: dict[str, Any] = {"subscriber_messages": len(lat)}
    if len(lat):
        res.update(latency_p50_ms=float(np.percentile(lat, 50)),
                   latency_p99_ms=float(np.percentile(lat, 99)),
                   latency_max_ms=float(lat.max()))
    if len(seq):
        res["subscriber_missing_samples"] = int(seq[-1] - seq[0] + 1 - len(seq))
    return res


def recv_cost(n: int = 30000) -> float:
    """CPU µs per frame of python-can ``virtual`` ``recv`` (queue already full)."""
    ch = f"bench-recv-{uuid.uuid4().hex[:8]}"
    rx = can.Bus(interface="virtual", channel=ch, rx_queue_size=0)
    tx = can.Bus(interface="virtual", channel=ch)
    try:
        msg = can.Message(arbitration_id=C.ENCODER, data=bytes(8), is_extended_id=False)
        for _ in range(n):
            tx.send(msg)
        t0 = time.thread_time()
        got = 0
        while rx.recv(timeout=0) is not None:
            got += 1
        return (time.thread_time() - t0) / max(got, 1) * 1e6
    finally:
        tx.shutdown()
        rx.shutdown()


def replay_log(seconds: float, workdir: Path) -> tuple[Path, list[can.Message], Any]:
    """A ``seconds`` candump log of the virtual rig (written with python-can's
    ``Logger``, read back with its ``LogReader``) and the rig's calibration."""
    sim = load_sim_config(None, {"rig_id": RIG})
    rig = VirtualRig(sim, keep_truth=False)
    path = workdir / "replay.log"
    with can.Logger(str(path)) as w:
        for _ in range(round(seconds)):
            for m in rig.step_block(1000):
                w.on_message_received(m)
    frames = list(can.LogReader(str(path)))
    cal = load_calibration(write_virtual_calibration(sim, RIG, workdir / "replay"), rig_id=RIG)
    return path, frames, cal


def replay_once(frames: list[can.Message], cal: Any, outdir: Path) -> dict[str, Any]:
    """decode → derive → record of ``frames`` in 4,096-frame slices, from opening
    the session until the MCAP is finalised: wall and CPU seconds, and the summary."""
    cfg = RigConfig(rig_id=RIG, zenoh={"enabled": False}, recording={"directory": str(outdir)})
    slice_n = 4096
    gc.collect()
    t0 = time.perf_counter()
    c0 = time.process_time()
    with daemon_session(cfg, None, cal) as s:  # type: ignore[arg-type]
        for i in range(0, len(frames), slice_n):
            s.daemon.process(frames[i:i + slice_n])
        s.daemon.finish()
        summ = s.daemon.summary()
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "summary": summ}


def replay(seconds: float, workdir: Path, log: Callable[[str], None], runs: int = 3
           ) -> dict[str, Any]:
    """decode → derive → record from a candump log, as a multiple of real time.

    The log is written once and replayed ``runs`` times; the figure is the
    median run (the machine is shared, and one run can land on a busy moment).
    """
    log(f"replay: writing a {seconds:.0f} s candump log, then replaying it {runs}×")
    path, frames, cal = replay_log(seconds, workdir)
    done = [replay_once(frames, cal, workdir / "replay" / f"run{k}") for k in range(runs)]
    factors = [seconds / r["wall_s"] for r in done]
    return {"replay_realtime_factor": float(np.median(factors)),
            "replay_realtime_factor_runs": factors, "replay_frames": len(frames),
            "replay_cpu_s": float(np.median([r["cpu_s"] for r in done])),
            "replay_samples": done[-1]["summary"]["samples"],
            "replay_log_bytes": path.stat().st_size}


def sim_speed(seconds: float) -> float:
    rig = VirtualRig(load_sim_config(None, {"rig_id": RIG}), keep_truth=False)
    t0 = time.perf_counter()
    for _ in range(round(seconds)):
        rig.step_block(1000)
    return seconds / (time.perf_counter() - t0)


def sim_speeds(seconds: float = 4.0, runs: int = 5) -> dict[str, Any]:
    """The simulator as fast as possible: the median of ``runs`` runs, and each run."""
    gc.collect()
    f = [sim_speed(seconds) for _ in range(runs)]
    return {"sim_realtime_factor": float(np.median(f)), "sim_realtime_factor_runs": f}


def science(workdir: Path, log: Callable[[str], None]) -> dict[str, float]:
    from discovery_service.parallel import fit_in_processes
    from pipeline.analyze import analyze
    from pipeline.discovery import discover
    from pipeline.recording import read_mcap

    log("analyze and discover on a 60 s recording")
    sim = load_sim_config(None, {"rig_id": RIG})
    path = record_simulation(sim, workdir / "science", 60.0,
                             nominal={"I_Eff": sim.drive.I_Eff, "I_Crk": sim.drive.I_Crk,
                                      "T_Eff": sim.brake.T_Eff})
    t0 = time.perf_counter()
    analyze(read_mcap(path))
    t1 = time.perf_counter()
    discover(read_mcap(path), fit_all=fit_in_processes())
    t2 = time.perf_counter()
    return {"analyze_s": t1 - t0, "discover_s": t2 - t1}


_LIVE = ("ours", "ours_monitor", "ours_record_only", "naive", "floor", "can_logger")


def combine_rounds(rounds: list[dict[str, Any]]) -> dict[str, Any]:
    """One live phase from its interleaved rounds: the median round's figures.

    CPU and latency are the medians over rounds (a round that lands on a busy
    moment of a shared machine does not decide the figure), and the per-thread
    CPU is the median round's (the upper middle one for an even count); lost
    and missing samples are summed, maxima are maxima.  Every round is kept.
    """
    out: dict[str, Any] = {"kind": rounds[0]["kind"], "transport": rounds[0]["transport"],
                           "rounds": rounds}
    cpu = [r["cpu_fraction"] for r in rounds]
    out["cpu_fraction"] = float(np.median(cpu))
    mid = rounds[int(np.argsort(cpu)[len(cpu) // 2])]
    out["threads"] = mid["threads"]
    for k in ("latency_p50_ms", "latency_p99_ms"):
        vals = [r[k] for r in rounds if k in r]
        if vals:
            out[k] = float(np.median(vals))
    for k in ("monitor_worker_cpu_fraction",):
        vals = [r[k] for r in rounds if k in r]
        if vals:
            out[k] = float(np.median(vals))
    for k in ("latency_max_ms", "sim_late_ms_max"):
        vals = [r[k] for r in rounds if k in r]
        if vals:
            out[k] = float(max(vals))
    for k in ("lost_samples", "samples", "subscriber_messages", "subscriber_missing_samples",
              "bad_frames"):
        vals = [r[k] for r in rounds if k in r]
        if vals:
            out[k] = int(sum(vals))
    return out


def run(seconds: float = 10.0, warmup: float = 2.0, seed: int = 1,
        log: Callable[[str], None] = lambda s: None, phases: tuple[str, ...] | None = None,
        rounds: int = 3) -> dict[str, Any]:
    """Every phase; the live ones interleaved in ``rounds`` rounds of ``seconds / rounds``."""
    want = set(phases or (*_LIVE, "replay", "sim", "science"))
    res: dict[str, Any] = {}
    live: dict[str, Any] = {}
    if rounds < 1:
        raise ValueError(f"rounds={rounds}: expected 1 or more")
    with tempfile.TemporaryDirectory(prefix="ergorig-bench-") as d:
        wd = Path(d)
        per: dict[str, list[dict[str, Any]]] = {k: [] for k in _LIVE if k in want}
        for r in range(rounds):
            if per:
                log(f"round {r + 1}/{rounds} of the live phases")
            rd = wd / f"round{r}"
            rd.mkdir()
            for kind in per:
                per[kind].append(live_phase(kind, seconds / rounds, warmup, seed, rd, log))
        live = {k: combine_rounds(v) for k, v in per.items()}
        if "replay" in want:
            res.update(replay(60.0, wd, log))
        if "sim" in want:
            log("simulator as fast as possible (5 runs)")
            res.update(sim_speeds())
        if "science" in want:
            res.update(science(wd, log))
    if "ours" in live:
        o = live["ours"]
        res["live_cpu_fraction"] = o["cpu_fraction"]
        res["transport"] = o["transport"]
        res["lost_samples"] = o["lost_samples"]
        for k in ("latency_p50_ms", "latency_p99_ms", "latency_max_ms"):
            if k in o:
                res[k] = o[k]
        res["recv_us_per_frame"] = recv_cost()
        frames_per_s = C.received_frames_per_s()
        res["frames_per_s"] = frames_per_s
        # Project a SocketCAN lab PC: swap our measured virtual-bus receive cost for
        # the public 70–110 µs per frame of python-can's SocketCAN recv.
        base = res["live_cpu_fraction"] - frames_per_s * res["recv_us_per_frame"] * 1e-6
        res["socketcan_projection_cpu_fraction"] = [base + frames_per_s * us * 1e-6
                                                    for us in (70.0, 110.0)]
    if "ours_monitor" in live:
        # The same session with the model monitor on: the daemon's own process (the
        # monitor's worker apart), its latency, and the worker.
        m = live["ours_monitor"]
        res["monitor_daemon_cpu_fraction"] = m["cpu_fraction"]
        res["monitor_latency_p99_ms"] = m.get("latency_p99_ms")
        res["monitor_worker_cpu_fraction"] = m.get("monitor_worker_cpu_fraction")
        res["monitor_lost_samples"] = m["lost_samples"]
        if "ours" in live:
            res["monitor_over_ours_daemon_cpu"] = m["cpu_fraction"] / res["live_cpu_fraction"]
    if "naive" in live:
        res["naive_cpu_fraction"] = live["naive"]["cpu_fraction"]
        if "ours" in live:
            res["naive_over_ours_cpu"] = res["naive_cpu_fraction"] / res["live_cpu_fraction"]
    if "floor" in live:
        # The least any daemon that publishes each sample at once spends here, so
        # naive ÷ floor is the most that naive ÷ ours can be on this transport.
        res["floor_cpu_fraction"] = live["floor"]["cpu_fraction"]
        if "naive" in live:
            res["naive_over_floor_cpu"] = res["naive_cpu_fraction"] / res["floor_cpu_fraction"]
        if "ours" in live:
            res["ours_above_floor_cpu_fraction"] = (res["live_cpu_fraction"]
                                                    - res["floor_cpu_fraction"])
            if "naive" in live and res["ours_above_floor_cpu_fraction"] > 0:
                # What the two designs cost for the work they choose how to do.
                res["naive_over_ours_above_floor"] = (
                    (res["naive_cpu_fraction"] - res["floor_cpu_fraction"])
                    / res["ours_above_floor_cpu_fraction"])
    if "can_logger" in live and "ours_record_only" in live:
        res["can_logger_cpu_fraction"] = live["can_logger"]["cpu_fraction"]
        res["ours_record_only_cpu_fraction"] = live["ours_record_only"]["cpu_fraction"]
        res["can_logger_over_ours_cpu"] = (res["can_logger_cpu_fraction"]
                                           / res["ours_record_only_cpu_fraction"])
    bl = C.bus_load()
    res["bus_load_1mbit"] = bl["load"]
    res["bus_load_1mbit_worst_stuffing"] = C.bus_load(stuffing=True)["load"]
    res["targets"] = {k: {"target": f"{op} {v:g}", "value": res.get(k),
                          "met": _met(res.get(k), op, v)} for k, (op, v) in TARGETS.items()
                      if k in res}
    res["machine"] = machine()
    res["live_phases"] = live
    res["seconds_per_phase"] = seconds
    res["rounds"] = rounds
    return res


def _met(value: Any, op: str, target: float) -> bool | None:
    if value is None:
        return None
    return bool(value <= target) if op == "<=" else bool(value >= target)


def machine() -> dict[str, Any]:
    import platform

    model = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "kernel": platform.release(), "python_can": can.__version__}
