"""Setpoint streams: what the ground station sends, before the autopilot's reference filter.

Every trajectory is a function of time returning a ``Setpoint`` (position NED m, yaw rad, and
their time derivatives as feedforward). The autopilot's reference filter ``H_f`` shapes them;
none of these need to be smooth (``step`` is not).

Each also takes ``out=``, a ``Setpoint`` to overwrite in place and return (a loop that asks for
a setpoint every tick then allocates nothing; the numbers are the same).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numba import njit

from autopilot.control.base import Setpoint
from protocols.types import F64Array

TrajectoryFn = Callable[[float], Setpoint]


class Trajectory(Protocol):
    """A ``TrajectoryFn`` that can also fill a given ``Setpoint`` (see the module docstring)."""

    def __call__(self, t: float, *, out: Setpoint | None = None) -> Setpoint: ...


NAMED = ("paper-helix", "circle", "figure8", "hover", "step")


class TrajectoryError(ValueError):
    """A trajectory name or file is unknown or malformed."""


@njit(cache=True)
def _fill(p: F64Array, v: F64Array, px: float, py: float, pz: float, vx: float, vy: float,
          vz: float) -> None:
    p[0], p[1], p[2] = px, py, pz
    v[0], v[1], v[2] = vx, vy, vz


def _sp(p: tuple[float, float, float], yaw: float, v: tuple[float, float, float],
        yaw_rate: float = 0.0, out: Setpoint | None = None) -> Setpoint:
    if out is None:
        return Setpoint(p_ned=np.array(p), yaw=yaw, v_ned=np.array(v), yaw_rate=yaw_rate)
    _fill(out.p_ned, out.v_ned, p[0], p[1], p[2], v[0], v[1], v[2])
    return _scalars(out, yaw, yaw_rate)


def _scalars(out: Setpoint, yaw: float, yaw_rate: float) -> Setpoint:
    """Set the scalar fields of a filled ``out`` as a fresh position setpoint has them."""
    out.yaw = yaw
    out.yaw_rate = yaw_rate
    out.attitude_ypr = None
    out.thrust_n = 0.0
    return out


@njit(cache=True)
def _helix(t: float, p: F64Array, v: F64Array) -> float:
    c, s = math.cos(0.5 * t), math.sin(0.5 * t)
    p[0], p[1], p[2] = 0.5 * c, 0.5 * s, -1.0 - 0.1 * t
    v[0], v[1], v[2] = -0.25 * s, 0.25 * c, -0.1
    return math.pi / 3.0


@njit(cache=True)
def _circle(t: float, radius_m: float, period_s: float, alt_m: float, p: F64Array,
            v: F64Array) -> float:
    w = 2.0 * math.pi / period_s
    _fill(p, v, radius_m * math.cos(w * t), radius_m * math.sin(w * t), -alt_m,
          -radius_m * w * math.sin(w * t), radius_m * w * math.cos(w * t), 0.0)
    return 0.0


@njit(cache=True)
def _figure8(t: float, size_m: float, period_s: float, alt_m: float, p: F64Array,
             v: F64Array) -> float:
    w = 2.0 * math.pi / period_s
    _fill(p, v, size_m * math.sin(w * t), 0.5 * size_m * math.sin(2.0 * w * t), -alt_m,
          size_m * w * math.cos(w * t), size_m * w * math.cos(2.0 * w * t), 0.0)
    return 0.0


@njit(cache=True)
def _hover(alt_m: float, p: F64Array, v: F64Array) -> float:
    _fill(p, v, 0.0, 0.0, -alt_m, 0.0, 0.0, 0.0)
    return 0.0


@njit(cache=True)
def _step(t: float, alt_m: float, step_m: float, t_step_s: float, p: F64Array,
          v: F64Array) -> float:
    after = t >= t_step_s
    _fill(p, v, step_m if after else 0.0, 0.0, -alt_m, 0.0, 0.0, 0.0)
    return math.pi / 2 if after else 0.0


ALT_M = 1.5
"""Altitude of the level trajectories (circle, figure8, hover, step), m above the origin."""
SIZE_M = 1.0
"""Radius of the circle, half-width of the figure eight, north step of ``step``, m."""
PERIOD_S = 20.0
"""Period of the circle and the figure eight, s."""
T_STEP_S = 10.0
"""Time of ``step``'s step, s."""

