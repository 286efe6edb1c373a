"""The firmware's controller role: checks -> state -> control law -> output, once per tick.

It takes plain values (Inputs) and returns a plain Command; the loop owner (loop.py) owns time
and the hardware (hal/ or the direct rig) owns I/O.  Faults inside the tick are flags, never
exceptions; operator requests return a CommandResult."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import NamedTuple

from .config import ConfigError, FirmwareConfig, Gains
from .experiment import ExperimentSpec, breach, excitation
from .faults import LATCHING, Fault, explain
from .law import LawOutput, LawState, Measurement, control_step
from .states import Event, State, next_state
from .telemetry import TickRecord
from .zeroing import Drift, Zeroing, ZeroState


class Inputs(NamedTuple):
    """The latest samples and their ages (s) at the tick's start.

    The per-tick value types are NamedTuples: immutable like a frozen dataclass, and built in a
    quarter of the time (a frozen dataclass sets each field through object.__setattr__; seven of
    them a tick were a fifth of the tick budget)."""

    theta_rad: float
    thetadot_rad_s: float
    joint_age_s: float
    f: tuple[float, ...] = ()
    f_age_s: tuple[float, ...] = ()
    driver_fault: bool = False  # the motor driver reports a fault or a tripped watchdog
    f_valid: tuple[bool, ...] = ()  # each channel's device reports its sample good (empty: all good)
    bus_fault: bool = False  # the bus has failed to carry the command (hal's retry policy exhausted)
    driver_ready: bool = True  # the driver is in its torque-applying state (a vendor drive: closed loop)


class Command(NamedTuple):
    torque_nm: float
    state: State
    faults: Fault


@dataclass(frozen=True, slots=True)
class Request:
    """An operator request as plain values (the hal decodes frames into these).

    kind: 'arm', 'disarm', 'reset', 'estop', 'setpoint' (value in rad), 'gains' (kp, kv, kf) or
    'experiment' (experiment: the spec; None when the frame names no experiment the DBC defines)."""

    kind: str
    value: float = math.nan
    kp: float = math.nan
    kv: float = math.nan
    kf: tuple[float, ...] = ()
    experiment: ExperimentSpec | None = None


@dataclass(frozen=True, slots=True)
class Status:
    """The firmware's view, as reported on the bus (NaN: no such value now)."""

    state: State
    faults: Fault
    last_result: "CommandResult"
    theta_rad: float  # the last plausible hub angle
    tau_nm: float
    integrals: tuple[float, ...]
    v_ctrl: float  # NaN when the law did not run on the last tick
    dt_margin: float
    overruns: int
    active_channels: int  # bit mask
    zero_state: ZeroState = ZeroState.NONE
    zero_offsets: tuple[float, ...] = ()  # each channel's offset removed since the last tare (f units)
    setpoint_rad: float = math.nan  # theta_f now


class CommandResult(IntEnum):
    """Answer to an operator request (mirrored in the DBC's status message)."""

    ACCEPTED = 0
    REJECTED_STATE = 1  # not allowed in the current state
    REJECTED_VALUE = 2  # value invalid (out of limits, non-finite, ...)
    REJECTED_CAUSE_PRESENT = 3  # reset refused: the fault's cause is still there
    REJECTED_NOT_READY = 4  # arm refused: an input is stale or invalid, the driver reports an error or is not ready, or no torque limit
    REJECTED_UNSUPPORTED = 5  # this firmware does not implement the request (the C firmware's answer to an experiment)


