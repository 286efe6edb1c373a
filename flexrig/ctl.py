"""`flexrig ctl`: the operator host.  Requests use a handshake: read the firmware's
OpCounterEcho, send OperatorCommand with echo + 1, wait until the echo shows it, then report
the firmware's ConfigResult and state."""
from __future__ import annotations

import time
from dataclasses import replace

import can

from firmware_model import Channel, Gains, Limits
from firmware_model.errors import NoAnswer
from hal.bus import Port
from hal.codec import Codec

from .errors import UsageError

STATUS = ("FwStatus", "FwSetpoint", "FwTelemetry", "FwAccum", "FwZero")


def request_code(codec: Codec, kind: str) -> int:
    """OperatorCommand.Request's code for a request kind, from the DBC's value table."""
    choices = codec.spec("OperatorCommand").message.get_signal_by_name("Request").choices
    return next(int(k) for k, v in choices.items() if str(v).lower() == kind)


class CtlTimeout(NoAnswer):
    pass


def check_gains(codec: Codec, kp: float, kv: float, kf: list[float], channels: tuple[Channel, ...] | None = None) -> None:
    """Refuse gains the firmware would reject or the frames cannot carry, before anything is sent:
    the firmware's own rule (Firmware.handle builds a Gains of its channels with these kf; without
    the rig file the channels' kinds are unknown, and kf's rule does not depend on them), then
    each value against its signal's DBC range (hal.codec.SignalRangeError)."""
    slots = codec.numbered("Kf")
    if len(kf) > len(slots):
        raise UsageError(f"the CAN frames carry at most {len(slots)} channel gains ({', '.join('.'.join(x) for x in slots)}); --kf given {len(kf)} times")
    if channels is not None and len(kf) != len(channels):
        raise UsageError(f"the rig file's firmware has {len(channels)} channel(s) ({', '.join(f'{c.kind} at {c.location_m:g} m' for c in channels) or 'none'}); "
                         f"--kf given {len(kf)} time(s): give one per channel")
    base = channels if channels is not None else tuple(Channel() for _ in kf)
    Gains(kp, kv, tuple(replace(c, kf=k) for c, k in zip(base, kf)))
    for (message, signal), v in [(("GainConfig", "Kp"), kp), (("GainConfig", "Kv"), kv), *zip(slots, kf)]:
        codec.check_range(message, signal, v)


def check_setpoint(codec: Codec, theta_f: float, limits: Limits | None = None) -> None:
    """The firmware's setpoint rule (inside the joint limits, when the rig file gives them), then
    the DBC range of OperatorCommand.Setpoint."""
    if limits is not None:
        limits.check_setpoint(theta_f)
    codec.check_range("OperatorCommand", "Setpoint", theta_f)


