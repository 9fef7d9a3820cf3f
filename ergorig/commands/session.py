"""``ergorig session run`` — one subject's protocol-driven session."""

from __future__ import annotations

import argparse
import getpass
from pathlib import Path

from ergorig.cli_util import OK, console, emit_json, endpoint, identifier, output_dir, port, stderr_log


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("session", help="protocol-driven study sessions",
                       description="Run one subject's trials from a study protocol: order, "
                                   "instructions, recording, quality check and redo.")
    ps = p.add_subparsers(dest="session_command", metavar="WHAT", required=True)
    r = ps.add_parser("run", help="walk through one subject's trials",
                      description="For each condition of the protocol (in its recorded, "
                                  "possibly randomised order): what to change by hand, what is "
                                  "applied automatically, the trial recorded to "
                                  "<out>/<study>/<subject>/<study>_<subject>_<condition>_tNN.mcap "
                                  "with full metadata, a quality check and a redo.  Interrupted "
                                  "sessions resume from session.json; nothing recorded is "
                                  "touched.  See docs/study.md.")
    r.add_argument("--protocol", required=True, metavar="P.yaml",
                   help="study protocol (deploy/study/*.yaml)")
    r.add_argument("--subject", required=True, type=identifier("--subject"), metavar="ID",
                   help="subject id; names the subject's directory and files (letters, digits, "
                        "'-', '_', '.', '+'; at most 64)")
    r.add_argument("--out", default="studies", metavar="DIR", help="study directory root")
    r.add_argument("--virtual", action="store_true", help="the virtual rig and rider")
    r.add_argument("--scripted", action="store_true", help="no prompts (CI)")
    r.add_argument("--operator", default=None, help="operator name stored in every trial "
                   "(default: the login name)")
    r.add_argument("--notes", default="", help="operator notes stored in every trial "
                   "(default: none)")
    r.add_argument("--config", metavar="F", help="rig config YAML")
    r.add_argument("--display-port", type=port, metavar="PORT",
                   help="serve the rider's display on http://127.0.0.1:PORT/ (trials in real "
                        "time; 0 picks a free port)")
    r.add_argument("--realtime", action="store_true", help="virtual trials in real time")
    r.add_argument("--control-listen", metavar="EP", type=endpoint, help="accept session/start|stop|mark "
                   "requests over Zenoh here (the rig config's control_api users and "
                   "operators; e.g. tcp/127.0.0.1:7449)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from calibration.ui import console_ask
    from rig.trials import run_session

    log = stderr_log(args.json, prefix="")
    prompts = console(stderr=args.json)       # under --json stdout is the JSON alone

    def ask(prompt: str) -> str:
        return console_ask(prompts, prompt)
    output_dir(args.out, "--out")           # before the first trial, not after it

    display = None
    if args.display_port is not None:
        from study.rider_display import RiderDisplay

        display = RiderDisplay(port=args.display_port)
        log(f"rider display: {display.url}")
    control = None
    if args.control_listen:
        from contract.config import load_config
        from rig.config import RigConfig
        from study.session import SessionControl

        cfg = load_config(RigConfig, args.config, env_prefix="ERGORIG_")
        control = SessionControl(cfg.control_api, "virtual" if args.virtual else cfg.rig_id,
                                 args.control_listen)
        log(f"session control: {args.control_listen} (operators: "
            f"{', '.join(cfg.control_api.operators)})")
    try:
        out = run_session(args.protocol, args.subject, Path(args.out), virtual=args.virtual,
                          operator=args.operator or getpass.getuser(), notes=args.notes,
                          ask=None if args.scripted else ask, log=log, config=args.config,
                          realtime=args.realtime, display=display, control=control)
    finally:
        if display is not None:
            display.close()
        if control is not None:
            control.close()
    if args.json:
        emit_json(out)
    else:
        ok = [t for t in out["trials"] if t["accepted"]]
        n = f"{len(ok)} trial{'' if len(ok) == 1 else 's'}"
        console().print(f"{out['subject']}: {n} accepted in {out['directory']}")
    return OK
