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
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from calibration import ui
from calibration.files import load_calibration
from calibration.wizard import (
    PlanPoint,
    RigLink,
    Wizard,
    check_target,
    clean_stale_writes,
    fit_summary,
    load_plan,
    read_existing,
    write_file,
)
from contract.config import load_config
from contract.signing import Verifier
from daq.config import ZenohConfig
from daq.datakey import client_key
from daq.publisher import open_session
from rig.config import RigConfig
from rig.virtual import calibration_rig


def run(kind: str, *, rig_id: str, config: str | None, out: str | None, plan_path: str | None,
        operator_name: str, scripted: bool, virtual: bool, sim_config: str | None,
        connect: str | None, new: bool, report: str | None, console: Any,
        log: Callable[[str], None], ask: Callable[[str], str] | None = None) -> dict[str, Any]:
    cfg = load_config(RigConfig, config, env_prefix="ERGORIG_", overrides={"rig_id": rig_id})
    plan = load_plan(kind, plan_path)
    target = Path(out or cfg.calibration.file or f"calibration-{rig_id}.yaml")
    check_target(target, "--calibration" if out else "calibration.file")
    for tmp in clean_stale_writes(target):
        log(f"removed {tmp}, left by a calibration write that was killed")
    previous = read_existing(target, rig_id, new)          # a corrupt file stops us here
    with contextlib.ExitStack() as stack:
        if scripted or virtual:
            work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="ergorig-cal-")))
            current = (load_calibration(target, rig_id=rig_id, require_pot=False)
                       if previous is not None else None)
            ep, act_, rig, gate = stack.enter_context(calibration_rig(sim_config, rig_id, work,
                                                                  kind, current))
            act: Callable[[PlanPoint], int | None] | None = act_
            I_Eff = float(rig.cfg.drive.I_Eff)
            key_file = None                 # the virtual rig's own key, for its endpoint
        else:
            ep = connect or cfg.zenoh.listen[0]
            act = None
            I_Eff = cfg.drive.I_Eff
            key_file = cfg.zenoh.data_key_file
        session = open_session(ZenohConfig(mode="client", listen=[], connect=[ep]))
        stack.callback(session.close)
        # Nothing listening is said first; then a rig whose data this client cannot check.
        link = RigLink(session, rig_id, verifier=Verifier(client_key(key_file, rig_id, ep)))
        stack.callback(link.close)
        op: Any = (ui.ScriptedOperator(act, log) if scripted and act is not None
                   else ui.ConsoleOperator(console, ask, act))
        wiz = Wizard(link, op, I_Eff=I_Eff, no_data_timeout_s=5.0)
        if scripted or virtual:
            gate[0] = lambda: wiz.watermark    # the virtual rig keeps in step with it
        points = wiz.collect(kind, plan)
        result = wiz.fit(kind, points, previous)
    refused = link.refused()
    if refused:
        result.warnings.append(
            f"{sum(refused.values())} message(s) on the rig's keys failed the daemon's "
            f"signature and were dropped ({', '.join(f'{n} {why}' for why, n in refused.items())}): "
            "someone else published there, or this client has another key")
    out_d: dict[str, Any] = {"kind": kind, "rig_id": rig_id, **result.fit,
                             "points": [p.values for p in points], "warnings": result.warnings,
                             "refused_messages": refused}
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
