"""The virtual rig's frames: sensor readings → the CAN frames the hardware sends,
through the one codec the daemon decodes with (:mod:`daq.codec`).

Per sample: the encoder, then the right and left dynamometers, all with the
sample's 16-bit ``Seq``.  The potentiometer at ``pot_rate_hz``, and each of the four
nodes' heartbeats at 10 Hz, staggered, after the sample's frames.
"""

from __future__ import annotations

import can
import numpy as np

from daq import codec as C
from daq.codec import Codec
from sim_hw.sensors import Readings

HEARTBEAT_EVERY = 25    # samples: four nodes in turn, each at 10 Hz


class FrameEncoder:
    def __init__(self, codec: Codec, pot_rate_hz: float):
        self.codec = codec
        self.pot_every = max(1, round(1000 / pot_rate_hz))
        self._nodes = list(C.HEARTBEATS)
        self._heartbeat_names = [codec.layout(node).name for node in self._nodes]

    def pot_samples(self, k0: int, n: int) -> list[int]:
        """The samples of ``k0 … k0+n`` that carry a potentiometer frame."""
        first = -(-k0 // self.pot_every) * self.pot_every
        return list(range(first, k0 + n, self.pot_every))

    def frames(self, k0: int, t: np.ndarray, r: Readings, pot_V: list[float]
               ) -> list[can.Message]:
        """The frames of samples ``k0 …``, stamped ``t`` (s); ``pot_V``: the readings of
        :meth:`pot_samples`, in order."""
        codec = self.codec
        n = len(t)
        seq = (k0 + np.arange(n)) & 0xFFFF
        ch = r.forces
        enc = codec.encode_batch("ENCODER", {"Seq": seq, "CrankAngle": r.crank_deg,
                                             "PedalAngleR": r.pedal_r_deg,
                                             "PedalAngleL": r.pedal_l_deg})
        pr = codec.encode_batch("PEDAL_R", {"Seq": seq, "ForceNormal": ch[:, 0],
                                            "ForceTangential": ch[:, 1],
                                            "Status": r.saturated_r})
        pl = codec.encode_batch("PEDAL_L", {"Seq": seq, "ForceNormal": ch[:, 2],
                                            "ForceTangential": ch[:, 3],
                                            "Status": r.saturated_l})
        pots = iter(pot_V)
        out: list[can.Message] = []
        for i in range(n):
            ts = float(t[i])
            out.append(can.Message(timestamp=ts, arbitration_id=C.ENCODER, data=enc[i],
                                   is_extended_id=False))
            out.append(can.Message(timestamp=ts, arbitration_id=C.PEDAL_R, data=pr[i],
                                   is_extended_id=False))
            out.append(can.Message(timestamp=ts, arbitration_id=C.PEDAL_L, data=pl[i],
                                   is_extended_id=False))
            k = k0 + i
            if k % self.pot_every == 0:
                data = codec.encode("BRAKE_POT", {"Seq": k & 0xFFFF, "PotVoltage": next(pots)})
                out.append(can.Message(timestamp=ts, arbitration_id=C.BRAKE_POT, data=data,
                                       is_extended_id=False))
            if k % HEARTBEAT_EVERY == 0:
                j = (k // HEARTBEAT_EVERY) % 4
                data = codec.encode(self._heartbeat_names[j],
                                    {"Seq": (k // 100) & 0xFF, "State": 1})
                out.append(can.Message(timestamp=ts, arbitration_id=self._nodes[j], data=data,
                                       is_extended_id=False))
        return out
