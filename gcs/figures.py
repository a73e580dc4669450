"""The figures of the paper's section IV, drawn from a flight log (PNG, matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from gcs.comparison import series  # noqa: E402
from gcs.flightlog import FlightLog, _wrap  # noqa: E402
from protocols.types import F64Array  # noqa: E402

ANGLES = ("psi", "theta", "phi")
AXES = ("x", "y", "z")


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


MAX_POINTS = 20_000
"""Points per curve at most: a longer log is drawn every k-th row (a flight of hours stays a
few MB in memory; the paper's flights are drawn whole)."""


def _thinned(log: FlightLog, max_points: int) -> FlightLog:
    """Every k-th row of ``log`` (and its last), k the least that keeps ``max_points``."""
    step = max(1, -(-log.n // max_points))
    if step == 1:
        return log
    idx = np.unique(np.append(np.arange(0, log.n, step), log.n - 1))
    return FlightLog({k: np.asarray(v[idx]) for k, v in log.data.items()}, len(idx))


def write_figures(log: FlightLog, out_dir: str | Path, title: str = "") -> list[Path]:
    """Write angles, angle errors, positions, position errors, controls, wind estimate,
    observer error and the 3D path into ``out_dir``; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = _thinned(log, MAX_POINTS)
    t = log["t"]
    paths = []

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, name in enumerate(ANGLES):
        axs[i].plot(t, log["ypr_true"][:, i], label=f"{name} true")
        axs[i].plot(t, log["ypr_desired"][:, i], "--", label=f"{name} desired")
        axs[i].set_ylabel(f"{name} [rad]")
        axs[i].legend(loc="best", fontsize=8)
    axs[0].set_title(f"Angle trajectories {title}")
    axs[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "angles.png"))

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    err = _wrap(log["ypr_desired"] - log["ypr_true"])
    for i, name in enumerate(ANGLES):
        axs[i].plot(t, err[:, i])
        axs[i].set_ylabel(f"e_{name} [rad]")
    axs[0].set_title(f"Angle tracking errors (desired - true) {title}")
    axs[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "angle_errors.png"))

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, name in enumerate(AXES):
        axs[i].plot(t, log["p_true_ned"][:, i], label="true")
        axs[i].plot(t, log["ref_p_ned"][:, i], "--", label="desired (filtered)")
        axs[i].plot(t, log["p_obs_ned"][:, i], ":", label="observed" if i < 2 else "estimated")
        axs[i].set_ylabel(f"{name} NED [m]")
        axs[i].legend(loc="best", fontsize=8)
    axs[0].set_title(f"Position trajectories {title}")
    axs[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "positions.png"))

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    perr = log["ref_p_ned"] - log["p_true_ned"]
    for i, name in enumerate(AXES):
        axs[i].plot(t, perr[:, i])
        axs[i].set_ylabel(f"e_{name} [m]")
    axs[0].set_title(f"Position tracking errors (desired - true) {title}")
    axs[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "position_errors.png"))

    fig, axs = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    labels = ("u1 [N]", "u2 [N]", "u3 [N]", "u4 [N m]")
    for i in range(4):
        axs[i].plot(t, log["u"][:, i], label="controller")
        axs[i].plot(t, log["u_achieved"][:, i], "--", label="after mixer")
        axs[i].set_ylabel(labels[i])
    axs[0].legend(loc="best", fontsize=8)
    axs[0].set_title(f"Control signals {title}")
    axs[-1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "controls.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    for i, name in enumerate(("A_p", "A_q", "A_r")):
        (line,) = ax.plot(t, log["wind_est_frd"][:, i], label=f"{name} estimate")
        ax.plot(t, log["wind_true_frd"][:, i], "--", color=line.get_color(), label=f"{name} true")
    ax.set_ylabel("moment [N m]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"Wind-moment estimate {title}")
    ax.legend(loc="best", fontsize=8, ncol=2)
    paths.append(_save(fig, out / "wind_estimate.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    oerr = log["p_obs_ned"] - log["p_true_ned"]
    ax.plot(t, oerr[:, 0], label="x observer - truth")
    ax.plot(t, oerr[:, 1], label="y observer - truth")
    ax.set_ylabel("[m]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"Open-loop x/y observer against truth {title}")
    ax.legend(loc="best", fontsize=8)
    paths.append(_save(fig, out / "observer_error.png"))

    fig = plt.figure(figsize=(7, 6))
    ax3 = fig.add_subplot(projection="3d")
    for key, style, label in (("p_true_ned", "-", "true"), ("ref_p_ned", "--", "desired"),
                              ("p_obs_ned", ":", "observed")):
        p = log[key]
        ax3.plot(p[:, 0], p[:, 1], -p[:, 2], style, label=label)
    ax3.set_xlabel("x north [m]")
    ax3.set_ylabel("y east [m]")
    ax3.set_zlabel("altitude -z [m]")
    ax3.legend(loc="best", fontsize=8)
    ax3.set_title(f"Path {title}")
    paths.append(_save(fig, out / "path3d.png"))
    paths.append(_comparison_figure(log, out, title))
    return paths


def _comparison_figure(log: FlightLog, out: Path, title: str) -> Path:
    """observer_vs_estimate.png: per axis x, y, z, the observer's and the navigation
    estimate's error against truth, the estimate's +-3 sigma band (when it publishes its
    covariance) and the tracking error of the truth (``gcs.comparison.series``)."""
    t = log["t"]

    def channel(name: str) -> F64Array | None:
        return log[name] if name in log.data else None

    s = series(t, log["p_true_ned"], log["v_true_ned"], log["ref_p_ned"], log["p_obs_ned"],
               channel("p_nav_ned"), None, channel("p_nav_var_ned"))
    fig, axs = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for i, name in enumerate(AXES):
        ax = axs[i]
        if i < 2:
            ax.plot(t, s["observer_error"][:, i], color="C0", label="observer - truth")
        est = s.get("estimate_error")
        if est is not None and np.any(np.isfinite(est[:, i])):
            ax.plot(t, est[:, i], color="C1", label="estimate - truth")
            s3 = s.get("estimate_sigma3")
            if s3 is not None and np.any(np.isfinite(s3[:, i])):
                ax.fill_between(t, -s3[:, i], s3[:, i], color="C1", alpha=0.2,
                                label="estimate 3 sigma")
        ax.plot(t, s["tracking_error"][:, i], "--", color="C2", label="reference - truth")
        ax.set_ylabel(f"{name} [m]")
        ax.legend(loc="best", fontsize=8)
    axs[0].set_title(f"Observer, estimate and truth {title}")
    axs[-1].set_xlabel("t [s]")
    return _save(fig, out / "observer_vs_estimate.png")

