"""CiA 402 servo drives over CANopen (the `canopen` library), in cyclic synchronous torque mode.

Most industrial servo drives (Maxon EPOS4, Elmo, Copley, Nanotec, Technosoft, ...) speak CANopen
(CiA 301) with the CiA 402 drive profile.  The drive is described by its EDS or DCF file: the
project ships dbc/cia402_generic.eds (a generic CiA 402 servo drive, which the simulated drive
serves), and [driver] eds_file names a user's own.  Every frame is made and read by canopen's
machinery (RemoteNode/BaseNode402: SDO client, PDO maps encoding and decoding, NMT heartbeat
consumer, EMCY consumer; the power state machine tables of canopen.profiles.p402.State402).

Who owns time.  canopen's Network runs a Notifier thread and wall-clock periodic tasks; here the
loop owner owns time, so the Network is hal.canopen_bus.PortNetwork: canopen's callbacks run when
the firmware polls its port, at the tick's time, and the cyclic frames are sent by write() at the
tick.  That is what makes a lockstep run (one period per tick on python-can's virtual bus) and a
real-time run the same code.

Bring-up, in two parts (chosen so that both lockstep and real time work):
1. before the loop starts (start(), blocking, request/answer): NMT reset communication and the
   boot-up; identity 0x1018 and device type 0x1000 read and checked against the EDS/DCF; supported
   modes 0x6502 (cyclic synchronous torque, bit 9); motor rated torque 0x6076, position encoder
   resolution 0x608F, gear ratio 0x6091 and feed constant 0x6092 read; the PDOs mapped by SDO
   (canopen's pdo.read() / save()): RPDO1 = controlword 0x6040 + target torque 0x6071 with the
   drive's RPDO timeout (event timer) of WATCHDOG_TICKS periods, TPDO1 = statusword 0x6041 +
   position actual 0x6064 + torque actual 0x6077, TPDO2 = velocity actual 0x606C + mode display
   0x6061, all synchronous (every SYNC), the others disabled; modes of operation 0x6060 = 10,
   interpolation time period 0x60C2 and communication cycle period 0x1006 = the loop period,
   COB-ID SYNC 0x1005 = 0x080, max torque 0x6072 = the firmware's torque limit, producer
   heartbeat 0x1017 = [driver] heartbeat_ms (the firmware consumes it); NMT operational; one
   SYNC whose TPDOs must come back (statusword without fault, mode display 10).  Each answer
   arrives before the next request goes (a confirmed service), so the order, and the outcome,
   does not depend on timing; a wall-clock timeout only catches a drive that never answers.  A
   failed step is the driver's problem (a driver fault naming the step, the firmware refuses to
   arm), never an exception in the loop.
2. in the loop (write(), one frame exchange per tick, timed in loop time): the power state machine
   walked while the firmware is ARMED (during its sensor tare): switch on disabled -> ready to
   switch on (shutdown 0x06) -> switched on (switch on 0x07) -> operation enabled (0x0F), each
   step checked in the next TPDO's statusword and refused, naming the step, when not reached
   within POWER_STEP_TIMEOUT_S; driver_ready once the statusword shows operation enabled in mode 10.

Every tick (every firmware state): RPDO1 (controlword, target torque) then SYNC.  The drive
applies the RPDO it received before the SYNC at that SYNC and answers it with TPDO1/TPDO2, which
the next tick reads.  The target torque is zero but while RUNNING in operation enabled.

Units: target torque in per mille of the motor rated torque 0x6076 (mN m, read at bring-up),
through the mounting (motor side); position and velocity from the drive's position units:
motor turns = position units x gear ratio (0x6091 motor/shaft revolutions) / feed constant
(0x6092 feed/shaft revolution), velocity in position units per second, then the mounting's
motor turns -> hub angle.  The encoder step (the firmware's angle-step slack) is the larger of one
position unit and one encoder increment (0x608F).  A torque that does not fit the target torque
(INTEGER16 per mille) or the max torque (0x6072) is refused when the rig file loads (with the
EDS/DCF's rated torque) and at bring-up (with the drive's), never clipped.

Faults (a driver fault, in words, with the CiA 301/402 error code): an EMCY (until the drive's
error-reset EMCY, or a fault reset that the statusword confirms), the statusword's fault bit, a
heartbeat older than HEARTBEAT_LOST_PERIODS producer periods (0x8130), a TPDO older than
STALE_CYCLES of its cycle (one SYNC) plus a tick, an NMT state other than operational, a mode
other than 10.  Exits: disarm and firmware FAULT send zero torque with disable voltage (0x00:
power stage off); E-stop sends quick stop (0x02); the process's exit (Ctrl-C, SIGTERM, an
exception, the end of --duration) sends zero torque and disable voltage three times, each with
its SYNC (a synchronous RPDO acts at a SYNC), then NMT pre-operational, so the drive's RPDO
timeout does not latch a fault when the SYNCs stop.  An accepted `flexrig ctl reset` sends the
fault-reset transition: controlword bit 7 rising (0x00 then 0x80, then 0x00 again).

Dry run (survey()): SDO upload requests only, which read and change nothing in the drive (CiA
301: an SDO upload has no side effect); no NMT command, SYNC, RPDO or SDO download.  The SYNC is
the firmware's, so a drive that nobody else SYNCs sends no TPDO: the dry run lists their mapping
and transmission type and says so.

Bus coexistence: the drive's COB-IDs in CiA 301's predefined connection set (function code << 7 |
node: NMT 0, SYNC and EMCY 1, TPDO1-4 3/5/7/9, RPDO1-4 4/6/8/10, SDO 11/12, heartbeat 14) must miss every flexrig.dbc ID left on the bus (MotorFeedback and
TorqueCommand are replaced and dropped); a node ID whose COB-IDs would collide is refused at load."""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import canopen
from canopen.emcy import EmcyError
from canopen.profiles.p402 import BaseNode402, OperationMode, State402

