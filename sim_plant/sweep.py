"""Many closed loops at once: the firmware's control law across cases against the exact ZOH plant,
in the compiled kernels (sim_plant/sweep_jit.py).  Same semantics as `run_direct` with ideal
sensors (proven equal by a test):

    tick k:  f = C x_k + d tau_{k-1};  I += f_{k-1} (theta_k - theta_{k-1});
             tau = clip(-kp e - kv thetadot - sum kf f I);  x_{k+1} = Ad x_k + Bd tau

Metrics are accumulated online (O(cases) memory), with their one definition (sim_plant.metrics)."""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from firmware_model import Channel, FirmwareConfig, Gains, Limits

from .metrics import KEYS
from .model import build_model
from .hub import HubConfig
from .params import BeamParams, check_count, check_positive


@dataclass(frozen=True)
class Case:
    params: BeamParams = BeamParams()
    kp: float = 14.58
    kv: float = 5.83
    channels: tuple[Channel, ...] = (Channel(),)
    theta_f: float = 0.5
    rate_hz: float = 1000.0
    noise: float = 0.0  # Gaussian noise on every f sample, in f's unit
    torque_limit: float = 10.0
    seed: int = 0
    hub: HubConfig = HubConfig()  # the hub motor's effects: any on, the case runs in the compiled direct engine (sim_plant.direct_jit)

    def __post_init__(self) -> None:
        # the firmware's own rules for the gains, rate, setpoint and torque limit it would run with
        FirmwareConfig(rate_hz=self.rate_hz, gains=Gains(self.kp, self.kv, self.channels), limits=Limits(torque_limit_nm=self.torque_limit),
                       theta_f_rad=self.theta_f)
        check_positive("noise", self.noise, "(f's unit, RMS)", allow_zero=True)
        check_count("seed", self.seed, 0)


def _plant_arrays(cases: Sequence[Case], model: str, modes: int, elements: int):
    """Per-case Ad, Bd, channel maps, and the metric rows; shared when the plants are equal."""
    cache: dict = {}
    dt = 1.0 / cases[0].rate_hz
    Ad, Bd, C, D, tip, strain0, M, K = [], [], [], [], [], [], [], []
    for c in cases:
        if c.params not in cache:
            cache[c.params] = build_model(c.params, model, modes, elements)
        m = cache[c.params]
        key = (c.params, "zoh")
        if key not in cache:
            cache[key] = m.zoh(dt)
        a, b = cache[key]
        maps = [m.output(ch.kind, ch.location_m) for ch in c.channels]
        n = m.n_dof
        tiprow = np.zeros(2 * n)
        tiprow[:n] = m._q_row(c.params.length_m, 0)
        tiprow[0] = c.params.length_m
        srow = np.zeros(2 * n)
        srow[:n] = m._q_row(0.0, 2)
        Ad.append(a), Bd.append(b), tip.append(tiprow / c.params.length_m), strain0.append(srow), M.append(m.M), K.append(m.K)
        C.append(np.array([mp.C for mp in maps]).reshape(len(maps), 2 * n))
        D.append(np.array([mp.d for mp in maps]))
    shared = len({id(a) for a in Ad}) == 1
    return dt, shared, np.array(Ad), np.array(Bd), np.array(C), np.array(D), np.array(tip), np.array(strain0), np.array(M), np.array(K)


def run_batch(cases: Sequence[Case], duration_s: float, model: str = "amm", modes: int = 4, elements: int = 8,
              progress: Callable[[float], None] | None = None, kernel: str = "auto") -> list[dict]:
    """Simulate every case for duration_s; returns one metrics dict per case (plus 'faulted').

    kernel: 'jit' (the compiled kernels, numba: the sweep kernels for cases with the ideal hub,
    the compiled direct engine case by case for the others), 'firmware' (the firmware object,
    case by case: the reference, hundreds of times slower), or 'auto' (jit when numba imports)."""
    from . import sweep_jit

    if kernel == "jit" and sweep_jit.numba is None:
        raise RuntimeError("kernel='jit' needs numba (pip install numba)")
    if kernel == "firmware" or sweep_jit.numba is None:
        return _run_firmware(list(cases), duration_s, model, modes, elements, progress)
    ideal = [i for i, c in enumerate(cases) if c.hub.ideal]
    if len(ideal) == len(cases):
        return _run_jit(list(cases), duration_s, model, modes, elements, progress)
    out: list = [None] * len(cases)  # the ideal hub's cases in the sweep kernels, the others one by one in the direct one
    if ideal:
        for i, r in zip(ideal, _run_jit([cases[i] for i in ideal], duration_s, model, modes, elements, None)):
            out[i] = r
    real = [i for i in range(len(cases)) if out[i] is None]
    for j, i in enumerate(real):
        out[i] = _run_compiled(cases[i], duration_s, model, modes, elements)
        if progress:
            progress((len(ideal) + j + 1) / len(cases))
    return out


