"""`flexrig sweep`: gain, location, rate, noise and plant-parameter studies, many cases at once.

A SPEC is a value (`500`), a grid `LO:HI:N` (N values, inclusive), or with --random a range
`LO:HI` sampled uniformly.  Grids combine as a Cartesian product; --random N draws N cases."""
from __future__ import annotations

import csv
import importlib.util
import itertools
import math
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from firmware_model.errors import ConfigurationError
from sim_plant.sweep import Case, run_batch

# option name -> (where it goes, field)
AXES = {
    "kp": ("case", "kp"), "kv": ("case", "kv"), "kf": ("channel", "kf"), "x_s": ("channel", "location_m"),
    "rate": ("case", "rate_hz"), "noise": ("case", "noise"), "theta_f": ("case", "theta_f"),
    "length": ("plant", "length_m"), "EI": ("plant", "flexural_rigidity_nm2"), "rho": ("plant", "linear_density_kg_per_m"),
    "hub_inertia": ("plant", "hub_inertia_kgm2"), "tip_mass": ("plant", "tip_mass_kg"), "damping": ("plant", "damping_ratio"),
}


MAX_CASES = 10_000_000  # a grid's product or --random N: each case costs memory for its metrics
DASK_CONNECT_S = 5.0  # a reachable scheduler answers in milliseconds; distributed's default waits 30 s


class SweepError(ConfigurationError):
    pass


def parse_spec(name: str, text: str, random: bool) -> tuple[str, tuple[float, ...]]:
    """('value'|'grid'|'range', numbers)."""
    parts = text.split(":")
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        raise SweepError(f"--{name.replace('_', '-')} {text!r}: expected a number, LO:HI:N or LO:HI") from None
    if not all(math.isfinite(v) for v in nums):
        raise SweepError(f"--{name.replace('_', '-')} {text!r}: values must be finite")
    if len(nums) == 1:
        return "value", (nums[0],)
    if len(nums) == 2:
        if not random:
            raise SweepError(f"--{name.replace('_', '-')} {text!r}: a range LO:HI needs --random N (or give LO:HI:N)")
        if nums[0] > nums[1]:
            raise SweepError(f"--{name.replace('_', '-')} {text!r}: a range LO:HI needs LO <= HI")
        return "range", (nums[0], nums[1])
    if len(nums) == 3 and 1 <= nums[2] <= MAX_CASES and nums[2] == int(nums[2]):
        return "grid", tuple(float(v) for v in np.linspace(nums[0], nums[1], int(nums[2])))
    if len(nums) == 3 and nums[2] > MAX_CASES:
        raise SweepError(f"--{name.replace('_', '-')} {text!r}: at most {MAX_CASES} values")
    raise SweepError(f"--{name.replace('_', '-')} {text!r}: expected a number, LO:HI:N (N a whole number >= 1) or LO:HI")


def rig_case(rig) -> Case:
    """The case a rig file states: its plant, gains and channels, setpoint, rate, torque limit and
    its [hub] (any hub effect on: the cases run on the firmware object, sim_plant.sweep.run_batch)."""
    fw = rig.firmware
    return Case(params=rig.plant, kp=fw.gains.kp_nm_per_rad, kv=fw.gains.kv_nms_per_rad, channels=tuple(fw.gains.channels),
                theta_f=fw.theta_f_rad, rate_hz=rig.run.rate_hz, torque_limit=fw.limits.torque_limit_nm, hub=rig.hub)


