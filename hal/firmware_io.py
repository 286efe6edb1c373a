"""The firmware's hardware role on a CAN bus: read() decodes sensor and operator frames into
plain Inputs and Requests; write() sends the torque every tick and the status on its DBC cycle.
The joint feedback and the torque go through a driver profile (hal/drivers)."""
from __future__ import annotations

import math
import time
from typing import Callable

from firmware_model import Command, CommandResult, Inputs, Request, Status
from firmware_model.experiment import ExperimentSpec

from .bus import Port, Schedule
from .drivers import DriverProfile, DriverSetup, FlexrigDriver
from .samples import ChannelSource, LatestSample

STATUS_MESSAGES = ["FwStatus", "FwSetpoint", "FwTelemetry", "FwAccum", "FwZero"]  # a tick's FwTelemetry comes last but FwAccum (and the slow FwZero): the live view takes a row on it


class FirmwareBus:
    def __init__(self, port: Port, channels: list[ChannelSource], handle: Callable[[Request], CommandResult],
                 status: Callable[[], Status], bus_fault_ticks: int = 3, driver: DriverProfile | None = None):
        self.port = port
        self.channels = channels
        self.handle = handle
        self.status = status
        self.driver = driver or FlexrigDriver(DriverSetup(), None, port.codec)
        self.sensors: dict[str, LatestSample] = {n: LatestSample() for n in ("StrainSample", "TipAccel")}
        self.schedule = Schedule(port.codec, STATUS_MESSAGES)
        codec = port.codec
        self._committed_kf = [sig for m, sig in codec.numbered("Kf", "GainConfig")]  # the commit carries these channels' gains
        self._staged_signals = [sig for m, sig in codec.numbered("Kf", "GainConfigKf")]  # the staging message, the rest
        self._staged_kf: tuple[float, ...] = (math.nan,) * len(self._staged_signals)
        self.slots = {m: [sig for _, sig in codec.numbered(p, m)] for m, p in (("FwAccum", "Accum"), ("FwZero", "ZeroOffset"))}
        # OperatorCommand.Request's value table: code -> request kind ('none' is a no-op: an echo ping)
        choices = port.codec.spec("OperatorCommand").message.get_signal_by_name("Request").choices
        self.request_kinds = {int(k): str(v).lower() for k, v in choices.items()}
        self.experiment_kinds = experiment_kinds(codec)
        self.op_counter_echo = 0
        self.bus_fault_ticks = bus_fault_ticks  # this many ticks in a row with the command unsent -> bus fault
        self.failed_ticks = 0
        self.pace_timeout_s: float | None = None  # lockstep across processes: read() waits this long (wall) for fresh sensor frames

    # ---- read ----------------------------------------------------------------------------
    def _ingest(self, t: float) -> None:
        for name, values in self.port.poll(t):
            if name in self.sensors:
                self.sensors[name].put(values, t)
            elif not self.driver.ingest(name, values, t):
                self._operator(name, values, t)

    def wait_fresh(self, t: float, timeout_s: float) -> bool:
        """Lockstep pacing across processes: take frames until every sensor the loop needs has
        a new sample (True) or timeout_s of wall time pass (False: the inputs will be stale)."""
        ports = {self.driver.joint_message: self.driver.sensors[self.driver.joint_message]}
        ports.update({c.message: self.sensors[c.message] for c in self.channels})
        before = {n: p.updates for n, p in ports.items()}
        deadline = time.monotonic() + timeout_s
        while True:
            self._ingest(t)
            if all(p.updates > before[n] for n, p in ports.items()):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.port.wait(min(remaining, 0.05))

    def read(self, t: float, period: float) -> Inputs:
        if self.pace_timeout_s is not None:  # lockstep across processes: the tick's sensor frames first
            self.wait_fresh(t, self.pace_timeout_s)
        self._ingest(t)
        j = self.driver.joint(t)
        f, ages, valid = [], [], []
        for ch in self.channels:
            s = self.sensors[ch.message]
            v = s.values
            f.append(float(v.get(ch.signal, math.nan)) * ch.scale)
            ages.append(t - s.seen_t)
            valid.append(ch.status_signal is None or v.get(ch.status_signal, 0) == 0)
        return Inputs(j.theta_rad, j.thetadot_rad_s, j.age_s, tuple(f), tuple(ages), j.fault, tuple(valid),
                      self.failed_ticks >= self.bus_fault_ticks, j.ready)

    def _operator(self, name: str, v: dict, t: float) -> None:
        if name == "EStop":
            if v.get("EStopActive"):
                self.handle(Request("estop"))
        elif name == "OperatorCommand":
            self.op_counter_echo = int(v["AliveCounter"])
            kind = self.request_kinds.get(int(v["Request"]), "undefined")  # a code the DBC does not define: rejected
            if kind != "none":
                res = self.handle(Request(kind, value=float(v["Setpoint"])))
                if kind == "reset" and res is CommandResult.ACCEPTED:
                    self.driver.clear_errors(self.port, t)
        elif name == EXPERIMENT_MESSAGE:
            self.handle(Request("experiment", experiment=experiment_spec(self.experiment_kinds, v)))
        elif name == "GainConfigKf":
            self._staged_kf = tuple(float(v[sig]) for sig in self._staged_signals)
        elif name == "GainConfig":
            n = len(self.channels)
            carried = tuple(float(v[sig]) for sig in self._committed_kf) + self._staged_kf
            # a gain for a channel the rig has not fitted is a wrong request, never silently dropped:
            # the whole set then goes to the firmware, which rejects it for its length
            kf = carried if any(k == k and k != 0.0 for k in carried[n:]) else carried[:n]
            self.handle(Request("gains", kp=float(v["Kp"]), kv=float(v["Kv"]), kf=kf))

    # ---- write ---------------------------------------------------------------------------
    def write(self, t: float, period: float, cmd: Command) -> None:
        ok = self.driver.write(self.port, t, cmd.torque_nm, cmd.state)
        self.failed_ticks = 0 if ok else self.failed_ticks + 1
        due = self.schedule.due_now(t)
        if due:
            st = self.status()
            for name in due:
                values = status_values(name, st, self.slots)
                if name == "FwTelemetry":
                    values["OpCounterEcho"] = self.op_counter_echo
                self.port.send(name, values, t, mark_out_of_range=True)