class Firmware:
    def __init__(self, config: FirmwareConfig):
        self.config = config
        self.gains: Gains = config.gains
        self.theta_f = config.theta_f_rad
        self.state = State.BOOT
        self.faults = Fault.NONE
        self.active_causes = Fault.NONE  # conditions seen on the last tick
        self.law_state = LawState.zero(len(self.gains.channels))
        self.last_result = CommandResult.ACCEPTED
        self.last_output: LawOutput | None = None
        self.records: list[TickRecord] = []
        self.record = True  # keep every record in memory (studies); a long-running process streams instead
        self._last_tick: tuple | None = None  # what the last tick's record is made of (made when asked)
        self.overruns = 0
        n = len(self.gains.channels)
        self.ch_active = [True] * n  # channels in service
        self._all_in_service = True  # all of ch_active (kept with it: the healthy tick's shortcut)
        self._full_fade = (1.0,) * n
        self._ch_dropped_at = [0.0] * n
        self._ch_healthy_since: list[float | None] = [None] * n
        self.channel_flags = Fault.NONE  # CHANNEL_FLAGS now (not latched)
        self._last_theta = math.nan  # the last plausible hub angle (what the status reports)
        self._joint_prev: tuple[float, float] | None = None  # (sample time, angle) of the last finite hub sample
        self.cause_reasons: dict[Fault, str] = {}  # the last tick's causes, in words (only when there are any)
        self.fault_reasons: dict[Fault, str] = {}  # why each latched fault latched, in words (cleared by reset)
        self._last_tau = 0.0
        self._ticked = False
        self._armed_at: float | None = None  # loop time of the first tick in ARMED
        self.running_since: float | None = None  # loop time of the first RUNNING tick since the last arm
        self.refusal = ""  # why the last arm (or experiment) request was refused ('' if it was not)
        self.experiment: ExperimentSpec | None = None  # the experiment requested or running (None: regulation)
        self.experiment_outcome = ""  # how the last experiment ended: 'completed', or why it stopped
        self._exp_theta0 = math.nan  # the hub angle at the experiment's first RUNNING tick
        self._plausible_theta = config.limits.plausible_theta_rad
        drift_ticks = max(1, int(round(config.drift_window_s * config.rate_hz)))
        self.zeroing = Zeroing(self.gains.channels, config.zero_ticks, drift_ticks, config.zero_max_velocity_rad_s)

    # ---- operator requests (between ticks) ------------------------------------------------
    def boot(self) -> None:
        """BOOT -> IDLE: the configuration was validated when it was constructed."""
        if self.state is State.BOOT:
            self.state = next_state(State.BOOT, Event.BOOTED)

    def _event(self, event: Event) -> CommandResult:
        nxt = next_state(self.state, event)
        if nxt is None:
            return self._answer(CommandResult.REJECTED_STATE)
        if event is Event.ARM:
            self.law_state = LawState.zero(len(self.gains.channels))  # accumulators reset on arming
        self.state = nxt
        return self._answer(CommandResult.ACCEPTED)

    def _answer(self, result: CommandResult) -> CommandResult:
        self.last_result = result
        return result

    def arm(self) -> CommandResult:
        """IDLE -> ARMED, verified on the next tick (the inputs of that tick must be fresh and
        valid and the driver ready within driver_ready_timeout_s, else back to IDLE refused).
        Refused at once when no torque limit is configured or the last tick showed a problem."""
        if self.state is not State.IDLE:
            return self._answer(CommandResult.REJECTED_STATE)
        reason = self.arm_problem()
        if reason:
            return self._refuse(reason)
        self.refusal = ""
        self._armed_at = self.running_since = None
        result = self._event(Event.ARM)
        self.zeroing.start()  # (accepted) the tare of this arm; RUNNING once it completes
        return result

    def zero(self) -> CommandResult:
        """Zero the channels now (IDLE only): the window runs over the next ticks; FwZero's
        ZeroState tells ZEROED or why it was refused.  Offsets never change while RUNNING."""
        if self.state is not State.IDLE:
            return self._answer(CommandResult.REJECTED_STATE)
        self.zeroing.start()
        return self._answer(CommandResult.ACCEPTED)

    def arm_problem(self) -> str:
        """Why arming would be refused now ('' if it would not), from the last tick's inputs."""
        if self.config.limits.torque_limit_nm is None:
            return "no torque limit is set (torque_limit_nm in the rig file, or --torque-cap)"
        if not self._ticked:
            return ""  # nothing read yet: the first tick in ARMED decides
        bad = self._unready(self.active_causes)
        if bad:
            return self._explain(bad)
        return self._outside_limits()

    def _outside_limits(self) -> str:
        """Why the hub's position forbids arming ('' if it does not): it must be inside the joint limits."""
        lim, th = self.config.limits, self._last_theta
        if lim.theta_min_rad <= th <= lim.theta_max_rad:
            return ""
        return f"the hub is at {th:.4f} rad, outside the joint limits [{lim.theta_min_rad}, {lim.theta_max_rad}] rad"

    def _explain(self, flags: Fault) -> str:
        """The flags in words, each with the tick's reason when there is one."""
        return "; ".join(f"{d} ({self.cause_reasons[f]})" if f in self.cause_reasons else d
                         for f, d in zip((f for f in Fault if f and f in flags), explain(flags)))

    def _unready(self, causes: Fault) -> Fault:
        """What in a tick's inputs forbids arming: a latching cause or a channel problem (drift
        excepted: arming zeroes again)."""
        return (causes & LATCHING) | (self.channel_flags & ~(Fault.DEGRADED | Fault.CHANNEL_DRIFT))

    def _refuse(self, reason: str) -> CommandResult:
        self.refusal = reason
        return self._answer(CommandResult.REJECTED_NOT_READY)

    def disarm(self) -> CommandResult:
        return self._event(Event.DISARM)

    def start_experiment(self, spec: ExperimentSpec | None) -> CommandResult:
        """An identification experiment (firmware_model/experiment.py), IDLE only: the request
        is checked against the Limits and the hub's angle (REJECTED_VALUE, refusal says why), then
        the firmware arms as for `arm` (the same checks and tare) and, once RUNNING, commands the
        excitation instead of the law, under every check of RUNNING; back to IDLE at its end or
        when it would leave its envelope (experiment_outcome says which)."""
        if self.state is not State.IDLE:
            return self._answer(CommandResult.REJECTED_STATE)
        if spec is None:
            return self._refuse_value("the request names no experiment the DBC defines")
        why = spec.problem(self.config.limits, self._last_theta, self.config.rate_hz)
        if why:
            return self._refuse_value(why)
        result = self.arm()
        if result is CommandResult.ACCEPTED:
            self.experiment, self.experiment_outcome, self._exp_theta0 = spec, "", math.nan
        return result

    def _refuse_value(self, reason: str) -> CommandResult:
        self.refusal = reason
        return self._answer(CommandResult.REJECTED_VALUE)

    def _experiment_torque(self, t: float, inp: Inputs) -> float:
        """This RUNNING tick's experiment torque; at its end or at a breach of its envelope the
        firmware disarms (IDLE) and the torque is 0 from this tick."""
        spec = self.experiment
        if self._exp_theta0 != self._exp_theta0:
            self._exp_theta0 = inp.theta_rad
        elapsed = t - self.running_since
        if elapsed >= spec.duration_s - 1e-12:
            return self._end_experiment("completed")
        g = self.gains
        tau = excitation(spec, elapsed, inp.theta_rad, inp.thetadot_rad_s, self._exp_theta0, g.kp_nm_per_rad, g.kv_nms_per_rad,
                         self.config.period_s)
        why = breach(spec, tau, inp.theta_rad, self._exp_theta0)
        return self._end_experiment(why) if why else tau

    def _end_experiment(self, outcome: str) -> float:
        self.experiment_outcome = outcome
        self.experiment = None
        self.state = next_state(self.state, Event.DISARM)
        return 0.0

    def estop(self) -> CommandResult:
        self.faults |= Fault.ESTOP
        return self._event(Event.ESTOP)

    def reset(self) -> CommandResult:
        """FAULT/ESTOP -> IDLE once the causes are gone.  A reset is also the request that clears
        the driver's own errors (the hal forwards every accepted reset to the driver), so a
        driver fault does not block it, and it is accepted in IDLE while the driver reports one."""
        clearable = Fault.DRIVER_FAULT
        if self.state is State.IDLE and self.active_causes & clearable:
            return self._answer(CommandResult.ACCEPTED)
        if self.state not in (State.FAULT, State.ESTOP):
            return self._answer(CommandResult.REJECTED_STATE)
        if self.faults & self.active_causes & LATCHING & ~clearable:  # a latched fault whose cause is still there
            return self._answer(CommandResult.REJECTED_CAUSE_PRESENT)
        self.faults = Fault.NONE
        self.fault_reasons = {}
        return self._event(Event.RESET)

    def set_setpoint(self, theta_f: float) -> CommandResult:
        if self.state not in (State.IDLE, State.ARMED, State.RUNNING):
            return self._answer(CommandResult.REJECTED_STATE)
        try:
            self.config.limits.check_setpoint(theta_f)
        except ConfigError:
            return self._answer(CommandResult.REJECTED_VALUE)
        self.theta_f = float(theta_f)
        return self._answer(CommandResult.ACCEPTED)

    def set_gains(self, gains: Gains) -> CommandResult:
        """Accepted whole in IDLE only; the gains object is already validated by construction."""
        if self.state is not State.IDLE:
            return self._answer(CommandResult.REJECTED_STATE)
        if len(gains.channels) != len(self.gains.channels):
            return self._answer(CommandResult.REJECTED_VALUE)  # the channel wiring is fixed by the rig
        self.gains = gains
        self.zeroing.channels = gains.channels  # (the same sensors: only kf changed)
        return self._answer(CommandResult.ACCEPTED)

    def handle(self, req: Request) -> CommandResult:
        """Dispatch an operator request; unknown kinds and bad gains are rejected, never raised."""
        simple = {"arm": self.arm, "disarm": self.disarm, "reset": self.reset, "estop": self.estop, "zero": self.zero}
        if req.kind in simple:
            return simple[req.kind]()
        if req.kind == "setpoint":
            return self.set_setpoint(req.value)
        if req.kind == "experiment":
            return self.start_experiment(req.experiment)
        if req.kind == "gains":
            if len(req.kf) != len(self.gains.channels):
                return self._answer(CommandResult.REJECTED_VALUE)
            try:
                chans = tuple(replace(c, kf=k) for c, k in zip(self.gains.channels, req.kf))
                gains = Gains(req.kp, req.kv, chans)
            except ConfigError:
                return self._answer(CommandResult.REJECTED_VALUE)
            return self.set_gains(gains)
        return self._answer(CommandResult.REJECTED_VALUE)

    def status(self) -> Status:
        out = self.last_output
        return Status(
            state=self.state,
            faults=self.faults | self.channel_flags,
            last_result=self.last_result,
            theta_rad=self._last_theta,
            tau_nm=self._last_tau,
            integrals=self.law_state.integrals,
            v_ctrl=out.v_ctrl if out and out.valid else math.nan,  # no law ran this tick: not available
            dt_margin=out.dt_margin if out and out.valid else math.nan,
            overruns=self.overruns,
            active_channels=sum(1 << i for i, c in enumerate(self.gains.channels) if c.kf > 0 and self.ch_active[i]),
            zero_state=self.zeroing.state,
            zero_offsets=self.zeroing.offsets,
            setpoint_rad=self.theta_f,
        )

    def note_overruns(self, consecutive: int) -> None:
        """Called by the loop owner on every overrun; K consecutive overruns latch OVERRUN."""
        self.overruns += 1
        live = self.state in (State.ARMED, State.RUNNING)  # with no torque out, overruns are only counted
        if live and consecutive >= self.config.overrun_fault_count:
            self._fault(Fault.OVERRUN)

    # ---- the tick --------------------------------------------------------------------------
    def _check(self, t: float, period: float, inp: Inputs | None) -> tuple[Fault, list[Fault]]:
        """Latching causes of the joint side, and each channel's problem (NONE: healthy).  When
        there is a cause, cause_reasons says it in words."""
        cfg = self.config
        chans = self.gains.channels
        if self.cause_reasons:
            self.cause_reasons = {}
        if inp is None:
            return Fault.ENCODER_STALE, [Fault.CHANNEL_STALE] * len(chans)
        causes = Fault.NONE
        if not (math.isfinite(inp.theta_rad) and math.isfinite(inp.thetadot_rad_s)):
            causes |= Fault.ENCODER_INVALID
            self.cause_reasons[Fault.ENCODER_INVALID] = f"hub angle {inp.theta_rad!r} rad, velocity {inp.thetadot_rad_s!r} rad/s"
        else:
            why = self._implausible_joint(t, period, inp)
            if why:
                causes |= Fault.ENCODER_INVALID
                self.cause_reasons[Fault.ENCODER_INVALID] = why
        if not inp.joint_age_s <= cfg.max_input_age_s:  # NaN age counts as stale
            causes |= Fault.ENCODER_STALE
        if inp.driver_fault:
            causes |= Fault.DRIVER_FAULT
        if inp.bus_fault:
            causes |= Fault.BUS_ERROR
        if len(inp.f) != len(chans) or len(inp.f_age_s) != len(chans) or (inp.f_valid and len(inp.f_valid) != len(chans)):
            return causes, [Fault.CHANNEL_INVALID] * len(chans)
        problems = []
        for i, c in enumerate(chans):
            v = inp.f[i]
            p = Fault.NONE
            if not inp.f_age_s[i] <= cfg.max_input_age_s:
                p |= Fault.CHANNEL_STALE
            if not (math.isfinite(v) and abs(v) <= c.range_f) or (inp.f_valid and not inp.f_valid[i]):
                p |= Fault.CHANNEL_INVALID
            problems.append(p)
        return causes, problems

    def _implausible_joint(self, t: float, period: float, inp: Inputs) -> str:
        """Why a finite hub sample cannot be true ('' if it can): outside the joint limits plus
        the margin, faster than the hub can turn, or a jump from the previous sample larger than
        the maximum velocity allows in the time between them (plus one period, plus one count).
        Every finite sample becomes the reference for the next, so a glitch is flagged going
        out and coming back, and a re-zeroed encoder only once."""
        lim = self.config.limits
        th, thd = inp.theta_rad, inp.thetadot_rad_s
        vmax = lim.max_hub_velocity_rad_s
        lo, hi = self._plausible_theta
        sample_t = t - inp.joint_age_s
        prev, self._joint_prev = self._joint_prev, (sample_t, th)
        if not lo <= th <= hi:
            return (f"hub angle {th:.6g} rad is outside the joint limits [{lim.theta_min_rad}, {lim.theta_max_rad}] rad "
                    f"widened by theta_margin_rad {lim.theta_margin_rad} rad")
        if abs(thd) > vmax:
            return f"hub velocity {thd:.6g} rad/s exceeds max_hub_velocity_rad_s {vmax} rad/s"
        if prev is not None and sample_t != prev[0]:
            elapsed = sample_t - prev[0]
            bound = vmax * (elapsed + period) + lim.encoder_step_rad
            if not abs(th - prev[1]) <= bound:
                return (f"hub angle jumped {th - prev[1]:+.6g} rad in {elapsed:.6g} s (at most {bound:.6g} rad at "
                        f"max_hub_velocity_rad_s {vmax} rad/s)")
        return ""

    def _channel_health(self, t: float, problems: list[Fault]) -> tuple[float, ...]:
        """Take failing channels out of service and return healthy ones after channel_recover_s;
        returns each channel's fade factor (1 in service, falling to 0 over channel_fade_s)."""
        if self._all_in_service and not any(problems):  # the healthy tick: nothing to change
            self.channel_flags = Fault.NONE
            return self._full_fade
        cfg = self.config
        flags = Fault.NONE
        fade = []
        for i, p in enumerate(problems):
            if p:
                flags |= p
                if self.ch_active[i]:
                    self.ch_active[i] = False
                    self._ch_dropped_at[i] = t
                self._ch_healthy_since[i] = None
            elif not self.ch_active[i]:
                since = self._ch_healthy_since[i]
                if since is None:
                    self._ch_healthy_since[i] = since = t
                if t - since >= cfg.channel_recover_s - 1e-12:
                    self.ch_active[i] = True
            fade.append(1.0 if self.ch_active[i] else max(0.0, 1.0 - (t - self._ch_dropped_at[i]) / cfg.channel_fade_s))
        if any(not a and c.kf > 0 for a, c in zip(self.ch_active, self.gains.channels)):
            flags |= Fault.DEGRADED
        self.channel_flags = flags
        self._all_in_service = all(self.ch_active)
        return tuple(fade)

    def _fault(self, flags: Fault) -> None:
        for f in Fault:
            if f and f in flags and f not in self.faults and f in self.cause_reasons:
                self.fault_reasons[f] = self.cause_reasons[f]
        self.faults |= flags
        if self.state is not State.ESTOP:
            nxt = next_state(self.state, Event.FAULT)
            if nxt is not None:
                self.state = nxt

    def update(self, t: float, period: float, inp: Inputs | None) -> Command:
        """checks -> estimates/state -> control -> output.  Never raises on bad input."""
        causes, problems = self._check(t, period, inp)
        self.active_causes = causes
        if inp is not None and not causes & Fault.ENCODER_INVALID:
            self._last_theta = inp.theta_rad
        z = self.zeroing
        drifted = any(z.drift)
        if drifted:  # beyond its limit a channel leaves service until the next tare
            problems = [p | Fault.CHANNEL_DRIFT if d is Drift.LIMIT else p for p, d in zip(problems, z.drift)]
        fade = self._channel_health(t, problems)
        if drifted:
            self.channel_flags |= Fault.CHANNEL_DRIFT | Fault.DEGRADED
        self.boot()
        self._ticked = True
        if self.state is State.ARMED:
            self._verify_arming(t, inp, causes, problems)
        elif z.busy:
            self._zero_sample(inp, causes, problems)  # a tare asked for in IDLE
        if causes and causes & LATCHING and self.state is State.RUNNING:
            self._fault(causes & LATCHING)
        elif self.state is State.RUNNING and inp is not None and not inp.driver_ready:
            self._fault(Fault.DRIVER_FAULT)  # the driver left the torque-applying state on its own
        out = None
        tau = 0.0
        n = len(self.gains.channels)
        f = inp.f if inp is not None and len(inp.f) == n else (math.nan,) * n  # wrong shape: no channel usable
        if z.shift:
            f = tuple(v - o for v, o in zip(f, z.offsets))
        if self.state is State.RUNNING and self.experiment is not None:
            z.watch(inp.thetadot_rad_s, f, not any(problems))
            tau = self._experiment_torque(t, inp)
        elif self.state is State.RUNNING:
            z.watch(inp.thetadot_rad_s, f, not any(problems))
            meas = Measurement(inp.theta_rad, inp.thetadot_rad_s, f)
            self.law_state, out = control_step(
                self.law_state, meas, self.theta_f, self.gains, self.config.limits.torque_limit_nm, period, self.config.accumulation,
                None if self._all_in_service else tuple(self.ch_active), fade,
            )
            if out.valid:
                tau = out.tau_nm
            else:
                self._fault(Fault.TORQUE_INVALID)
        if self.experiment is not None and self.state not in (State.ARMED, State.RUNNING):  # a fault, an E-stop, a disarm
            self.experiment_outcome = "arming was refused: " + self.refusal if self.state is State.IDLE and self.running_since is None \
                else f"stopped in {self.state.name}"
            self.experiment = None
        self.last_output = out
        self._last_tau = tau
        shown = self.faults | self.channel_flags if self.channel_flags else self.faults
        self._last_tick = (t, inp, f, out, tau, shown, self.state, self.law_state.integrals, self.theta_f)
        if self.record:
            self.records.append(self.last_record)
        return Command(tau, self.state, shown)

    def _verify_arming(self, t: float, inp: Inputs | None, causes: Fault, problems: list[Fault]) -> None:
        """ARMED -> RUNNING once the tare is done, with this tick's inputs good and the driver
        ready; -> IDLE (refused, nothing latched) when an input is bad, the tare is refused or the
        driver is not ready in time.  The tick that completes the tare still outputs no torque:
        RUNNING starts on the next, with the offsets of the whole window."""
        bad = self._unready(causes)
        outside = "" if bad else self._outside_limits()
        if bad or outside:
            self.zeroing.abort("arming was refused")
            self.state = next_state(self.state, Event.DISARM)
            self._refuse(self._explain(bad) if bad else outside)
            return
        if self._armed_at is None:
            self._armed_at = t
        z = self.zeroing
        if z.busy:
            self._zero_sample(inp, causes, problems)
            if z.state is not ZeroState.ZEROING and z.state is not ZeroState.ZEROED:
                self.state = next_state(self.state, Event.DISARM)
                self._refuse(z.reason)
            return
        if inp.driver_ready:
            self.state = next_state(self.state, Event.READY)  # this tick is the first sample
            self.running_since = t
        elif t - self._armed_at >= self.config.driver_ready_timeout_s - 1e-12:
            self.state = next_state(self.state, Event.DISARM)
            self._refuse(f"the driver did not become ready within driver_ready_timeout_s = {self.config.driver_ready_timeout_s} s")

    def _zero_sample(self, inp: Inputs | None, causes: Fault, problems: list[Fault]) -> None:
        """This tick's sample into the tare window (an unusable hub sample refuses the tare)."""
        if self.state not in (State.IDLE, State.ARMED):
            return self.zeroing.abort(f"zeroing was interrupted by {self.state.name}")
        if inp is None or causes & (Fault.ENCODER_STALE | Fault.ENCODER_INVALID):
            return self.zeroing.abort("no usable hub sample during zeroing")
        self.zeroing.add(inp.thetadot_rad_s, inp.f, [not p for p in problems])

    @property
    def last_record(self) -> TickRecord | None:
        """The last tick's record, built on demand: a long-running process that streams no
        telemetry never pays for it."""
        if self._last_tick is None:
            return None
        t, inp, f, out, tau, faults, state, integrals, theta_f = self._last_tick
        nan = math.nan
        return TickRecord(t, int(state), int(faults), inp.theta_rad if inp else nan, inp.thetadot_rad_s if inp else nan, f, integrals,
                          out.tau_raw_nm if out else 0.0, tau, out.v_ctrl if out else nan, out.dt_margin if out else nan, theta_f)
