"""Rerun recordings of a flight: one ``.rrd`` per flight, on a ``sim_time`` duration timeline.

Two front ends share one entity layout (``SERIES``, ``PATHS``, ``VEHICLE``) and one sender
(``_send_block``): ``write_rrd`` sends a ``FlightLog`` a chunk of rows at a time (the file sink
writes each as it goes), ``RerunRecorder`` takes telemetry sample by sample or in blocks, or a
flight's resampled log a block at a time while it flies (``append_log``: ``gcs fly`` and
``gcs demo`` write their ``.rrd`` so, ``gcs.lab.outputs.RrdWhileFlying``), and sends it in
blocks. Every block is columnar (``send_columns``), so a 60 s flight at 100 Hz is a
few dozen calls, not thousands of ``rr.log``.

Entity layout (frames NED/FRD, SI units, as in ``gcs.flightlog.CHANNELS``)::

    /world                      ViewCoordinates FRD (x forward = north, y right = east, z down)
    /world/vehicle              Transform3D: p_true_ned, quaternion from ypr_true (body FRD -> NED)
    /world/vehicle/body         static Boxes3D;  /world/vehicle/axes  static Arrows3D (FRD axes)
    /world/path/{true,observer,setpoint}   LineStrips3D, one 2-point segment per sample
    /angles/{psi,theta,phi}/{true,desired}          Scalars, rad
    /position/{x,y,z}/{true,desired,observed}       Scalars, m (NED)
    /controls/{u1,u2,u3,u4}                         Scalars, paper inputs (N, N, N, N m)
    /rotors/{0,1,2,3}                               Scalars, normalized commands
    /wind/{p,q,r}/{estimate,true}                   Scalars, disturbance moment FRD, N m
    /observer_error/{x,y}                           Scalars, p_obs - p_true, m
    /estimate_error/{x,y,z}/{error,sigma3_upper,sigma3_lower}  Scalars, p_nav - p_true, +-3 sigma
    /events                                         TextLog (text, level)

The paths are drawn as one short segment per sample; the blueprint's 3D view shows everything
from the start up to the time cursor, so the trail grows as the cursor moves (Rerun's
documented way of drawing trails).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from gcs.comparison import series
from gcs.flightlog import CHANNELS, FlightLog
from protocols.kinematics import quat_wxyz_from_ypr_rows
from protocols.types import F64Array

TIMELINE = "sim_time"

# Derived channels (not in the FlightLog, from gcs.comparison.series): observer minus truth,
# estimate minus truth and its +-3 sigma, NED, m.
_OBS_ERR = "observer_error_ned"
_EST_ERR = "estimate_error_ned"
_EST_S3 = "estimate_sigma3_ned"

_RGB = ((228, 26, 28), (77, 175, 74), (55, 126, 184), (152, 78, 163))  # per axis / per index


def _shade(rgb: tuple[int, int, int], k: float) -> tuple[int, int, int]:
    """k > 0 lightens towards white, k < 0 darkens towards black."""
    if k >= 0:
        return tuple(int(c + (255 - c) * k) for c in rgb)  # type: ignore[return-value]
    return tuple(int(c * (1 + k)) for c in rgb)  # type: ignore[return-value]


@dataclass(frozen=True)
class Series:
    """One Scalars entity: ``path`` plots column ``col`` of ``channel``."""

    path: str
    channel: str
    col: int
    name: str
    color: tuple[int, int, int]
    width: float


def _build_series() -> tuple[Series, ...]:
    # role -> (shade, width): truth bold, commands lighter, beliefs darker.
    role = {"true": (0.0, 2.0), "desired": (0.45, 1.5), "observed": (-0.4, 1.5),
            "estimate": (-0.4, 1.5)}
    out: list[Series] = []

    def group(root: str, axes: Sequence[str], roles: Mapping[str, str], label: str) -> None:
        for i, ax in enumerate(axes):
            for r, channel in roles.items():
                k, w = role[r]
                out.append(Series(f"/{root}/{ax}/{r}", channel, i, f"{label}{ax} {r}",
                                  _shade(_RGB[i], k), w))

    group("angles", ("psi", "theta", "phi"), {"true": "ypr_true", "desired": "ypr_desired"}, "")
    group("position", ("x", "y", "z"),
          {"true": "p_true_ned", "desired": "ref_p_ned", "observed": "p_obs_ned",
           "estimate": "p_nav_ned"}, "")
    for i in range(4):
        out.append(Series(f"/controls/u{i + 1}", "u", i, f"u{i + 1}", _RGB[i], 2.0))
    for i in range(4):
        out.append(Series(f"/rotors/{i}", "rotor_cmd", i, f"rotor {i}", _RGB[i], 2.0))
    group("wind", ("p", "q", "r"), {"estimate": "wind_est_frd", "true": "wind_true_frd"},
          "wind ")
    for i, ax in enumerate(("x", "y")):
        out.append(Series(f"/observer_error/{ax}", _OBS_ERR, i, f"observer error {ax}",
                          _RGB[i], 2.0))
    for i, ax in enumerate(("x", "y", "z")):
        out.append(Series(f"/estimate_error/{ax}/error", _EST_ERR, i, f"estimate error {ax}",
                          _RGB[i], 2.0))
        for name in ("upper", "lower"):
            out.append(Series(f"/estimate_error/{ax}/sigma3_{name}", f"{_EST_S3}_{name}", i,
                              f"{ax} 3 sigma {name}", _shade(_RGB[i], 0.45), 1.0))
    return tuple(out)


SERIES: tuple[Series, ...] = _build_series()
# path entity -> (channel, colour)
PATHS: dict[str, tuple[str, tuple[int, int, int]]] = {
    "/world/path/true": ("p_true_ned", (40, 110, 220)),
    "/world/path/observer": ("p_obs_ned", (60, 170, 60)),
    "/world/path/estimate": ("p_nav_ned", (150, 60, 170)),
    "/world/path/setpoint": ("ref_p_ned", (240, 140, 30)),
}
VEHICLE = "/world/vehicle"
EVENTS = "/events"
ENTITY_PATHS: tuple[str, ...] = (
    "/world", VEHICLE, f"{VEHICLE}/body", f"{VEHICLE}/axes", *PATHS, *(s.path for s in SERIES),
    EVENTS,
)
_EVENT_LEVELS = {"TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL"}

_BODY_HALF_SIZE_M = (0.25, 0.25, 0.04)
_AXIS_LENGTH_M = 0.5


def blueprint() -> rrb.Blueprint:
    """Default layout: 3D world and events on the left, time-series panels on the right."""
    trail = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/world", name="World (NED, m)", time_ranges=trail),
                rrb.TextLogView(origin=EVENTS, name="Events"),
                row_shares=[3, 1],
            ),
            rrb.Grid(
                rrb.TimeSeriesView(origin="/angles", name="Angles (rad)"),
                rrb.TimeSeriesView(origin="/position", name="Position NED (m)"),
                rrb.TimeSeriesView(origin="/controls", name="Controls u1..u3 (N), u4 (N m)"),
                rrb.TimeSeriesView(origin="/rotors", name="Rotor commands (normalized)"),
                rrb.TimeSeriesView(origin="/wind", name="Wind moment FRD (N m)"),
                rrb.TimeSeriesView(origin="/observer_error", name="Observer error (m)"),
                rrb.TimeSeriesView(origin="/estimate_error", name="Estimate error, 3 sigma (m)"),
                grid_columns=2,
            ),
            column_shares=[1, 1],
        ),
        collapse_panels=True,
    )


def _send_static(rec: rr.RecordingStream) -> None:
    rec.log("/world", rr.ViewCoordinates.FRD, static=True)  # NED: x north, y east, z down
    rec.log(f"{VEHICLE}/body", rr.Boxes3D(half_sizes=[_BODY_HALF_SIZE_M],
                                          colors=[(200, 200, 200)]), static=True)
    L = _AXIS_LENGTH_M
    rec.log(f"{VEHICLE}/axes", rr.Arrows3D(vectors=[[L, 0, 0], [0, L, 0], [0, 0, L]],
                                           colors=_RGB[:3], labels=["F", "R", "D"]),
            static=True)
    for path, (_, color) in PATHS.items():
        rec.log(path, rr.LineStrips3D.from_fields(colors=[color],
                                                  radii=rr.Radius.ui_points(1.5)), static=True)
    for s in SERIES:
        rec.log(s.path, rr.SeriesLines(names=s.name, colors=s.color, widths=s.width),
                static=True)


def _send_block(rec: rr.RecordingStream, t: F64Array, data: Mapping[str, F64Array],
                last_points: dict[str, F64Array]) -> None:
    """Send rows ``t`` (s) of ``data`` (channel -> (k, width) array). ``last_points`` carries
    each path's previous point across blocks (updated in place) so segments join up."""
    k = len(t)
    if k == 0:
        return
    idx = [rr.TimeColumn(TIMELINE, duration=t)]
    cols = dict(data)
    nan3 = np.full((k, 3), np.nan)
    for name in ("p_nav_ned", "v_nav_ned", "p_nav_var_ned"):
        cols.setdefault(name, nan3)
    cmp = series(t, data["p_true_ned"], data["v_true_ned"], data["ref_p_ned"],
                 data["p_obs_ned"], data.get("p_nav_ned", nan3), None,
                 data.get("p_nav_var_ned", nan3))
    cols[_OBS_ERR] = cmp["observer_error"]
    cols[_EST_ERR] = cmp["estimate_error"]
    cols[f"{_EST_S3}_upper"] = cmp["estimate_sigma3"]
    cols[f"{_EST_S3}_lower"] = -cmp["estimate_sigma3"]
    for s in SERIES:
        rec.send_columns(s.path, indexes=idx,
                         columns=rr.Scalars.columns(scalars=cols[s.channel][:, s.col]))
    for path, (channel, _) in PATHS.items():
        p = cols[channel]
        prev = np.vstack([last_points.get(path, p[0])[None, :], p[:-1]])
        segments = np.stack([prev, p], axis=1)  # (k, 2, 3): one segment per row
        rec.send_columns(path, indexes=idx,
                         columns=rr.LineStrips3D.columns(strips=segment_strips(segments))
                         .partition(np.ones(k, dtype=np.int32)))
        last_points[path] = p[-1].copy()
    q_wxyz = quat_wxyz_from_ypr_rows(np.ascontiguousarray(data["ypr_true"]))
    q_xyzw = np.roll(q_wxyz, -1, axis=1)  # Rerun quaternions are x, y, z, w
    rec.send_columns(VEHICLE, indexes=idx,
                     columns=rr.Transform3D.columns(translation=data["p_true_ned"],
                                                    quaternion=q_xyzw))


