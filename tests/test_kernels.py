"""The compiled kernels have no arithmetic of the law, of V or of the metrics of their own: they
compile the one definition (firmware_model.law, sim_plant.metrics).  Each test rebuilds a kernel
with one of those functions changed, and the kernel's output must change with it; a kernel that
had its own copy of the arithmetic would not notice."""
import types

import numpy as np
import pytest

from firmware_model import Channel, FirmwareConfig, Gains, law
from sim_plant import BeamParams, build_model, metrics
from sim_plant.direct import channel_outputs
from sim_plant.sweep import Case, _plant_arrays

numba = pytest.importorskip("numba")
from sim_plant import direct_jit, sweep_jit  # noqa: E402

MODEL = build_model(BeamParams(), "amm", 4)


def rebuilt(module, name: str, **swap):
    """module.name recompiled with some of the functions it calls replaced."""
    fn = getattr(module, f"_{name}")
    g = dict(fn.__globals__)
    g.update({k: numba.njit(inline="always")(v) for k, v in swap.items()})
    return numba.njit(types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__))


def direct(kernel, cfg):
    dt = cfg.period_s
    Ad, Bd = MODEL.zoh(dt)
    AB = np.ascontiguousarray(np.hstack([Ad, Bd[:, None]]))
    maps = channel_outputs(MODEL, cfg)
    C = np.array([m.C for m in maps]).reshape(len(maps), -1)
    d = np.array([m.d for m in maps])
    g = cfg.gains
    ticks = 300
    X, tau, I = np.empty((ticks + 1, AB.shape[0])), np.empty(ticks + 1), np.empty((ticks + 1, len(maps)))
    n2 = AB.shape[0]
    m = np.empty(metrics.SIZE)
    kernel(AB, C, d, g.kp_nm_per_rad, g.kv_nms_per_rad, np.array(g.kf), np.array([np.inf]), cfg.theta_f_rad, 3.0, dt, True,
           np.zeros(n2), ticks, X, tau, I, True, m, np.zeros(n2), np.zeros(n2), np.zeros((n2, n2)),
           0.0, 0.0, direct_jit._no_hub(MODEL.n_dof, np.eye(n2 + 1)[n2]), np.zeros((0, len(maps))), direct_jit.watch_args(cfg))  # (the ideal hub: the feedthrough is the held torque, no resolution or slew)
    return tau[:ticks], I[:ticks]


def shared(kernel):
    cases = [Case(channels=(Channel("strain", 0.0, kf),)) for kf in np.linspace(0, 1000, sweep_jit.LANES)]
    dt, _, Ad, Bd, C, D, TIP, S0, M, K = _plant_arrays(cases, "amm", 4, 8)
    out = np.zeros((len(cases), sweep_jit.OUT))
    dead = np.zeros(len(cases), dtype=np.bool_)
    col = lambda a: np.ascontiguousarray(np.array([getattr(c, a) for c in cases], dtype=float))  # noqa: E731
    kf = np.ascontiguousarray(np.array([[c.channels[0].kf for c in cases]]))
    kernel(Ad[0], Bd[0], C[0], D[0], TIP[0], S0[0], K[0], M[0], col("kp"), col("kv"), kf, col("theta_f"), col("torque_limit"),
           np.zeros(len(cases)), np.zeros(len(cases), dtype=np.int64), 2000, dt, out, dead)
    return out


CFG = FirmwareConfig(gains=Gains(14.58, 5.83, (Channel("strain", 0.0, 500.0),)))


@pytest.mark.parametrize("name,fake", [
    ("increment", lambda i, f, step: i + 2.0 * f * step),
    ("channel_term", lambda kf, f, i: 0.5 * kf * f * i),
    ("raw_torque", lambda kp, kv, e, thd, s: -kp * e - 0.5 * kv * thd - s),
    ("saturate", lambda raw, lim: min(max(raw, -0.5 * lim), 0.5 * lim)),
])
def test_the_direct_kernel_follows_the_law(name, fake):
    ref = direct(direct_jit.kernel, CFG)
    swapped = direct(rebuilt(direct_jit, "kernel", **{name: fake}), CFG)
    assert not np.allclose(ref[0], swapped[0]) or not np.allclose(ref[1], swapped[1])
    same = direct(rebuilt(direct_jit, "kernel", **{name: getattr(law, name)}), CFG)  # and the real one gives the same
    np.testing.assert_array_equal(ref[0], same[0])


@pytest.mark.parametrize("name,fake,column", [
    ("raw_torque", lambda kp, kv, e, thd, s: -kp * e - 0.5 * kv * thd - s, 0),  # the settling time moves
    ("v_ctrl", lambda kp, e, v_int: -kp * e * e, 6),  # V's rise moves
    ("observe", None, 0),  # the settling time moves
])
def test_the_sweep_kernel_follows_the_law_v_and_the_metrics(name, fake, column):
    if name == "observe":
        def fake(m, theta, tip, strain, tau, v, theta_f):  # a 4 % band instead of 2 %
            k = m[0]
            if abs(theta - theta_f) > 0.04 * abs(theta_f):
                m[1] = k
            m[0] = k + 1.0
    ref = shared(sweep_jit.kernel_shared)
    swapped = shared(rebuilt(sweep_jit, "kernel_shared", **{name: fake}))
    assert not np.allclose(ref[:, column], swapped[:, column])


def test_the_metrics_state_is_what_the_kernels_and_python_share():
    m = [0.0] * metrics.SIZE
    metrics.start(m)
    for th in (0.0, 0.3, 0.505, 0.5):
        metrics.observe(m, th, th, 0.0, 1.0, 1.0, 0.5)
    out = [0.0] * len(metrics.KEYS)
    metrics.result(m, 0.1, 0.5, out)
    assert dict(zip(metrics.KEYS, out))["theta_settle_s"] == pytest.approx(0.2)  # 0.505 is inside a 2 % band of 0.5
