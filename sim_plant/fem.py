"""Finite-element discretisation: Hermite-cubic Euler-Bernoulli elements in the rotating frame,
hub angle as the first DOF.  An independent check on the assumed-modes model."""
from __future__ import annotations

import numpy as np
import scipy.linalg

from .model import PlantModel
from .params import BeamParams, ParameterError

_XI, _W = np.polynomial.legendre.leggauss(4)  # exact for the degree-6 mass integrand
_XI, _W = 0.5 * (_XI + 1.0), 0.5 * _W


def hermite(xi: np.ndarray, l: float, d: int) -> np.ndarray:
    """d-th x-derivative of the 4 Hermite shape functions at xi in [0, 1]: shape (len(xi), 4)."""
    xi = np.asarray(xi, dtype=float)
    if d == 0:
        N = [1 - 3 * xi**2 + 2 * xi**3, l * (xi - 2 * xi**2 + xi**3), 3 * xi**2 - 2 * xi**3, l * (-xi**2 + xi**3)]
    elif d == 1:
        N = [(-6 * xi + 6 * xi**2) / l, 1 - 4 * xi + 3 * xi**2, (6 * xi - 6 * xi**2) / l, -2 * xi + 3 * xi**2]
    elif d == 2:
        N = [(-6 + 12 * xi) / l**2, (-4 + 6 * xi) / l, (6 - 12 * xi) / l**2, (-2 + 6 * xi) / l]
    elif d == 3:
        one = np.ones_like(xi)
        N = [12 / l**3 * one, 6 / l**2 * one, -12 / l**3 * one, 6 / l**2 * one]
    else:
        raise ValueError(d)
    return np.stack(N, axis=-1)


def build_fem(params: BeamParams, elements: int = 8) -> PlantModel:
    if elements < 1:
        raise ParameterError(f"elements must be >= 1, got {elements}")
    L, EI, rho, Mt = params.length_m, params.flexural_rigidity_nm2, params.linear_density_kg_per_m, params.tip_mass_kg
    l = L / elements
    nf = 2 * elements  # (w, w') at nodes 1..E; node 0 is clamped by (5)-(6)
    n = nf + 1
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    N0, N2 = hermite(_XI, l, 0), hermite(_XI, l, 2)
    Me = rho * l * (N0.T * _W) @ N0
    Ke = EI * l * (N2.T * _W) @ N2
    for e in range(elements):
        dofs = np.arange(2 * e - 2, 2 * e + 2) + 1  # global indices (theta is 0)
        keep = dofs >= 1
        x = e * l + l * _XI
        ce = rho * l * (_W * x) @ N0  # int rho x N dx: coupling with theta
        g = dofs[keep]
        M[np.ix_(g, g)] += Me[np.ix_(keep, keep)]
        K[np.ix_(g, g)] += Ke[np.ix_(keep, keep)]
        M[0, g] += ce[keep]
        M[g, 0] += ce[keep]
    tip = n - 2  # w at the last node
    M[0, 0] = params.rigid_inertia_kgm2
    M[tip, tip] += Mt
    M[0, tip] += Mt * L
    M[tip, 0] += Mt * L
    D = np.zeros((n, n))
    Mff, Kff = M[1:, 1:], K[1:, 1:]
    w2, Phi = scipy.linalg.eigh(Kff, Mff)  # mass-normalised clamped modes
    omega = np.sqrt(w2)
    if params.damping_ratio > 0:
        # Modal damping on the clamped modes, the same definition the assumed-modes model uses.
        D[1:, 1:] = Mff @ Phi @ np.diag(2 * params.damping_ratio * omega) @ Phi.T @ Mff
    b = np.zeros(n)
    b[0] = 1.0

    return PlantModel(params=params, M=M, D=D, K=K, b=b, field=FemField(elements, l), kind="fem", clamped_omega=omega)


class FemField:
    """y^(d)(x) as a row over the nodal DOFs: the element's Hermite functions (picklable)."""

    def __init__(self, elements: int, l: float):
        self.elements, self.l = elements, l

    def __call__(self, x, d: int) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        E, l = self.elements, self.l
        e = np.clip((x / l).astype(int), 0, E - 1)
        xi = x / l - e
        out = np.zeros((len(x), 2 * E))
        H = hermite(xi, l, d)
        for j in range(4):
            col = 2 * e - 2 + j  # columns of the element's (w, w') at its two nodes; node 0 is clamped
            ok = col >= 0
            out[np.nonzero(ok)[0], col[ok]] = H[ok, j]
        return out
