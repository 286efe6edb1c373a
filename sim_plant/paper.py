"""The paper's simulation study (Section IV, Figs. 2-8): continuous closed loops of joint PD and
controller (9) with base strain feedback, on the 4-mode assumed-modes plant."""
from __future__ import annotations

import json
from pathlib import Path

from .model import build_model
from .params import BeamParams
from .trajectory import METRIC_KEYS, Trajectory, metrics

THETA_F = 0.5  # rad
DURATION = 10.0  # s
# name: (kp N m/rad, kv N m s/rad, kf N m^3/rad at x_s = 0)
CASES: dict[str, tuple[float, float, float]] = {
    "PD1": (3.65, 2.92, 0.0),
    "PD2": (14.58, 5.83, 0.0),
    "kf200": (14.58, 5.83, 200.0),
    "kf500": (14.58, 5.83, 500.0),
    "kf1000": (14.58, 5.83, 1000.0),
}


def run_case(name: str, params: BeamParams = BeamParams(), modes: int = 4) -> Trajectory:
    from .closed_loop import simulate_continuous

    kp, kv, kf = CASES[name]
    channels = [("strain", 0.0, kf)] if kf > 0 else []
    tr, _ = simulate_continuous(build_model(params, "amm", modes), kp, kv, channels, THETA_F, DURATION)
    return tr


def run_all(workers: int = 2) -> dict[str, Trajectory]:
    """All five cases; in worker processes when workers > 1 (each case is independent)."""
    names = list(CASES)
    if workers <= 1:
        return {n: run_case(n) for n in names}
    from .workers import worker_pool

    with worker_pool(workers) as pool:
        return dict(zip(names, pool.map(run_case, names)))


# figure: (title, quantity, cases, line styles from the caption)
_PD_STYLE = {"PD1": "-", "PD2": "--"}
_KF_STYLE = {"PD2": ":", "kf200": "--", "kf500": "-", "kf1000": "-."}
FIGURES = {
    "fig2": ("Joint angle", "theta", _PD_STYLE),
    "fig3": ("Tip motion", "tip", _PD_STYLE),
    "fig4": ("Control torque", "tau", _PD_STYLE),
    "fig5": ("Joint angle", "theta", _KF_STYLE),
    "fig6": ("Tip motion", "tip", _KF_STYLE),
    "fig7": ("Control torque", "tau", _KF_STYLE),
    "fig8": ("Strain at the base", "strain", _KF_STYLE),  # (with the joint PD it improves on)
}
_COLOR = {"PD1": "C3", "PD2": "C0", "kf200": "C1", "kf500": "C2", "kf1000": "C4"}
def _label(case: str) -> str:
    kp, kv, kf = CASES[case]
    if kf == 0:
        return f"$\\tau_{{{case}}}$: joint PD, $k_p$ = {kp:g}, $k_v$ = {kv:g}"
    return f"$k_f$ = {kf:g} ($k_p$ = {kp:g}, $k_v$ = {kv:g})"


_LABEL = {case: _label(case) for case in CASES}
_YLABEL = {"theta": "joint angle $\\theta$ (rad)", "tip": "tip position $p(L,t)$ (m)", "tau": "torque $\\tau$ (N m)", "strain": "base strain $y''(0,t)$ (1/m)"}


def _series(tr: Trajectory, quantity: str):
    return {"theta": tr.theta, "tip": tr.tip_angle * tr.model.params.length_m, "tau": tr.tau, "strain": tr.base_strain}[quantity]


def write_figures(trs: dict[str, Trajectory], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for fig_name, (title, quantity, styles) in FIGURES.items():
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
        for case, style in styles.items():
            tr = trs[case]
            ax.plot(tr.t, _series(tr, quantity), style, color=_COLOR[case], label=_LABEL[case], lw=1.3)
        ax.set_xlabel("time t (s)")
        ax.set_ylabel(_YLABEL[quantity])
        ax.set_title(f"Fig. {fig_name[3:]}. {title}")
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        path = out / f"{fig_name}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def format_table(table: dict[str, dict[str, float]]) -> str:
    head = f"{'case':8s}" + "".join(f"{k:>22s}" for k in METRIC_KEYS)
    rows = [head]
    for case, m in table.items():
        rows.append(f"{case:8s}" + "".join(f"{m[k]:22.6g}" for k in METRIC_KEYS))
    return "\n".join(rows)


def run_study(out: Path, workers: int = 2) -> dict[str, dict[str, float]]:
    trs = run_all(workers)
    table = {name: metrics(tr) for name, tr in trs.items()}
    write_study(out, trs, table)
    return table


def write_study(out: Path, trs: dict[str, Trajectory], table: dict[str, dict[str, float]]) -> None:
    """metrics.json and fig2.png .. fig8.png in out."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(table, indent=2) + "\n")
    write_figures(trs, out)
