"""The continuous-time closed loop of controller (10) on a truncated plant, through scipy's
solve_ivp: the reference the sampled firmware is compared with, and the paper's study.

Augmented state z = [x, I_1..I_N, W]:  x' = A x + B tau,  I_i' = thetadot f_i,  W' = tau thetadot
(W is the work of the motor, so E(t) - E(0) = W(t) checks identity (13)/(17)).
An acceleration channel has a direct feedthrough f = C x + d tau, so the loop is algebraic;
it is solved exactly: tau = (tau_0 - sum kf I C x) / (1 + sum kf I d).
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp

from .model import PlantModel
from .trajectory import Trajectory


def simulate_continuous(
    model: PlantModel,
    kp: float,
    kv: float,
    channels: Sequence[tuple[str, float, float]],  # (kind, location_m, kf)
    theta_f: float,
    duration: float = 10.0,
    dt_out: float = 1e-3,
    x0: np.ndarray | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    method: str = "RK45",
    torque: Callable[[float], float] | None = None,
) -> tuple[Trajectory, np.ndarray]:
    """Integrate the closed loop (or, with `torque`, the open loop under tau(t)).

    Returns the trajectory on a grid of dt_out and the motor work W(t) on the same grid."""
    n = model.n_dof
    A, B = model.A, model.B
    maps = [model.output(kind, x) for kind, x, _ in channels]
    C = np.array([m.C for m in maps]).reshape(len(maps), 2 * n)
    d = np.array([m.d for m in maps])
    kf = np.array([k for *_, k in channels], dtype=float)
    N = len(channels)

    def law(x, I):
        tau0 = -kp * (x[0] - theta_f) - kv * x[n]
        g = kf * I
        return (tau0 - g @ (C @ x)) / (1.0 + g @ d)

    def rhs(t, z):
        x, I = z[: 2 * n], z[2 * n : 2 * n + N]
        tau = law(x, I) if torque is None else torque(t)
        f = C @ x + d * tau
        return np.concatenate([A @ x + B * tau, x[n] * f, [tau * x[n]]])

    z0 = np.zeros(2 * n + N + 1)
    if x0 is not None:
        z0[: 2 * n] = x0
    t_eval = np.linspace(0.0, duration, int(round(duration / dt_out)) + 1)
    sol = solve_ivp(rhs, (0.0, duration), z0, method=method, t_eval=t_eval, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"closed-loop integration failed: {sol.message}")
    Z = sol.y.T
    X, I, W = Z[:, : 2 * n], Z[:, 2 * n : 2 * n + N], Z[:, -1]
    if torque is not None:
        tau = np.array([torque(t) for t in sol.t])
    else:
        tau0 = -kp * (X[:, 0] - theta_f) - kv * X[:, n]
        g = I * kf
        tau = (tau0 - np.einsum("ti,ti->t", g, X @ C.T)) / (1.0 + g @ d)
    tr = Trajectory(model=model, t=sol.t, X=X, tau=tau, integrals=I, kp=kp, kf=tuple(kf), theta_f=theta_f)
    return tr, W
