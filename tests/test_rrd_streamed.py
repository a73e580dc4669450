"""The flight's .rrd written while it flies (gcs.telemetry_log.LiveResampler feeding
gcs.rerun_log.RerunRecorder, as gcs.lab.outputs.RrdWhileFlying does): the blocks are the
rows and values of the flight's log, and the file holds them before the flight ends."""

from __future__ import annotations

import collections
import warnings
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from gcs.flightlog import FlightLog
from gcs.lab.outputs import RrdWhileFlying
from gcs.lab.scenarios import FlightSpec
from gcs.rerun_log import EVENTS, SERIES, TIMELINE, VEHICLE, RerunRecorder, write_rrd
from gcs.telemetry_log import LiveResampler, TelemetryCollector
from protocols.kinematics import quat_wxyz_from_ypr_rows

RATE_HZ = 250.0
T0_S = 2.0  # the trajectory's t0 on the vehicle's clock
DURATION_S = 4.0
BATCH_S = 0.1  # telemetry arrives in batches of this much sim time


def _batch(k0: int, k1: int) -> dict[str, np.ndarray]:
    """Ticks k0..k1-1 of every stream the log reads, each a known function of time."""
    t = np.arange(k0, k1) / RATE_HZ
    n = len(t)
    col = lambda *cs: np.column_stack([t, *cs])  # noqa: E731
    ypr = np.column_stack([0.3 * np.sin(t), 0.1 * np.cos(2 * t), -0.2 * np.sin(3 * t)])
    p = np.column_stack([np.sin(t), np.cos(t), -1.0 - 0.1 * t])
    v = np.column_stack([np.cos(t), -np.sin(t), np.full(n, -0.1)])
    control = col(p + 0.01, ypr * 0.9, ypr * 0.01, np.column_stack([19.6 + t, t, -t, 0.1 * t]),
                  p - 0.02)
    return {"control": control,
            "odometry": col(p, v, quat_wxyz_from_ypr_rows(np.ascontiguousarray(ypr))),
            "attitude": col(ypr + 0.001), "wind_est": col(np.outer(t, [0.01, 0.02, 0.03])),
            "wind_true": col(np.outer(np.floor(t), [0.1, 0.2, 0.3])),
            "rotors": col(np.outer(np.ones(n), [0.5, 0.51, 0.52, 0.53])),
            "nav_odometry": col(p + 0.003, v, np.full((n, 3), 1e-4))}


def _fly(col: TelemetryCollector, on_batch: object, until_s: float = T0_S + DURATION_S + 1.5
         ) -> None:
    step = int(BATCH_S * RATE_HZ)
    for k in range(0, int(until_s * RATE_HZ), step):
        col.add_batch(_batch(k, k + step))
        on_batch(col, T0_S)  # type: ignore[operator]


def _rows(path: Path, open_file: bool = False) -> tuple[dict[str, int], dict[str, np.ndarray]]:
    """Rows per entity and the scalars of each series in time order, read back by Rerun (a
    file still written, ``open_file``, has no footer yet: read whole, as Rerun says to)."""
    rows: dict[str, int] = collections.defaultdict(int)
    parts: dict[str, list[tuple[np.ndarray, list[float]]]] = collections.defaultdict(list)
    if open_file:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # (RerunWarning: no footer yet)
            store = RrdReader(path).stream().collect()
    else:
        store = RrdReader(path).store()
    for chunk in store.stream():
        if chunk.is_static:
            continue
        rows[chunk.entity_path] += chunk.num_rows
        rb = chunk.to_record_batch()
        if "Scalars:scalars" in rb.schema.names:
            t = rb.column(TIMELINE).cast("int64").to_numpy()
            parts[chunk.entity_path].append(
                (t, [v[0] for v in rb.column("Scalars:scalars").to_pylist()]))
    scalars = {}
    for path, ps in parts.items():
        t = np.concatenate([p[0] for p in ps])
        v = np.concatenate([p[1] for p in ps])
        scalars[path] = v[np.argsort(t, kind="stable")]
    return rows, scalars


