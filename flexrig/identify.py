"""`flexrig identify LOG [--rig RIG] --out DIR`: the plant from a bus log of the firmware's own
experiments (firmware_model/experiment.py), fitted through the project's plant model.

1. The log is read with python-can (can.LogReader: candump .log, .blf, .asc, ...) and decoded
   with the DBC (hal.codec: cantools plus the E2E checks); the ExperimentRequest frames and the
   drive-enable windows of TorqueCommand tell which experiment ran when.
2. Modal frequencies and damping from the release's free vibration: scipy.signal.welch's peaks
   start a least-squares fit (scipy.optimize.least_squares) of damped sinusoids to the strain
   record; their covariance from the Jacobian.
3. The physical parameters (fitted_parameters: EI, rho, tip mass, hub inertia, modal damping, each strain
   gauge's distance from the neutral axis, its gain) start from the rig file's, are moved to
   match the measured frequencies, then fitted to the recorded hub angle, velocity, strain and
   tip acceleration of every experiment: the recorded torque drives the project's own PlantModel
   (its exact ZOH step), each record's initial state and sensor offsets are solved linearly
   (variable projection), and least_squares moves the parameters; their covariance is
   s^2 (J^T J)^-1 with s^2 the weighted residual variance.  The stated uncertainty is three
   standard deviations.

The hub (issue 21): with the rig file's [hub] viscous friction set (a nonzero start), it is fitted
too ([hub].viscous_friction_nms_per_rad); a hub with linear effects only (viscous friction, the
motor's inertia, the current loop, the torque's resolution and slew) is simulated exactly by its
own matrices (sim_plant.hub.linear_arrays, the drive's command by drive_command).  With a nonzero
Coulomb level in the start, a second stage (dry_friction_fit) fits it with every other value
through HubPlant itself (its compiled step: stick and slip located), starting from stage 1's fit of
the plant without it; the static level keeps the rig file's ratio to it.  Cogging and backlash are
not fitted; a start with them on is refused in one line (set them to 0 for the fit)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import UsageError

K_SIGMA = 3.0  # the stated uncertainty: this many standard deviations
CHI2_MAX = 4.0  # beyond this weighted residual variance the model does not explain the records (a wrong minimum, a missing effect)
PRE_S = 0.1  # a record starts this long before its experiment's first torque (the arm at rest, tared)
POST_S = 0.3  # and ends this long after its last
REQUIRED = {"release": "the free vibration the modal frequencies and damping come from",
            "step|chirp": "the hub's response to torque, which separates the inertias"}


class IdentifyError(UsageError):
    """The log cannot be identified from (missing, unreadable, no excitation); one line."""


# ---- 1. the log ---------------------------------------------------------------------------
@dataclass
class Series:
    t: np.ndarray
    values: dict[str, np.ndarray]


@dataclass
class Log:
    path: Path
    series: dict[str, Series]
    requests: list[tuple[float, object]]  # (time, ExperimentSpec or None)
    frames: int = 0
    dropped: int = 0


NEEDED = ("TorqueCommand", "MotorFeedback", "StrainSample", "TipAccel")
MAX_MISSING = 0.01  # a record missing more of any signal's samples than this is refused, not fitted


def read_log(path: Path, codec) -> Log:
    """Every frame of the log, decoded; a missing file or one python-can cannot read is one line."""
    import can

    from hal.codec import Drop, E2EReceiver
    from hal.firmware_io import EXPERIMENT_MESSAGE, experiment_kinds, experiment_spec

    if path.is_dir():
        raise IdentifyError(f"{path}: is a folder, not a log file")
    if not path.is_file():
        raise IdentifyError(f"{path}: no such log file")
    rx = E2EReceiver(codec, None)
    rows: dict[str, tuple[list, list]] = {}
    requests = []
    kinds = experiment_kinds(codec)
    n = 0
    try:
        reader = can.LogReader(str(path))
    except Exception as e:  # (each format's reader has its own error: BLFParseError, ValueError, ...)
        raise IdentifyError(f"{path}: not a CAN log python-can reads ({e}; the extension picks the format: .log candump, .blf, .asc)") from None
    try:
        for msg in reader:
            n += 1
            got = rx.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd, msg.is_remote_frame, msg.is_error_frame)
            if got is None or isinstance(got, Drop):
                continue
            name, v = got
            if name == EXPERIMENT_MESSAGE:
                requests.append((float(msg.timestamp), experiment_spec(kinds, v)))
            ts, vs = rows.setdefault(name, ([], []))
            ts.append(float(msg.timestamp))
            vs.append(v)
    except Exception as e:  # a reader meets a malformed line or block: several exception types
        raise IdentifyError(f"{path}: not a CAN log python-can reads (frame {n + 1}: {type(e).__name__}: {e})") from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop:
            stop()
    if n == 0:
        raise IdentifyError(f"{path}: the log holds no CAN frames")
    missing = [m for m in NEEDED if m not in rows]
    if missing:
        raise IdentifyError(f"{path}: the log has no {', '.join(missing)} frames (identify reads the flexrig driver's "
                            "TorqueCommand and MotorFeedback, StrainSample and TipAccel)")
    series = {name: Series(np.array(ts), {k: np.array([v[k] for v in vs], dtype=float) for k in vs[0]}) for name, (ts, vs) in rows.items()}
    return Log(path, series, requests, n, rx.stats.dropped_total)


@dataclass
class Record:
    """One experiment on the loop's grid: u[k] is the torque held over [t_k, t_{k+1}] (the
    TorqueCommand sent at t_k), y the sensors at t_k."""

    kind: str
    spec: object
    t0: float
    u: np.ndarray
    y: dict[str, np.ndarray]  # channel -> samples (NaN where a frame is missing)
    start: int  # index of the first enabled torque
    stop: int  # index after the last
    meas: np.ndarray | None = None  # the fit's channels side by side (physical_fit fills it)


def _on_grid(s: Series, sig: str, k0: int, n: int, rate: float) -> np.ndarray:
    out = np.full(n, np.nan)
    idx = np.rint(s.t * rate).astype(np.int64) - k0
    ok = (idx >= 0) & (idx < n)
    out[idx[ok]] = s.values[sig][ok]
    return out


def records(log: Log, rate: float, strain_signals: list[str]) -> list[Record]:
    """The experiments that ran: each request followed by a window of enabled torque commands."""
    tq = log.series["TorqueCommand"]
    en = tq.values["DriveEnable"] > 0.5
    out = []
    times = [t for t, _ in log.requests] + [math.inf]
    for i, (t_req, spec) in enumerate(log.requests):
        if spec is None:
            continue
        w = (tq.t >= t_req) & (tq.t < times[i + 1]) & en
        if not w.any():
            continue  # refused: nothing ran
        t_a, t_b = tq.t[w][0], tq.t[w][-1]
        t_end = min(t_b + POST_S, times[i + 1] - 1.0 / rate)
        k0 = int(round((t_a - PRE_S) * rate))
        n = int(round(t_end * rate)) - k0 + 1
        u = _on_grid(tq, "TorqueCmd", k0, n, rate)
        mf, ss, ta = log.series["MotorFeedback"], log.series["StrainSample"], log.series["TipAccel"]
        y = {"theta": _on_grid(mf, "EncoderAngle", k0, n, rate), "thetadot": _on_grid(mf, "HubVelocity", k0, n, rate),
             "accel": _on_grid(ta, "TipAcceleration", k0, n, rate)}
        for j, sig in enumerate(strain_signals):
            y[f"strain{j}"] = _on_grid(ss, sig, k0, n, rate)
        start = int(round(t_a * rate)) - k0
        stop = int(round(t_b * rate)) - k0 + 1
        gaps = {name: int(np.isnan(v[start:stop]).sum()) for name, v in (("TorqueCmd", u), *y.items())}
        worst = max(gaps, key=gaps.get)
        if gaps[worst] > MAX_MISSING * (stop - start):  # (frames the E2E checks dropped, or a log with holes)
            raise IdentifyError(f"{log.path}: the {spec.kind} experiment at {t_a:.3f} s misses {gaps[worst]} of its {stop - start} "
                                f"{worst} samples ({log.dropped} frames of the log dropped by the E2E checks): record it again")
        # A command frame that is missing was not received by the drive either: it holds the last one.
        last = np.maximum.accumulate(np.where(np.isnan(u), -1, np.arange(n)))
        u = np.where(last >= 0, u[np.maximum(last, 0)], 0.0)  # (before the first command: none)
        out.append(Record(spec.kind, spec, k0 / rate, u, y, start, stop))
    return out


def check_excitation(recs: list[Record], path: Path) -> None:
    kinds = {r.kind for r in recs}
    for need, what in REQUIRED.items():
        if not kinds & set(need.split("|")):
            run = " or ".join(f"`flexrig ctl experiment {k}`" for k in need.split("|"))
            raise IdentifyError(f"{path}: the log lacks a {need.replace('|', ' or ')} experiment ({what}); run {run}")


# ---- 2. modal frequencies and damping -----------------------------------------------------
@dataclass
class Modes:
    f_hz: np.ndarray
    zeta: np.ndarray
    f_std: np.ndarray
    zeta_std: np.ndarray
    psd_f: np.ndarray
    psd: np.ndarray
    t: np.ndarray
    y: np.ndarray
    fit: np.ndarray


def free_decay(rec: Record, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The release's free vibration: the strain at the first gauge after the doublet."""
    k = rec.start + int(math.ceil(rate / rec.spec.f_high_hz)) + 2
    y = rec.y["strain0"][k:rec.stop]
    ok = ~np.isnan(y)
    return np.arange(len(y))[ok] / rate, y[ok]


