"""The simulated CiA 402 servo drive: a canopen LocalNode serving the same EDS as the profile
reads (dbc/cia402_generic.eds, or the rig file's eds_file), on the rig's port through
hal.canopen_bus.PortNetwork, so its SDO server, PDO maps, heartbeat producer and EMCY producer
are canopen's own and its time is the rig's.  Self-contained: configured by SimCia402Config.

Modelled (CiA 301 / CiA 402):
- NMT: boots into pre-operational with a boot-up message; reset node (all objects to their EDS
  values, the drive's state too) and reset communication (0x1000-0x1FFF) answer with a new boot-up;
  PDOs only in operational, where the PDO configuration written by SDO takes effect; the heartbeat
  producer runs at 0x1017 (canopen's NmtSlave, on the rig's clock).  Leaving operational while
  operation is enabled acts as the abort connection option code 0x6007 says (0: nothing,
  1: fault 0x8100, 2: disable voltage, 3: quick stop).
- SYNC-driven PDO exchange: an RPDO received before a SYNC is acted on at that SYNC; each SYNC is
  answered by the synchronous TPDOs (every n-th SYNC for transmission type n), sampled on the
  rig's tick that follows it: the same instant the flexrig profile's MotorFeedback is sampled, so
  both profiles see the plant alike (a real drive samples at the SYNC, a fraction of a period
  earlier).
- the power state machine on the controlword at each SYNC: switch on disabled, ready to switch
  on, switched on, operation enabled (SWITCHED_ON_TO_ENABLED_S after the command), quick stop
  active (torque off at once, then switch on disabled for quick stop option codes 0-4 of 0x605A),
  fault reaction active (one SYNC, torque off) and fault; a fault reset is the rising edge of
  controlword bit 7; the statusword as CiA 402 codes it (canopen's State402.SW_MASK), with
  voltage enabled, remote and, in cyclic synchronous torque, "drive follows the command value".
- modes: 0x6060 takes a mode 0x6502 lists (else SDO abort 0x06090030); torque only in cyclic
  synchronous torque (10); other modes are not modelled and make none.
- torque: target torque 0x6071 in per mille of the motor rated torque 0x6076, limited to the
  drive's own max torque 0x6072 (written above its EDS HighLimit: SDO abort 0x06090031); torque
  actual 0x6077 is what it makes; the hub gets it through the mounting, as the other simulated
  drives (rig.hub_driver.HubDriver.torque, rig.odrive.SimODrive.torque) give theirs.
- position actual 0x6064 and velocity actual 0x606C in position units (encoder increments 0x608F,
  gear ratio 0x6091, feed constant 0x6092), quantized by the encoder.
- the RPDO timeout: no RPDO for the RPDO1 event timer (0x1400:5, ms) while operational after the
  first one (CiA 301 deadline monitoring) is EMCY 0x8250 and a fault; fail(code) is any other
  fault (an over-current, an over-voltage, a following error), with its EMCY and 0x603F/0x1001."""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import canopen
from canopen.profiles.p402 import OperationMode, State402
from canopen.sdo import SdoAbortedError

from hal.bus import Port
from hal.canopen_bus import PortNetwork
from hal.drivers.base import Mounting
from hal.drivers.cia402 import GENERIC_EDS, Cia402Config, Cia402ConfigError

SOD, RTSO, SO, OE, QSA, FRA, FAULT = ("SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED",
                                      "QUICK STOP ACTIVE", "FAULT REACTION ACTIVE", "FAULT")
CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
VOLTAGE_ENABLED, REMOTE, FOLLOWS_COMMAND = 1 << 4, 1 << 9, 1 << 12  # statusword bits 4, 9, 12 (CSx: drive follows the command value)
NMT_RESET_NODE, NMT_RESET_COMM, NMT_START, NMT_PREOP, NMT_STOP = 0x81, 0x82, 1, 0x80, 2
ABORT_VALUE_RANGE, ABORT_VALUE_HIGH = 0x06090030, 0x06090031
ERROR_REGISTER_BITS = {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}  # 0x1001: current, voltage, temperature, communication (by the code's class)


