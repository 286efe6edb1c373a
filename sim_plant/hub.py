"""The hub motor as a real one (issue 21): bearing and gear friction (Coulomb, viscous, Stribeck)
with an exact stick phase, the drive's current loop (first-order lag, torque quantum, slew limit),
cogging torque as a harmonic series in the motor angle, and gear backlash with a contact stiffness.

Every effect is off by default (HubConfig() is the paper's ideal hub, stepped by the plain ZohPlant,
so the paper's figures are unchanged).  With any effect on, HubPlant steps the plant instead:

* The linear parts stay exact.  The state is augmented to z = [q, q', (tau_a), u, T_fr, T_cog, 1]:
  the hub-beam coordinates plus, with backlash, the motor's angle phi (hub units: motor angle / gear
  ratio), the drive's lagged torque tau_a (tau_a' = w_c (u - tau_a): an exact state, not a
  filter), the held command u, the held friction and cogging torques and a constant 1 (the contact's
  offset).  In each *mode* (gap / contact+ / contact-, and slip+ / slip- / stick / no friction)
  the system z' = F z is linear, so a step inside a mode is one matrix product with expm(F dt).
* Switching events are located: every guard of the mode (relative angle inside the play, velocity
  keeping its sign, holding torque within the static friction) is evaluated at sub-steps of at
  most pi/8 of the mode's fastest oscillation; a guard that changed sign is located by bisection
  on expm(F s) z (a ladder of squared exponentials, then a Taylor polynomial) and the step is
  split there.  So
  the contact and the stick phase switch at the right instant and a stuck hub has velocity 0.0
  exactly (its coordinate is constrained, the friction is the constraint's torque): no chattering.
* What replaces exactness: the Coulomb/Stribeck magnitude and the cogging torque are held from the
  start of each sub-step (or event) over it, as the drive's torque is over a tick: error first
  order in the sub-step.  A guard that leaves and re-enters within one sub-step is not seen.  The
  figure measured against solve_ivp with event detection is in docs/hub.md.
* The step itself is sim_plant.hub_kernel.step on the arrays HubPlant precomputes here (every
  mode's F, guards and targets; per tick length the sub-step's exponential and its ladder): one
  definition, compiled with numba when it imports (the compiled --direct engine calls the same
  function), plain Python without.
* Energy: a held friction torque opposes a velocity that keeps its sign until the next event, the
  stick phase does no work, the contact spring stores 1/2 k pen^2 and its damper dissipates, so
  E(z) after a step <= E before + the drive's and the held cogging torque's work (`work_in`, by
  Van Loan's integral, exact); tests/test_hub.py checks it with every effect on.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import scipy.linalg

from . import hub_kernel
from .hub_kernel import FREE, MAX_EVENTS, STICK, drive_command  # noqa: F401 (MAX_EVENTS: HubPlant.capped counts ticks past it)
from .model import PlantModel
from .params import ParameterError, check_positive, from_table
from .zoh import ZohPlant

ENCODER_SIDES = ("hub", "motor")
MAX_HARMONICS = 16
# Guards are checked this often (radians of the mode's fastest oscillation): a guard that leaves and
# returns within one sub-step is the one switching event the stepping cannot see.
SUBSTEP_RAD = math.pi / 8
# A guard switches its mode when it passes its boundary by this much (a hysteresis far below any
# physical scale, far above round-off): an event's new mode never switches back on round-off.
TOL_RAD, TOL_RAD_S, TOL_NM = 1e-12, 1e-12, 1e-11


def _bounded(name: str, value, unit: str, hi: float, allow_zero: bool = True) -> None:
    check_positive(name, value, unit, allow_zero=allow_zero)
    if value > hi:
        raise ParameterError(f"{name} must be <= {hi:g} {unit} (a hub motor's), got {value!r}")


@dataclass(frozen=True)
class HubConfig:
    """The hub's drive train; every effect 0 (off) by default: the paper's ideal actuator.

    Friction and backlash are at the hub (output) side; cogging amplitudes and the motor's inertia
    at the motor (the datasheet's), taken to the hub through gear_ratio."""

    coulomb_friction_nm: float = 0.0  # sliding friction magnitude at the hub
    static_friction_nm: float = 0.0  # breakaway torque (>= Coulomb; 0: equal to it)
    stribeck_velocity_rad_s: float = 0.01  # the static-to-Coulomb decay: F = Fc + (Fs - Fc) exp(-(v/vs)^2)
    viscous_friction_nms_per_rad: float = 0.0  # bearing and gear viscous friction
    current_loop_bandwidth_hz: float = 0.0  # the drive's torque loop, first-order lag; 0: instant (ideal)
    torque_quantum_nm: float = 0.0  # the drive's torque command resolution at the hub; 0: exact
    torque_slew_nm_per_s: float = 0.0  # the drive's torque command rate limit; 0: unlimited
    gear_ratio: float = 1.0  # motor turns per hub turn
    motor_inertia_kgm2: float = 0.0  # rotor inertia at the motor (adds gear_ratio^2 times this at the hub)
    cogging_amplitudes_nm: tuple = ()  # cogging torque at the motor, one amplitude per harmonic
    cogging_harmonics: tuple = ()  # periods per motor revolution (for example the slot count, its multiples)
    backlash_rad: float = 0.0  # total play between motor and hub, at the hub
    contact_stiffness_nm_per_rad: float = 0.0  # gear mesh stiffness in contact (needed with backlash)
    contact_damping_nms_per_rad: float = 0.0  # gear mesh damping in contact
    encoder_side: str = "hub"  # the encoder reads the hub, or the motor (before the backlash)

    def __post_init__(self) -> None:
        _bounded("coulomb_friction_nm", self.coulomb_friction_nm, "N m", 1e4)
        _bounded("static_friction_nm", self.static_friction_nm, "N m", 1e4)
        if 0 < self.static_friction_nm < self.coulomb_friction_nm:
            raise ParameterError(f"static_friction_nm ({self.static_friction_nm:g} N m) must be >= coulomb_friction_nm "
                                 f"({self.coulomb_friction_nm:g} N m), or 0 (equal to it)")
        _bounded("stribeck_velocity_rad_s", self.stribeck_velocity_rad_s, "rad/s", 1e3, allow_zero=False)
        _bounded("viscous_friction_nms_per_rad", self.viscous_friction_nms_per_rad, "N m s/rad", 1e4)
        _bounded("current_loop_bandwidth_hz", self.current_loop_bandwidth_hz, "Hz", 1e6)
        _bounded("torque_quantum_nm", self.torque_quantum_nm, "N m", 10.0)
        _bounded("torque_slew_nm_per_s", self.torque_slew_nm_per_s, "N m/s", 1e9)
        _bounded("gear_ratio", self.gear_ratio, "(-)", 1e4, allow_zero=False)
        if self.gear_ratio < 1e-3:
            raise ParameterError(f"gear_ratio must be >= 0.001, got {self.gear_ratio!r}")
        _bounded("motor_inertia_kgm2", self.motor_inertia_kgm2, "kg m^2", 10.0)
        _bounded("backlash_rad", self.backlash_rad, "rad", 0.5)
        _bounded("contact_stiffness_nm_per_rad", self.contact_stiffness_nm_per_rad, "N m/rad", 1e9)
        _bounded("contact_damping_nms_per_rad", self.contact_damping_nms_per_rad, "N m s/rad", 1e6)
        amps, harms = self._series("cogging_amplitudes_nm"), self._series("cogging_harmonics")
        if len(amps) != len(harms):
            raise ParameterError(f"cogging_amplitudes_nm ({len(amps)}) and cogging_harmonics ({len(harms)}) must be as long")
        if len(amps) > MAX_HARMONICS:
            raise ParameterError(f"at most {MAX_HARMONICS} cogging harmonics, got {len(amps)}")
        for i, a in enumerate(amps):
            _bounded(f"cogging_amplitudes_nm[{i}]", a, "N m", 100.0)
        for i, h in enumerate(harms):
            if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= 1000:
                raise ParameterError(f"cogging_harmonics[{i}] must be an integer in [1, 1000] per motor revolution, got {h!r}")
        object.__setattr__(self, "cogging_amplitudes_nm", tuple(float(a) for a in amps))
        object.__setattr__(self, "cogging_harmonics", tuple(harms))
        if self.encoder_side not in ENCODER_SIDES:
            raise ParameterError(f"encoder_side must be one of {', '.join(ENCODER_SIDES)}, got {self.encoder_side!r}")
        if self.backlash_rad > 0:
            if self.contact_stiffness_nm_per_rad <= 0:
                raise ParameterError("backlash_rad > 0 needs contact_stiffness_nm_per_rad > 0 (the gear mesh in contact)")
            if self.motor_inertia_kgm2 <= 0:
                raise ParameterError("backlash_rad > 0 needs motor_inertia_kgm2 > 0 (the motor moves on its own inside the play)")
        elif self.contact_stiffness_nm_per_rad or self.contact_damping_nms_per_rad:
            raise ParameterError("contact_stiffness_nm_per_rad and contact_damping_nms_per_rad apply with backlash_rad > 0 only")

    def _series(self, name: str) -> tuple:
        v = getattr(self, name)
        if not isinstance(v, (list, tuple)):
            raise ParameterError(f"{name} must be an array, got {v!r}")
        return tuple(v)

    @classmethod
    def from_mapping(cls, data: dict) -> "HubConfig":
        return from_table(cls, data, "hub key")

    @property
    def static_nm(self) -> float:
        """The breakaway torque: static_friction_nm, or the Coulomb level when that is 0."""
        return max(self.static_friction_nm, self.coulomb_friction_nm)

    @property
    def linear(self) -> bool:
        """Only effects that keep the plant linear: viscous friction, the motor's inertia, the
        current loop, the torque's resolution and slew (the compiled direct engine models these)."""
        return not (self.static_nm or any(self.cogging_amplitudes_nm) or self.backlash_rad)

    @property
    def ideal(self) -> bool:
        """No effect on (with a gear ratio alone nothing changes: it acts through the effects)."""
        return not (self.static_nm or self.viscous_friction_nms_per_rad or self.current_loop_bandwidth_hz or self.torque_quantum_nm
                    or self.torque_slew_nm_per_s or self.motor_inertia_kgm2 or any(self.cogging_amplitudes_nm) or self.backlash_rad)

    def effects_on(self) -> str:
        """The effect groups on, for a run's summary ("ideal" for none)."""
        on = {"friction": self.static_nm or self.viscous_friction_nms_per_rad,
              "current_loop": self.current_loop_bandwidth_hz or self.torque_quantum_nm or self.torque_slew_nm_per_s,
              "cogging": any(self.cogging_amplitudes_nm), "backlash": self.backlash_rad,
              "motor_inertia": self.motor_inertia_kgm2 and not self.backlash_rad}
        return ", ".join(k for k, v in on.items() if v) or "ideal"

    def only(self, effect: str) -> "HubConfig":
        """This hub with one group of effects kept (friction, current_loop, cogging, backlash), the rest off."""
        from dataclasses import replace

        keep = EFFECTS[effect]
        off = {f.name: f.default for f in fields(self) if f.name not in keep and f.name not in ("gear_ratio", "encoder_side")}
        if effect != "backlash":
            off["encoder_side"] = "hub"
        if effect == "cogging":
            off["motor_inertia_kgm2"] = self.motor_inertia_kgm2
        return replace(self, **off)


EFFECTS = {
    "friction": ("coulomb_friction_nm", "static_friction_nm", "stribeck_velocity_rad_s", "viscous_friction_nms_per_rad"),
    "current_loop": ("current_loop_bandwidth_hz", "torque_quantum_nm", "torque_slew_nm_per_s"),
    "cogging": ("cogging_amplitudes_nm", "cogging_harmonics"),
    "backlash": ("backlash_rad", "contact_stiffness_nm_per_rad", "contact_damping_nms_per_rad", "motor_inertia_kgm2", "encoder_side"),
}


def linear_arrays(model: PlantModel, hub: HubConfig, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """For a hub whose effects are all linear (HubConfig.linear): the exact step on p = [x, (tau_a)]
    with the held command u, p_next = AB @ [p, u], and the net hub torque's row in [p, u] (the
    feedthrough of an acceleration channel).  HubPlant's own matrices, cut to what moves."""
    p = HubPlant(model, hub)
    mode = (0, FREE)
    F = p._mode(mode)[0]
    keep = list(range(2 * p.ne)) + ([p.i_tau] if p.lag else [])
    cols = keep + [p.i_u]
    E = scipy.linalg.expm(F * dt)
    return np.ascontiguousarray(E[np.ix_(keep, cols)]), np.ascontiguousarray(p._net_row(mode)[cols])


def make_plant(model: PlantModel, hub: HubConfig = HubConfig(), x0: np.ndarray | None = None) -> ZohPlant:
    """The plant a rig steps: the exact ZohPlant for the ideal hub, else HubPlant."""
    return ZohPlant(model, x0) if hub.ideal else HubPlant(model, hub, x0)


class HubPlant:
    """The plant with the hub's drive train; ZohPlant's interface (x, tau, theta, thetadot, step).

    x is the hub-beam state [q, q'] (what the sensors and the metrics see); theta and thetadot are
    the encoder's (the motor's, in hub units, with encoder_side = "motor" and backlash); tau is the
    net torque on the hub at the present instant (what the hub-beam's accelerations follow)."""

    def __init__(self, model: PlantModel, hub: HubConfig, x0: np.ndarray | None = None, ledger: bool = False):
        if not np.array_equal(model.b, np.eye(model.n_dof)[0]):
            raise ParameterError("HubPlant needs the torque on the hub coordinate (b = e_0)")
        self.model, self.hub = model, hub
        n = model.n_dof
        self.n = n
        self.backlash = hub.backlash_rad > 0
        ne = n + 1 if self.backlash else n
        self.ne = ne
        self.body = n if self.backlash else 0  # the coordinate the motor torque, friction and cogging act on
        N = hub.gear_ratio
        M = np.zeros((ne, ne))
        M[:n, :n] = model.M
        self.K0 = np.zeros((ne, ne))
        self.K0[:n, :n] = model.K
        self.D0 = np.zeros((ne, ne))
        self.D0[:n, :n] = model.D
        M[self.body, self.body] += hub.motor_inertia_kgm2 * N * N
        self.D0[self.body, self.body] += hub.viscous_friction_nms_per_rad
        self.M = M
        self.M_inv = np.linalg.inv(M)
        self.lag = hub.current_loop_bandwidth_hz > 0
        i = 2 * ne
        self.i_tau = i if self.lag else None
        i += self.lag
        self.i_u, self.i_fr, self.i_cg, self.i_one = i, i + 1, i + 2, i + 3
        self.nz = i + 4
        self.i_app = self.i_tau if self.lag else self.i_u
        self.friction = hub.static_nm > 0
        self.half_gap = 0.5 * hub.backlash_rad
        self.z = np.zeros(self.nz)
        self.z[self.i_one] = 1.0
        if x0 is not None:
            self.x = x0
        self._modes: dict = {}
        self._arrays: dict = {}  # the step's arrays: the modes' (key None) and per tick length
        self._dts: dict = {}  # tick lengths by their value to 1e-12 s: the first seen
        self._W: dict = {}
        self._standard: set = set()  # (mode, substep length) of the cached exponentials
        self.ledger = ledger
        self.work_in = 0.0  # with ledger: the drive's and the held cogging torque's work so far (J)
        self.events = 0  # switching events located
        self.capped = 0  # ticks that hit MAX_EVENTS
        self._mi = hub_kernel.mode_index(0, FREE if not self.friction else STICK)
        self._decide_friction()

    # ---- the state seen from outside ------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        n, ne, z = self.n, self.ne, self.z
        return np.concatenate([z[:n], z[ne:ne + n]])

    @x.setter
    def x(self, value) -> None:
        n, ne, z = self.n, self.ne, self.z
        v = np.asarray(value, dtype=float)
        z[:n], z[ne:ne + n] = v[:n], v[n:]
        if self.backlash:  # the motor in the middle of the play, moving with the hub
            z[n], z[ne + n] = v[0], v[n]

    @property
    def theta(self) -> float:
        return float(self.z[self.n if self.backlash and self.hub.encoder_side == "motor" else 0])

    @property
    def thetadot(self) -> float:
        return float(self.z[self.ne + (self.n if self.backlash and self.hub.encoder_side == "motor" else 0)])

    @property
    def motor_torque(self) -> float:
        """The torque the drive applies now (after its current loop), at the hub."""
        return float(self.z[self.i_app])

    @property
    def tau(self) -> float:
        return float(self._net_row(self.mode) @ self.z)

    def _net_row(self, mode) -> np.ndarray:
        """The net torque on the hub-beam as a row in z: what the model's own equations
        M q'' + D q' + K q = b tau need for the accelerations the mode gives (the drive's torque,
        friction and cogging less the motor's inertia and viscous share; the mesh's with backlash)."""
        F = self._mode(mode)[0]
        n, ne, m = self.n, self.ne, self.model
        rows = m.M @ F[ne:ne + n] + m.D @ F[:n] + m.K @ np.eye(self.nz)[:n]  # (F[:n] is q' as rows in z)
        return rows[0]

    def friction_torque(self) -> float:
        """The dry friction torque acting now (in stick: the constraint's, the one that holds)."""
        if self.mode[1] == STICK:
            return float(self._mode(self.mode)[3] @ self.z)
        return float(self.z[self.i_fr])

    def contact_torque(self) -> float:
        """The gear mesh's torque on the hub (0 inside the play)."""
        s = self.mode[0]
        if not s:
            return 0.0
        z, n, ne, h = self.z, self.n, self.ne, self.hub
        d, dd = z[n] - z[0], z[ne + n] - z[ne]
        return float(h.contact_stiffness_nm_per_rad * (d - s * self.half_gap) + h.contact_damping_nms_per_rad * dd)

    def energy(self) -> float:
        """Kinetic and elastic energy of hub, beam, payload and motor, with the gear mesh's spring."""
        z, ne = self.z, self.ne
        q, v = z[:ne], z[ne:2 * ne]
        E = 0.5 * v @ self.M @ v + 0.5 * q @ self.K0 @ q
        if self.backlash:
            pen = max(0.0, abs(z[self.n] - z[0]) - self.half_gap)
            E += 0.5 * self.hub.contact_stiffness_nm_per_rad * pen * pen
        return float(E)

    # ---- the modes ------------------------------------------------------------------------------
    def _mode(self, mode):
        """(F, guards G, guard targets, stick holding-torque row h) of a mode, built once."""
        got = self._modes.get(mode)
        if got is None:
            got = self._modes[mode] = self._build(*mode)
        return got

    def _build(self, contact: int, fric: int):
        ne, n, nz, body, hub = self.ne, self.n, self.nz, self.body, self.hub
        K, D = self.K0.copy(), self.D0.copy()
        R = np.zeros((ne, nz))  # generalised forces as rows in z
        if contact:
            k, c, g = hub.contact_stiffness_nm_per_rad, hub.contact_damping_nms_per_rad, self.half_gap
            for A, val in ((K, k), (D, c)):  # on delta = phi - theta: the mesh's spring and damper
                A[0, 0] += val
                A[n, n] += val
                A[0, n] -= val
                A[n, 0] -= val
            R[0, self.i_one] = -k * contact * g
            R[n, self.i_one] = k * contact * g
        R[:, :ne] = -K
        R[:, ne:2 * ne] = -D
        R[body, self.i_app] += 1.0
        R[body, self.i_cg] += 1.0
        F = np.zeros((nz, nz))
        F[:ne, ne:2 * ne] = np.eye(ne)
        h = None
        if fric == STICK:  # the body's coordinate constrained: the others move, the friction holds it
            o = [i for i in range(ne) if i != body]
            acc_o = np.linalg.solve(self.M[np.ix_(o, o)], R[o])
            F[[ne + i for i in o], :] = acc_o
            F[body, :] = 0.0
            h = self.M[body, o] @ acc_o - R[body]  # the friction torque that keeps the body's acceleration 0
        else:
            R[body, self.i_fr] += 1.0
            F[ne:2 * ne, :] = self.M_inv @ R
        if self.lag:
            w = 2.0 * math.pi * hub.current_loop_bandwidth_hz
            F[self.i_tau, self.i_tau] = -w
            F[self.i_tau, self.i_u] = w
        G, targets, tol = [], [], []
        if self.backlash:
            dlt = np.zeros(nz)
            dlt[n], dlt[0] = 1.0, -1.0
            one = np.zeros(nz)
            one[self.i_one] = 1.0
            if contact == 0:
                G += [self.half_gap * one - dlt, dlt + self.half_gap * one]
                targets += [(1, fric), (-1, fric)]
                tol += [TOL_RAD] * 2
            else:
                G.append(contact * dlt - self.half_gap * one)
                targets.append((0, fric))
                tol.append(TOL_RAD)
        if fric in (1, -1):
            r = np.zeros(nz)
            r[ne + body] = fric
            G.append(r)
            targets.append((contact, None))  # the velocity reached 0: stick or slip the other way (decided there)
            tol.append(TOL_RAD_S)
        elif fric == STICK:
            one = np.zeros(nz)
            one[self.i_one] = hub.static_nm
            G += [one - h, one + h]
            targets += [(contact, -1), (contact, 1)]
            tol += [TOL_NM * (1.0 + hub.static_nm)] * 2
        G = np.array(G).reshape(len(G), nz)
        Q = None
        if self.ledger:  # the drive's and the cogging torque's power, (tau_app + T_cog) v_body, as z' Q z
            Q = np.zeros((nz, nz))
            for j in (self.i_app, self.i_cg):
                Q[j, ne + body] += 0.5
                Q[ne + body, j] += 0.5
        return F, G, targets, h, Q, np.array(tol)

    def _expm(self, mode, s: float) -> np.ndarray:
        return scipy.linalg.expm(self._mode(mode)[0] * s)

    def _work(self, mode, s: float, z0: np.ndarray) -> float:
        """The integral of z' Q z over [0, s] from z0 (Van Loan: one matrix exponential)."""
        W = self._W.get((mode, s))
        if W is None:
            W = self._van_loan(mode, s)
            if (mode, s) in self._standard:
                self._W[(mode, s)] = W
        return float(z0 @ W @ z0)

    def _van_loan(self, mode, s: float) -> np.ndarray:
        """W with z0' W z0 = int_0^s z' Q z: Van Loan's block exponential over a short h (its
        e^{-F' h} overflows on a stiff F over a whole tick), doubled up to s: W(2h) = W(h) +
        E(h)' W(h) E(h)."""
        F, Q = self._mode(mode)[0], self._mode(mode)[4]
        nz = self.nz
        m = max(0, math.ceil(math.log2(max(np.abs(F).sum(axis=0).max() * s, 1.0))))
        h = s / 2.0 ** m
        big = np.zeros((2 * nz, 2 * nz))
        big[:nz, :nz] = -F.T
        big[:nz, nz:] = Q
        big[nz:, nz:] = F
        C = scipy.linalg.expm(big * h)
        E = C[nz:, nz:]
        W = E.T @ C[:nz, nz:]
        for _ in range(m):
            W = W + E.T @ W @ E
            E = E @ E
        return W

    # ---- the step: HubPlant's arrays, stepped by sim_plant.hub_kernel ---------------------------------
    def _modes_on(self):
        """Every mode this hub can be in: contact with backlash, slip and stick with dry friction."""
        contacts = (-1, 0, 1) if self.backlash else (0,)
        frics = (-1, STICK, 1) if self.friction else (FREE,)
        return [(c, f) for c in contacts for f in frics]

    def _static_arrays(self):
        """Per mode (hub_kernel.mode_index): F, the guards G (padded to MAX_GUARDS rows, an unused
        row's tolerance +inf), G', their tolerances, counts and targets, the stick phase's
        holding-torque row, the net hub torque's row; then the indices and values the step needs."""
        got = self._arrays.get(None)
        if got is None:
            nz, M, G_ = self.nz, hub_kernel.MODES, hub_kernel.MAX_GUARDS
            F, G, TOL = np.zeros((M, nz, nz)), np.zeros((M, G_, nz)), np.full((M, G_), np.inf)
            NG, TC, TF = np.zeros(M, np.int64), np.zeros((M, G_), np.int64), np.zeros((M, G_), np.int64)
            HROW, NET = np.zeros((M, nz)), np.zeros((M, nz))
            for mode in self._modes_on():
                mi = hub_kernel.mode_index(*mode)
                Fm, Gm, targets, h, _, tol = self._mode(mode)
                F[mi], NG[mi], NET[mi] = Fm, len(Gm), self._net_row(mode)
                G[mi, :len(Gm)], TOL[mi, :len(Gm)] = Gm, tol
                for r, (c, f) in enumerate(targets):
                    TC[mi, r], TF[mi, r] = c, hub_kernel.DECIDE if f is None else f
                if h is not None:
                    HROW[mi] = h
            GT = np.ascontiguousarray(G.transpose(0, 2, 1))
            hub = self.hub
            INTS = np.array([self.i_u, self.i_fr, self.i_cg, self.ne, self.body, int(self.friction)], np.int64)
            REALS = np.array([hub.static_nm, hub.coulomb_friction_nm, hub.stribeck_velocity_rad_s, hub.gear_ratio,
                              hub.torque_quantum_nm, hub.torque_slew_nm_per_s], dtype=float)
            AMPS = np.array(hub.cogging_amplitudes_nm, dtype=float)
            HARMS = np.array(hub.cogging_harmonics, dtype=float)
            got = self._arrays[None] = (F, G, GT, TOL, NG, TC, TF, HROW, NET, INTS, REALS, AMPS, HARMS)
        return got

    def _tick_arrays(self, dt: float):
        """Per mode, for ticks of dt: (h, expm(F h), ladder, L): the tick in as many equal parts h
        as a guard needs to be seen between its boundary crossings (SUBSTEP_RAD of the mode's
        fastest oscillation each; one part for a mode with no guard), and ladder[j] = expm(F h
        2^-j), j = 1..L, by squaring from ladder[L] with ||F h 2^-L|| <= 0.01 (small, and not so
        small that I + F h 2^-L loses its digits): any fraction of h is then matrix-vector products."""
        got = self._arrays.get(dt)
        if got is None:
            nz, M = self.nz, hub_kernel.MODES
            per = {}
            for mode in self._modes_on():
                F, G = self._mode(mode)[:2]
                m = 1
                if len(G):
                    m = max(1, math.ceil(np.abs(np.linalg.eigvals(F).imag).max() * dt / SUBSTEP_RAD))
                h = dt / m
                L = max(1, math.ceil(math.log2(max(np.abs(F).sum(axis=0).max() * h / 1e-2, 2.0))))
                ladder = [None] * (L + 1)
                ladder[L] = scipy.linalg.expm(F * (h / 2.0 ** L))
                for j in range(L - 1, 0, -1):
                    ladder[j] = ladder[j + 1] @ ladder[j + 1]
                per[mode] = (h, self._expm(mode, h), ladder, L, m)
                self._standard.add((mode, h))
            Lmax = max(v[3] for v in per.values())
            HSUB, E, LAD, NL = np.ones(M), np.zeros((M, nz, nz)), np.zeros((M, Lmax + 1, nz, nz)), np.zeros(M, np.int64)
            for mode, (h, Em, ladder, L, _) in per.items():
                mi = hub_kernel.mode_index(*mode)
                HSUB[mi], E[mi], NL[mi] = h, Em, L
                for j in range(1, L + 1):
                    LAD[mi, j] = ladder[j]
            # the segments one tick can have (for the ledger's log): its sub-steps, and per event one
            # more plus the partial one after it
            cap = (max(v[4] for v in per.values()) + 2) * (hub_kernel.MAX_EVENTS + 2)
            seg = (np.zeros(cap, np.int64), np.zeros(cap), np.zeros((cap, nz)))
            got = self._arrays[dt] = (HSUB, E, LAD, NL, seg)
        return got

    def arrays(self, dt: float) -> tuple:
        """What hub_kernel.step takes after (z, mode, tau, dt), for ticks of dt, without a segment log."""
        F, G, GT, TOL, NG, TC, TF, HROW, _, INTS, REALS, AMPS, HARMS = self._static_arrays()
        HSUB, E, LAD, NL, _ = self._tick_arrays(dt)
        return (F, G, GT, TOL, NG, TC, TF, HROW, HSUB, E, LAD, NL, INTS, REALS, AMPS, HARMS) + _NO_LOG

    @property
    def mode(self) -> tuple[int, int]:
        """(contact -1/0/+1, friction -1/+1 slipping, STICK, FREE)."""
        return hub_kernel.mode_of(self._mi)

    @mode.setter
    def mode(self, value) -> None:
        self._mi = hub_kernel.mode_index(*value)

    @property
    def mode_index(self) -> int:
        return self._mi

    def _decide_friction(self) -> None:
        """At rest: stick if the holding torque is within the static friction, else slip (hub_kernel.decide)."""
        _, _, _, _, _, _, _, HROW, _, INTS, REALS, AMPS, HARMS = self._static_arrays()
        hub_kernel.compiled()  # (so that decide is the compiled one, as in the step)
        self._mi = int(hub_kernel.decide(self.z, self.mode[0], self._mi, INTS, REALS, AMPS, HARMS, HROW))

    def command(self, tau: float, dt: float) -> float:
        """The drive's torque command after its resolution and its slew limit."""
        return drive_command(tau, float(self.z[self.i_u]), self.hub.torque_quantum_nm, self.hub.torque_slew_nm_per_s, dt)

    def step(self, tau: float, dt: float) -> None:
        """One tick: hub_kernel.step on this plant's arrays (compiled when numba imports).  A tick
        length equal to one already seen to 1e-12 s is that one (as ZohPlant's: the loop's grid
        differences vary in their last bits), so its arrays are built once."""
        dt = self._dts.setdefault(round(dt, 12), dt)
        args = self.arrays(dt)
        if self.ledger:
            args = args[:-3] + self._tick_arrays(dt)[4]
        mi, events, capped, nseg = hub_kernel.compiled()(self.z, self._mi, float(tau), float(dt), *args)
        if self.ledger:
            SEG_MODE, SEG_S, SEG_Z = args[-3:]
            if nseg >= len(SEG_S):
                raise RuntimeError("HubPlant's ledger: more segments in a tick than its log holds")
            for k in range(nseg):  # the drive's and the cogging torque's work over each segment, from its start
                self.work_in += self._work(hub_kernel.mode_of(int(SEG_MODE[k])), float(SEG_S[k]), SEG_Z[k])
        self._mi = int(mi)
        self.events += int(events)
        self.capped += int(capped)


_NO_LOG = (np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 1)))