def modal_fit(t: np.ndarray, y: np.ndarray, rate: float, max_modes: int, path: Path) -> Modes:
    """Welch's peaks, then damped sinusoids fitted by least squares."""
    from scipy.optimize import least_squares
    from scipy.signal import find_peaks, welch

    yc = y - y.mean()
    nper = min(len(yc), int(4 * rate))
    f, p = welch(yc, fs=rate, nperseg=nper)
    floor = np.median(p[f > 0.2 * rate]) if np.any(f > 0.2 * rate) else np.median(p)
    peaks, props = find_peaks(p, prominence=0)
    strong = [i for i in peaks if f[i] > 0.3 and p[i] > 1e2 * floor]
    strong = sorted(sorted(strong, key=lambda i: -p[i])[:max_modes], key=lambda i: f[i])
    if not strong:
        raise IdentifyError(f"{path}: the release experiment excited no mode above the noise (no spectral peak 20 dB over the floor): "
                            "run `flexrig ctl experiment release` with a larger --amplitude")
    amp0 = np.sqrt(p[strong] * f[1]) * 2

    def model(q):
        out = np.full_like(t, q[0])
        for i in range(len(strong)):
            fi, zi, a, b = q[1 + 4 * i: 5 + 4 * i]
            w = 2 * np.pi * fi
            wd = w * np.sqrt(max(1 - zi * zi, 1e-12))
            out += np.exp(-zi * w * t) * (a * np.cos(wd * t) + b * np.sin(wd * t))
        return out

    q0 = [y.mean()]
    for i, a in zip(strong, amp0):
        q0 += [f[i], 0.01, a, 0.0]
    res = least_squares(lambda q: model(q) - y, q0, x_scale="jac", method="lm", max_nfev=4000)
    J = res.jac
    dof = max(1, len(y) - len(q0))
    s2 = 2 * res.cost / dof
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        cov = np.full((len(q0), len(q0)), np.inf)
    fr = res.x[1::4]
    zr = res.x[2::4]
    order = np.argsort(fr)
    fs = np.sqrt(np.diag(cov))[1::4]
    zs = np.sqrt(np.diag(cov))[2::4]
    return Modes(fr[order], np.abs(zr[order]), fs[order], zs[order], f, p, t, y, model(res.x))


# ---- 3. the physical fit ------------------------------------------------------------------
@dataclass(frozen=True)
class Fitted:
    """One fitted parameter: its rig-file key, how to read it from a Rig and write it back.  The fit
    works on log(value) (every entry is positive)."""

    key: str  # "plant.flexural_rigidity_nm2", "strain_gauges[0].neutral_axis_m", ...
    unit: str
    get: Callable
    put: Callable


