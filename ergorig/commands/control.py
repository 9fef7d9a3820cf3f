"""``ergorig control`` — change a running rig's load over its authenticated control session."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ergorig.cli_util import OK, RUNTIME, USAGE, emit_json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "control", help="setpoint, scenario, e-stop, resume, mark — on a running daemon",
        description="Send one request to the daemon's control session (control_api in the rig "
                    "config; user/password authentication with an ACL: only operators may "
                    "control).  Exit 0 accepted, 2 refused with a reason, 3 no connection or "
                    "not allowed.  See docs/control.md.")
    p.add_argument("command", choices=["setpoint", "scenario", "estop", "resume", "mark",
                                       "session/start", "session/stop", "session/mark",
                                       "session/status"])
    p.add_argument("value", nargs="?", help="setpoint: T_Eff in N·m ('road' to follow the "
                   "scenario); mark: the label")
    p.add_argument("--rig", required=True, metavar="ID")
    p.add_argument("--connect", default="tcp/127.0.0.1:7448", metavar="EP")
    p.add_argument("--user", default=os.environ.get("ERGORIG_CONTROL_USER"))
    p.add_argument("--password-file", metavar="F",
                   help="file holding the password (or ERGORIG_CONTROL_PASSWORD)")
    p.add_argument("--gear")
    p.add_argument("--model", choices=["eq5", "eq4", "martin"])
    p.add_argument("--grade", type=float)
    p.add_argument("--wind", type=float, metavar="MPS")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from daq.control_api import request
    from pipeline.errors import ConfigError

    body: dict[str, object] = {}
    if args.command == "setpoint":
        if args.value is None:
            raise ConfigError("control setpoint: give T_Eff in N·m, or 'road'")
        try:
            body = {"T_Eff_Nm": None if args.value == "road" else float(args.value)}
        except ValueError:
            raise ConfigError(f"control setpoint: {args.value!r} is not a number") from None
    elif args.command == "scenario":
        body = {k: v for k, v in (("gear", args.gear), ("model", args.model),
                                  ("grade", args.grade), ("wind_mps", args.wind))
                if v is not None}
    elif args.command in ("mark", "session/mark"):
        body = {"label": args.value or ""}
    password = os.environ.get("ERGORIG_CONTROL_PASSWORD")
    if args.password_file:
        try:
            password = Path(args.password_file).read_text(encoding="utf-8").strip()
        except OSError as e:
            raise ConfigError(f"{args.password_file}: cannot read the password: {e}") from None
    out = request(args.connect, args.rig, args.command, body, args.user, password)
    if args.json:
        emit_json(out)
    else:
        print("accepted" if out["accepted"] else f"refused: {out['reason']}")
    if out["accepted"]:
        return OK
    return RUNTIME if out.get("refused_by") else USAGE
