"""A campaign's results: campaign.json, runs.parquet, the figures and the worst runs' recordings.

campaign.json holds the distribution and campaign seed (enough to draw any run again), every
run (its seed, drawn parameters and metrics), the percentiles of each metric over the runs
whose value is finite, the failure rate with its criterion, and the speed. runs.parquet is the
same table, one row per run.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.campaign.distributions import PARAMETERS
from gcs.campaign.metrics import METRICS
from gcs.campaign.run import CampaignResult
from gcs.flightlog import FlightLog

SCHEMA = "eulerfl-campaign/1"
PERCENTILES = (5.0, 50.0, 95.0, 99.0)
ANGLES = ("psi", "theta", "phi")


@dataclass(frozen=True)
class FailureCriterion:
    """A run fails when it crashed, went non-finite, or its largest error over the last 10 s
    (``errors.*.max_final_10s``; the whole flight when shorter) is beyond a threshold."""

    angle_rad: float = 0.1
    xy_m: float = 0.5
    z_m: float = 0.2

    def text(self) -> str:
        return ("crashed, or non-finite, or a non-finite error, or errors.{psi,theta,phi}."
                f"max_final_10s > {self.angle_rad:g} rad, or errors.{{x,y}}.max_final_10s > "
                f"{self.xy_m:g} m, or errors.z.max_final_10s > {self.z_m:g} m")

    def score(self, metrics: dict[str, np.ndarray]) -> np.ndarray:
        """Per run, the largest final error as a fraction of its threshold; inf for a crashed
        or non-finite run. Above 1: failed."""
        parts = [metrics[f"errors.{a}.max_final_10s"] / self.angle_rad for a in ANGLES]
        parts += [metrics[f"errors.{a}.max_final_10s"] / self.xy_m for a in ("x", "y")]
        parts.append(metrics["errors.z.max_final_10s"] / self.z_m)
        s = np.max(np.abs(np.vstack(parts)), axis=0)
        bad = (metrics["crashed"] > 0) | (metrics["nonfinite"] > 0) | ~np.isfinite(s)
        return np.where(bad, np.inf, s)

    def failed(self, metrics: dict[str, np.ndarray]) -> np.ndarray:
        return self.score(metrics) > 1.0


def percentiles(values: np.ndarray) -> dict[str, Any]:
    """p5, p50, p95, p99 (numpy's linear interpolation) and max over the finite values."""
    v = values[np.isfinite(values)]
    out: dict[str, Any] = {"finite": int(v.size)}
    for q in PERCENTILES:
        out[f"p{q:g}"] = float(np.percentile(v, q)) if v.size else None
    out["max"] = float(v.max()) if v.size else None
    return out


def _json_number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None  # (JSON has no NaN: null)


def worst_runs(result: CampaignResult, criterion: FailureCriterion, k: int) -> list[int]:
    """The ``k`` runs of highest ``criterion.score`` (failed first), ties by index."""
    score = criterion.score(result.metrics)
    order = sorted(range(result.runs), key=lambda i: (-score[i], i))
    return order[:k]


def _ranks(v: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata

    return np.asarray(rankdata(v), dtype=np.float64)  # (ties: their mean rank)


def targets(result: CampaignResult, criterion: FailureCriterion) -> dict[str, np.ndarray]:
    """What the drawn parameters are ranked against: the failure score, the largest final
    angle error, the final x, y, z errors and the observer's final horizontal drift."""
    m = result.metrics
    return {
        "failure_score": criterion.score(m),
        "angle_max_final_10s": np.max(np.vstack([m[f"errors.{a}.max_final_10s"]
                                                 for a in ANGLES]), axis=0),
        **{f"{a}_max_final_10s": m[f"errors.{a}.max_final_10s"] for a in ("x", "y", "z")},
        "observer_drift_final": np.hypot(m["observer.x.final"], m["observer.y.final"]),
    }


def rank_correlations(result: CampaignResult,
                      criterion: FailureCriterion) -> dict[str, dict[str, float | None]]:
    """Spearman's rank correlation of each drawn number (not fixed) with each target,
    over the runs where the target is not NaN (a crash's inf score ranks last); None where
    the target does not vary."""
    drawn = {p: result.params[p].astype(np.float64) for p in PARAMETERS if p != "trajectory"}
    drawn = {p: v for p, v in drawn.items() if np.ptp(v) > 0.0}
    out: dict[str, dict[str, float | None]] = {}
    for name, y in targets(result, criterion).items():
        keep = ~np.isnan(y)
        ry = _ranks(y[keep])
        row: dict[str, float | None] = {}
        for p, x in drawn.items():
            rx = _ranks(x[keep])
            sx, sy = rx.std(), ry.std()
            row[p] = (float(np.mean((rx - rx.mean()) * (ry - ry.mean())) / (sx * sy))
                      if sx > 0 and sy > 0 else None)
        out[name] = row
    return out


def campaign_document(result: CampaignResult, criterion: FailureCriterion,
                      worst: list[int]) -> dict[str, Any]:
    """The content of campaign.json."""
    failed = criterion.failed(result.metrics)
    runs = []
    for i in range(result.runs):
        params = {p: (str(result.params[p][i]) if p == "trajectory"
                      else float(result.params[p][i])) for p in PARAMETERS}
        runs.append({"run": i, "seed": int(result.seeds[i]), "params": params,
                     "metrics": {m: _json_number(float(result.metrics[m][i])) for m in METRICS},
                     "failed": bool(failed[i])})
    wall = result.wall_time_s
    return {
        "schema": SCHEMA,
        "campaign_seed": result.campaign_seed,
        "n_runs": result.runs,
        "distribution": result.distribution.as_dict(),
        "parameters": list(PARAMETERS),
        "metrics": list(METRICS),
        "runs": runs,
        "percentiles": {m: percentiles(result.metrics[m]) for m in METRICS},
        "failure_rate": {"rate": float(failed.mean()), "failed": int(failed.sum()),
                         "runs": result.runs, "criterion": criterion.text(),
                         "thresholds": {"angle_rad": criterion.angle_rad,
                                        "xy_m": criterion.xy_m, "z_m": criterion.z_m}},
        "vehicle_steps": result.vehicle_steps,
        "vehicle_steps_per_s": result.vehicle_steps / wall if wall > 0 else None,
        "wall_time_s": wall,
        "execution": result.execution,
        "worst_runs": worst,
        "rank_correlations": rank_correlations(result, criterion),
    }


def write_json(doc: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")


def write_parquet(result: CampaignResult, path: Path) -> None:
    """One row per run: run, seed, the drawn parameters, the metrics."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: dict[str, Any] = {"run": pa.array(np.arange(result.runs, dtype=np.int64)),
                               "seed": pa.array(result.seeds.astype(np.int64))}
    for p in PARAMETERS:
        columns[p] = (pa.array([str(v) for v in result.params[p]]) if p == "trajectory"
                      else pa.array(result.params[p].astype(np.float64)))
    for m in METRICS:
        columns[m] = pa.array(result.metrics[m].astype(np.float64))
    pq.write_table(pa.table(columns), path)


FIGURE_METRICS = (*(f"errors.{a}.rms" for a in (*ANGLES, "x", "y", "z")),
                  "observer.x.final", "observer.y.final")
"""The tracking and observer errors drawn as histograms and CDFs."""


def write_distribution_figures(result: CampaignResult, out: Path) -> list[Path]:
    """histograms.png and cdfs.png of ``FIGURE_METRICS`` (absolute values, finite runs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for kind in ("histograms", "cdfs"):
        fig, axs = plt.subplots(2, 4, figsize=(13, 6))
        for ax, name in zip(axs.flat, FIGURE_METRICS, strict=True):
            v = np.abs(result.metrics[name])
            v = np.sort(v[np.isfinite(v)])
            unit = "rad" if name.split(".")[1] in ANGLES else "m"
            if v.size and kind == "histograms":
                ax.hist(v, bins=min(50, max(5, v.size // 5)))
                ax.set_ylabel("runs")
            elif v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post")
                ax.set_ylabel("fraction of runs")
            ax.set_xlabel(f"|{name}| [{unit}]", fontsize=8)
        fig.suptitle(f"{result.runs} runs: tracking and observer errors ({kind})")
        fig.tight_layout()
        path = out / f"{kind}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def write_worst_figure(traces: dict[int, FlightLog], out: Path) -> Path:
    """worst_runs.png: the angle and position errors of each worst run over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for run, log in traces.items():
        t = log["t"][:log.n]
        e_ang = log["ypr_desired"][:log.n] - log["ypr_true"][:log.n]
        e_ang = (e_ang + np.pi) % (2.0 * np.pi) - np.pi
        e_pos = log["ref_p_ned"][:log.n] - log["p_true_ned"][:log.n]
        axs[0].plot(t, np.max(np.abs(e_ang), axis=1), label=f"run {run}")
        axs[1].plot(t, np.linalg.norm(e_pos, axis=1), label=f"run {run}")
    axs[0].set_ylabel("largest |angle error| [rad]")
    axs[1].set_ylabel("|position error| [m]")
    axs[1].set_xlabel("t [s]")
    axs[0].legend(loc="best", fontsize=8)
    axs[0].set_title("The worst runs")
    fig.tight_layout()
    path = out / "worst_runs.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
