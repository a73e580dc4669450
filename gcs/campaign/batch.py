"""N flights of a campaign: each spec flown by the in-process runner, one after the other.

Correct and slow: every run is ``run_inprocess(spec)`` and its metrics are read from its
summary (``metrics_from_summary``), so a run's numbers are those of its replay as a normal
flight. The batched engine (one compiled kernel for N vehicles) has this same signature.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from gcs.campaign.metrics import METRICS, BatchResult, metrics_from_summary
from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import FlightSpec


def fly_batch(specs: Sequence[FlightSpec], *, trace_runs: Sequence[int] = (),
              trace_rate_hz: float = 100.0, threads: int | None = None) -> BatchResult:
    """Fly ``specs`` (ideal measurements, as ``run_inprocess``); the logs of ``trace_runs``
    (indices into ``specs``) at ``trace_rate_hz``. ``threads`` is unused here (one run at a
    time)."""
    wall0 = time.perf_counter()
    metrics = {name: np.full(len(specs), np.nan) for name in METRICS}
    traces = {}
    wanted = set(trace_runs)
    steps = 0
    for i, spec in enumerate(specs):
        result = run_inprocess(spec)
        for name, value in metrics_from_summary(result.summary).items():
            metrics[name][i] = value
        steps += int(round(metrics["t_end_s"][i] * spec.control_rate_hz))
        if i in wanted:
            traces[i] = (result.log if spec.log_rate_hz == trace_rate_hz
                         else run_inprocess(replace(spec, log_rate_hz=trace_rate_hz)).log)
    return BatchResult(metrics=metrics, traces=traces, vehicle_steps=steps,
                       wall_time_s=time.perf_counter() - wall0)
