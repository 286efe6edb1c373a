"""The compiled direct engine gives the firmware object's trajectory, or declines."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from firmware_model import Channel, Fault, FirmwareConfig, Gains, Limits
from sim_plant import BeamParams, build_model
from sim_plant.direct import run_direct
from sim_plant.direct_jit import numba, run_direct_compiled

pytestmark = pytest.mark.skipif(numba is None, reason="numba (a dependency) did not import on this platform")

MODEL = build_model(BeamParams(), "amm", 4)
BASE = FirmwareConfig()
TWO = Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0), Channel("acceleration", 1.0, 2.0)))


def same(cfg: FirmwareConfig, seconds: float = 2.0, x0=None) -> None:
    fast = run_direct_compiled(MODEL, cfg, seconds, x0=x0)
    ref = run_direct(MODEL, cfg, seconds, x0=x0)
    assert fast is not None
    assert ref.firmware.state.name == "RUNNING" and int(ref.firmware.faults) == 0
    np.testing.assert_array_equal(fast.t, ref.trajectory.t)
    # the plant step's matrix product sums in another order than numpy's: a few ulps, no more
    np.testing.assert_allclose(fast.X, ref.trajectory.X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.tau, ref.trajectory.tau, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fast.integrals, ref.trajectory.integrals, rtol=0, atol=1e-13)


@pytest.mark.parametrize("cfg", [
    BASE,
    replace(BASE, gains=TWO),
    replace(BASE, gains=Gains(14.58, 5.83, ())),  # joint PD alone
    replace(BASE, gains=Gains(14.58, 5.83, (Channel("strain", 0.2, 0.0),))),  # a channel with kf = 0
    replace(BASE, accumulation="rectangular"),
    replace(BASE, limits=Limits(torque_limit_nm=2.0)),  # saturates for the first tenths of a second
    replace(BASE, rate_hz=500.0, theta_f_rad=-1.0),
], ids=["paper-kf500", "strain+accel", "pd-only", "kf0", "rectangular", "saturating", "500Hz"])
def test_compiled_matches_firmware_object(cfg):
    same(cfg)


def test_compiled_matches_from_a_deformed_start():
    x0 = np.zeros(2 * MODEL.n_dof)
    x0[1], x0[MODEL.n_dof + 2] = 0.01, -0.5
    no_zeroing = replace(BASE, zero_window_s=0.0)  # a vibrating beam cannot be zeroed: a study of the law alone
    same(no_zeroing, 1.0, x0=x0)
    assert run_direct_compiled(MODEL, BASE, 1.0, x0=x0) is None  # with zeroing it declines: the firmware refuses the tare
    assert run_direct(MODEL, BASE, 1.0, x0=x0).firmware.zeroing.state.name.startswith("REFUSED")


def test_declines_when_a_channel_would_go_out_of_service():
    cfg = replace(BASE, gains=Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0, range_f=0.05),)))
    assert run_direct_compiled(MODEL, cfg, 2.0) is None
    ref = run_direct(MODEL, cfg, 2.0)  # what the caller then runs: the firmware's channel policy acts
    assert any(r.faults & Fault.CHANNEL_INVALID for r in ref.firmware.records)


def test_declines_without_a_torque_limit():
    cfg = replace(BASE, limits=Limits(torque_limit_nm=None))
    assert run_direct_compiled(MODEL, cfg, 0.1) is None
