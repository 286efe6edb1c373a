"""The cia402 driver profile through canopen, against the simulated CiA 402 drive: the rig-file
checks (COB-IDs beside flexrig's, the EDS/DCF, the torque's range), the bring-up on the bus, the
power state machine, the units through the drive's factors and the mounting, the regulation
beside the flexrig profile's, the faults in words, the exit paths and the read-only dry run."""
import re
import struct
import time
import uuid
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest

from firmware_model import Fault, Request, State
from flexrig.nodes import dry_run
from flexrig.rigfile import RigFileError, load_rig, rig_from_dict
from flexrig.simrun import Lockstep, make_firmware, make_rig, run_embedded
from hal.bus import Port
from hal.drivers.cia402 import GENERIC_EDS, TPDO_MAP, Cia402Driver, cob_ids, error_words, units_from
from hal.lockstep_bus import LockstepBus
from sim_plant.observers import History
from tests.oracles import assert_regulates_alike, running_index

EXAMPLE = "examples/cia402.toml"
RIG = load_rig(EXAMPLE)
N = RIG.driver.node_id
FLEX = load_rig(None)
CIA = {"profile": "cia402", "node_id": N}


def eds_with(tmp_path: Path, name: str = "drive.dcf", **defaults) -> Path:
    """The generic EDS with some objects' DefaultValue changed (key 'x608F_1' = 0x608F sub 1)."""
    text = GENERIC_EDS.read_text()
    for key, value in defaults.items():
        index, _, sub = key[1:].partition("_")
        section = f"[{index.upper()}" + (f"sub{sub}]" if sub else "]")
        head, _, rest = text.partition(section)
        assert rest, section
        body, nl, tail = rest.partition("\n[")
        body = re.sub(r"DefaultValue=.*", f"DefaultValue={value}", body)
        text = head + section + body + nl + tail
    p = tmp_path / name
    p.write_text(text)
    return p


class Bench:
    """The embedded run's pieces, tick by tick: rig and firmware on one lockstep bus, the firmware
    armed as `flexrig ctl arm` would."""

    def __init__(self, rig, sim_rig=None, log=None):
        channel = f"cia-{uuid.uuid4().hex[:8]}"
        self.buses = [LockstepBus(channel=channel) for _ in range(2)]
        self.sent: list[can.Message] = []
        cf, cr = rig.codec(), (sim_rig or rig).codec()
        self.fw_port = Port(self.buses[0], cf, cf.messages_for("FIRMWARE"), log_received=False)
        self.fw_port.logger = _Recorder(self.sent)
        self.rig_port = Port(self.buses[1], cr, cr.messages_for("CIA402_DRIVE"), log_received=False)
        self.rig = make_rig(self.rig_port, sim_rig or rig)
        self.fw, self.hw = make_firmware(self.fw_port, rig, serve=lambda: self.rig.advance_to(self.rig.t))
        self.history = History()
        self.rig.observers.append(self.history)
        self.loop = Lockstep(self.rig, self.fw, self.hw, rig.run.rate_hz)
        self.fw.boot()

    @property
    def drive(self):
        return self.rig.driver

    @property
    def profile(self) -> Cia402Driver:
        return self.hw.driver

    def request(self, kind: str):
        return self.hw.handle(Request(kind)) if kind != "reset" else self._reset()

    def _reset(self):
        res = self.fw.handle(Request("reset"))
        if res.name == "ACCEPTED":
            self.profile.clear_errors(self.fw_port, self.loop.clock.now())
        return res

    def run(self, ticks: int) -> None:
        self.loop.run(ticks=ticks)

    def run_until(self, cond, limit: int = 2000) -> int:
        for k in range(limit):
            if cond():
                return k
            self.loop.tick()
        raise AssertionError("condition not reached")

    def controlwords(self) -> list[int]:
        rpdo = 0x200 + self.profile.node.id
        return [struct.unpack_from("<H", m.data)[0] for m in self.sent if m.arbitration_id == rpdo]

    def close(self):
        for b in self.buses:
            b.shutdown()


class _Recorder(can.Listener):
    def __init__(self, out):
        self.out = out

    def on_message_received(self, msg):
        self.out.append(msg)


@pytest.fixture
def bench():
    b = Bench(RIG)
    yield b
    b.close()


