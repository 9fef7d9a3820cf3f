"""The one exception root of ergorig, and its few meaningful subclasses.

Every error a user can provoke with bad input is one of these, and its message
names the file, the field and the expected range.  Some subclasses also
inherit the matching builtin so that generic handlers still work.
"""

from __future__ import annotations


class ErgorigError(Exception):
    """Root of every error raised deliberately by ergorig."""


class ConfigError(ErgorigError, ValueError):
    """A configuration file, an option or an environment override is invalid."""


class ProtocolError(ErgorigError):
    """A CAN frame or a DBC does not match the wire protocol."""


class DecodeError(ProtocolError, ValueError):
    """A frame's payload cannot be decoded (length, checksum, unknown id)."""


class CalibrationError(ErgorigError, ValueError):
    """A calibration file is missing, invalid, expired or does not fit."""


class LinkError(ErgorigError, ConnectionError):
    """A bus or a network endpoint cannot be opened or reached (the environment, not
    what the user gave): a CAN adapter that is down, a Zenoh port already in use."""


class RecordingError(ErgorigError):
    """A recording cannot be written, finalised or recovered."""


class InputDataError(ErgorigError, ValueError):
    """A recording or an interchange CSV/sidecar given for analysis is malformed."""


class AnalysisError(ErgorigError):
    """An analysis cannot proceed on the data given (too few cycles, ...)."""


def where(path: object, field: str | None = None, line: int | None = None) -> str:
    """Format the ``file[:line] field`` prefix used by every error message."""
    out = str(path)
    if line is not None:
        out += f":{line}"
    if field:
        out += f" [{field}]"
    return out
