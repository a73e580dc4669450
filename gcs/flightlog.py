"""The flight log: named channels sampled on one time base, and the summary computed from it.

In-process runs fill it directly; two-process runs fill it from telemetry. The summary schema is
the same for every mode (see ``summarize``).
"""

from __future__ import annotations

import json
import math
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


@dataclass
class FlightLog:
    """Preallocated channel arrays; ``n`` rows used."""

    data: dict[str, F64Array] = field(default_factory=dict)
    n: int = 0

    @classmethod
    def allocate(cls, rows: int) -> FlightLog:
        return cls({k: np.full((rows, w), np.nan) for k, (w, _) in CHANNELS.items()}, 0)

    def __getitem__(self, name: str) -> F64Array:
        arr = self.data[name][: self.n]
        return arr[:, 0] if arr.shape[1] == 1 else arr

    def save(self, path: str | Path) -> None:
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


def _settling_time(t: F64Array, est: F64Array, true: F64Array, tol: float) -> float | None:
    """First time from which every component of ``est`` stays within ``tol`` (relative) of a
    non-zero ``true``; None when the truth is zero or the estimate never settles."""
    scale = np.abs(true)
    if not np.all(scale > 0.0):
        return None
    outside = np.any(np.abs(est - true) > tol * scale, axis=1)
    if not np.any(outside):
        return float(t[0])
    last = int(np.nonzero(outside)[0][-1])
    return float(t[last + 1]) if last + 1 < len(t) else None


def summarize(log: FlightLog, *, scenario: str, mode: str, control_rate_hz: float,
              wall_time_s: float, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The summary schema shared by every mode.

    ``errors``: filtered reference (desired angles for psi/theta/phi) minus truth, angles wrapped
    to +-pi; ``max_final_10s`` is the largest absolute error over the last 10 s. ``observer``:
    observer minus truth for x and y.
    """
    t = log["t"]
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    final = t >= t[-1] - 10.0
    err: dict[str, F64Array] = {}
    ang = _wrap(log["ypr_desired"] - log["ypr_true"])
    for i, name in enumerate(("psi", "theta", "phi")):
        err[name] = ang[:, i]
    pos = log["ref_p_ned"] - log["p_true_ned"]
    for i, name in enumerate(("x", "y", "z")):
        err[name] = pos[:, i]
    errors = {
        k: {"rms": float(np.sqrt(np.mean(e**2))), "max_final_10s": float(np.max(np.abs(e[final])))}
        for k, e in err.items()
    }
    obs = log["p_obs_ned"] - log["p_true_ned"]
    observer = {
        name: {
            "rms": float(np.sqrt(np.mean(obs[:, i] ** 2))),
            "max": float(np.max(np.abs(obs[:, i]))),
            "final": float(obs[-1, i]),
        }
        for i, name in enumerate(("x", "y"))
    }
    summary: dict[str, Any] = {
        "scenario": scenario,
        "mode": mode,
        "duration_s": duration,
        "control_rate_hz": control_rate_hz,
        "wall_time_s": wall_time_s,
        "real_time_factor": duration / wall_time_s if wall_time_s > 0 else math.inf,
        "errors": errors,
        "observer": observer,
        "wind_moment": {
            "true": [float(v) for v in log["wind_true_frd"][-1]],
            "estimate_final": [float(v) for v in log["wind_est_frd"][-1]],
            "settled_5pct_s": _settling_time(t, log["wind_est_frd"], log["wind_true_frd"], 0.05),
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
                   channel("p_nav_var_ned"))


def write_summary(summary: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(json.dumps(summary, indent=2) + "\n")
