"""The daemon's decode stage: one slice of raw frames → counted, decoded batches.

Stage: decode.  Thread ownership: the slice thread only.

Per slice: the frames' timestamps are repaired onto the log clock (an adapter
clock that jumps is counted and smoothed over; a silence that the encoder's
sample counter shows too is a bus outage, and stays); error, extended
(29-bit) and remote frames are counted and never decoded; the rest is grouped
by id and decoded in one vectorised call per id, bad DLCs, checksums and
unknown ids counted.  The result is a :class:`Decoded` batch: the raw frames
for the recorder, the data frames for the assembler, the other frames
(potentiometer, heartbeats) with their places in the slice, and the events.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from contract.errors import ProtocolError
from daq import codec as C
from daq.assembler import ENC, PL, PR
from daq.clock import LogClock
from daq.records import Frames

# A silence of the whole bus at least this long, which the sample counter shows too,
# is an outage (counted, an event); a shorter one is only the samples it lost.
OUTAGE_MIN_S = 0.1
# How far the counter may disagree with the gap's length (a fraction of it).
OUTAGE_SLACK = 0.05
# The 16-bit sample counter tells a gap's length only below half its period (32.8 s at
# 1 kHz); a longer "gap" is not proven by it.
COUNTER_HALF = 32768
# An adapter timestamp the daemon will not use: not finite, or before 1970 or after
# the year 5000 (1e18 s is not a time).  Counted, and replaced by the last good stamp.
STAMP_RANGE_S = (0.0, 1e11)

# The data frames' node in the assembler, and the fields it takes from each.
KIND_OF = {C.ENCODER: ENC, C.PEDAL_R: PR, C.PEDAL_L: PL}
NAME_OF = {C.ENCODER: "encoder", C.PEDAL_R: "pedal_r", C.PEDAL_L: "pedal_l"}
FIELDS_OF = {C.ENCODER: ("CrankAngle", "PedalAngleR", "PedalAngleL"),
             C.PEDAL_R: ("ForceNormal", "ForceTangential", "Status"),
             C.PEDAL_L: ("ForceNormal", "ForceTangential", "Status")}

#: A data frame group for the assembler: (node, Seq, fields, timestamps, places in slice).
DataPart = tuple[int, np.ndarray, tuple[np.ndarray, ...], np.ndarray, np.ndarray]
#: Any other frame group: (id, decoded fields, timestamps, places in slice).
OtherPart = tuple[int, dict[str, np.ndarray], np.ndarray, np.ndarray]


@dataclass
class FrameCounts:
    frames: int = 0
    by_kind: dict[str, int] = field(default_factory=lambda: {
        "encoder": 0, "pedal_r": 0, "pedal_l": 0, "brake_pot": 0, "heartbeat": 0, "other": 0})
    unknown_id: int = 0
    bad_dlc: int = 0
    bad_checksum: int = 0
    error_frames: int = 0
    extended_frames: int = 0      # 29-bit ids: never data here, whatever their number
    remote_frames: int = 0        # RTR: no payload to decode
    timestamp_jumps: int = 0
    bad_timestamps: int = 0       # non-finite, absurd, or a lone stamp off its neighbours
    bus_outages: int = 0


@dataclass
class Decoded:
    """One slice, decoded."""

    n: int
    raw: Frames                       # every frame, for /can/frames
    data: list[DataPart]              # encoder and pedal frames
    others: list[OtherPart]           # potentiometer, heartbeats, the rest
    events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)


def payload_matrix(datas: list[bytes], dlc: np.ndarray) -> np.ndarray:
    """The payloads as an ``(N, 8)`` uint8 matrix, zero-padded: joined per length in C
    rather than padded frame by frame."""
    n = len(datas)
    if bool((dlc == 8).all()):
        return np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, 8)
    mat = np.zeros((n, 8), dtype=np.uint8)
    for length in sorted(set(dlc.tolist())):
        if length == 0:
            continue
        sel = dlc == length
        rows = np.frombuffer(b"".join(itertools.compress(datas, sel.tolist())),
                             dtype=np.uint8).reshape(-1, length)
        w = min(length, 8)
        mat[sel, :w] = rows[:, :w]
    return mat


class FrameDecoder:
    """Slices of frames → :class:`Decoded`; owns the frame counters and the log clock."""

    def __init__(self, codec: C.Codec, dt: float, clock: LogClock,
                 pause: Callable[[], None] = lambda: None):
        self.codec = codec
        self.dt = dt
        self.clock = clock
        self.pause = pause              # hands the GIL over between pieces of work
        self.n = FrameCounts()
        self._last_ts: float | None = None
        self._before_last: float | None = None   # the stamp before a slice's last
        self._last_enc: tuple[int, float] | None = None   # (Seq, ts) of the last encoder frame

    def decode(self, msgs: Sequence[can.Message]) -> Decoded:
        n = len(msgs)
        self.n.frames += n
        ids = np.fromiter((m.arbitration_id for m in msgs), dtype=np.int64, count=n)
        ts = np.fromiter((m.timestamp for m in msgs), dtype=np.float64, count=n)
        datas = [bytes(m.data) for m in msgs]
        dlc = np.fromiter((len(d) for d in datas), dtype=np.int64, count=n)
        err = np.fromiter((m.is_error_frame for m in msgs), dtype=bool, count=n)
        ext_all = [m.is_extended_id for m in msgs]
        events: list[tuple[str, dict[str, Any]]] = []
        self._watch_time(msgs, ts, events)
        # Our DBC has 11-bit data frames only: an extended frame whose 29-bit id
        # equals one of ours (a spoof, or another network's traffic) and a remote
        # frame are counted on their own and never decoded.
        ext = np.array(ext_all, dtype=bool) & ~err
        rtr = np.fromiter((m.is_remote_frame for m in msgs), dtype=bool, count=n) & ~err & ~ext
        self.n.error_frames += int(err.sum())
        self.n.extended_frames += int(ext.sum())
        self.n.remote_frames += int(rtr.sum())
        mat = payload_matrix(datas, dlc)
        # Logged on the data clock (the samples'), never at an adapter's stamp: no frame
        # can move where the recording's statuses, events and frames sit.
        raw = Frames(ts, ids, np.array(ext_all, dtype=bool), dlc, mat, err,
                     np.full(n, self.clock.now_ns(), dtype=np.int64))
        self.pause()
        ok = ~err & ~ext & ~rtr
        data: list[DataPart] = []
        others: list[OtherPart] = []
        for fid in sorted(set(ids[ok].tolist())):
            sel = ok & (ids == fid)
            lay = self.codec.layouts.get(fid)
            if lay is None:
                self.n.unknown_id += int(sel.sum())
                continue
            good_len = sel & (dlc == lay.dlc)
            self.n.bad_dlc += int(sel.sum() - good_len.sum())
            if not good_len.any():
                continue
            vals, valid = self.codec.decode_batch(fid, mat[good_len, : lay.dlc])
            self.n.bad_checksum += int((~valid).sum())
            if not valid.all():
                vals = {k: v[valid] for k, v in vals.items()}
            fts = ts[good_len][valid]
            pos = np.flatnonzero(good_len)[valid]
            kind = KIND_OF.get(fid)
            if kind is not None:
                self.n.by_kind[NAME_OF[fid]] += len(fts)
                data.append((kind, vals["Seq"],
                             tuple(vals[f].astype(float) for f in FIELDS_OF[fid]), fts, pos))
            else:
                self.n.by_kind["brake_pot" if fid == C.BRAKE_POT else
                               "heartbeat" if fid in C.HEARTBEATS else "other"] += len(fts)
                others.append((fid, vals, fts, pos))
            self.pause()
        return Decoded(n, raw, data, others, events)

    # ------------------------------------------------------------ the log clock
    def _trusted(self, ts: np.ndarray) -> np.ndarray:
        """Adapter timestamps are untrusted input: a stamp that is not finite or not a
        time, or a lone frame's stamp more than a second off both its neighbours (a
        second sender, a glitch) while they agree, is counted and replaced by the last
        good one, so that no single frame can move the daemon's sense of time.  A
        slice's last frame meets its next neighbour in the next slice: found lone
        there, its count moves from the clock jump it was taken for to the bad stamps."""
        bad = ~np.isfinite(ts) | (ts < STAMP_RANGE_S[0]) | (ts > STAMP_RANGE_S[1])
        sane = np.where(bad, np.nan, ts)
        before = self._before_last       # the stamp before the last one of the last slice
        if before is not None and self._last_ts is not None and len(sane) and \
                abs(self._last_ts - before) > 1.0 and abs(sane[0] - self._last_ts) > 1.0 \
                and abs(sane[0] - before) < 1.0:
            self.n.bad_timestamps += 1
            self.n.timestamp_jumps = max(self.n.timestamp_jumps - 1, 0)
            self._last_ts = before       # so that coming back is no jump either
        # Each frame against its neighbours; the last one's next is not here yet (above).
        prev = np.concatenate([[self._last_ts if self._last_ts is not None else np.nan],
                               sane[:-1]])
        nxt = np.concatenate([sane[1:], [np.nan]])
        with np.errstate(invalid="ignore"):
            lone = (np.abs(sane - prev) > 1.0) & (np.abs(sane - nxt) > 1.0) & \
                (np.abs(nxt - prev) < 1.0)
        bad |= lone
        if not bad.any():
            self._before_last = float(ts[-2]) if len(ts) >= 2 else self._last_ts
            return ts
        self.n.bad_timestamps += int(bad.sum())
        good = np.where(bad, np.nan, ts)
        finite = np.isfinite(good)
        if np.isnan(good[0]):
            # The last good stamp; before any (the session's first frames are bad), the
            # slice's first good one; with none at all, nothing to go by (NaN).
            good[0] = self._last_ts if self._last_ts is not None else (
                float(good[finite][0]) if finite.any() else np.nan)
        idx = np.where(np.isfinite(good), np.arange(len(good)), 0)
        np.maximum.accumulate(idx, out=idx)
        out = good[idx]
        self._before_last = float(out[-2]) if len(out) >= 2 else self._last_ts
        return out

    def _watch_time(self, msgs: Sequence[can.Message], ts: np.ndarray,
                    events: list[tuple[str, dict[str, Any]]]) -> None:
        """What the adapter's timestamps say: a clock that jumps is counted; a gap that
        the sample counter shows too is an outage (counted, an event), not a jump.
        Nothing is logged at these times: the log clock is the samples'."""
        ts = self._trusted(ts)
        self.clock.start()
        if not np.isfinite(ts[0]):
            return                      # no stamp to go by yet: nothing to judge
        if self._last_ts is None:
            self._last_ts = float(ts[0])
        d = np.diff(np.concatenate([[self._last_ts], ts]))
        jumps = (d > 1.0) | (d < -0.1)
        self._last_ts = float(ts[-1])
        gaps = d > OUTAGE_MIN_S
        if gaps.any():
            for j in np.flatnonzero(gaps).tolist():
                if self._is_outage(msgs, j, events):
                    jumps[j] = False
        self._last_enc = self._enc_before(msgs, len(msgs)) or self._last_enc
        self.n.timestamp_jumps += int(jumps.sum())

    def _enc_at(self, m: can.Message) -> tuple[int, float] | None:
        """The sample counter and time of a valid encoder frame."""
        if m.arbitration_id != C.ENCODER or m.is_extended_id or m.is_remote_frame \
                or m.is_error_frame:
            return None
        try:
            return int(self.codec.decode(C.ENCODER, bytes(m.data))["Seq"]), float(m.timestamp)
        except ProtocolError:
            return None

    def _enc_before(self, msgs: Sequence[can.Message], j: int) -> tuple[int, float] | None:
        for i in range(j - 1, max(j - 16, 0) - 1, -1):
            e = self._enc_at(msgs[i])
            if e is not None:
                return e
        return None

    def _is_outage(self, msgs: Sequence[can.Message], j: int,
                   events: list[tuple[str, dict[str, Any]]]) -> bool:
        """Whether a forward timestamp gap before frame ``j`` is the bus falling silent:
        the sample counter advanced by as much.  Counted, and said as an event."""
        before = self._enc_before(msgs, j) or self._last_enc
        after = next((e for e in map(self._enc_at, msgs[j:j + 16]) if e is not None), None)
        if before is None or after is None:
            return False
        dt_s = after[1] - before[1]
        # The silence must show in the encoder's own frames (not in one frame's stamp
        # between them), and be short enough for the counter to confirm it.
        if not math.isfinite(dt_s) or dt_s <= OUTAGE_MIN_S or dt_s / self.dt >= COUNTER_HALF:
            return False
        k = round(dt_s / self.dt)
        # Within 5 %: an interface that stamps frames in user space (serial, remote) on a
        # loaded PC stamps the first frame after the silence late by its wake-up
        # latency; an adapter clock that jumps advances the counter by one, not by k.
        if abs(((k - (after[0] - before[0])) + 32768) % 65536 - 32768) > 2 + OUTAGE_SLACK * k:
            return False
        self.n.bus_outages += 1
        events.append(("bus_outage", {"duration_s": round(dt_s, 4), "samples": k - 1}))
        return True
