"""ODrive's CAN Simple protocol, for one axis at a node ID, firmware 0.5.x or 0.6.x.

Arbitration ID = node_id << 5 | cmd_id.  Every layout, name and number comes from the version's
DBC (dbc/odrive_cansimple_0.5.dbc or _0.6.dbc, written message for message from the DBCs ODrive
publishes); state and error names come from its value tables.  No E2E: the protocol has none, so
freshness comes from the cyclic messages' ages, each against its own cycle (measured once a few
frames have come, else as configured on the drive, else the factory rate).

- arming: Set_Limits (the rig file's velocity limit, and the current limit = torque limit / gear
  ratio / torque constant), Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH),
  Set_Axis_State(CLOSED_LOOP_CONTROL); the firmware waits for the Heartbeat to show
  CLOSED_LOOP_CONTROL (driver_ready) before any torque;
- every tick: Set_Input_Torque (motor side), which also feeds the drive's watchdog (0.5.6
  can_simple.cpp do_command: every frame addressed to the axis calls watchdog_feed());
- while RUNNING: the torque check.  The drive's current (Get_Iq.Iq_Measured, cyclic at
  axis0.config.can.iq_(msg_)rate_ms) times the torque constant is the torque the drive makes; one
  farther than torque_tolerance_nm from every recent command for torque_tolerance_s is a driver
  fault, "torque not achieved" (in torque mode the 0.5.x/0.6.x controller clamps torque to
  (vel_limit - vel) vel_gain when enable_torque_mode_vel_limit is on, 0.5.6 controller.cpp
  limitVel(); a lower current limit, a wrong control mode or torque constant do the same);
- leaving RUNNING for any reason: zero torque and Set_Axis_State(IDLE); an E-stop also sends
  Estop; an accepted operator reset sends Clear_Errors.

A Heartbeat value outside its DBC value table (an Axis_State or Procedure_Result this firmware
does not have) is a driver fault, not a healthy driver."""
from __future__ import annotations

from collections import deque

from dbc import DBC_DIR
from firmware_model import State

from ..bus import Port
from ..codec import Codec
from .base import DriverProfile, DriverSetup, DriverSetupError, JointReading
from .odrive_config import FIRMWARE_VERSIONS, ODriveConfig, odrivetool_line

DBC_FILES = {v: DBC_DIR / f"odrive_cansimple_{v}.dbc" for v in FIRMWARE_VERSIONS}
STALE_CYCLES = 3  # a cyclic message older than this many of its cycles (plus a tick) is stale
SLOW_FACTOR = 3.0  # an encoder estimate slower than every 3 ticks on average is a drive set too slow (factory: 10 ms)
IQ_RATE_MS = 10  # advised Get_Iq cycle: five samples within the default torque_tolerance_s
WATCHDOG_TICKS = 20  # advised drive watchdog: 20 missed commands (well past scheduling jitter)
MEASURE_FRAMES = 32  # a message's cycle is the mean over its last 32 arrivals (real-time jitter and bursts average out)


def choices(codec: Codec, message: str, signal: str) -> dict[int, str]:
    """The signal's DBC value table as {value: name}."""
    sig = codec.spec(message).message.get_signal_by_name(signal)
    return {int(k): str(v) for k, v in (sig.choices or {}).items()}


def choice(codec: Codec, message: str, signal: str, name: str) -> int:
    """The value of a named entry of the signal's DBC value table."""
    for k, v in choices(codec, message, signal).items():
        if v == name:
            return k
    raise KeyError(f"{message}.{signal} has no value named {name}")


def flag_names(table: dict[int, str], bits: int) -> str:
    """'A|B' for the set bits named in a flag table; unnamed bits as hex."""
    named = [n for b, n in table.items() if b and bits & b == b]
    rest = bits & ~sum(b for b, n in table.items() if b and bits & b == b)
    return "|".join(named + ([f"{rest:#x}"] if rest else [])) or table.get(0, "NONE")


def _is_flags(table: dict[int, str]) -> bool:
    return table.get(0) == "NONE"


