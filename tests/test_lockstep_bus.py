"""LockstepBus: python-can's VirtualBus with cheaper copies and zero-timeout receives, and the
same behaviour."""
from __future__ import annotations

import uuid

import can
import pytest

from hal.lockstep_bus import LockstepBus


@pytest.fixture
def channel():
    return f"lb-{uuid.uuid4().hex[:8]}"


def test_each_receiver_gets_an_independent_copy(channel):
    a, b, c = (LockstepBus(channel=channel) for _ in range(3))
    try:
        sent = can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False, dlc=3)
        a.send(sent)
        mb, mc = b.recv(0), c.recv(0)
        assert a.recv(0) is None  # not to itself (receive_own_messages is off)
        for m in (mb, mc):
            assert m.arbitration_id == 0x123 and bytes(m.data) == b"\x01\x02\x03" and not m.is_extended_id
            assert m.is_rx and m.channel == channel and m.dlc == 3
        mb.data[0] = 0xFF  # a receiver's edit reaches neither the sender's frame nor the other copy
        assert sent.data[0] == 1 and mc.data[0] == 1 and mb is not mc
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_interoperates_with_the_stock_virtual_bus(channel):
    ours, stock = LockstepBus(channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        ours.send(can.Message(arbitration_id=1, data=b"a", is_extended_id=False))
        assert bytes(stock.recv(1.0).data) == b"a"
        stock.send(can.Message(arbitration_id=2, data=b"b", is_extended_id=False))
        assert ours.recv(0).arbitration_id == 2  # zero timeout: already queued
        assert ours.recv(0) is None and ours.recv(0.01) is None  # nothing pending: None, no exception
    finally:
        ours.shutdown()
        stock.shutdown()


def test_receiving_on_a_shut_bus_raises_like_virtualbus(channel):
    bus = LockstepBus(channel=channel)
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.recv(0)
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1, data=b""))
