"""The campaign's per-run metric names read from a real flight's summary."""

from __future__ import annotations

import math

from gcs.campaign.metrics import METRICS, metrics_from_summary
from gcs.lab.reproduce import run_inprocess
from gcs.lab.scenarios import FlightSpec


def test_metrics_from_summary_reads_every_name_of_a_flight() -> None:
    summary = run_inprocess(FlightSpec(duration_s=0.5, ground=False)).summary
    m = metrics_from_summary(summary)
    assert tuple(m) == METRICS
    assert m["errors.x.rms"] == summary["errors"]["x"]["rms"]
    assert m["observer.y.final"] == summary["observer"]["y"]["final"]
    assert m["crashed"] == 0.0 and m["nonfinite"] == 0.0 and m["t_end_s"] == 0.5
    assert all(math.isfinite(v) for v in m.values())


def test_a_missing_number_is_nan_and_a_crash_is_one() -> None:
    m = metrics_from_summary({"crashed": True, "duration_s": 3.0, "errors": {"x": {}}})
    assert m["crashed"] == 1.0 and math.isnan(m["errors.x.rms"]) and m["t_end_s"] == 3.0