# ---- the rig file ---------------------------------------------------------------------------
def test_every_node_id_whose_cob_ids_miss_flexrigs_loads_and_the_others_are_refused_naming_the_clash():
    ids = {m.frame_id: m.name for m in RIG.codec().db.messages}
    for n in range(1, 128):
        clash = sorted(set(cob_ids(n)) & set(ids))
        if not clash:
            assert rig_from_dict({"driver": {"profile": "cia402", "node_id": n}}).driver.node_id == n
            continue
        with pytest.raises(RigFileError) as e:
            rig_from_dict({"driver": {"profile": "cia402", "node_id": n}})
        msg = str(e.value)
        assert "\n" not in msg and f"{clash[0]:#05x}" in msg and ids[clash[0]] in msg and cob_ids(n)[clash[0]] in msg
    assert {n for n in range(1, 128) if set(cob_ids(n)) & set(ids)} == {16, 17}  # RPDO1 on GainConfig, GainConfigKf
    for bad in (0, 128, True, "3"):
        with pytest.raises(RigFileError, match=r"node_id must be (an integer in \[1, 127\]|an integer >= 0|a number)"):
            rig_from_dict({"driver": {"profile": "cia402", "node_id": bad}})


def test_a_bad_eds_file_is_one_line_naming_it(tmp_path):
    garbage = tmp_path / "garbage.eds"
    garbage.write_text("[1000]\nObjectType=banana\n")
    lacking = tmp_path / "lacking.eds"
    lacking.write_text(GENERIC_EDS.read_text().replace("[6071]", "[6071x]").replace("[6071sub", "[6071xsub"))
    for eds, words in (("missing.eds", "no such file"), ("pyproject.toml", "must end in .eds or .dcf"), (str(garbage), "not a readable EDS/DCF"),
                       (str(lacking), "lacks objects")):
        with pytest.raises(RigFileError) as e:
            rig_from_dict({"driver": CIA | {"eds_file": eds}})
        assert words in str(e.value) and "\n" not in str(e.value)
    rig = tmp_path / "rig.toml"  # a rig file's eds_file is relative to the rig file
    eds_with(tmp_path, "mine.eds")
    rig.write_text('[driver]\nprofile = "cia402"\neds_file = "mine.eds"\n')
    assert load_rig(rig).driver.cia402_config.eds_path == str(tmp_path / "mine.eds")


def test_keys_of_other_drivers_are_refused_and_the_cia402_keys_elsewhere():
    for key, value in (("watchdog_s", 0.1), ("torque_limit_nm", 5.0), ("velocity_limit_turns_s", 1.0)):
        with pytest.raises(RigFileError, match=key):
            rig_from_dict({"driver": CIA | {key: value}})
    with pytest.raises(RigFileError, match="eds_file applies to the cia402 driver only"):
        rig_from_dict({"driver": {"eds_file": "x.eds"}})
    with pytest.raises(RigFileError, match=r"heartbeat_ms must be an integer in \[1, 65535\]"):
        rig_from_dict({"driver": CIA | {"heartbeat_ms": 0}})


def test_a_torque_limit_the_target_torque_cannot_carry_is_refused_at_load():
    # gear 0.25 motor turns per hub turn: 20 N m at the hub is 80 N m at the motor, 40000 per mille of 2 N m
    with pytest.raises(RigFileError) as e:
        rig_from_dict({"driver": CIA, "mounting": {"gear_ratio": 0.25}, "firmware": {"torque_limit_nm": 20.0}})
    assert "target torque 0x6071" in str(e.value) and "80 N m at the motor" in str(e.value)


# ---- units --------------------------------------------------------------------------------
def test_units_come_from_the_drives_factors():
    od = {(0x6076, None): 1500, (0x608F, 1): 16384, (0x608F, 2): 1, (0x6091, 1): 3, (0x6091, 2): 1, (0x6092, 1): 360, (0x6092, 2): 1}
    u = units_from(lambda i, s: od.get((i, s)))
    assert u.rated_torque_nm == 1.5 and u.turns_per_unit == pytest.approx(3 / 360) and u.increments_per_turn == 16384
    assert u.step_turns == pytest.approx(3 / 360)  # a position unit (a degree of the shaft) is coarser than an increment
    no_factors = {k: v for k, v in od.items() if k[0] not in (0x6091, 0x6092)}  # EPOS4-like: increments
    assert units_from(lambda i, s: no_factors.get((i, s))).turns_per_unit == pytest.approx(1 / 16384)
    with pytest.raises(ValueError, match="0x6076"):
        units_from(lambda i, s: {**od, (0x6076, None): 0}.get((i, s)))


