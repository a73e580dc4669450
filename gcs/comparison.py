"""The comparison the mission is about: the paper's open-loop observer, the navigation estimate
and the simulator's truth, side by side. Pure: arrays in, metrics and series out.

Inputs are sampled on one time base ``t`` (s), frames NED, SI units; rows where an input is NaN
(a stream without a sample there) are left out of that input's statistics:

- ``p_true``, ``v_true`` (n, 3): the simulator's truth;
- ``p_ref`` (n, 3): the filtered reference the controller tracks;
- ``p_obs`` (n, 3): the open-loop observer (x, y; z is the altitude estimate);
- ``p_est``, ``v_est`` (n, 3), optional: the navigation estimate (the EKF, or the truth with
  ideal measurements);
- ``p_var`` (n, 3), optional: the estimate's own position variances (m^2, the diagonal of its
  covariance), when it publishes them (ODOMETRY).

``compare`` gives the summary block, ``series`` the time series the figures and the recording
show. The 3-sigma figures: the fraction of samples whose error lies within 3 standard
deviations (a consistent Gaussian estimate: 99.7 %), and the mean normalised estimation error
squared of the position (``e' P^-1 e`` with the diagonal P: 3 for a consistent estimate).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from protocols.types import F64Array

_AXES = ("x", "y", "z")


class _Stats:
    """rms, max |e|, mean, final and drift (least-squares slope, per s) of a series ``e``
    taken a chunk at a time (running sums: memory bounded by the chunk); NaN samples left
    out."""

    def __init__(self) -> None:
        self.n = 0
        self.t0 = math.nan  # time origin of the slope's sums (the first sample's time)
        self.s_e = self.s_ee = self.s_t = self.s_tt = self.s_te = 0.0
        self.max_abs = 0.0
        self.final = math.nan

    def add(self, t: F64Array, e: F64Array) -> None:
        ok = np.isfinite(e)
        if not np.any(ok):
            return
        tt, ee = t[ok], e[ok]
        if self.n == 0:
            self.t0 = float(tt[0])
        tt = tt - self.t0
        self.n += len(ee)
        self.s_e += float(np.sum(ee))
        self.s_ee += float(np.sum(ee * ee))
        self.s_t += float(np.sum(tt))
        self.s_tt += float(np.sum(tt * tt))
        self.s_te += float(np.sum(tt * ee))
        self.max_abs = max(self.max_abs, float(np.max(np.abs(ee))))
        self.final = float(ee[-1])

    def result(self) -> dict[str, float] | None:
        n = self.n
        if n < 2:
            return None
        den = n * self.s_tt - self.s_t * self.s_t
        slope = (n * self.s_te - self.s_t * self.s_e) / den if den > 0.0 else 0.0
        return {"rms": math.sqrt(self.s_ee / n), "max_abs": self.max_abs,
                "mean": self.s_e / n, "final": self.final, "drift_per_s": slope}


class _Block:
    """Per-axis ``_Stats`` of an error (n, len(axes)) and of its horizontal norm."""

    def __init__(self, axes: tuple[str, ...]) -> None:
        self.axes = axes
        self.stats = [_Stats() for _ in axes]
        self.horizontal = _Stats()

    def add(self, t: F64Array, err: F64Array) -> None:
        for i, st in enumerate(self.stats):
            st.add(t, err[:, i])
        self.horizontal.add(t, np.hypot(err[:, 0], err[:, 1]))

    def result(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, st in zip(self.axes, self.stats, strict=True):
            r = st.result()
            if r is not None:
                out[name] = r
        h = self.horizontal.result()
        if h is not None:
            out["horizontal"] = h
        return out


def _present(a: F64Array | None, chunk_rows: int = 65536) -> bool:
    """Any finite value in ``a`` (read a chunk at a time)."""
    if a is None:
        return False
    return any(bool(np.any(np.isfinite(a[i:i + chunk_rows])))
               for i in range(0, len(a), chunk_rows))


def series(t: F64Array, p_true: F64Array, v_true: F64Array, p_ref: F64Array, p_obs: F64Array,
           p_est: F64Array | None = None, v_est: F64Array | None = None,
           p_var: F64Array | None = None) -> dict[str, F64Array]:
    """The comparison's time series (each (n, k), NaN where an input is): ``tracking_error``
    (reference - truth, 3), ``observer_error`` (observer - truth, x y), and when given
    ``estimate_error`` (estimate - truth, 3), ``estimate_velocity_error`` (3),
    ``estimate_sigma3`` (3 sqrt of the variances, 3)."""
    n = len(t)
    for name, a in (("p_true", p_true), ("v_true", v_true), ("p_ref", p_ref), ("p_obs", p_obs),
                    ("p_est", p_est), ("v_est", v_est), ("p_var", p_var)):
        if a is not None and np.shape(a) != (n, 3):
            raise ValueError(f"{name} must be ({n}, 3), got {np.shape(a)}")
    out: dict[str, F64Array] = {
        "tracking_error": p_ref - p_true,
        "observer_error": p_obs[:, 0:2] - p_true[:, 0:2],
    }
    if p_est is not None:
        out["estimate_error"] = p_est - p_true
    if v_est is not None:
        out["estimate_velocity_error"] = v_est - v_true
    if p_var is not None:
        var = np.where(p_var >= 0.0, p_var, np.nan)
        out["estimate_sigma3"] = 3.0 * np.sqrt(var)
    return out


CHUNK_ROWS = 65536  # rows taken at a time by ``compare`` (memory bounded by the chunk)


def compare(t: F64Array, p_true: F64Array, v_true: F64Array, p_ref: F64Array, p_obs: F64Array,
            p_est: F64Array | None = None, v_est: F64Array | None = None,
            p_var: F64Array | None = None, chunk_rows: int = CHUNK_ROWS) -> dict[str, Any]:
    """The summary block: ``tracking`` (reference - truth), ``observer_vs_truth`` (x, y,
    horizontal), and when the estimate is there ``estimate_vs_truth`` (position per axis and
    horizontal, ``velocity``, and with variances ``within_3sigma`` per axis and
    ``nees_position_mean``). Each statistic: rms, max_abs, mean, final, drift_per_s. The inputs
    (arrays or memory-mapped channels) are read ``chunk_rows`` at a time."""
    t = np.asarray(t).reshape(-1)
    has_est, has_vel, has_var = _present(p_est), _present(v_est), _present(p_var)
    tracking, observer = _Block(_AXES), _Block(_AXES[:2])
    est_pos, est_vel = _Block(_AXES), _Block(_AXES)
    inside = np.zeros(3)
    n_ok = 0
    nees_sum = 0.0
    for a in range(0, len(t), max(1, chunk_rows)):
        b = min(len(t), a + max(1, chunk_rows))

        def part(x: F64Array | None, a: int = a, b: int = b) -> F64Array | None:
            return None if x is None else np.asarray(x[a:b], dtype=np.float64)

        tc = t[a:b]
        s = series(tc, part(p_true), part(v_true), part(p_ref), part(p_obs),  # type: ignore[arg-type]
                   part(p_est), part(v_est), part(p_var))
        tracking.add(tc, s["tracking_error"])
        observer.add(tc, s["observer_error"])
        if has_est:
            est_pos.add(tc, s["estimate_error"])
            if has_vel:
                est_vel.add(tc, s["estimate_velocity_error"])
            if has_var:
                e = s["estimate_error"]
                var = part(p_var)
                assert var is not None
                ok = (np.all(np.isfinite(e), axis=1)
                      & np.all(np.isfinite(var) & (var > 0.0), axis=1))
                if np.any(ok):
                    inside += np.sum(np.abs(e[ok]) <= s["estimate_sigma3"][ok], axis=0)
                    n_ok += int(np.count_nonzero(ok))
                    nees_sum += float(np.sum(e[ok] ** 2 / var[ok]))
    out: dict[str, Any] = {"tracking": tracking.result(),
                           "observer_vs_truth": observer.result()}
    if has_est:
        est: dict[str, Any] = est_pos.result()
        if has_vel:
            est["velocity"] = est_vel.result()
        if n_ok:
            est["within_3sigma"] = {name: float(inside[i] / n_ok)
                                    for i, name in enumerate(_AXES)}
            est["nees_position_mean"] = nees_sum / n_ok
        out["estimate_vs_truth"] = est
    return out
