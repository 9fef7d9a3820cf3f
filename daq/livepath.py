"""The daemon's low-latency path: each complete sample published at once.

Stages: decode, assemble and validate, derive and output, per frame.  Thread
ownership: the receive thread only (its own instances of the shared rules).

The vectorised path (:meth:`daq.daemon.Daemon.process`) has a fixed cost of
a few hundred µs per call, whatever the batch size, so the daemon runs it on
slices of ``slice_s`` (100 ms).  That would add up to 100 ms of latency to the
live data, so the receive loop hands each frame here first: encoder and
pedal frames are checked (DLC, CRC) and decoded by straight-line decoders
generated from the same DBC layouts (:meth:`daq.codec.Codec.frame_decoder`),
and as soon as a sample's three frames are in, its crank torque and angle — through the same pure
:func:`pipeline.crank.crank_torque` — go out in one put on
``crank/sample``.  Nothing is recorded here: the slice path records every
sample (``/crank/sample``) and publishes the complete, flagged
``crank/torque`` and ``crank/angle`` streams in batches.  A sample missing a frame is never on
``crank/sample``; it appears, flagged, on the batched topics.

``t_rx`` on ``crank/sample`` is the arrival of the sample's first frame: the
frame's own timestamp when it is on the wall clock (SocketCAN stamps frames
in the kernel as they arrive; the virtual rig stamps them as they go on the
bus), else the time the daemon received it.  Latency measured from it
therefore includes any time the frame waited in the receive queue.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import can

from contract import streams as S
from contract.streams import FLAG_ENC_GLITCH, FLAG_SATURATED, FLAG_STUCK
from daq import codec as C
from daq.assembler import ENC, PL, PR
from daq.sequence import SeqClock
from daq.validate import EncoderGlitches, StuckChannels
from pipeline.crank import crank_torque

TWO_PI = 2 * math.pi
_KEEP = 32   # samples waiting for their other frames (older ones go to the slice path)
_KIND = (ENC, PR, PL)   # a frame's slot in a sample → its node in daq.sequence
_WALL_S = 0.25   # a frame timestamp this close to the receive time is on the wall clock


def arrival(m: can.Message, t_recv: float) -> float:
    """A frame's arrival time: its own stamp if that is on the wall clock, else ``t_recv``.

    SocketCAN stamps frames in the kernel as they arrive; python-can's virtual
    bus stamps them as they are sent.  A timestamp that is not near the receive
    time (an adapter's own clock, a replayed log) is not used.
    """
    ts = m.timestamp
    return ts if t_recv - _WALL_S < ts <= t_recv + 0.002 else t_recv


class LivePath:
    """Per-sample torque and angle, published as soon as a sample is complete."""

    def __init__(self, codec: C.Codec, crank_length: float, tdc_offset_deg: float,
                 tare: tuple[float, float, float, float] | None, dt: float,
                 publish: Callable[[str, dict[str, Any]], None] | None,
                 on_sample: Callable[[int, float, int], None] | None = None,
                 window: int = 20):
        self.L = crank_length
        self.tdc = tdc_offset_deg
        self.tare = tare or (0.0, 0.0, 0.0, 0.0)
        self.dt = dt
        self.publish = publish
        self.on_sample = on_sample   # (sample index, torque, samples since the last one)
        self._last_done: int | None = None
        # Per id: its slot in a sample and its checked decoder, generated from the DBC.
        self._dec: dict[int, tuple[int, Callable[[bytes | bytearray], Any]]] = {
            fid: (j, codec.frame_decoder(fid, names)) for j, (fid, names) in enumerate((
                (C.ENCODER, ("Seq", "CrankAngle", "PedalAngleR", "PedalAngleL")),
                (C.PEDAL_R, ("Seq", "ForceNormal", "ForceTangential", "Status")),
                (C.PEDAL_L, ("Seq", "ForceNormal", "ForceTangential", "Status"))))}
        self.pending: dict[int, list[Any]] = {}
        self.index0: int | None = None
        self._done: set[int] = set()   # recent samples already out (duplicates are ignored)
        self.samples = 0
        # The slice path's rule, in this thread's own instance: a glitched angle is
        # nulled and flagged here exactly as on crank/angle.
        self.glitches = EncoderGlitches()
        self.seq = SeqClock(window)
        self.stuck = StuckChannels()

    def feed_one(self, m: can.Message, t_recv: float | None = None) -> None:
        """Feed one frame received at ``t_recv`` (now, if not given); publish its sample
        if this frame completes it."""
        spec = self._dec.get(m.arbitration_id)
        if spec is None or m.is_error_frame or m.is_extended_id or m.is_remote_frame:
            return                          # never data: the slice path counts them
        j, dec = spec
        vals = dec(m.data)
        if vals is None:                    # wrong length or checksum: the slice path counts it
            return
        # The slice path's sequence rule, in this thread's own instance: an outlier
        # counter is held and dropped, a reset node re-indexed, on both paths alike.
        kind = _KIND[j]
        a = self.seq.index(kind, vals[0])
        if a is not None:                   # the usual frame, in one step
            self._place(a, j, vals, m, t_recv)
            return
        t_rx = arrival(m, time.time() if t_recv is None else t_recv)
        for a, (jj, vv, tt) in self.seq.feed(kind, int(vals[0]), (j, vals, t_rx)):
            self._place(a, jj, vv, None, tt)

    def _place(self, a: int, j: int, vals: Any, m: can.Message | None, t: float | None
               ) -> None:
        """Frame ``j`` of sample ``a``; ``t`` is when it was received (``m`` given) or
        its arrival time already worked out (a held frame, ``m`` None)."""
        if self.index0 is None:
            self.index0 = a
        slot = self.pending.get(a)
        if slot is None:
            if a in self._done:
                return                      # a duplicate of a sample already out
            # Only a sample's first frame needs the time.
            t_rx = (arrival(m, time.time() if t is None else t) if m is not None
                    else float(t))  # type: ignore[arg-type]
            slot = self.pending[a] = [None, None, None, t_rx]
            if len(self.pending) > _KEEP:   # waited too long: the slice path has it
                del self.pending[min(self.pending)]
        if slot[j] is None:
            slot[j] = vals
            if slot[0] is not None and slot[1] is not None and slot[2] is not None:
                del self.pending[a]
                if a >= self.index0:
                    self._sample(a, slot)

    def _sample(self, a: int, slot: list[Any]) -> None:
        (_, crank_deg, phi_r, phi_l), (_, fn_r, ft_r, st_r), (_, fn_l, ft_l, st_l), t_rx = slot
        o = self.tare
        tq = float(crank_torque(fn_r - o[0], ft_r - o[1], math.radians(phi_r),
                                fn_l - o[2], ft_l - o[3], math.radians(phi_l), self.L))
        assert self.index0 is not None
        i = a - self.index0
        flags = FLAG_SATURATED if (int(st_r) | int(st_l)) & 1 else 0
        if self.stuck.is_stuck(fn_r, ft_r, fn_l, ft_l):
            flags |= FLAG_STUCK
        if self.glitches.is_glitch(a, crank_deg):
            ang: float | None = None
            flags |= FLAG_ENC_GLITCH
        else:
            ang = math.degrees((math.radians(crank_deg) - math.radians(self.tdc)) % TWO_PI)
        if self.on_sample is not None:
            gap = 1 if self._last_done is None else max(a - self._last_done, 1)
            self.on_sample(i, tq, gap)
        self._last_done = a
        if self.publish is not None:
            self.publish(S.CRANK_SAMPLE.topic, {"seq": [i], "t": [i * self.dt], "torque": [tq],
                                          "angle": [ang], "flags": [flags], "t_rx": t_rx})
        done = self._done
        done.add(a)
        if len(done) > 4 * _KEEP:
            done.difference_update([x for x in done if x < a - _KEEP])
        self.samples += 1
