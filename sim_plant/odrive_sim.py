"""The simulated ODrive: the drive's side of CAN Simple for one axis, starting as a factory-default
drive of the chosen firmware version and configured only as odrivetool configures a real one (the
rig file's [driver.odrive_config], an ODriveConfig).  Self-contained: it needs the version's DBC
(through the rig's codec, for the value-table numbers) and the mounting.

Modelled, with the firmware source it follows (odriverobotics/ODrive fw-v0.5.6; 0.6.x where it
differs):
- the bus: a drive whose can.config.baud_rate (factory 250000, communication/can/odrive_can.hpp)
  is not the bus's bit rate, or whose axis0.config.can.node_id (factory 0 = the axis number,
  axis.cpp clear_config; from 0.6.9 unset) is not the rig's node, is not heard at all and hears
  nothing;
- factory state: IDLE, control mode POSITION_CONTROL, input mode PASSTHROUGH (controller.hpp),
  cyclic Heartbeat every 100 ms and Get_Encoder_Estimates every 10 ms, Get_Iq off (axis.hpp
  CANConfig_t), watchdog off (axis.hpp Config_t);
- closed loop (Set_Axis_State CLOSED_LOOP_CONTROL, refused while an error is active): the position
  setpoint starts at the current position (controller.cpp: pos_setpoint is initialised in
  start_closed_loop_control), so a drive whose mode request was lost holds position with torque;
  position and velocity control are the cascade of controller.cpp (vel_des = pos_gain (input_pos -
  pos), clamped to vel_limit; torque = vel_gain (vel_des - vel); the integrator is left out);
- torque mode: Set_Input_Torque, clamped to [(-vel_limit - vel), (vel_limit - vel)] vel_gain while
  enable_torque_mode_vel_limit is on (controller.cpp limitVel), then to the current limit times the
  drive's torque constant (Set_Limits sets vel_limit and the current limit); the current
  Iq = torque / the drive's torque constant is what Get_Iq reports, and the torque on the hub is Iq
  times the motor's real torque constant ([mounting]) through the gear;
- overspeed: |vel| > vel_limit_tolerance * vel_limit with enable_overspeed_error is an error and
  back to IDLE (controller.cpp; 0.5.x: controller OVERSPEED -> axis CONTROLLER_FAILED and the
  Heartbeat's controller error flag; 0.6.x: VELOCITY_LIMIT_VIOLATION);
- watchdog: fed by every frame addressed to the axis (can_simple.cpp do_command) and on entering
  closed loop; 0.5.x checks it every control cycle in every state (main.cpp control loop:
  axis.watchdog_check() for every axis), so a host that stops leaves WATCHDOG_TIMER_EXPIRED latched
  even in IDLE; 0.6.x checks it while in closed loop only;
- Estop (ESTOP_REQUESTED, IDLE), Clear_Errors (all errors cleared)."""
from __future__ import annotations

from dataclasses import dataclass, field

from hal.codec import Codec
from hal.drivers.base import Mounting
from hal.drivers.odrive import choice, choices
from hal.drivers.odrive_config import ODriveConfig, ODriveConfigError