def segment_strips(segments: F64Array) -> Any:
    """Segments (k, 2, 3) as the Arrow array of k two-point ``LineStrip3D`` strips: the array
    Rerun's own conversion builds from the same numpy array (its ``LineStrip3DExt`` walks the
    strips in Python to find the offsets, ~1 us a row; here they are every second point)."""
    strip = rr.components.LineStrip3DBatch._ARROW_DATATYPE  # list of Vec3D (3 float32)
    points = pa.FixedSizeListArray.from_arrays(
        np.ascontiguousarray(segments, dtype=np.float32).reshape(-1), type=strip.value_type)
    return pa.ListArray.from_arrays(np.arange(0, 2 * len(segments) + 1, 2, dtype=np.int32),
                                    points, type=strip)


def _send_events(rec: rr.RecordingStream, events: Sequence[tuple[float, str, str]]) -> None:
    if not events:
        return
    t = [float(e[0]) for e in events]
    levels = []
    for _, text, level in events:
        lv = str(level).upper()
        if lv not in _EVENT_LEVELS:
            raise ValueError(f"event {text!r}: level {level!r} is not one of "
                             f"{sorted(_EVENT_LEVELS)}")
        levels.append(lv)
    rec.send_columns(EVENTS, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                     columns=rr.TextLog.columns(text=[str(e[1]) for e in events], level=levels))


