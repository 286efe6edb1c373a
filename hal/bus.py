"""Buses and ports over python-can.

`open_bus` takes python-can's own -i/-c/-b (and its config file and CAN_* environment when they
are not given).  A `Port` is one node's connection: it sends DBC messages by name (counter + CRC
applied), receives through the E2E checks, and logs every frame it sends or receives through a
python-can logger (candump -L `.log`, `.blf`, `.asc`, ... by file extension)."""
from __future__ import annotations

import argparse
import errno
import time
from typing import Callable

import can
import can.cli

from firmware_model import errors

from .codec import Codec, Drop, E2EReceiver


class BusError(errors.BusError):
    """The bus could not be opened; one-line message."""


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """-i/--interface, -c/--channel, -b/--bitrate, --bus-kwargs ... exactly as python-can's tools."""
    can.cli.add_bus_arguments(parser)


def open_bus(namespace: argparse.Namespace | None = None, **kwargs) -> can.BusABC:
    """A python-can bus from parsed arguments (python-can's config file / environment fill the
    gaps) or from keyword arguments."""
    try:
        if namespace is not None:
            return can.cli.create_bus_from_namespace(namespace, **kwargs)
        return can.Bus(**kwargs)
    except (argparse.ArgumentError, can.CanError, OSError, ValueError, ImportError, TypeError) as e:
        cause = e.__cause__ or e
        where = {k: getattr(namespace, k) for k in ("interface", "channel", "bitrate") if namespace is not None and k in namespace} or kwargs
        raise BusError(f"cannot open CAN bus{f' {where}' if where else ''}: {_explain(cause, where)}") from None


def _explain(cause: BaseException, where: dict) -> str:
    """python-can's error, with what it means where the usual answer is not obvious from it."""
    errno_ = getattr(cause, "errno", None)
    if errno_ == errno.EAFNOSUPPORT and where.get("interface") == "socketcan":
        return (f"this kernel has no SocketCAN ({cause}); without CAN, run python-can-remote's server on loopback "
                "(python -m can_remote -i virtual -c rig -H 127.0.0.1, then -i remote -c ws://127.0.0.1:54701/) "
                "or the vcan VM (tools/vcan_vm.py), as the README shows")
    if errno_ == errno.ENODEV and where.get("interface") == "socketcan":
        return (f"no CAN interface {where.get('channel')!r} ({cause}); for a virtual one: "
                f"ip link add dev {where.get('channel')} type vcan && ip link set up {where.get('channel')}")
    if isinstance(cause, can.CanInterfaceNotImplementedError) and not where.get("interface") and '"None"' in str(cause):
        return ("no CAN interface given: use -i/--interface and -c/--channel (e.g. -i virtual -c test, -i socketcan -c vcan0), "
                "or set CAN_INTERFACE and CAN_CHANNEL, or python-can's config file (~/can.conf)")
    return f"{type(cause).__name__}: {cause}"


def open_logger(path: str, max_bytes: int = 0, max_seconds: float = 0.0) -> can.Listener:
    """python-can's logger for the file's extension (.log is candump -L, read by cantools decode
    and python -m can.player).  A .log file is line-buffered, so a killed process leaves every
    frame up to its last one, each on a whole line; binary formats are flushed by flush_logger.
    With max_bytes or max_seconds (of bus time) the log is split into a sequence of files by
    python-can's rotating logger: the current one keeps the name, the full ones get a timestamp
    and a count."""
    if max_bytes or max_seconds:
        return RotatingLogger(path, max_bytes, max_seconds)
    if str(path).endswith(".log"):
        return can.io.CanutilsLogWriter(open(path, "w", buffering=1))
    return can.Logger(path)


