"""ODrive's CAN Simple protocol (dbc/odrive_cansimple.dbc), for one axis at a node ID.

Arbitration ID = node_id << 5 | cmd_id.  No E2E: the protocol has none, so freshness comes from
the cyclic messages' ages.  Bring-up, as the ODrive documentation describes it:

- arming: Set_Limits (current limit from the torque limit and the torque constant, when given),
  Set_Controller_Mode(TORQUE_CONTROL, PASSTHROUGH), Set_Axis_State(CLOSED_LOOP_CONTROL); the
  firmware waits for the Heartbeat to show CLOSED_LOOP_CONTROL (driver_ready) before any torque;
- every tick: Set_Input_Torque (motor side: hub torque / gear ratio, with the direction sign),
  which also feeds the ODrive's watchdog (axis.config.watchdog_timeout, enable_watchdog);
- leaving RUNNING for any reason: zero torque and Set_Axis_State(IDLE); an E-stop also sends
  Estop; an accepted operator reset sends Clear_Errors."""
from __future__ import annotations

from dbc import DBC_DIR
from firmware_model import State

from ..bus import Port
from ..codec import Codec
from .base import DriverProfile, DriverSetup, DriverSetupError, JointReading

DBC = DBC_DIR / "odrive_cansimple.dbc"
AXIS_IDLE = 1
AXIS_CLOSED_LOOP = 8
CONTROL_TORQUE = 1
INPUT_PASSTHROUGH = 1
HEARTBEAT_STALE_CYCLES = 5  # a heartbeat older than this many cycles: driver state unknown
AXIS_STATES = {0: "UNDEFINED", 1: "IDLE", 2: "STARTUP_SEQUENCE", 3: "FULL_CALIBRATION_SEQUENCE", 4: "MOTOR_CALIBRATION",
               6: "ENCODER_INDEX_SEARCH", 7: "ENCODER_OFFSET_CALIBRATION", 8: "CLOSED_LOOP_CONTROL"}
# ODrive firmware 0.6 ODriveError, by bit number (the ones a flexible-arm rig meets; others print as hex)
ERROR_BITS = {0: "INITIALIZING", 1: "SYSTEM_LEVEL", 2: "TIMING_ERROR", 3: "MISSING_ESTIMATE", 4: "BAD_CONFIG", 5: "DRV_FAULT",
              6: "MISSING_INPUT", 8: "DC_BUS_OVER_VOLTAGE", 9: "DC_BUS_UNDER_VOLTAGE", 10: "DC_BUS_OVER_CURRENT",
              11: "DC_BUS_OVER_REGEN_CURRENT", 12: "CURRENT_LIMIT_VIOLATION", 13: "MOTOR_OVER_TEMP", 14: "INVERTER_OVER_TEMP",
              15: "VELOCITY_LIMIT_VIOLATION", 16: "POSITION_LIMIT_VIOLATION", 24: "WATCHDOG_TIMER_EXPIRED", 25: "ESTOP_REQUESTED",
              26: "SPINOUT_DETECTED", 27: "BRAKE_RESISTOR_DISARMED", 28: "THERMISTOR_DISCONNECTED", 30: "CALIBRATION_ERROR"}
ERRORS = {1 << b: n for b, n in ERROR_BITS.items()}
WATCHDOG_TIMER_EXPIRED = 1 << 24
ESTOP_REQUESTED = 1 << 25
VELOCITY_LIMIT_TURNS_S = 100.0  # Set_Limits needs one; flexrig regulates torque, so this only bounds a runaway


def error_names(bits: int) -> str:
    names = [n for b, n in ERRORS.items() if bits & b]
    rest = bits & ~sum(b for b in ERRORS if bits & b)
    return "|".join(names + ([f"{rest:#x}"] if rest else [])) or "NONE"


