"""The C firmware as the host engine: `flexrig sim --engine c` and `flexrig firmware --engine c`
run the C tick inside the existing process.  CEngine stands where firmware_model's Firmware
and hal's FirmwareBus stand (the Loop's controller and hardware at once), so the loop, the
rig, the logs, the telemetry and the summaries are the same; the frames in and out are raw
bytes, and everything between them (E2E, decoding, checks, state machine, law, encoding) is C."""
from __future__ import annotations

import ctypes as C
import math
import time
from dataclasses import replace
from typing import NamedTuple

import can

from firmware_model import Command, CommandResult, Fault, FirmwareConfig, Gains, State, Status
from firmware_model.faults import explain
from firmware_model.telemetry import TickRecord
from firmware_model.zeroing import ZeroState
from hal.bus import Port
from hal.codec import Drop
from hal.drivers import DriverSetup, FlexrigDriver
from hal.samples import ChannelSource

from . import binding as B
from .build import CBuildError, host_library

RX_CAPACITY = 256  # frames one read hands to the tick (a flood of 20 a tick fits many times over)

_lib = None


def library():
    global _lib
    if _lib is None:
        _lib = B.load(host_library())
    return _lib


def available() -> str:
    """'' when the C engine can run here, else why not (one line)."""
    try:
        library()
    except (CBuildError, B.ABIError, OSError) as e:
        return str(e)
    return ""


def to_frame(msg: can.Message, out: B.Frame) -> None:
    out.id = msg.arbitration_id
    data = bytes(msg.data)[: B.FRAME_MAX_DATA]
    out.len = len(data)
    out.flags = (B.FRAME_EXTENDED if msg.is_extended_id else 0) | (B.FRAME_REMOTE if msg.is_remote_frame else 0) | \
        (B.FRAME_ERROR if msg.is_error_frame else 0) | (B.FRAME_FD if msg.is_fd else 0)
    C.memmove(out.data, data, len(data))


def from_frame(f: B.Frame) -> tuple[int, bytes]:
    return f.id, bytes(f.data[: f.len])


class CStats:
    """hal.codec.E2EStats read from the C firmware's counters (the summaries read these names)."""

    def __init__(self, lib, handle):
        self._p = lib.fw_e2e_stats(handle).contents

    received = property(lambda s: s._p.received)
    accepted = property(lambda s: s._p.accepted)
    ignored = property(lambda s: s._p.ignored)
    lost = property(lambda s: s._p.lost)

    @property
    def dropped(self) -> dict[str, int]:
        return {d.value: int(self._p.dropped[i]) for i, d in enumerate(Drop)}

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


