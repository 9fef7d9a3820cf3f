"""``ergorig calibrate pot|stiffness|tare|tdc --rig ID`` — the calibration wizard."""

from __future__ import annotations

import argparse
import getpass
from typing import Any

from ergorig.cli_util import OK, console, emit_json, endpoint, output_dir, renamed, stderr_log


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="the calibration wizard (pot, stiffness, tare, tdc)",
        description="Walk through a calibration at the rig: what to do at each step, a live "
                    "wait for steady state (cadence within ±2 rpm for 10 whole cycles, or a "
                    "steady hold), accept or redo each point, a review table and plot, then "
                    "the calibration file, written atomically (Ctrl-C writes nothing).  The "
                    "wizard talks to the running daemon over Zenoh and never opens the bus.  "
                    "--virtual runs against a virtual rig started here; --scripted runs "
                    "unattended on it.  See docs/calibration.md.")
    p.add_argument("kind", choices=["pot", "stiffness", "tare", "tdc"],
                   help="pot: potentiometer → T_Eff; stiffness: K_Eff with the rear wheel locked; "
                        "tare: pedal force offsets; tdc: the encoder's top-dead-centre offset")
    p.add_argument("--rig", required=True, metavar="ID", help="rig id (as in the rig config)")
    p.add_argument("--config", metavar="F", help="rig config YAML (I_Eff, calibration.file)")
    p.add_argument("--calibration", metavar="F", help="calibration file to update (default: "
                   "calibration.file of the config, else calibration-<rig>.yaml)")
    renamed(p, "--out", "--calibration (the file to update; --out is always a folder)")
    p.add_argument("--plan", metavar="F", help="steps (YAML; deploy/calibration/*-plan.yaml; "
                   "default: the built-in plan of KIND)")
    p.add_argument("--scripted", action=_ScriptedFlag, nargs="?", const=True, default=False,
                   help="unattended, on a virtual rig started here: its simulated operator "
                   "does --plan's steps")
    p.add_argument("--virtual", action="store_true", help="interactive, on a virtual rig")
    p.add_argument("--sim-config", metavar="F", help="with --virtual/--scripted: simulator "
                   "settings (true pot curve, wind friction, stiffness)")
    p.add_argument("--connect", metavar="EP", type=endpoint, help="the daemon's Zenoh endpoint "
                   "(default: the config's zenoh.listen)")
    p.add_argument("--operator", default=None, help="name recorded in the file (default: the "
                   "login name)")
    p.add_argument("--new", action="store_true",
                   help="start a fresh file if the existing one is corrupt (kept as .bad)")
    p.add_argument("--report", metavar="DIR", help="write the fit/residual plot here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


class _ScriptedFlag(argparse.Action):
    """``--scripted`` is a flag (the plan is --plan's); the old ``--scripted PLAN``
    is refused with that, not taken for a positional argument."""

    def __call__(self, parser: argparse.ArgumentParser, ns: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        if isinstance(values, str):
            parser.error(f"--scripted takes no value now: give the plan as --plan {values}")
        ns.scripted = True


def run(args: argparse.Namespace) -> int:
    from contract.errors import LinkError
    from rig import calibrate

    log = stderr_log(args.json)

    try:
        out = calibrate.run(
            args.kind, rig_id=args.rig, config=args.config, out=args.calibration,
            plan_path=args.plan,
            operator_name=args.operator or getpass.getuser(),
            scripted=bool(args.scripted), virtual=args.virtual, sim_config=args.sim_config,
            connect=args.connect, new=args.new,
            report=str(output_dir(args.report, "--report")) if args.report else None,
            console=console(stderr=args.json), log=log)
    except LinkError as e:
        if args.rig == "virtual" and not (args.virtual or args.scripted):
            raise LinkError(f"{e} (to calibrate a virtual rig without a daemon, add "
                            "--virtual, or --scripted)") from None
        raise
    if args.json:
        emit_json(out)
    else:
        c = console()
        c.print(f"calibration file: {out['file'] or '(not written)'}", soft_wrap=True,
                highlight=False)
        if out.get("plot"):
            c.print(f"plot: {out['plot']}", soft_wrap=True, highlight=False)
    return OK
