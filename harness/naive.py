"""The benchmark's two baselines: the obvious way to write the daemon, and the floor.

:class:`NaiveDaemon` is the obvious way.
Per frame: ``bus.recv()``, ``cantools`` ``decode_message`` signal by signal,
the raw frame written to MCAP.  Per sample (once its three frames are in):
the crank torque, then one Zenoh put and one MCAP message per signal, all on
the receive thread.  It computes what our daemon's live path computes
(torque and angle of each sample), with the same physics, so that the
benchmark compares designs on identical traffic — not a straw man.

:class:`FloorLoop` is the least that any daemon publishing every sample as
it completes can spend on a transport: ``bus.recv`` per frame and one Zenoh
put per sample, with nothing decoded, checked, derived or recorded.  Run
beside the other two on the same traffic, it bounds what a design can gain:
``naive ÷ floor`` is the highest ``naive ÷ ours`` that is possible there.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import can
import zenoh
from mcap.writer import CompressionType, Writer

from contract import paper
from contract import streams as S
from daq import codec as C
from daq.livepath import arrival
from daq.publisher import Publisher
from pipeline.crank import crank_torque


class NaiveDaemon:
    def __init__(self, bus: can.BusABC, session: zenoh.Session | None, rig_id: str, out: Path,
                 crank_length: float = paper.CRANK_LENGTH_M):
        self.bus = bus
        self.db = C.load_codec().db
        self.L = crank_length
        self.session = session
        self.rig_id = rig_id
        self._fh = open(out, "wb")  # noqa: SIM115 - closed in close()
        self.w = Writer(self._fh, compression=CompressionType.ZSTD)
        self.w.start(profile="", library="naive")
        sid = self.w.register_schema(name="any", encoding="jsonschema", data=b"{}")
        self.ch = {t: self.w.register_channel(topic=t, message_encoding="json", schema_id=sid)
                   for t in (S.CAN_FRAMES.ch, S.LEGACY_CHANNELS["torque"],
                             S.LEGACY_CHANNELS["angle"])}
        self.parts: dict[int, dict[int, dict]] = {}
        self.samples = 0
        self.frames = 0

    def run(self, stop: threading.Event) -> None:
        db, bus = self.db, self.bus
        while not stop.is_set():
            m = bus.recv(timeout=0.05)
            if m is None:
                continue
            t_rx = arrival(m, time.time())   # as ours: the frame's arrival
            self.frames += 1
            ns = time.time_ns()
            self.w.add_message(self.ch[S.CAN_FRAMES.ch], log_time=ns, publish_time=ns,
                               data=json.dumps({"timestamp": m.timestamp, "id": m.arbitration_id,
                                                "data": bytes(m.data).hex()}).encode())
            if m.arbitration_id not in (C.ENCODER, C.PEDAL_R, C.PEDAL_L):
                continue
            try:
                v: dict[str, Any] = db.decode_message(  # type: ignore[assignment]
                    m.arbitration_id, bytes(m.data))
            except Exception:   # a bad frame is skipped, as a careless daemon would
                continue
            seq = int(v["Seq"])
            got = self.parts.setdefault(seq, {})
            got[m.arbitration_id] = v
            if len(got) == 3:
                del self.parts[seq]
                self._sample(seq, got, t_rx)
            if len(self.parts) > 32:
                self.parts.pop(next(iter(self.parts)))

    def _sample(self, seq: int, got: dict[int, dict], t_rx: float) -> None:
        e, r, left = got[C.ENCODER], got[C.PEDAL_R], got[C.PEDAL_L]
        tq = float(crank_torque(r["ForceNormal"], r["ForceTangential"],
                                math.radians(e["PedalAngleR"]), left["ForceNormal"],
                                left["ForceTangential"], math.radians(e["PedalAngleL"]), self.L))
        ang = float(e["CrankAngle"])
        self.samples += 1
        ns = time.time_ns()
        for topic, val in ((S.CRANK_TORQUE.topic, tq), (S.CRANK_ANGLE.topic, ang)):
            payload = json.dumps({"seq": [seq], "value": [val], "t_rx": t_rx}).encode()
            if self.session is not None:
                self.session.put(S.key(self.rig_id, topic), payload)
            self.w.add_message(self.ch["/" + topic], log_time=ns, publish_time=ns,
                               data=json.dumps({"seq": seq, "value": val}).encode())

    def close(self) -> None:
        self.w.finish()
        self._fh.close()


class FloorLoop:
    """``bus.recv`` per frame and, on each encoder frame (one per sample), one put on
    ``crank/sample`` of a payload shaped like the daemon's, through the daemon's
    own :class:`~daq.publisher.Publisher`.  The values are placeholders: the
    point is the cost of the wake-ups and the puts, not the science."""

    def __init__(self, bus: can.BusABC, session: zenoh.Session, rig_id: str, dt: float = 1e-3):
        self.bus = bus
        self.dt = dt
        self.pub = Publisher(session, rig_id)
        self.samples = 0
        self.frames = 0

    def run(self, stop: threading.Event) -> None:
        bus, put = self.bus, self.pub.put_batch
        while not stop.is_set():
            m = bus.recv(timeout=0.05)
            if m is None:
                continue
            self.frames += 1
            if m.arbitration_id == C.ENCODER:
                i = self.samples
                put(S.CRANK_SAMPLE.topic, {"seq": [i], "t": [i * self.dt], "torque": [0.0],
                                     "angle": [0.0], "flags": [0],
                                     "t_rx": arrival(m, time.time())})
                self.samples += 1

    def close(self) -> None:
        self.pub.close()
