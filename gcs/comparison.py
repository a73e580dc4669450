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

from typing import Any

import numpy as np

from protocols.types import F64Array

_AXES = ("x", "y", "z")


def _stats(t: F64Array, e: F64Array) -> dict[str, float] | None:
    """rms, max |e|, mean, final and drift (least-squares slope, per s) of ``e`` (n,)."""
    ok = np.isfinite(e)
    if np.count_nonzero(ok) < 2:
        return None
    tt, ee = t[ok], e[ok]
    return {"rms": float(np.sqrt(np.mean(ee ** 2))), "max_abs": float(np.max(np.abs(ee))),
            "mean": float(np.mean(ee)), "final": float(ee[-1]),
            "drift_per_s": float(np.polyfit(tt, ee, 1)[0])}


def _block(t: F64Array, err: F64Array, axes: tuple[str, ...]) -> dict[str, Any]:
    """Per-axis statistics of ``err`` (n, len(axes)) and of its horizontal norm."""
    out: dict[str, Any] = {}
    for i, name in enumerate(axes):
        s = _stats(t, err[:, i])
        if s is not None:
            out[name] = s
    h = _stats(t, np.hypot(err[:, 0], err[:, 1]))
    if h is not None:
        out["horizontal"] = h
    return out


def _present(a: F64Array | None) -> bool:
    return a is not None and bool(np.any(np.isfinite(a)))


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


def compare(t: F64Array, p_true: F64Array, v_true: F64Array, p_ref: F64Array, p_obs: F64Array,
            p_est: F64Array | None = None, v_est: F64Array | None = None,
            p_var: F64Array | None = None) -> dict[str, Any]:
    """The summary block: ``tracking`` (reference - truth), ``observer_vs_truth`` (x, y,
    horizontal), and when the estimate is there ``estimate_vs_truth`` (position per axis and
    horizontal, ``velocity``, and with variances ``within_3sigma`` per axis and
    ``nees_position_mean``). Each statistic: rms, max_abs, mean, final, drift_per_s."""
    s = series(t, p_true, v_true, p_ref, p_obs, p_est, v_est, p_var)
    out: dict[str, Any] = {
        "tracking": _block(t, s["tracking_error"], _AXES),
        "observer_vs_truth": _block(t, s["observer_error"], _AXES[:2]),
    }
    if _present(p_est):
        est: dict[str, Any] = _block(t, s["estimate_error"], _AXES)
        if _present(v_est):
            est["velocity"] = _block(t, s["estimate_velocity_error"], _AXES)
        if _present(p_var):
            e = s["estimate_error"]
            var = np.asarray(p_var, dtype=np.float64)
            ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(var) & (var > 0.0), axis=1)
            if np.any(ok):
                inside = np.abs(e[ok]) <= s["estimate_sigma3"][ok]
                est["within_3sigma"] = {name: float(np.mean(inside[:, i]))
                                        for i, name in enumerate(_AXES)}
                est["nees_position_mean"] = float(np.mean(np.sum(e[ok] ** 2 / var[ok], axis=1)))
        out["estimate_vs_truth"] = est
    return out