class ODriveDriver(DriverProfile):
    name = "odrive"
    feedback = ("Heartbeat", "Get_Encoder_Estimates")
    joint_message = "Get_Encoder_Estimates"
    command_message = "Set_Input_Torque"
    replaces = ("TorqueCommand", "MotorFeedback")
    device_node = "ODRIVE"
    torque_signal = ("Set_Input_Torque", "Input_Torque")

    def __init__(self, setup: DriverSetup, torque_limit_nm: float | None, codec: Codec):
        super().__init__(setup, torque_limit_nm, codec)
        self.heartbeat_cycle_s = codec.spec("Heartbeat").cycle_s
        self._engaged = False  # closed loop requested and not yet released
        self._estop_sent = False

    @staticmethod
    def dbc(setup: DriverSetup) -> tuple:
        n = setup.node_id
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 0x3E:
            raise DriverSetupError(f"ODrive node_id must be an integer in [0, 62] (63 is the unaddressed broadcast), got {n!r}")
        return ((DBC, n << 5),)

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

    def joint(self, t: float) -> JointReading:
        enc, hb = self.sensors["Get_Encoder_Estimates"], self.sensors["Heartbeat"]
        m = self.mounting
        hb_fresh = hb.updates > 0 and not self._heartbeat_stale(t)
        err = int(hb.get("Axis_Error", 0)) if hb.updates else 0
        return JointReading(m.hub_angle_rad(enc.get("Pos_Estimate")), m.hub_velocity_rad_s(enc.get("Vel_Estimate")), enc.age(t),
                            fault=not hb_fresh or err != 0, ready=hb_fresh and int(hb.get("Axis_State", 0)) == AXIS_CLOSED_LOOP)

    def _heartbeat_stale(self, t: float) -> bool:
        return self.sensors["Heartbeat"].age(t) > HEARTBEAT_STALE_CYCLES * self.heartbeat_cycle_s + 1e-9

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
        tau = self.mounting.motor_torque_nm(torque_nm) if state is State.RUNNING else 0.0
        return port.send("Set_Input_Torque", {"Input_Torque": tau}, t)

    def _engage(self, port: Port, t: float) -> None:
        lim = self.torque_limit_nm
        current = self.mounting.current_a(self.mounting.motor_torque_nm(lim)) if lim is not None else None
        if current is not None:
            port.send("Set_Limits", {"Velocity_Limit": VELOCITY_LIMIT_TURNS_S, "Current_Limit": current}, t)
        port.send("Set_Controller_Mode", {"Control_Mode": CONTROL_TORQUE, "Input_Mode": INPUT_PASSTHROUGH}, t)
        port.send("Set_Axis_State", {"Axis_Requested_State": AXIS_CLOSED_LOOP}, t)
        self._engaged = True

    def _release(self, port: Port, t: float | None) -> None:
        port.send("Set_Input_Torque", {"Input_Torque": 0.0}, t)
        port.send("Set_Axis_State", {"Axis_Requested_State": AXIS_IDLE}, t)
        self._engaged = False

    def clear_errors(self, port: Port, t: float | None) -> None:
        port.send("Clear_Errors", {"Identify": 0}, t)

    def safe_stop(self, port: Port, t: float | None) -> None:
        for _ in range(3):
            self._release(port, t)

    def problem(self, t: float) -> str:
        hb, enc = self.sensors["Heartbeat"], self.sensors["Get_Encoder_Estimates"]
        n = self.setup.node_id
        if not hb.updates:
            return f"no Heartbeat from ODrive node {n} (ID {self.codec.spec('Heartbeat').frame_id:#05x})"
        if self._heartbeat_stale(t):
            return f"ODrive node {n}: Heartbeat is {hb.age(t):.3f} s old"
        err = int(hb.get("Axis_Error", 0))
        if err:
            return f"ODrive node {n} reports {error_names(err)} ({err:#010x}); `flexrig ctl reset` sends Clear_Errors"
        if not enc.updates:
            return f"no Get_Encoder_Estimates from ODrive node {n} (set axis0.config.can.encoder_msg_rate_ms)"
        return ""

    def describe(self, name: str, v: dict) -> str:
        if name == "Heartbeat":
            st = int(v["Axis_State"])
            return f"axis state {AXIS_STATES.get(st, st)}  errors {error_names(int(v['Axis_Error']))}"
        m = self.mounting
        return (f"{v['Pos_Estimate']:+.5f} turns {v['Vel_Estimate']:+.4f} turns/s  = theta {m.hub_angle_rad(v['Pos_Estimate']):+.4f} rad"
                f"  thetadot {m.hub_velocity_rad_s(v['Vel_Estimate']):+.3f} rad/s")
