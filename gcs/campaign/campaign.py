"""``gcs campaign``: fly a campaign and write its results; ``gcs campaign replay``: fly one of
its runs again as a normal flight and compare its metrics with the campaign's."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.campaign.batch import fly_batch
from gcs.campaign.distributions import (
    Distribution,
    Run,
    apply_settings,
    campaign_run,
    distribution_from_dict,
    load_toml,
)
from gcs.campaign.metrics import METRICS, metrics_from_summary
from gcs.campaign.results import (
    FailureCriterion,
    campaign_document,
    worst_runs,
    write_distribution_figures,
    write_json,
    write_parquet,
    write_worst_figure,
)
from gcs.campaign.run import CampaignResult, run_campaign
from gcs.lab.scenarios import FlightSpec


def distribution(config: str | None, settings: list[str], duration_s: float | None,
                 ) -> Distribution:
    """The TOML file ``config`` (if any), then ``settings``, then ``duration_s`` over it."""
    d = load_toml(config) if config is not None else {}
    d = apply_settings(d, settings)
    if duration_s is not None:
        d["duration_s"] = duration_s
    return distribution_from_dict(d)


@dataclass
class CampaignOutputs:
    result: CampaignResult
    document: dict[str, Any]
    files: list[Path]


def fly_campaign(dist: Distribution, seed: int, runs: int, out: Path, *,
                 criterion: FailureCriterion, workers: int | None = None,
                 scheduler: str | None = None, chunk_runs: int | None = None,
                 figures: bool = True, worst: int = 3, rrd: bool = True,
                 progress: bool = True) -> CampaignOutputs:
    """Fly the campaign and write campaign.json, runs.parquet and (``figures``) the figures
    and (``rrd``) worst/run-<i>.rrd of the ``worst`` runs into ``out``."""
    result = run_campaign(dist, seed, runs, workers=workers, scheduler=scheduler,
                          chunk_runs=chunk_runs, progress=progress)
    out.mkdir(parents=True, exist_ok=True)  # (after the flying: a failed campaign writes nothing)
    worst_ids = worst_runs(result, criterion, worst)
    doc = campaign_document(result, criterion, worst_ids)
    files = [out / "campaign.json", out / "runs.parquet"]
    write_json(doc, files[0])
    write_parquet(result, files[1])
    if (figures or rrd) and worst_ids:
        specs = [campaign_run(dist, seed, i).spec for i in worst_ids]
        traced = fly_batch(specs, trace_runs=range(len(specs)), trace_rate_hz=dist.log_rate_hz)
        traces = {worst_ids[k]: log for k, log in traced.traces.items()}
        if figures:
            files += write_distribution_figures(result, out)
            files.append(write_worst_figure(traces, out))
        if rrd:
            from gcs.rerun_log import write_rrd

            for run, log in traces.items():
                files.append(write_rrd(log, out / "worst" / f"run-{run}.rrd",
                                       recording_name=f"campaign run {run}"))
    return CampaignOutputs(result, doc, files)


def print_report(doc: dict[str, Any], file: Any = None) -> None:
    """The failure rate, the speed and the percentiles of the headline metrics (on ``file``,
    default stdout)."""
    file = file or sys.stdout
    fr = doc["failure_rate"]
    print(f"{doc['n_runs']} runs, {doc['wall_time_s']:.2f} s, "
          f"{doc['vehicle_steps_per_s'] or 0:.0f} vehicle-steps/s; failed "
          f"{fr['failed']} ({100 * fr['rate']:.2f} %): {fr['criterion']}", file=file)
    print(f"  {'metric':28s} {'p5':>10s} {'p50':>10s} {'p95':>10s} {'p99':>10s} {'max':>10s}",
          file=file)
    for name in ("errors.psi.max_final_10s", "errors.theta.max_final_10s",
                 "errors.phi.max_final_10s", "errors.x.max_final_10s",
                 "errors.y.max_final_10s", "errors.z.max_final_10s", "observer.x.final",
                 "observer.y.final"):
        p = doc["percentiles"][name]
        cells = " ".join(f"{p[k]:10.3g}" if p[k] is not None else f"{'-':>10s}"
                         for k in ("p5", "p50", "p95", "p99", "max"))
        print(f"  {name:28s} {cells}", file=file)
    for target, row in doc["rank_correlations"].items():
        ranked = sorted(((abs(r), p, r) for p, r in row.items() if r is not None), reverse=True)
        if ranked:
            print(f"  {target} rises most with: "
                  + ", ".join(f"{p} ({r:+.2f})" for _, p, r in ranked[:3]), file=file)


def load_campaign(directory: str | Path) -> dict[str, Any]:
    """DIR/campaign.json, checked to be one."""
    path = Path(directory) / "campaign.json"
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != "eulerfl-campaign/1":
        raise ValueError(f"{path}: not a campaign.json of gcs campaign")
    return doc


def replay_run(doc: dict[str, Any], index: int) -> Run:
    """Run ``index`` of the campaign ``doc``, drawn again from its distribution and seed
    (checked against the seed the campaign stored)."""
    n = int(doc["n_runs"])
    if not 0 <= index < n:
        raise ValueError(f"run {index} is not in the campaign (runs 0 to {n - 1})")
    run = campaign_run(distribution_from_dict(doc["distribution"]), int(doc["campaign_seed"]),
                       index)
    if run.seed != doc["runs"][index]["seed"]:
        raise ValueError(f"run {index}: the seed drawn again ({run.seed}) is not the stored "
                         f"one ({doc['runs'][index]['seed']}): the campaign.json was edited")
    return run


@dataclass(frozen=True)
class Tolerance:
    """|flown - stored| <= atol + rtol |stored| per metric (both non-finite: equal)."""

    rtol: float
    atol: float

    def differences(self, stored: dict[str, float | None], flown: dict[str, float],
                    ) -> list[str]:
        out = []
        for name in METRICS:
            s = stored.get(name)
            a = math.nan if s is None else float(s)
            b = flown[name]
            if not math.isfinite(a) and not math.isfinite(b):
                continue
            if not (math.isfinite(a) and math.isfinite(b)) or \
                    abs(b - a) > self.atol + self.rtol * abs(a):
                out.append(name)
        return out


IN_PROCESS_TOLERANCE = Tolerance(rtol=1e-6, atol=1e-9)
"""The batched flight against the single-vehicle runner: the same equations, summed in another
order."""
SITL_TOLERANCE = Tolerance(rtol=0.05, atol=5e-3)
"""Two processes against one: positions cross the wire in cm (lat/lon degE7) and mm (alt)
(tests/test_sitl_match.py), and the x/y loop is open."""


def print_comparison(stored: dict[str, float | None], flown: dict[str, float],
                     bad: list[str], file: Any = None) -> None:
    file = file or sys.stdout
    print(f"  {'metric':28s} {'campaign':>14s} {'replay':>14s}", file=file)
    for name in METRICS:
        a = stored.get(name)
        mark = "  <- differs" if name in bad else ""
        a_text = f"{a:14.9g}" if a is not None else f"{'null':>14s}"
        print(f"  {name:28s} {a_text} {flown[name]:14.9g}{mark}", file=file)


def sitl_refusal(spec: FlightSpec) -> str | None:
    """Why run ``spec`` cannot fly through the two processes as drawn, or None."""
    scales = spec.model_scales
    if scales is not None and any(s != scales[0] for s in scales):
        return ("its model scales differ per parameter (m, Ix, Iy, Iz, d = "
                + ", ".join(f"{s:.4g}" for s in scales) + ") and the autopilot process "
                "takes one --model-scale")
    if any(v != 0.0 for v in (*spec.initial_p_ned_m, *spec.initial_ypr_rad)):
        return "its initial position or attitude is not zero and the simulator process " \
               "starts at rest at the origin"
    if any(v != 0.0 for v in spec.sensor_noise):
        return ("its measurements have white noise (sensor_noise = "
                + ", ".join(f"{v:.4g}" for v in spec.sensor_noise) + ") and the two processes "
                "fly the simulator's ideal sensors without it (its realistic sensors are "
                "another model: biases, random walks, rates, delays)")
    return None


def demo_argv(spec: FlightSpec, out: Path) -> list[str]:
    """``gcs demo`` options that fly ``spec`` through the two processes (ideal measurements,
    lockstep); ``sitl_refusal(spec)`` must be None."""
    scale = spec.model_scales[0] if spec.model_scales is not None else spec.model_scale
    a, b, c = spec.wind_moment_frd_nm
    wn, we, wd = spec.wind_ned_m_s
    return ["demo", "--out", str(out), "--duration", repr(spec.duration_s),
            "--rate", repr(spec.control_rate_hz), "--physics-rate", repr(spec.physics_rate_hz),
            "--log-rate", repr(spec.log_rate_hz), "--trajectory", spec.trajectory,
            "--model-scale", repr(scale), f"--wind-moment={a!r},{b!r},{c!r}",
            f"--wind-ned={wn!r},{we!r},{wd!r}",
            "--adaptive" if spec.adaptive else "--no-adaptive",
            "--ground" if spec.ground else "--no-ground", "--xy-loop", spec.xy_loop,
            "--sensors", "ideal", "--estimator", "truth", "--seed", str(spec.seed)]


def replay_inprocess(spec: FlightSpec, out: Path, figures: bool) -> dict[str, float]:
    """Fly ``spec`` with ``run_inprocess``, write its outputs into ``out``; its metrics."""
    from gcs.lab.reproduce import run_inprocess, write_outputs

    result = run_inprocess(spec)
    write_outputs(result, out, figures=figures)
    return metrics_from_summary(result.summary)


def summary_metrics(out: Path) -> dict[str, float]:
    """The metrics of the summary.json a flight wrote into ``out``."""
    try:
        return metrics_from_summary(json.loads((out / "summary.json").read_text()))
    except (OSError, json.JSONDecodeError) as exc:
        raise RuntimeError(f"{out}/summary.json: {exc}") from None