def _plant(name: str, unit: str) -> Fitted:
    return Fitted(f"plant.{name}", unit, lambda rig: getattr(rig.plant, name),
                  lambda rig, v: replace(rig, plant=replace(rig.plant, **{name: v})))


def _gauge(i: int) -> Fitted:
    def put(rig, v):
        g = list(rig.strain_gauges)
        g[i] = replace(g[i], neutral_axis_m=v)
        return replace(rig, strain_gauges=tuple(g))

    return Fitted(f"strain_gauges[{i}].neutral_axis_m", "m", lambda rig: rig.strain_gauges[i].neutral_axis_m, put)


def _hub(name: str, unit: str) -> Fitted:
    return Fitted(f"hub.{name}", unit, lambda rig: getattr(rig.hub, name),
                  lambda rig, v: replace(rig, hub=replace(rig.hub, **{name: v})))


HUB_FITTED = (("viscous_friction_nms_per_rad", "N m s/rad"),)  # fitted when the rig file's start is nonzero
HUB_UNMODELLED = ("backlash_rad",)  # (and cogging): not fitted (a start with them on is refused)


def _coulomb() -> Fitted:
    def put(rig, v):
        h = rig.hub  # the static level kept at its ratio to the Coulomb level (0: equal to it)
        ratio = h.static_friction_nm / h.coulomb_friction_nm if h.static_friction_nm else 0.0
        return replace(rig, hub=replace(h, coulomb_friction_nm=v, static_friction_nm=ratio * v))

    return Fitted("hub.coulomb_friction_nm", "N m", lambda rig: rig.hub.coulomb_friction_nm, put)


def fitted_parameters(rig) -> list[Fitted]:
    """The parameter vector: the plant's, then each gauge's gain (c: strain = c y''), then the
    hub's viscous friction and its Coulomb friction, each when the rig file starts it nonzero."""
    out = [_plant("flexural_rigidity_nm2", "N m^2"), _plant("linear_density_kg_per_m", "kg/m"), _plant("tip_mass_kg", "kg"),
           _plant("hub_inertia_kgm2", "kg m^2"), _plant("damping_ratio", "")]
    hub = [_hub(k, u) for k, u in HUB_FITTED if getattr(rig.hub, k) > 0]
    dry = [_coulomb()] if rig.hub.coulomb_friction_nm > 0 else []
    return out + [_gauge(i) for i in range(len(rig.strain_gauges))] + hub + dry


def check_hub(rig) -> None:
    """The fit simulates the hub's friction (viscous, and Coulomb with its static level) and its
    linear effects; a start with cogging or backlash on, or a static level without a Coulomb one,
    is refused (one line)."""
    h = rig.hub
    on = [k for k in HUB_UNMODELLED if getattr(h, k)] + (["cogging_amplitudes_nm"] if any(h.cogging_amplitudes_nm) else [])
    if on:
        raise IdentifyError(f"{rig.source} [hub]: identify fits the hub's friction and linear effects, not {', '.join(on)} (cogging is a "
                            "torque in the absolute motor angle, which a record's encoder offset leaves unknown; inside the play the "
                            f"motor moves unobserved); set {', '.join(on)} to 0 for the fit")
    if h.static_friction_nm and not h.coulomb_friction_nm:
        raise IdentifyError(f"{rig.source} [hub]: static_friction_nm = {h.static_friction_nm:g} with coulomb_friction_nm = 0: identify fits "
                            "the Coulomb level and keeps the static one at its ratio to it; give coulomb_friction_nm a start")


try:
    import numba
except ImportError:  # scipy.signal.dlsim serves (slower)
    numba = None


def _lsim(Ad, Bd, C, d, u):
    # (scipy.signal.dlsim steps in a Python loop, a second per 30-s record, and the fit needs
    # hundreds: the same recursion compiled, x[k+1] = Ad x[k] + Bd u[k], y = C x + d u, with the
    # free responses C Ad^k of every initial state)
    n2 = Ad.shape[0]
    ny = C.shape[0]
    N = u.shape[0]
    Y = np.zeros((N, ny))
    F = np.zeros((N, ny, n2))
    x = np.zeros(n2)
    xn = np.zeros(n2)
    P = C.copy()
    Pn = np.zeros((ny, n2))
    for k in range(N):
        for j in range(ny):
            acc = d[j] * u[k]
            for i in range(n2):
                acc += C[j, i] * x[i]
                F[k, j, i] = P[j, i]
            Y[k, j] = acc
        for i in range(n2):
            acc = Bd[i] * u[k]
            for l in range(n2):
                acc += Ad[i, l] * x[l]
            xn[i] = acc
        for i in range(n2):
            x[i] = xn[i]
        for j in range(ny):
            for l in range(n2):
                acc = 0.0
                for i in range(n2):
                    acc += P[j, i] * Ad[i, l]
                Pn[j, l] = acc
        for j in range(ny):
            for l in range(n2):
                P[j, l] = Pn[j, l]
    return Y, F


_LSIM = numba.njit(cache=True)(_lsim) if numba is not None else None


