"""Back-to-back vectors: the frames the Python firmware received and sent, tick by tick, and
their replay into the model and into the C firmware.

A vector is recorded around the firmware's bus in an embedded run (flexrig.simrun.run_embedded)
by a can.BusABC wrapper, so nothing in hal/ or the firmware knows it is watched.  A tick is the
run of receives the firmware's read() makes (the last returns nothing) and the sends its
write() makes after it."""
from __future__ import annotations

from dataclasses import dataclass, field

import can

from hal.bus import Port
from hal.codec import Codec

from .engine import CFirmware

RawFrame = tuple  # (arbitration_id, data bytes, is_extended, is_remote, is_error, is_fd)


def raw(msg: can.Message) -> RawFrame:
    return (msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame, msg.is_fd)


def message(f: RawFrame) -> can.Message:
    fid, data, ext, rtr, err, fd = f
    return can.Message(arbitration_id=fid, data=data, is_extended_id=ext, is_remote_frame=rtr, is_error_frame=err, is_fd=fd,
                       dlc=len(data), check=False)


@dataclass
class Tick:
    t: float
    period: float
    rx: list = field(default_factory=list)  # RawFrame
    tx: list = field(default_factory=list)  # (id, bytes)
    torque_sent: bool = True


@dataclass
class Vector:
    """A rig's firmware config, its ticks, and (when recorded live) the model's records."""

    name: str
    rig: object
    ticks: list[Tick]
    records: list = field(default_factory=list)  # firmware_model TickRecords of the live run


class RecordingBus(can.BusABC):
    """Wraps the firmware's bus and writes down, per tick, every frame received and sent."""

    def __init__(self, inner: can.BusABC):
        self.inner = inner
        self.ticks: list[Tick] = []
        self._sending = True  # the next receive starts a tick
        super().__init__(channel=getattr(inner, "channel_info", "recording"))

    def recv(self, timeout: float | None = None):
        if self._sending:
            self.ticks.append(Tick(0.0, 0.0))
            self._sending = False
        m = self.inner.recv(timeout)
        if m is not None:
            self.ticks[-1].rx.append(raw(m))
        return m

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._sending = True
        try:
            self.inner.send(msg, timeout)
        finally:
            if self.ticks:
                self.ticks[-1].tx.append((msg.arbitration_id, bytes(msg.data)))

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def loop_times(ticks: list[Tick], rate_hz: float) -> None:
    """t and period of each tick as firmware_model.loop.Loop computes them in lockstep."""
    period = 1.0 / rate_hz
    last = None
    for k, tk in enumerate(ticks):
        due = 0.0 + k * period
        tk.t, tk.period = due, period if last is None else due - last
        last = due


def record_embedded(name: str, rig, duration_s: float, injections: tuple = ()) -> Vector:
    """Run `flexrig sim`'s embedded job and keep the firmware's frames and records."""
    import uuid

    from flexrig.simrun import run_embedded
    from hal.lockstep_bus import LockstepBus

    channel = f"b2b-{uuid.uuid4().hex[:8]}"
    made: list[RecordingBus] = []

    def factory():
        bus = LockstepBus(channel=channel)
        if made:
            return bus
        made.append(RecordingBus(bus))  # the first bus run_embedded opens is the firmware's
        return made[0]

    run = run_embedded(rig, duration_s, bus_factory=factory, injections=injections)
    ticks = made[0].ticks[: run.loop.stats.ticks]
    loop_times(ticks, rig.run.rate_hz)
    return Vector(name, rig, ticks, list(run.firmware.records))


# ---- replay ----------------------------------------------------------------------------------
class ReplayBus(can.BusABC):
    """Hands out one tick's frames and keeps what is sent; a tick's sends fail when told to."""

    def __init__(self):
        self.queue: list[can.Message] = []
        self.sent: list[tuple[int, bytes]] = []
        self.fail = False
        self._last = None
        super().__init__(channel="replay")

    def send(self, msg, timeout=None):
        if msg is not self._last:  # Port retries the same message object: keep it once
            self.sent.append((msg.arbitration_id, bytes(msg.data)))
            self._last = msg
        if self.fail:
            raise can.CanOperationError("replayed bus failure")

    def _recv_internal(self, timeout):
        return (self.queue.pop(0) if self.queue else None), False


