"""A flight's outputs: summary.json (and its verdict), flight.npz, figures, the .rrd."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from gcs.flightlog import FlightLog, observer_vs_truth, summarize, write_summary
from gcs.lab.scenarios import FlightSpec
from gcs.telemetry_log import LiveResampler, TelemetryCollector, expected_rows


def print_summary(summary: dict[str, Any]) -> None:
    errors = summary["errors"]
    print(f"scenario {summary['scenario']} ({summary['mode']}): {summary['duration_s']:.1f} s "
          f"flown in {summary['wall_time_s']:.2f} s wall, "
          f"{summary['real_time_factor']:.0f}x real time")
    for k, v in errors.items():
        print(f"  error {k:5s}: rms {v['rms']:.3e}  max over last 10 s {v['max_final_10s']:.3e}")
    for k, v in summary["observer"].items():
        print(f"  observer-truth {k}: rms {v['rms']:.3e}  final {v['final']:+.3e} m")
    print(f"  wind moment: {json.dumps(summary['wind_moment'])}")
    if summary.get("crashed"):
        print(f"  CRASHED: {summary.get('crash_reason') or 'the simulator said so'}")


def flight_summary(log: FlightLog, spec: FlightSpec, *, mode: str, wall_time_s: float,
                   extra: dict[str, Any] | None = None,
                   spec_fields: Iterable[str] | None = None) -> dict[str, Any]:
    """``gcs.flightlog.summarize`` plus the SITL blocks (``observer_vs_truth``, the spec, or
    its ``spec_fields`` only: what this process applied to the flight)."""
    more: dict[str, Any] = {"spec": spec.as_dict(spec_fields),
                            "observer_vs_truth": observer_vs_truth(log)}
    if extra:
        more.update(extra)
    return summarize(log, scenario=spec.scenario, mode=mode,
                     control_rate_hz=spec.control_rate_hz, wall_time_s=wall_time_s, extra=more)


def flight_problems(log: FlightLog, spec: FlightSpec, *, crashed: bool, crash_reason: str,
                    offboard_lost: bool, late_start_s: float) -> list[str]:
    """What makes a recorded flight not the flight asked for, one line each (empty: none):
    a crash, offboard lost, a late start, rows lost, a flight that ended short."""
    problems = []
    if crashed:
        problems.append(f"the vehicle crashed ({crash_reason})" if crash_reason
                        else "the vehicle crashed")
    if offboard_lost:
        problems.append("offboard was lost before the end of the flight")
    if late_start_s > 0.0:
        problems.append(f"the first setpoints may have arrived up to {late_start_s:.3f} s "
                        "after t0")
    want = expected_rows(spec.duration_s, spec.control_rate_hz, spec.log_rate_hz)
    if log.n < want:
        problems.append(f"{want - log.n} of {want} rows lost ({100.0 * (want - log.n) / want:.1f}"
                        " %): telemetry dropped")
    t_end = float(log["t"][-1]) if log.n else 0.0
    if t_end < spec.duration_s - 0.5 / spec.log_rate_hz:
        problems.append(f"the record ends at t = {t_end:.2f} s of {spec.duration_s:g} s")
    return problems


def write_flight_outputs(log: FlightLog, summary: dict[str, Any], *, out_dir: Path,
                         summary_path: Path, rrd_path: Path | None,
                         events: list[tuple[float, str, str]], figures: bool = True) -> list[Path]:
    """summary.json, flight.npz, figures and the .rrd."""
    written = []
    out_dir.mkdir(parents=True, exist_ok=True)
    summary_path.parent.mkdir(parents=True, exist_ok=True)
    write_summary(summary, summary_path)
    written.append(summary_path)
    log.save(out_dir / "flight.npz")
    written.append(out_dir / "flight.npz")
    if figures:
        from gcs.figures import write_figures  # matplotlib: ~2 s to import

        written += write_figures(log, out_dir, title=f"({summary['scenario']}, {summary['mode']})")
    if rrd_path is not None:
        from gcs.rerun_log import write_rrd

        ok_events = [(float(t), text, level) for t, text, level in events if np.isfinite(t)]
        written.append(write_rrd(log, rrd_path, events=ok_events))
    return written


class RrdWhileFlying:
    """The flight's ``.rrd``, written while it flies (``FlyOptions.record``): from t0 on, the
    rows ``LiveResampler`` has ready after each batch of telemetry go to a file recording
    (``RerunRecorder.append_log``), which waits for the file every few blocks; ``close`` sends
    the rest and the events and closes the file. Its rows are those of the flight's log
    (``to_flightlog``), and memory holds a block of them, not the flight."""

    def __init__(self, path: Path, spec: FlightSpec) -> None:
        from gcs.rerun_log import RerunRecorder  # rerun: ~1 s to import

        self.path = path
        self.spec = spec
        self.recorder = RerunRecorder(path, recording_name="flight")
        self.resampler: LiveResampler | None = None
        self.closed = False

    def __call__(self, col: TelemetryCollector, t0_s: float) -> None:
        if self.resampler is None:
            if not math.isfinite(t0_s):
                return
            self.resampler = LiveResampler(col, t0_s, self.spec.duration_s,
                                           self.spec.control_rate_hz, self.spec.log_rate_hz)
        log = self.resampler.ready()
        if log is not None:
            self.recorder.append_log(log)

    def close(self, events: Iterable[tuple[float, str, str]] = ()) -> Path:
        """The rows left and ``events`` (``(t_s, text, level)``, t from t0) sent, the file
        closed (safe to call twice: the second does nothing)."""
        if self.closed:
            return self.path
        self.closed = True
        try:
            if self.resampler is not None:
                log = self.resampler.rest()
                if log is not None:
                    self.recorder.append_log(log)
            for t, text, level in events:
                if np.isfinite(t):
                    self.recorder.log_event(float(t), text, level)
        finally:
            self.recorder.close()
        return self.path


def json_short(block: dict[str, Any]) -> str:
    parts = []
    for axis in ("x", "y"):
        if axis in block:
            b = block[axis]
            parts.append(f"{axis} {b['drift_m_s']:+.2e} m/s final {b['final']:+.3f} m")
    return ", ".join(parts) or "n/a"
