"""The one reader of our MCAP recordings: every part that reads a recording's
messages or metadata reads them here.

:func:`raw_messages` yields the ``mcap`` reader's (schema, channel, message)
triples, for a caller that decodes a block at a time (:func:`read_mcap
<pipeline.recording.read_mcap>` unpacks ``/crank/sample`` in one call);
:func:`messages` decodes each message (JSON or ROS 2 CDR, :func:`contract.cdr.decode`);
:func:`metadata` is the ``ergorig`` metadata record.  A file that is not a
readable MCAP raises :class:`InputDataError` naming the file and saying why
(:func:`mcap_problem`), whichever of them found it.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from contract import cdr
from contract.errors import InputDataError

MCAP_MAGIC = b"\x89MCAP0\r\n"
NOT_MCAP = "not an MCAP file (it does not start with the MCAP magic)"


def mcap_problem(path: Path, e: BaseException) -> str:
    """Why an MCAP file could not be read, and what would help: only the hints
    that are true of this file (an unfinalised recording is what recover mends)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
            fh.seek(max(size - len(MCAP_MAGIC), 0))
            tail = fh.read()
    except OSError as err:
        return f"cannot read: {err.strerror}"
    if size == 0:
        return "the file is empty (0 bytes)"
    if head != MCAP_MAGIC:
        return NOT_MCAP
    if tail != MCAP_MAGIC:
        return ("the recording was never finalised (no footer: the daemon was killed or the "
                "disk filled); `ergorig recover` makes it readable")
    detail = str(e) or type(e).__name__
    return f"corrupt MCAP ({detail})"


def _unreadable() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError

    return (McapError, OSError, ValueError, KeyError, EOFError, struct.error)


def raw_messages(path: str | Path, topics: Iterable[str] | None = None,
                 log_time_order: bool = True) -> Iterator[tuple[Any, Any, Any]]:
    """The recording's messages on ``topics`` (all when None), in log-time order (or
    as written, the order they arrived in), as the ``mcap`` reader's (schema, channel,
    message); finalised or not."""
    from mcap.reader import make_reader

    p = Path(path)
    try:
        with open(p, "rb") as fh:
            yield from make_reader(fh).iter_messages(
                topics=None if topics is None else list(topics),
                log_time_order=log_time_order)
    except _unreadable() as e:
        raise InputDataError(f"{p}: {mcap_problem(p, e)}") from None


def messages(path: str | Path, topics: Iterable[str] | None = None,
             log_time_order: bool = True) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """Each message on ``topics`` decoded (a columnar message gives arrays), with its
    topic and log time (ns); in log-time order, or as written."""
    p = Path(path)
    for schema, channel, message in raw_messages(p, topics, log_time_order):
        try:
            yield channel.topic, message.log_time, cdr.decode(schema, channel, message.data)
        except InputDataError as e:
            raise InputDataError(f"{p}: {e}") from None
        except _unreadable() as e:
            raise InputDataError(f"{p}: {mcap_problem(p, e)}") from None


def metadata(path: str | Path, name: str = "ergorig") -> dict[str, str]:
    """The recording's metadata record ``name`` (empty when it has none)."""
    from mcap.reader import make_reader

    p = Path(path)
    try:
        with open(p, "rb") as fh:
            for m in make_reader(fh).iter_metadata():
                if m.name == name:
                    return dict(m.metadata)
    except _unreadable() as e:
        raise InputDataError(f"{p}: {mcap_problem(p, e)}") from None
    return {}
