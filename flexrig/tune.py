"""`flexrig tune --rig RIG --out DIR [--dask ADDRESS]`: kp, kv and each channel's kf for the rig
file's plant, by the compiled sweep kernel (sim_plant.sweep.run_batch through flexrig.sweep's
run_cases: local cores or a Dask cluster).

Objective: the tip's settling time (sim_plant.metrics, 2 % band) of a step to theta_f, minimised
under the limits
  - tip overshoot <= max_overshoot_pct,
  - peak torque <= torque_fraction * the firmware's torque_limit_nm (no saturation),
  - the sampled-data margin 1 - dt (kp + sum kf f^2) / (2 kv) >= min_margin at the loop rate,
    with f the peak base strain of the run (base-strain channels; the chosen gains are then run
    on the firmware object, whose own DtMargin is reported),
  - robustness: the best candidates are run again on every corner of the identified uncertainty
    box ([identification] *_uncertainty, or +-spread where none is stated) and ranked by their
    worst settling time, every corner meeting every limit.

The candidates: a grid around the rig file's gains (the rig's own gains are one of them, so the
result is never worse than them by this objective), then a finer grid around the best."""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import numpy as np


UNCERTAIN = ("flexural_rigidity_nm2", "linear_density_kg_per_m", "tip_mass_kg", "hub_inertia_kgm2", "damping_ratio")


@dataclass(frozen=True)
class Limits:
    max_overshoot_pct: float = 5.0
    torque_fraction: float = 0.95
    min_margin: float = 0.5
    spread: float = 0.0  # relative +- where the rig file states no uncertainty (0: the nominal plant only)
    duration_s: float = 10.0
    robust_candidates: int = 12


@dataclass
class Candidate:
    kp: float
    kv: float
    kf: tuple[float, ...]
    nominal: dict = field(default_factory=dict)
    worst: dict | None = None
    feasible: bool = False
    why: str = ""

    @property
    def objective(self) -> float:
        m = self.worst if self.worst is not None else self.nominal
        return m["tip_settle_s"] if self.feasible else math.inf


def margin(kp: float, kv: float, kf: tuple[float, ...], channels, peak_base_strain: float, dt: float) -> float:
    """The sampled-data condition's margin at the run's peak base strain (base-strain channels)."""
    s = sum(k * peak_base_strain**2 for k, c in zip(kf, channels) if c.kind == "strain" and c.location_m == 0.0)
    return 1.0 - dt * (kp + s) / (2.0 * kv)


def violation(c: Candidate, m: dict, rig, lim: Limits) -> str:
    """Which limit a run breaks ('' if none)."""
    if m.get("faulted"):
        return "faulted"
    if m["tip_overshoot_pct"] > lim.max_overshoot_pct:
        return f"overshoot {m['tip_overshoot_pct']:.2f} %"
    tl = rig.firmware.limits.torque_limit_nm
    if m["peak_torque"] > lim.torque_fraction * tl:
        return f"peak torque {m['peak_torque']:.3g} N m"
    mg = margin(c.kp, c.kv, c.kf, rig.firmware.gains.channels, m["peak_base_strain"], 1.0 / rig.run.rate_hz)
    if mg < lim.min_margin:
        return f"sampled-data margin {mg:.3f}"
    if m["final_theta_error"] > 0.02 * abs(rig.firmware.theta_f_rad):
        return "not settled at the end"
    return ""


def _cases(rig, cands: list[Candidate], plants: list):
    from sim_plant.sweep import Case

    chans = rig.firmware.gains.channels
    out = []
    for c in cands:
        ch = tuple(replace(x, kf=k) for x, k in zip(chans, c.kf))
        for p in plants:
            out.append(Case(params=p, kp=c.kp, kv=c.kv, channels=ch, theta_f=rig.firmware.theta_f_rad, rate_hz=rig.run.rate_hz,
                            torque_limit=rig.firmware.limits.torque_limit_nm, hub=rig.hub))
    return out


def corners(rig, spread: float) -> list:
    """The plant at every corner of its uncertainty box (the nominal plant first)."""
    p = rig.plant
    info = rig.identification
    axes = []
    for k in UNCERTAIN:
        v = getattr(p, k)
        u = info.plant_uncertainty(k) or spread * v
        if u > 0:
            axes.append((k, [max(v - u, 0.0 if k in ("tip_mass_kg", "damping_ratio") else v * 1e-3), v + u]))
    out = [p]
    if not axes:
        return out
    for combo in itertools.product(*[vals for _, vals in axes]):
        out.append(replace(p, **{k: v for (k, _), v in zip(axes, combo)}))
    return out


