"""Fault injection on the virtual rig's bus traffic (docs/faults.md).

:class:`FaultInjector` rewrites each block of frames the rig emits, as a bad
cable, a failing sensor or a confused adapter would.  Every fault it injects
is counted exactly (:attr:`FaultInjector.injected`), and the samples it
touches are remembered (:attr:`FaultInjector.affected`), so a test can
demand that the daemon counts the same number and loses no other sample.

Sensor faults (stuck, saturated, glitch, disconnected) re-encode the frame
with a valid checksum: the bus is fine, the sensor is not.
"""

from __future__ import annotations

from collections import defaultdict

import can
import numpy as np

from contract.errors import ProtocolError
from daq import codec as C
from sim_hw.config import Fault, FaultConfig

DATA = (C.ENCODER, C.PEDAL_R, C.PEDAL_L)
_NODE = {"encoder": 0x701, "pedal_r": 0x702, "pedal_l": 0x703, "brake": 0x704}
_CHAN = {"pedal_r": C.PEDAL_R, "pedal_l": C.PEDAL_L}
# The faults that decode a frame and encode it again with a valid checksum.
_REENCODES = {"stuck", "saturate", "encoder_glitch", "pot_disconnect", "seq_jump", "seq_reset"}
_DATA_OF = {"encoder": C.ENCODER, **_CHAN}   # the nodes whose frames carry the Seq