from dbc import DBC_DIR
from firmware_model import State
from firmware_model.errors import ConfigurationError, Refused

from ..bus import Port
from ..canopen_bus import PortNetwork
from ..codec import Codec, SignalRangeError
from .base import DriverProfile, DriverSetup, DriverSetupError, JointReading

GENERIC_EDS = DBC_DIR / "cia402_generic.eds"
CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE  # 10
CST_BIT = OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS TORQUE"]  # 0x6502 bit 9
PROFILE_402 = 402  # 0x1000 device type: the device profile number in the low 16 bits
SYNC_COB_ID = 0x080
CONTROLWORD, STATUSWORD, MODE, MODE_DISPLAY = 0x6040, 0x6041, 0x6060, 0x6061
POSITION, VELOCITY, TARGET_TORQUE, TORQUE = 0x6064, 0x606C, 0x6071, 0x6077
MAX_TORQUE, RATED_TORQUE = 0x6072, 0x6076
RPDO_MAP = {1: (CONTROLWORD, TARGET_TORQUE)}
TPDO_MAP = {1: (STATUSWORD, POSITION, TORQUE), 2: (VELOCITY, MODE_DISPLAY)}
SYNCHRONOUS = 1  # transmission type: every SYNC (TPDO), acted on at the next SYNC (RPDO)
FAULT_BIT, FAULT_RESET_BIT = 0x0008, 0x0080
# The objects the profile reads, writes or maps, which the EDS/DCF must define
REQUIRED = {0x1000: "device type", 0x1017: "producer heartbeat time", 0x1018: "identity", 0x1400: "RPDO1 communication",
            0x1600: "RPDO1 mapping", 0x1800: "TPDO1 communication", 0x1801: "TPDO2 communication", 0x1A00: "TPDO1 mapping",
            0x1A01: "TPDO2 mapping", CONTROLWORD: "controlword", STATUSWORD: "statusword", MODE: "modes of operation",
            MODE_DISPLAY: "modes of operation display", POSITION: "position actual value", VELOCITY: "velocity actual value",
            TARGET_TORQUE: "target torque", MAX_TORQUE: "max torque", TORQUE: "torque actual value", RATED_TORQUE: "motor rated torque",
            0x608F: "position encoder resolution", 0x6502: "supported drive modes"}
PER_MILLE = 1000.0
TORQUE_RAW = (-32768, 32767)  # 0x6071 target torque, INTEGER16

WATCHDOG_TICKS = 20  # the drive's RPDO timeout (0x1400:5 event timer): 20 loop periods without an RPDO
STALE_CYCLES = 3  # a TPDO older than 3 of its cycles plus a tick is stale (as the ODrive profile's cyclic messages)
HEARTBEAT_LOST_PERIODS = 2.0  # heartbeat consumer time: two producer periods (CiA 301: longer than the producer's)
POWER_STEP_TIMEOUT_S = 0.25  # loop time for each power state machine step to show in the statusword
SDO_TIMEOUT_S = 1.0  # wall time for a drive to answer an SDO request (bring-up and dry run only)
BOOT_WAIT_S = 10.0  # wall time the bring-up repeats NMT reset communication (every SDO_TIMEOUT_S) for a boot-up message

# CiA 301 / CiA 402 emergency error codes (the specific ones a drive sends most); others by class (canopen's EmcyError)
ERROR_CODES = {
    0x0000: "error reset / no error", 0x1000: "generic error",
    0x2310: "continuous over-current", 0x2320: "short circuit / earth leakage", 0x2330: "earth leakage", 0x2340: "short circuit",
    0x3110: "mains over-voltage", 0x3120: "mains under-voltage", 0x3210: "DC link over-voltage", 0x3220: "DC link under-voltage",
    0x4210: "excess temperature device", 0x4310: "excess temperature drive", 0x4410: "excess temperature supply",
    0x5112: "supply low voltage", 0x5530: "data storage (non-volatile memory)", 0x6010: "software reset (watchdog)",
    0x6320: "parameter error", 0x7121: "motor blocked", 0x7305: "incremental sensor 1 fault", 0x7310: "speed sensor",
    0x7320: "position sensor", 0x8110: "CAN overrun (objects lost)", 0x8120: "CAN in error passive mode",
    0x8130: "life guard error or heartbeat error", 0x8140: "recovered from bus off", 0x8150: "CAN-ID collision",
    0x8210: "PDO not processed due to length error", 0x8220: "PDO length exceeded", 0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout", 0x8400: "velocity speed controller", 0x8500: "position controller", 0x8611: "following error",
    0x8612: "reference limit", 0xFF00: "device specific",
}


def error_words(code: int) -> str:
    """An EMCY error code in words: the specific CiA 301/402 name, else its class."""
    if code in ERROR_CODES:
        return ERROR_CODES[code]
    cls = EmcyError(code, 0, b"", 0.0).get_desc()
    return f"{cls.lower()} error (code not in CiA 301/402's common list)" if cls else "unknown error code"


# CiA 301 predefined connection set: COB-ID = function code << 7 | node ID
FUNCTION_CODES = {"EMCY": 1, "TPDO1": 3, "RPDO1": 4, "TPDO2": 5, "RPDO2": 6, "TPDO3": 7, "RPDO3": 8, "TPDO4": 9, "RPDO4": 10,
                  "SDO (drive->firmware)": 11, "SDO (firmware->drive)": 12, "heartbeat": 14}