class RotatingLogger(can.SizedRotatingLogger):
    """python-can's SizedRotatingLogger, also split every max_seconds of the frames' own time
    (simulated time in a lockstep run), and a candump .log written line-buffered as above."""

    def __init__(self, path: str, max_bytes: int = 0, max_seconds: float = 0.0):
        self.max_seconds = max_seconds
        self._since: float | None = None
        super().__init__(path, max_bytes)

    def _get_new_writer(self, filename):
        if str(filename).endswith(".log"):
            return can.io.CanutilsLogWriter(open(filename, "w", buffering=1))
        return super()._get_new_writer(filename)

    def should_rollover(self, msg: can.Message) -> bool:
        if self.max_seconds > 0:
            if self._since is None:
                self._since = msg.timestamp
            elif msg.timestamp - self._since >= self.max_seconds:
                self._since = msg.timestamp
                return True
        return super().should_rollover(msg)


def flush_logger(logger: can.Listener | None) -> None:
    fh = getattr(getattr(logger, "writer", logger), "file", None)
    if fh is not None and not fh.closed:
        fh.flush()


class Port:
    """A node on a bus: send by message name, poll decoded messages, count drops.

    With `threaded`, frames are received by python-can's Notifier into a BufferedReader (for a
    free-running real-time process); otherwise poll() drains bus.recv(0) in the caller's thread
    (deterministic lockstep)."""

    def __init__(self, bus: can.BusABC, codec: Codec, accept: set[str] | None = None, logger: can.Listener | None = None,
                 threaded: bool = False, channel_name: str | None = None, log_received: bool = True, send_retries: int = 2,
                 owns_logger: bool = False):
        self.bus = bus
        self.codec = codec
        self.rx = E2EReceiver(codec, accept)
        self.logger = logger
        self.log_received = log_received
        self.channel_name = channel_name
        self.sent = 0
        self.send_errors = 0  # failed attempts (each retry counts)
        self.recv_errors = 0
        self.send_retries = send_retries
        self.owns_logger = owns_logger  # close() stops the logger too (a process's own log; a shared one is its owner's)
        self._pending: list[can.Message] = []
        self.taps: dict[int, Callable[[int, bytearray, float], None]] = {}  # ID -> handler of raw frames outside the DBC (CANopen)
        self.tapped = 0
        self._reader: can.BufferedReader | None = None
        self._notifier: can.Notifier | None = None
        if threaded:
            self._reader = can.BufferedReader()
            listeners: list[can.Listener] = [self._reader]
            if logger is not None and log_received:
                listeners.append(logger)
            self._notifier = can.Notifier(bus, listeners, timeout=0.05)

    def send(self, name: str, values: dict[str, float], t: float | None = None, mark_out_of_range: bool = False) -> bool:
        """Encode (refusing out-of-range values: hal.codec.SignalRangeError) and send."""
        fid, payload = self.codec.encode(name, values, mark_out_of_range)
        return self.send_raw(fid, payload, t)

    def send_raw(self, fid: int, payload: bytes, t: float | None = None) -> bool:
        """Send bytes as they are (already encoded, or deliberately malformed by a fault injector).

        Bus errors (buffer full, bus-off, interface gone) are retried `send_retries` times at once
        (a full buffer usually drains within a frame time), then reported as False and counted;
        never raised.  What to do next is the caller's policy."""
        msg = can.Message(arbitration_id=fid, data=payload, is_extended_id=False, is_rx=False, timestamp=time.time() if t is None else t,
                          channel=self.channel_name)
        for _ in range(1 + self.send_retries):
            try:
                self.bus.send(msg, timeout=0.0005)
                break
            except (can.CanError, OSError, ValueError):
                self.send_errors += 1
        else:
            return False
        self.sent += 1
        if self.logger is not None:
            self.logger.on_message_received(msg)
        return True

    def _recv_one(self, timeout: float) -> can.Message | None:
        """One frame from the Notifier's buffer or the bus; a receive error is counted, not raised."""
        if self._reader is not None:
            return self._reader.get_message(timeout)
        try:
            return self.bus.recv(timeout)
        except (can.CanError, OSError, ValueError):
            self.recv_errors += 1
            return None

    def tap(self, can_id: int, handler: Callable[[int, bytearray, float], None]) -> None:
        """Hand every data frame at can_id to handler(can_id, data, t) as poll() meets it, instead
        of the DBC codec: a protocol with its own library (CANopen through `canopen`) shares the
        port, and its frames are taken in the poller's thread at the poller's time."""
        self.taps[can_id] = handler

    def untap(self, can_id: int) -> None:
        self.taps.pop(can_id, None)

    def _tapped(self, m: can.Message, t: float | None) -> bool:
        """True if m belongs to a tap (delivered unless it is a remote, error or FD frame)."""
        handler = self.taps.get(m.arbitration_id) if not m.is_extended_id else None
        if handler is None:
            return False
        if not (m.is_remote_frame or m.is_error_frame or m.is_fd):
            self.tapped += 1
            handler(m.arbitration_id, m.data, m.timestamp if t is None else t)
        return True

    def receive_until(self, done: Callable[[can.Message], bool], timeout_s: float, t: float | None = None,
                      serve: Callable[[], None] | None = None) -> bool:
        """Take frames until one satisfies done(frame) (True) or timeout_s of wall time pass
        (False): tapped frames are delivered, every other frame is kept for the next poll().
        serve() runs before each take: in a one-process lockstep run it lets the peer devices
        answer (the bus has no other thread).  For a confirmed service (an SDO request and its
        answer) before the loop starts; never inside a tick."""
        deadline = time.monotonic() + timeout_s
        log = self.logger if self.log_received and self._notifier is None else None
        while True:
            if serve is not None:
                serve()
            m = self._recv_one(min(0.01, max(0.0, deadline - time.monotonic())))
            if m is None:
                if time.monotonic() >= deadline:
                    return False
                continue
            if self._tapped(m, t):
                if log is not None:
                    if t is not None:
                        m.timestamp = t
                    log.on_message_received(m)
                if done(m):
                    return True
            else:
                self._pending.append(m)

    def poll(self, t: float | None = None) -> list[tuple[str, dict]]:
        """Every pending frame that passes the E2E checks, decoded; drops are counted in rx.stats.
        Frames at a tapped ID go to their tap instead."""
        out = []
        log = self.logger if self.log_received and self._notifier is None else None
        decode = self.rx.decode
        taps = self.taps
        while True:
            m = self._pending.pop(0) if self._pending else self._recv_one(0.0)  # (wait() leaves at most one pending; receive_until may leave more)
            if m is None:
                return out
            if log is not None:
                if t is not None:
                    m.timestamp = t
                log.on_message_received(m)
            if taps and self._tapped(m, t):
                continue
            r = decode(m.arbitration_id, m.data, m.is_extended_id, m.is_fd, m.is_remote_frame, m.is_error_frame)
            if r is not None and not isinstance(r, Drop):
                out.append(r)

    def wait(self, timeout: float) -> bool:
        """Block until a frame is pending (or timeout s pass); True if one is."""
        if self._pending:
            return True
        m = self._recv_one(timeout)
        if m is None:
            return False
        self._pending.append(m)
        return True

    def close(self, stop_logger: bool | None = None) -> None:
        """Stop receiving; with stop_logger (default: owns_logger), also flush and close the
        logger.  Idempotent, as python-can's shutdown() is."""
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if (self.owns_logger if stop_logger is None else stop_logger) and self.logger is not None:
            self.logger.stop()
            self.logger = None

    def __enter__(self) -> "Port":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Schedule:
    """Absolute-deadline schedule of cyclic messages on the caller's clock (due += cycle, so it
    never drifts).  python-can's send_periodic keeps its own wall-clock thread and sends fixed
    data; here the data are sampled at the tick and time may be simulated, so the loop owner's
    clock decides."""

    def __init__(self, codec: Codec, names: list[str], t0: float = 0.0, cycles: dict[str, float | None] | None = None):
        """cycles: a device's own cycle times where they are not its DBC's (a configured drive's)."""
        cycles = cycles or {}
        self.cycles = {n: cycles[n] if n in cycles else codec.spec(n).cycle_s for n in names}
        self.due = {n: t0 for n in names}

    def due_now(self, t: float, eps: float = 1e-9) -> list[str]:
        out = []
        for n, cyc in self.cycles.items():
            if t + eps >= self.due[n]:
                out.append(n)
                while self.due[n] <= t + eps:
                    self.due[n] += cyc
        return out