class ODriveDriver(DriverProfile):
    name = "odrive"
    feedback = ("Heartbeat", "Get_Encoder_Estimates", "Get_Iq")
    joint_message = "Get_Encoder_Estimates"
    command_message = "Set_Input_Torque"
    replaces = ("TorqueCommand", "MotorFeedback")
    device_node = "ODRIVE"
    torque_signal = ("Set_Input_Torque", "Input_Torque")

    def __init__(self, setup: DriverSetup, torque_limit_nm: float | None, codec: Codec):
        super().__init__(setup, torque_limit_nm, codec)
        self.config: ODriveConfig = setup.drive_config or ODriveConfig(setup.firmware)
        c = codec
        self.idle = choice(c, "Set_Axis_State", "Axis_Requested_State", "IDLE")
        self.closed_loop = choice(c, "Set_Axis_State", "Axis_Requested_State", "CLOSED_LOOP_CONTROL")
        self.torque_control = choice(c, "Set_Controller_Mode", "Control_Mode", "TORQUE_CONTROL")
        self.passthrough = choice(c, "Set_Controller_Mode", "Input_Mode", "PASSTHROUGH")
        hb = c.spec("Heartbeat").message
        self.errors = choices(c, "Heartbeat", "Axis_Error")
        self.states = choices(c, "Heartbeat", "Axis_State")
        # every enumerated status of the Heartbeat: a value outside its table is a fault
        self.enums = {s.name: choices(c, "Heartbeat", s.name) for s in hb.signals if s.choices and not _is_flags(choices(c, "Heartbeat", s.name))}
        self.error_flags = tuple(s.name for s in hb.signals if s.name.endswith("_Error_Flag"))  # 0.5.x: motor, encoder, controller
        self.arrivals = {n: deque(maxlen=MEASURE_FRAMES) for n in self.feedback}
        self._engaged = False  # closed loop requested and not yet released
        self._estop_sent = False
        self._commands: deque = deque(maxlen=4)  # recent hub torque commands while RUNNING
        self._iq_checked = 0
        self._short_since: float | None = None
        self.torque_fault = ""  # latched until Clear_Errors or the next arming

    # ---- setup -------------------------------------------------------------------------------
    @staticmethod
    def dbc(setup: DriverSetup) -> tuple:
        n = setup.node_id
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 0x3E:
            raise DriverSetupError(f"ODrive node_id must be an integer in [0, 62] (63 is the unaddressed broadcast), got {n!r}")
        if setup.firmware not in DBC_FILES:
            raise DriverSetupError(f"ODrive firmware must be one of {', '.join(map(repr, DBC_FILES))}, got {setup.firmware!r}")
        return ((DBC_FILES[setup.firmware], n << 5),)

    @classmethod
    def check(cls, setup: DriverSetup, codec: Codec) -> None:
        n = setup.node_id
        for m in codec.db.messages:
            if not codec.spec(m.name).e2e or m.name in cls.replaces:  # the ODrive's own, or not on an ODrive bus
                continue
            if m.frame_id >> 5 == n:
                raise DriverSetupError(
                    f"ODrive node_id {n} owns IDs {n << 5:#05x}-{(n << 5) | 0x1F:#05x}, but flexrig's {m.name} is at {m.frame_id:#05x} "
                    f"(the ODrive would read it as command {m.frame_id & 0x1F:#04x}); choose another node_id, e.g. 3")

    @classmethod
    def check_setup(cls, setup: DriverSetup) -> None:
        """What the profile needs from the rig file to arm (checked when the rig file loads)."""
        n = setup.node_id
        if setup.mounting.torque_constant_nm_per_a is None:
            raise DriverSetupError("the odrive driver needs [mounting].torque_constant_nm_per_a (N m/A): Set_Limits carries a current "
                                   "limit and the torque check reads the drive's current")
        v = setup.velocity_limit_turns_s
        if v is None:
            raise DriverSetupError("the odrive driver needs [driver].velocity_limit_turns_s (motor turns/s): Set_Limits carries it "
                                   "(the drive faults beyond vel_limit_tolerance times it)")
        cfg = setup.drive_config
        if cfg is not None and cfg.is_declared("node_id") and cfg.get("node_id") != n:
            raise DriverSetupError(f"[driver.odrive_config] sets {cfg.path('node_id')} = {cfg.get('node_id')} but [driver].node_id is {n}")

    def cycle_overrides(self) -> dict[str, float | None]:
        c = self.config
        return {"Heartbeat": c.rate_s("heartbeat_rate_ms"), "Get_Encoder_Estimates": c.rate_s("encoder_rate_ms"), "Get_Iq": c.rate_s("iq_rate_ms")}

    def expected_cycles(self) -> dict[str, float | None]:
        """What the firmware needs: the encoder every tick, the others as configured."""
        return {**self.cycle_overrides(), "Get_Encoder_Estimates": self.setup.loop_period_s}

    # ---- feedback ----------------------------------------------------------------------------
    def ingest(self, name: str, values: dict, t: float) -> bool:
        if not super().ingest(name, values, t):
            return False
        self.arrivals[name].append(t)
        return True

    def measured_cycle_s(self, name: str) -> float | None:
        a = self.arrivals[name]
        return (a[-1] - a[0]) / (len(a) - 1) if len(a) >= 4 and a[-1] > a[0] else None

    def _cycle_s(self, name: str, configured: float | None) -> float:
        measured = self.measured_cycle_s(name)
        return measured if measured is not None else (configured or self.setup.loop_period_s)

    def _stale(self, name: str, configured: float | None, t: float) -> bool:
        return self.sensors[name].age(t) > STALE_CYCLES * self._cycle_s(name, configured) + self.setup.loop_period_s + 1e-9

    def joint(self, t: float) -> JointReading:
        enc, hb = self.sensors["Get_Encoder_Estimates"], self.sensors["Heartbeat"]
        m = self.mounting
        problem = self.problem(t)
        ready = not problem and int(hb.get("Axis_State", 0)) == self.closed_loop
        return JointReading(m.hub_angle_rad(enc.get("Pos_Estimate")), m.hub_velocity_rad_s(enc.get("Vel_Estimate")), enc.age(t),
                            fault=bool(problem), ready=ready)

    def problem(self, t: float) -> str:
        """What keeps the drive from running now ('' if nothing).  The healthy path builds no text."""
        hb, enc, iq = self.sensors["Heartbeat"], self.sensors["Get_Encoder_Estimates"], self.sensors["Get_Iq"]
        n, c = self.setup.node_id, self.config
        if not hb.updates:
            return (f"no Heartbeat from ODrive node {n} (ID {self.codec.spec('Heartbeat').frame_id:#05x}): check can.config.baud_rate, "
                    f"{c.path('node_id')} (from 0.6.9 a drive whose node ID is unset sends none) and {c.path('heartbeat_rate_ms')}")
        if self._stale("Heartbeat", c.rate_s("heartbeat_rate_ms"), t):
            return f"ODrive node {n}: Heartbeat is {hb.age(t):.3f} s old (it comes every {self._cycle_s('Heartbeat', c.rate_s('heartbeat_rate_ms')):.3f} s)"
        for sig, table in self.enums.items():
            v = int(hb.get(sig, 0))
            if v not in table:
                return f"ODrive node {n}: Heartbeat {sig} {v} is not in firmware {c.firmware}'s value table ({DBC_FILES[c.firmware].name}): unknown status"
        err = int(hb.get("Axis_Error", 0))
        flags = [f for f in self.error_flags if hb.get(f, 0)]
        if err or flags:
            what = flag_names(self.errors, err) if err else ""
            what += "".join(f" {f.removesuffix('_Flag').lower().replace('_', ' ')} flag (Get_{f.removesuffix('_Flag')} says which)" for f in flags)
            return f"ODrive node {n} reports {what.strip()} (Axis_Error {err:#010x}); `flexrig ctl reset` sends Clear_Errors"
        if not enc.updates:
            return f"no Get_Encoder_Estimates from ODrive node {n} (set {c.path('encoder_rate_ms')})"
        cyc = self.measured_cycle_s("Get_Encoder_Estimates")  # (its age is the firmware's: ENCODER_STALE)
        if cyc is not None and cyc > SLOW_FACTOR * self.setup.loop_period_s:
            return (f"ODrive node {n} sends Get_Encoder_Estimates every {cyc * 1e3:.1f} ms; the loop needs one every "
                    f"{self.setup.loop_period_s * 1e3:g} ms ({c.path('encoder_rate_ms')} = {self._tick_ms()})")
        if not iq.updates:
            return f"no Get_Iq from ODrive node {n}: the torque check needs it ({c.path('iq_rate_ms')} = {IQ_RATE_MS})"
        if self._stale("Get_Iq", c.rate_s("iq_rate_ms"), t):
            return f"ODrive node {n}: Get_Iq is {iq.age(t):.3f} s old"
        if not c.get("enable_watchdog"):
            return (f"the ODrive's watchdog is off (the rig file's [driver.odrive_config] does not set {c.path('enable_watchdog')} = true): "
                    "a drive without it keeps the last torque when the firmware stops")
        return self.torque_fault

    def _tick_ms(self) -> int:
        return max(1, int(round(self.setup.loop_period_s * 1e3)))

    # ---- commands ----------------------------------------------------------------------------
    def write(self, port: Port, t: float, torque_nm: float, state: State) -> bool:
        live = state in (State.ARMED, State.RUNNING)
        if live and not self._engaged:
            self._engage(port, t)
        elif not live and self._engaged:
            self._release(port, t)
        if state is State.ESTOP and not self._estop_sent:
            port.send("Estop", {}, t)
            self._estop_sent = True
        elif state is not State.ESTOP:
            self._estop_sent = False
        running = state is State.RUNNING
        if running:
            self._check_torque(t)
            self._commands.append(torque_nm)
        elif self._commands:
            self._commands.clear()
            self._short_since = None
        tau = self.mounting.motor_torque_nm(torque_nm) if running else 0.0
        return port.send("Set_Input_Torque", {"Input_Torque": tau}, t)

    def _check_torque(self, t: float) -> None:
        """Compare the drive's current (times the torque constant) with the recent commands."""
        iq = self.sensors["Get_Iq"]
        if iq.updates == self._iq_checked or not self._commands:
            return
        self._iq_checked = iq.updates
        m = self.mounting
        made = m.hub_torque_nm(iq.get("Iq_Measured") * m.torque_constant_nm_per_a)
        miss = min(abs(c - made) for c in self._commands)
        if not miss > self.setup.torque_tolerance_nm:  # (NaN counts as a miss)
            self._short_since = None
            return
        if self._short_since is None:
            self._short_since = t
        if t - self._short_since >= self.setup.torque_tolerance_s - 1e-12 and not self.torque_fault:
            self.torque_fault = (f"torque not achieved: commanded {self._commands[-1]:+.3f} N m, the drive makes {made:+.3f} N m "
                                 f"(Iq_Measured {iq.get('Iq_Measured'):+.3f} A x {m.torque_constant_nm_per_a} N m/A) for "
                                 f"{t - self._short_since:.3f} s; {self._likely_cause()}")

    def _likely_cause(self) -> str:
        c = self.config
        if c.get("enable_torque_mode_vel_limit"):
            cap = self.mounting.hub_torque_nm(self.setup.velocity_limit_turns_s * c.get("vel_gain"))
            return (f"{c.path('enable_torque_mode_vel_limit')} is on: in torque mode the drive clamps torque to "
                    f"(vel_limit - vel) vel_gain, {abs(cap):.3f} N m (hub) at standstill")
        kt = self.mounting.torque_constant_nm_per_a
        if abs(c.get("torque_constant_nm_per_a") - kt) > 1e-9 * kt:
            return f"{c.path('torque_constant_nm_per_a')} is {c.get('torque_constant_nm_per_a')}, the rig file's is {kt}"
        return "check the drive's control mode (TORQUE_CONTROL), current limit and torque constant"

    def _engage(self, port: Port, t: float) -> None:
        m = self.mounting
        lim = self.torque_limit_nm
        current = m.current_a(m.motor_torque_nm(lim)) if lim is not None else 0.0
        port.send("Set_Limits", {"Velocity_Limit": self.setup.velocity_limit_turns_s, "Current_Limit": current}, t)
        port.send("Set_Controller_Mode", {"Control_Mode": self.torque_control, "Input_Mode": self.passthrough}, t)
        port.send("Set_Axis_State", {"Axis_Requested_State": self.closed_loop}, t)
        self._engaged = True
        self.torque_fault = ""
        self._short_since = None

    def _release(self, port: Port, t: float | None) -> None:
        port.send("Set_Input_Torque", {"Input_Torque": 0.0}, t)
        port.send("Set_Axis_State", {"Axis_Requested_State": self.idle}, t)
        self._engaged = False

    def clear_errors(self, port: Port, t: float | None) -> None:
        port.send("Clear_Errors", {}, t)  # 0.5.x: no payload; 0.6.x: Identify = 0
        self.torque_fault = ""

    def safe_stop(self, port: Port, t: float | None) -> None:
        for _ in range(3):
            self._release(port, t)

    # ---- words -------------------------------------------------------------------------------
    def describe_feedback(self, name: str, v: dict) -> str:
        m = self.mounting
        if name == "Heartbeat":
            st = int(v["Axis_State"])
            out = f"axis state {self.states.get(st, f'{st} (not a state of firmware {self.config.firmware})')}  errors {flag_names(self.errors, int(v['Axis_Error']))}"
            return out + "".join(f"  {f} {int(v[f])}" for f in self.error_flags if v.get(f))
        if name == "Get_Iq":
            made = m.hub_torque_nm(v["Iq_Measured"] * m.torque_constant_nm_per_a)
            return f"Iq {v['Iq_Measured']:+.3f} A (setpoint {v['Iq_Setpoint']:+.3f} A)  = hub torque {made:+.3f} N m"
        return (f"{v['Pos_Estimate']:+.5f} turns {v['Vel_Estimate']:+.4f} turns/s  = theta {m.hub_angle_rad(v['Pos_Estimate']):+.4f} rad"
                f"  thetadot {m.hub_velocity_rad_s(v['Vel_Estimate']):+.3f} rad/s")

    def bring_up(self, t: float) -> list[str]:
        """The odrivetool lines that make this drive armable for this rig file: from what was heard
        (node, baud rate, the encoder's and Get_Iq's rates) and from the rig file (watchdog, the
        velocity limiter in torque mode, the torque constant).  Each line says why."""
        c, n, out = self.config, self.setup.node_id, []

        def line(role: str, value, why: str) -> None:
            out.append(f"{odrivetool_line(c.prop(role), value):60s} # {why}")

        if not self.sensors["Heartbeat"].updates:
            line("baud_rate", self.setup.bus_bitrate, "the bus's bit rate ([bus].bitrate)")
            line("node_id", n, "[driver].node_id (nothing was heard from it)")
        enc = self.measured_cycle_s("Get_Encoder_Estimates")
        if enc is None or enc > SLOW_FACTOR * self.setup.loop_period_s:
            heard = f"heard every {enc * 1e3:.1f} ms" if enc else "not heard"
            line("encoder_rate_ms", self._tick_ms(), f"one estimate per firmware tick ({heard})")
        if not self.sensors["Get_Iq"].updates:
            line("iq_rate_ms", IQ_RATE_MS, "the torque check reads the drive's current (not heard)")
        if not c.get("enable_watchdog"):
            line("enable_watchdog", True, "the drive stops itself when the firmware's commands stop")
            line("watchdog_timeout_s", round(WATCHDOG_TICKS * self.setup.loop_period_s, 6), f"{WATCHDOG_TICKS} firmware ticks")
        if c.get("enable_torque_mode_vel_limit"):
            cap = abs(self.mounting.hub_torque_nm(self.setup.velocity_limit_turns_s * c.get("vel_gain")))
            line("enable_torque_mode_vel_limit", False, f"else torque <= (vel_limit - vel) vel_gain: {cap:.3f} N m (hub) at rest")
        kt = self.mounting.torque_constant_nm_per_a
        if abs(c.get("torque_constant_nm_per_a") - kt) > 1e-9 * kt:
            line("torque_constant_nm_per_a", kt, "[mounting].torque_constant_nm_per_a (the drive turns N m into A with it)")
        if out:
            out.append("odrv0.save_configuration()")
        return out