def _grid(kp0, kv0, kf0, span: float, n: int, nch: int):
    g = lambda x0: np.geomspace(x0 / span, x0 * span, n)  # noqa: E731
    kfs = [np.concatenate([[0.0], g(max(k, 50.0))]) if span > 2 else g(max(k, 1e-3)) for k in kf0]
    for kp, kv, *kf in itertools.product(g(kp0), g(kv0), *kfs):
        yield Candidate(float(kp), float(kv), tuple(float(x) for x in kf))


def evaluate(rig, cands: list[Candidate], plants: list, lim: Limits, run) -> None:
    res = run(_cases(rig, cands, plants))
    n = len(plants)
    for i, c in enumerate(cands):
        ms = res[i * n:(i + 1) * n]
        if n == 1:
            c.nominal = ms[0]
        else:
            c.worst = {k: max(m[k] for m in ms) for k in ("tip_settle_s", "tip_overshoot_pct", "peak_torque", "peak_base_strain",
                                                          "final_theta_error", "theta_settle_s")}
            c.worst["faulted"] = any(m["faulted"] for m in ms)
        bad = next((w for m in ms if (w := violation(c, m, rig, lim))), "")
        c.feasible, c.why = not bad, bad


@dataclass
class TuneResult:
    chosen: Candidate
    own: Candidate
    candidates: list[Candidate]
    robust: list[Candidate]
    plants: list
    sweep_s: float
    cases: int
    firmware_margin: float = math.nan
    responses: dict = field(default_factory=dict)


def tune(rig, lim: Limits, run_cases_fn, progress=None) -> TuneResult:
    """run_cases_fn(cases) -> metrics per case (the sweep engine, local or on a cluster)."""
    import time

    g = rig.firmware.gains
    kf0 = tuple(c.kf for c in g.channels)
    own = Candidate(g.kp_nm_per_rad, g.kv_nms_per_rad, kf0)
    nominal = [rig.plant]
    t0 = time.perf_counter()
    ncases = 0

    def run(cases):
        nonlocal ncases
        ncases += len(cases)
        return run_cases_fn(cases)

    coarse = [own] + list(_grid(g.kp_nm_per_rad, g.kv_nms_per_rad, kf0, 4.0, 9, len(kf0)))
    evaluate(rig, coarse, nominal, lim, run)
    best = min(coarse, key=lambda c: c.objective)
    fine = []
    if math.isfinite(best.objective):
        fine = list(_grid(best.kp, best.kv, best.kf if any(best.kf) else kf0, 1.5, 7, len(kf0)))
        evaluate(rig, fine, nominal, lim, run)
    allc = coarse + fine
    feasible = sorted([c for c in allc if c.feasible], key=lambda c: c.objective)
    plants = corners(rig, lim.spread)
    top = feasible[: lim.robust_candidates]
    if own not in top:
        top.append(own)
    robust = [Candidate(c.kp, c.kv, c.kf, c.nominal) for c in top]
    if len(plants) > 1:
        evaluate(rig, robust, plants, lim, run)
    else:
        for r, c in zip(robust, top):
            r.feasible, r.why = c.feasible, c.why
    sweep_s = time.perf_counter() - t0
    ok = [r for r in robust if r.feasible]
    chosen = min(ok, key=lambda c: (c.objective, c.kp)) if ok else min(robust, key=lambda c: c.nominal.get("tip_settle_s", math.inf))
    own_r = next(r for r in robust if (r.kp, r.kv, r.kf) == (own.kp, own.kv, own.kf))
    return TuneResult(chosen, own_r, allc, robust, plants, sweep_s, ncases)


def check_on_firmware(rig, c: Candidate) -> tuple[float, object]:
    """The chosen gains on the firmware object (sim_plant.direct): its smallest DtMargin over the
    run, and the trajectory (the closed-loop response)."""
    from sim_plant.direct import run_direct

    from .simrun import make_model

    chans = tuple(replace(x, kf=k) for x, k in zip(rig.firmware.gains.channels, c.kf))
    from firmware_model import Gains

    cfg = replace(rig.firmware, gains=Gains(c.kp, c.kv, chans), zero_window_s=0.0)
    run = run_direct(make_model(rig), cfg, 10.0)
    margins = [r.dt_margin for r in run.firmware.records if r.dt_margin == r.dt_margin]
    return (min(margins) if margins else math.nan), run.trajectory


