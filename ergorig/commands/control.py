"""``ergorig control`` — change a running rig's load over its authenticated control session."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from contract.limits import RANGES
from ergorig.cli_util import OK, RUNTIME, USAGE, emit_json, endpoint, in_range, number, renamed


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "control", help="setpoint, scenario, e-stop, resume, mark, inertia — on a running daemon",
        description="Send one request to the daemon's control session (control_api in the rig "
                    "config; user/password authentication with an ACL: only operators may "
                    "control).  Exit 0 accepted, 2 refused with a reason, 3 no connection or "
                    "not allowed.  See docs/control.md.")
    p.add_argument("command", choices=["setpoint", "scenario", "estop", "resume", "mark",
                                       "inertia",
                                       "session/start", "session/stop", "session/mark",
                                       "session/status"],
                   help="what to ask: a T_Eff setpoint, a road scenario, an e-stop, resume after "
                        "one, a mark in the recording, the servo's emulated inertia, or a study "
                        "session's start/stop/mark/status")
    p.add_argument("value", nargs="?", help="setpoint: T_Eff in N·m ('road' to follow the "
                   "scenario); mark: the label; inertia: the I_Eff to emulate, kg·m²")
    p.add_argument("--rig", required=True, metavar="ID", help="the rig's id")
    p.add_argument("--control", default="tcp/127.0.0.1:7448", metavar="EP", type=endpoint,
                   help="the daemon's control endpoint (control_api.listen in the rig config)")
    renamed(p, "--connect", "--control (the control endpoint; --connect is the data one)")
    p.add_argument("--estop-port", type=number(int, at_least=1, at_most=65535), default=7449,
                   metavar="PORT", help="estop: the daemon's e-stop datagram port on the "
                   "host of --control (estop.port in the rig config); sent first, needing no "
                   "session")
    add_credentials(p)
    p.add_argument("--gear", help="scenario: road gear, chainring/cog teeth, e.g. 52/17")
    p.add_argument("--model", choices=["eq5", "eq4", "martin"], help="scenario: road model "
                   "(as for `plan road`)")
    p.add_argument("--grade", type=in_range(RANGES["grade"]), metavar="G",
                   help="scenario: road grade as rise/run, e.g. 0.02 for 2 %%")
    p.add_argument("--wind", type=in_range(RANGES["wind_mps"]), metavar="MPS",
                   help="scenario: headwind, m/s (negative: tailwind)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from contract.errors import ConfigError
    from daq.control_api import request

    body: dict[str, object] = {}
    if args.command == "setpoint":
        if args.value is None:
            raise ConfigError("control setpoint: give T_Eff in N·m, or 'road'")
        try:
            value = None if args.value == "road" else float(args.value)
        except ValueError:
            raise ConfigError(f"control setpoint: {args.value!r} is not a number") from None
        # NaN would travel as JSON null, which means "the scenario's road load".
        if value is not None and not (math.isfinite(value) and 0 <= value <= 100):
            raise ConfigError(f"control setpoint: {args.value!r}: expected a T_Eff from 0 to "
                              "100 N·m, or 'road'")
        body = {"T_Eff_Nm": value}
    elif args.command == "scenario":
        body = {k: v for k, v in (("gear", args.gear), ("model", args.model),
                                  ("grade", args.grade), ("wind_mps", args.wind))
                if v is not None}
    elif args.command == "inertia":
        try:
            body = {"I_Eff_target": float(args.value)}
        except (TypeError, ValueError):
            raise ConfigError(f"control inertia: {args.value!r}: give the I_Eff to emulate, "
                              "in kg·m²") from None
    elif args.command in ("mark", "session/mark"):
        body = {"label": args.value or ""}
    password, tls = credentials(args)
    datagram = _estop_datagram(args) if args.command == "estop" else None
    out = request(args.control, args.rig, args.command, body, args.user, password, tls=tls)
    if datagram is not None:
        out["estop_datagram"] = "acknowledged" if datagram else "no answer"
        if datagram and not out["accepted"]:
            # Released through the datagram; the session (its status) did not answer.
            out = {**out, "accepted": True, "reason": "released through the e-stop datagram "
                   f"(the control session did not answer: {out['reason']})"}
    if args.json:
        emit_json(out)
    else:
        # The answer on stdout; a refusal is a failure, so it goes where errors go.
        if out["accepted"]:
            print("accepted")
        else:
            print(f"refused: {out['reason']}", file=sys.stderr)
    if out["accepted"]:
        return OK
    return RUNTIME if out.get("refused_by") else USAGE


def _estop_datagram(args: argparse.Namespace) -> bool:
    """Send the e-stop datagram to the host of ``--connect``; whether it was acknowledged."""
    from daq.estop import send

    addr = args.control.partition("/")[2]
    host = addr.rpartition(":")[0].strip("[]") or "127.0.0.1"
    return send(host, args.estop_port, args.rig)


def add_credentials(p: argparse.ArgumentParser) -> None:
    """The operator's identity on the control session (``ergorig control``, and
    ``discover --active`` on a lab rig)."""
    p.add_argument("--user", default=os.environ.get("ERGORIG_CONTROL_USER"),
                   help="operator user name (default: $ERGORIG_CONTROL_USER)")
    p.add_argument("--password-file", metavar="F",
                   help="file holding the password (or ERGORIG_CONTROL_PASSWORD)")
    p.add_argument("--tls-ca", metavar="PEM", help="the lab CA certificate: connect over TLS "
                   "(a tls/ endpoint) and check the daemon's certificate against it")
    p.add_argument("--tls-cert", metavar="PEM", help="this operator's certificate, for mTLS "
                   "(its CN is the identity the ACL checks; deploy/zenoh/README.md)")
    p.add_argument("--tls-key", metavar="PEM", help="the private key of --tls-cert")


def credentials(args: argparse.Namespace) -> tuple[str | None, Any]:
    """The password (file or environment) and TLS files of :func:`add_credentials`."""
    from contract.errors import ConfigError

    password = os.environ.get("ERGORIG_CONTROL_PASSWORD")
    if args.password_file:
        try:
            password = Path(args.password_file).read_text(encoding="utf-8").strip()
        except OSError as e:
            raise ConfigError(f"{args.password_file}: cannot read the password: {e}") from None
    tls = None
    if args.tls_ca or args.tls_cert or args.tls_key:
        from daq.control_api import TlsFiles

        if not args.tls_ca:
            raise ConfigError("--tls-cert/--tls-key need --tls-ca (the lab CA that signed the "
                              "daemon's certificate)")
        tls = TlsFiles(args.tls_ca, args.tls_cert, args.tls_key)
    return password, tls
