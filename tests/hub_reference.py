"""The hub's continuous effects integrated by scipy's solve_ivp with event detection: the baseline
sim_plant.hub.HubPlant's stepping is measured against.  Written from the physics, not from
HubPlant's matrices: the friction (Stribeck curve) and the cogging torque are evaluated
continuously, every switch (contact, gap, velocity reversal, stick, breakaway) is a terminal event,
and the stuck coordinate is integrated as constrained.  Only the drive's command per tick is the
same (it is a sampled signal by definition)."""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp


DEBUG = False


class Reference:
    def __init__(self, model, hub):
        self.hub = hub
        n = model.n_dof
        self.n = n
        self.bl = hub.backlash_rad > 0
        ne = n + 1 if self.bl else n
        self.ne = ne
        self.c = n if self.bl else 0
        M = np.zeros((ne, ne))
        M[:n, :n] = model.M
        M[self.c, self.c] += hub.motor_inertia_kgm2 * hub.gear_ratio ** 2
        self.M = M
        self.K = np.zeros((ne, ne))
        self.K[:n, :n] = model.K
        self.D = np.zeros((ne, ne))
        self.D[:n, :n] = model.D
        self.o = [i for i in range(ne) if i != self.c]
        self.g = hub.backlash_rad / 2

    def forces(self, y, contact):
        """Generalised forces without dry friction, and the drive's torque."""
        ne, h = self.ne, self.hub
        q, v, tau_a = y[:ne], y[ne:2 * ne], y[2 * ne]
        f = -self.K @ q - self.D @ v
        f[self.c] -= h.viscous_friction_nms_per_rad * v[self.c]
        if contact:
            n = self.n
            mesh = h.contact_stiffness_nm_per_rad * (q[n] - q[0] - contact * self.g) + h.contact_damping_nms_per_rad * (v[n] - v[0])
            f[0] += mesh
            f[n] -= mesh
        N = h.gear_ratio
        cog = N * sum(a * math.sin(k * N * q[self.c]) for a, k in zip(h.cogging_amplitudes_nm, h.cogging_harmonics))
        f[self.c] += tau_a + cog
        return f

    def holding(self, y, contact) -> float:
        """The friction torque that keeps the stuck coordinate's acceleration 0."""
        f = self.forces(y, contact)
        o, c = self.o, self.c
        acc_o = np.linalg.solve(self.M[np.ix_(o, o)], f[o])
        return float(self.M[c, o] @ acc_o - f[c])

    def rhs(self, y, contact, fric, u):
        ne, h = self.ne, self.hub
        f = self.forces(y, contact)
        dy = np.zeros_like(y)
        dy[:ne] = y[ne:2 * ne]
        if fric == 0:
            o = self.o
            acc = np.zeros(ne)
            acc[o] = np.linalg.solve(self.M[np.ix_(o, o)], f[o])
            dy[self.c] = 0.0
        else:
            if fric in (1, -1):
                vs, Fc, Fs = h.stribeck_velocity_rad_s, h.coulomb_friction_nm, h.static_nm
                f[self.c] -= fric * (Fc + (Fs - Fc) * math.exp(-(y[ne + self.c] / vs) ** 2))
            acc = np.linalg.solve(self.M, f)
        dy[ne:2 * ne] = acc
        bw = h.current_loop_bandwidth_hz
        dy[2 * ne] = 2 * math.pi * bw * (u - y[2 * ne]) if bw > 0 else 0.0
        return dy

    def decide(self, y, contact) -> int:
        if self.hub.static_nm <= 0:
            return 2
        v = y[self.ne + self.c]
        if v != 0.0:
            return 1 if v > 0 else -1
        T = self.holding(y, contact)
        return 0 if abs(T) <= self.hub.static_nm else (-1 if T > 0 else 1)

    def consistent(self, y, mode):
        """The mode at a tick's start (an event can fall on the tick's very end, and the new
        command can break a stuck hub loose)."""
        contact, fric = mode
        n, g = self.n, self.g
        if self.bl:
            d = y[n] - y[0]
            if (contact == 0 and abs(d) > g) or (contact and contact * d < g):
                contact = 0 if abs(d) <= g else (1 if d > 0 else -1)
        v = y[self.ne + self.c]
        if fric in (1, -1) and fric * v <= 0:
            y[self.ne + self.c] = 0.0
            fric = self.decide(y, contact)
        elif fric == 0 and abs(self.holding(y, contact)) > self.hub.static_nm:
            fric = self.decide(y, contact)
        return contact, fric

    def events(self, contact, fric):
        ne, n, g, c = self.ne, self.n, self.g, self.c
        evs = []
        if self.bl:
            if contact == 0:
                evs += [(lambda t, y: y[n] - y[0] - g, 1, (1, None)), (lambda t, y: y[n] - y[0] + g, -1, (-1, None))]
            else:
                evs.append((lambda t, y: contact * (y[n] - y[0]) - g, -1, (0, None)))
        if fric in (1, -1):
            evs.append((lambda t, y: fric * y[ne + c], -1, (None, "stop")))
        elif fric == 0:
            evs.append((lambda t, y: self.hub.static_nm - abs(self.holding(y, contact)), -1, (None, "break")))
        for fn, d, _ in evs:
            fn.terminal, fn.direction = True, d
        return evs

    def tick(self, y, mode, u, dt):
        t = 0.0
        contact, fric = mode
        for _ in range(50):
            evs = self.events(contact, fric)
            sol = solve_ivp(lambda s, yy: self.rhs(yy, contact, fric, u), (t, dt), y, method="DOP853", rtol=1e-10, atol=1e-13,
                            events=[e for e, _, _ in evs])
            y = sol.y[:, -1].copy()
            hit = [i for i, te in enumerate(sol.t_events) if len(te)]
            if sol.status != 1 or not hit:
                return y, (contact, fric)
            t = sol.t[-1]
            if DEBUG: print('ref event', t, sol.t_events, y[self.n]-y[0])
            new_contact, what = evs[hit[0]][2]
            if new_contact is not None:
                contact = new_contact
            if what == "stop":
                y[self.ne + self.c] = 0.0
                fric = self.decide(y, contact)
            elif what == "break":
                fric = -1 if self.holding(y, contact) > 0 else 1
            if fric == 0:
                y[self.ne + self.c] = 0.0
            if t >= dt:
                return y, (contact, fric)
        raise RuntimeError("too many events in one tick")


def reference_run(model, hub, tau, dt) -> np.ndarray:
    """The hub-beam coordinates q after each tick, for held commands tau (after the drive's
    resolution and slew, as the drive makes them)."""
    r = Reference(model, hub)
    y = np.zeros(2 * r.ne + 1)
    mode = (0, r.decide(y, 0))
    u_prev, out = 0.0, []
    for cmd in tau:
        u = cmd
        if hub.torque_quantum_nm:
            u = hub.torque_quantum_nm * round(u / hub.torque_quantum_nm)
        if hub.torque_slew_nm_per_s:
            u = min(max(u, u_prev - hub.torque_slew_nm_per_s * dt), u_prev + hub.torque_slew_nm_per_s * dt)
        u_prev = u
        if hub.current_loop_bandwidth_hz <= 0:
            y[2 * r.ne] = u
        mode = r.consistent(y, mode)
        y, mode = r.tick(y, mode, u, dt)
        out.append(y[:r.n].copy())
    return np.array(out)