def fragment(rig, c: Candidate) -> str:
    from .identify import dump_toml

    chans = [{"kind": ch.kind, "location_m": ch.location_m, "kf": float(f"{k:.5g}")} for ch, k in zip(rig.firmware.gains.channels, c.kf)]
    data = {"firmware": {"kp_nm_per_rad": float(f"{c.kp:.5g}"), "kv_nms_per_rad": float(f"{c.kv:.5g}"), "channels": chans}}
    return (f"# Gains chosen by `flexrig tune` for {rig.source}: tip settles in {c.objective:.3f} s (worst case over the plant's uncertainty).\n"
            "# Merge into the rig file's [firmware] (the channels' other keys keep their values).\n\n" + dump_toml(data))


def write_report(out, rig, res: TuneResult, lim: Limits, argv: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100)
    feas = [c for c in res.candidates if c.feasible]
    infe = [c for c in res.candidates if not c.feasible and c.nominal and not c.nominal.get("faulted")]
    ax.scatter([c.nominal["tip_overshoot_pct"] for c in infe], [c.nominal["tip_settle_s"] for c in infe], s=6, color="0.75", label="outside a limit")
    ax.scatter([c.nominal["tip_overshoot_pct"] for c in feas], [c.nominal["tip_settle_s"] for c in feas], s=8, color="C0", label="inside every limit")
    ch, own = res.chosen, res.own
    ax.scatter([ch.nominal["tip_overshoot_pct"]], [ch.nominal["tip_settle_s"]], s=120, marker="*", color="C3", zorder=5,
               label=f"chosen: kp {ch.kp:.3g}, kv {ch.kv:.3g}, kf {', '.join(f'{k:.3g}' for k in ch.kf)}")
    ax.scatter([own.nominal["tip_overshoot_pct"]], [own.nominal["tip_settle_s"]], s=60, marker="D", color="C2", zorder=5,
               label=f"rig file's: kp {own.kp:.3g}, kv {own.kv:.3g}, kf {', '.join(f'{k:.3g}' for k in own.kf)}")
    ax.axvline(lim.max_overshoot_pct, color="k", ls=":", lw=0.8)
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlim(left=0.0)
    ax.set_yscale("log")
    ax.set_xlabel("tip overshoot (%)")
    ax.set_ylabel("tip settling time (s)")
    ax.set_title("candidates on the nominal plant")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "tradeoff.png")
    plt.close(fig)
    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5), dpi=100, sharex=True)
    for name, tr in res.responses.items():
        ax[0].plot(tr.t, tr.tip_angle, label=name)
        ax[1].plot(tr.t, tr.tau, label=name)
    ax[0].axhline(rig.firmware.theta_f_rad, color="k", lw=0.7, ls=":")
    ax[0].set_ylabel("tip angle p(L)/L (rad)")
    ax[1].set_ylabel("torque (N m)")
    ax[1].set_xlabel("time (s)")
    ax[0].legend(fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "response.png")
    plt.close(fig)
    better = (own.objective - ch.objective) / own.objective * 100 if math.isfinite(own.objective) and own.objective > 0 else math.nan
    lines = [f"# Gains for {rig.source}", "", f"`{argv}`", "",
             f"Objective: tip settling time (2 % band) of a step to {rig.firmware.theta_f_rad:g} rad, worst over {len(res.plants)} plant(s) "
             f"(the nominal and the corners of its uncertainty box); limits: overshoot <= {lim.max_overshoot_pct:g} %, peak torque <= "
             f"{lim.torque_fraction:g} x {rig.firmware.limits.torque_limit_nm:g} N m, sampled-data margin >= {lim.min_margin:g} at "
             f"{rig.run.rate_hz:g} Hz.", "",
             f"{len(res.candidates)} candidates on the nominal plant, the best {len(res.robust)} on every plant: {res.cases} closed loops "
             f"in {res.sweep_s:.2f} s (compiled sweep kernel).", "",
             "| gains | tip settling (s) nominal | worst | overshoot (%) worst | peak torque (N m) worst | limits |", "|---|---|---|---|---|---|"]
    for name, c in (("chosen", ch), ("rig file's", own)):
        w = c.worst or c.nominal
        lines.append(f"| {name}: kp {c.kp:.4g}, kv {c.kv:.4g}, kf {', '.join(f'{k:.4g}' for k in c.kf)} | {c.nominal['tip_settle_s']:.3f} | "
                     f"{w['tip_settle_s']:.3f} | {w['tip_overshoot_pct']:.2f} | {w['peak_torque']:.3g} | {c.why or 'all met'} |")
    lines += ["", f"By the objective the chosen gains are {better:.1f} % better than the rig file's." if better == better else "",
              f"On the firmware object the chosen gains' smallest DtMargin over the run is {res.firmware_margin:.4f}.", "",
              "Figures: `tradeoff.png` (settling time against overshoot, the chosen point marked), `response.png` (closed loop).", ""]
    (out / "report.md").write_text("\n".join(lines))