def build_cases(specs: dict[str, str], random_n: int | None, seed: int = 0, base: Case | None = None) -> tuple[list[Case], list[dict]]:
    """The cases: `base` (the paper's kf = 500 case by default; `rig_case` for --rig) with the
    options' values; the channel options set its first channel."""
    parsed = {k: parse_spec(k, v, random_n is not None) for k, v in specs.items()}
    if random_n is not None:
        if not 1 <= random_n <= MAX_CASES:
            raise SweepError(f"--random must be in [1, {MAX_CASES}], got {random_n}")
        if not any(kind == "range" for kind, _ in parsed.values()):
            raise SweepError(f"--random {random_n} draws cases from LO:HI ranges and none is given (e.g. --kf 100:900): "
                             f"it would run {random_n} identical cases")
    elif math.prod(len(v) for _, v in parsed.values()) > MAX_CASES:
        raise SweepError(f"the grids make {math.prod(len(v) for _, v in parsed.values())} cases; at most {MAX_CASES}")
    if random_n is not None:
        rng = np.random.default_rng(seed)
        rows = [{k: (float(rng.uniform(*v)) if kind == "range" else float(rng.choice(v))) for k, (kind, v) in parsed.items()} for _ in range(random_n)]
    else:
        keys = list(parsed)
        rows = [dict(zip(keys, combo)) for combo in itertools.product(*(parsed[k][1] for k in keys))] if keys else [{}]
    cases = []
    for i, row in enumerate(rows):
        case, chan, plant = {}, {}, {}
        for k, v in row.items():
            where, fld = AXES[k]
            {"case": case, "channel": chan, "plant": plant}[where][fld] = v
        b = base if base is not None else Case()
        c = replace(b, seed=seed + i, params=replace(b.params, **plant), channels=(replace(b.channels[0], **chan),) + tuple(b.channels[1:]), **case)
        cases.append(c)
    return cases, rows


def check_durations(cases: list[Case], duration_s: float) -> None:
    """Each rate's run by the rig file's rule (at least one tick)."""
    from .rigfile import RunConfig

    for rate in sorted({c.rate_hz for c in cases}):
        RunConfig(rate_hz=rate, duration_s=duration_s)


def check_format(fmt: str) -> None:
    """Parquet goes through pandas, which needs pyarrow or fastparquet: say so before the run."""
    if fmt == "parquet" and (importlib.util.find_spec("pandas") is None
                             or not any(importlib.util.find_spec(m) for m in ("pyarrow", "fastparquet"))):
        raise SweepError("--format parquet needs pandas with pyarrow (pip install pandas pyarrow); --format csv needs nothing more")


def dask_client(address: str):
    """A client of the Dask scheduler at address, connected now (within DASK_CONNECT_S)."""
    if importlib.util.find_spec("distributed") is None:
        raise SweepError("--dask needs dask's distributed scheduler: pip install 'flexrig[dask]'")
    if not isinstance(address, str) or not address.strip():
        raise SweepError("--dask needs a scheduler's address, e.g. tcp://127.0.0.1:8786, got an empty one")
    import logging
    import threading

    from dask.distributed import Client

    logging.getLogger("distributed").setLevel(logging.CRITICAL)  # the failure is said once, below
    got: dict = {}

    def connect():
        try:
            got["client"] = Client(address, timeout=DASK_CONNECT_S)
        except BaseException as e:  # (whatever the handshake meets: a peer that is not a scheduler can make it allocate absurdly)
            got["error"] = e

    # Client's own timeout does not cover a peer that accepts the connection and never answers the
    # handshake: the wait has its own deadline, and the connecting thread is left to the exit.
    t = threading.Thread(target=connect, name="dask-connect", daemon=True)
    t.start()
    t.join(DASK_CONNECT_S + 2.0)
    if "client" in got:
        return got["client"]
    e = got.get("error")
    why = f"{type(e).__name__}: {e}"[:200] if e is not None else "no answer to the handshake"
    raise SweepError(f"--dask {address}: cannot connect to a Dask scheduler there within {DASK_CONNECT_S:g} s ({why})")


def _run_chunk(args):
    cases, duration, model, modes = args
    return run_batch(cases, duration, model, modes)


