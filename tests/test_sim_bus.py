"""The virtual rig's in-process bus: what python-can's virtual bus delivers, with a
cheaper copy per receiver."""

from __future__ import annotations

import can
import pytest

from sim_hw.bus import InProcessBus


def _frame(**kw) -> can.Message:
    return can.Message(timestamp=12.5, arbitration_id=0x101, data=bytes(range(8)),
                       is_extended_id=False, **kw)


@pytest.mark.parametrize("preserve", [True, False])
def test_it_delivers_what_the_virtual_bus_delivers(preserve: bool):
    with InProcessBus(channel="ipb-a", preserve_timestamps=preserve) as ours, \
            can.Bus(interface="virtual", channel="ipb-a",
                    preserve_timestamps=preserve) as theirs, \
            can.Bus(interface="virtual", channel="ipb-a") as ear:
        sent = _frame()
        ours.send(sent)
        got = ear.recv(timeout=5)
        theirs.send(_frame())
        ref = ear.recv(timeout=5)
        heard = ours.recv(timeout=5)    # ours hears the plain bus too
    assert got is not None and ref is not None and heard is not None
    for m in (got, ref):
        assert m.arbitration_id == 0x101 and bytes(m.data) == bytes(range(8))
        assert m.is_rx and m.channel == "ipb-a" and not m.is_extended_id and m.dlc == 8
        assert (m.timestamp == 12.5) == preserve
    assert got.equals(ref, timestamp_delta=None)
    # Each receiver has its own frame: changing one changes neither the sent nor another.
    got.data[0] = 0xFF
    assert sent.data[0] == 0 and heard.data[0] == 0


def test_a_full_queue_is_an_error_as_on_the_virtual_bus():
    with can.Bus(interface="virtual", channel="ipb-b", rx_queue_size=1) as ear, \
            InProcessBus(channel="ipb-b") as ours:
        ours.send(_frame())
        with pytest.raises(can.CanOperationError):
            ours.send(_frame(), timeout=0.01)
        assert ear.recv(timeout=5) is not None
