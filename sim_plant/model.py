"""The discretised plant M q'' + D q' + K q = b tau, its outputs and its exact ZOH step.

q = [theta, flexible coordinates]; the state is x = [q, q'].  Both discretisations (assumed
modes, finite elements) produce this one object, so everything downstream is shared.
"""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from functools import cached_property
from typing import Callable

import numpy as np
import scipy.linalg

from .params import BeamParams, ParameterError, check_count

# Measurement kinds of Lemma 1: which derivative of y the channel reads (acceleration is special).
DERIVATIVE = {"deflection": 0, "rotation": 1, "strain": 2, "shear": 3}
KINDS = tuple(DERIVATIVE) + ("acceleration",)
MODELS = ("amm", "fem")
# Building the assumed-modes plant costs about 2 s at 30 modes and grows steeply beyond (13 s at
# 60); 400 Hermite elements is 800 degrees of freedom, whose ZOH is still quick.
MAX_MODES = 30
MAX_ELEMENTS = 400


@dataclass(frozen=True)
class ModelConfig:
    """Which discretisation, and how fine: the one place these limits are checked."""

    kind: str = "amm"  # assumed modes (exact eigenfunctions) or fem (Hermite finite elements)
    modes: int = 4  # assumed modes (amm); with fem, how many modes are reported
    elements: int = 8  # finite elements (fem)

    def __post_init__(self) -> None:
        if self.kind not in MODELS:
            raise ParameterError(f"model kind must be one of {', '.join(MODELS)}, got {self.kind!r}")
        check_count("modes", self.modes, 1, MAX_MODES)
        check_count("elements", self.elements, 1, MAX_ELEMENTS)


@dataclass(frozen=True)
class OutputMap:
    """A linear measurement m = C @ x + d * tau of the plant state x and the held torque."""

    C: np.ndarray
    d: float = 0.0

    def __call__(self, x: np.ndarray, tau: float) -> float:
        return float(self.C @ x) + self.d * tau  # (one numpy call: numpy scalars' arithmetic is slow)


@dataclass(frozen=True, eq=False)
class PlantModel:
    params: BeamParams
    M: np.ndarray
    D: np.ndarray
    K: np.ndarray
    b: np.ndarray
    field: Callable[[np.ndarray, int], np.ndarray]  # y^(d)(x) per flexible coordinate
    kind: str
    clamped_omega: np.ndarray = dc_field(default_factory=lambda: np.zeros(0))

    @property
    def n_dof(self) -> int:
        return self.M.shape[0]

    @cached_property
    def M_inv(self) -> np.ndarray:
        return np.linalg.inv(self.M)

    @cached_property
    def A(self) -> np.ndarray:
        n = self.n_dof
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -self.M_inv @ self.K
        A[n:, n:] = -self.M_inv @ self.D
        return A

    @cached_property
    def B(self) -> np.ndarray:
        return np.concatenate([np.zeros(self.n_dof), self.M_inv @ self.b])

    def zoh(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact discretisation for a torque held over dt: x[k+1] = Ad x[k] + Bd tau[k]."""
        if not dt > 0:
            raise ParameterError(f"sample period must be > 0 s, got {dt!r}")
        n2 = 2 * self.n_dof
        aug = np.zeros((n2 + 1, n2 + 1))
        aug[:n2, :n2] = self.A * dt
        aug[:n2, n2] = self.B * dt
        E = scipy.linalg.expm(aug)
        return E[:n2, :n2], E[:n2, n2].copy()

    def hub_beam_frequencies(self) -> np.ndarray:
        """Natural frequencies (rad/s) of the free hub-beam system, rigid-body mode excluded."""
        w2 = scipy.linalg.eigh(self.K, self.M, eigvals_only=True)
        w2 = np.sort(w2)[1:]  # the first is the rigid rotation (0 up to round-off)
        return np.sqrt(np.clip(w2, 0.0, None))

    # ---- outputs -------------------------------------------------------------------------
    def _q_row(self, x: float, d: int) -> np.ndarray:
        row = np.zeros(self.n_dof)
        row[1:] = self.field(np.array([float(x)]), d)[0]
        return row

    def output(self, kind: str, x: float) -> OutputMap:
        """The measurement of Lemma 1 at location x: y, y', y'', y''' or the inertial acceleration
        a(x) = x theta'' + y''(x) (a direct feedthrough of tau in any truncated model)."""
        L = self.params.length_m
        if kind not in KINDS:
            raise ParameterError(f"unknown measurement kind {kind!r} (known: {', '.join(KINDS)})")
        if not (0.0 <= x <= L):
            raise ParameterError(f"measurement location must be in [0, {L}] m, got {x!r}")
        n = self.n_dof
        if kind != "acceleration":
            return OutputMap(np.concatenate([self._q_row(x, DERIVATIVE[kind]), np.zeros(n)]))
        row = self._q_row(x, 0)
        row[0] = x
        acc_state = self.A[n:, :]  # q'' = A[n:] x + B[n:] tau
        return OutputMap(row @ acc_state, float(row @ self.B[n:]))

    def tip_position(self, X: np.ndarray) -> np.ndarray:
        """p(L, t) = L theta + y(L, t) for states X (..., 2n)."""
        row = self._q_row(self.params.length_m, 0)
        row[0] = self.params.length_m
        return X[..., : self.n_dof] @ row

    def kinetic_energy(self, X: np.ndarray) -> np.ndarray:
        """E_k of (1): hub, beam and payload, for states X (..., 2n)."""
        v = X[..., self.n_dof :]
        return 0.5 * np.einsum("...i,ij,...j->...", v, self.M, v)

    def potential_energy(self, X: np.ndarray) -> np.ndarray:
        """E_p of (2): EI/2 int y''^2 dx."""
        q = X[..., : self.n_dof]
        return 0.5 * np.einsum("...i,ij,...j->...", q, self.K, q)

    def energy(self, X: np.ndarray) -> np.ndarray:
        """E_k + E_p of (1)-(2) for states X (..., 2n)."""
        return self.kinetic_energy(X) + self.potential_energy(X)

    def base_moment(self, X: np.ndarray) -> np.ndarray:
        """EI y''(0, t) in N m."""
        return self.params.flexural_rigidity_nm2 * (X[..., : self.n_dof] @ self._q_row(0.0, 2))


def build_model(params: BeamParams, model: str = "amm", modes: int = 4, elements: int | None = None) -> PlantModel:
    """The plant by name: 'amm' (modes assumed modes) or 'fem' (elements Hermite elements)."""
    from .amm import build_amm
    from .fem import build_fem

    if model not in MODELS:
        raise ParameterError(f"unknown plant model {model!r} (known: {', '.join(MODELS)})")
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise"):  # (underflow, decaying terms going to 0, is fine)
            m = build_amm(params, modes) if model == "amm" else build_fem(params, elements if elements is not None else max(2 * modes, 8))
        if not (np.isfinite(m.M).all() and np.isfinite(m.K).all()):
            raise FloatingPointError("the mass or stiffness matrix is not finite")
        np.linalg.cholesky(m.M)  # the mass matrix must be positive definite in double precision
        return m
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as e:  # (ValueError: scipy refusing a non-finite matrix)
        # parameters each admissible but together beyond double precision (L = 1e300 m, M_t = 1e300 kg)
        raise ParameterError(f"the plant cannot be discretised ({model}) with these parameters: {type(e).__name__}: {e}") from None