def run_cases(cases: list[Case], duration_s: float, model: str = "amm", modes: int = 4, workers: int = 2,
              dask_address: str | None = None, chunk: int = 500, progress: Callable[[float], None] | None = None,
              client=None) -> list[dict]:
    """Batches of equal rate, run on local processes or on a Dask cluster (a connected client, or
    an address to connect to); results in case order.  With the compiled kernel (numba) each
    batch already uses every core, so locally the batches run one after another in this process
    instead of in a process pool."""
    from sim_plant import sweep_jit
    from sim_plant.workers import worker_pool

    if sweep_jit.kernel is not None and not (dask_address or client):
        workers, chunk = 1, max(chunk, 5000)
    order: dict[float, list[int]] = {}
    for i, c in enumerate(cases):
        order.setdefault(c.rate_hz, []).append(i)
    jobs, index = [], []
    for idx in order.values():
        for j in range(0, len(idx), chunk):
            part = idx[j : j + chunk]
            jobs.append(([cases[i] for i in part], duration_s, model, modes))
            index.append(part)
    results: list[dict | None] = [None] * len(cases)
    done = 0

    def collect(part, res):
        nonlocal done
        for i, r in zip(part, res):
            results[i] = r
        done += 1
        if progress:
            progress(done / len(jobs))

    if dask_address or client:
        from dask.distributed import as_completed

        own = client is None
        client = client or dask_client(dask_address)
        try:
            futures = {client.submit(_run_chunk, job, pure=False): part for job, part in zip(jobs, index)}
            for fut in as_completed(futures):
                collect(futures[fut], fut.result())
        finally:
            if own:
                client.close()
    elif workers > 1 and len(jobs) > 1:
        with worker_pool(workers) as pool:
            for part, res in zip(index, pool.imap(_run_chunk, jobs)):
                collect(part, res)
    else:
        for job, part in zip(jobs, index):
            collect(part, _run_chunk(job))
    return results  # type: ignore[return-value]


def write_table(path: Path, rows: list[dict], results: list[dict]) -> None:
    keys = list(rows[0]) if rows and rows[0] else []
    table = [{**r, **m} for r, m in zip(rows, results)]
    if path.suffix == ".parquet":
        import pandas as pd  # optional: only for Parquet output

        pd.DataFrame(table).to_parquet(path)
        return
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys + list(results[0]))
        w.writeheader()
        w.writerows(table)


UNITS = {"kp": "N m/rad", "kv": "N m s/rad", "kf": "N m^3/rad", "x_s": "m", "rate": "Hz", "noise": "1/m RMS", "theta_f": "rad",
         "length": "m", "EI": "N m^2", "rho": "kg/m", "hub_inertia": "kg m^2", "tip_mass": "kg", "damping": "-"}


def plot(path: Path, rows: list[dict], results: list[dict], random: bool = False) -> None:
    """Tip overshoot and settling time against the first swept axis (kf if swept): the trend of
    the paper's Figs. 5-8 as a curve over a grid; over random cases a scatter (their order in
    one axis means nothing: points, coloured by a second axis when there is one)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = list(rows[0]) if rows else []
    axis = "kf" if "kf" in axes else (axes[0] if axes else None)
    if axis is None:
        return
    x = np.array([r[axis] for r in rows])
    o = np.argsort(x)
    fig, ax = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True, dpi=100)
    series = [("tip_overshoot_pct", 0, "tip"), ("tip_settle_s", 1, "tip"), ("theta_settle_s", 1, "hub")]
    other = next((a for a in axes if a != axis), None)
    for key, k, label in series:
        y = np.array([results[i][key] for i in range(len(results))])
        if random:
            c = np.array([r[other] for r in rows]) if other else None
            sc = ax[k].scatter(x, y, s=8, c=c, cmap="viridis", marker="o" if label == "tip" else "x", label=label, alpha=0.8)
            if other and key == "tip_overshoot_pct":
                fig.colorbar(sc, ax=ax, label=f"{other} ({UNITS.get(other, '')})")
        else:
            ax[k].plot(x[o], y[o], ".-", label=label)
    ax[0].set_ylabel("tip overshoot (%)")
    ax[1].set_ylabel("2 % settling time (s)")
    ax[1].set_xlabel(f"{axis} ({UNITS.get(axis, '')})")
    ax[1].legend()
    ax[0].set_title(f"{len(rows)} {'random ' if random else ''}cases: " + ", ".join(axes))
    for a in ax:
        a.grid(True, alpha=0.3)
    if not random:
        fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