@dataclass(frozen=True)
class SimODriveConfig:
    """The simulated drive: its firmware version, what was set on it, and how it is mounted."""

    drive: ODriveConfig = field(default_factory=ODriveConfig)
    mounting: Mounting = Mounting()
    node_id: int = 3  # where the rig's codec puts the drive's messages ([driver].node_id)
    bus_bitrate: int = 1_000_000  # [bus].bitrate

    def __post_init__(self) -> None:
        if not isinstance(self.drive, ODriveConfig) or not isinstance(self.mounting, Mounting):
            raise ODriveConfigError("SimODriveConfig needs an ODriveConfig and a Mounting")
        for name in ("node_id", "bus_bitrate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ODriveConfigError(f"SimODriveConfig.{name} must be an integer >= 0, got {v!r}")

    @property
    def on_the_bus(self) -> bool:
        """Set to the bus's bit rate and the rig's node ID (else nobody hears it, it hears nobody)."""
        d = self.drive
        return d.get("baud_rate") == self.bus_bitrate and d.get("node_id") == self.node_id

    @property
    def firmware(self) -> str:
        return self.drive.firmware


class SimODrive:
    joint_message = "Get_Encoder_Estimates"
    command_message = "Set_Input_Torque"

    def __init__(self, cfg: SimODriveConfig, codec: Codec):
        self.cfg = cfg
        d = cfg.drive
        self.mounting = cfg.mounting
        self.v05 = d.firmware == "0.5"
        self.cycles_s = {"Heartbeat": d.rate_s("heartbeat_rate_ms"), "Get_Encoder_Estimates": d.rate_s("encoder_rate_ms"),
                         "Get_Iq": d.rate_s("iq_rate_ms")}
        self.on_bus = cfg.on_the_bus
        self.tx = tuple(n for n, c in self.cycles_s.items() if c and self.on_bus)
        st = lambda name: choice(codec, "Heartbeat", "Axis_State", name)  # noqa: E731
        self.IDLE, self.CLOSED_LOOP = st("IDLE"), st("CLOSED_LOOP_CONTROL")
        mode = lambda name: choice(codec, "Set_Controller_Mode", "Control_Mode", name)  # noqa: E731
        self.TORQUE, self.VELOCITY, self.POSITION = mode("TORQUE_CONTROL"), mode("VELOCITY_CONTROL"), mode("POSITION_CONTROL")
        err = lambda name: choice(codec, "Heartbeat", "Axis_Error", name)  # noqa: E731
        self.WATCHDOG, self.ESTOP = err("WATCHDOG_TIMER_EXPIRED"), err("ESTOP_REQUESTED")
        self.OVERSPEED = err("CONTROLLER_FAILED") if self.v05 else err("VELOCITY_LIMIT_VIOLATION")
        self.states = set(choices(codec, "Set_Axis_State", "Axis_Requested_State"))
        self.axis_state = self.IDLE
        self.axis_error = 0
        self.controller_error = False  # 0.5.x: the Heartbeat's Controller_Error_Flag
        self.control_mode = self.POSITION
        self.input_mode = choice(codec, "Set_Controller_Mode", "Input_Mode", "PASSTHROUGH")
        self.input_torque = self.input_vel = self.input_pos = 0.0  # motor side: N m, turns/s, turns
        self.vel_limit = d.get("vel_limit_turns_s")
        self.current_limit_a = d.get("current_limit_a")
        self.iq_a = 0.0
        self.last_feed_t = 0.0  # fed at boot (axis.cpp apply_config)
        self.refused_requests = 0
        self._pos = self._vel = 0.0

    @property
    def enabled(self) -> bool:
        """Applying torque on request: closed loop in torque control (what the rig reports)."""
        return self.axis_state == self.CLOSED_LOOP and self.control_mode == self.TORQUE

    @property
    def status(self) -> int:
        return self.axis_state

    def on_frame(self, name: str, v: dict, t: float) -> None:
        if not self.on_bus:
            return
        self.last_feed_t = t
        if name == "Estop":
            self.axis_error |= self.ESTOP
            self._idle()
        elif name == "Clear_Errors":
            self.axis_error = 0
            self.controller_error = False
        elif name == "Set_Controller_Mode":
            self.control_mode, self.input_mode = int(v["Control_Mode"]), int(v["Input_Mode"])
        elif name == "Set_Limits":
            self.vel_limit, self.current_limit_a = float(v["Velocity_Limit"]), float(v["Current_Limit"])
        elif name == "Set_Input_Torque":
            self.input_torque = float(v["Input_Torque"])
        elif name == "Set_Input_Vel":
            self.input_vel, self.input_torque = float(v["Input_Vel"]), float(v["Input_Torque_FF"])
        elif name == "Set_Input_Pos":
            self.input_pos = float(v["Input_Pos"])
        elif name == "Set_Axis_State":
            self._request(int(v["Axis_Requested_State"]))

    def _request(self, req: int) -> None:
        if req == self.CLOSED_LOOP and not self.axis_error:
            if self.axis_state != self.CLOSED_LOOP:
                self.input_pos = self._pos  # the setpoint starts where the axis is
            self.axis_state = self.CLOSED_LOOP
        elif req == self.IDLE:
            self._idle()
        else:
            self.refused_requests += 1  # with an active error (or a state not modelled) the drive stays where it is

    def _idle(self) -> None:
        self.axis_state = self.IDLE
        self.iq_a = 0.0

    def _fail(self, bits: int) -> None:
        self.axis_error |= bits
        self._idle()

    def torque(self, t: float, theta: float = 0.0, thetadot: float = 0.0) -> float:
        """Hub torque applied to the plant at t, the hub at (theta, thetadot)."""
        m, d = self.mounting, self.cfg.drive
        self._pos, self._vel = m.motor_turns(theta), m.motor_turns_s(thetadot)
        checked = self.v05 or self.axis_state == self.CLOSED_LOOP
        if checked and d.get("enable_watchdog") and t - self.last_feed_t > d.get("watchdog_timeout_s"):
            self._fail(self.WATCHDOG)
        if self.axis_state != self.CLOSED_LOOP:
            return 0.0
        if d.get("enable_overspeed_error") and abs(self._vel) > d.get("vel_limit_tolerance") * self.vel_limit:
            self.controller_error = self.v05
            self._fail(self.OVERSPEED)
            return 0.0
        kt_drive = d.get("torque_constant_nm_per_a")
        iq = max(-self.current_limit_a, min(self.current_limit_a, self._controller() / kt_drive))
        self.iq_a = iq
        kt_motor = m.torque_constant_nm_per_a or kt_drive
        return m.hub_torque_nm(iq * kt_motor)

    def _controller(self) -> float:
        """Motor torque from the control mode (controller.cpp Controller::update, integrator aside)."""
        d, vel = self.cfg.drive, self._vel
        vel_gain, vel_limit = d.get("vel_gain"), self.vel_limit
        if self.control_mode == self.TORQUE:
            tau = self.input_torque
            if d.get("enable_torque_mode_vel_limit"):
                tau = min(max(tau, (-vel_limit - vel) * vel_gain), (vel_limit - vel) * vel_gain)
            return tau
        if self.control_mode == self.POSITION:
            vel_des = d.get("pos_gain") * (self.input_pos - self._pos) + self.input_vel
        elif self.control_mode == self.VELOCITY:
            vel_des = self.input_vel
        else:
            return 0.0  # voltage control is not modelled
        vel_des = min(max(vel_des, -vel_limit), vel_limit)
        return vel_gain * (vel_des - vel) + self.input_torque

    def sample(self, name: str, theta: float, thetadot: float) -> dict[str, float]:
        m = self.mounting
        if name == "Heartbeat":
            hb = {"Axis_Error": self.axis_error, "Axis_State": self.axis_state, "Trajectory_Done_Flag": 1}
            if self.v05:
                return hb | {"Motor_Error_Flag": 0, "Encoder_Error_Flag": 0, "Controller_Error_Flag": int(self.controller_error)}
            return hb | {"Procedure_Result": 0}
        if name == "Get_Iq":
            return {"Iq_Setpoint": self.iq_a, "Iq_Measured": self.iq_a}
        return {"Pos_Estimate": m.motor_turns(theta), "Vel_Estimate": m.motor_turns_s(thetadot)}


def sim_config(drive: ODriveConfig | None, mounting: Mounting, firmware: str = "0.6", node_id: int = 3,
               bus_bitrate: int = 1_000_000) -> SimODriveConfig:
    return SimODriveConfig(drive if drive is not None else ODriveConfig(firmware), mounting, node_id, bus_bitrate)