@dataclass(frozen=True)
class SimCia402Config:
    """The simulated drive: its object dictionary file, node ID, mounting and power stage."""

    eds_path: str = str(GENERIC_EDS)
    node_id: int = 3
    mounting: Mounting = Mounting()
    switched_on_to_enabled_s: float = 0.002  # the power stage's enable time (switched on -> operation enabled)

    def __post_init__(self) -> None:
        if not isinstance(self.mounting, Mounting):
            raise Cia402ConfigError("SimCia402Config.mounting must be a Mounting")
        n = self.node_id
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 127:
            raise Cia402ConfigError(f"SimCia402Config.node_id must be an integer in [1, 127], got {n!r}")
        d = self.switched_on_to_enabled_s
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not (math.isfinite(d) and d >= 0):
            raise Cia402ConfigError(f"SimCia402Config.switched_on_to_enabled_s must be a finite number >= 0 s, got {d!r}")
        if not Path(self.eds_path).is_file():
            raise Cia402ConfigError(f"SimCia402Config.eds_path {self.eds_path}: no such file")


class SimCia402:
    tx = ()  # no DBC messages: its frames are canopen's
    joint_message = "TPDO1"
    command_message = "RPDO1"

    def __init__(self, cfg: SimCia402Config):
        self.cfg = cfg
        self.mounting = cfg.mounting
        self.od = canopen.import_od(cfg.eds_path, cfg.node_id)
        self.node = canopen.LocalNode(cfg.node_id, self.od)
        self.node.add_read_callback(self._read)
        self.node.add_write_callback(self._write)
        self.net: PortNetwork | None = None
        self.t = 0.0
        self._power_on()
        self._apply_limits()

    def _power_on(self) -> None:
        self.state = SOD
        self.mode = 0
        self.controlword = self._last_cw = 0
        self.target_raw = 0
        self.torque_raw = 0
        self.error_code = self.error_register = 0
        self.enable_at: float | None = None
        self.syncs = 0  # SYNCs since the rig last asked (cross-process lockstep steps on them)
        self.sync_count = 0
        self._answer = False
        self.rpdo_t: float | None = None
        self.rpdo_fresh = False
        self.emcys_sent: list[int] = []

    # ---- the bus ------------------------------------------------------------------------------
    def attach(self, port: Port) -> None:
        """Join the rig's port and boot (boot-up message, pre-operational)."""
        self.net = PortNetwork(port, 0.0)
        self.net.add_node(self.node)  # canopen: SDO server at 0x600 + node, NMT slave at 0x000
        self.net.subscribe(0x000, self._on_nmt)
        self.net.subscribe(0x080, self._on_sync)
        self._boot()

    def _boot(self) -> None:
        nmt = self.node.nmt
        nmt.send_command(NMT_RESET_NODE)  # INITIALISING: sends the boot-up message
        nmt.send_command(NMT_PREOP)  # -> PRE-OPERATIONAL, heartbeat at 0x1017

    def _on_nmt(self, can_id, data, t) -> None:
        cmd, node = data[0], data[1]
        if node not in (0, self.node.id):
            return
        self.t = t
        if cmd in (NMT_RESET_NODE, NMT_RESET_COMM):
            keep = {} if cmd == NMT_RESET_NODE else {i: v for i, v in self.node.data_store.items() if not 0x1000 <= i <= 0x1FFF}
            self.node.data_store = keep  # the objects back to their EDS values (PDO maps act again at the next NMT start)
            self.node.nmt.stop_heartbeat()
            if cmd == NMT_RESET_NODE:
                self._power_on()
            self._apply_limits()
            self._boot()
        elif cmd == NMT_START:
            self._apply_pdo_config()
        elif cmd in (NMT_PREOP, NMT_STOP):
            self._connection_lost()

    def _apply_pdo_config(self) -> None:
        """On NMT start the PDO configuration written by SDO takes effect."""
        self.node.pdo.read()  # (a local node reads its own object dictionary)
        for pdo in self.node.rpdo.map.values():
            if pdo.enabled and self._on_rpdo not in pdo.callbacks:
                pdo.add_callback(self._on_rpdo)
        self.rpdo_t, self.rpdo_fresh = None, False
        self._apply_limits()

    def _apply_limits(self) -> None:
        """The objects read every plant step, cached when they are written or the PDOs start."""
        self.units = self._units()
        self.max_torque_raw = self._get(0x6072)
        self.rpdo_timeout_s = self._get(0x1400, 5) / 1000.0

    def _connection_lost(self) -> None:
        if self.state != OE:
            return
        option = self._get(0x6007)
        if option == 1:
            self.fail(0x8100)
        elif option == 2:
            self.state = SOD
        elif option == 3:
            self._quick_stop()

    def _on_rpdo(self, pdo) -> None:
        self.rpdo_t, self.rpdo_fresh = self.t, True

    def _on_sync(self, can_id, data, t) -> None:
        self.t = t
        if self.node.nmt.state != "OPERATIONAL":
            return
        if len(data) > 1:
            self.fail(0x8240)  # unexpected SYNC data length
            return
        self.syncs += 1
        self.sync_count += 1
        rpdo = self.node.rpdo[1]
        if self.rpdo_fresh and rpdo.enabled:  # the RPDO received before this SYNC acts now
            for var in rpdo:
                if var.index == 0x6040:
                    self.controlword = var.raw
                elif var.index == 0x6071:
                    self.target_raw = var.raw
            self.rpdo_fresh = False
        self._sync_state(t)
        self._answer = True

    def on_frame(self, name: str, v: dict, t: float) -> None:
        pass  # (no DBC frame is addressed to it: its own frames reach it through canopen)

    def take_syncs(self) -> int:
        """SYNCs since the last call (the rig steps its plant once for each in cross-process lockstep)."""
        n, self.syncs = self.syncs, 0
        return n

    # ---- the power state machine ------------------------------------------------------------------
    def _sync_state(self, t: float) -> None:
        cw, last = self.controlword, self._last_cw
        self._last_cw = cw
        s = self.state
        if s == FRA:
            self.state = FAULT  # the fault reaction (torque off) is done
            return
        if s == FAULT:
            if cw & 0x80 and not last & 0x80:
                self._fault_reset()
            return
        if s == QSA:
            if cw & 0x8F == 0x0F:
                self.state = OE  # transition 16
            elif cw & 0x02 == 0 or self._get(0x605A) in (0, 1, 2, 3, 4):
                self.state = SOD  # transition 12 (disable voltage, or the quick stop is done)
            return
        if cw & 0x82 == 0x00:  # disable voltage: transitions 7, 9, 10
            self.state = SOD
        elif cw & 0x86 == 0x02:  # quick stop: 11 from operation enabled, else 7, 10
            if s == OE:
                self._quick_stop()
            else:
                self.state = SOD
        elif cw & 0x87 == 0x06:  # shutdown: 2, 6, 8
            self.state = RTSO
        elif cw & 0x8F == 0x07:  # switch on (3) / disable operation (5)
            if s in (RTSO, OE):
                self.state = SO
        elif cw & 0x8F == 0x0F:  # enable operation (4), after the power stage's enable time
            if s == RTSO:
                self.state = SO  # (3 then 4: one step per SYNC)
            elif s == SO:
                if self.enable_at is None:
                    self.enable_at = t + self.cfg.switched_on_to_enabled_s
                if t + 1e-12 >= self.enable_at:
                    self.state = OE
        if self.state != SO:
            self.enable_at = None

    def _quick_stop(self) -> None:
        self.state = QSA
        self.torque_raw = 0

    def _fault_reset(self) -> None:
        self.state = SOD
        self.error_code = self.error_register = 0
        self.node.emcy.reset()  # EMCY 0x0000: error reset

    def fail(self, code: int) -> None:
        """A drive fault: fault reaction (torque off), EMCY with the error code, 0x603F and 0x1001."""
        if self.state in (FRA, FAULT):
            return
        self.state = FRA
        self.torque_raw = 0
        self.error_code = code
        self.error_register = 1 | ERROR_REGISTER_BITS.get(code >> 12, 0)  # bit 0: generic error
        self.emcys_sent.append(code)
        if self.net is not None:
            self.net.t = self.t
            self.node.emcy.send(code, self.error_register)

    # ---- objects ---------------------------------------------------------------------------------
    def _get(self, index: int, sub: int | None = None):
        v = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
        return v.raw

    def _units(self) -> tuple[Fraction, Fraction, float]:
        """(increments per motor turn, position units per motor turn, rated torque N m)."""
        enc = Fraction(self._get(0x608F, 1), self._get(0x608F, 2))
        gear = Fraction(self._get(0x6091, 1), self._get(0x6091, 2)) if 0x6091 in self.od else Fraction(1)
        feed = Fraction(self._get(0x6092, 1), self._get(0x6092, 2)) if 0x6092 in self.od else enc * gear
        return enc, feed / gear, self._get(0x6076) / 1000.0

    @property
    def statusword(self) -> int:
        sw = State402.SW_MASK[self.state][1] | REMOTE
        if self.state in (SO, OE, QSA):
            sw |= VOLTAGE_ENABLED
        if self.state == OE and self.mode == CST:
            sw |= FOLLOWS_COMMAND
        return sw

    @property
    def status(self) -> int:
        return self.statusword

    @property
    def enabled(self) -> bool:
        """Applying torque on command: operation enabled in cyclic synchronous torque."""
        return self.state == OE and self.mode == CST

    def _position(self, theta: float) -> int:
        enc, units_per_turn, _ = self.units
        turns = self.mounting.motor_turns(theta)
        increments = round(turns * float(enc))
        return int(round(increments * float(units_per_turn / enc)))

    def _velocity(self, thetadot: float) -> int:
        return int(round(self.mounting.motor_turns_s(thetadot) * float(self.units[1])))

    def _read(self, index, subindex, od):
        """Live values of the drive's process objects (by SDO as by PDO)."""
        live = {0x6041: self.statusword, 0x6061: self.mode, 0x6077: self.torque_raw, 0x603F: self.error_code,
                0x1001: self.error_register, 0x6040: self.controlword, 0x6071: self.target_raw}
        if index in live:
            return live[index]
        if index in (0x6064, 0x6063, 0x606C) and hasattr(self, "_sample"):
            theta, thetadot = self._sample
            return self._velocity(thetadot) if index == 0x606C else self._position(theta)
        return None

    def _write(self, index, subindex, od, data) -> None:
        value = od.decode_raw(data)
        if index == 0x6060:
            bit = OperationMode.SUPPORTED.get(OperationMode.CODE2NAME.get(value, ""), None)
            if not bit or not self._get(0x6502) & bit:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            self.mode = value
        elif od.max is not None and isinstance(value, int) and value > od.max:
            raise SdoAbortedError(ABORT_VALUE_HIGH)
        elif od.min is not None and isinstance(value, int) and value < od.min:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x6040:
            self.controlword = value
        elif index == 0x6071:
            self.target_raw = value
        elif index == 0x6072:
            self.max_torque_raw = value
        elif index == 0x1400 and subindex == 5:
            self.rpdo_timeout_s = value / 1000.0

    # ---- the plant side (the rig's cycle) ---------------------------------------------------------
    def torque(self, t: float, theta: float = 0.0, thetadot: float = 0.0) -> float:
        """Hub torque applied to the plant at t (the watchdog is checked on the drive's clock)."""
        self.t = t
        self._sample = (theta, thetadot)
        if self.rpdo_t is not None and self.rpdo_timeout_s and t - self.rpdo_t > self.rpdo_timeout_s + 1e-9 \
                and self.node.nmt.state == "OPERATIONAL":
            self.rpdo_t = None  # (deadline monitoring resumes with the next RPDO)
            self.fail(0x8250)
        if not self.enabled:
            self.torque_raw = 0
            return 0.0
        limit = self.max_torque_raw
        self.torque_raw = max(-limit, min(limit, self.target_raw))
        return self.mounting.hub_torque_nm(self.torque_raw * self.units[2] / 1000.0)

    def publish(self, t: float, theta: float, thetadot: float) -> None:
        """The rig's tick: answer the SYNC(s) taken with the TPDOs sampled now; due heartbeats."""
        self.t = t
        self._sample = (theta, thetadot)
        if self.net is None:
            return
        self.net.t = t
        if self._answer and self.node.nmt.state == "OPERATIONAL":
            self._answer = False
            for pdo in self.node.tpdo.map.values():
                tt = pdo.trans_type
                if pdo.enabled and tt is not None and 1 <= tt <= 240 and self.sync_count % tt == 0:
                    for var in pdo:
                        var.raw = self._read(var.index, var.subindex, var.od)
                    pdo.transmit()
        self.net.tick(t)

    def sample(self, name: str, theta: float, thetadot: float) -> dict[str, float]:
        return {}


def sim_config(cia402: Cia402Config | None, mounting: Mounting, node_id: int = 3) -> SimCia402Config:
    """The simulated drive for the rig file's [driver]: the same EDS/DCF the firmware reads."""
    return SimCia402Config((cia402 or Cia402Config()).eds_path, node_id, mounting)