def output_rows(rig, model, channels: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Each channel as the rig's devices read it, y = C x + d tau (x the hub-beam state, tau the
    net hub torque): strain in microstrain at each gauge's c, acceleration at the tip, hub angle
    and velocity."""
    n = model.n_dof
    rows, ds = [], []
    for ch in channels:
        if ch == "theta":
            r = np.zeros(2 * n)
            r[0] = 1.0
            rows.append(r), ds.append(0.0)
        elif ch == "thetadot":
            r = np.zeros(2 * n)
            r[n] = 1.0
            rows.append(r), ds.append(0.0)
        elif ch == "accel":
            m = model.output("acceleration", rig.plant.length_m)
            rows.append(m.C), ds.append(m.d)
        else:
            g = rig.strain_gauges[int(ch[6:])]
            m = model.output("strain", g.location_m)
            rows.append(m.C * g.neutral_axis_m * 1e6), ds.append(m.d * g.neutral_axis_m * 1e6)
    return np.array(rows), np.array(ds)


def simulate(rig, u: np.ndarray, channels: list[str]):
    """The plant's forced response to u from rest and its free responses, per channel:
    (Y[k, channel], F[k, channel, state]); sensors as the rig's devices read them (strain in
    microstrain at each gauge's c, acceleration at the tip, hub angle and velocity)."""
    from .simrun import make_model

    model = make_model(rig)
    n = model.n_dof
    dt = 1.0 / rig.run.rate_hz
    hub = rig.hub
    if hub.ideal:
        Ad, Bd = model.zoh(dt)
        net = None
    else:  # the hub's linear effects: its exact step on [x, (the drive's lagged torque)] with the held command
        from sim_plant.hub import drive_command, linear_arrays

        AB, net = linear_arrays(model, hub, dt)
        Ad, Bd = np.ascontiguousarray(AB[:, :-1]), np.ascontiguousarray(AB[:, -1])
        if hub.torque_quantum_nm or hub.torque_slew_nm_per_s:
            cmd, prev = np.empty(len(u)), 0.0
            for k, tk in enumerate(u):
                cmd[k] = prev = drive_command(float(tk), prev, hub.torque_quantum_nm, hub.torque_slew_nm_per_s, dt)
            u = cmd
    ns = Ad.shape[0]  # 2n, plus the lagged torque with a current loop
    C, d = output_rows(rig, model, channels)
    rows = C
    if ns > 2 * n:
        C = np.hstack([C, np.zeros((len(rows), ns - 2 * n))])
    if net is not None:  # a feedthrough multiplies the net hub torque (friction and the lag included), not the command
        C, d = C + d[:, None] * net[None, :-1], d * net[-1]
    if _LSIM is not None:
        return _LSIM(Ad, Bd, C, d, np.ascontiguousarray(u, dtype=float))
    from scipy.signal import dlsim

    N = len(u)
    _, Y, _ = dlsim((Ad, Bd[:, None], C, d[:, None], 1.0 / rig.run.rate_hz), u)
    F = np.zeros((N, len(channels), ns))
    P = C.copy()
    for k in range(N):
        F[k] = P
        P = P @ Ad
    return Y, F


def _hub_run(z, mi, u, dt, XI, C, d, I_U, NETS, F, G, GT, TOL, NG, TC, TF, HROW, HSUB, E, LAD, NL, INTS, REALS, AMPS, HARMS,
             SEG_MODE, SEG_S, SEG_Z):
    # HubPlant's step (sim_plant.hub_kernel.step, compiled) tick by tick from z in mode mi under the
    # recorded commands u, each channel y[k] = C x[k] + d tau[k] read as `simulate` reads the linear
    # plant: the state at t_k, the net hub torque with the command u[k] applied
    N = u.shape[0]
    ny = C.shape[0]
    n2 = XI.shape[0]
    Y = np.zeros((N, ny))
    zc = z.copy()
    for k in range(N):
        for i in range(z.shape[0]):
            zc[i] = z[i]
        zc[I_U] = _DRIVE_COMMAND(u[k], z[I_U], REALS[4], REALS[5], dt)
        tau = 0.0
        for i in range(z.shape[0]):
            tau += NETS[mi, i] * zc[i]
        for j in range(ny):
            acc = d[j] * tau
            for i in range(n2):
                acc += C[j, i] * z[XI[i]]
            Y[k, j] = acc
        mi, _, _, _ = _HUB_STEP(z, mi, u[k], dt, F, G, GT, TOL, NG, TC, TF, HROW, HSUB, E, LAD, NL, INTS, REALS, AMPS, HARMS,
                                SEG_MODE, SEG_S, SEG_Z)
    return Y


_HUB_RUN = None


def _hub_arrays(rig):
    """HubPlant's arrays for this rig file's plant and hub (built once per trial rig: every record
    of one evaluation shares them)."""
    from sim_plant.hub import HubPlant

    from .simrun import make_model

    key = (rig.plant, rig.model, rig.hub, rig.run.rate_hz)
    got = _HUB_CACHE.get(key)
    if got is None:
        _HUB_CACHE.clear()
        plant = HubPlant(make_model(rig), rig.hub)
        got = _HUB_CACHE[key] = (plant, plant.arrays(1.0 / rig.run.rate_hz), plant._static_arrays()[8])
    return got


_HUB_CACHE: dict = {}


def simulate_hub(rig, u: np.ndarray, channels: list[str], x0: np.ndarray | None = None) -> np.ndarray:
    """The forced response to u from x0 (rest by default; its mode decided there, stuck or
    slipping, as HubPlant decides it) through HubPlant, the rig's own plant with the hub's every
    effect (stick and slip located, sim_plant.hub), per channel as `simulate` reads them."""
    global _HUB_RUN, _HUB_STEP, _DRIVE_COMMAND
    from sim_plant import hub_kernel

    plant, A, NETS = _hub_arrays(rig)
    model = plant.model
    dt = 1.0 / rig.run.rate_hz
    plant.z[:] = 0.0
    plant.z[plant.i_one] = 1.0
    if x0 is not None:
        plant.x = x0
    plant._decide_friction()
    n, ne = plant.n, plant.ne
    XI = np.array(list(range(n)) + list(range(ne, ne + n)), dtype=np.int64)
    C, d = output_rows(rig, model, channels)
    if _HUB_RUN is None:
        _HUB_STEP = hub_kernel.compiled()
        _DRIVE_COMMAND = numba.njit(cache=True)(hub_kernel.drive_command) if numba is not None else hub_kernel.drive_command
        _HUB_RUN = numba.njit(cache=True)(_hub_run) if numba is not None else _hub_run
    return _HUB_RUN(plant.z.copy(), plant.mode_index, np.ascontiguousarray(u, dtype=float), dt, XI, C, d, plant.i_u, NETS, *A)


OFFSET_CHANNELS = ("accel",)  # besides each strain gauge: a sensor whose zero is its own (bias)


@dataclass
class Fit:
    rig: object
    params: list[Fitted]
    values: np.ndarray
    std: np.ndarray
    corr: np.ndarray
    sigma: dict[str, float]  # each channel's residual RMS
    sims: list[dict[str, np.ndarray]]  # per record: channel -> simulated
    nfev: int = 0
    cost: float = 0.0
    channels: list[str] = field(default_factory=list)
    chi2: float = math.nan  # the weighted residual variance (1: residuals at the noise level)

    @property
    def explains(self) -> bool:
        """The residuals are near the noise (chi2 < CHI2_MAX): the covariance means something."""
        return self.chi2 < CHI2_MAX


