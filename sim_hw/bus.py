"""The virtual rig's in-process CAN bus: python-can's ``virtual`` bus, whose
``send`` gives each receiver its own copy of the frame made field by field rather
than by :func:`copy.deepcopy` (docs/performance.md has what that costs).

Buses of either class on one channel hear each other, since the channels are
python-can's own: a plain ``can.Bus(interface="virtual")`` listening beside the
rig sees what it sends.
"""

from __future__ import annotations

import queue
import time

import can
from can.interfaces.virtual import VirtualBus


class InProcessBus(VirtualBus):
    """:class:`can.interfaces.virtual.VirtualBus` with a cheaper copy per receiver."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            copy = can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id,
                               is_remote_frame=msg.is_remote_frame,
                               is_error_frame=msg.is_error_frame, channel=self.channel_id,
                               dlc=msg.dlc, data=bytearray(msg.data), is_fd=msg.is_fd,
                               is_rx=bus_queue is not self.queue,
                               bitrate_switch=msg.bitrate_switch,
                               error_state_indicator=msg.error_state_indicator)
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