class FaultInjector:
    def __init__(self, cfg: FaultConfig, codec: C.Codec, dt: float = 0.001):
        # A frame is held back for reordering as it finally is: after every other fault
        # has had its say (a node that reset never sends its old counter late).
        self.faults = sorted(cfg.inject, key=lambda f: f.kind == "reorder")
        self.codec = codec
        self.dt = dt
        self.rng = np.random.default_rng(cfg.seed)
        self.injected: dict[str, int] = defaultdict(int)
        self.affected: set[int] = set()        # sample indices whose data frames were hit
        self._held: list[tuple[int, can.Message]] = []   # reordered frames, due at sample
        self._stuck: dict[int, dict[str, float]] = {}
        self._hb_episodes: set[int] = set()
        self._jumped = False
        self._reset_at: dict[int, int] = {}
        self.trace: list[tuple[str, int, int]] | None = None   # (kind, sample, id), if wanted

    def apply(self, frames: list[can.Message], k0: int) -> list[can.Message]:
        if not self.faults and not self._held:
            return frames
        out: list[can.Message] = []
        # Sample index of each frame: data and pot frames carry the 16-bit sample Seq.
        k = k0 - 1
        for m in frames:
            if m.arbitration_id == C.ENCODER:
                k += 1
            t = k * self.dt
            ms = [m]
            trace = self.trace
            for f in self.faults:
                if trace is None:
                    ms = [x for y in ms for x in self._one(f, y, k, t)]
                    continue
                before = sum(self.injected.values())
                ms = [x for y in ms for x in self._one(f, y, k, t)]
                if sum(self.injected.values()) != before:
                    trace.append((f.kind, k, m.arbitration_id))
            out.extend(ms)
            # Frames held back for reordering go out after the next sample's frames.
            while self._held and self._held[0][0] <= k and m.arbitration_id == C.PEDAL_L:
                out.append(self._held.pop(0)[1])
        return out

    def _active(self, f: Fault, t: float) -> bool:
        return f.at_s <= t < f.at_s + f.duration_s

    def _one(self, f: Fault, m: can.Message, k: int, t: float) -> list[can.Message]:
        fid = m.arbitration_id
        if f.kind in _REENCODES and not self._decodes(m):
            return [m]        # already spoiled by another fault: a sensor cannot spoil it more
        r = self.rng
        kind = f.kind
        if kind == "drop" and fid in DATA and r.random() < f.probability:
            self.injected[kind] += 1
            self.affected.add(k)
            return []
        if kind == "burst" and fid in DATA and f.at_s <= t < f.at_s + f.samples * self.dt:
            if fid == C.ENCODER:
                self.injected[kind] += 1      # counted in samples
            self.affected.add(k)
            return []
        if kind == "duplicate" and fid in DATA and r.random() < f.probability:
            self.injected[kind] += 1
            return [m, _copy(m)]
        if kind == "reorder" and fid in DATA and r.random() < f.probability:
            self.injected[kind] += 1
            self._held.append((k + 2, m))     # arrives after two later samples
            return []
        if kind == "corrupt" and fid in DATA and r.random() < f.probability:
            self.injected[kind] += 1
            self.affected.add(k)
            d = bytearray(m.data)
            bit = int(r.integers(0, 8 * len(d)))
            d[bit // 8] ^= 1 << (bit % 8)
            return [_copy(m, bytes(d))]
        if kind == "wrong_dlc" and fid in DATA and r.random() < f.probability:
            self.injected[kind] += 1
            self.affected.add(k)
            return [_copy(m, bytes(m.data[:-1]))]
        if kind == "unknown_id" and fid == C.ENCODER and r.random() < f.probability:
            self.injected[kind] += 1
            return [m, can.Message(timestamp=m.timestamp, arbitration_id=0x555,
                                   data=bytes(8), is_extended_id=False)]
        if kind == "extended_spoof" and fid == C.ENCODER and r.random() < f.probability:
            # Another network's (or an attacker's) 29-bit frame whose id equals ENCODER's,
            # with a valid checksum and a wrong angle, just before the genuine one.
            v = self.codec.decode(fid, bytes(m.data)) if self._decodes(m) else None
            if v is not None:
                self.injected[kind] += 1
                spoof = self._reencode(m, v, {"CrankAngle": (v["CrankAngle"] + 180.0) % 360.0})
                return [can.Message(timestamp=m.timestamp, arbitration_id=fid,
                                    is_extended_id=True, data=spoof.data), m]
        if kind == "error_frame" and fid == C.ENCODER and r.random() < f.probability:
            self.injected[kind] += 1
            return [m, can.Message(timestamp=m.timestamp, is_error_frame=True,
                                   arbitration_id=0, data=b"")]
        if kind == "stuck" and fid == _CHAN[f.channel] and self._active(f, t):
            v = self.codec.decode(fid, bytes(m.data))
            held = self._stuck.get(id(f))
            if held is None:                  # the episode's first frame: one episode
                held = self._stuck[id(f)] = {"ForceNormal": v["ForceNormal"],
                                             "ForceTangential": v["ForceTangential"]}
                self.injected[kind] += 1
            self.affected.add(k)
            return [self._reencode(m, v, held)]
        if kind == "saturate" and fid == _CHAN[f.channel] and self._active(f, t):
            v = self.codec.decode(fid, bytes(m.data))
            self.injected[kind] += 1          # counted in samples
            self.affected.add(k)
            full = self.codec.layout(fid).signal("ForceNormal").maximum or 1638.35
            return [self._reencode(m, v, {"ForceNormal": full, "Status": 1})]
        if kind == "encoder_glitch" and fid == C.ENCODER and r.random() < f.probability:
            v = self.codec.decode(fid, bytes(m.data))
            self.injected[kind] += 1
            self.affected.add(k)
            return [self._reencode(m, v, {"CrankAngle": (v["CrankAngle"] + 90.0) % 360.0})]
        if kind == "pot_disconnect" and fid == C.BRAKE_POT and self._active(f, t):
            v = self.codec.decode(fid, bytes(m.data))
            self.injected[kind] += 1          # counted in pot frames
            return [self._reencode(m, v, {"PotVoltage": 0.0})]
        if kind == "heartbeat_loss" and fid == _NODE[f.node] and self._active(f, t):
            if id(f) not in self._hb_episodes:
                self._hb_episodes.add(id(f))
                self.injected[kind] += 1      # one episode
            return []
        if kind == "seq_jump" and fid == _DATA_OF.get(f.node) and r.random() < f.probability:
            v = self.codec.decode(fid, bytes(m.data))
            self.injected[kind] += 1
            self.affected.add(k)              # that frame cannot be placed: its sample misses it
            return [self._reencode(m, v, {"Seq": (int(v["Seq"]) + f.seq_offset) & 0xFFFF})]
        if kind == "seq_reset" and fid == _DATA_OF.get(f.node) and t >= f.at_s:
            v = self.codec.decode(fid, bytes(m.data))
            if id(f) not in self._reset_at:   # the node restarts at 0: one episode
                self._reset_at[id(f)] = int(v["Seq"])
                self.injected[kind] += 1
            k0 = self._reset_at[id(f)]
            return [self._reencode(m, v, {"Seq": (int(v["Seq"]) - k0) & 0xFFFF})]
        if kind == "clock_jump" and t >= f.at_s:
            if not self._jumped:
                self._jumped = True
                self.injected[kind] += 1
            return [_copy(m, timestamp=m.timestamp + f.jump_s)]
        return [m]

    def _decodes(self, m: can.Message) -> bool:
        if m.is_error_frame or m.arbitration_id not in self.codec.layouts:
            return False
        try:
            self.codec.decode(m.arbitration_id, bytes(m.data))
            return True
        except ProtocolError:
            return False

    def _reencode(self, m: can.Message, v: dict[str, float], change: dict[str, float]
                  ) -> can.Message:
        name = self.codec.layout(m.arbitration_id).name
        return _copy(m, self.codec.encode(name, {**v, **change}))


def _copy(m: can.Message, data: bytes | None = None, timestamp: float | None = None
          ) -> can.Message:
    return can.Message(timestamp=m.timestamp if timestamp is None else timestamp,
                       arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_error_frame=m.is_error_frame,
                       data=bytes(m.data) if data is None else data)