def test_regulation_through_the_drives_factors_and_the_mounting(tmp_path):
    """A DCF with a 4096-line encoder, a 3:1 drive gear ratio and 36000 position units (centidegrees)
    per shaft turn, mounted through a 2:1 gear turning backwards: the hub still settles at theta_f."""
    dcf = eds_with(tmp_path, x608F_1=16384, x6091_1=3, x6092_1=36000, x6076=1000)
    rig = rig_from_dict({"driver": CIA | {"eds_file": str(dcf)}, "mounting": {"gear_ratio": 2.0, "direction": -1, "encoder_zero_turns": 1.25},
                         "firmware": {"torque_limit_nm": 10.0}})
    r = run_embedded(rig, 3.0)
    assert r.firmware.state is State.RUNNING and r.firmware.faults == Fault.NONE
    assert abs(r.trajectory.theta[-1] - 0.5) < 2e-3
    drv = r.loop.hardware.driver
    assert drv.encoder_step_rad() == pytest.approx(2 * np.pi * (3 / 36000) / 2.0)  # a position unit: coarser than an increment
    pos = drv.sensors["TPDO1"].values[0x6064]  # what the drive reported, in its units, is the hub angle through both
    assert -2 * np.pi * (pos * 3 / 36000 - 1.25) / 2.0 == pytest.approx(r.rig.plant.theta, abs=2 * drv.encoder_step_rad())


# ---- the whole regulation -------------------------------------------------------------------
def test_regulation_through_the_cia402_drive_matches_the_flexrig_profile():
    flex = run_embedded(FLEX, 4.0)
    r = run_embedded(RIG, 4.0)
    assert r.firmware.state is State.RUNNING and r.firmware.faults == Fault.NONE
    a, b = running_index(flex), running_index(r)
    assert a == b == FLEX.firmware.zero_ticks  # the power state machine was walked during the tare
    assert_regulates_alike(flex, r, FLEX.codec(), FLEX.firmware.gains)
    assert abs(r.trajectory.theta[-1] - 0.5) < 2e-3
    # the drive applied what was commanded, in per mille of its rated torque, only once RUNNING
    applied = np.array(r.history.tau)
    assert np.all(applied[:b] == 0.0) and np.any(applied[b + 1:] != 0.0)
    assert np.all(np.abs(applied / 2e-3 - np.round(applied / 2e-3)) < 1e-6)


# ---- the bring-up on the bus -------------------------------------------------------------------
def sdo_writes(frames, node) -> list[tuple[int, int, int]]:
    """(index, subindex, value) of every expedited SDO download the firmware sent to node."""
    out = []
    for m in frames:
        if m.arbitration_id == 0x600 + node and m.data[0] & 0xE0 == 0x20 and m.data[0] & 0x02:
            size = 4 - ((m.data[0] >> 2) & 3)
            out.append((m.data[1] | m.data[2] << 8, m.data[3], int.from_bytes(m.data[4:4 + size], "little", signed=True)))
    return out