def _open_stream(*, path: str | Path | None, spawn: bool, connect_url: str | None,
                 recording_name: str, application_id: str) -> tuple[rr.RecordingStream,
                                                                     Path | None]:
    """A recording with its sinks (file and/or viewer), blueprint and static entities sent."""
    out = None
    sinks: list[Any] = []
    if path is not None:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(out)))
    if spawn and connect_url is None:
        rr.spawn(connect=False)
        connect_url = "rerun+http://127.0.0.1:9876/proxy"  # rr.spawn's default port
    if connect_url is not None:
        sinks.append(rr.GrpcSink(connect_url))
    if not sinks:
        raise ValueError("nowhere to record: give a path, spawn=True or connect_url")
    rec = rr.RecordingStream(application_id)
    rec.send_recording_name(recording_name)
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    _send_static(rec)
    return rec, out


def _close_stream(rec: rr.RecordingStream) -> None:
    rec.flush()
    rec.disconnect()  # closes the file (writes its footer) and any viewer connection


def _chunk_arrays(chunk: Mapping[str, F64Array]) -> dict[str, F64Array]:
    """(k, width) array per channel of a chunk of a log (``FlightLog.chunks``), copied out of
    the log (the SDK may keep what it is sent); channels the log lacks are NaN."""
    k = len(chunk["t"])
    return {name: (np.array(chunk[name], dtype=np.float64).reshape(k, w) if name in chunk
                   else np.full((k, w), np.nan))
            for name, (w, _) in CHANNELS.items()}