def words(fw) -> tuple:
    """What a firmware says in words after a tick: its latched faults' reasons and its refusal."""
    return tuple(sorted((f.name, w) for f, w in fw.fault_reasons.items())), fw.refusal


def replay_model(vec: Vector, said: list | None = None) -> tuple[list[list], list]:
    """The Python firmware (firmware_model + hal.firmware_io) on the vector's received frames
    (said: gets words() after every tick)."""
    from flexrig.simrun import make_firmware

    bus = ReplayBus()
    codec = vec.rig.codec()
    port = Port(bus, codec, codec.messages_for("FIRMWARE"), log_received=False)
    fw, hw = make_firmware(port, vec.rig)
    fw.boot()
    out = []
    for tk in vec.ticks:
        bus.queue = [message(f) for f in tk.rx]
        bus.sent, bus.fail = [], not tk.torque_sent
        cmd = fw.update(tk.t, tk.period, hw.read(tk.t, tk.period))
        hw.write(tk.t, tk.period, cmd)
        out.append(bus.sent)
        if said is not None:
            said.append(words(fw))
    bus.shutdown()
    return out, list(fw.records)


def firmware_config(rig):
    """The rig's firmware config as flexrig.simrun.make_firmware gives it (the driver's encoder step)."""
    from dataclasses import replace

    from hal.drivers import FlexrigDriver, DriverSetup

    step = FlexrigDriver(DriverSetup(), None, rig.codec()).encoder_step_rad()
    return replace(rig.firmware, limits=replace(rig.firmware.limits, encoder_step_rad=step))


def replay_c(vec: Vector, with_firmware: bool = False, said: list | None = None):
    """The C firmware (host build) on the vector's received frames: (frames per tick, records)
    (and the CFirmware, with_firmware)."""
    fw = CFirmware(firmware_config(vec.rig), vec.rig.channel_sources())
    fw.boot()
    out = []
    for tk in vec.ticks:
        fw.tick(tk.t, tk.period, [message(f) for f in tk.rx])
        out.append(fw.tx_frames())
        fw.tx_result(tk.torque_sent)
        if said is not None:
            said.append(words(fw))
    return (out, fw.records, fw) if with_firmware else (out, fw.records)


def first_difference(expected: list[list], got: list[list], ticks: list[Tick]) -> str:
    """'' if every tick's frames are byte-identical, else the first difference in one line."""
    if len(expected) != len(got):
        return f"{len(expected)} ticks in the model, {len(got)} in C"
    for k, (a, b) in enumerate(zip(expected, got)):
        if a != b:
            fmt = lambda fs: " ".join(f"{i:03x}#{d.hex()}" for i, d in fs)  # noqa: E731
            return f"tick {k} (t = {ticks[k].t:.3f} s): model sent {fmt(a)}; C sent {fmt(b)}"
    return ""


def same_records(expected: list, got: list) -> str:
    """'' if every TickRecord is equal bit for bit (NaN equal to NaN), else the first difference."""
    import math

    def same(x, y):
        if isinstance(x, tuple):
            return len(x) == len(y) and all(same(a, b) for a, b in zip(x, y))
        if isinstance(x, float) and math.isnan(x):
            return isinstance(y, float) and math.isnan(y)
        return x == y and (not isinstance(x, float) or math.copysign(1, x) == math.copysign(1, y))

    if len(expected) != len(got):
        return f"{len(expected)} records in the model, {len(got)} in C"
    for k, (a, b) in enumerate(zip(expected, got)):
        for name, x, y in zip(a._fields, a, b):
            if not same(x, y):
                return f"tick {k}: {name} is {x!r} in the model, {y!r} in C"
    return ""


def operator_frames(codec: Codec, name: str, values: dict) -> RawFrame:
    fid, data = codec.encode(name, values)
    return (fid, data, False, False, False, False)
