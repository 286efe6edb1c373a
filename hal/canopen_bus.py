"""canopen's Network on a flexrig Port, with no thread of its own: the loop owner owns time.

canopen.Network normally connects to a python-can bus with a Notifier thread that feeds every
frame to its subscribers, and runs each periodic service (the SYNC producer, a local node's
heartbeat) as a python-can cyclic task on the wall clock.  Here, instead (as canopen documents
for a custom interface: override send_message, feed notify):

- every subscription becomes a tap of the Port (hal.bus.Port.tap): the frame is handed to
  canopen's callbacks (SDO client/server, PDO maps, NMT heartbeat consumer, EMCY consumer) when
  the owner polls the port, in the owner's thread, stamped with the owner's time;
- send_message goes out through the Port (logged with the other frames, at the owner's time);
- send_periodic returns a task sent by tick(t) on absolute deadlines of the owner's clock
  (due += period), so canopen's own heartbeat producer runs in lockstep as in real time;
- a confirmed service waits for its answer by taking frames from the port (Port.receive_until):
  an SDO request (to 0x600 + node) is answered at 0x580 + node before send_message returns, so
  canopen's blocking SDO client finds the answer already queued.  In a one-process lockstep run
  `serve` lets the simulated device take the request and answer (the bus has no other thread).

Only setup (NMT, SDO) waits; nothing inside a tick does."""
from __future__ import annotations

from typing import Callable

import can
import canopen

from .bus import Port

SDO_RX_BASE, SDO_TX_BASE = 0x600, 0x580  # CiA 301 predefined connection set
SDO_ABORT = 0x80  # client command specifier of an abort: no answer follows
ANSWER_TIMEOUT_S = 1.0  # wall-clock time a confirmed request may wait for its answer


class PortNetwork(canopen.Network):
    """A canopen Network whose frames go through a Port and whose time is the owner's."""

    def __init__(self, port: Port, t: float = 0.0):
        self.port = port
        super().__init__(bus=None)  # no connect(): no Notifier thread
        self.unsubscribe(self.lss.LSS_RX_COBID)  # (no LSS: node IDs are the rig file's)
        self.t = t  # the owner's time: stamps what is sent and received
        self.serve: Callable[[], None] | None = None
        self.answer_timeout_s = ANSWER_TIMEOUT_S
        self.tasks: list[TickedTask] = []

    # ---- receiving: canopen's subscribers are the port's taps ------------------------------
    def subscribe(self, can_id: int, callback) -> None:
        super().subscribe(can_id, callback)
        self.port.tap(can_id, self.notify)

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.t = timestamp  # what canopen sends in answer is stamped with the time of the frame it answers
        super().notify(can_id, data, timestamp)

    def unsubscribe(self, can_id, callback=None) -> None:
        super().unsubscribe(can_id, callback)
        if not self.subscribers.get(can_id):
            self.subscribers.pop(can_id, None)
            self.port.untap(can_id)

    # ---- sending -----------------------------------------------------------------------------
    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        if remote:
            raise can.CanOperationError("remote frames are not used on this bus (CiA 301 advises against RTR)")
        payload = bytes(data)
        if not self.port.send_raw(can_id, payload, self.t):
            raise can.CanOperationError(f"could not send COB-ID {can_id:#05x} (bus error after retries)")
        if SDO_RX_BASE < can_id <= SDO_RX_BASE + 0x7F and payload and payload[0] != SDO_ABORT:
            self.wait_for(can_id - SDO_RX_BASE + SDO_TX_BASE)

    def wait_for(self, cob_id: int, data: bytes | None = None, timeout_s: float | None = None) -> bool:
        """Take frames until one at cob_id (with exactly `data`, if given) was delivered."""
        def done(m: can.Message) -> bool:
            return m.arbitration_id == cob_id and (data is None or bytes(m.data) == data)

        return self.port.receive_until(done, self.answer_timeout_s if timeout_s is None else timeout_s, self.t, self.serve)

    def send_periodic(self, can_id: int, data, period: float, remote: bool = False) -> "TickedTask":
        task = TickedTask(self, can_id, bytes(data or b""), period, self.t)
        self.tasks.append(task)
        return task

    def tick(self, t: float) -> None:
        """Advance to the owner's time t: send every periodic frame that is due."""
        self.t = t
        for task in list(self.tasks):
            task.send_due(t)

    def disconnect(self) -> None:  # the port and its bus are the owner's
        self.tasks.clear()
        for can_id in list(self.subscribers):
            self.port.untap(can_id)
        self.subscribers.clear()


class TickedTask:
    """canopen's periodic message (network.PeriodicMessageTask's interface) on the owner's clock:
    first frame at once, then every period on absolute deadlines."""

    def __init__(self, net: PortNetwork, can_id: int, data: bytes, period: float, t0: float):
        self.net, self.can_id, self.data, self.period = net, can_id, data, period
        self.due = t0
        self.send_due(t0)

    def send_due(self, t: float) -> None:
        if t + 1e-9 < self.due:
            return
        self.net.port.send_raw(self.can_id, self.data, t)  # a lost heartbeat is the consumer's to notice
        while self.due <= t + 1e-9:
            self.due += self.period

    def update(self, data) -> None:
        self.data = bytes(data)

    def stop(self) -> None:
        if self in self.net.tasks:
            self.net.tasks.remove(self)