def test_blocks_while_flying_are_the_flight_log() -> None:
    col = TelemetryCollector()
    live = LiveResampler(col, T0_S, DURATION_S, RATE_HZ, 50.0, block_rows=100)
    blocks: list[FlightLog] = []

    def on_batch(c: TelemetryCollector, t0_s: float) -> None:
        log = live.ready()
        if log is not None:
            # only rows the truth has passed by the lag
            assert log["t"][-1] + T0_S <= c.newest_truth_s() - live.lag_s + 1e-9
            blocks.append(log)

    _fly(col, on_batch)
    assert len(blocks) >= 4  # sent while flying, not at the end
    rest = live.rest()
    if rest is not None:
        blocks.append(rest)
    assert live.rest() is None  # nothing twice
    whole = col.to_flightlog(T0_S, DURATION_S, RATE_HZ, 50.0)
    assert sum(b.n for b in blocks) == whole.n == live.rows == 201
    for name in whole.data:
        got = np.concatenate([b.data[name][: b.n] for b in blocks])
        np.testing.assert_allclose(got, whole.data[name][: whole.n], rtol=0, atol=1e-12,
                                   err_msg=name)
    with pytest.raises(ValueError):
        LiveResampler(col, float("inf"), DURATION_S)


def test_rrd_file_has_the_blocks_before_the_flight_ends_and_all_after(tmp_path: Path) -> None:
    col = TelemetryCollector()
    live = LiveResampler(col, T0_S, DURATION_S, RATE_HZ, 50.0, block_rows=100)
    path = tmp_path / "flight.rrd"
    rec = RerunRecorder(path, sync_blocks=2)
    during: list[int] = []

    def on_batch(c: TelemetryCollector, t0_s: float) -> None:
        log = live.ready()
        if log is not None:
            rec.append_log(log)
        if rec.synced_blocks >= 2 and not during:  # the file, read while the flight goes on
            rows, _ = _rows(path, open_file=True)
            during.append(rows[SERIES[0].path])

    _fly(col, on_batch)
    assert during and during[0] > 0  # rows in the file before the end of the flight
    rest = live.rest()
    if rest is not None:
        rec.append_log(rest)
    rec.log_event(1.0, "landed", "INFO")
    rec.close()
    whole = col.to_flightlog(T0_S, DURATION_S, RATE_HZ, 50.0)
    rows, scalars = _rows(path)
    assert all(rows[s.path] == whole.n for s in SERIES)
    assert rows[VEHICLE] == whole.n and rows[EVENTS] == 1
    np.testing.assert_array_equal(scalars["/controls/u1"], whole["u"][:, 0])
    np.testing.assert_array_equal(scalars["/position/z/true"], whole["p_true_ned"][:, 2])
    np.testing.assert_allclose(scalars["/angles/psi/true"], whole["ypr_true"][:, 0], atol=1e-12)
    # the file written after the flight holds the same rows
    ref_rows, ref = _rows(write_rrd(whole, tmp_path / "after.rrd", events=[(1.0, "x", "INFO")]))
    assert ref_rows == rows
    np.testing.assert_allclose(ref["/wind/r/true"], scalars["/wind/r/true"], atol=1e-12)


def test_rrd_while_flying_waits_for_t0_and_closes_once(tmp_path: Path) -> None:
    spec = FlightSpec(duration_s=DURATION_S, control_rate_hz=RATE_HZ, log_rate_hz=50.0)
    rrd = RrdWhileFlying(tmp_path / "flight.rrd", spec)
    col = TelemetryCollector()
    col.add_batch(_batch(0, 25))
    rrd(col, float("inf"))  # t0 not set yet: nothing
    assert rrd.resampler is None
    _fly(col, rrd)
    assert rrd.resampler is not None
    assert rrd.close([(0.5, "armed", "INFO"), (float("nan"), "never", "INFO")]) == rrd.path
    rrd.close()
    rows, _ = _rows(rrd.path)
    assert rows[SERIES[0].path] == col.to_flightlog(T0_S, DURATION_S, RATE_HZ, 50.0).n
    assert rows[EVENTS] == 1


def test_segment_strips_are_the_array_rerun_builds_from_the_segments() -> None:
    """The paths' strips (``segment_strips``: offsets every second point) are exactly what
    Rerun's own conversion of the same (k, 2, 3) segments gives, its type included."""
    import rerun as rr

    from gcs.rerun_log import segment_strips

    seg = np.random.default_rng(3).normal(size=(37, 2, 3))
    want = rr.components.LineStrip3DBatch(seg).as_arrow_array()
    got = segment_strips(seg)
    assert got.type == want.type
    assert got.equals(want)
    assert segment_strips(seg[:0]).equals(rr.components.LineStrip3DBatch(seg[:0]).as_arrow_array())
