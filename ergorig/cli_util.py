"""Shared CLI plumbing: exit codes, JSON output, error reporting."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from contract.errors import (
    AnalysisError,
    CalibrationError,
    ConfigError,
    ErgorigError,
    InputDataError,
    LinkError,
    ProtocolError,
    RecordingError,
)
from daq.config import ID_PATTERN

# Exit codes, documented in docs/cli.md.
OK = 0
CHECKS_FAILED = 1   # the command ran, but a stated check or target failed
USAGE = 2           # bad arguments, config, calibration or input file
RUNTIME = 3         # bus, network or recording failure while running
INTERRUPTED = 130
BROKEN_PIPE = 141     # the reader of stdout went away (128 + SIGPIPE, as a shell reports it)


def code_for(e: BaseException) -> int:
    """The rule: 2 for what the user gave (arguments, config, calibration, input file),
    3 for what the environment did (bus, network, disk), 1 for a check that failed."""
    if isinstance(e, LinkError):
        return RUNTIME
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
    err = console(stderr=True)

    def log(msg: str) -> None:
        if not json_mode or sys.stderr.isatty():
            err.print(f"{prefix}{msg}", highlight=False, soft_wrap=True)

    return log


def console(stderr: bool = False, **kw: Any) -> Any:
    """A rich console for a command's output.  When stdout's reader goes away
    (``ergorig analyze REC | head -1``) it raises BrokenPipeError, which the CLI
    turns into exit 141 as docs/cli.md says; rich's own console exits 1."""
    from rich.console import Console

    class _PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            self.quiet = True
            raise BrokenPipeError

    return _PipeConsole(stderr=stderr, **kw)


def table(*headers: str, **kw: Any) -> Any:
    """A rich table whose headers wrap between words on a narrow terminal (80
    columns) but are never cut: each column is at least as wide as its header's
    longest word.  Give the units in the cells or the header, so none is lost."""
    from rich.table import Table

    t = Table(**kw)
    for h in headers:
        t.add_column(h, min_width=max(len(w) for w in h.split()) if h.strip() else None)
    return t


class Heartbeat:
    """A long command's progress, never silent for long: :meth:`say` prints a line
    (through ``log``) and remembers it; whenever :attr:`EVERY_S` passes with no line,
    a thread repeats what is going on and for how long ("… still: simulating road-60,
    12 s").  A context manager: the thread stops and is joined on exit."""

    EVERY_S = 2.0

    def __init__(self, log: Callable[[str], None], every_s: float = EVERY_S):
        import threading
        import time

        self.log, self.every_s, self._now = log, every_s, time.monotonic
        self._lock = threading.Lock()
        self._doing, self._since, self._last = "", self._now(), self._now()
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, name="heartbeat", daemon=True)

    def __enter__(self) -> Heartbeat:
        self._th.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._th.join()

    def say(self, msg: str, doing: str | None = None) -> None:
        """Print ``msg``; ``doing`` (default ``msg``) is what the repeats will name."""
        d = doing if doing is not None else msg
        with self._lock:
            self.log(msg)
            now = self._now()
            if d != self._doing:
                self._since = now
            self._doing, self._last = d, now

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            with self._lock:
                now = self._now()
                if now - self._last >= self.every_s and self._doing:
                    self.log(f"… still: {self._doing}, {now - self._since:.0f} s")
                    self._last = now


def emit(out: dict[str, Any], as_json: bool) -> None:
    """A command's result: JSON with --json, else one ``key: value`` line each."""
    if as_json:
        emit_json(out)
    else:
        for k, v in out.items():
            print(f"{k}: {v}")


def number(kind: type[int] | type[float], *, above: float | None = None,
           at_least: float | None = None, at_most: float | None = None,
           unit: str = "") -> Callable[[str], Any]:
    """An argparse ``type`` for a bounded number: ``--rounds 0`` is a usage error
    (exit 2) that names the option, the range and the value given."""
    what = "an integer" if kind is int else "a number"
    u = f" {unit}" if unit else ""
    if above is not None:
        what += f" above {above:g}{u}"
    elif at_least is not None:
        what += f" of {at_least:g}{u} or more" if at_most is None else \
            f" from {at_least:g} to {at_most:g}{u}"
    if at_most is not None and at_least is None:
        what += f" up to {at_most:g}{u}" if above is None else f" and up to {at_most:g}{u}"

    def parse(text: str) -> int | float:
        try:
            v = kind(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v) or (above is not None and not v > above) \
                or (at_least is not None and not v >= at_least) \
                or (at_most is not None and not v <= at_most):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return v

    return parse


ENDPOINT = re.compile(r"^(tcp|tls|udp|quic|ws|unixsock-stream)/(.+?)(?::(\d+))?$")