class CFirmware:
    """The C firmware with firmware_model.Firmware's face: state, faults, gains, theta_f,
    records, status(), refusal, boot(), note_overruns().  No bus: tick() takes and returns frames."""

    def __init__(self, config: FirmwareConfig, sources: list[ChannelSource], bus_fault_ticks: int = 3):
        self.lib = lib = library()
        self.config = config
        self._channels = config.gains.channels
        self._state = C.create_string_buffer(lib.fw_abi_size(0))  # fw_t lives in Python-owned memory: the C has no heap
        self.handle = C.cast(self._state, C.c_void_p)
        lib.fw_init(self.handle, C.byref(B.make_config(config, sources, bus_fault_ticks)))
        self._rx = (B.Frame * RX_CAPACITY)()
        self._tx = (B.Frame * B.MAX_TX)()
        self._view = B.View()
        self._rec = lib.fw_last_record(self.handle).contents
        self.records: list[TickRecord] = []
        self.active: list[int] = []  # per recorded tick: bit i, channel i in service (not in TickRecord)
        self.record = True
        self._ticked = False
        self.n_tx = 0

    # ---- the tick ------------------------------------------------------------------------
    def tick(self, t: float, period: float, frames: list[can.Message]) -> int:
        """read -> update -> write in C over these frames; the frames to send are self.tx_frames()."""
        n = min(len(frames), RX_CAPACITY)
        rx = self._rx
        for i in range(n):
            to_frame(frames[i], rx[i])
        self.n_tx = self.lib.fw_tick(self.handle, t, period, rx, n, self._tx, B.MAX_TX)
        self._ticked = True
        if self.record:
            self.records.append(self.last_record)
            self.active.append(self._rec.active)
        return self.n_tx

    def tx_frames(self) -> list[tuple[int, bytes]]:
        return [from_frame(self._tx[i]) for i in range(self.n_tx)]

    def tx_result(self, torque_sent: bool) -> None:
        self.lib.fw_tx_result(self.handle, torque_sent)

    def receive(self, t: float, msg: can.Message) -> None:
        to_frame(msg, self._rx[0])
        self.lib.fw_receive(self.handle, t, self._rx[0])

    def safe_stop_frames(self) -> list[tuple[int, bytes]]:
        n = self.lib.fw_safe_stop(self.handle, self._tx, B.MAX_TX)
        return [from_frame(self._tx[i]) for i in range(n)]

    def port_updates(self, source: int) -> int:
        return self.lib.fw_port_updates(self.handle, source)

    # ---- firmware_model.Firmware's face ---------------------------------------------------
    def view(self) -> B.View:
        self.lib.fw_view(self.handle, self._view)
        return self._view

    def boot(self) -> None:
        self.lib.fw_boot(self.handle)

    def note_overruns(self, consecutive: int) -> None:
        self.lib.fw_note_overruns(self.handle, consecutive)

    @property
    def state(self) -> State:
        return State(self.view().state)

    @property
    def faults(self) -> Fault:
        return Fault(self.view().faults)

    @property
    def theta_f(self) -> float:
        return self.view().theta_f_rad

    @property
    def gains(self) -> Gains:
        v = self.view()
        chans = tuple(replace(c, kf=float(v.kf[i])) for i, c in enumerate(self._channels))
        return Gains(v.kp_nm_per_rad, v.kv_nms_per_rad, chans)

    @property
    def running_since(self) -> float | None:
        v = self.view()
        return v.running_since if v.has_running_since else None

    @property
    def law_state(self) -> "LawIntegrals":
        """The accumulators the last tick used (firmware_model.LawState's, as the observers read them)."""
        return LawIntegrals(self.status().integrals)

    @property
    def zeroing(self) -> "CZeroing":
        return CZeroing(self)

    # ---- the model's words for the C's codes (firmware_model/firmware.py says them the same way)
    def _reason(self, r: B.Reason) -> str:
        lim = self.config.limits
        if r.kind == B.WHY_NOT_FINITE:
            return "hub angle nan rad, velocity nan rad/s"  # the C's only non-finite sample: none received yet
        if r.kind == B.WHY_OUTSIDE_LIMITS:
            return (f"hub angle {r.a:.6g} rad is outside the joint limits [{lim.theta_min_rad}, {lim.theta_max_rad}] rad "
                    f"widened by theta_margin_rad {lim.theta_margin_rad} rad")
        if r.kind == B.WHY_TOO_FAST:
            return f"hub velocity {r.a:.6g} rad/s exceeds max_hub_velocity_rad_s {lim.max_hub_velocity_rad_s} rad/s"
        if r.kind == B.WHY_JUMP:
            return (f"hub angle jumped {r.a:+.6g} rad in {r.b:.6g} s (at most {r.c:.6g} rad at "
                    f"max_hub_velocity_rad_s {lim.max_hub_velocity_rad_s} rad/s)")
        return ""

    def _zreason(self, r: B.ZReason) -> str:
        """zeroing.py's words for a refused tare."""
        ch = self._channels
        k, i, x = r.kind, r.channel, r.value
        if k == B.ZWHY_MOVING:
            return f"the hub moved at {x:.4g} rad/s during zeroing (it must stay below zero_max_velocity_rad_s {self.config.zero_max_velocity_rad_s} rad/s)"
        if k == B.ZWHY_NO_SAMPLE:
            return f"channel {i} ({ch[i].kind}) had no usable sample during zeroing"
        if k == B.ZWHY_SPREAD:
            return (f"channel {i} ({ch[i].kind}) spread {x:.4g} over the zeroing window exceeds zero_max_spread_f {ch[i].zero_max_spread_f:g} "
                    f"(the arm is not still, or the sensor is noisy)")
        if k == B.ZWHY_OFFSET:
            return f"channel {i} ({ch[i].kind}) offset {x:.4g} exceeds zero_max_offset_f {ch[i].zero_max_offset_f:g} (a broken or unbalanced sensor)"
        if k == B.ZWHY_ARM_REFUSED:
            return "arming was refused"
        if k == B.ZWHY_INTERRUPTED:
            return f"zeroing was interrupted by {State(i).name}"
        if k == B.ZWHY_NO_HUB:
            return "no usable hub sample during zeroing"
        return ""

    @property
    def fault_reasons(self) -> dict[Fault, str]:
        why = self._reason(self.view().fault_reason)
        return {Fault.ENCODER_INVALID: why} if why else {}

    @property
    def refusal(self) -> str:
        v = self.view()
        if v.refusal == 1:
            return "no torque limit is set (torque_limit_nm in the rig file, or --torque-cap)"
        if v.refusal == 2:
            why = self._reason(v.refusal_reason)
            flags = Fault(v.refusal_flags)
            return "; ".join(f"{d} ({why})" if f is Fault.ENCODER_INVALID and why else d
                             for f, d in zip((f for f in Fault if f and f in flags), explain(flags)))
        if v.refusal == 3:
            return f"the driver did not become ready within driver_ready_timeout_s = {self.config.driver_ready_timeout_s} s"
        if v.refusal == 5:
            return self._zreason(v.refusal_zreason)
        if v.refusal == 4:
            lim = self.config.limits
            th = v.refusal_theta if v.refusal_theta_seen else math.nan
            return f"the hub is at {th:.4f} rad, outside the joint limits [{lim.theta_min_rad}, {lim.theta_max_rad}] rad"
        return ""

    def status(self) -> Status:
        v = self.view()
        n = len(self._channels)
        nan = math.nan
        return Status(State(v.state), Fault(v.faults | v.channel_flags), CommandResult(v.last_result),
                      v.theta_rad if v.theta_seen else nan, v.tau_nm, tuple(v.integrals[:n]), v.v_ctrl if v.out_ok else nan,
                      v.dt_margin if v.out_ok else nan, v.overruns, v.active_channels, ZeroState(v.zero_state), tuple(v.zero_offsets[:n]),
                      v.theta_f_rad)

    @property
    def last_record(self) -> TickRecord | None:
        if not self._ticked:
            return None
        r = self._rec
        n = len(self._channels)
        nan = math.nan
        theta, thetadot = (r.theta_rad, r.thetadot_rad_s) if r.joint_seen else (nan, nan)
        f = tuple(r.f[i] if r.f_seen >> i & 1 else nan for i in range(n))
        has = r.has_out
        return TickRecord(r.t_s, r.state, r.faults, theta, thetadot, f, tuple(r.integrals[:n]), r.tau_raw_nm if has else 0.0, r.tau_nm,
                          r.v_ctrl if has == 1 else nan, r.dt_margin if has == 1 else nan, r.setpoint_rad)


