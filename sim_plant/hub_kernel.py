"""HubPlant's step on arrays (sim_plant.hub): the one definition of the hub's mode logic, written
so that numba compiles it and plain Python runs it.

HubPlant precomputes every mode's matrices in Python with scipy (HubPlant.arrays: F, the guards,
their targets, the stick phase's holding-torque row, and per tick length the sub-step, its matrix
exponential and its ladder of squared exponentials); `step` below is the whole tick on them: the
drive's command, the held friction and cogging torques, the guards at sub-steps, an event's
location by bisection on the ladder and a Taylor polynomial, and the mode it enters.  HubPlant.step
calls it (`compiled()`: compiled when numba imports, else as Python), and the compiled --direct engine
(sim_plant.direct_jit) calls the same compiled function inside its loop: one physics, two callers.

A mode (contact in -1/0/+1, friction in -1/+1 slipping, STICK, FREE) is the index
(contact + 1) * 4 + (friction + 1).  A guard's target friction DECIDE means "the slip's velocity
reached zero: stick, or slip the other way, decided there"."""
from __future__ import annotations

import math

import numpy as np

FREE, STICK = 2, 0  # friction modes besides slip +1 / -1
DECIDE = 3  # a guard's target friction: decided at the event (stick or slip the other way)
MODES = 12
MAX_GUARDS = 4
MAX_EVENTS = 12  # switching events located per tick; beyond, the tick ends in its last mode (counted in HubPlant.capped)
TAYLOR = 6  # the order of the polynomial an event is located on, inside a bracket with ||F h|| <= 0.01
# INTS: the state's indices and the hub's switches; REALS: the friction and drive values
I_U, I_FR, I_CG, I_NE, I_BODY, I_FRICTION = range(6)
R_STATIC, R_COULOMB, R_STRIBECK, R_GEAR, R_QUANTUM, R_SLEW = range(6)


def mode_index(contact: int, fric: int) -> int:
    return (contact + 1) * 4 + (fric + 1)


def mode_of(index: int) -> tuple[int, int]:
    return index // 4 - 1, index % 4 - 1


def drive_command(tau: float, prev: float, quantum_nm: float, slew_nm_per_s: float, dt: float) -> float:
    """The drive's torque command: its resolution (to the nearest step, halves to even), then its
    slew limit from the previous one (a physical rate, not a clip of input)."""
    u = tau
    if quantum_nm > 0.0:
        u = quantum_nm * np.rint(u / quantum_nm)
    if slew_nm_per_s > 0.0:
        du = slew_nm_per_s * dt
        u = min(max(u, prev - du), prev + du)
    return u


# The products.  As Python, numpy's (BLAS); compiled, plain loops (numba's BLAS calls cost more than
# these 15 x 15 products, and a loaded machine's BLAS threads spin): one order of summation each way.
def mv(A, x):
    return A @ x


def vm(x, A):
    return x @ A


def mm(A, B):
    return A @ B


def dot(a, b):
    return a @ b


def _mv_loops(A, x):
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        out[i] = acc
    return out


def _vm_loops(x, A):
    out = np.zeros(A.shape[1])
    for i in range(A.shape[0]):
        xi = x[i]
        for j in range(A.shape[1]):
            out[j] += xi * A[i, j]
    return out


def _mm_loops(A, B):
    out = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            for j in range(B.shape[1]):
                out[i, j] += a * B[k, j]
    return out


