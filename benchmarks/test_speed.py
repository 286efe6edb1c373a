"""pytest-benchmark suite behind `flexrig bench` (not part of the unit tests):

    .venv/bin/python -m pytest benchmarks --benchmark-only
"""
import can
import numpy as np

from firmware_model import Channel, LawState, Measurement, control_step
from flexrig.bench import bench_tick
from flexrig.rigfile import load_rig
from hal.codec import Codec, E2EReceiver
from hal.lockstep_bus import LockstepBus
from sim_plant import build_model
from sim_plant.direct import run_direct
from sim_plant.zoh import IvpPlant, ZohPlant
from sim_plant.direct_jit import run_direct_compiled
from sim_plant.sweep import Case, run_batch

RIG = load_rig(None)
MODEL = build_model(RIG.plant, "amm", 4)


def test_control_law(benchmark):
    st, m = LawState.zero(1), Measurement(0.2, 0.3, (0.1,))
    benchmark(control_step, st, m, 0.5, RIG.firmware.gains, 10.0, 1e-3)


def test_encode_command(benchmark):
    c = Codec()
    benchmark(c.encode, "TorqueCommand", {"TorqueCmd": 1.234, "DriveEnable": 1})


def test_decode_feedback_with_e2e(benchmark):
    c = Codec()
    fid, p = c.encode("MotorFeedback", {"EncoderAngle": 0.4, "HubVelocity": 0.1, "DriverStatus": 1})
    rx = E2EReceiver(c)
    benchmark(lambda: (rx.last.clear(), rx.decode(fid, p)))


def test_firmware_tick_through_the_hal(benchmark):
    benchmark.pedantic(bench_tick, args=(2000,), rounds=3)


def test_zoh_step(benchmark):
    p = ZohPlant(MODEL)
    benchmark(p.step, 0.5, 1e-3)


def test_rk45_step_baseline(benchmark):
    p = IvpPlant(MODEL)
    benchmark(p.step, 0.5, 1e-3)


def test_sweep_1000_cases_100_ticks(benchmark):
    cases = [Case(channels=(Channel("strain", 0.0, kf),)) for kf in np.linspace(0, 1000, 1000)]
    benchmark.pedantic(run_batch, args=(cases, 0.1), rounds=3)




def test_virtual_bus_send_receive_stock(benchmark):
    _send_receive(benchmark, lambda ch: can.Bus(interface="virtual", channel=ch))


def test_virtual_bus_send_receive_lockstep(benchmark):
    _send_receive(benchmark, lambda ch: LockstepBus(channel=ch))


def _send_receive(benchmark, make):
    a, b = make("bench-sr"), make("bench-sr")
    msg = can.Message(arbitration_id=0x100, data=b"12345678", is_extended_id=False)
    try:
        benchmark(lambda: (a.send(msg), b.recv(0), b.recv(0)))  # a frame, then the empty poll that ends a drain
    finally:
        a.shutdown()
        b.shutdown()


def test_direct_10s_firmware_object(benchmark):
    benchmark.pedantic(run_direct, args=(MODEL, RIG.firmware, 10.0), rounds=3)


def test_direct_10s_compiled(benchmark):
    run_direct_compiled(MODEL, RIG.firmware, 0.01)  # compile outside the timing
    benchmark.pedantic(run_direct_compiled, args=(MODEL, RIG.firmware, 10.0), rounds=5)
