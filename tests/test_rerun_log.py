"""Rerun recording of a flight: written, then read back with Rerun's own reader."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from gcs.flightlog import CHANNELS, FlightLog
from gcs.rerun_log import (
    ENTITY_PATHS,
    EVENTS,
    PATHS,
    SERIES,
    TIMELINE,
    VEHICLE,
    RerunRecorder,
    write_rrd,
)

N = 300
T0 = 1.5
DT = 0.01
EVENT_LIST = [(T0, "armed", "INFO"), (T0 + 1.0, "offboard", "info"), (T0 + 2.9, "landed", "WARN")]


def _synthetic_log(n: int = N) -> FlightLog:
    """Every channel a distinct known ramp; row 0 is a pure 90 deg yaw."""
    log = FlightLog.allocate(n)
    log.n = n
    k = np.arange(n, dtype=np.float64)
    for c, (name, (w, _)) in enumerate(CHANNELS.items()):
        log.data[name][:] = (c + 1) * 0.01 * k[:, None] + np.arange(w)[None, :]
    log.data["t"][:, 0] = T0 + DT * k
    log.data["ypr_true"][:] = 0.002 * k[:, None] * np.array([1.0, 0.5, -0.3])
    log.data["ypr_true"][0] = [math.pi / 2, 0.0, 0.0]
    return log


class _Readback:
    """Temporal rows, times and values per (entity, component), from RrdReader(path).store()."""

    def __init__(self, path: Path) -> None:
        self.reader = RrdReader(path)
        self.store = self.reader.store()
        self.rows: dict[str, int] = defaultdict(int)
        # (entity, component) -> one list of instances per row, as Arrow's to_pylist gives
        self.static: dict[tuple[str, str], list[Any]] = {}
        parts: dict[tuple[str, str], list[tuple[np.ndarray, list[Any]]]] = defaultdict(list)
        for chunk in self.store.stream():
            rb = chunk.to_record_batch()
            comps = [c for c in rb.schema.names if ":" in c]
            if chunk.is_static:
                for c in comps:
                    self.static[(chunk.entity_path, c)] = rb.column(c).to_pylist()
                continue
            assert TIMELINE in chunk.timeline_names
            self.rows[chunk.entity_path] += chunk.num_rows
            t_ns = rb.column(TIMELINE).cast(pa.int64()).to_numpy()
            for c in comps:
                parts[(chunk.entity_path, c)].append((t_ns, rb.column(c).to_pylist()))
        self.t_ns: dict[tuple[str, str], np.ndarray] = {}
        self.values: dict[tuple[str, str], list[Any]] = {}
        for key, ps in parts.items():
            t = np.concatenate([p[0] for p in ps])
            vals = [v for p in ps for v in p[1]]
            order = np.argsort(t, kind="stable")
            self.t_ns[key] = t[order]
            self.values[key] = [vals[i] for i in order]

    def scalars(self, path: str) -> np.ndarray:
        return np.array([v[0] for v in self.values[(path, "Scalars:scalars")]])


def _check_recording(rb: _Readback, log: FlightLog, n_events: int) -> None:
    t = log["t"]
    # every entity is in the store; summary() and schema() agree with the chunk stream
    summary = rb.store.summary()
    schema_paths = set(rb.store.schema().entity_paths())
    for path in ENTITY_PATHS:
        assert f"{path} " in summary, path
        assert path in schema_paths, path
    # row counts
    for s in SERIES:
        assert rb.rows[s.path] == N, s.path
    for path in PATHS:
        assert rb.rows[path] == N, path
    assert rb.rows[VEHICLE] == N
    assert rb.rows[EVENTS] == n_events
    # time range, on the duration timeline, in ns
    t_ns = rb.t_ns[("/angles/psi/true", "Scalars:scalars")]
    assert len(t_ns) == N
    assert t_ns[0] == round(t[0] * 1e9)
    assert t_ns[-1] == round(t[-1] * 1e9)
    # values round-trip
    assert rb.scalars("/angles/psi/true")[-1] == log["ypr_true"][-1, 0]
    np.testing.assert_array_equal(rb.scalars("/position/z/observed"), log["p_obs_ned"][:, 2])
    np.testing.assert_array_equal(rb.scalars("/controls/u4"), log["u"][:, 3])
    np.testing.assert_array_equal(rb.scalars("/rotors/2"), log["rotor_cmd"][:, 2])
    np.testing.assert_array_equal(rb.scalars("/wind/r/true"), log["wind_true_frd"][:, 2])
    np.testing.assert_allclose(rb.scalars("/observer_error/y"),
                               log["p_obs_ned"][:, 1] - log["p_true_ned"][:, 1], atol=1e-12)
    # pose: row 0 is a 90 deg yaw -> xyzw (0, 0, sin 45, cos 45); Rerun stores xyzw
    quats = np.array([v[0] for v in rb.values[(VEHICLE, "Transform3D:quaternion")]])
    h = math.sqrt(0.5)
    np.testing.assert_allclose(quats[0], [0.0, 0.0, h, h], atol=1e-6)
    trans = np.array([v[0] for v in rb.values[(VEHICLE, "Transform3D:translation")]])
    np.testing.assert_allclose(trans[-1], log["p_true_ned"][-1], rtol=1e-6)
    # path: row i is the segment p[i-1] -> p[i] (row 0 degenerate)
    strips = rb.values[("/world/path/true", "LineStrips3D:strips")]
    p = log["p_true_ned"]
    for i in (0, 1, 37, N - 1):
        seg = np.array(strips[i][0])
        np.testing.assert_allclose(seg, [p[max(i - 1, 0)], p[i]], rtol=1e-6)


def _check_static_and_meta(rb: _Readback, name: str, app: str) -> None:
    assert rb.static[("/angles/psi/true", "SeriesLines:names")] == [["psi true"]]
    # FRD = (Forward, Right, Down) = ViewDir codes (5, 3, 2): x north, y east, z down
    assert rb.static[("/world", "ViewCoordinates:xyz")] == [[[5, 3, 2]]]
    assert rb.static[("/__properties", "RecordingInfo:name")] == [[name]]
    (entry,) = rb.reader.recordings()
    assert entry.application_id == app
    assert len(rb.reader.blueprints()) == 1


def test_write_rrd_round_trip(tmp_path: Path) -> None:
    log = _synthetic_log()
    out = write_rrd(log, tmp_path / "flight.rrd", events=EVENT_LIST, recording_name="hover-1",
                    application_id="eulerfl-test")
    assert out == tmp_path / "flight.rrd" and out.stat().st_size > 0
    rb = _Readback(out)
    _check_recording(rb, log, len(EVENT_LIST))
    _check_static_and_meta(rb, "hover-1", "eulerfl-test")
    texts = [v[0] for v in rb.values[(EVENTS, "TextLog:text")]]
    levels = [v[0] for v in rb.values[(EVENTS, "TextLog:level")]]
    assert texts == ["armed", "offboard", "landed"]
    assert levels == ["INFO", "INFO", "WARN"]
    assert rb.t_ns[(EVENTS, "TextLog:text")][-1] == round((T0 + 2.9) * 1e9)


def test_recorder_row_by_row_matches_write_rrd(tmp_path: Path) -> None:
    log = _synthetic_log()
    # 37 does not divide 300: several full flushes and a partial one at close()
    with RerunRecorder(tmp_path / "live.rrd", recording_name="live",
                       application_id="eulerfl-live", flush_rows=37) as rec:
        for i in range(N):
            rec.append({k: log.data[k][i] for k in CHANNELS})
            if i == 0:
                rec.log_event(float(log["t"][0]), "armed", "INFO")
        rec.log_event(float(log["t"][-1]), "failsafe: link lost", "ERROR")
        assert rec.rows == N
    rb = _Readback(tmp_path / "live.rrd")
    _check_recording(rb, log, 2)
    _check_static_and_meta(rb, "live", "eulerfl-live")
    ref = _Readback(write_rrd(log, tmp_path / "ref.rrd"))
    for s in SERIES:
        np.testing.assert_array_equal(rb.scalars(s.path), ref.scalars(s.path), err_msg=s.path)


def test_recorder_missing_channels_are_nan(tmp_path: Path) -> None:
    with RerunRecorder(tmp_path / "partial.rrd", flush_rows=4) as rec:
        for i in range(10):
            rec.append({"t": 0.1 * i, "p_true_ned": [i, 0.0, -1.0], "ypr_true": [0.0, 0.0, 0.0]})
    rb = _Readback(tmp_path / "partial.rrd")
    assert rb.rows["/position/x/true"] == 10
    np.testing.assert_array_equal(rb.scalars("/position/x/true"), np.arange(10.0))
    assert np.all(np.isnan(rb.scalars("/angles/psi/desired")))


def test_missing_output_directory_is_created(tmp_path: Path) -> None:
    out = write_rrd(_synthetic_log(5), tmp_path / "a" / "b" / "f.rrd")
    assert out.is_file()


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="no rows"):
        write_rrd(FlightLog.allocate(10), "/nonexistent-never-written/x.rrd")
    with pytest.raises(ValueError, match="nowhere"):
        RerunRecorder()


def test_recorder_rejects_bad_samples(tmp_path: Path) -> None:
    rec = RerunRecorder(tmp_path / "bad.rrd")
    with pytest.raises(KeyError):
        rec.append({"t": 0.0, "p_ned": [0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="expected 3"):
        rec.append({"t": 0.0, "p_true_ned": [0.0, 0.0]})
    with pytest.raises(ValueError, match="needs 't'"):
        rec.append({"u": [0.0] * 4})
    with pytest.raises(ValueError, match="level"):
        rec.log_event(0.0, "armed", "LOUD")
    rec.close()
    rec.close()
    with pytest.raises(RuntimeError):
        rec.append({"t": 1.0})


def test_write_rrd_a_chunk_at_a_time_is_the_whole_recording(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """A flight of hours goes out a chunk of rows at a time: 300 rows in chunks of 64 give
    the recording of one block, paths joined across the chunks."""
    import gcs.flightlog

    log = _synthetic_log()
    whole = _Readback(write_rrd(log, tmp_path / "whole.rrd", events=EVENT_LIST))
    monkeypatch.setattr(gcs.flightlog, "CHUNK_ROWS", 64)
    rb = _Readback(write_rrd(log, tmp_path / "chunks.rrd", events=EVENT_LIST))
    _check_recording(rb, log, len(EVENT_LIST))
    for s in SERIES:
        np.testing.assert_array_equal(rb.scalars(s.path), whole.scalars(s.path), err_msg=s.path)


def test_recorder_blocks_match_write_rrd(tmp_path: Path) -> None:
    log = _synthetic_log()
    with RerunRecorder(tmp_path / "blocks.rrd", recording_name="live",
                       application_id="eulerfl-live") as rec:
        for a in range(0, N, 70):
            rec.append_block({k: (log.data[k][a:a + 70, 0] if k == "t" else log.data[k][a:a + 70])
                              for k in CHANNELS})
        rec.log_event(float(log["t"][-1]), "landed", "INFO")
        assert rec.rows == N
    rb = _Readback(tmp_path / "blocks.rrd")
    _check_recording(rb, log, 1)


def test_row_kernels_are_the_one_row_formulas() -> None:
    """The truth's angles at the end of a flight and the recording's quaternions come from the
    kinematics' own formulas, compiled over the rows."""
    from protocols.kinematics import (
        quat_wxyz_from_ypr,
        quat_wxyz_from_ypr_rows,
        ypr_from_quat_wxyz,
        ypr_from_quat_wxyz_rows,
    )

    rng = np.random.default_rng(3)
    ypr = rng.uniform(-1.4, 1.4, (50, 3))
    q = quat_wxyz_from_ypr_rows(ypr)
    assert q.shape == (50, 4)
    for i in range(50):
        np.testing.assert_array_equal(q[i], quat_wxyz_from_ypr(ypr[i]))
    back = ypr_from_quat_wxyz_rows(q)
    for i in range(50):
        np.testing.assert_array_equal(back[i], ypr_from_quat_wxyz(q[i]))
    np.testing.assert_allclose(back, ypr, atol=1e-12)
    assert ypr_from_quat_wxyz_rows(np.empty((0, 4))).shape == (0, 3)
