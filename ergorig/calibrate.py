"""``ergorig calibrate`` composition: the wizard against a running daemon, or
against a virtual rig started here (``--virtual``, ``--scripted``).

On the virtual rig, the operator's hands are simulated: a brake level turns
the simulated band brake (``brake.level_Nm`` per level), a cadence is told to
the simulated rider, a held torque or TDC locks the rear wheel.  The wizard
itself is the same code either way and sees only what the daemon publishes.
This module may import :mod:`sim_hw` for that reason.
"""

from __future__ import annotations

import contextlib
import math
import tempfile
import threading
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can

from calibration import ui
from calibration.files import load_calibration
from calibration.wizard import (
    PlanPoint,
    RigLink,
    Wizard,
    fit_summary,
    load_plan,
    read_existing,
    write_file,
)
from contract.config import load_config
from daq.config import ZenohConfig
from daq.publisher import open_session
from ergorig.config import RigConfig
from ergorig.session import daemon_session, free_loopback_port

SIM_PACE = 10.0    # times real time, at most, for the calibration's virtual rig


@contextlib.contextmanager
def virtual_rig(sim_config: str | None, rig_id: str, workdir: Path, kind: str,
                cal: Any = None) -> Iterator[tuple[str, Callable[[PlanPoint], int | None], Any,
                                                 list[Callable[[], int]]]]:
    """A virtual rig (simulator + daemon with the current calibration file, if
    any, as on a real rig) publishing on a free loopback port, paced and gated by
    the wizard's reading; yields (endpoint, act, rig, gate): put the wizard's ``latest_seq`` in
    ``gate[0]`` and the simulator waits for it."""
    from ergorig.virtual_rig import load_sim_config
    from sim_hw.rig import VirtualRig
    from sim_hw.runner import SimRunner

    sim = load_sim_config(sim_config, {"rig_id": rig_id})
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    # Nothing records: the wizard reads the live stream, and no one reads a file.
    cfg = RigConfig(rig_id=rig_id, zenoh={"listen": [ep]}, live_path=False,
                    recording={"enabled": False, "directory": str(workdir),
                               "condition": "calibration"},
                    bus={"send_status": False})
    rig = VirtualRig(sim, crank_length=cfg.crank_length_m, keep_truth=False)
    ch = f"cal-{uuid.uuid4().hex[:8]}"
    dbus = can.Bus(interface="virtual", channel=ch, rx_queue_size=3000)
    sbus = can.Bus(interface="virtual", channel=ch)
    stop = threading.Event()       # the daemon
    sim_stop = threading.Event()   # the simulator stops first, while the daemon still drains
    # Paced: the wizard must see every batch the daemon publishes, and a rig
    # simulated faster than its subscriber reads only fills Zenoh's queues.
    # Gated as well: never more than two seconds ahead of what the wizard has received
    # (its link, set by the caller through ``rig.gate``; until then, from the start).
    gate: list[Callable[[], int]] = [lambda: -1]
    runner = SimRunner(rig, sbus, realtime=False, stop=sim_stop, block=20, pace=SIM_PACE,
                       gate=lambda: gate[0]())
    lock = threading.Lock()

    def act(p: PlanPoint) -> int | None:
        with lock:
            if kind == "tdc":
                rig.hold(0.0, 0.0)       # the crank held at true TDC
            elif kind == "tare":
                rig.hold(0.0)            # feet off, cranks still
            elif p.torque_Nm is not None:
                rig.hold(p.torque_Nm, math.pi / 2)   # right crank horizontal, forward
            elif p.brake_level is not None or p.cadence_rpm is not None:
                rig.release()
                if p.brake_level is not None:
                    rig.set_brake_level(p.brake_level)
                if p.cadence_rpm is not None:
                    rig.set_cadence(p.cadence_rpm)
            return rig.k   # the sample index the change takes effect at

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


def run(kind: str, *, rig_id: str, config: str | None, out: str | None, plan_path: str | None,
        operator_name: str, scripted: bool, virtual: bool, sim_config: str | None,
        connect: str | None, new: bool, report: str | None, console: Any,
        log: Callable[[str], None], ask: Callable[[str], str] = ui.stdin_ask) -> dict[str, Any]:
    cfg = load_config(RigConfig, config, env_prefix="ERGORIG_", overrides={"rig_id": rig_id})
    plan = load_plan(kind, plan_path)
    target = Path(out or cfg.calibration.file or f"calibration-{rig_id}.yaml")
    previous = read_existing(target, rig_id, new)          # a corrupt file stops us here
    with contextlib.ExitStack() as stack:
        if scripted or virtual:
            work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="ergorig-cal-")))
            current = (load_calibration(target, rig_id=rig_id, require_pot=False)
                       if previous is not None else None)
            ep, act_, rig, gate = stack.enter_context(virtual_rig(sim_config, rig_id, work,
                                                                  kind, current))
            act: Callable[[PlanPoint], int | None] | None = act_
            I_Eff = float(rig.cfg.drive.I_Eff)
        else:
            ep = connect or cfg.zenoh.listen[0]
            act = None
            I_Eff = cfg.drive.I_Eff
        session = open_session(ZenohConfig(mode="client", listen=[], connect=[ep]))
        stack.callback(session.close)
        link = RigLink(session, rig_id)
        stack.callback(link.close)
        if scripted or virtual:
            gate[0] = link.latest_seq
        op: Any = (ui.ScriptedOperator(act, log) if scripted and act is not None
                   else ui.ConsoleOperator(console, ask, act))
        wiz = Wizard(link, op, I_Eff=I_Eff, no_data_timeout_s=5.0)
        points = wiz.collect(kind, plan)
        result = wiz.fit(kind, points, previous)
    out_d: dict[str, Any] = {"kind": kind, "rig_id": rig_id, **result.fit,
                             "points": [p.values for p in points], "warnings": result.warnings}
    if report:
        p = ui.plot(result, Path(report) / f"calibration-{kind}-{rig_id}.png")
        out_d["plot"] = str(p) if p else None
    if not scripted:
        console.print(ui.review_table(result))
        for w in result.warnings:
            console.print(f"[yellow]warning:[/] {w}")
    if not op.confirm_write(f"fit: {fit_summary(result.fit)}\nfile: {target}"):
        out_d["file"] = None
        return out_d
    out_d["file"] = str(target)
    out_d["content_hash"] = write_file(target, rig_id, operator_name, result, previous)
    return out_d