KERNEL_CODES = {"paper-helix": 0, "circle": 1, "figure8": 2, "hover": 3, "step": 4}
"""The named trajectories as codes of ``named_setpoint`` (with their default parameters)."""


@njit(cache=True)
def named_setpoint(code: int, t: float, p: F64Array, v: F64Array) -> float:
    """The named trajectory ``code`` (``KERNEL_CODES``, default parameters) at ``t`` s: fills
    the position ``p`` (m, NED) and velocity ``v`` (m/s) and returns the yaw (rad; every named
    trajectory's yaw rate is 0). For compiled loops that fly many vehicles; the functions
    below are the same kernels. An unknown code gives NaN."""
    if code == 0:
        return _helix(t, p, v)
    if code == 1:
        return _circle(t, SIZE_M, PERIOD_S, ALT_M, p, v)
    if code == 2:
        return _figure8(t, SIZE_M, PERIOD_S, ALT_M, p, v)
    if code == 3:
        return _hover(ALT_M, p, v)
    if code == 4:
        return _step(t, ALT_M, SIZE_M, T_STEP_S, p, v)
    _fill(p, v, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)
    return math.nan


def paper_helix(t: float, *, out: Setpoint | None = None) -> Setpoint:
    """Section IV: x = cos(t/2)/2, y = sin(t/2)/2, z = -1 - t/10 (a climb in NED), psi = pi/3.

    (Each formula here is a kernel, ``named_setpoint`` of compiled loops calls the same.)"""
    sp = Setpoint() if out is None else out
    return _scalars(sp, _helix(float(t), sp.p_ned, sp.v_ned), 0.0)


def circle(t: float, radius_m: float = SIZE_M, period_s: float = PERIOD_S,
           alt_m: float = ALT_M, *, out: Setpoint | None = None) -> Setpoint:
    """A level circle of ``radius_m`` about the origin at ``alt_m`` above it, yaw 0."""
    sp = Setpoint() if out is None else out
    yaw = _circle(float(t), float(radius_m), float(period_s), float(alt_m), sp.p_ned, sp.v_ned)
    return _scalars(sp, yaw, 0.0)


def figure8(t: float, size_m: float = SIZE_M, period_s: float = PERIOD_S,
            alt_m: float = ALT_M, *, out: Setpoint | None = None) -> Setpoint:
    """A level figure eight (lemniscate of Gerono) of half-width ``size_m``, yaw 0."""
    sp = Setpoint() if out is None else out
    yaw = _figure8(float(t), float(size_m), float(period_s), float(alt_m), sp.p_ned, sp.v_ned)
    return _scalars(sp, yaw, 0.0)


def hover(t: float, alt_m: float = ALT_M, *, out: Setpoint | None = None) -> Setpoint:
    """Hold ``alt_m`` above the origin, yaw 0."""
    sp = Setpoint() if out is None else out
    return _scalars(sp, _hover(float(alt_m), sp.p_ned, sp.v_ned), 0.0)


def step(t: float, alt_m: float = ALT_M, step_m: float = SIZE_M, t_step_s: float = T_STEP_S,
         *, out: Setpoint | None = None) -> Setpoint:
    """Hover at ``alt_m``, then at ``t_step_s`` a 1 m step north and a 90 degree yaw step."""
    sp = Setpoint() if out is None else out
    yaw = _step(float(t), float(alt_m), float(step_m), float(t_step_s), sp.p_ned, sp.v_ned)
    return _scalars(sp, yaw, 0.0)


