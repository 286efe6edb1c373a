"""Many closed loops at once: the firmware's control law, vectorised across cases, against the
exact ZOH plant.  Same semantics as `run_direct` with ideal sensors (proven equal by a test):

    tick k:  f = C x_k + d tau_{k-1};  I += f_{k-1} (theta_k - theta_{k-1});
             tau = clip(-kp e - kv thetadot - sum kf f I);  x_{k+1} = Ad x_k + Bd tau

Metrics are accumulated online (O(cases) memory), with the definitions of trajectory.metrics."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from firmware_model import Channel

from .model import build_model
from .params import BeamParams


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


METRIC_ORDER = ("theta_settle_s", "tip_settle_s", "tip_overshoot_pct", "peak_base_strain", "peak_torque", "final_theta_error",
                "lyapunov_max_increase")


def run_batch(cases: Sequence[Case], duration_s: float, model: str = "amm", modes: int = 4, elements: int = 8,
              progress: Callable[[float], None] | None = None, kernel: str = "auto") -> list[dict]:
    """Simulate every case for duration_s; returns one metrics dict per case.

    kernel: 'jit' (numba, the `fast` extra), 'numpy' (vectorised), or 'auto' (jit if numba is
    installed).  Both have the firmware's semantics; only the noise streams differ."""
    from . import sweep_jit

    use_jit = kernel == "jit" or (kernel == "auto" and sweep_jit.kernel is not None)
    if use_jit:
        if sweep_jit.kernel is None:
            raise RuntimeError("kernel='jit' needs numba: pip install 'flexrig[fast]'")
        return _run_jit(list(cases), duration_s, model, modes, elements, progress)
    return _run_numpy(list(cases), duration_s, model, modes, elements, progress)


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
    return [{**{k: float(v) for k, v in zip(METRIC_ORDER, row)}, "faulted": bool(d)} for row, d in zip(out, dead)]


def _run_numpy(cases, duration_s, model, modes, elements, progress):
    dt, shared, Ad, Bd, C, D, TIP, S0, M, K = _plant_arrays(cases, model, modes, elements)
    nc, n2 = len(cases), Ad.shape[1]
    n = n2 // 2
    kp = np.array([c.kp for c in cases])
    kv = np.array([c.kv for c in cases])
    kf = np.array([[ch.kf for ch in c.channels] for c in cases]).reshape(nc, -1)
    tf = np.array([c.theta_f for c in cases])
    lim = np.array([c.torque_limit for c in cases])
    noise = np.array([c.noise for c in cases])
    rng = np.random.default_rng([c.seed for c in cases])
    ticks = int(round(duration_s * cases[0].rate_hz))
    x = np.zeros((nc, n2))
    tau = np.zeros(nc)
    I = np.zeros_like(kf)
    f_prev = np.zeros_like(kf)
    th_prev = np.zeros(nc)
    dead = np.zeros(nc, dtype=bool)  # the firmware would latch TORQUE_INVALID: zero torque from then on
    band = 0.02 * np.abs(tf)
    last_out_th = np.full(nc, -1)
    last_out_tip = np.full(nc, -1)
    max_tip_ratio = np.full(nc, -np.inf)
    peak_strain = np.zeros(nc)
    peak_tau = np.zeros(nc)
    vmin = np.full(nc, np.inf)
    vrise = np.zeros(nc)
    AdT, BdS = (Ad[0].T, Bd[0]) if shared else (Ad, Bd)

    same_ch = _one_wiring(shared, C, D)
    H = np.zeros((nc if not shared else 1, n2, n2))
    H[:, :n, :n], H[:, n:, n:] = (K[:1], M[:1]) if shared else (K, M)
    if shared:
        # one matmul gives tip angle, base strain and the energy form for every case
        R = np.concatenate([TIP[0][:, None], S0[0][:, None]], axis=1)
        H0 = 0.5 * H[0]
        Cs, Ds = C[0].T, D[0]

    def observe(k, x, tau, I):
        th = x[:, 0]
        if shared:
            y = x @ R
            tip, strain = y[:, 0], y[:, 1]
            E = np.einsum("ci,ci->c", x @ H0, x)
        else:
            tip, strain = np.einsum("ci,ci->c", TIP, x), np.einsum("ci,ci->c", S0, x)
            E = 0.5 * np.einsum("ci,cij,cj->c", x, H, x)
        last_out_th[np.abs(th - tf) > band] = k
        last_out_tip[np.abs(tip - tf) > band] = k
        with np.errstate(divide="ignore", invalid="ignore"):
            np.maximum(max_tip_ratio, np.where(tf != 0, tip / tf, -np.inf), out=max_tip_ratio)
        np.maximum(peak_strain, np.abs(strain), out=peak_strain)
        np.maximum(peak_tau, np.abs(tau), out=peak_tau)
        V = E + 0.5 * kp * (th - tf) ** 2 + 0.5 * np.einsum("cj,cj->c", kf * I, I)
        np.minimum(vmin, V, out=vmin)
        np.maximum(vrise, V - vmin, out=vrise)

    step = max(1, ticks // 100)
    any_noise = bool(noise.any())
    for k in range(ticks):
        th = x[:, 0]
        f = x @ Cs + Ds * tau[:, None] if same_ch else np.einsum("cji,ci->cj", C, x) + D * tau[:, None]
        if any_noise:
            f = f + noise[:, None] * rng.standard_normal(f.shape)
        if k > 0:
            I = I + f_prev * (th - th_prev)[:, None]
        raw = -kp * (th - tf) - kv * x[:, n] - np.einsum("cj,cj->c", kf * f, I)
        dead |= ~np.isfinite(raw)
        tau = np.clip(raw, -lim, lim)
        if dead.any():
            tau[dead] = 0.0
        observe(k, x, tau, I)
        f_prev, th_prev = f, th.copy()
        x = x @ AdT + BdS * tau[:, None] if shared else np.einsum("cij,cj->ci", AdT, x) + BdS * tau[:, None]
        if progress and k % step == 0:
            progress(k / ticks)
    observe(ticks, x, tau, I)  # the final state, with the last torque and accumulators (as run_direct)
    out = []
    for i in range(nc):
        def settle(last):
            return 0.0 if last < 0 else min(last + 1, ticks) * dt

        out.append({
            "theta_settle_s": settle(last_out_th[i]),
            "tip_settle_s": settle(last_out_tip[i]),
            "tip_overshoot_pct": float(max(0.0, max_tip_ratio[i] - 1.0) * 100.0) if tf[i] != 0 else 0.0,
            "peak_base_strain": float(peak_strain[i]),
            "peak_torque": float(peak_tau[i]),
            "final_theta_error": float(abs(x[i, 0] - tf[i])),
            "lyapunov_max_increase": float(vrise[i]),
            "faulted": bool(dead[i]),
        })
    if progress:
        progress(1.0)
    return out