def _one_wiring(shared: bool, C: np.ndarray, D: np.ndarray) -> bool:
    """One plant and one channel wiring for every case."""
    return shared and all(np.array_equal(C[0], c) and np.array_equal(D[0], d) for c, d in zip(C, D))


def _run_jit(cases, duration_s, model, modes, elements, progress):
    from .sweep_jit import OUT, kernel, run_shared

    dt, shared, Ad, Bd, C, D, TIP, S0, M, K = _plant_arrays(cases, model, modes, elements)
    nc, n2 = len(cases), Ad.shape[1]
    n = n2 // 2
    f64 = lambda v: np.ascontiguousarray(np.asarray(v, dtype=float))  # noqa: E731
    kf = f64([[ch.kf for ch in c.channels] for c in cases]).reshape(nc, -1)
    ticks = int(round(duration_s * cases[0].rate_hz))
    kp, kv, tf, lim, noise = (f64([getattr(c, a) for c in cases]) for a in ("kp", "kv", "theta_f", "torque_limit", "noise"))
    seeds = np.array([c.seed for c in cases], dtype=np.int64)
    if _one_wiring(shared, C, D):  # gain, setpoint and noise sweeps: the lane kernel
        out, dead = run_shared(Ad[0], Bd[0], C[0], D[0], TIP[0], S0[0], K[0], M[0], kp, kv, kf, tf, lim, noise, seeds, ticks, dt)
    else:
        H = np.zeros((nc, n2, n2))
        H[:, :n, :n], H[:, n:, n:] = K, M
        out = np.zeros((nc, OUT))
        dead = np.zeros(nc, dtype=np.bool_)
        kernel(f64(Ad), f64(Bd), f64(C), f64(D).reshape(nc, -1), f64(TIP), f64(S0), H, kp, kv, kf, tf, lim, noise, seeds, ticks, dt, out, dead)
    if progress:
        progress(1.0)
    return [{**{k: float(v) for k, v in zip(KEYS, row)}, "faulted": bool(d)} for row, d in zip(out, dead)]


def case_config(c: Case):
    """The firmware configuration a case runs (no tare: the kernels model none; at rest with ideal
    sensors it would find offsets of 0)."""
    from firmware_model import FirmwareConfig, Gains, Limits

    return FirmwareConfig(rate_hz=c.rate_hz, gains=Gains(c.kp, c.kv, c.channels), limits=Limits(c.torque_limit), theta_f_rad=c.theta_f,
                          zero_window_s=0.0)


def _noise(c: Case, ticks: int, nch: int) -> np.ndarray | None:
    """The noise _run_firmware's sensor adds, tick by tick and channel by channel: the case's
    seed's numpy stream, drawn in the same order (a block of draws is the draws one by one)."""
    if c.noise <= 0:
        return None
    return c.noise * np.random.default_rng(c.seed).standard_normal((ticks, nch))


@functools.lru_cache(maxsize=32)
def _model(params: BeamParams, model: str, modes: int, elements: int):
    """One model per plant for the cases that share it (and so their hub's arrays: direct_jit's cache)."""
    return build_model(params, model, modes, elements)


def _run_compiled(c: Case, duration_s, model, modes, elements) -> dict:
    """One case in the compiled direct engine (sim_plant.direct_jit: every hub effect, HubPlant's
    own step), with _run_firmware's noise; a case the engine declines (a tick off the healthy
    path) runs on the firmware object."""
    from .direct_jit import run_direct_compiled
    from .trajectory import metrics

    cfg = case_config(c)
    ticks = int(round(duration_s * c.rate_hz))
    got = run_direct_compiled(_model(c.params, model, modes, elements), cfg, duration_s, hub=c.hub,
                              noise=_noise(c, ticks, len(c.channels)))
    if got is None:
        return _run_firmware([c], duration_s, model, modes, elements, None)[0]
    return {**metrics(got), "faulted": False}


def _run_firmware(cases, duration_s, model, modes, elements, progress):
    """The cases on the firmware object (sim_plant.direct): the reference the kernels equal, and the
    path where numba is missing.  Noise is Gaussian on f with the case's seed (numpy's stream)."""
    from .direct import run_direct
    from .trajectory import metrics

    out = []
    for i, c in enumerate(cases):
        rng = np.random.default_rng(c.seed)
        sensor = None
        if c.noise > 0:
            def sensor(theta, thetadot, f, rng=rng, sigma=c.noise):
                return theta, thetadot, tuple(v + sigma * rng.standard_normal() for v in f)
        run = run_direct(build_model(c.params, model, modes, elements), case_config(c), duration_s, sensor=sensor, hub=c.hub)
        out.append({**metrics(run.trajectory), "faulted": run.firmware.state.name != "RUNNING"})
        if progress:
            progress((i + 1) / len(cases))
    return out
