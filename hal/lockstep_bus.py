"""python-can's virtual bus for one-process lockstep runs, with two of its costs taken out.

It is a VirtualBus (same channel registry: a plain `can.Bus(interface="virtual")` on the same
channel name sees the same frames) overriding the two methods a backend overrides."""
from __future__ import annotations

import queue
import time

from can import CanOperationError, Message
from can.interfaces.virtual import VirtualBus


class LockstepBus(VirtualBus):
    """VirtualBus.send deep-copies the frame for every receiver: 6.6 us of its 8.3 us a frame
    here (copy.deepcopy walks the bytearray through the reduce protocol), a tenth of a lockstep
    tick.  A Message built from the fields with a fresh bytearray is the same independent copy
    in 1.3 us.  And a zero-timeout receive (a lockstep poll makes only those) goes through
    Queue.get's condition variable, and raises and catches queue.Empty when nothing is pending,
    as every poll's last receive is."""

    def send(self, msg: Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            copy = Message(timestamp=timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, channel=self.channel_id,
                           dlc=msg.dlc, data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=bus_queue is not self.queue,
                           bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise CanOperationError("Could not send message to one or more recipients")

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if timeout == 0:
            # The queue is unbounded and nobody joins it, so Queue.get's locking and notifying
            # guard nothing a zero-timeout take needs: deque.popleft is atomic under the GIL.
            self._check_if_open()
            try:
                return self.queue.queue.popleft(), False
            except IndexError:
                return None, False
        return super()._recv_internal(timeout)
