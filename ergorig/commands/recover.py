"""``ergorig recover FILE.mcap -o OUT.mcap`` — make a killed recording readable."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import asdict
from pathlib import Path

from ergorig.cli_util import OK, emit, output_file, renamed


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="rebuild an unfinished MCAP (after kill -9) as an "
                                       "indexed file",
                       description="Stream the intact records of a recording that was never "
                                   "finalised and write a new, indexed MCAP with the same "
                                   "channels, metadata and attachments.  At most about the last "
                                   "flush interval (1 s) is missing.")
    p.add_argument("recording", metavar="FILE.mcap", help="the unfinished recording (read only)")
    p.add_argument("-o", "--mcap", required=True, metavar="OUT.mcap",
                   help="the recovered file to write (never the input)")
    renamed(p, "--out", "-o/--mcap (the file to write; --out is always a folder)")
    p.add_argument("--force", action="store_true", help="replace OUT.mcap if it exists")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from contract.errors import InputDataError
    from daq.recover import recover

    src = Path(args.recording)
    if not src.is_file():
        raise InputDataError(f"{src}: no such recording")
    dst = output_file(args.mcap, "--mcap", force=args.force, inputs=[src], suffixes=(".mcap",))
    if dst.exists():
        # --force: recover beside it, then replace it, so a failed run keeps the old file.
        tmp = dst.with_name(f".{dst.name}.partial")
        tmp.unlink(missing_ok=True)
        r = recover(src, tmp)
        os.replace(tmp, dst)
    else:
        r = recover(src, dst)
    out = {"recording": args.recording, "out": args.mcap, **asdict(r), "lost_bytes": r.lost_bytes}
    if r.first_log_time_ns is not None and r.last_log_time_ns is not None:
        out["span_s"] = (r.last_log_time_ns - r.first_log_time_ns) / 1e9
    # Spans are said from the recording's start: its first message, or the first lost
    # chunk's, whichever came first (a lost first chunk started before what is left).
    starts = [x for x in (r.first_log_time_ns, *(d.from_ns for d in r.damaged))
              if x is not None]
    t0 = min(starts) if starts else None
    out["warnings"] = [
        f"lost {d.bytes} bytes at offset {d.offset}: {d.reason}"
        + (f", log times {(d.from_ns - t0) / 1e9:.2f}–{(d.to_ns - t0) / 1e9:.2f} s into the "
           "recording" if d.from_ns is not None and d.to_ns is not None and t0 is not None
           else "") for d in r.damaged]
    if r.rebuilt_channels:
        out["warnings"].append(
            f"the channel records of {', '.join(r.rebuilt_channels)} were lost with the "
            "damage; their messages were identified by content and recovered under "
            "channels rebuilt from the stream table")
    if r.unidentified_messages:
        out["warnings"].append(f"{r.unidentified_messages} messages on channels whose records "
                               "were lost could not be identified, and are not in the output")
    if not args.json:
        for msg in out["warnings"]:
            print(f"warning: {msg}", file=sys.stderr)
    emit(out, args.json)
    return OK