def test_the_bring_up_resets_maps_the_pdos_selects_cst_and_walks_the_power_state_machine(bench):
    n = N
    first = [(m.arbitration_id, bytes(m.data)) for m in bench.sent[:1]]
    assert first == [(0x000, bytes([0x82, n]))]  # NMT reset communication first
    writes = sdo_writes(bench.sent, n)
    w = {(i, s): v for i, s, v in writes}
    assert w[(0x6060, 0)] == 10 and w[(0x1005, 0)] == 0x80 and w[(0x1006, 0)] == 1000 and w[(0x1017, 0)] == 100
    assert (w[(0x60C2, 1)], w[(0x60C2, 2)]) == (1, -3) and w[(0x6072, 0)] == 5000  # 10 N m of 2 N m rated
    assert [w[(0x1600, k)] for k in (1, 2)] == [0x60400010, 0x60710010] and w[(0x1600, 0)] == 2
    assert [w[(0x1A00, k)] for k in (1, 2, 3)] == [0x60410010, 0x60640020, 0x60770010] and [w[(0x1A01, k)] for k in (1, 2)] == [0x606C0020, 0x60610008]
    assert w[(0x1400, 5)] == 20 and w[(0x1400, 2)] == 1 and w[(0x1800, 2)] == 1  # the RPDO timeout: 20 periods; synchronous
    assert w[(0x1802, 1)] & 0x80000000 and w[(0x1401, 1)] & 0x80000000  # the unused PDOs disabled
    start = next(i for i, m in enumerate(bench.sent) if m.arbitration_id == 0 and bytes(m.data) == bytes([0x01, n]))
    assert all(m.arbitration_id == 0x600 + n for m in bench.sent[1:start])  # only SDO before NMT start
    assert bench.profile.bringup_error == "" and bench.profile.identity["product"] == 0x402
    assert bench.drive.mode == 10 and bench.drive.state == "SWITCH ON DISABLED"
    bench.run(5)
    assert set(bench.controlwords()) == {0x0000}  # IDLE: disable voltage, every tick
    assert bench.request("arm").name == "ACCEPTED"
    bench.run_until(lambda: bench.fw.state is State.RUNNING)
    cws = bench.controlwords()
    walk = [c for k, c in enumerate(cws) if k == 0 or c != cws[k - 1]]
    assert walk == [0x0000, 0x0006, 0x0007, 0x000F]  # shutdown, switch on, enable operation
    assert bench.drive.state == "OPERATION ENABLED" and bench.drive.enabled
    assert bench.fw.running_since == pytest.approx(0.005 + RIG.firmware.zero_window_s)  # armed at tick 5: the walk fitted in the tare


def test_a_drive_without_cyclic_synchronous_torque_is_refused_at_bring_up_naming_0x6502(tmp_path):
    eds = eds_with(tmp_path, "csp-only.eds", x6502="0x000001A5")
    r = run_embedded(rig_from_dict({"driver": CIA | {"eds_file": str(eds)}}), 0.1)
    drv = r.loop.hardware.driver
    assert r.firmware.state is State.IDLE and "0x6502" in drv.problem(0.0) and "no cyclic synchronous torque" in drv.problem(0.0)
    assert "0x6502" in r.firmware.refusal or "DRIVER_FAULT" in r.firmware.refusal or "driver" in r.firmware.refusal


def test_a_drive_with_another_identity_than_the_eds_is_refused(tmp_path):
    eds = eds_with(tmp_path, "vendor.eds", x1018_1="0x000000FB")  # the firmware's EDS names a vendor; the drive is generic
    b = Bench(rig_from_dict({"driver": CIA | {"eds_file": str(eds)}}), sim_rig=rig_from_dict({"driver": CIA}))
    try:
        b.run(2)
        p = b.profile.problem(0.0)
        assert "identity 0x1018:1 (vendor)" in p and "0x000000fb" in p and "wrong EDS/DCF" in p
        assert b.request("arm").name == "REJECTED_NOT_READY"
    finally:
        b.close()


def test_a_torque_limit_above_the_drives_max_torque_is_refused_at_bring_up():
    r = run_embedded(rig_from_dict({"driver": CIA, "firmware": {"torque_limit_nm": 15.0}}), 0.05)  # 7500 per mille > 6000
    assert "lower torque_limit_nm" in r.loop.hardware.driver.problem(0.0) and r.firmware.state is State.IDLE


def test_a_power_step_that_does_not_come_is_refused_naming_it(bench):
    bench.drive.cfg = replace(bench.drive.cfg, switched_on_to_enabled_s=5.0)  # its power stage never enables in time
    bench.run(2)
    bench.request("arm")
    bench.run_until(lambda: bench.fw.state is State.IDLE)
    assert "DRIVER_FAULT" in bench.fw.refusal
    assert "SWITCHED ON -> OPERATION ENABLED (controlword 0x000f) not reached within 0.25 s" in bench.profile.problem(bench.loop.clock.now())
    assert bench.controlwords()[-1] == 0x0000 and max(abs(t) for t in bench.history.tau) == 0.0


# ---- faults in words ------------------------------------------------------------------------------
def running(b: Bench) -> None:
    b.run(2)
    assert b.request("arm").name == "ACCEPTED"
    b.run_until(lambda: b.fw.state is State.RUNNING)
    b.run(50)


