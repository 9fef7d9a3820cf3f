"""``ergorig`` — entry point.  Subcommands live in :mod:`ergorig.commands`,
one module each, and register themselves with :func:`register`."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
from typing import NoReturn

from ergorig import __version__
from ergorig.cli_util import (
    BROKEN_PIPE,
    INTERRUPTED,
    USAGE,
    emit_json,
    fail,
    setup_logging,
    use_defaults_formatter,
)

COMMANDS = ("virtual_rig", "daq", "sim", "bus_server", "export", "analyze", "reproduce", "discover", "plan",
            "bench", "calibrate", "control", "recover", "zenoh_router", "session", "study", "batch",
            "monitor")


class Parser(argparse.ArgumentParser):
    """argparse, with its usage errors in the documented form: exit 2, and with
    ``--json`` anywhere on the line, one ``{"error": …}`` object on stdout (docs/cli.md)."""

    json_errors = False

    def error(self, message: str) -> NoReturn:
        if Parser.json_errors:
            emit_json({"error": f"{self.prog}: {message}", "type": "UsageError",
                       "exit_code": USAGE})
            self.exit(USAGE)
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="ergorig",
        description="Acquisition, analysis and control for a bicycle-ergometer laboratory "
                    "(Fregly, Zajac & Dairaghi 2000).",
        epilog="Exit codes: 0 ok, 1 a stated check failed, 2 bad input/config/calibration, "
               "3 runtime failure (bus, network, disk), 130 interrupted, 141 stdout's reader "
               "went away.")
    p.add_argument("--version", action="version", version=f"ergorig {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (stderr)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        mod = importlib.import_module(f"ergorig.commands.{name}")
        mod.register(sub)
    use_defaults_formatter(p)
    for sp in _subparsers(p):
        # -v after the subcommand too (``ergorig analyze REC -v``), adding to one before it.
        sp.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more log output (stderr)")
    return p


def _subparsers(p: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = []
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sp in a.choices.values():
                out.append(sp)
                out.extend(_subparsers(sp))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    Parser.json_errors = "--json" in (sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    try:
        code = int(args.func(args) or 0)
    except KeyboardInterrupt:
        _interrupted_already()
        sys.stderr.write("ergorig: interrupted\n")
        return INTERRUPTED
    except BrokenPipeError:
        # The output's reader went away (`ergorig … --json | head`): nothing more can be
        # said on stdout, and the interpreter's own flush at exit must not say it either.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return BROKEN_PIPE
    except Exception as e:  # every ErgorigError is reported cleanly, with its exit code
        from contract.errors import ErgorigError
        if not isinstance(e, ErgorigError) and args.verbose:
            raise
        return fail(e, getattr(args, "json", False))
    if code == INTERRUPTED:
        _interrupted_already()
    return code


def _interrupted_already() -> None:
    """Interrupted, and the exit code is decided: another Ctrl-C while the interpreter
    shuts down (threads, Zenoh's runtime, a pool's workers) would end it by the signal
    itself (exit -2, as a shell shows it) instead of with 130.  Ignored from here on."""
    with contextlib.suppress(ValueError):       # not the main thread
        signal.signal(signal.SIGINT, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