def cob_id(service: str, node: int) -> int:
    return FUNCTION_CODES[service] << 7 | node


def cob_ids(node: int) -> dict[int, str]:
    """Every COB-ID a CiA 402 drive at `node` uses in the predefined connection set, and the master's (NMT, SYNC)."""
    ids = {0: "NMT", SYNC_COB_ID: "SYNC"}
    ids.update({cob_id(name, node): name for name in FUNCTION_CODES})
    return ids


class Cia402ConfigError(ConfigurationError):
    """The EDS/DCF or a CiA 402 setting is unusable; one line naming it."""


@dataclass(frozen=True)
class Cia402Config:
    """The drive's description and what the bring-up sets on it.  eds_path: an EDS or DCF file
    (the shipped generic one by default); heartbeat_ms: the producer heartbeat time written to
    0x1017 (the firmware's heartbeat consumer waits HEARTBEAT_LOST_PERIODS of it)."""

    eds_path: str = str(GENERIC_EDS)
    heartbeat_ms: int = 100

    def __post_init__(self) -> None:
        h = self.heartbeat_ms
        if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= 0xFFFF:
            raise Cia402ConfigError(f"heartbeat_ms must be an integer in [1, 65535] ms (0x1017 is UNSIGNED16), got {h!r}")
        if not isinstance(self.eds_path, str) or not self.eds_path:
            raise Cia402ConfigError(f"eds_file must be a path to an EDS or DCF file, got {self.eds_path!r}")

    def object_dictionary(self, node_id: int) -> canopen.ObjectDictionary:
        """The EDS/DCF loaded for node_id, checked for every object the profile uses."""
        p = Path(self.eds_path)
        if p.suffix.lower() not in (".eds", ".dcf"):
            raise Cia402ConfigError(f"eds_file {p}: an EDS or DCF file must end in .eds or .dcf")
        if not p.is_file():
            raise Cia402ConfigError(f"eds_file {p}: no such file")
        try:
            od = canopen.import_od(str(p), node_id)
        except Exception as e:  # configparser, ValueError, KeyError ...: a file canopen cannot read
            raise Cia402ConfigError(f"eds_file {p} is not a readable EDS/DCF: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else e!r}") from None
        missing = [f"{i:#06x} {name}" for i, name in REQUIRED.items() if i not in od]
        if not missing and 5 not in od[0x1400]:
            missing = ["0x1400:5 RPDO1 event timer (the drive's RPDO timeout: without it a drive keeps the last torque when the firmware stops)"]
        if missing:
            raise Cia402ConfigError(f"eds_file {p} lacks objects a CiA 402 drive in cyclic synchronous torque needs: {', '.join(missing)}")
        return od


def od_value(od: canopen.ObjectDictionary, index: int, sub: int | None = None):
    """A DCF's ParameterValue, else the EDS's DefaultValue (None if it has neither)."""
    obj = od[index] if sub is None else od[index][sub]
    return obj.value if obj.value is not None else obj.default


@dataclass(frozen=True)
class Units:
    """The drive's factors: rated torque (N m), motor turns per position unit, increments per motor turn."""

    rated_torque_nm: float
    turns_per_unit: float
    increments_per_turn: float

    @property
    def step_turns(self) -> float:
        return max(self.turns_per_unit, 1.0 / self.increments_per_turn)


def _ratio(num, den, what: str) -> Fraction:
    if not (isinstance(num, int) and isinstance(den, int) and num > 0 and den > 0):
        raise Cia402ConfigError(f"{what} must be two integers > 0, got {num!r}/{den!r}")
    return Fraction(num, den)


def units_from(read) -> Units:
    """Units from read(index, sub) (the OD file's values or the drive's own by SDO; None: not there).
    Without a gear ratio 0x6091 it is 1:1; without a feed constant 0x6092 a position unit is one
    increment (EPOS4 and most drives without the factor group report increments)."""
    rated = read(RATED_TORQUE, None)
    if not (isinstance(rated, int) and rated > 0):
        raise Cia402ConfigError(f"motor rated torque 0x6076 must be > 0 mN m, got {rated!r}")
    enc = _ratio(read(0x608F, 1), read(0x608F, 2), "position encoder resolution 0x608F (increments / motor revolutions)")
    g1, g2 = read(0x6091, 1), read(0x6091, 2)
    gear = Fraction(1) if g1 is None else _ratio(g1, g2, "gear ratio 0x6091 (motor revolutions / shaft revolutions)")
    f1, f2 = read(0x6092, 1), read(0x6092, 2)
    feed = enc * gear if f1 is None else _ratio(f1, f2, "feed constant 0x6092 (feed / shaft revolutions)")
    return Units(rated / 1000.0, float(gear / feed), float(enc))


class BringUpError(Refused):
    """A bring-up step failed; the message names the step and what the drive said."""


