"""Fuzzing the firmware's bus boundary: random and mutated frames into a RUNNING firmware against
the rig, in lockstep on the virtual bus.

- Frames a receiver must drop without touching its state (unknown IDs, extended IDs at known
  numbers, wrong lengths, CAN FD, remote and error frames, bit flips the CRC catches) leave the
  run exactly as it is without them: the same torque on every tick, each drop counted by reason.
- Well-formed frames with hostile content (lying sensors, undefined status codes, random requests
  and gains, replays, counter games) may change what happens, but never into an exception, a
  non-finite or out-of-limit torque, torque outside RUNNING, or gains taken outside IDLE.

A few thousand frames in the default run; FLEXRIG_HYPOTHESIS_PROFILE=thorough sends >= 200,000."""
import math
import os
import random
import uuid
import zlib

import can
import pytest

from firmware_model import CommandResult, Loop, State
from flexrig.rigfile import load_rig
from flexrig.simrun import LockstepClock, make_firmware, make_rig, rig_node
from hal.bus import Port
from hal.codec import Codec, profile2_crc
from hal.lockstep_bus import LockstepBus

RIG = load_rig(None)
LIMIT = RIG.firmware.limits.torque_limit_nm
THOROUGH = os.environ.get("FLEXRIG_HYPOTHESIS_PROFILE") == "thorough"
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
TICKS = 300
PER_TICK = 10  # attack frames per tick


class Attacker:
    """A node on the bus that sends whatever a test gives it, and remembers what it heard."""

    def __init__(self, bus: can.BusABC):
        self.bus = bus
        self.heard: list[can.Message] = []

    def listen(self) -> None:
        while (m := self.bus.recv(0)) is not None:
            self.heard.append(m)
            del self.heard[:-64]


def run(attack=None, ticks: int = TICKS):
    """The embedded lockstep run with an attacker on the channel: attack(k, attacker) -> frames to
    send at tick k, after the rig published and before the firmware reads.  Returns per-tick
    (state, torque), the firmware, its port and the accepted gain requests' states."""
    channel = f"fuzz-{uuid.uuid4().hex[:8]}"
    buses = [LockstepBus(channel=channel) for _ in range(3)]
    fw_codec, rig_codec, op_codec = RIG.codec(), RIG.codec(), RIG.codec()
    fw_port = Port(buses[0], fw_codec, fw_codec.messages_for("FIRMWARE"))
    rig_port = Port(buses[1], rig_codec, rig_codec.messages_for(rig_node(RIG)))
    attacker = Attacker(buses[2])
    canrig = make_rig(rig_port, RIG)
    fw, hw = make_firmware(fw_port, RIG)
    gains_taken_in: list[State] = []
    handle = fw.handle

    def checked(req):  # the firmware's own rule, watched where it applies
        state = fw.state
        res = handle(req)
        if req.kind == "gains" and res is CommandResult.ACCEPTED:
            gains_taken_in.append(state)
        return res

    hw.handle = checked
    k = [0]

    def advance(t: float) -> None:
        canrig.advance_to(t)
        attacker.listen()
        if attack is not None:
            for m in attack(k[0], attacker):
                buses[2].send(m)
        k[0] += 1

    loop = Loop(fw, hw, LockstepClock(advance), RIG.run.rate_hz)
    fw.boot()
    fid, payload = op_codec.encode("OperatorCommand", {"Request": 1, "Setpoint": 0.0})  # ARM, as `flexrig ctl arm`
    buses[2].send(can.Message(arbitration_id=fid, data=payload, is_extended_id=False))
    out = []
    try:
        for _ in range(ticks):
            cmd = loop.tick()
            out.append((cmd.state, cmd.torque_nm))
    finally:
        for p in (fw_port, rig_port):
            p.close()
        for b in buses:
            b.shutdown()
    return out, fw, fw_port, gains_taken_in


def frames_to_drop(rng: random.Random, codec: Codec):
    """Frames every receiver drops by their format or their checks, before its counter state."""
    known = list(codec.by_id.values())

    def one() -> can.Message:
        kind = rng.randrange(7)
        spec = rng.choice(known)
        data = bytes(rng.randrange(256) for _ in range(spec.length))
        if kind == 0:  # an unknown standard ID
            fid = rng.choice([i for i in range(0x800) if i not in codec.by_id][:2000])
            return can.Message(arbitration_id=fid, data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))), is_extended_id=False)
        if kind == 1:  # a known number as an extended ID
            return can.Message(arbitration_id=spec.frame_id | (rng.randrange(1, 1 << 18) << 11 if rng.random() < 0.5 else 0),
                               data=data, is_extended_id=True)
        if kind == 2:  # the wrong classic length
            n = rng.choice([n for n in range(9) if n != spec.length])
            return can.Message(arbitration_id=spec.frame_id, data=data[:n] + bytes(max(0, n - len(data))), is_extended_id=False)
        if kind == 3:  # CAN FD at a classic message's ID, any FD length (its own included)
            n = rng.choice(FD_LENGTHS)
            return can.Message(arbitration_id=spec.frame_id, data=(data * 8)[:n], is_extended_id=False, is_fd=True)
        if kind == 4:
            return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, is_remote_frame=True, dlc=spec.length)
        if kind == 5:
            return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, is_error_frame=True)
        # a frame with bit flips the CRC catches (a flip it would not catch is flipped again)
        while True:
            flipped = bytearray(data)
            for _ in range(rng.randrange(1, 4)):
                flipped[rng.randrange(len(flipped))] ^= 1 << rng.randrange(8)
            if not spec.e2e or flipped[0] != profile2_crc(bytes(flipped), spec.data_id):
                break
        if spec.e2e:
            return can.Message(arbitration_id=spec.frame_id, data=bytes(flipped), is_extended_id=False)
        return can.Message(arbitration_id=spec.frame_id | 1 << 11, data=bytes(flipped), is_extended_id=True)

    return one


