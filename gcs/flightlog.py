"""The flight log: named channels sampled on one time base, and the summary computed from it.

In-process runs fill it directly; two-process runs fill it from telemetry. The summary schema is
the same for every mode (see ``summarize``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.comparison import compare
from protocols.types import F64Array

# channel name -> (width, meaning). Frames NED/FRD, SI units.
CHANNELS: dict[str, tuple[int, str]] = {
    "t": (1, "simulation time, s"),
    "p_true_ned": (3, "true position, m"),
    "v_true_ned": (3, "true velocity, m/s"),
    "ypr_true": (3, "true [psi, theta, phi], rad"),
    "ref_p_ned": (3, "filtered reference position (H_f output), m"),
    "ypr_desired": (3, "desired [psi_d, theta_d, phi_d] the controller computed, rad"),
    "p_obs_ned": (3, "autopilot's belief: x, y from the open-loop observer, z estimate, m"),
    "ypr_est": (3, "autopilot's attitude estimate (truth in the ideal case), rad"),
    "u": (4, "controller output [u1 N, u2 N, u3 N, u4 N m] (paper's inputs)"),
    "u_achieved": (4, "what the rotors were commanded to produce after saturation"),
    "rotor_cmd": (4, "normalized rotor commands in the shared motor order"),
    "wind_est_frd": (3, "adaptive estimate A_hat of the wind moments, N m"),
    "wind_true_frd": (3, "true disturbance moment, N m"),
    "s": (3, "composite tracking error s = e_dot + lambda e, rad/s"),
    "p_nav_ned": (3, "navigation estimate of the position (EKF; truth with ideal sensors), m"),
    "v_nav_ned": (3, "navigation estimate of the velocity, m/s"),
    "p_nav_var_ned": (3, "the estimate's own position variances (covariance diagonal), m^2"),
}


CHUNK_ROWS = 1 << 16
"""Rows of the log handled at a time by everything computed from a whole log (summary, figures,
recordings): memory bounded by this, not by the flight's length."""