class LawIntegrals(NamedTuple):
    integrals: tuple[float, ...]


class CZeroing:
    """firmware_model.zeroing.Zeroing's face (what the summaries read): state, offsets, reason."""

    def __init__(self, fw: CFirmware):
        v = fw.view()
        n = len(fw._channels)
        self.state = ZeroState(v.zero_state)
        self.offsets = tuple(float(o) for o in v.zero_offsets[:n])


class _CJointPort:
    """hal.samples.LatestSample's face for the C's joint port (update count, last hub angle)."""

    def __init__(self, fw: CFirmware):
        self.fw = fw

    @property
    def updates(self) -> int:
        return self.fw.port_updates(B.SRC_COUNT)

    def get(self, signal: str, default: float = math.nan) -> float:
        v = self.fw.view()
        return v.theta_rad if signal == "EncoderAngle" and v.theta_seen else default


class _CDriver:
    """What the nodes ask of hw.driver: the safe stop (C-encoded, so the AliveCounter sequence
    goes on) and the driver's problem in words (hal's flexrig profile reads the C's port)."""

    def __init__(self, engine: "CEngine"):
        self.engine = engine
        self.name = FlexrigDriver.name
        self.feedback = FlexrigDriver.feedback
        self.joint_message = FlexrigDriver.joint_message
        self.sensors = {FlexrigDriver.joint_message: _CJointPort(engine)}
        self._profile = FlexrigDriver(DriverSetup(), None, engine.port.codec)  # its value-table words

    def __getattr__(self, name: str):
        """The rest of the profile's face (its cycle overrides, its bring-up words) is the flexrig
        profile's own: none of it depends on the frames the C has taken."""
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._profile, name)

    def safe_stop(self, port: Port, t: float | None) -> None:
        for fid, data in self.engine.fw.safe_stop_frames():
            port.send_raw(fid, data, t)

    def problem(self, t: float) -> str:
        """FlexrigDriver.problem's words, from the C's joint port."""
        if self.engine.fw.port_updates(B.SRC_COUNT) == 0:
            return "no MotorFeedback from the hub driver"
        st = self.engine.fw.view().driver_status
        if st in self._profile.healthy:
            return ""
        names = self._profile.status_names
        return f"hub driver reports {names[st]}" if st in names else f"hub driver reports DriverStatus {st}, which its DBC does not define"