def status_values(name: str, st: Status, slots: dict[str, list[str]]) -> dict[str, float]:
    """The status frame's signals.  A value that does not exist (NaN: a channel not fitted, no
    law this tick) or does not fit goes out as the signal's NOT_AVAILABLE / OUT_OF_RANGE entry
    (Port.send with mark_out_of_range).  slots: each per-channel message's signals (the DBC's)."""
    if name == "FwStatus":
        return {"FwState": int(st.state), "FaultFlags": int(st.faults), "ConfigResult": int(st.last_result),
                "ActiveChannels": st.active_channels, "OverrunCount": min(st.overruns, 255), "HubAngleFw": st.theta_rad}
    if name == "FwTelemetry":
        return {"TorqueFw": st.tau_nm, "LyapunovCtrl": st.v_ctrl, "DtMargin": st.dt_margin}
    if name == "FwSetpoint":
        return {"SetpointFw": st.setpoint_rad}
    if name == "FwZero":
        return {"ZeroState": int(st.zero_state), **per_channel(slots[name], st.zero_offsets)}
    return per_channel(slots[name], st.integrals)


def per_channel(signals: list[str], values: tuple[float, ...]) -> dict[str, float]:
    """values[i] into signals[i], NaN (not available) where the rig has no channel i."""
    return {sig: values[i] if i < len(values) else math.nan for i, sig in enumerate(signals)}


# ---- experiments (issue 18) -----------------------------------------------------------------
EXPERIMENT_MESSAGE = "ExperimentRequest"
# ExperimentSpec field -> ExperimentRequest signal (the kind is the Experiment signal's value table)
EXPERIMENT_SIGNALS = {"amplitude": "Amplitude", "torque_envelope_nm": "TorqueEnvelope", "angle_envelope_rad": "AngleEnvelope",
                      "duration_s": "Duration", "f_low_hz": "FreqLow", "f_high_hz": "FreqHigh"}


def experiment_kinds(codec) -> dict[int, str]:
    """ExperimentRequest.Experiment's value table: code -> kind ('none' is no experiment)."""
    sig = codec.spec(EXPERIMENT_MESSAGE).message.get_signal_by_name("Experiment")
    return {int(k): str(v).lower() for k, v in sig.choices.items()}


def experiment_spec(kinds: dict[int, str], v: dict) -> ExperimentSpec | None:
    """The decoded frame as a spec (None: a code that names no experiment; the firmware refuses it)."""
    kind = kinds.get(int(v["Experiment"]), "none")
    if kind == "none":
        return None
    return ExperimentSpec(kind, **{field: float(v[sig]) for field, sig in EXPERIMENT_SIGNALS.items()})


def experiment_values(codec, spec: ExperimentSpec) -> dict[str, float]:
    """The frame's signals for a spec (the operator's side; encode refuses what does not fit)."""
    code = next(k for k, name in experiment_kinds(codec).items() if name == spec.kind)
    return {"Experiment": code, **{sig: getattr(spec, field) for field, sig in EXPERIMENT_SIGNALS.items()}}