@dataclass
class FlightLog:
    """Channel arrays (in memory, or memory-mapped ``.npy`` files: ``allocate(directory=)``);
    ``n`` rows used."""

    data: dict[str, F64Array] = field(default_factory=dict)
    n: int = 0

    @classmethod
    def allocate(cls, rows: int, directory: str | Path | None = None) -> FlightLog:
        """``rows`` NaN rows of every channel; with ``directory``, each channel a
        memory-mapped ``<name>.npy`` there (a flight of hours stays on disk)."""
        if directory is None:
            return cls({k: np.full((rows, w), np.nan) for k, (w, _) in CHANNELS.items()}, 0)
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        data: dict[str, F64Array] = {}
        for k, (w, _) in CHANNELS.items():
            arr = np.lib.format.open_memmap(d / f"{k}.npy", mode="w+", dtype=np.float64,
                                            shape=(rows, w))
            for a in range(0, rows, CHUNK_ROWS):
                arr[a:a + CHUNK_ROWS] = np.nan
            data[k] = arr
        return cls(data, 0)

    def __getitem__(self, name: str) -> F64Array:
        arr = self.data[name][: self.n]
        return arr[:, 0] if arr.shape[1] == 1 else arr

    def chunks(self, rows: int | None = None) -> Iterator[dict[str, F64Array]]:
        """The log ``rows`` (default ``CHUNK_ROWS``) rows at a time: channel -> (k, width)
        view (``t`` as (k,))."""
        rows = CHUNK_ROWS if rows is None else rows
        for a in range(0, self.n, rows):
            b = min(self.n, a + rows)
            yield {k: (v[a:b, 0] if v.shape[1] == 1 else v[a:b]) for k, v in self.data.items()}

    def save(self, path: str | Path) -> None:
        """``.npz`` of every channel (compressed; written a buffer at a time)."""
        arrays: dict[str, Any] = {k: v[: self.n] for k, v in self.data.items()}
        np.savez_compressed(path, allow_pickle=False, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> FlightLog:
        with np.load(path) as z:
            data = {k: np.asarray(z[k], dtype=np.float64) for k in z.files}
        n = len(data["t"])
        return cls(data, n)


def _wrap(a: F64Array) -> F64Array:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------- the summary, from chunks
#
# Every statistic of the summary is a table entry: a quantity (a function of a chunk of the log
# giving one value per row), the statistics reported of it, and the block and name it is
# reported under. ``summarize`` streams the log through them once, a chunk at a time.

Chunk = dict[str, F64Array]


@dataclass(frozen=True)
class Quantity:
    """One logged quantity of the summary: ``value(chunk)`` -> (k,) per row, reported under
    ``block`` / ``name`` with the statistics ``stats`` (those of ``_Stats.report``)."""

    block: str
    name: str
    value: Callable[[Chunk], F64Array]
    stats: tuple[str, ...]


def _ypr_err(i: int) -> Callable[[Chunk], F64Array]:
    return lambda c: _wrap(c["ypr_desired"][:, i] - c["ypr_true"][:, i])


def _diff(a: str, b: str, i: int) -> Callable[[Chunk], F64Array]:
    return lambda c: c[a][:, i] - c[b][:, i]


def _obs_h(c: Chunk) -> F64Array:
    return np.hypot(c["p_obs_ned"][:, 0] - c["p_true_ned"][:, 0],
                    c["p_obs_ned"][:, 1] - c["p_true_ned"][:, 1])


SUMMARY_QUANTITIES: tuple[Quantity, ...] = (
    # errors: filtered reference (desired angles for psi/theta/phi) minus truth
    *(Quantity("errors", n, _ypr_err(i), ("rms", "max_final_10s"))
      for i, n in enumerate(("psi", "theta", "phi"))),
    *(Quantity("errors", n, _diff("ref_p_ned", "p_true_ned", i), ("rms", "max_final_10s"))
      for i, n in enumerate(("x", "y", "z"))),
    # observer: open-loop x/y observer minus truth
    *(Quantity("observer", n, _diff("p_obs_ned", "p_true_ned", i), ("rms", "max", "final"))
      for i, n in enumerate(("x", "y"))),
)
OBSERVER_VS_TRUTH: tuple[Quantity, ...] = (
    *(Quantity("observer_vs_truth", n, _diff("p_obs_ned", "p_true_ned", i),
               ("rms", "mean", "max_abs", "final", "drift_m_s"))
      for i, n in enumerate(("x", "y"))),
    Quantity("observer_vs_truth", "horizontal", _obs_h, ("rms", "max", "final", "drift_m_s")),
)
"""Statistics over the rows where the observer's x and y error are finite (``samples``)."""


class _Stats:
    """Streaming statistics of one quantity: sums, extremes, the last value, a least-squares
    line against time (sums about the first time, for precision)."""

    def __init__(self, t_final_from: float) -> None:
        self.t_final_from = t_final_from
        self.n = 0
        self.s1 = self.s2 = 0.0
        self.max_abs = -math.inf
        self.max_final = -math.inf
        self.final = math.nan
        self.t_ref: float | None = None
        self.st = self.stt = self.se = self.ste = 0.0

    def add(self, t: F64Array, e: F64Array) -> None:
        if len(e) == 0:
            return
        self.n += len(e)
        self.s1 += float(np.sum(e))
        self.s2 += float(np.sum(e**2))
        self.max_abs = max(self.max_abs, float(np.max(np.abs(e))))
        fin = t >= self.t_final_from
        if np.any(fin):
            self.max_final = max(self.max_final, float(np.max(np.abs(e[fin]))))
        self.final = float(e[-1])
        if self.t_ref is None:
            self.t_ref = float(t[0])
        tt = t - self.t_ref
        self.st += float(np.sum(tt))
        self.stt += float(np.sum(tt * tt))
        self.se += float(np.sum(e))
        self.ste += float(np.sum(tt * e))

    def report(self, stats: tuple[str, ...]) -> dict[str, float]:
        n = self.n
        den = n * self.stt - self.st**2
        values = {
            "rms": math.sqrt(self.s2 / n) if n else math.nan,
            "mean": self.s1 / n if n else math.nan,
            "max": self.max_abs, "max_abs": self.max_abs,
            "max_final_10s": self.max_final,
            "final": self.final,
            "drift_m_s": (n * self.ste - self.st * self.se) / den if n > 1 and den else math.nan,
        }
        return {k: float(values[k]) for k in stats}


def _nanmax(a: float) -> float:
    return a if a != -math.inf else math.nan


class _Settling:
    """First time from which every component of ``est`` stays within ``tol`` (relative) of a
    non-zero ``true``; None when the truth is zero or the estimate never settles."""

    def __init__(self, tol: float) -> None:
        self.tol = tol
        self.nonzero = True
        self.first_t: float | None = None
        self.after_outside: float | None = None
        self.pending = False  # the newest row was outside: the time is the next row's

    def add(self, t: F64Array, est: F64Array, true: F64Array) -> None:
        if len(t) == 0:
            return
        if self.first_t is None:
            self.first_t = float(t[0])
        scale = np.abs(true)
        self.nonzero = self.nonzero and bool(np.all(scale > 0.0))
        outside = np.any(np.abs(est - true) > self.tol * scale, axis=1)
        if self.pending:
            self.after_outside = float(t[0])
            self.pending = False
        if np.any(outside):
            last = int(np.nonzero(outside)[0][-1])
            if last + 1 < len(t):
                self.after_outside = float(t[last + 1])
            else:
                self.pending = True

    def result(self) -> float | None:
        if not self.nonzero or self.first_t is None or self.pending:
            return None
        return self.after_outside if self.after_outside is not None else self.first_t


def _blocks(log: FlightLog, quantities: tuple[Quantity, ...],
            finite_rows: bool) -> tuple[dict[str, dict[str, dict[str, float]]], int]:
    """{block: {name: {stat: value}}} of ``quantities`` over ``log`` (chunk by chunk), and the
    rows counted. ``finite_rows``: only rows where every quantity is finite."""
    t_end = float(log["t"][-1]) if log.n else math.nan
    acc = [_Stats(t_end - 10.0) for _ in quantities]
    rows = 0
    for c in log.chunks():
        values = [q.value(c) for q in quantities]
        t = c["t"]
        if finite_rows:
            ok = np.all(np.isfinite(np.stack(values)), axis=0)
            t = t[ok]
            values = [v[ok] for v in values]
        rows += len(t)
        for a, v in zip(acc, values, strict=True):
            a.add(t, v)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for q, a in zip(quantities, acc, strict=True):
        rep = a.report(q.stats)
        if "max_final_10s" in rep:
            rep["max_final_10s"] = _nanmax(rep["max_final_10s"])
        out.setdefault(q.block, {})[q.name] = rep
    return out, rows


def observer_vs_truth(log: FlightLog) -> dict[str, Any]:
    """The open-loop x/y observer against truth (``OBSERVER_VS_TRUTH``): error statistics,
    drift rate (least-squares slope of the error over time, m/s) and final offset, per axis
    and horizontally, over the rows where both errors are finite."""
    blocks, rows = _blocks(log, OBSERVER_VS_TRUTH, finite_rows=True)
    out: dict[str, Any] = {"samples": rows}
    if rows < 2:
        return out
    out.update(blocks["observer_vs_truth"])
    return out


def summarize(log: FlightLog, *, scenario: str, mode: str, control_rate_hz: float,
              wall_time_s: float, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The summary schema shared by every mode (``SUMMARY_QUANTITIES``), a chunk at a time.

    ``errors``: filtered reference (desired angles for psi/theta/phi) minus truth, angles wrapped
    to +-pi; ``max_final_10s`` is the largest absolute error over the last 10 s. ``observer``:
    observer minus truth for x and y.
    """
    t = log["t"]
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    blocks, _ = _blocks(log, SUMMARY_QUANTITIES, finite_rows=False)
    settling = _Settling(0.05)
    for c in log.chunks():
        settling.add(c["t"], c["wind_est_frd"], c["wind_true_frd"])
    summary: dict[str, Any] = {
        "scenario": scenario,
        "mode": mode,
        "duration_s": duration,
        "control_rate_hz": control_rate_hz,
        "wall_time_s": wall_time_s,
        "real_time_factor": duration / wall_time_s if wall_time_s > 0 else math.inf,
        **blocks,
        "wind_moment": {
            "true": [float(v) for v in log["wind_true_frd"][-1]],
            "estimate_final": [float(v) for v in log["wind_est_frd"][-1]],
            "settled_5pct_s": settling.result(),
        },
    }
    summary["comparison"] = compare_log(log)
    if extra:
        summary.update(extra)
    return summary


def compare_log(log: FlightLog) -> dict[str, Any]:
    """``gcs.comparison.compare`` of the log's truth, reference, observer and estimate."""
    def channel(name: str) -> F64Array | None:
        return log[name] if name in log.data else None

    return compare(log["t"], log["p_true_ned"], log["v_true_ned"], log["ref_p_ned"],
                   log["p_obs_ned"], channel("p_nav_ned"), channel("v_nav_ned"),
                   channel("p_nav_var_ned"), chunk_rows=CHUNK_ROWS)


def write_summary(summary: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(json.dumps(summary, indent=2) + "\n")
