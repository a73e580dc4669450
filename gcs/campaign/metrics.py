"""The per-run numbers of a campaign: the summary schema's numbers under flat dotted names.

One run's metrics are the numbers ``gcs.flightlog.summarize`` writes into summary.json
(``errors.x.rms``, ``observer.y.final``, ...) plus ``crashed``, ``nonfinite`` and ``t_end_s``.
A batched flight computes them for N runs at once (``BatchResult.metrics``, one (N,) array per
name); ``metrics_from_summary`` reads the same names from one flight's summary, so a batch run
and its replay as a normal flight are compared name by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.flightlog import FlightLog

ERROR_AXES = ("psi", "theta", "phi", "x", "y", "z")
"""``summary["errors"]``: the Euler angles (rad) and the position (m) against the reference."""
ERROR_STATS = ("rms", "max_final_10s")
OBSERVER_AXES = ("x", "y")
"""``summary["observer"]``: the open-loop observer's x/y against the truth, m."""
OBSERVER_STATS = ("rms", "max", "final")

METRICS: tuple[str, ...] = (
    *(f"errors.{a}.{s}" for a in ERROR_AXES for s in ERROR_STATS),
    *(f"observer.{a}.{s}" for a in OBSERVER_AXES for s in OBSERVER_STATS),
    "crashed",  # 1.0: the plant reported a crash (ground contact too hard, a flip, ...)
    "nonfinite",  # 1.0: the state or the controller's output went NaN or infinite
    "t_end_s",  # sim time the run reached (its duration unless it stopped early)
)
"""Every per-run metric, in the order of a campaign's table columns."""


@dataclass
class BatchResult:
    """What a batched flight of N runs returns."""

    metrics: dict[str, np.ndarray]
    """Each name of ``METRICS``: an (N,) float64 array, run i at index i."""
    traces: dict[int, FlightLog] = field(default_factory=dict)
    """The logs of the runs asked for (index into the batch), with ``run_inprocess``'s
    channels: the worst runs' traces for the figures and the Rerun recording."""
    vehicle_steps: int = 0
    """Control ticks flown, summed over the runs (one tick: one controller update and its
    physics substeps)."""
    wall_time_s: float = 0.0

    def run(self, i: int) -> dict[str, float]:
        """Run ``i``'s metrics as a name -> number dict."""
        return {k: float(v[i]) for k, v in self.metrics.items()}


def metrics_from_summary(summary: dict[str, Any]) -> dict[str, float]:
    """The ``METRICS`` of one flight's summary (``run_inprocess(spec).summary`` or a
    summary.json); a number the summary lacks is NaN."""
    out: dict[str, float] = {}
    for name in METRICS:
        node: Any = summary
        for part in name.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        out[name] = float(node) if isinstance(node, int | float) else math.nan
    out["crashed"] = 1.0 if summary.get("crashed") else 0.0
    if math.isnan(out["nonfinite"]):
        out["nonfinite"] = 0.0
    if math.isnan(out["t_end_s"]):
        out["t_end_s"] = float(summary.get("duration_s", math.nan))
    return out