def test_frames_that_must_be_dropped_change_nothing_and_are_counted_by_reason():
    clean, fw0, _, _ = run()
    assert fw0.state is State.RUNNING
    rng = random.Random(14)
    make = frames_to_drop(rng, RIG.codec())
    rounds = 70 if THOROUGH else 1  # 70 x 3000 = 210,000 frames
    for r in range(rounds):
        sent = []

        def attack(k, _attacker):
            batch = [make() for _ in range(PER_TICK)]
            sent.extend(batch)
            return batch

        got, fw, port, _ = run(attack)
        assert got == clean, f"round {r}: a dropped frame changed the run"
        stats = port.rx.stats
        assert stats.accepted + stats.ignored + stats.dropped_total == stats.received
        by = stats.dropped
        assert by["remote_frame"] + by["error_frame"] + by["wrong_format"] > 0
        assert by["repeated"] == by["counter_jump"] == by["undecodable"] == 0
        assert stats.dropped_total == sum(1 for m in sent if _for_firmware(m, port))


def _for_firmware(m: can.Message, port: Port) -> bool:
    """Whether the firmware counts m as a drop (not one meant for another node)."""
    spec = None if m.is_extended_id or m.is_error_frame else port.codec.by_id.get(m.arbitration_id)
    return spec is None or spec.name in port.rx.accept


def hostile(rng: random.Random, codec: Codec, mix: str):
    """Well-formed frames (valid CRC and counters of their own) with hostile content."""
    op = Codec()  # the attacker's own counters
    names = {"sensors": ["MotorFeedback", "StrainSample", "TipAccel"], "operator": ["OperatorCommand", "GainConfig", "GainConfigKf"],
             "all": [n for n in codec.by_name]}[mix] if mix != "replay" else []

    def value(spec, sig):
        lo, hi = spec.ranges[sig]
        s = spec.message.get_signal_by_name(sig)
        named = [v for v in (float(c * s.scale + s.offset) for c in (s.choices or ())) if lo <= v <= hi]
        if named and rng.random() < 0.5:  # a defined code, or any raw value the signal carries (defined or not)
            return rng.choice(named) if rng.random() < 0.7 else float(rng.randrange(int(hi) + 1))
        return rng.choice([lo, hi, max(lo, min(0.0, hi)), rng.uniform(lo, hi), rng.uniform(max(lo, -1.0), min(hi, 1.0))])

    def recover(k: int) -> list[can.Message]:
        """Every 50 ticks a reset, then an arm: the run keeps cycling through RUNNING."""
        if k % 50:
            return []
        return [can.Message(arbitration_id=fid, data=p, is_extended_id=False)
                for fid, p in (op.encode("OperatorCommand", {"Request": r, "Setpoint": 0.0}) for r in (3, 1))]

    def one(attacker: Attacker) -> can.Message | None:
        if mix == "replay" or (mix == "all" and rng.random() < 0.2):
            if not attacker.heard:
                return None
            m = rng.choice(attacker.heard)  # a replay of something said on the bus
            data = bytearray(m.data)
            if data and rng.random() < 0.3:
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)  # some of these pass the CRC by chance
            return can.Message(arbitration_id=m.arbitration_id, data=bytes(data), is_extended_id=False)
        name = rng.choice(names)
        spec = op.spec(name)
        if name == "EStop":
            return None  # an E-stop is an operator's right, not an attack: it would end the run's interest
        vals = {s: value(spec, s) for s in spec.ranges if s not in ("CRC", "AliveCounter")}
        if name == "OperatorCommand" and rng.random() < 0.5:
            vals["Request"] = float(rng.choice([1, 3, 4]))  # arm, reset, setpoint: keep it cycling through RUNNING
        fid, payload = op.encode(name, vals)
        return can.Message(arbitration_id=fid, data=payload, is_extended_id=False)

    return one, recover


@pytest.mark.parametrize("mix", ["sensors", "operator", "replay", "all"])
def test_hostile_well_formed_frames_never_give_a_bad_torque_or_gains_outside_idle(mix):
    seeds = range(17 if THOROUGH else 1)  # 17 x 4 mixes x 3000 = 204,000 frames
    for seed in seeds:
        rng = random.Random(seed * 31 + zlib.crc32(mix.encode()))  # (str hash is salted per process)
        make, recover = hostile(rng, RIG.codec(), mix)
        n = [0]

        def attack(k, attacker):
            if k < 20:  # let it arm and run first
                return []
            out = recover(k) + [m for _ in range(PER_TICK) if (m := make(attacker)) is not None]
            n[0] += len(out)
            return out

        got, fw, port, gains_states = run(attack)
        assert n[0] > 0.5 * PER_TICK * (TICKS - 20)
        for state, tau in got:
            assert math.isfinite(tau) and abs(tau) <= LIMIT
            assert tau == 0.0 or state is State.RUNNING
        assert all(s is State.IDLE for s in gains_states)
        assert port.rx.stats.received >= n[0]
