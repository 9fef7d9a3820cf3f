"""``ergorig recover FILE.mcap -o OUT.mcap`` — make a killed recording readable."""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

from ergorig.cli_util import OK, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="rebuild an unfinished MCAP (after kill -9) as an "
                                       "indexed file",
                       description="Stream the intact records of a recording that was never "
                                   "finalised and write a new, indexed MCAP with the same "
                                   "channels, metadata and attachments.  At most about the last "
                                   "flush interval (1 s) is missing.")
    p.add_argument("recording", metavar="FILE.mcap")
    p.add_argument("-o", "--out", required=True, metavar="OUT.mcap")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pipeline.recover import recover

    r = recover(Path(args.recording), Path(args.out))
    out = {"recording": args.recording, "out": args.out, **asdict(r)}
    if r.first_log_time_ns is not None and r.last_log_time_ns is not None:
        out["span_s"] = (r.last_log_time_ns - r.first_log_time_ns) / 1e9
    emit(out, args.json)
    return OK
