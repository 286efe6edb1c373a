"""Assumed-modes discretisation of the PDE (3)-(8) with the exact clamped-tip-mass eigenfunctions.

y(x, t) = sum_i phi_i(x) q_i(t), where phi_i are the eigenfunctions of the beam clamped at the
hub (5)-(6), free of moment at the tip (7), and carrying the tip mass (8). They are orthonormal
under the mass inner product  int rho phi_i phi_j dx + M_t phi_i(L) phi_j(L) = delta_ij, and
int EI phi_i'' phi_j'' dx = omega_i^2 delta_ij.
"""
from __future__ import annotations

import functools

import numpy as np
from scipy.optimize import brentq

from .model import PlantModel
from .params import BeamParams, ParameterError


def characteristic(lam: np.ndarray | float, mu: float) -> np.ndarray | float:
    """The clamped-tip-mass frequency equation divided by cosh(lam), so it stays bounded:
    1 + cos(l) cosh(l) + l mu (cos(l) sinh(l) - sin(l) cosh(l)) = 0, mu = M_t / (rho L)."""
    lam = np.asarray(lam, dtype=float)
    return 1.0 / np.cosh(lam) + np.cos(lam) + lam * mu * (np.cos(lam) * np.tanh(lam) - np.sin(lam))


def clamped_roots(n_modes: int, mass_ratio: float) -> np.ndarray:
    """The first n_modes roots beta_i L of the characteristic equation, for a tip mass ratio >= 0."""
    if n_modes < 1:
        raise ParameterError(f"modes must be >= 1, got {n_modes}")
    # Root k lies below (k + 1/2) pi for every mass ratio; scan for sign changes, then bracket.
    grid = np.concatenate([np.geomspace(1e-4, 0.5, 400), np.arange(0.5, (n_modes + 1.0) * np.pi, 2e-3)])
    g = characteristic(grid, mass_ratio)
    idx = np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0][:n_modes]
    if len(idx) < n_modes:
        raise ParameterError(f"could not bracket {n_modes} eigenvalues for tip mass ratio {mass_ratio}")
    return np.array([brentq(characteristic, grid[i], grid[i + 1], args=(mass_ratio,), xtol=1e-14, rtol=1e-15) for i in idx])


class ClampedModes:
    """Eigenfunction values phi_i^(d)(x), written in a form that does not cancel catastrophically
    for large beta L (cosh - sigma sinh is evaluated through decaying exponentials)."""

    def __init__(self, params: BeamParams, n_modes: int):
        self.params = params
        L = params.length_m
        self.lam = clamped_roots(n_modes, params.tip_mass_kg / (params.linear_density_kg_per_m * L))
        self.beta = self.lam / L
        lam = self.lam
        self.sigma = (np.cosh(lam) + np.cos(lam)) / (np.sinh(lam) + np.sin(lam))
        # (1 - sigma) e^{beta x} == c_plus * e^{beta (x - L)}, with c_plus bounded.
        self.c_plus = (np.sin(lam) - np.cos(lam) - np.exp(-lam)) * 2.0 / (1.0 - np.exp(-2 * lam) + 2 * np.sin(lam) * np.exp(-lam))
        self.scale = np.ones_like(lam)
        self.scale = 1.0 / np.sqrt(self._modal_mass())

    def _raw(self, x: np.ndarray, d: int) -> np.ndarray:
        """Unnormalised phi^(d) at points x: shape (len(x), n_modes)."""
        x = np.asarray(x, dtype=float)[:, None]
        b, s, L = self.beta, self.sigma, self.params.length_m
        ep = self.c_plus * np.exp(b * (x - L))  # (1 - sigma) e^{bx}
        em = (1.0 + s) * np.exp(-b * x)  # (1 + sigma) e^{-bx}
        A, B = 0.5 * (ep + em), 0.5 * (ep - em)
        c, sn = np.cos(b * x), np.sin(b * x)
        terms = (A - c + s * sn, B + sn + s * c, A + c - s * sn, B - sn - s * c)
        return b**d * terms[d]

    def _modal_mass(self) -> np.ndarray:
        p = self.params
        xg, wg = gauss_points(p.length_m, 40 * len(self.lam) + 80)
        phi = self._raw(xg, 0)
        tip = self._raw(np.array([p.length_m]), 0)[0]
        return p.linear_density_kg_per_m * (wg @ phi**2) + p.tip_mass_kg * tip**2

    def values(self, x, d: int = 0) -> np.ndarray:
        """Mass-normalised phi_i^(d)(x), shape (len(x), n_modes)."""
        return self._raw(np.atleast_1d(x), d) * self.scale

    @property
    def omega(self) -> np.ndarray:
        """Clamped natural frequencies in rad/s: omega_i = (beta_i)^2 sqrt(EI / rho)."""
        p = self.params
        return self.beta**2 * np.sqrt(p.flexural_rigidity_nm2 / p.linear_density_kg_per_m)


def gauss_points(length: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, length]."""
    xi, w = _legendre(n)
    return 0.5 * length * (xi + 1.0), 0.5 * length * w


@functools.lru_cache(maxsize=16)
def _legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """numpy's nodes and weights on [-1, 1], computed once per order: an eigenproblem of order n
    (tens of milliseconds at the orders used here), the same for every beam (a sweep over
    plants builds hundreds)."""
    xi, w = np.polynomial.legendre.leggauss(n)
    xi.setflags(write=False)
    w.setflags(write=False)
    return xi, w


def build_amm(params: BeamParams, n_modes: int = 4) -> PlantModel:
    """M q'' + D q' + K q = b tau with q = [theta, q_1..q_n] (Section II energies (1)-(2))."""
    modes = ClampedModes(params, n_modes)
    L, rho, Mt = params.length_m, params.linear_density_kg_per_m, params.tip_mass_kg
    xg, wg = gauss_points(L, 40 * n_modes + 80)
    phi = modes.values(xg, 0)
    tip = modes.values(L, 0)[0]
    n = n_modes + 1
    M = np.zeros((n, n))
    M[0, 0] = params.rigid_inertia_kgm2
    coupling = rho * (wg * xg) @ phi + Mt * L * tip  # int rho x phi + M_t L phi(L)
    M[0, 1:] = M[1:, 0] = coupling
    M[1:, 1:] = rho * phi.T @ (wg[:, None] * phi) + Mt * np.outer(tip, tip)
    omega = modes.omega
    K = np.zeros((n, n))
    K[1:, 1:] = np.diag(omega**2)
    D = np.zeros((n, n))
    D[1:, 1:] = np.diag(2.0 * params.damping_ratio * omega)
    b = np.zeros(n)
    b[0] = 1.0

    return PlantModel(params=params, M=M, D=D, K=K, b=b, field=modes.values, kind="amm", clamped_omega=omega)
