"""The simulated ODrive: the driver's side of CAN Simple for one axis, so that the odrive profile
is exercised end to end before hardware exists.

Modelled: axis states IDLE and CLOSED_LOOP_CONTROL (torque is applied only in closed loop with
TORQUE_CONTROL; other control modes are not modelled and apply none), the command watchdog
(fed by every frame addressed to the node), Estop (ESTOP_REQUESTED, back to IDLE), Clear_Errors,
Set_Limits' current limit (with the torque constant), its own torque limit, the cyclic Heartbeat
and Get_Encoder_Estimates in motor turns through the mounting (gear ratio, direction, zero)."""
from __future__ import annotations

import math

from hal.drivers.base import Mounting
from hal.drivers.odrive import AXIS_CLOSED_LOOP, AXIS_IDLE, CONTROL_TORQUE, ESTOP_REQUESTED, WATCHDOG_TIMER_EXPIRED

CONTROL_POSITION = 3  # the ODrive's power-on default


class SimODrive:
    tx = ("Heartbeat", "Get_Encoder_Estimates")
    joint_message = "Get_Encoder_Estimates"
    command_message = "Set_Input_Torque"

    def __init__(self, cfg, mounting: Mounting):
        self.cfg = cfg  # sim_plant.rig.DriverConfig
        self.mounting = mounting
        self.axis_state = AXIS_IDLE
        self.axis_error = 0
        self.control_mode = CONTROL_POSITION
        self.input_torque = 0.0  # motor side, N m
        self.current_limit_a = math.inf
        self.last_feed_t = -math.inf
        self.refused_requests = 0

    @property
    def enabled(self) -> bool:
        return self.axis_state == AXIS_CLOSED_LOOP and self.control_mode == CONTROL_TORQUE

    def on_frame(self, name: str, v: dict, t: float) -> None:
        self.last_feed_t = t
        if name == "Estop":
            self.axis_error |= ESTOP_REQUESTED
            self._idle()
        elif name == "Clear_Errors":
            self.axis_error = 0
        elif name == "Set_Controller_Mode":
            self.control_mode = int(v["Control_Mode"])
        elif name == "Set_Limits":
            self.current_limit_a = float(v["Current_Limit"])
        elif name == "Set_Input_Torque":
            self.input_torque = float(v["Input_Torque"])
        elif name == "Set_Axis_State":
            req = int(v["Axis_Requested_State"])
            if req == AXIS_CLOSED_LOOP and not self.axis_error:
                self.axis_state = AXIS_CLOSED_LOOP
            elif req == AXIS_IDLE:
                self._idle()
            else:
                self.refused_requests += 1  # with an active error, the ODrive stays where it is

    def _idle(self) -> None:
        self.axis_state = AXIS_IDLE
        self.input_torque = 0.0

    def torque(self, t: float) -> float:
        """Hub torque applied to the plant at t."""
        if self.axis_state == AXIS_CLOSED_LOOP and self.cfg.watchdog_s > 0 and t - self.last_feed_t > self.cfg.watchdog_s:
            self.axis_error |= WATCHDOG_TIMER_EXPIRED
            self._idle()
        if not self.enabled:
            return 0.0
        m = self.mounting
        tau_m = self.input_torque
        kt = m.torque_constant_nm_per_a
        if kt is not None and math.isfinite(self.current_limit_a):
            lim = self.current_limit_a * kt
            tau_m = min(max(tau_m, -lim), lim)
        hub = m.hub_torque_nm(tau_m)
        lim = self.cfg.torque_limit_nm
        return min(max(hub, -lim), lim)

    @property
    def status(self) -> int:
        return self.axis_state

    def sample(self, name: str, theta: float, thetadot: float) -> dict[str, float]:
        if name == "Heartbeat":
            return {"Axis_Error": self.axis_error, "Axis_State": self.axis_state, "Procedure_Result": 0, "Trajectory_Done_Flag": 1}
        m = self.mounting
        return {"Pos_Estimate": m.motor_turns(theta), "Vel_Estimate": m.motor_turns_s(thetadot)}