class CEngine(CFirmware):
    """Loop controller and hardware in one: read() takes the raw frames from the port, update()
    runs the C tick, write() hands its frames to the bus and tells the C whether the torque
    frame went out (the bus-error policy is the C's)."""

    def __init__(self, port: Port, config: FirmwareConfig, sources: list[ChannelSource], bus_fault_ticks: int = 3):
        super().__init__(config, sources, bus_fault_ticks)
        self.fw = self
        self.port = port
        self.channels = sources
        self.driver = _CDriver(self)
        self.pace_timeout_s: float | None = None  # cross-process lockstep: read() waits this long for fresh sensor frames
        port.rx.stats = CStats(self.lib, self.handle)  # the summaries' frame counts are the C's

    def _drain(self, t: float | None) -> list[can.Message]:
        """Every pending frame as it came off the bus (Port.poll's receive and logging policy,
        without its decoding: the C decodes), logged as hal.bus.Port.poll logs received frames."""
        port = self.port
        log = port.logger if port.log_received and port._notifier is None else None
        out = []
        while port._pending:  # a frame Port.wait() took while pacing (hal.bus.Port.poll takes it first too)
            out.append(port._pending.pop(0))
        while True:
            m = port._recv_one(0.0)
            if m is None:
                break
            out.append(m)
        if log is not None:
            for m in out:
                if t is not None:
                    m.timestamp = t
                log.on_message_received(m)
        return out

    def read(self, t: float, period: float):
        """The C's read phase on every frame off the bus: E2E, decoding, requests, inputs (in
        cross-process lockstep, after waiting for the tick's sensor frames, as FirmwareBus.read)."""
        if self.pace_timeout_s is not None:
            self.wait_fresh(t, self.pace_timeout_s)
        frames = self._drain(t)
        rx = self._rx
        n = min(len(frames), RX_CAPACITY)
        for i in range(n):
            to_frame(frames[i], rx[i])
        self.lib.fw_read(self.handle, t, rx, n)
        return None

    def update(self, t: float, period: float, _inputs=None) -> Command:
        """The C tick on what read() took (no further frames): checks, state, law, encoding."""
        self.n_tx = self.lib.fw_tick(self.handle, t, period, self._rx, 0, self._tx, B.MAX_TX)
        self._ticked = True
        if self.record:
            self.records.append(self.last_record)
            self.active.append(self._rec.active)
        r = self._rec  # the tick's record, in the C's memory: no further call
        return Command(r.tau_nm, State(r.state), Fault(r.faults))

    def write(self, t: float, period: float, cmd: Command) -> None:
        port = self.port
        for i in range(self.n_tx):
            fid, data = from_frame(self._tx[i])
            ok = port.send_raw(fid, data, t)
            if i == 0:
                self.tx_result(ok)

    def wait_fresh(self, t: float, timeout_s: float) -> bool:
        """Cross-process lockstep pacing (FirmwareBus.wait_fresh): take frames into the C until
        every sensor the loop needs has a new sample, or timeout_s of wall time pass."""
        need = [B.SRC_COUNT] + sorted({B.SOURCES[(c.message, c.signal)] if c.message == "TipAccel" else B.SRC_STRAIN0 for c in self.channels})
        before = {s: self.port_updates(s) for s in need}
        deadline = time.monotonic() + timeout_s
        while True:
            for m in self._drain(t):
                self.receive(t, m)
            if all(self.port_updates(s) > before[s] for s in need):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.port.wait(min(remaining, 0.05))


def make_c_firmware(port: Port, rig, config: FirmwareConfig | None = None) -> tuple[CEngine, CEngine]:
    """(controller, hardware) for the Loop, as simrun.make_firmware returns for the Python engine
    (config: the rig's firmware config with the driver's encoder step, as make_firmware makes it)."""
    if rig.driver.profile != "flexrig":
        raise CBuildError(f"--engine c runs the flexrig driver profile only (this rig's driver is {rig.driver.profile})")
    eng = CEngine(port, config or rig.firmware, rig.channel_sources())
    return eng, eng
