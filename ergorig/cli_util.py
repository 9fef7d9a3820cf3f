"""Shared CLI plumbing: exit codes, JSON output, error reporting."""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable
from typing import Any

from pipeline.errors import (
    AnalysisError,
    CalibrationError,
    ConfigError,
    ErgorigError,
    InputDataError,
    ProtocolError,
    RecordingError,
)

# Exit codes, documented in docs/cli.md.
OK = 0
CHECKS_FAILED = 1   # the command ran, but a stated check or target failed
USAGE = 2           # bad arguments, config, calibration or input file
RUNTIME = 3         # bus, network or recording failure while running
INTERRUPTED = 130


def code_for(e: BaseException) -> int:
    if isinstance(e, ConfigError | CalibrationError | InputDataError | ProtocolError):
        return USAGE
    if isinstance(e, AnalysisError):
        return CHECKS_FAILED
    if isinstance(e, RecordingError | ErgorigError):
        return RUNTIME
    return RUNTIME


def _clean(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    if hasattr(o, "tolist"):
        return _clean(o.tolist())
    if hasattr(o, "item"):
        return _clean(o.item())
    return o


def emit_json(obj: Any) -> None:
    json.dump(_clean(obj), sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write("\n")
    sys.stdout.flush()


def fail(e: BaseException, as_json: bool) -> int:
    code = code_for(e)
    if as_json:
        emit_json({"error": str(e), "type": type(e).__name__, "exit_code": code})
    else:
        sys.stderr.write(f"ergorig: error: {e}\n")
    return code


def setup_logging(verbose: int) -> None:
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        stream=sys.stderr)


def stderr_log(json_mode: bool, prefix: str = "… ") -> Callable[[str], None]:
    """Progress lines on stderr; quiet under --json unless stderr is a terminal."""
    from rich.console import Console

    err = Console(stderr=True)

    def log(msg: str) -> None:
        if not json_mode or sys.stderr.isatty():
            err.print(f"{prefix}{msg}", highlight=False)

    return log


def emit(out: dict[str, Any], as_json: bool) -> None:
    """A command's result: JSON with --json, else one ``key: value`` line each."""
    if as_json:
        emit_json(out)
    else:
        for k, v in out.items():
            print(f"{k}: {v}")


def number(kind: type[int] | type[float], *, above: float | None = None,
           at_least: float | None = None) -> Callable[[str], Any]:
    """An argparse ``type`` for a bounded number: ``--rounds 0`` is a usage error
    (exit 2) that names the option, the range and the value given."""
    what = "an integer" if kind is int else "a number"
    if above is not None:
        what += f" above {above:g}"
    elif at_least is not None:
        what += f" of {at_least:g} or more"

    def parse(text: str) -> int | float:
        try:
            v = kind(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v) or (above is not None and not v > above) \
                or (at_least is not None and not v >= at_least):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return v

    return parse