@pytest.mark.parametrize("code,words", [(0x2310, "continuous over-current"), (0x3210, "DC link over-voltage"), (0x8611, "following error")])
def test_an_emcy_is_a_driver_fault_in_words_and_a_reset_sends_the_fault_reset(bench, code, words):
    running(bench)
    bench.drive.fail(code)
    bench.run(3)
    assert bench.fw.state is State.FAULT and Fault.DRIVER_FAULT in bench.fw.faults
    p = bench.profile.problem(bench.loop.clock.now())
    assert f"EMCY {code:#06x} {words}" in p and error_words(code) == words
    assert bench.drive.state == "FAULT" and bench.drive.torque(bench.rig.t) == 0.0
    assert bench.controlwords()[-1] == 0x0000  # FAULT: zero torque, disable voltage
    assert bench.request("reset").name == "ACCEPTED"
    bench.run(4)
    cws = bench.controlwords()
    k = len(cws) - 1 - cws[::-1].index(0x0080)
    assert cws[k - 1] & 0x80 == 0 and cws[k + 1] == 0x0000  # bit 7 rose for one tick
    assert bench.drive.state == "SWITCH ON DISABLED" and bench.profile.problem(bench.loop.clock.now()) == ""
    assert bench.fw.state is State.IDLE and bench.fw.arm_problem() == ""  # armable again (as far as the driver goes)


def test_a_lost_heartbeat_is_a_driver_fault_naming_0x8130(bench):
    running(bench)
    bench.drive.node.nmt.stop_heartbeat()
    bench.run_until(lambda: bench.fw.state is State.FAULT, limit=400)
    assert "heartbeat lost" in bench.fw.fault_reasons.get(Fault.DRIVER_FAULT, "") or "heartbeat lost" in bench.profile.problem(bench.loop.clock.now())
    assert "0x8130" in bench.profile.problem(bench.loop.clock.now())


def test_a_tpdo_older_than_its_cycle_is_a_driver_fault(bench):
    running(bench)
    bench.drive.node.tpdo[2].enabled = False  # TPDO2 stops answering the SYNC
    bench.run(5)
    assert bench.fw.state is State.FAULT and Fault.DRIVER_FAULT in bench.fw.faults
    assert re.search(r"TPDO2 \(COB-ID 0x283\) is \d+\.\d ms old; it comes every 1 ms", bench.profile.problem(bench.loop.clock.now()))


def test_a_fault_bit_without_an_emcy_is_a_driver_fault(bench):
    running(bench)
    bench.drive.state = "FAULT"
    bench.run(3)
    assert bench.fw.state is State.FAULT and "statusword 0x0208: FAULT" in bench.profile.problem(bench.loop.clock.now())


def test_the_drives_rpdo_timeout_faults_it_with_an_emcy_when_the_firmware_stops(bench):
    running(bench)
    t0 = bench.rig.t
    while bench.rig.t < t0 + 0.05:  # the rig goes on, the firmware sends nothing
        bench.rig.advance_to(bench.rig.t + bench.loop.period)
    assert bench.drive.state in ("FAULT REACTION ACTIVE", "FAULT") and bench.drive.emcys_sent == [0x8250] and bench.drive.error_code == 0x8250
    k = int(round((t0 - bench.history.t[0]) / bench.loop.period))
    after = np.array(bench.history.tau[k + 22:])
    assert after.size and np.all(after == 0.0)  # torque off within its 20 ms event timer (plus a tick)
    bench.loop.tick()
    assert "EMCY 0x8250 RPDO timeout" in bench.profile.problem(bench.loop.clock.now())


# ---- exit paths ------------------------------------------------------------------------------------
def test_estop_is_a_quick_stop_and_disarm_disables_the_voltage(bench):
    running(bench)
    bench.fw.handle(Request("estop"))
    bench.run(2)
    assert bench.controlwords()[-1] == 0x0002 and bench.drive.state in ("QUICK STOP ACTIVE", "SWITCH ON DISABLED")
    bench.run(2)
    assert bench.drive.state == "SWITCH ON DISABLED" and bench.drive.torque(bench.rig.t) == 0.0
    assert bench.request("reset").name == "ACCEPTED"
    bench.run(2)
    assert bench.fw.state is State.IDLE and bench.fw.arm_problem() == ""
    other = Bench(RIG)
    try:
        running(other)
        other.fw.handle(Request("disarm"))
        other.run(2)
        assert other.controlwords()[-1] == 0x0000 and other.drive.state == "SWITCH ON DISABLED"
    finally:
        other.close()