def write_rrd(log: FlightLog, path: str | Path, *,
              events: Sequence[tuple[float, str, str]] = (), recording_name: str = "flight",
              application_id: str = "eulerfl") -> Path:
    """Save ``log`` as one Rerun recording at ``path`` (parents created); returns the path.

    ``events`` are ``(t_s, text, level)`` with level one of TRACE DEBUG INFO WARN ERROR
    CRITICAL (case-insensitive). Raises ValueError for a log with no rows.
    """
    if log.n == 0:
        raise ValueError("write_rrd: the flight log has no rows")
    rec, out = _open_stream(path=path, spawn=False, connect_url=None,
                            recording_name=recording_name, application_id=application_id)
    last_points: dict[str, F64Array] = {}
    try:
        for chunk in log.chunks():  # a chunk of rows at a time: memory bounded by the chunk
            data = _chunk_arrays(chunk)
            _send_block(rec, data["t"][:, 0], data, last_points)
            rec.flush()
        _send_events(rec, events)
    finally:
        _close_stream(rec)
    assert out is not None
    return out


class RerunRecorder:
    """Incremental recording for live flights: ``append`` one telemetry sample at a time,
    ``append_block`` rows at once, ``append_log`` a block of a resampled log
    (``gcs.telemetry_log.LiveResampler``: the flight's ``.rrd`` written while it flies).

    Rows are buffered and sent as columns every ``flush_rows`` samples, on ``flush()`` and at
    ``close()``; every ``sync_blocks`` blocks sent, the recording waits until its sinks have
    them (the file then holds every block but the last few). ``path`` saves an ``.rrd``;
    ``spawn`` starts a viewer and streams to it; ``connect_url``
    (``rerun+http://host:port/proxy``) streams to a running viewer. Any combination works; at
    least one is needed. Usable as a context manager.
    """

    def __init__(self, path: str | Path | None = None, spawn: bool = False,
                 connect_url: str | None = None, *, recording_name: str = "flight",
                 application_id: str = "eulerfl", flush_rows: int = 50,
                 sync_blocks: int = 4) -> None:
        if flush_rows < 1:
            raise ValueError("flush_rows must be >= 1")
        if sync_blocks < 1:
            raise ValueError("sync_blocks must be >= 1")
        self._rec, self.path = _open_stream(path=path, spawn=spawn, connect_url=connect_url,
                                            recording_name=recording_name,
                                            application_id=application_id)
        self._cap = flush_rows
        self._buf = {k: np.full((flush_rows, w), np.nan) for k, (w, _) in CHANNELS.items()}
        self._k = 0
        self._last_points: dict[str, F64Array] = {}
        self._closed = False
        self._sync_blocks = sync_blocks
        self.rows = 0  # samples appended so far
        self.blocks = 0  # blocks sent
        self.synced_blocks = 0  # blocks the sinks had when the recording last waited for them

    def append(self, sample: Mapping[str, npt.ArrayLike]) -> None:
        """One sample: ``sample["t"]`` (s) plus any channels of ``CHANNELS``; absent ones NaN."""
        if self._closed:
            raise RuntimeError("RerunRecorder is closed")
        if "t" not in sample:
            raise ValueError("sample needs 't'")
        rows = {}
        for name, value in sample.items():  # validate all before writing any
            if name not in self._buf:
                raise KeyError(f"unknown channel {name!r}")
            row = np.asarray(value, dtype=np.float64).reshape(-1)
            width = self._buf[name].shape[1]
            if row.shape[0] != width:
                raise ValueError(f"channel {name!r}: expected {width} values, got {row.shape[0]}")
            rows[name] = row
        k = self._k
        for name, row in rows.items():
            self._buf[name][k] = row
        self._k = k + 1
        self.rows += 1
        if self._k == self._cap:
            self.flush()

    def append_block(self, block: Mapping[str, npt.ArrayLike]) -> None:
        """Rows at once: ``block["t"]`` (k,) s plus any channels of ``CHANNELS`` as (k, width)
        arrays; absent ones NaN. Sent with what is buffered (one ``send_columns`` per entity)."""
        if self._closed:
            raise RuntimeError("RerunRecorder is closed")
        if "t" not in block:
            raise ValueError("block needs 't'")
        t = np.asarray(block["t"], dtype=np.float64).reshape(-1)
        k = len(t)
        data = {}
        for name, (w, _) in CHANNELS.items():
            if name == "t":
                data[name] = t[:, None].copy()
            elif name in block:
                arr = np.asarray(block[name], dtype=np.float64)
                if arr.shape != (k, w):
                    raise ValueError(f"channel {name!r}: expected shape {(k, w)}, "
                                     f"got {arr.shape}")
                data[name] = arr.copy()
            else:
                data[name] = np.full((k, w), np.nan)
        unknown = set(block) - set(CHANNELS)
        if unknown:
            raise KeyError(f"unknown channels {sorted(unknown)}")
        self.flush()
        self.rows += k
        self._send(t, data)

    def append_log(self, log: FlightLog) -> None:
        """Every row of ``log`` (a block of a resampled flight), as ``write_rrd`` sends it."""
        if self._closed:
            raise RuntimeError("RerunRecorder is closed")
        self.flush()
        for chunk in log.chunks():
            data = _chunk_arrays(chunk)
            self.rows += len(data["t"])
            self._send(data["t"][:, 0], data)

    def _send(self, t: F64Array, data: Mapping[str, F64Array]) -> None:
        _send_block(self._rec, t, data, self._last_points)
        self.blocks += 1
        if self.blocks - self.synced_blocks >= self._sync_blocks:
            self._rec.flush()  # (blocks until the sinks have what was sent)
            self.synced_blocks = self.blocks

    def log_event(self, t: float, text: str, level: str = "INFO") -> None:
        """An event at sim time ``t`` (s), sent at once (events are rare)."""
        if self._closed:
            raise RuntimeError("RerunRecorder is closed")
        _send_events(self._rec, [(t, text, level)])

    def flush(self) -> None:
        """Send the buffered rows."""
        k = self._k
        if k:
            # Copies: the SDK may keep zero-copy views of what it is sent, and the buffer is reused.
            block = {name: arr[:k].copy() for name, arr in self._buf.items()}
            for arr in self._buf.values():
                arr.fill(np.nan)
            self._k = 0
            self._send(block["t"][:, 0], block)

    def close(self) -> None:
        """Flush, then close the file / viewer connection. Safe to call twice."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            _close_stream(self._rec)

    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