class Cia402Driver(DriverProfile):
    name = "cia402"
    feedback = ("TPDO1", "TPDO2")  # not DBC messages: canopen's PDO maps decode them
    joint_message = "TPDO1"
    command_message = "RPDO1"
    replaces = ("TorqueCommand", "MotorFeedback")
    device_node = "CIA402_DRIVE"  # (no DBC node: the simulated drive takes its frames through canopen)
    torque_signal = None
    motor_side = True

    def __init__(self, setup: DriverSetup, torque_limit_nm: float | None, codec: Codec):
        super().__init__(setup, torque_limit_nm, codec)
        self.config: Cia402Config = setup.drive_config or Cia402Config()
        self.od = self.config.object_dictionary(setup.node_id)
        self.node = BaseNode402(setup.node_id, self.od)
        self.units = units_from(lambda i, s: od_value(self.od, i, s) if i in self.od and (s is None or s in self.od[i]) else None)
        self.net: PortNetwork | None = None
        self.bringup_error = "not brought up yet (the firmware brings the drive up before its loop starts)"
        self.identity: dict[str, object] = {}
        self.tpdo_cycle_s = setup.loop_period_s
        self._rpdo = None
        self._walk: tuple[tuple[str, str], float] | None = None
        self.walk_fault = ""
        self._reset_ticks = 0
        self._reset_asked = False
        self.last_cw = 0
        self._arrivals = {i: deque(maxlen=32) for i in TPDO_MAP}  # loop times of the last TPDOs (the dry run's rates)
        self._heartbeats: deque = deque(maxlen=32)
        self.node.nmt.add_heartbeat_callback(lambda state: self._heartbeats.append(self.net.t))

    # ---- setup checks (at load) ----------------------------------------------------------------
    @staticmethod
    def dbc(setup: DriverSetup) -> tuple:
        n = setup.node_id
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 127:
            raise DriverSetupError(f"CANopen node_id must be an integer in [1, 127], got {n!r}")
        return ()

    @classmethod
    def check(cls, setup: DriverSetup, codec: Codec) -> None:
        ids = cob_ids(setup.node_id)
        for m in codec.db.messages:
            if m.frame_id in ids:
                raise DriverSetupError(f"CANopen node {setup.node_id}'s {ids[m.frame_id]} at COB-ID {m.frame_id:#05x} collides with flexrig's "
                                       f"{m.name} at {m.frame_id:#05x}; choose another node_id, e.g. 5")

    @classmethod
    def check_setup(cls, setup: DriverSetup) -> None:
        cfg = setup.drive_config or Cia402Config()
        try:
            units_from(_od_reader(cfg.object_dictionary(setup.node_id)))
        except Cia402ConfigError as e:
            raise DriverSetupError(str(e)) from None

    @classmethod
    def torque_range_nm(cls, setup: DriverSetup) -> tuple[float, float, str]:
        """The motor torque the target torque can carry (INTEGER16 per mille of the EDS/DCF's rated
        torque), and the object's name (checked against the torque limit at load)."""
        cfg = setup.drive_config or Cia402Config()
        od = cfg.object_dictionary(setup.node_id)
        rated = units_from(_od_reader(od)).rated_torque_nm
        lo, hi = TORQUE_RAW
        return lo * rated / PER_MILLE, hi * rated / PER_MILLE, f"target torque 0x6071 (INTEGER16 per mille of 0x6076 = {rated * 1e3:g} mN m)"

    def encoder_step_rad(self) -> float:
        return 2.0 * math.pi * self.units.step_turns / self.mounting.gear_ratio

    def bus_frames(self) -> dict[str, tuple[int, float]]:
        """SYNC, the mapped PDOs (bytes from the mapping) every period, the heartbeat at its time."""
        period = self.setup.loop_period_s
        size = lambda objs: sum(len(self.od[i]) for i in objs) // 8  # noqa: E731  (ODVariable lengths are bits)
        out = {"SYNC": (0, period)}
        out.update({f"RPDO{i}": (size(objs), period) for i, objs in RPDO_MAP.items()})
        out.update({f"TPDO{i}": (size(objs), period) for i, objs in TPDO_MAP.items()})
        out["heartbeat"] = (1, self.config.heartbeat_ms / 1e3)
        return out

    # ---- bring-up (before the loop) -------------------------------------------------------------
    def start(self, port: Port, t: float, serve=None) -> None:
        self.net = PortNetwork(port, t)
        self.net.answer_timeout_s = SDO_TIMEOUT_S
        self.net.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
        self.node.sdo.MAX_RETRIES = 1
        self.node.emcy.add_callback(self._on_emcy)
        self.net.serve = serve
        try:
            self._bring_up()
            self.bringup_error = ""
        except BringUpError as e:
            self.bringup_error = str(e)
        finally:
            self.net.serve = None

    def _step(self, name: str, fn):
        try:
            return fn()
        except BringUpError:
            raise
        except canopen.SdoAbortedError as e:
            raise BringUpError(f"bring-up of node {self.setup.node_id}: {name}: the drive refused (SDO abort {e})") from None
        except canopen.SdoCommunicationError as e:
            raise BringUpError(f"bring-up of node {self.setup.node_id}: {name}: {e} within {SDO_TIMEOUT_S} s "
                               "(is the drive powered, at this bit rate and node ID?)") from None
        except (Cia402ConfigError, ValueError) as e:
            raise BringUpError(f"bring-up of node {self.setup.node_id}: {name}: {e}") from None
        except Exception as e:  # a bus error (can.CanError) or a drive's malformed answer
            raise BringUpError(f"bring-up of node {self.setup.node_id}: {name}: {type(e).__name__}: {e}") from None

    def _bring_up(self) -> None:
        node = self.node
        self._step("NMT reset communication", self._reset_communication)
        self._step("identity 0x1018", self._check_identity)
        self._step("supported drive modes 0x6502", self._check_modes)
        self.units = self._step("units 0x6076/0x608F/0x6091/0x6092", lambda: units_from(self._sdo_reader()))
        self._step("torque limit", self._check_torque_fits)
        self._step("PDO mapping", self._map_pdos)
        period = self.setup.loop_period_s
        writes = [("modes of operation 0x6060 = 10", MODE, None, CST), ("COB-ID SYNC 0x1005", 0x1005, None, SYNC_COB_ID),
                  ("communication cycle period 0x1006", 0x1006, None, int(round(period * 1e6))),
                  ("producer heartbeat time 0x1017", 0x1017, None, self.config.heartbeat_ms)]
        if 0x60C2 in self.od:
            value, index = _interpolation_period(period)
            writes += [("interpolation time period 0x60C2:1", 0x60C2, 1, value), ("interpolation time index 0x60C2:2", 0x60C2, 2, index)]
        if self.torque_limit_nm is not None:
            writes.append(("max torque 0x6072", MAX_TORQUE, None, self._per_mille(abs(self.mounting.motor_torque_nm(self.torque_limit_nm)))))
        for what, index, sub, value in writes:
            self._step(what, lambda i=index, s=sub, v=value: self._write(i, s, v))
        self._step("NMT start (operational)", lambda: setattr(node.nmt, "state", "OPERATIONAL"))
        self._step("first SYNC", self._first_sync)

    def _reset_communication(self) -> None:
        """NMT reset communication until the drive's boot-up message answers (a drive being
        powered on, or a process still starting, answers the second or third)."""
        node = self.node
        deadline = time.monotonic() + BOOT_WAIT_S
        while True:
            node.nmt.state = "RESET COMMUNICATION"
            if self.net.wait_for(0x700 + node.id, b"\x00", min(SDO_TIMEOUT_S, max(0.0, deadline - time.monotonic()))):
                return
            if time.monotonic() >= deadline:
                raise BringUpError(f"bring-up of node {node.id}: NMT reset communication: no boot-up message (0x{0x700 + node.id:03x}) within "
                                   f"{BOOT_WAIT_S} s: check the drive's power, bit rate ({self.setup.bus_bitrate} bit/s) and node ID")

    def _check_identity(self) -> None:
        node, od = self.node, self.od
        dev = node.sdo[0x1000].raw
        if dev & 0xFFFF != PROFILE_402:
            raise BringUpError(f"bring-up of node {node.id}: device type 0x1000 = {dev:#010x}: not a CiA 402 drive (profile {dev & 0xFFFF})")
        names = {1: "vendor", 2: "product", 3: "revision", 4: "serial"}
        self.identity = {"device_type": f"{dev:#010x}"}
        for sub, what in names.items():
            if sub in od[0x1018]:
                self.identity[what] = node.sdo[0x1018][sub].raw
        if 0x1008 in od:
            try:
                self.identity["name"] = node.sdo[0x1008].raw
            except canopen.SdoAbortedError:
                pass
        for sub, what in ((1, "vendor"), (2, "product")):
            want = od_value(od, 0x1018, sub) if sub in od[0x1018] else None
            if want and self.identity.get(what) != want:  # the generic EDS names no vendor (0): any drive fits
                raise BringUpError(f"bring-up of node {node.id}: identity 0x1018:{sub} ({what}) is {self.identity.get(what):#010x} but "
                                   f"{Path(self.config.eds_path).name} describes {want:#010x}: the wrong EDS/DCF, or the wrong node_id")

    def _check_modes(self) -> None:
        modes = self.node.sdo[0x6502].raw
        self.identity["modes"] = modes
        if not modes & CST_BIT:
            raise BringUpError(f"bring-up of node {self.node.id}: supported drive modes 0x6502 = {modes:#010x} ({mode_names(modes)}): "
                               "no cyclic synchronous torque (bit 9)")

    def _sdo_reader(self):
        def read(index, sub):
            if index not in self.od or (sub is not None and sub not in self.od[index]):
                return None
            try:
                return (self.node.sdo[index] if sub is None else self.node.sdo[index][sub]).raw
            except canopen.SdoAbortedError as e:
                if e.code in (0x06020000, 0x06090011):  # object / sub-index does not exist on this drive
                    return None
                raise
        return read

    def _per_mille(self, motor_torque_nm: float) -> int:
        return int(round(PER_MILLE * motor_torque_nm / self.units.rated_torque_nm))

    def _check_torque_fits(self) -> None:
        if self.torque_limit_nm is None:
            return
        lim = abs(self.mounting.motor_torque_nm(self.torque_limit_nm))
        raw = self._per_mille(lim)
        obj = self.od[MAX_TORQUE]
        hi = min(TORQUE_RAW[1], int(obj.max) if obj.max is not None else 0xFFFF)
        if raw > hi:
            raise BringUpError(f"bring-up of node {self.node.id}: the torque limit, {lim:g} N m at the motor, is {raw} per mille of the drive's "
                               f"rated torque 0x6076 = {self.units.rated_torque_nm * 1e3:g} mN m; target torque 0x6071 and max torque 0x6072 "
                               f"carry at most {hi}: lower torque_limit_nm")

    def _write(self, index: int, sub: int | None, value) -> None:
        (self.node.sdo[index] if sub is None else self.node.sdo[index][sub]).raw = value

    def _map_pdos(self) -> None:
        node, n = self.node, self.node.id
        node.tpdo.read()
        node.rpdo.read()
        for maps, wanted, kind in ((node.rpdo, RPDO_MAP, "RPDO"), (node.tpdo, TPDO_MAP, "TPDO")):
            for i, pdo in maps.map.items():
                pdo.clear()
                pdo.cob_id = cob_id(f"{kind}{i}", n) if i <= 4 else pdo.predefined_cob_id or pdo.cob_id
                pdo.enabled = i in wanted
                for index in wanted.get(i, ()):
                    pdo.add_variable(index)
                pdo.trans_type = SYNCHRONOUS
                pdo.event_timer = None
                pdo.inhibit_time = None
        rpdo = node.rpdo[1]
        rpdo.event_timer = max(1, int(math.ceil(WATCHDOG_TICKS * self.setup.loop_period_s * 1e3)))  # the drive's RPDO timeout, ms
        node.pdo.save()
        node.setup_pdos(upload=False)  # BaseNode402's TPDO value cache and RPDO pointers
        self._rpdo = rpdo
        for i in TPDO_MAP:
            node.tpdo[i].add_callback(self._on_tpdo)

    def _first_sync(self) -> None:
        """One exchange before the loop: the mapped TPDOs must answer a SYNC, without a fault, in mode 10."""
        self._send_cycle(self.net.port, self.net.t, 0x0000, 0)
        for i in TPDO_MAP:
            pdo = self.node.tpdo[i]
            if not self.sensors[f"TPDO{i}"].updates and not self.net.wait_for(pdo.cob_id, None, SDO_TIMEOUT_S):
                raise BringUpError(f"bring-up of node {self.node.id}: first SYNC: no TPDO{i} (COB-ID {pdo.cob_id:#05x}) answered it "
                                   f"within {SDO_TIMEOUT_S} s")
        sw = self.statusword
        if sw & FAULT_BIT:
            raise BringUpError(f"bring-up of node {self.node.id}: first SYNC: the drive is in FAULT (statusword {sw:#06x}{self._emcy_words()}); "
                               "`flexrig ctl reset` sends the fault reset")

    # ---- feedback -----------------------------------------------------------------------------
    def _on_tpdo(self, pdo) -> None:
        i = 1 if pdo is self.node.tpdo[1] else 2
        self.sensors[f"TPDO{i}"].put({var.index: var.raw for var in pdo}, pdo.timestamp)
        self._arrivals[i].append(pdo.timestamp)
        if i == 1 and self._reset_asked and not pdo[STATUSWORD].raw & FAULT_BIT:
            self.node.emcy.active = []  # the statusword confirms the reset (for drives that send no error-reset EMCY)
            self._reset_asked = False

    def _on_emcy(self, entry) -> None:
        pass  # (canopen's consumer keeps the active list; problem() reads it)

    @property
    def statusword(self) -> int:
        return int(self.sensors["TPDO1"].values.get(STATUSWORD, 0))

    @property
    def power_state(self) -> str:
        sw = self.statusword
        for state, (mask, bits) in State402.SW_MASK.items():
            if sw & mask == bits:
                return state
        return "UNKNOWN"

    def joint(self, t: float) -> JointReading:
        p1, p2 = self.sensors["TPDO1"], self.sensors["TPDO2"]
        m, k = self.mounting, self.units.turns_per_unit
        pos, vel = p1.values.get(POSITION), p2.values.get(VELOCITY)
        theta = m.hub_angle_rad(pos * k) if pos is not None else math.nan
        thetadot = m.hub_velocity_rad_s(vel * k) if vel is not None else math.nan
        problem = self.problem(t)
        ready = not problem and self.power_state == "OPERATION ENABLED"
        return JointReading(theta, thetadot, max(p1.age(t), p2.age(t)), fault=bool(problem), ready=ready)

    def _emcy_words(self) -> str:
        act = self.node.emcy.active
        return "".join(f"; EMCY {e.code:#06x} {error_words(e.code)}" for e in act[-1:])

    def problem(self, t: float) -> str:
        """What keeps the drive from running now ('' if nothing), in words with the error code."""
        n = self.setup.node_id
        if self.bringup_error:
            return self.bringup_error
        if self.node.emcy.active:
            e = self.node.emcy.active[-1]
            return (f"node {n} EMCY {e.code:#06x} {error_words(e.code)} (error register {e.register:#04x}); "
                    "`flexrig ctl reset` sends the fault reset")
        hb_age = t - (self.node.nmt.timestamp if self.node.nmt.timestamp is not None else -math.inf)
        lost = HEARTBEAT_LOST_PERIODS * self.config.heartbeat_ms / 1e3 + self.setup.loop_period_s
        if hb_age > lost + 1e-9:
            return (f"node {n} heartbeat lost: none for {hb_age * 1e3:.0f} ms (consumer time {lost * 1e3:.0f} ms; "
                    f"0x8130 {ERROR_CODES[0x8130]})")
        if self.node.nmt.state != "OPERATIONAL":
            return f"node {n} is {self.node.nmt.state} (NMT heartbeat), not OPERATIONAL: it exchanges no PDOs"
        for i in TPDO_MAP:
            s = self.sensors[f"TPDO{i}"]
            cob = self.node.tpdo[i].cob_id
            if not s.updates:
                return f"no TPDO{i} (COB-ID {cob:#05x}) from node {n}"
            if s.age(t) > STALE_CYCLES * self.tpdo_cycle_s + self.setup.loop_period_s + 1e-9:
                return f"node {n} TPDO{i} (COB-ID {cob:#05x}) is {s.age(t) * 1e3:.1f} ms old; it comes every {self.tpdo_cycle_s * 1e3:g} ms (each SYNC)"
        sw = self.statusword
        if sw & FAULT_BIT:
            return f"node {n} statusword {sw:#06x}: {self.power_state} (no EMCY received; 0x603F has the error code); `flexrig ctl reset` sends the fault reset"
        mode = int(self.sensors["TPDO2"].values.get(MODE_DISPLAY, 0))
        if mode != CST:
            return f"node {n} is in mode {mode} ({OperationMode.CODE2NAME.get(mode, 'not a CiA 402 mode')}), not cyclic synchronous torque (10)"
        return self.walk_fault

    # ---- commands -----------------------------------------------------------------------------
    def _controlword(self, t: float, state: State) -> int:
        if self._reset_ticks:
            self._reset_ticks -= 1
            return State402.CW_SWITCH_ON_DISABLED  # 0x80: fault reset, the rising edge of bit 7 (the tick before sent 0x00)
        if state is State.ESTOP:
            self._walk = None
            return State402.CW_QUICK_STOP
        if state not in (State.ARMED, State.RUNNING):
            self._walk = None
            return State402.CW_DISABLE_VOLTAGE
        cur = self.power_state
        if cur == "OPERATION ENABLED":
            self._walk = None
            return State402.CW_OPERATION_ENABLED
        nxt = State402.next_state_indirect(cur) if cur not in ("FAULT", "FAULT REACTION ACTIVE", "NOT READY TO SWITCH ON", "UNKNOWN") else None
        if nxt is None or (cur, nxt) not in State402.TRANSITIONTABLE:
            return State402.CW_DISABLE_VOLTAGE  # no automatic fault reset: the operator's `flexrig ctl reset` does it
        step = (cur, nxt)
        cw = State402.TRANSITIONTABLE[step]
        if self._walk is None or self._walk[0] != step:
            self._walk = (step, t)
        elif t - self._walk[1] >= POWER_STEP_TIMEOUT_S - 1e-12 and not self.walk_fault:
            self.walk_fault = (f"node {self.setup.node_id} power state machine: {cur} -> {nxt} (controlword {cw:#06x}) not reached within "
                               f"{POWER_STEP_TIMEOUT_S} s (statusword {self.statusword:#06x})")
        return cw

    def _send_cycle(self, port: Port, t: float | None, cw: int, torque_raw: int) -> bool:
        """RPDO1 (canopen encodes it) then SYNC: the drive acts on the RPDO at this SYNC."""
        node = self.node
        node.rpdo_pointers[CONTROLWORD].raw = cw
        node.rpdo_pointers[TARGET_TORQUE].raw = torque_raw
        self.last_cw = cw
        ok = port.send_raw(self._rpdo.cob_id, bytes(self._rpdo.data), t)
        port.send_raw(SYNC_COB_ID, b"", t)
        return ok

    def write(self, port: Port, t: float, torque_nm: float, state: State) -> bool:
        if self._rpdo is None:
            return True  # never brought up: nothing to command (the driver fault says why)
        cw = self._controlword(t, state)
        running = state is State.RUNNING and self.power_state == "OPERATION ENABLED"
        raw = self._per_mille(self.mounting.motor_torque_nm(torque_nm)) if running else 0
        if not TORQUE_RAW[0] <= raw <= TORQUE_RAW[1]:
            raise SignalRangeError(f"target torque 0x6071: {torque_nm:g} N m at the hub is {raw} per mille of {self.units.rated_torque_nm:g} N m, "
                                   f"outside [{TORQUE_RAW[0]}, {TORQUE_RAW[1]}]")
        return self._send_cycle(port, t, cw, raw)

    def clear_errors(self, port: Port, t: float | None) -> None:
        if self._rpdo is None:
            return
        self._reset_ticks = 1
        self._reset_asked = True
        self.walk_fault = ""

    def safe_stop(self, port: Port, t: float | None) -> None:
        if self._rpdo is None:
            return
        for _ in range(3):
            self._send_cycle(port, t, State402.CW_DISABLE_VOLTAGE, 0)
        self.net.t = t
        try:
            self.node.nmt.state = "PRE-OPERATIONAL"  # the PDOs (and the drive's RPDO timeout) stop with the SYNCs
        except Exception:  # (a bus that failed as the process stops: the drive's own RPDO timeout remains)
            pass

    # ---- words --------------------------------------------------------------------------------
    def describe_feedback(self, name: str, v: dict) -> str:
        m, k = self.mounting, self.units.turns_per_unit
        if name == "TPDO1":
            sw = int(v.get(STATUSWORD, 0))
            pos = v.get(POSITION, 0)
            return (f"statusword {sw:#06x} {_state_of(sw)}  position {pos} = theta {m.hub_angle_rad(pos * k):+.4f} rad  "
                    f"torque {v.get(TORQUE, 0)} per mille = {m.hub_torque_nm(v.get(TORQUE, 0) * self.units.rated_torque_nm / PER_MILLE):+.3f} N m")
        vel = v.get(VELOCITY, 0)
        return f"velocity {vel} = thetadot {m.hub_velocity_rad_s(vel * k):+.3f} rad/s  mode {v.get(MODE_DISPLAY, 0)}"

    def pdo_lines(self) -> list[str]:
        """The PDO maps as configured (read back or mapped), one line each."""
        out = []
        for kind, maps in (("RPDO", self.node.rpdo), ("TPDO", self.node.tpdo)):
            for i, pdo in maps.map.items():
                if pdo.cob_id is None:
                    continue
                objs = ", ".join(f"{v.index:#06x} {v.name} ({v.length} bit)" for v in pdo) or "nothing mapped"
                tt = pdo.trans_type
                when = "every SYNC" if tt == 1 else f"every {tt} SYNCs" if tt is not None and 1 < tt <= 240 else f"transmission type {tt}"
                out.append(f"{kind}{i} COB-ID {pdo.cob_id:#05x} {'enabled' if pdo.enabled else 'disabled'}, {when}: {objs}")
        return out

    # ---- the dry run: a read-only bring-up ------------------------------------------------------
    def survey(self, port: Port) -> tuple[list[str], bool]:
        """Read the drive by SDO uploads only and say whether start() would bring it up.  Returns
        the lines and whether it could arm as far as these reads tell."""
        self.net = PortNetwork(port, 0.0)
        self.net.answer_timeout_s = SDO_TIMEOUT_S
        self.net.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
        self.node.sdo.MAX_RETRIES = 1
        lines, ok = [], True
        n = self.node.id
        try:
            self._check_identity()
            ident = self.identity
            lines.append(f"identity 0x1018: vendor {ident.get('vendor', 0):#010x} product {ident.get('product', 0):#010x} revision "
                         f"{ident.get('revision', 0):#010x} serial {ident.get('serial', 0)}" + (f"  ({ident['name']})" if "name" in ident else ""))
            modes = self.node.sdo[0x6502].raw
            lines.append(f"supported drive modes 0x6502: {modes:#010x} ({mode_names(modes)})")
            if not modes & CST_BIT:
                ok = False
                lines.append("  no cyclic synchronous torque (bit 9): this drive cannot run the firmware's torque loop")
            self.units = units_from(self._sdo_reader())
            u = self.units
            lines.append(f"units: motor rated torque 0x6076 {u.rated_torque_nm * 1e3:g} mN m (target torque steps of {u.rated_torque_nm:g} mN m), "
                         f"{u.increments_per_turn:g} increments per motor turn, "
                         f"{1 / u.turns_per_unit:g} position units per motor turn; hub encoder step {self.encoder_step_rad():.3g} rad")
            try:
                self._check_torque_fits()
            except BringUpError as e:
                ok = False
                lines.append(f"  {e}")
            self.node.tpdo.read()
            self.node.rpdo.read()
            for i in TPDO_MAP:
                self.node.tpdo[i].add_callback(self._on_tpdo)
            lines += self.pdo_lines()
            lines.append("  (the bring-up maps RPDO1 = 0x6040 + 0x6071, TPDO1 = 0x6041 + 0x6064 + 0x6077, TPDO2 = 0x606C + 0x6061, "
                         "every SYNC, and disables the rest)")
            sw = self.node.sdo[STATUSWORD].raw
            mode = self.node.sdo[MODE_DISPLAY].raw
            lines.append(f"statusword 0x6041: {sw:#06x} {_state_of(sw)}; mode display 0x6061: {mode} "
                         f"({OperationMode.CODE2NAME.get(mode, 'not a CiA 402 mode')}); producer heartbeat 0x1017: {self.node.sdo[0x1017].raw} ms")
            if sw & FAULT_BIT:
                ok = False
                lines.append("  the drive is in FAULT: `flexrig ctl reset` (with the firmware running) sends the fault reset")
        except BringUpError as e:
            ok = False
            lines.append(str(e))
        except canopen.SdoCommunicationError as e:
            ok = False
            lines.append(f"node {n}: {e} within {SDO_TIMEOUT_S} s at 0x{0x600 + n:03x} (is the drive powered, at {self.setup.bus_bitrate} bit/s, "
                         "at this node ID?)")
        except (canopen.SdoAbortedError, Cia402ConfigError) as e:
            ok = False
            lines.append(f"node {n}: {e}")
        self.bringup_error = ""
        return lines, ok

    def feedback_rows(self, t: float, listened_s: float) -> list[dict]:
        """The dry run's rows for what the drive sent while it listened: heartbeat and TPDOs.
        Neither is required before bring-up (it sets the heartbeat, and the TPDOs answer the
        firmware's SYNC); the survey's verdict is the dry run's."""
        hb = self._heartbeats
        period = self.config.heartbeat_ms / 1e3
        row = {"message": "heartbeat", "id": f"{0x700 + self.node.id:#05x}", "required": False, "count": len(hb),
               "expected_hz": round(1.0 / period, 3)}
        if len(hb) > 1:  # (one frame may be the boot-up message)
            row.update(status="OK", rate_hz=_rate(hb), age_ms=round((t - hb[-1]) * 1e3, 1), value=f"NMT {self.node.nmt.state}")
        else:
            row.update(status="SILENT", value="producer heartbeat 0x1017 is off (the bring-up sets heartbeat_ms)")
        rows = [row]
        for i in TPDO_MAP:
            s = self.sensors[f"TPDO{i}"]
            cob = self.node.tpdo[i].cob_id
            row = {"message": f"TPDO{i}", "id": f"{cob:#05x}" if cob else "-", "required": False, "count": s.updates,
                   "expected_hz": round(1.0 / self.setup.loop_period_s, 3)}
            if s.updates:
                row.update(status="OK", rate_hz=_rate(self._arrivals[i]), age_ms=round(s.age(t) * 1e3, 1), value=self.describe(f"TPDO{i}", s.values))
            else:
                row.update(status="SILENT", value="SYNC-driven: none without a SYNC; the firmware's SYNC makes one every tick")
            rows.append(row)
        return rows

    def listen_problem(self, t: float) -> str:
        """What heard while listening forbids arming: an active EMCY (the rest is the survey's)."""
        if self.node.emcy.active:
            e = self.node.emcy.active[-1]
            return f"node {self.node.id} EMCY {e.code:#06x} {error_words(e.code)} (error register {e.register:#04x})"
        return ""


def _rate(times) -> float | None:
    return round((len(times) - 1) / (times[-1] - times[0]), 1) if len(times) > 1 and times[-1] > times[0] else None


def _od_reader(od):
    return lambda i, s: od_value(od, i, s) if i in od and (s is None or s in od[i]) else None


def _interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 as (value, index): period = value x 10^index s, value an UNSIGNED8."""
    for index in range(0, -7, -1):  # the largest unit that states it exactly
        value = period_s / 10.0 ** index
        if abs(value - round(value)) < 1e-6 * max(1.0, value) and 1 <= round(value) <= 255:
            return int(round(value)), index
    raise Cia402ConfigError(f"the loop period {period_s:g} s is not an interpolation time period 0x60C2 can state (1-255 x 10^n s)")


def mode_names(bits: int) -> str:
    names = [name for name, bit in OperationMode.SUPPORTED.items() if bit and bits & bit]
    return ", ".join(names) or "none"


def _state_of(sw: int) -> str:
    for state, (mask, bits) in State402.SW_MASK.items():
        if sw & mask == bits:
            return state
    return "UNKNOWN"