def endpoint(text: str) -> str:
    """An argparse ``type`` for a Zenoh endpoint, ``proto/host:port`` with a port of
    0–65535 (``tcp/127.0.0.1:7447``): a bad one is a usage error naming what is wrong,
    before anything is opened."""
    m = ENDPOINT.match(text)
    if not m or (m.group(1) != "unixsock-stream" and m.group(3) is None):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a Zenoh endpoint "
                                         "proto/host:port, e.g. tcp/127.0.0.1:7447")
    if m.group(3) is not None and not 0 <= int(m.group(3)) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: port {m.group(3)} is outside 0–65535")
    return text


def port(text: str) -> int:
    """An argparse ``type`` for a TCP/UDP port (0 picks a free one)."""
    return int(number(int, at_least=0, at_most=65535)(text))


def in_range(bounds: tuple[float, float, str]) -> Callable[[str], Any]:
    """:func:`number` from a ``(low, high, unit)`` range of the physics' own table."""
    lo, hi, unit = bounds
    return number(float, at_least=lo, at_most=hi, unit=unit)


def renamed(p: argparse.ArgumentParser, old: str, new: str) -> None:
    """``old``, an option this command once had, refused with what replaced it (exit 2),
    rather than taken for something else or reported as unknown.  Hidden from --help.
    The one vocabulary (docs/cli.md): --rig is an id, --config the rig config,
    --sim-config the simulator's, --out a folder, --connect the daemon's data
    endpoint, --control its control endpoint."""
    class _Renamed(argparse.Action):
        renamed_to = new

        def __call__(self, parser: argparse.ArgumentParser, ns: argparse.Namespace,
                     values: Any, option_string: str | None = None) -> None:
            parser.error(f"{old} is now {new}")

    p.add_argument(old, action=_Renamed, nargs="?", help=argparse.SUPPRESS)


# --------------------------------------------------------------------------- outputs
# The rule (docs/cli.md): a file named by an option is never written over unless
# --force is given, and never when it is one of the command's inputs; a report
# directory is the command's own and its figures are replaced.  Both are checked
# before any work is done.
def output_file(path: str | Path, option: str, *, force: bool = False,
                inputs: Iterable[str | Path] = (), suffixes: tuple[str, ...] = ()) -> Path:
    """Check an output file before the work: suffix, not an input, not existing
    (unless ``force``), its directory writable.  Every refusal names the option."""
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise ConfigError(f"{option} {p}: expected a file ending in {' or '.join(suffixes)}")
    for i in inputs:
        if Path(i).exists() and p.exists() and os.path.samefile(p, i):
            raise ConfigError(f"{option} {p}: that is the command's input; it is never "
                              "written over")
    if p.is_dir():
        raise ConfigError(f"{option} {p}: is a directory; give a file name")
    if p.exists() and not force:
        raise ConfigError(f"{option} {p}: exists; pass --force to replace it")
    parent = p.parent if str(p.parent) else Path(".")
    if parent.exists():
        if not parent.is_dir():
            raise ConfigError(f"{option} {p}: {parent} is not a directory")
        _writable(parent, option, p)
    return p


def _writable(d: Path, option: str, target: Path) -> None:
    """A file can be made in ``d``, tried for real (permissions, a read-only file
    system, a full one): before the work, not after it."""
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=d, prefix=".ergorig-write-check-"):
            pass
    except OSError as e:
        raise ConfigError(f"{option} {target}: cannot write in {d}: {e.strerror}") from None


def output_dir(path: str | Path, option: str) -> Path:
    """A directory to write into, created now: before the work, not after it."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{option} {p}: exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{option} {p}: cannot create the directory: {e.strerror}") from None
    _writable(p, option, p)
    return p


IDENTIFIER = re.compile(f"^{ID_PATTERN}$")      # RecordingConfig's, from its one home


def identifier(option: str) -> Callable[[str], str]:
    """An argparse ``type`` for an id that becomes part of a file name (subject,
    condition): no separators, no ``..``, no spaces."""
    def parse(text: str) -> str:
        if not IDENTIFIER.match(text) or ".." in text:
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected letters, digits, '-', '_', '.' or '+', starting with a "
                "letter or digit, at most 64 characters (it names files)")
        return text
    return parse


class DefaultsFormatter(argparse.HelpFormatter):
    """Help that shows an option's default when it has a meaningful one and the
    help text does not already say it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if (action.option_strings and d is not None and d is not False and d != ""
                and d is not argparse.SUPPRESS
                and "default" not in text and "%(default)" not in text):
            text += " (default: %(default)s)"
        return text


def use_defaults_formatter(parser: argparse.ArgumentParser) -> None:
    """Every parser and subparser of the CLI shows defaults the same way."""
    parser.formatter_class = DefaultsFormatter
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sp in a.choices.values():
                use_defaults_formatter(sp)