class Operator:
    def __init__(self, bus: can.BusABC, codec: Codec | None = None):
        self.codec = codec or Codec()
        self.port = Port(bus, self.codec, self.codec.messages_for("OPERATOR"))
        self.latest: dict[str, dict] = {}

    def _pump(self, until, timeout_s: float) -> dict[str, dict]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for name, v in self.port.poll():
                self.latest[name] = v
                if until(name, v):
                    return self.latest
            self.port.wait(min(0.05, max(0.0, deadline - time.monotonic())))
        raise CtlTimeout(f"no answer from the firmware within {timeout_s} s (is `flexrig firmware` running on this bus?)")

    def status(self, timeout_s: float = 2.0) -> dict[str, dict]:
        seen: set[str] = set()
        return self._pump(lambda n, v: seen.add(n) or seen >= set(STATUS), timeout_s)

    def request(self, kind: str, value: float = 0.0, timeout_s: float = 2.0) -> dict[str, dict]:
        echo = int(self._pump(lambda n, v: n == "FwTelemetry", timeout_s)["FwTelemetry"]["OpCounterEcho"])
        counter = (echo + 1) & 0xF
        self.codec.set_counter("OperatorCommand", counter)
        self.port.send("OperatorCommand", {"Request": request_code(self.codec, kind), "Setpoint": value})
        self.latest.pop("FwStatus", None)
        self._pump(lambda n, v: n == "FwTelemetry" and int(v["OpCounterEcho"]) == counter and "FwStatus" in self.latest, timeout_s)
        # The FwStatus of the same batch (sent just before this FwTelemetry) carries the answer.
        return self.status(timeout_s)

    def gains(self, kp: float, kv: float, kf: list[float], timeout_s: float = 2.0) -> dict[str, dict]:
        """Stage kf1, kf2 (GainConfigKf), commit kp, kv, kf0 (GainConfig); the firmware takes the
        gains whole or not at all.  GainConfig has no counter echo, so the answer is the
        ConfigResult of the second FwStatus after the commit (one status cycle to act on it).
        Each frame goes twice with successive counters: a new ctl process starts its counters
        afresh, so the first may repeat the last one the firmware saw (dropped as a repeat);
        the second then passes, and taking the same gains twice changes nothing."""
        self._pump(lambda n, v: n == "FwStatus", timeout_s)  # the firmware is there
        by_message: dict[str, dict[str, float]] = {"GainConfig": {"Kp": kp, "Kv": kv}}
        for i, (message, signal) in enumerate(self.codec.numbered("Kf")):  # each channel's gain where the DBC puts it (0: no channel)
            by_message.setdefault(message, {})[signal] = kf[i] if i < len(kf) else 0.0
        commit = by_message.pop("GainConfig")
        for name, values in by_message.items():  # the staged ones first, then the commit
            for _ in range(2):
                self.port.send(name, values)
        for _ in range(2):
            self.port.send("GainConfig", commit)
        seen = [0]
        self._pump(lambda n, v: n == "FwStatus" and (seen.__setitem__(0, seen[0] + 1) or seen[0] >= 2), timeout_s)
        return self.status(timeout_s)

    def estop(self, timeout_s: float = 2.0) -> dict[str, dict]:
        """Three frames with successive counters (at least two pass a receiver's repeat check),
        then wait until the firmware reports ESTOP."""
        for _ in range(3):
            self.port.send("EStop", {"EStopActive": 1})
        estop = next(k for k, v in self.codec.db.get_message_by_name("FwStatus").get_signal_by_name("FwState").choices.items() if str(v) == "ESTOP")
        try:
            self._pump(lambda n, v: n == "FwStatus" and int(v["FwState"]) == estop, timeout_s)
        except CtlTimeout:
            raise CtlTimeout(f"the firmware did not confirm the E-stop within {timeout_s} s") from None
        return self.status(timeout_s)

    def zero(self, timeout_s: float = 2.0) -> dict[str, dict]:
        """Ask for a tare (IDLE only); when it is accepted, wait for FwZero to leave ZEROING and
        report its outcome (ZEROED with the offsets, or REFUSED_* and why).  The FwZero of the
        answer's status was sent after the request was taken (status() hears every status
        message afresh after the echo), so it already shows the window running, or its end."""
        latest = self.request("zero", 0.0, timeout_s)
        if self.describe_result(latest) != "ACCEPTED":
            return latest
        state = self.codec.spec("FwZero").message.get_signal_by_name("ZeroState")
        zeroing = next(k for k, v in state.choices.items() if str(v) == "ZEROING")
        if int(latest["FwZero"]["ZeroState"]) != zeroing:
            return latest
        try:
            self._pump(lambda n, v: n == "FwZero" and int(v["ZeroState"]) != zeroing, timeout_s)
        except CtlTimeout:
            raise CtlTimeout(f"the firmware did not finish zeroing within {timeout_s} s") from None
        return self.status(timeout_s)

    def experiment(self, spec, timeout_s: float = 2.0) -> dict[str, dict]:
        """Ask for an identification experiment (IDLE only; firmware_model/experiment.py) and
        report the answer.  ExperimentRequest has no counter echo and must not be repeated (a
        second copy would reach the firmware in ARMED): it goes once; if the status after it
        shows the firmware neither live nor answering with a refusal, that frame met the last
        counter the firmware saw (a fresh ctl process starts at 0) and was dropped as a repeat,
        so it goes once more with the next counter."""
        from hal.firmware_io import EXPERIMENT_MESSAGE, experiment_values

        values = experiment_values(self.codec, spec)
        for _ in range(2):
            self._pump(lambda n, v: n == "FwStatus", timeout_s)
            self.port.send(EXPERIMENT_MESSAGE, values)
            seen = [0]
            self._pump(lambda n, v: n == "FwStatus" and (seen.__setitem__(0, seen[0] + 1) or seen[0] >= 2), timeout_s)
            st = status_fields(self.codec, self.latest)
            if st.get("FwState") in ("ARMED", "RUNNING") or st.get("ConfigResult") != "ACCEPTED":
                break
        return self.status(timeout_s)

    def describe_result(self, latest: dict[str, dict]) -> str:
        return status_fields(self.codec, latest).get("ConfigResult", "")

    def close(self) -> None:
        self.port.close()

    def __enter__(self) -> "Operator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def status_fields(codec: Codec, latest: dict[str, dict]) -> dict:
    """Status frames as a flat dict with the DBC's value-table names."""
    out: dict = {}
    for name in STATUS:
        if name not in latest:
            continue
        msg = codec.db.get_message_by_name(name)
        for sig, v in latest[name].items():
            if sig in ("CRC", "AliveCounter"):
                continue
            s = msg.get_signal_by_name(sig)
            if s.choices and sig != "FaultFlags":
                raw = s.conversion.scaled_to_raw(v)  # the value table is of raw values (scaled ones such as V have markers)
                v = str(s.choices[raw]) if raw in s.choices else v
            out[sig] = v
    flags = int(latest.get("FwStatus", {}).get("FaultFlags", 0))
    out["Faults"] = [str(n) for b, n in codec.db.get_message_by_name("FwStatus").get_signal_by_name("FaultFlags").choices.items() if b and flags & b]
    return out
