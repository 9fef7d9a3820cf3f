"""The virtual-rig composition: simulator + daemon in one process.

This is the one runtime module that imports :mod:`sim_hw`.  The simulator
and the daemon meet on a python-can ``virtual`` channel private to this run.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import yaml

from calibration.files import load_calibration
from calibration.wizard import PlanPoint
from contract.config import load_config, read_yaml, validate
from contract.errors import ConfigError
from rig.config import RigConfig
from rig.session import (
    DAEMON_SECTIONS,
    daemon_session,
    estop_controls,
    exit_code_for,
    finalised,
    free_loopback_port,
    stop_on_signals,
)
from sim_hw.bus import InProcessBus
from sim_hw.concealed import Scenario, scenario
from sim_hw.config import PROFILES, SimConfig, with_preset
from sim_hw.rig import VirtualRig
from sim_hw.runner import GATE_LEAD, SimRunner

# The simulated lab as untidy as the paper's (rider variability, sensor noise): the
# profile ``ergorig reproduce`` runs on (docs/simulator.md).
PAPER_LAB = PROFILES / "paper-lab.yaml"
#: Samples of frames :func:`record_simulation` hands the daemon at once.
DAEMON_BATCH = 1000


def load_sim_config(path: str | None, overrides: dict[str, Any] | None = None) -> SimConfig:
    data = read_yaml(path) if path else {}
    if overrides:
        data = {**data, **overrides}
    return validate(SimConfig, with_preset(data), path or "<simulator defaults>")


TRUE_CURVE_OPERATOR = "ergorig virtual rig"


def write_virtual_calibration(sim: SimConfig, rig_id: str, directory: Path) -> Path:
    """The virtual rig's calibration *is* its true curve; write it as a file
    (``true-curve-<rig>.yaml``) so that the daemon takes the same code path as on a
    real rig.  Its name is not the wizard's (``calibration-<rig>.yaml``), and a file
    there that the virtual rig did not write is never replaced."""
    directory.mkdir(parents=True, exist_ok=True)
    p = directory / f"true-curve-{rig_id}.yaml"
    if p.exists():
        try:
            ours = (yaml.safe_load(p.read_text(encoding="utf-8")) or {}).get(
                "operator") == TRUE_CURVE_OPERATOR
        except (OSError, yaml.YAMLError, AttributeError):
            ours = False
        if not ours:
            raise ConfigError(f"{p}: exists and was not written by the virtual rig; it is "
                              "never replaced (move it, or record into another --out)")
    doc = {
        "schema_version": 1, "rig_id": rig_id,
        "date": dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat(),
        "operator": TRUE_CURVE_OPERATOR,
        "sensor_ids": {"pot": "SIM-POT", "pedal_r": "SIM-DYN-R", "pedal_l": "SIM-DYN-L",
                       "encoder": "SIM-ENC"},
        "pot": {"form": "quadratic", "coefficients": list(sim.brake.pot_curve),
                "valid_range_V": [0.0, 6.0], "quality": {"n_points": 0}},
        "notes": "the simulator's true curve (not a measured calibration)",
    }
    p.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return p


def run_virtual_rig(duration_s: float, out_dir: str | Path, *, config: str | None = None,
                    sim_config: str | None = None, rig_id: str | None = None,
                    zenoh_listen: list[str] | None = None, realtime: bool = True,
                    overrides: dict[str, Any] | None = None,
                    sim_overrides: dict[str, Any] | None = None,
                    progress: Any = None, calibration: str | None = None,
                    started: Any = None, keep: dict[str, Any] | None = None) -> dict[str, Any]:
    """``started(daemon, stop)`` is called once the session runs (a study session uses
    it to stop a trial early or to mark it).  ``keep``, a dict, gets the simulator's
    ``rig`` (with its ground truth) and ``runner`` (with its fault injector), for a
    check against the truth."""
    out = Path(out_dir)
    ov: dict[str, Any] = {"recording": {"directory": str(out)}}
    if rig_id:
        ov["rig_id"] = rig_id
    if overrides:
        from contract.config import deep_merge
        ov = deep_merge(ov, overrides)
    cfg = load_config(RigConfig, config, env_prefix="ERGORIG_", overrides=ov)
    sim = load_sim_config(sim_config, {"rig_id": cfg.rig_id, **(sim_overrides or {})})
    # A calibration file given (e.g. one the wizard wrote) is used as on a real rig;
    # otherwise the simulator's own true curve is written and used.
    cal = load_calibration(calibration or write_virtual_calibration(sim, cfg.rig_id, out),
                           rig_id=cfg.rig_id, max_age_days=cfg.calibration.max_age_days,
                           sections=DAEMON_SECTIONS)
    channel = f"ergorig-{uuid.uuid4().hex[:8]}"
    rig = VirtualRig(sim, crank_length=cfg.crank_length_m, keep_truth=keep is not None)
    stop = threading.Event()
    # As fast as possible, a bounded queue gives back-pressure; a small one when the
    # daemon closes a loop over the bus (the queue is the loop's delay).
    loop = 64 if cfg.emulation.enabled else 600 if cfg.control.enabled else None
    daemon_bus = InProcessBus(channel=channel,
                              rx_queue_size=0 if realtime else (loop or 20000))
    sim_bus = InProcessBus(channel=channel, preserve_timestamps=True)
    try:
        with daemon_session(cfg, daemon_bus, cal, zenoh_listen) as s, \
                stop_on_signals(stop) as signals, estop_controls(s.daemon):
            s.daemon.wall_judges_silence = realtime
            runner = SimRunner(rig, sim_bus, realtime=realtime, duration_s=duration_s, stop=stop,
                               block=(4 if cfg.emulation.enabled else 20) if loop and not realtime
                               else None)
            watcher = threading.Thread(target=_stop_when_drained,
                                       args=(runner, s.daemon, stop, progress, duration_s),
                                       name="drain-watcher", daemon=True)
            if keep is not None:
                keep.update(rig=rig, runner=runner)
            t0 = time.perf_counter()
            runner.start()
            watcher.start()
            if started is not None:
                started(s.daemon, stop)
            s.daemon.run(stop=stop)
            stop.set()
            runner.join()
            watcher.join()
            elapsed = time.perf_counter() - t0
            summary = s.daemon.summary()
        finalised(summary, s)
        if runner.error is not None:
            raise runner.error
    finally:
        sim_bus.shutdown()
        daemon_bus.shutdown()
    summary["elapsed_s"] = elapsed
    summary["simulated_s"] = rig.k / 1000.0
    summary["source"] = "virtual rig"
    summary["exit_code"] = exit_code_for(signals, summary)
    summary["sim_late_ms_max"] = runner.late_ms_max
    summary.update(runner.fault_report())
    summary["rig_id"] = cfg.rig_id
    summary["zenoh_listen"] = (zenoh_listen or cfg.zenoh.listen) if cfg.zenoh.enabled else None
    return summary


def _stop_when_drained(runner: SimRunner, daemon: Any, stop: threading.Event, progress: Any,
                       duration: float) -> None:
    last = -1
    while not stop.is_set():
        if progress is not None:
            progress(min(runner.rig.k / 1000.0, duration), duration, daemon)
        if runner.done.is_set():
            if daemon.n.frames == runner.sent and daemon.n.frames == last:
                break
            last = daemon.n.frames
        stop.wait(0.1)
    stop.set()


def record_simulation(sim: SimConfig, out_dir: str | Path, seconds: float, *,
                      nominal: dict[str, Any] | None = None, condition: str = "",
                      block: int = 50, hold_Nm: float | None = None,
                      calibration: str | Path | None = None) -> Path:
    """Record ``seconds`` of the virtual rig through the daemon's real decode,
    derive and record path, as fast as possible (no bus, no Zenoh).

    ``hold_Nm``: instead of riding, the locked crank held horizontal with that
    torque on the right pedal (a static check, as a hanging mass gives).

    ``calibration``: the daemon's calibration file (a wizard's); by default the
    simulator's true pot curve, written as one.

    Returns the MCAP path.  Used by ``reproduce``, ``discover --demo`` and tests.
    """
    from rig.config import RigConfig

    cfg = RigConfig(rig_id=sim.rig_id, zenoh={"enabled": False},
                    tdc_offset_deg=sim.sensors.tdc_offset_deg,
                    recording={"directory": str(out_dir), "condition": condition},
                    drive=nominal or {"I_Eff": sim.drive.I_Eff, "I_Crk": sim.drive.I_Crk,
                                      "T_Eff": sim.brake.T_Eff})
    cal = load_calibration(calibration or write_virtual_calibration(sim, cfg.rig_id,
                                                                    Path(out_dir)),
                           rig_id=cfg.rig_id)
    rig = VirtualRig(sim, crank_length=cfg.crank_length_m, keep_truth=False)
    if hold_Nm is not None:
        rig.hold(hold_Nm, math.pi / 2)
    n = round(seconds * 1000)
    with daemon_session(cfg, None, cal) as s:  # type: ignore[arg-type]
        done = pending = 0
        frames: list[can.Message] = []
        while done < n:
            k = min(block, n - done)
            frames += rig.step_block(k)
            done += k
            pending += k
            # The daemon is handed a second of frames at a time: its cost is mostly per
            # call, and what it records does not depend on how the frames were split
            # (tests/test_derive_slicing.py).  The simulator's blocks stay as they were.
            if pending >= DAEMON_BATCH or done >= n:
                s.daemon.process(frames)
                frames, pending = [], 0
        s.daemon.finish()
        assert s.recorder is not None
        return s.recorder.path


@contextlib.contextmanager
def calibration_rig(sim_config: str | None, rig_id: str, workdir: Path, kind: str,
                    cal: Any = None) -> Iterator[tuple[str, Callable[[PlanPoint], int | None], Any,
                                                       list[Callable[[], int]]]]:
    """A virtual rig (simulator + daemon with the current calibration file, if any, as
    on a real rig) publishing on a free loopback port, for the wizard (or any client
    of the live stream) to read.  Yields (endpoint, act, rig, gate).

    The simulator runs in step with its reader: put the reader's watermark (the
    wizard's :attr:`~calibration.wizard.Wizard.watermark`, or a link's ``latest_seq``)
    in ``gate[0]``, and the simulator never runs :data:`~sim_hw.runner.GATE_LEAD`
    samples past it.  ``act(point)`` is what the operator's hands do; it takes effect
    exactly at ``gate[0]() + GATE_LEAD``, a sample the simulator has not reached yet,
    and returns that sample.  So what the rig does, and when, depends on the data the
    reader has judged, never on the wall clock."""
    sim = load_sim_config(sim_config, {"rig_id": rig_id})
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    # Nothing records: the wizard reads the live stream, and no one reads a file.
    cfg = RigConfig(rig_id=rig_id, zenoh={"listen": [ep]}, live_path=False,
                    recording={"enabled": False, "directory": str(workdir),
                               "condition": "calibration"},
                    bus={"send_status": False})
    rig = VirtualRig(sim, crank_length=cfg.crank_length_m, keep_truth=False)
    ch = f"cal-{uuid.uuid4().hex[:8]}"
    dbus = InProcessBus(channel=ch, rx_queue_size=3000)
    sbus = InProcessBus(channel=ch)
    stop = threading.Event()       # the daemon
    sim_stop = threading.Event()   # the simulator stops first, while the daemon still drains
    # Gated with no patience: never as far as GATE_LEAD past what the reader has judged
    # (until the caller sets it, from the start), so nothing queues up for the reader
    # and every change lands on the sample it was scheduled for.
    gate: list[Callable[[], int]] = [lambda: 0]
    runner = SimRunner(rig, sbus, realtime=False, stop=sim_stop, block=100,
                       gate=lambda: gate[0](), patience_s=None)

    def apply(p: PlanPoint) -> None:
        if kind == "tdc":
            rig.hold(0.0, 0.0)       # the crank held at true TDC
        elif kind == "tare":
            rig.hold(0.0)            # feet off, cranks still
        elif p.torque_Nm is not None:
            rig.hold(p.torque_Nm, math.pi / 2)   # right crank horizontal, forward
        else:                        # riding (an empty point: back to riding as it was)
            rig.release()
            if p.brake_level is not None:
                rig.set_brake_level(p.brake_level)
            if p.cadence_rpm is not None:
                rig.set_cadence(p.cadence_rpm)

    def act(p: PlanPoint) -> int | None:
        return runner.at(gate[0]() + GATE_LEAD, lambda: apply(p))

    try:
        with daemon_session(cfg, dbus, cal) as s:
            th = threading.Thread(target=s.daemon.run, kwargs={"stop": stop}, name="daemon",
                                  daemon=True)
            th.start()
            runner.start()
            try:
                yield ep, act, rig, gate
            finally:
                sim_stop.set()
                runner.join()
                stop.set()
                th.join()
    finally:
        sbus.shutdown()
        dbus.shutdown()


def demo_scenario(effect: str, seed: int) -> Scenario:
    """The seeded scenario ``discover --demo EFFECT`` hides: ``none``, an effect, effects
    joined by ``+``, or ``outside[:NAME]`` (one outside the discovery library)."""
    if effect.startswith("outside"):
        return scenario(effect, seed)
    return scenario(() if effect == "none" else tuple(effect.split("+")), seed)


def record_scenario(sc: Scenario, out_dir: Path) -> Path:
    sim = load_sim_config(None, sc.sim)
    return record_simulation(sim, out_dir, sc.seconds, nominal=sc.nominal, condition=sc.name)


def run_simulator(config: str | None, duration_s: float | None, keep_truth: bool,
                  stop: threading.Event) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """``ergorig sim run``: the virtual rig alone, sending its frames on the bus its
    config names, until ``duration_s`` (else the config's) or ``stop``.  Returns the
    run's counts and, with ``keep_truth``, the simulator's ground truth (arrays)."""
    cfg = load_sim_config(config)
    bus_kw = dict(cfg.bus)
    if bus_kw.get("interface") == "udp_multicast":
        raise ConfigError(f"{config} [bus.interface]: udp_multicast sends off this machine; "
                          "use remote (python-can-remote on 127.0.0.1) or socketcan")
    if bus_kw.get("interface") == "virtual":
        bus_kw.setdefault("preserve_timestamps", True)
    try:
        bus = can.Bus(**bus_kw)
    except (can.CanError, OSError, ValueError) as e:
        raise ConfigError(f"{config or '<defaults>'} [bus]: cannot open {bus_kw}: {e}") from None
    duration = duration_s if duration_s is not None else cfg.duration_s
    try:
        rig = VirtualRig(cfg, keep_truth=keep_truth)
        runner = SimRunner(rig, bus, realtime=cfg.realtime, duration_s=duration, stop=stop)
        runner.start()
        while not runner.done.wait(0.2):
            pass
        runner.join()
    finally:
        bus.shutdown()
    if runner.error is not None:
        raise runner.error
    out = {"frames_sent": runner.sent, "samples": rig.k, "late_ms_max": runner.late_ms_max,
           **runner.fault_report()}
    return out, (rig.truth.arrays() if keep_truth else None)