@dataclass(frozen=True)
class CsvTrajectory:
    """Piecewise-linear setpoints from a CSV with columns ``t,x,y,z,yaw`` (s, NED m, rad).

    The velocity feedforward is the slope of the segment; before the first and after the last
    row the setpoint holds.
    """

    table: F64Array  # (n, 5)

    @classmethod
    def load(cls, path: str | Path) -> CsvTrajectory:
        path = Path(path)
        if not path.is_file():
            raise TrajectoryError(f"no trajectory file {str(path)!r}")
        try:
            rows = _read_rows(path)
        except csv.Error as exc:  # a field over csv.field_size_limit (128 kB), a NUL...
            raise TrajectoryError(f"{path}: not a trajectory CSV: {exc}") from exc
        except (OSError, UnicodeDecodeError) as exc:
            raise TrajectoryError(f"{path}: cannot read: {exc}") from exc
        if not rows:
            raise TrajectoryError(f"{path}: no rows")
        table = np.array(rows)
        if np.any(np.diff(table[:, 0]) <= 0.0):
            raise TrajectoryError(f"{path}: column t must be strictly increasing")
        with np.errstate(over="ignore", invalid="ignore"):
            dt = np.diff(table[:, 0])
            slope = np.diff(table[:, 1:], axis=0) / dt[:, None]
        bad = np.flatnonzero(~(np.isfinite(dt) & np.isfinite(slope).all(axis=1)))
        if bad.size:  # the setpoints between two rows would not be finite numbers
            raise TrajectoryError(f"{path}: rows {bad[0] + 1} and {bad[0] + 2} of the data are "
                                  "too far apart for their times (a slope beyond float64)")
        return cls(table)

    def __call__(self, t: float, *, out: Setpoint | None = None) -> Setpoint:
        tab = self.table
        if t <= tab[0, 0] or len(tab) == 1:
            r = tab[0]
            return _sp((r[1], r[2], r[3]), r[4], (0.0, 0.0, 0.0), out=out)
        if t >= tab[-1, 0]:
            r = tab[-1]
            return _sp((r[1], r[2], r[3]), r[4], (0.0, 0.0, 0.0), out=out)
        i = int(np.searchsorted(tab[:, 0], t, side="right")) - 1
        a, b = tab[i], tab[i + 1]
        w = (t - a[0]) / (b[0] - a[0])
        slope = (b[1:] - a[1:]) / (b[0] - a[0])
        val = a[1:] + w * (b[1:] - a[1:])
        return _sp((val[0], val[1], val[2]), float(val[3]),
                   (slope[0], slope[1], slope[2]), float(slope[3]), out=out)


def _short(text: str, n: int = 80) -> str:
    return text if len(text) <= n else f"{text[:n]}... ({len(text)} characters)"


def _read_rows(path: Path) -> list[list[float]]:
    """The numbers of a ``t,x,y,z,yaw`` CSV, one list of 5 per row (blank lines skipped)."""
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader, [])]
        if header != ["t", "x", "y", "z", "yaw"]:
            raise TrajectoryError(f"{path}: header must be t,x,y,z,yaw, got "
                                  f"{_short(','.join(header))}")
        rows = []
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            try:
                values = [float(c) for c in row]
            except ValueError as exc:
                raise TrajectoryError(f"{path}:{lineno}: not a number: {_short(str(exc))}") from exc
            if len(values) != 5 or not all(math.isfinite(v) for v in values):
                raise TrajectoryError(f"{path}:{lineno}: need 5 finite numbers, got "
                                      f"{_short(','.join(row))}")
            rows.append(values)
    return rows


def get_trajectory(name: str) -> Trajectory:
    """A named trajectory (see ``NAMED``) or a CSV file path."""
    table: dict[str, Trajectory] = {
        "paper-helix": paper_helix,
        "circle": circle,
        "figure8": figure8,
        "hover": hover,
        "step": step,
    }
    if name in table:
        return table[name]
    if name.endswith(".csv") or Path(name).exists():
        return CsvTrajectory.load(name)
    raise TrajectoryError(f"unknown trajectory {name!r}: use one of {NAMED} or a .csv file")