def _residuals(rig, params, logv, recs, channels, weights, keep=None, states=None, run=None):
    """The weighted residuals of every record at the parameters exp(logv); the linear part (each
    record's initial state, or what `run` returns as its linear columns, and each biased sensor's
    offset) solved inside.  run(rig, i, rec) -> (Y, F) is the plant's response and the columns
    (default: `simulate`, the linear plant's forced and free responses)."""
    r = rig
    for p, v in zip(params, np.exp(logv)):
        r = p.put(r, float(v))
    w = np.array([weights[c] for c in channels])
    biased = np.array([c.startswith("strain") or c in OFFSET_CHANNELS for c in channels])
    out = []
    for i, rec in enumerate(recs):
        Y, F = simulate(r, rec.u, channels) if run is None else run(r, i, rec)
        N, ny, n2 = F.shape
        meas = rec.meas if rec.meas is not None else np.stack([rec.y[c] for c in channels], axis=1)
        # the linear part: the initial state (every channel) and each biased sensor's offset
        A = np.zeros((N, ny, n2 + int(biased.sum())))
        A[:, :, :n2] = F
        for col, j in enumerate(np.flatnonzero(biased)):
            A[:, j, n2 + col] = 1.0
        A *= w[None, :, None]
        b = (meas - Y) * w[None, :]
        ok = ~np.isnan(b)
        if ok.all():  # (the usual case: no frame missing) views, no copies
            Aw, bw = A.reshape(-1, A.shape[2]), b.ravel()
        else:
            Aw, bw = A[ok], b[ok]
        # the normal equations with the columns scaled to unit norm (the lstsq SVD of a 10^5-row
        # matrix was 90 % of the fit's time; scaled, the normal matrix is well conditioned here)
        G = Aw.T @ Aw
        scale = np.sqrt(np.diag(G)).clip(1e-300)
        coef = np.linalg.solve(G / np.outer(scale, scale), (Aw.T @ bw) / scale) / scale
        out.append(bw - Aw @ coef)
        if states is not None:
            states.append(coef[:n2])
        if keep is not None:
            lin = np.einsum("kjc,c->kj", A, coef) / w[None, :]
            keep.append({c: Y[:, j] + lin[:, j] for j, c in enumerate(channels)})
    return np.concatenate(out)


def noise_levels(recs: list[Record], channels: list[str], codec) -> dict[str, float]:
    """Each channel's noise: the spread over the records' rest windows before the torque, at
    least its signal's quantisation (resolution / sqrt(12))."""
    res = {"theta": ("MotorFeedback", "EncoderAngle"), "thetadot": ("MotorFeedback", "HubVelocity"), "accel": ("TipAccel", "TipAcceleration")}
    out = {}
    for c in channels:
        msg, sig = res.get(c, ("StrainSample", f"Strain{c[6:]}"))
        q = codec.resolution(msg, sig) / math.sqrt(12.0)
        rest = [np.nanstd(r.y[c][: max(2, r.start - 1)]) for r in recs]
        out[c] = max(q, float(np.nanmedian(rest)))
    return out


def frequency_start(rig, params: list[Fitted], x0: np.ndarray, modes: Modes) -> np.ndarray:
    """The start moved so that the model's free modes are the measured ones: EI alone for one
    measured mode (f ~ sqrt(EI)), EI and the tip mass for two or more (least squares on the
    frequencies), the other values the rig file's."""
    from scipy.optimize import least_squares

    from .simrun import make_model

    x = x0.copy()
    f_meas = modes.f_hz
    f_model = make_model(rig).hub_beam_frequencies()[0] / (2 * np.pi)
    x[0] += 2 * np.log(f_meas[0] / f_model)
    if len(f_meas) < 2:
        return x
    free = [0, 2]  # EI, the tip mass

    def res(v):
        y = x.copy()
        y[free] = v
        r = rig
        for p, val in zip(params, np.exp(y)):
            r = p.put(r, float(val))
        f = make_model(r).hub_beam_frequencies()[: len(f_meas)] / (2 * np.pi)
        return np.log(f / f_meas)

    try:
        sol = least_squares(res, x[free], method="lm", max_nfev=200)
        x[free] = sol.x
    except Exception:  # (a trial plant the model cannot discretise: keep the one-mode start)
        pass
    return x


def physical_fit(rig, recs: list[Record], modes: Modes | None, channels: list[str], noise: dict[str, float], max_nfev: int = 60) -> Fit:
    from scipy.optimize import least_squares

    params = fitted_parameters(rig)
    p0 = rig.plant
    floor = {"plant.tip_mass_kg": 0.1 * p0.linear_density_kg_per_m * p0.length_m, "plant.damping_ratio": 1e-3}  # a start for a value given as 0
    x0 = np.log([p.get(rig) if p.get(rig) > 0 else floor.get(p.key, 1e-6) for p in params])
    if modes is not None:
        x0 = frequency_start(rig, params, x0, modes)
        if p0.damping_ratio <= 0 and len(modes.zeta):
            x0[4] = np.log(max(float(modes.zeta[0]), 1e-4))
    weights = {c: 1.0 / noise[c] for c in channels}
    for rec in recs:
        rec.meas = np.stack([rec.y[c] for c in channels], axis=1)
    fun = lambda v: _residuals(rig, params, v, recs, channels, weights)  # noqa: E731
    res = least_squares(fun, x0, x_scale=1.0, diff_step=1e-5, method="trf", max_nfev=max_nfev)
    return _fit_result(rig, params, res, recs, channels, weights)