def _dot_loops(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        acc += a[i] * b[i]
    return acc


def set_held(z, mi, INTS, REALS, AMPS, HARMS):
    """The torques held over the coming segment: cogging from the motor angle, friction by mode."""
    b = INTS[I_BODY]
    N = REALS[R_GEAR]
    if AMPS.shape[0] > 0:
        th_m = N * z[b]
        acc = 0.0
        for i in range(AMPS.shape[0]):
            acc += AMPS[i] * math.sin(HARMS[i] * th_m)
        z[INTS[I_CG]] = N * acc
    fric = mi % 4 - 1
    if fric == 1 or fric == -1:
        v = z[INTS[I_NE] + b]
        Fc, Fs = REALS[R_COULOMB], REALS[R_STATIC]
        r = v / REALS[R_STRIBECK]
        z[INTS[I_FR]] = -fric * (Fc + (Fs - Fc) * math.exp(-(r * r)))
    else:
        z[INTS[I_FR]] = 0.0


def decide(z, contact, mi, INTS, REALS, AMPS, HARMS, HROW):
    """At rest or at a velocity reversal (in mode mi, whose held torques are set): stick if the
    holding torque is within the static friction, else slip the way the other torques push.
    Returns the mode."""
    if INTS[I_FRICTION] == 0:
        return (contact + 1) * 4 + FREE + 1
    v = z[INTS[I_NE] + INTS[I_BODY]]
    if v != 0.0:
        return (contact + 1) * 4 + (2 if v > 0 else 0)
    set_held(z, mi, INTS, REALS, AMPS, HARMS)
    stick = (contact + 1) * 4 + STICK + 1
    hz = dot(HROW[stick], z)
    if abs(hz) <= REALS[R_STATIC]:
        return stick
    return (contact + 1) * 4 + (0 if hz > 0 else 2)


def enter(z, mi, tc, tf, INTS, REALS, AMPS, HARMS, HROW):
    """The mode a guard's event leads to (the stuck coordinate's velocity set to 0.0 exactly)."""
    vel = INTS[I_NE] + INTS[I_BODY]
    if tf == DECIDE:  # a slip's velocity reached zero
        z[vel] = 0.0
        return decide(z, tc, mi, INTS, REALS, AMPS, HARMS, HROW)
    if tf == STICK:
        z[vel] = 0.0
    return (tc + 1) * 4 + tf + 1


def powers(r):
    """[r^0, ..., r^TAYLOR] (by pow, as numpy's r ** arange)."""
    p = np.empty(TAYLOR + 1)
    for i in range(TAYLOR + 1):
        p[i] = r ** float(i)
    return p


def taylor(z, F):
    """T with z(r) = sum_i r^i T[i] (order TAYLOR), for r within a ladder's last rung."""
    T = np.empty((TAYLOR + 1, z.shape[0]))
    T[0] = z
    for i in range(1, TAYLOR + 1):
        T[i] = mv(F, T[i - 1]) / i
    return T


def propagate(z, r, h, LAD, L, F):
    """z after r < h in the mode: the ladder's rungs for r's binary digits, the Taylor polynomial
    for what is left (below h 2^-L)."""
    for j in range(1, L + 1):
        step = h / 2.0 ** j
        if r >= step:
            z = mv(LAD[j], z)
            r -= step
    return vm(powers(r), taylor(z, F))


def locate(z0, G, GT, tol, s_max, h, LAD, L, F):
    """The first instant in (0, s_max] a guard passes -tol: (found, s, the state there, the
    guard's row); not found when none is passed after all.  Bisection over the binary fractions
    of the sub-step (the ladder's rungs: matrix-vector products), then within the last rung the
    root of the guards' Taylor polynomial (order 6: error below 1e-17 relative)."""
    z = z0.copy()
    s = 0.0
    for j in range(1, L + 1):
        step = h / 2.0 ** j
        if s + step <= s_max:
            zt = mv(LAD[j], z)
            if (mv(G, zt) + tol).min() >= 0.0:
                z = zt
                s = s + step
    rung = h / 2.0 ** L
    T = taylor(z, F)
    GTT = mm(T, GT)  # (order, guards)
    span = min(rung, s_max - s)
    if (vm(powers(span), GTT) + tol).min() >= 0.0:
        if s + span < s_max:
            span = rung  # (round-off between the rungs and the polynomial: fail at the rung's end)
        else:
            return False, 0.0, z, -1
    lo, hi = 0.0, span
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if (vm(powers(mid), GTT) + tol).min() >= 0.0:
            lo = mid
        else:
            hi = mid
    zr = vm(powers(lo), T)
    past = vm(powers(hi), GTT) + tol
    return True, s + lo, zr, int(np.argmin(past))


def advance(z, z1, s, mi, INTS, nseg, SEG_MODE, SEG_S, SEG_Z):
    """z := z1 after s in mode mi; with a segment log (HubPlant's ledger: the work is integrated
    afterwards from each segment's mode, length and start) the segment is recorded."""
    if SEG_S.shape[0] > 0 and s > 0 and nseg < SEG_S.shape[0]:
        SEG_MODE[nseg] = mi
        SEG_S[nseg] = s
        SEG_Z[nseg] = z
        nseg += 1
    z[:] = z1
    if mi % 4 - 1 == STICK:
        z[INTS[I_NE] + INTS[I_BODY]] = 0.0  # (exactly: the coordinate is constrained)
    return nseg


def step(z, mi, tau, dt, F, G, GT, TOL, NG, TC, TF, HROW, HSUB, E, LAD, NL, INTS, REALS, AMPS, HARMS, SEG_MODE, SEG_S, SEG_Z):
    """One tick of the hub's plant from z (in place) in mode mi with the torque command tau.
    Returns (the mode after it, events located, segments that hit MAX_EVENTS, segments logged)."""
    z[INTS[I_U]] = _command(tau, z[INTS[I_U]], REALS[R_QUANTUM], REALS[R_SLEW], dt)
    left = dt
    events = 0
    capped = 0
    nseg = 0
    while left > 1e-9 * dt:  # (what the sub-steps leave of the tick, to round-off)
        set_held(z, mi, INTS, REALS, AMPS, HARMS)
        ng = NG[mi]
        if ng > 0 and events < MAX_EVENTS:
            g0 = mv(G[mi], z) + TOL[mi]
            if g0.min() < 0.0:  # the new command (or a held torque) changes the mode now
                row = int(np.argmin(g0))
                mi = enter(z, mi, TC[mi, row], TF[mi, row], INTS, REALS, AMPS, HARMS, HROW)
                events += 1
                continue
        h = HSUB[mi]
        if left < h * (1 - 1e-9):  # the rest of a sub-step after an event
            z1 = propagate(z, left, h, LAD[mi], NL[mi], F[mi])
            h = left
        else:
            z1 = mv(E[mi], z)
        if ng == 0:
            nseg = advance(z, z1, h, mi, INTS, nseg, SEG_MODE, SEG_S, SEG_Z)
            left -= h
            continue
        g1 = mv(G[mi], z1) + TOL[mi]
        if g1.min() >= 0.0 or events >= MAX_EVENTS:
            if events >= MAX_EVENTS and g1.min() < 0.0:
                capped += 1
            nseg = advance(z, z1, h, mi, INTS, nseg, SEG_MODE, SEG_S, SEG_Z)
            left -= h
            continue
        found, s, z_event, row = locate(z, G[mi], GT[mi], TOL[mi], h, HSUB[mi], LAD[mi], NL[mi], F[mi])
        if not found:  # (passed by the cached exponential, not by the squared ones: round-off at the very end)
            nseg = advance(z, z1, h, mi, INTS, nseg, SEG_MODE, SEG_S, SEG_Z)
            left -= h
            continue
        nseg = advance(z, z_event, s, mi, INTS, nseg, SEG_MODE, SEG_S, SEG_Z)
        left -= s
        mi = enter(z, mi, TC[mi, row], TF[mi, row], INTS, REALS, AMPS, HARMS, HROW)
        events += 1
    return mi, events, capped, nseg


_command = drive_command
_compiled = None


def compiled():
    """`step` compiled with numba, each function it calls compiled too (numba is imported here, on
    the first call, not with the module: a run without a real hub does not pay for it); without
    numba the plain `step`."""
    global _compiled, _command, set_held, decide, enter, powers, taylor, propagate, locate, advance, mv, vm, mm, dot
    if _compiled is None:
        try:
            import numba
        except ImportError:
            _compiled = step
            return step
        jit = numba.njit(cache=True)
        _command = jit(drive_command)
        mv, vm, mm, dot = (jit(f) for f in (_mv_loops, _vm_loops, _mm_loops, _dot_loops))
        set_held, decide, enter, powers, taylor, propagate, locate, advance = (jit(f) for f in (
            set_held, decide, enter, powers, taylor, propagate, locate, advance))
        _compiled = jit(step)
    return _compiled
