"""What a real hub does to the paper's five cases (`flexrig paper --hub RIGFILE`): each case run by
the firmware object on the sampled plant (1 kHz, torque limit 10 N m, no tare window), once with
the ideal hub, once per effect group of the rig file's [hub] alone, once with all of them.

Reported per case and hub: the steady-state hub error |theta(T) - theta_f| against the Coulomb/kp
bound (the static friction over kp: a PD-held hub may stick anywhere inside it), the tip's
overshoot, the hub's and tip's 2 % settling times, and the sampled-data gain margin: the factor on
(kp, kv) at which the sampled loop, linearised at rest (the strain term kf f I is second order
there) with the drive's current-loop lag, loses stability."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import scipy.linalg

from .hub import EFFECTS, HubConfig
from .model import build_model
from .paper import CASES, DURATION, THETA_F
from .params import BeamParams

RATE_HZ = 1000.0
VARIANTS = ("ideal",) + tuple(EFFECTS) + ("all",)


def variant(hub: HubConfig, name: str) -> HubConfig:
    return HubConfig() if name == "ideal" else hub if name == "all" else hub.only(name)


def case_config(name: str):
    from firmware_model import Channel, FirmwareConfig, Gains, Limits

    kp, kv, kf = CASES[name]
    channels = (Channel("strain", 0.0, kf),) if kf > 0 else ()
    return FirmwareConfig(rate_hz=RATE_HZ, gains=Gains(kp, kv, channels), limits=Limits(torque_limit_nm=10.0), theta_f_rad=THETA_F,
                          zero_window_s=0.0)


def run_one(job: tuple[str, str, HubConfig]) -> dict:
    from .direct import run_direct

    case, name, hub = job
    model = build_model(BeamParams(), "amm", 4)
    cfg = case_config(case)
    run = run_direct(model, cfg, DURATION, hub=variant(hub, name), history=False)
    m = dict(run.metrics)
    kp = cfg.gains.kp_nm_per_rad
    h = variant(hub, name)
    m.update(coulomb_bound_rad=h.static_nm / kp, gain_margin=gain_margin(model, cfg, h), state=run.firmware.state.name)
    return m


def gain_margin(model, cfg, hub: HubConfig) -> float:
    """The largest factor a on (kp, kv) with the sampled loop, linearised at rest, stable (spectral
    radius <= 1); the current loop's lag and the motor's inertia included, friction, cogging and
    play (not linear) left out."""
    n = model.n_dof
    M = model.M.copy()
    M[0, 0] += hub.motor_inertia_kgm2 * hub.gear_ratio ** 2
    Minv = np.linalg.inv(M)
    lag = hub.current_loop_bandwidth_hz > 0
    nx = 2 * n + lag
    A = np.zeros((nx, nx))
    B = np.zeros(nx)
    A[:n, n:2 * n] = np.eye(n)
    D = model.D.copy()
    D[0, 0] += hub.viscous_friction_nms_per_rad
    A[n:2 * n, :n] = -Minv @ model.K
    A[n:2 * n, n:2 * n] = -Minv @ D
    if lag:
        w = 2 * math.pi * hub.current_loop_bandwidth_hz
        A[n:2 * n, 2 * n] = Minv @ model.b
        A[2 * n, 2 * n] = -w
        B[2 * n] = w
    else:
        B[n:2 * n] = Minv @ model.b
    dt = cfg.period_s
    aug = np.zeros((nx + 1, nx + 1))
    aug[:nx, :nx], aug[:nx, nx] = A * dt, B * dt
    E = scipy.linalg.expm(aug)
    Ad, Bd = E[:nx, :nx], E[:nx, nx]
    g = cfg.gains
    Kfb = np.zeros(nx)
    Kfb[0], Kfb[n] = -g.kp_nm_per_rad, -g.kv_nms_per_rad

    def radius(a: float) -> float:
        return float(np.abs(np.linalg.eigvals(Ad + a * np.outer(Bd, Kfb))).max())

    lo, hi = 1.0, 2.0
    if radius(lo) > 1.0 + 1e-9:
        return 0.0
    while radius(hi) <= 1.0 + 1e-9 and hi < 1e6:
        lo, hi = hi, 2 * hi
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) <= 1.0 + 1e-9 else (lo, mid)
    return lo


def run_hub_study(hub: HubConfig, out: Path, workers: int = 2) -> dict:
    jobs = [(c, v, hub) for c in CASES for v in VARIANTS]
    if workers <= 1:
        rows = [run_one(j) for j in jobs]
    else:
        from .workers import worker_pool

        with worker_pool(workers) as pool:
            rows = pool.map(run_one, jobs)
    table = {c: {} for c in CASES}
    for (c, v, _), m in zip(jobs, rows):
        table[c][v] = m
    out.mkdir(parents=True, exist_ok=True)
    (out / "hub-study.json").write_text(json.dumps(table, indent=2) + "\n")
    write_figure(table, out / "hub-study.png")
    return table


COLUMNS = (("final_theta_error", "e_ss rad", "{:.2e}"), ("coulomb_bound_rad", "Fs/kp rad", "{:.2e}"), ("tip_overshoot_pct", "tip os %", "{:.2f}"),
           ("theta_settle_s", "hub 2% s", "{:.2f}"), ("tip_settle_s", "tip 2% s", "{:.2f}"), ("gain_margin", "margin x", "{:.1f}"))


def format_hub_table(table: dict) -> str:
    head = f"{'case':8s}{'hub':14s}" + "".join(f"{h:>12s}" for _, h, _ in COLUMNS)
    rows = [head]
    for c, per in table.items():
        for v, m in per.items():
            rows.append(f"{c:8s}{v:14s}" + "".join(f"{f.format(m[k]):>12s}" for k, _, f in COLUMNS))
    return "\n".join(rows)


def write_figure(table: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(table)
    fig, ax = plt.subplots(1, 3, figsize=(13, 4.2), dpi=100)
    x = np.arange(len(cases))
    width = 0.8 / len(VARIANTS)
    for i, v in enumerate(VARIANTS):
        off = x - 0.4 + (i + 0.5) * width
        ax[0].bar(off, [table[c][v]["final_theta_error"] for c in cases], width, label=v, color=f"C{i}")
        ax[1].bar(off, [table[c][v]["tip_overshoot_pct"] for c in cases], width, color=f"C{i}")
        ax[2].bar(off, [table[c][v]["theta_settle_s"] for c in cases], width, color=f"C{i}")
    bound = [table[c]["all"]["coulomb_bound_rad"] for c in cases]
    ax[0].scatter(x, bound, marker="_", s=900, color="k", zorder=3, label="static friction / kp")
    ax[0].set_yscale("log")
    ax[0].set_ylabel("steady-state hub error |theta(10 s) - theta_f| (rad)")
    ax[1].set_ylabel("tip overshoot (%)")
    ax[2].set_ylabel("hub 2 % settling time (s)")
    for a in ax:
        a.set_xticks(x, cases)
        a.grid(True, axis="y", alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.suptitle("The paper's five cases on a real hub (each effect of the rig file's [hub] alone, then all)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