def _fit_result(rig, params, res, recs, channels, weights, run=None) -> Fit:
    """The Fit at least_squares' solution: the covariance s^2 (J^T J)^-1 from its Jacobian."""
    sigma = {}
    J = res.jac
    dof = max(1, len(res.fun) - len(params))
    s2 = 2 * res.cost / dof  # the weighted residual variance: about 1 when the model explains the records to their noise
    cov = np.linalg.pinv(J.T @ J) * s2
    std_log = np.sqrt(np.clip(np.diag(cov), 0, None))
    vals = np.exp(res.x)
    corr = cov / np.outer(std_log, std_log).clip(1e-300)
    fitted = rig
    for p, v in zip(params, vals):
        fitted = p.put(fitted, float(v))
    keep = []
    _residuals(rig, params, res.x, recs, channels, weights, keep, run=run)
    for c in channels:
        e = np.concatenate([r.y[c] - s[c] for r, s in zip(recs, keep)])
        sigma[c] = float(np.sqrt(np.nanmean(e**2)))
    # the delta method: d value = value d log(value)
    return Fit(fitted, params, vals, vals * std_log, corr, sigma, keep, res.nfev, float(res.cost), channels, float(s2))


def correlation_time(e: np.ndarray, max_lag: int = 1000) -> float:
    """The integrated autocorrelation time 1 + 2 sum rho_k of a residual series (summed while
    rho_k >= 0.05): how many samples count as one independent one."""
    e = e[~np.isnan(e)]
    e = e - e.mean()
    v = float(e @ e)
    tau = 1.0
    for k in range(1, min(max_lag, len(e) // 4)):
        r = float(e[:-k] @ e[k:]) / v if v > 0 else 0.0
        if r < 0.05:
            break
        tau += 2.0 * r
    return tau


def residual_noise(recs: list[Record], sims: list[dict], channels: list[str], floor: dict[str, float]) -> dict[str, float]:
    """Each channel's noise as a fit's residuals show it: their RMS (at least the quantisation
    floor's share of `floor`) times the square root of their correlation time.  A stuck hub holds
    the encoder's quantisation error for the whole stick phase (correlation times of 10-30
    samples): weighted as white noise, the angle would count ten times as many independent
    samples as it has."""
    out = {}
    for c in channels:
        es = [r.y[c] - s[c] for r, s in zip(recs, sims)]
        rms = float(np.sqrt(np.nanmean(np.concatenate(es) ** 2)))
        tau = float(np.median([correlation_time(e) for e in es]))
        out[c] = max(rms, 1e-3 * floor[c]) * math.sqrt(tau)
    return out


DRY_START_NFEV = 10  # stage 1's evaluations when stage 2 follows (its values are stage 2's start)
DRY_PASSES = 2  # stage 2's fits, each from the beam's initial states the one before found (their columns linearised there)


def dry_friction_fit(rig, fit1: Fit, recs: list[Record], channels: list[str], noise: dict[str, float]) -> Fit:
    """Stage 2, the hub's Coulomb friction (its static level kept at the rig file's ratio to it):
    every parameter of stage 1 (fit1, the plant with the dry friction off) and the Coulomb level
    fitted again through HubPlant, stick and slip located, driven by each record's recorded
    torque.  A stick-slip plant has no free responses to project the initial state on, so each
    record starts from stage 1's beam state with the hub at rest (the experiments start from a
    still hub; its angle is the encoder channel's offset), and the beam state's correction enters
    linearly through HubPlant's own sensitivity to it (finite differences at the pass's start),
    with the sensors' offsets; DRY_PASSES passes, each linearised where the one before ended."""
    from scipy.optimize import least_squares

    from .simrun import make_model

    params = fitted_parameters(rig)
    h = rig.hub
    start = replace(fit1.rig, hub=replace(fit1.rig.hub, coulomb_friction_nm=h.coulomb_friction_nm, static_friction_nm=h.static_friction_nm))
    x = np.log([p.get(start) for p in params])
    weights = {c: 1.0 / noise[c] for c in channels}
    states = []
    _residuals(fit1.rig, fit1.params, np.log(fit1.values), recs, channels, weights, states=states)
    n = make_model(rig).n_dof
    beam = [i for i in range(2 * n) if i not in (0, n)]  # the beam's coordinates and velocities (the hub's: at rest)
    starts = []
    for st in states:
        x0 = np.zeros(2 * n)
        x0[beam] = st[beam]
        starts.append(x0)
    ith = channels.index("theta")
    sens: dict[int, np.ndarray] = {}

    def run(r, i, rec):
        Y = simulate_hub(r, rec.u, channels, starts[i])
        if i not in sens:  # the pass's linear columns: the beam state's (finite differences), the hub angle's
            cols = []
            for c in beam:
                dx = 1e-3 * abs(starts[i][c]) + 1e-9
                xp = starts[i].copy()
                xp[c] += dx
                cols.append((simulate_hub(r, rec.u, channels, xp) - Y) / dx)
            one = np.zeros_like(Y)
            one[:, ith] = 1.0
            sens[i] = np.stack(cols + [one], axis=2)
        return Y, sens[i]

    for k in range(DRY_PASSES):
        sens.clear()
        fun = lambda v: _residuals(start, params, v, recs, channels, weights, run=run)  # noqa: E731
        res = least_squares(fun, x, x_scale=1.0, diff_step=1e-4, method="trf", max_nfev=30)
        x = res.x
        moved = []  # each record's beam state moved by this pass's linear correction, linearised there anew
        _residuals(start, params, x, recs, channels, weights, states=moved, run=run)
        for x0, m in zip(starts, moved):
            x0[beam] += m[: len(beam)]
    # the last fit on the last pass's linearisation, each channel weighted by what that pass left in
    # it, its correlation in time counted (residual_noise): the covariance comes from this one
    keep = []
    _residuals(start, params, x, recs, channels, weights, keep, run=run)
    weights = {c: 1.0 / v for c, v in residual_noise(recs, keep, channels, noise).items()}
    fun = lambda v: _residuals(start, params, v, recs, channels, weights, run=run)  # noqa: E731
    res = least_squares(fun, x, x_scale=1.0, diff_step=1e-4, method="trf", max_nfev=30)
    return _fit_result(start, params, res, recs, channels, weights, run=run)


def model_modes(rig) -> tuple[np.ndarray, np.ndarray]:
    """The free hub-beam system's frequencies (Hz) and damping ratios, from the eigenvalues of A."""
    from .simrun import make_model

    lam = np.linalg.eigvals(make_model(rig).A)
    lam = lam[lam.imag > 1e-6]
    w = np.abs(lam)
    order = np.argsort(w)
    return w[order] / (2 * np.pi), (-lam.real / w)[order]


# ---- the command --------------------------------------------------------------------------
@dataclass
class Identified:
    fit: Fit
    modes: Modes
    model_f: np.ndarray
    model_zeta: np.ndarray
    recs: list[Record]
    log: Log


def identify(log_path: Path, rig) -> Identified:
    if rig.driver.profile != "flexrig":
        raise IdentifyError(f"identify reads the flexrig driver's frames; this rig's driver is {rig.driver.profile}")
    check_hub(rig)
    codec = rig.codec()
    log = read_log(log_path, codec)
    rate = rig.run.rate_hz
    strain_signals = [f"Strain{i}" for i in range(len(rig.strain_gauges))]
    recs = records(log, rate, strain_signals)
    check_excitation(recs, log_path)
    rel = next(r for r in recs if r.kind == "release")
    t, y = free_decay(rel, rate)
    modes = modal_fit(t, y, rate, rig.model.modes, log_path)
    channels = ["theta", "thetadot", "accel"] + [f"strain{i}" for i in range(len(rig.strain_gauges))]
    noise = noise_levels(recs, channels, codec)
    h = rig.hub
    # stage 1 on the plant without the dry friction (the linear fit, variable projection); with a
    # Coulomb level in the start, stage 2 fits it with every other value through HubPlant
    lin = replace(rig, hub=replace(h, coulomb_friction_nm=0.0, static_friction_nm=0.0))
    fit = physical_fit(lin, recs, modes, channels, noise, max_nfev=DRY_START_NFEV if h.coulomb_friction_nm else 60)
    if h.coulomb_friction_nm:
        fit = dry_friction_fit(rig, fit, recs, channels, noise)
    mf, mz = model_modes(fit.rig)
    return Identified(fit, modes, mf, mz, recs, log)


def toml_value(v) -> str:
    # (the standard library reads TOML, tomllib, but does not write it: the few value types a rig
    # file holds, written here)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return "inf" if v == math.inf else "-inf" if v == -math.inf else "nan" if v != v else repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def dump_toml(data: dict, comments: dict[str, str] | None = None) -> str:
    """Tables and arrays of tables, one level of nesting below them ([firmware] with [[firmware.channels]])."""
    comments = comments or {}
    lines = []

    def table(name: str, d: dict, array: bool = False):
        lines.append(("[[" + name + "]]") if array else ("[" + name + "]"))
        subs = []
        for k, v in d.items():
            if isinstance(v, dict):
                subs.append((k, v, False))
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                subs.append((k, v, True))
            else:
                note = comments.get(f"{name}.{k}")
                lines.append(f"{k} = {toml_value(v)}" + (f"  # {note}" if note else ""))
        lines.append("")
        for k, v, arr in subs:
            if arr:
                for x in v:
                    table(f"{name}.{k}", x, True)
            else:
                table(f"{name}.{k}", v)

    for k, v in data.items():
        if isinstance(v, list):
            for x in v:
                table(k, x, True)
        else:
            table(k, v)
    return "\n".join(lines)


def identified_toml(idf: Identified, rig, log_path: Path) -> str:
    """The input rig file with the fitted values, and [identification] with the uncertainties."""
    from .rigfile import read_rig_file

    data = read_rig_file(Path(rig.source)) if rig.source != "<defaults>" else {}
    fit = idf.fit
    plant = dict(data.get("plant", {}))
    hub = dict(data.get("hub", {}))
    gauges = [dict(g) for g in data.get("strain_gauges", [{}] * len(rig.strain_gauges))]
    for g, cfg in zip(gauges, rig.strain_gauges):
        g.setdefault("location_m", cfg.location_m)
    comments = {}
    unc = {}
    for p, v, s in zip(fit.params, fit.values, fit.std):
        name = p.key.split(".")[-1]
        if p.key.startswith("plant."):
            plant[name] = float(f"{v:.6g}")
            comments[f"plant.{name}"] = f"+- {K_SIGMA * s:.3g} {p.unit}".rstrip()
            unc[f"{name}_uncertainty"] = float(f"{K_SIGMA * s:.4g}")
        elif p.key.startswith("hub."):
            hub[name] = float(f"{v:.6g}")
            comments[f"hub.{name}"] = f"+- {K_SIGMA * s:.3g} {p.unit}"
            unc[f"{name}_uncertainty"] = float(f"{K_SIGMA * s:.4g}")
            if name == "coulomb_friction_nm" and fit.rig.hub.static_friction_nm:
                hub["static_friction_nm"] = float(f"{fit.rig.hub.static_friction_nm:.6g}")
                comments["hub.static_friction_nm"] = "not fitted: kept at the rig file's ratio to coulomb_friction_nm"
        else:
            i = int(p.key.split("[")[1].split("]")[0])
            gauges[i]["neutral_axis_m"] = float(f"{v:.6g}")
    plant.setdefault("length_m", rig.plant.length_m)
    out = dict(data)
    out["plant"] = {"length_m": plant.pop("length_m"), **plant}
    out["strain_gauges"] = gauges
    if hub:
        out["hub"] = hub
    gi = [i for i, p in enumerate(fit.params) if p.key.startswith("strain_gauges")]
    out["identification"] = {
        "log": str(log_path),
        **unc,
        "neutral_axis_m_uncertainty": [float(f"{K_SIGMA * fit.std[i]:.4g}") for i in gi],
        "mode_frequencies_hz": [float(f"{x:.6g}") for x in idf.modes.f_hz],
        "mode_frequency_uncertainties_hz": [float(f"{K_SIGMA * x:.4g}") for x in idf.modes.f_std],
        "mode_damping_ratios": [float(f"{x:.5g}") for x in idf.modes.zeta],
        "mode_damping_uncertainties": [float(f"{K_SIGMA * x:.4g}") for x in idf.modes.zeta_std],
    }
    head = (f"# Identified by `flexrig identify {log_path}` from {len(idf.recs)} experiments ({', '.join(r.kind for r in idf.recs)}).\n"
            f"# Each value's uncertainty is {K_SIGMA:g} standard deviations (the fit's Jacobian): [identification].\n\n")
    return head + dump_toml(out, comments)


def write_report(out: Path, idf: Identified, rig, log_path: Path, wall_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fit, m = idf.fit, idf.modes
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), dpi=100)
    ax[0].semilogy(m.psd_f, m.psd)
    for f in m.f_hz:
        ax[0].axvline(f, color="C1", ls="--", lw=0.8)
    for f in idf.model_f:
        ax[0].axvline(f, color="C2", ls=":", lw=0.8)
    ax[0].set_xlim(0, max(5.0, 1.5 * float(max(m.f_hz.max(), 1.0))))
    ax[0].set_xlabel("frequency (Hz)")
    ax[0].set_ylabel("strain PSD (ustrain^2/Hz)")
    ax[0].set_title("release: free vibration (dashed measured, dotted fitted model)")
    ax[1].plot(m.t, m.y, lw=0.6, label="measured")
    ax[1].plot(m.t, m.fit, lw=0.6, label="damped sinusoids")
    ax[1].set_xlabel("time after the doublet (s)")
    ax[1].set_ylabel("strain (ustrain)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "modes.png")
    plt.close(fig)
    n = len(fit.channels)
    fig, ax = plt.subplots(n, 1, figsize=(8, 1.9 * n), dpi=100, sharex=True)
    units = {"theta": "rad", "thetadot": "rad/s", "accel": "m/s^2"}
    t_off = 0.0
    for rec, sim in zip(idf.recs, fit.sims):
        t = t_off + np.arange(len(rec.u)) / rig.run.rate_hz
        for a, c in zip(ax, fit.channels):
            a.plot(t, rec.y[c], lw=0.5, color="C0")
            a.plot(t, sim[c], lw=0.5, color="C3")
            a.set_ylabel(f"{c} ({units.get(c, 'ustrain')})", fontsize=8)
        ax[0].annotate(rec.kind, (t[0], 1.0), xycoords=("data", "axes fraction"), fontsize=8, va="top")
        t_off = t[-1] + 0.2
    ax[0].set_title("measured (blue) against the fitted model (red), records end to end")
    ax[-1].set_xlabel("time (s, records end to end)")
    fig.tight_layout()
    fig.savefig(out / "records.png")
    plt.close(fig)
    fig, ax = plt.subplots(n, 1, figsize=(8, 1.6 * n), dpi=100, sharex=True)
    t_off = 0.0
    for rec, sim in zip(idf.recs, fit.sims):
        t = t_off + np.arange(len(rec.u)) / rig.run.rate_hz
        for a, c in zip(ax, fit.channels):
            a.plot(t, rec.y[c] - sim[c], lw=0.4)
            a.set_ylabel(c, fontsize=8)
        t_off = t[-1] + 0.2
    ax[0].set_title("residuals (measured - fitted)")
    fig.tight_layout()
    fig.savefig(out / "residuals.png")
    plt.close(fig)

    lines = [f"# Identification of {log_path.name}", "",
             f"`flexrig identify {log_path}" + (f" --rig {rig.source}" if rig.source != "<defaults>" else "") + "`: "
             f"{idf.log.frames} frames ({idf.log.dropped} dropped by the E2E checks), experiments: "
             + ", ".join(f"{r.kind} at {r.t0 + r.start / rig.run.rate_hz:.2f} s" for r in idf.recs) + f"; {wall_s:.1f} s.", "",
             "## Modal frequencies and damping (release, free vibration)", "",
             "| mode | measured f (Hz) | fitted model f (Hz) | measured damping | fitted model damping |", "|---|---|---|---|---|"]
    for i, (f, fs, z, zs) in enumerate(zip(m.f_hz, m.f_std, m.zeta, m.zeta_std)):
        mf = idf.model_f[i] if i < len(idf.model_f) else math.nan
        mz = idf.model_zeta[i] if i < len(idf.model_zeta) else math.nan
        lines.append(f"| {i + 1} | {f:.4f} +- {K_SIGMA * fs:.2g} | {mf:.4f} | {z:.4g} +- {K_SIGMA * zs:.2g} | {mz:.4g} |")
    lines += ["", f"## Physical parameters (uncertainty: {K_SIGMA:g} standard deviations)", "",
              "| parameter | start (rig file) | identified | uncertainty |", "|---|---|---|---|"]
    for p, v, s in zip(fit.params, fit.values, fit.std):
        lines.append(f"| `{p.key}` | {p.get(rig):.6g} | {v:.6g} | +- {K_SIGMA * s:.3g} {p.unit} ({100 * K_SIGMA * s / v:.2g} %) |")
    lines += ["", "## Residuals", "", f"Weighted residual variance {fit.chi2:.3g} (1: the residuals are the sensors' noise). "
              + ("" if fit.explains else f"**Above {CHI2_MAX:g}: the fitted model does not explain the records; the uncertainties above "
                 "are not to be trusted** (a start far from the plant, or an effect the model lacks: start from better values).") ,
              "", "| channel | RMS residual |", "|---|---|"]
    lines += [f"| {c} | {s:.4g} {units.get(c, 'ustrain')} |" for c, s in fit.sigma.items()]
    if rig.hub.coulomb_friction_nm and rig.hub.static_friction_nm:
        lines += ["", f"`hub.static_friction_nm` is not fitted: it is kept at the rig file's ratio to the Coulomb level "
                  f"({rig.hub.static_friction_nm / rig.hub.coulomb_friction_nm:.4g}), {fit.rig.hub.static_friction_nm:.6g} N m."]
    big = [(fit.params[i].key, fit.params[j].key, fit.corr[i, j]) for i in range(len(fit.params)) for j in range(i) if abs(fit.corr[i, j]) > 0.9]
    if big:
        lines += ["", "Strongly correlated estimates (|r| > 0.9): " + "; ".join(f"{a} / {b}: {r:+.3f}" for a, b, r in big) + "."]
    lines += ["", "Figures: `modes.png` (spectrum, free decay), `records.png` (measured against simulated), `residuals.png`.", ""]
    (out / "report.md").write_text("\n".join(lines))
