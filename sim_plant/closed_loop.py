"""The continuous-time closed loop of controller (10) on a truncated plant, through scipy's
solve_ivp: the reference the sampled firmware is compared with, and the paper's study.

Augmented state z = [x, I_1..I_N, W, D]:  x' = A x + B tau,  I_i' = thetadot f_i,  W' = tau thetadot,
D' = kv thetadot^2.  W is the work of the motor, so E(t) - E(0) = W(t) checks identity (13)/(17);
D is the dissipation of Theorem 1, so V(t) - V(0) = -D(t).  Both are integrated with the state,
to the integrator's tolerance.
An acceleration channel has a direct feedthrough f = C x + d tau, so the loop is algebraic;
it is solved exactly: tau = (tau_0 - sum kf I C x) / (1 + sum kf I d).
"""
from __future__ import annotations

from dataclasses import dataclass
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
    sensor: Callable[[float, np.ndarray], np.ndarray] | None = None,
    velocity: Callable[[float, float], float] | None = None,
    max_step: float = np.inf,
) -> tuple[Trajectory, "Quadratures"]:
    """Integrate the closed loop (or, with `torque`, the open loop under tau(t)).

    `sensor(t, f)` corrupts the measurements (noise, quantization); the controller uses the same
    corrupted sample in its multiplier and its integrand, as Remark 4 requires.  `velocity(t, v)`
    corrupts the controller's velocity (kv term and integrand) - the case that breaks Theorem 1.

    Returns the trajectory on a grid of dt_out and the quadratures W(t), D(t) on the same grid."""
    n = model.n_dof
    A, B = model.A, model.B
    maps = [model.output(kind, x) for kind, x, _ in channels]
    C = np.array([m.C for m in maps]).reshape(len(maps), 2 * n)
    d = np.array([m.d for m in maps])
    kf = np.array([k for *_, k in channels], dtype=float)
    N = len(channels)

    def law(t, x, I):
        v = x[n] if velocity is None else velocity(t, x[n])
        tau0 = -kp * (x[0] - theta_f) - kv * v
        g = kf * I
        if sensor is None:
            return (tau0 - g @ (C @ x)) / (1.0 + g @ d), v
        if np.any(d != 0):
            raise ValueError("a sensor model with an acceleration channel makes the loop implicit")
        return tau0 - g @ sensor(t, C @ x), v

    def rhs(t, z):
        x, I = z[: 2 * n], z[2 * n : 2 * n + N]
        if torque is None:
            tau, v = law(t, x, I)
        else:
            tau, v = torque(t), x[n]
        f = C @ x + d * tau
        if sensor is not None:
            f = sensor(t, f)
        return np.concatenate([A @ x + B * tau, v * f, [tau * x[n], kv * x[n] * x[n]]])

    z0 = np.zeros(2 * n + N + 2)
    if x0 is not None:
        z0[: 2 * n] = x0
    t_eval = np.linspace(0.0, duration, int(round(duration / dt_out)) + 1)
    sol = solve_ivp(rhs, (0.0, duration), z0, method=method, t_eval=t_eval, rtol=rtol, atol=atol, max_step=max_step)
    if not sol.success:
        raise RuntimeError(f"closed-loop integration failed: {sol.message}")
    Z = sol.y.T
    X, I, W, D = Z[:, : 2 * n], Z[:, 2 * n : 2 * n + N], Z[:, -2], Z[:, -1]
    if torque is not None:
        tau = np.array([torque(t) for t in sol.t])
    else:
        tau = np.array([law(t, x, i)[0] for t, x, i in zip(sol.t, X, I)])
    tr = Trajectory(model=model, t=sol.t, X=X, tau=tau, integrals=I, kp=kp, kf=tuple(kf), theta_f=theta_f)
    return tr, Quadratures(W, D)


@dataclass(frozen=True, eq=False)
class Quadratures:
    work: np.ndarray  # integral of tau thetadot dt, J
    dissipation: np.ndarray  # integral of kv thetadot^2 dt, J