def test_safe_stop_sends_zero_torque_and_disable_voltage_with_a_sync_then_pre_operational(bench):
    running(bench)
    before = len(bench.sent)
    bench.profile.safe_stop(bench.fw_port, bench.loop.clock.now())
    tail = [(m.arbitration_id, bytes(m.data)) for m in bench.sent[before:]]
    rpdo = (0x200 + N, bytes(4))  # controlword 0x0000, target torque 0
    assert tail == [rpdo, (0x080, b"")] * 3 + [(0x000, bytes([0x80, N]))]
    bench.rig.advance_to(bench.rig.t + bench.loop.period)
    assert bench.drive.state == "SWITCH ON DISABLED" and bench.drive.node.nmt.state == "PRE-OPERATIONAL"
    t0 = bench.rig.t
    while bench.rig.t < t0 + 0.05:
        bench.rig.advance_to(bench.rig.t + bench.loop.period)
    assert bench.drive.emcys_sent == []  # pre-operational: no RPDO timeout when the SYNCs stop


def test_modes_the_drive_does_not_list_are_refused_and_torque_comes_only_in_cst(bench):
    running(bench)
    import canopen
    bench.profile.net.serve = lambda: bench.rig.advance_to(bench.rig.t)
    with pytest.raises(canopen.SdoAbortedError):
        bench.profile.node.sdo[0x6060].raw = 7  # interpolated position: not in 0x6502
    bench.profile.node.sdo[0x6060].raw = 9  # cyclic synchronous velocity: listed, not modelled
    bench.run(3)
    assert bench.drive.torque(bench.rig.t) == 0.0 and bench.fw.state is State.FAULT
    assert "mode 9 (CYCLIC SYNCHRONOUS VELOCITY), not cyclic synchronous torque (10)" in bench.profile.problem(bench.loop.clock.now())


# ---- the dry run ---------------------------------------------------------------------------------
def test_the_dry_run_reads_the_drive_by_sdo_uploads_only_and_says_it_could_arm():
    import sys
    sys.path.insert(0, str(Path(__file__).parent))
    from test_odrive import publishing_rig

    channel = f"dry-{time.monotonic_ns()}"
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sent: list[can.Message] = []
    spy = can.Bus(interface="virtual", channel=channel)
    canrig, close = publishing_rig(channel, RIG)
    try:
        ok, rep = dry_run(RIG, bus, 0.3)
    finally:
        close()
        while (m := spy.recv(0)) is not None:
            sent.append(m)
        spy.shutdown()
        bus.shutdown()
    text = rep["text"]
    assert ok and "ready to arm: yes" in text and f"sent {rep['frames_sent']} read-only SDO requests" in text
    ours = [m for m in sent if m.arbitration_id == 0x600 + N]
    assert len(ours) == rep["frames_sent"] > 0
    assert all(m.data[0] & 0xE0 in (0x40, 0x60) for m in ours)  # initiate / segment upload: nothing written
    assert not [m for m in sent if m.arbitration_id in (0x000, 0x080, 0x200 + N)]  # no NMT, SYNC or RPDO
    assert "identity 0x1018: vendor 0x00000000 product 0x00000402" in text and "CYCLIC SYNCHRONOUS TORQUE" in text
    assert "TPDO1 COB-ID 0x183 enabled" in text and "SILENT" in text and "statusword 0x6041: 0x0240 SWITCH ON DISABLED" in text
    assert canrig.driver.state == "SWITCH ON DISABLED" and canrig.driver.node.nmt.state == "PRE-OPERATIONAL"


def test_the_dry_run_with_no_drive_says_so_in_one_line():
    bus = can.Bus(interface="virtual", channel=f"none-{time.monotonic_ns()}")
    try:
        ok, rep = dry_run(RIG, bus, 0.1)
    finally:
        bus.shutdown()
    assert not ok and "ready to arm: no" in rep["text"]
    assert re.search(rf"node {N}: No SDO response received within 1.0 s at 0x60{N}", rep["text"])


def test_every_tpdo_the_profile_reads_is_mapped_in_the_generic_eds():
    import canopen
    od = canopen.import_od(str(GENERIC_EDS), N)
    for i, objs in TPDO_MAP.items():
        mapped = [od[0x1A00 + i - 1][k].default >> 16 for k in range(1, len(objs) + 1)]
        assert tuple(mapped) == objs
