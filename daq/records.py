"""What the output stage hands the recorder: one channel's rows, one slice's raw
frames, one event.  Types only, shared by the stages that make them (decode,
output) and the recorder that writes them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Columns:
    """One channel's batch: equal-length arrays, one MCAP message per row."""

    channel: str
    log_time_ns: np.ndarray
    fields: dict[str, Any]


@dataclass
class Frames:
    """One slice's raw frames, as arrays (``data``: N × 8 bytes, zero-padded past
    each frame's ``dlc``)."""

    timestamp: np.ndarray
    ids: np.ndarray
    extended: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    error: np.ndarray
    log_time_ns: np.ndarray


@dataclass
class Event:
    channel: str
    log_time_ns: int
    obj: dict[str, Any]
