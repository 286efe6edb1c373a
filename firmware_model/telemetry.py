"""Per-tick telemetry: one record per tick, written as CSV with a header that names units."""
from __future__ import annotations

import csv
from typing import IO, Iterable, NamedTuple


class TickRecord(NamedTuple):
    t_s: float
    state: int
    faults: int
    theta_rad: float
    thetadot_rad_s: float
    f: tuple[float, ...]
    integrals: tuple[float, ...]
    tau_raw_nm: float
    tau_nm: float
    v_ctrl: float
    dt_margin: float
    setpoint_rad: float


def header(n_channels: int) -> list[str]:
    cols = ["t_s", "state", "faults", "theta_rad", "thetadot_rad_s"]
    cols += [f"f{i}" for i in range(n_channels)] + [f"I{i}" for i in range(n_channels)]
    cols += ["tau_raw_nm", "tau_nm", "v_ctrl_J", "dt_margin", "setpoint_rad", "compute_us", "period_err_us", "overruns"]
    return cols


def row(r: TickRecord, compute: float, err: float, over: int) -> list:
    return [f"{r.t_s:.6f}", r.state, r.faults, repr(r.theta_rad), repr(r.thetadot_rad_s), *map(repr, r.f), *map(repr, r.integrals),
            repr(r.tau_raw_nm), repr(r.tau_nm), repr(r.v_ctrl), repr(r.dt_margin), repr(r.setpoint_rad),
            f"{compute * 1e6:.2f}", f"{err * 1e6:.2f}", over]


def write_csv(stream: IO[str], records: Iterable[TickRecord], timing: Iterable[tuple[float, float, int]], n_channels: int) -> int:
    """Write records joined with the loop's (compute_s, period_err_s, overruns) per tick."""
    w = csv.writer(stream)
    w.writerow(header(n_channels))
    n = 0
    for r, t in zip(records, timing):
        w.writerow(row(r, *t))
        n += 1
    return n


class TelemetryStream:
    """Telemetry written as the loop runs, one whole line per write (line-buffered), so a
    process that is killed leaves a CSV that is readable up to its last tick."""

    def __init__(self, path: str, n_channels: int):
        self._fh = open(path, "w", newline="", buffering=1)
        self._w = csv.writer(self._fh)
        self._w.writerow(header(n_channels))

    def write(self, r: TickRecord, timing: tuple[float, float, int]) -> None:
        self._w.writerow(row(r, *timing))

    def close(self) -> None:
        self._fh.close()
