"""Telemetry of a two-process flight -> ``gcs.flightlog.FlightLog``. Pure: messages in, arrays out.

Streams and what they fill (frames NED/FRD, SI, as ``gcs.flightlog.CHANNELS``):

| stream (link)                        | channels                                              |
|--------------------------------------|-------------------------------------------------------|
| EULERFL_CONTROL (autopilot)          | the time base; ref_p_ned, ypr_desired, s, u, p_obs_ned |
| ODOMETRY (truth), else               | p_true_ned, v_true_ned, ypr_true (linear in sim time)  |
| HIL_STATE_QUATERNION (truth)         | (the same, quantized by the wire to ~1 cm, 1 mm)       |
| ATTITUDE (autopilot)                 | ypr_est (linear)                                       |
| WIND_MOMENT_ESTIMATE (autopilot)     | wind_est_frd (linear): the adaptive estimate           |
| WIND_MOMENT_ESTIMATE (truth, 1 Hz)   | wind_true_frd (previous sample held: piecewise const) |
| ACTUATOR_OUTPUT_STATUS (autopilot)   | rotor_cmd (previous sample held: the commands are ZOH) |
| ODOMETRY (autopilot), else           | p_nav_ned, v_nav_ned, p_nav_var_ned (linear): the     |
| LOCAL_POSITION_NED (autopilot)       | navigation estimate (no variances from this one)       |

The time base is the EULERFL_CONTROL stamps in ``[t0, t0 + duration]``, shifted to the
trajectory time ``t - t0``. Angles are unwrapped before interpolation and wrapped after. Rows of
a channel whose stream has no sample around them stay NaN (``u_achieved`` has no telemetry
stream and is NaN).

Memory: the streams arrive as columns (``add_batch``, from ``gcs.rxbatch``), are kept in time
order as they arrive, and past a chunk wait in temporary files (``RowLog``); the resampling
reads them memory-mapped a chunk of control rows at a time (``to_flightlog``), so a flight of
hours needs the memory of a chunk, not of the flight. ``LiveResampler`` resamples the same
rows the same way while the flight goes on, a block at a time (the ``.rrd`` written while
flying).
"""

from __future__ import annotations

import math
import os
import tempfile
from array import array
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import IO, Any

import numpy as np

from gcs.flightlog import CHUNK_ROWS, FlightLog
from gcs.rxbatch import (
    GENERAL,
    MSG_TABLE,
    STREAMS,
    BatchScanner,
    decode_frames,
    tlog_records_kernel,
)
from gcs.tlog import LINK_TRUTH
from protocols.dialect import eulerfl as mav
from protocols.kinematics import ypr_from_quat_wxyz_rows
from protocols.mavlink import MavCodec, MavMessage, decode_hil_state_quaternion
from protocols.types import F64Array


def _wrap(a: F64Array) -> F64Array:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


_HSQ_FIELDS = ("time_usec", "attitude_quaternion", "rollspeed", "pitchspeed", "yawspeed", "lat",
               "lon", "alt", "vx", "vy", "vz", "ind_airspeed", "true_airspeed", "xacc", "yacc",
               "zacc")


class RowLog:
    """Rows of ``width`` floats, appended as they arrive. Past ``chunk_rows`` rows in memory
    they go to an anonymous temporary file, so a flight of hours holds a bounded amount of
    RAM while it flies; ``table()`` reads them back (after the flight)."""

    def __init__(self, width: int, chunk_rows: int = 8192) -> None:
        self.width = width
        self.chunk_values = chunk_rows * width
        self._buf = array("d")
        self._file: IO[bytes] | None = None
        self._rows_on_disk = 0
        self._last: tuple[float, ...] | None = None

    def append(self, row: tuple[float, ...]) -> None:
        if len(row) != self.width:
            raise ValueError(f"a row of {len(row)} values, this log has {self.width}")
        self._buf.extend(row)
        self._last = row
        if len(self._buf) >= self.chunk_values:
            self._spill()

    def extend(self, rows: F64Array) -> None:
        """Rows (k, width) at once."""
        if rows.ndim != 2 or rows.shape[1] != self.width:
            raise ValueError(f"rows of shape {rows.shape}, this log has {self.width} columns")
        if len(rows) == 0:
            return
        self._buf.frombytes(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
        self._last = tuple(rows[-1].tolist())
        if len(self._buf) >= self.chunk_values:
            self._spill()

    def _spill(self) -> None:
        if self._file is None:
            self._file = tempfile.TemporaryFile()  # noqa: SIM115 (closed by close())
        self._buf.tofile(self._file)
        self._rows_on_disk += len(self._buf) // self.width
        self._buf = array("d")

    def __len__(self) -> int:
        return self._rows_on_disk + len(self._buf) // self.width

    def __bool__(self) -> bool:
        return self._last is not None

    def last(self) -> tuple[float, ...]:
        """The newest row (IndexError if there is none)."""
        if self._last is None:
            raise IndexError("no rows")
        return self._last

    def rows_from(self, first: int) -> F64Array:
        """Rows ``first`` to the newest, (k, width) float64."""
        mem = np.frombuffer(self._buf, dtype=np.float64).reshape(-1, self.width)
        if first >= self._rows_on_disk:
            return mem[first - self._rows_on_disk:].copy()
        assert self._file is not None
        self._file.flush()
        self._file.seek(first * self.width * 8)
        disk = np.fromfile(self._file, dtype=np.float64,
                           count=(self._rows_on_disk - first) * self.width)
        self._file.seek(0, os.SEEK_END)
        return np.concatenate([disk.reshape(-1, self.width), mem])

    def replace_last(self, row: F64Array) -> None:
        """Overwrite the newest row."""
        if self._last is None:
            raise IndexError("no rows")
        if len(self._buf):
            self._buf[-self.width:] = array("d", row.tolist())
        else:
            assert self._file is not None
            self._file.seek(-self.width * 8, os.SEEK_END)
            self._file.write(np.ascontiguousarray(row, dtype=np.float64).tobytes())
            self._file.seek(0, os.SEEK_END)
        self._last = tuple(row.tolist())

    def view(self) -> F64Array:
        """Every row, (n, width), without reading them into memory: the rows in memory go to
        the file, which is mapped read-only (a copy when there is no file yet)."""
        if self._file is None:
            return np.frombuffer(self._buf, dtype=np.float64).reshape(-1, self.width).copy()
        if len(self._buf):
            self._spill()
        self._file.flush()
        if self._rows_on_disk == 0:
            return np.empty((0, self.width))
        return np.memmap(self._file, dtype=np.float64, mode="r",
                         shape=(self._rows_on_disk, self.width))

    def table(self) -> F64Array:
        """Every row, (n, width) float64."""
        parts = []
        if self._file is not None:
            self._file.flush()
            self._file.seek(0)
            parts.append(np.fromfile(self._file, dtype=np.float64,
                                     count=self._rows_on_disk * self.width))
            self._file.seek(0, os.SEEK_END)
        parts.append(np.frombuffer(self._buf, dtype=np.float64))
        return np.concatenate(parts).reshape(-1, self.width)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


_STREAM_KEYS = frozenset((s.link, s.msg_id) for s in STREAMS)


@dataclass
class TelemetryCollector:
    """Rows of every recorded stream, appended as messages arrive (``add``); beyond a few
    thousand rows each stream's rows wait on disk (``RowLog``) until ``to_flightlog``."""

    control: RowLog = field(default_factory=lambda: RowLog(17))  # t, ref3, ypr_d3, s3, u4, obs3
    truth_wire: RowLog = field(default_factory=lambda: RowLog(19))  # HIL_STATE_QUATERNION fields
    odometry: RowLog = field(default_factory=lambda: RowLog(11))  # t, p3, v3, q_wxyz4
    attitude: RowLog = field(default_factory=lambda: RowLog(4))  # t, ypr3
    wind_est: RowLog = field(default_factory=lambda: RowLog(4))  # t, est3
    wind_true: RowLog = field(default_factory=lambda: RowLog(4))  # t, truth3
    rotors: RowLog = field(default_factory=lambda: RowLog(5))  # t, rotor commands 0..3
    setpoints: RowLog = field(default_factory=lambda: RowLog(4))  # t stamp, p3 (sent by us)
    nav: RowLog = field(default_factory=lambda: RowLog(7))  # LOCAL_POSITION_NED: t, p3, v3
    nav_odometry: RowLog = field(default_factory=lambda: RowLog(10))  # t, p3, v3, var3
    events: list[tuple[float, str, str]] = field(default_factory=list)  # sim t, text, level
    truth_time_s: float = 0.0  # of the newest HIL_STATE_QUATERNION
    out_of_order: int = 0  # rows older than their stream's newest, dropped (``add_batch``)

    def add(self, msg: MavMessage, link: int, t_s: float | None = None) -> None:
        """One message: a recorded stream's (``gcs.rxbatch.STREAMS``) decoded by the batch
        decoder and appended (``add_batch``); a STATUSTEXT as an event at sim time ``t_s``
        (default: the newest truth time for the simulator's, the newest control stamp for the
        autopilot's)."""
        mid = msg.get_msgId()
        if (link, mid) in _STREAM_KEYS:
            self.add_batch(decode_frames(bytes(msg.get_msgbuf()), link))
        elif mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED and link != LINK_TRUTH:
            # (the client reads it too: a general message, not a batch stream; ~10 Hz)
            self.nav.append((msg.time_boot_ms * 1e-3, msg.x, msg.y, msg.z, msg.vx, msg.vy,
                             msg.vz))
        elif mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
            if link == LINK_TRUTH:
                t = self.truth_time_s if t_s is None else t_s
                self.events.append((t, "sim: " + _text(msg.text), _level(msg.severity)))
            else:
                if t_s is None:
                    t_s = self.control.last()[0] if self.control else 0.0
                self.events.append((t_s, "autopilot: " + _text(msg.text),
                                    _level(msg.severity)))

    def add_batch(self, streams: dict[str, F64Array]) -> None:
        """Rows of the recorded streams (name -> (k, width) in the columns of
        ``gcs.rxbatch.STREAMS``, as ``BatchScanner.streams`` gives them), appended to the
        stream's ``RowLog``. Truth rows stay raw wire values here and become SI after the
        flight (``_truth_si``)."""
        for name, rows in streams.items():
            if name == "setpoints":
                # hold points (velocity ignored: gcs.client.HOLD_TYPE_MASK) are not the
                # trajectory; the last column is the type mask
                mask = rows[:, 4].astype(np.int64)
                rows = rows[(mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE) == 0, :4]
            log: RowLog = getattr(self, name)
            if len(rows) == 0:  # (hold points only)
                continue
            rows = self._in_time_order(log, rows)
            if len(rows) == 0:
                continue
            log.extend(rows)
            if name == "truth_wire":
                self.truth_time_s = float(rows[-1, 0]) * 1e-6

    def _in_time_order(self, log: RowLog, rows: F64Array) -> F64Array:
        """``rows`` to append to ``log`` so that its stamps (column 0) strictly increase: of a
        repeated stamp (a resent frame) the newest row is kept (replacing ``log``'s newest row
        when it has that stamp); a row older than a stamp already taken is dropped and counted
        in ``out_of_order``."""
        t = rows[:, 0]
        prev = log.last()[0] if log else -math.inf
        if t[0] > prev and (len(t) == 1 or bool((t[1:] > t[:-1]).all())):
            return rows  # the usual case: already in order
        seen = np.maximum.accumulate(np.concatenate(([prev], t)))[:-1]
        late = t < seen
        if np.any(late):
            self.out_of_order += int(np.count_nonzero(late))
            rows, t = rows[~late], t[~late]
        if len(rows) == 0:
            return rows
        keep = np.ones(len(rows), dtype=bool)
        keep[:-1] = t[1:] != t[:-1]
        rows = rows[keep]
        if rows[0, 0] == prev:
            log.replace_last(rows[0])
            rows = rows[1:]
        return rows

    def close(self) -> None:
        """Drop the rows' temporary files."""
        for rows in (self.control, self.truth_wire, self.odometry, self.attitude,
                     self.wind_est, self.wind_true, self.rotors, self.setpoints, self.nav,
                     self.nav_odometry):
            rows.close()

    def flight_window(self) -> tuple[float, float] | None:
        """(t0, duration) from the setpoints we sent: first and last stamp (None if none)."""
        if not self.setpoints:
            return None
        stamps = self.setpoints.table()[:, 0]
        t0 = float(stamps.min())
        return t0, float(stamps.max()) - t0

    def to_flightlog(self, t0_s: float, duration_s: float, control_rate_hz: float | None = None,
                     log_rate_hz: float | None = None,
                     directory: str | Path | None = None) -> FlightLog:
        """Resample onto the EULERFL_CONTROL stamps in [t0, t0 + duration], time t - t0.

        With both rates, keep only the control ticks ``gcs.lab.reproduce.run_inprocess`` logs: every
        ``round(control / log)``-th tick from t0, and the last one (the ground station records
        EULERFL_CONTROL on every tick, so the kept stamps do not depend on stream phases).

        A chunk of ``CHUNK_ROWS`` control rows at a time, each stream read (memory-mapped)
        around the chunk's times only: memory bounded by the chunk, not the flight. With
        ``directory``, the log's channels are memory-mapped ``.npy`` files there."""
        ctl = self.control.view()
        tol = 1e-6
        t_ctl = ctl[:, 0]
        lo = int(np.searchsorted(t_ctl, t0_s - tol, side="left"))
        hi = int(np.searchsorted(t_ctl, t0_s + duration_s + tol, side="right"))
        decim = None
        if control_rate_hz is not None and log_rate_hz is not None:
            decim = _log_ticks(duration_s, control_rate_hz, log_rate_hz)
        spans = [(a, min(hi, a + CHUNK_ROWS)) for a in range(lo, hi, CHUNK_ROWS)]
        keep = [self._kept(t_ctl[a:b], t0_s, control_rate_hz, decim) for a, b in spans]
        n = sum(int(np.count_nonzero(k)) for k in keep)
        if n == 0:
            raise ValueError("no EULERFL_CONTROL telemetry in the flight window "
                             f"[{t0_s:.3f}, {t0_s + duration_s:.3f}] s: is the autopilot "
                             "streaming it?")
        log = FlightLog.allocate(n, directory)
        streams = self._stream_views()
        row = 0
        for (a, b), k in zip(spans, keep, strict=True):
            part = np.asarray(ctl[a:b][k])
            if len(part):
                self._fill(log, row, part, t0_s, streams)
                row += len(part)
        log.n = n
        return log

    def _stream_views(self) -> dict[str, F64Array]:
        """Every stream ``_fill`` reads, as ``RowLog.view`` gives it (memory-mapped)."""
        return {"truth": self._truth_view(), "attitude": self.attitude.view(),
                "wind_est": self.wind_est.view(), "wind_true": self.wind_true.view(),
                "rotors": self.rotors.view(),
                "nav": self.nav_odometry.view() if self.nav_odometry else self.nav.view()}

    def newest_truth_s(self) -> float:
        """Sim time of the newest truth row (-inf: none yet)."""
        if self.odometry:
            return self.odometry.last()[0]
        if self.truth_wire:
            return self.truth_wire.last()[0] * 1e-6
        return -math.inf

    @staticmethod
    def _kept(t: F64Array, t0_s: float, control_rate_hz: float | None,
              decim: tuple[int, int] | None) -> np.ndarray:
        """Which control stamps ``t`` (in the window) the log keeps."""
        if decim is None or control_rate_hz is None:
            return np.ones(len(t), dtype=bool)
        every, n_last = decim
        x = (np.asarray(t) - t0_s) * control_rate_hz
        k = np.rint(x).astype(np.int64)
        return (np.abs(x - k) < 1e-3) & ((k % every == 0) | (k == n_last))

    def _fill(self, log: FlightLog, row: int, ctl: F64Array, t0_s: float,
              streams: dict[str, F64Array]) -> None:
        """Rows ``row, row + 1, ...`` of ``log`` from control rows ``ctl`` and the streams
        around their times. Every stream on the time axis t - t0, exact (stamps are integer
        us or ms): the same flight flown from another t0 resamples to the same numbers."""
        d = log.data
        r = slice(row, row + len(ctl))
        t = _rel(ctl[:, 0], t0_s)
        d["t"][r, 0] = t
        d["ref_p_ned"][r] = ctl[:, 1:4]
        d["ypr_desired"][r] = ctl[:, 4:7]
        d["s"][r] = ctl[:, 7:10]
        d["u"][r] = ctl[:, 10:14]
        d["p_obs_ned"][r] = ctl[:, 14:17]
        t_lo, t_hi = float(ctl[0, 0]), float(ctl[-1, 0])
        # ODOMETRY carries the truth as floats; HIL_STATE_QUATERNION's degE7/mm/cm/s quantize
        # position to ~1 cm, which swamps the paper's sub-millimetre tracking errors.
        scale = 1.0 if self.odometry else 1e6  # HIL_STATE_QUATERNION rows keep time in us
        truth = self._truth_si(_around(streams["truth"], t_lo * scale, t_hi * scale,
                                       _AROUND_S * scale))
        tt = _rel(truth[:, 0], t0_s)
        d["p_true_ned"][r] = interp_linear(t, tt, truth[:, 1:4])
        d["v_true_ned"][r] = interp_linear(t, tt, truth[:, 4:7])
        d["ypr_true"][r] = interp_angles(t, tt, truth[:, 7:10])
        att = _around(streams["attitude"], t_lo, t_hi)
        d["ypr_est"][r] = interp_angles(t, _rel(att[:, 0], t0_s), att[:, 1:4])
        west = _around(streams["wind_est"], t_lo, t_hi)
        d["wind_est_frd"][r] = interp_linear(t, _rel(west[:, 0], t0_s), west[:, 1:4])
        wtrue = _around(streams["wind_true"], t_lo, t_hi)
        d["wind_true_frd"][r] = interp_previous(t, _rel(wtrue[:, 0], t0_s), wtrue[:, 1:4])
        rot = _around(streams["rotors"], t_lo, t_hi)
        if len(rot):
            d["rotor_cmd"][r] = interp_previous(t, _rel(rot[:, 0], t0_s), rot[:, 1:5])
        # the navigation estimate: ODOMETRY (with its position variances) when the autopilot
        # sends it, else LOCAL_POSITION_NED; NaN without either
        nav = _around(streams["nav"], t_lo, t_hi)
        if len(nav):
            tn = _rel(nav[:, 0], t0_s)
            d["p_nav_ned"][r] = interp_linear(t, tn, nav[:, 1:4])
            d["v_nav_ned"][r] = interp_linear(t, tn, nav[:, 4:7])
            if nav.shape[1] >= 10:
                d["p_nav_var_ned"][r] = interp_linear(t, tn, nav[:, 7:10])

    def _truth_view(self) -> F64Array:
        return self.odometry.view() if self.odometry else self.truth_wire.view()

    def _truth_si(self, raw: F64Array | None = None) -> F64Array:
        """(n, 10) t, p_ned, v_ned, ypr of the truth rows ``raw`` (default: all): ODOMETRY's
        if there are any, else HIL_STATE_QUATERNION's."""
        if raw is None:
            raw = self._truth_view()
        out = np.empty((len(raw), 10))
        if len(raw) == 0:
            return out
        if self.odometry:
            out[:, 0:7] = raw[:, 0:7]
            out[:, 7:10] = ypr_from_quat_wxyz_rows(np.ascontiguousarray(raw[:, 7:11]))
            return out
        q = np.empty((len(raw), 4))
        for i, row in enumerate(raw):  # (the wire's geodetic position: one row at a time)
            hs = decode_hil_state_quaternion(_hsq(row))
            out[i, 0] = hs.time_usec * 1e-6
            out[i, 1:4] = hs.p_ned_m
            out[i, 4:7] = hs.v_ned_m_s
            q[i] = hs.q_wxyz
        out[:, 7:10] = ypr_from_quat_wxyz_rows(q)
        return out

    def latest_truth_p(self) -> tuple[float, float, float] | None:
        """The newest true position (for live displays), or None."""
        if self.odometry:
            r = self.odometry.last()
            return (r[1], r[2], r[3])
        if self.truth_wire:
            p = decode_hil_state_quaternion(_hsq(self.truth_wire.last())).p_ned_m
            return (float(p[0]), float(p[1]), float(p[2]))
        return None

    def events_in_window(self, t0_s: float) -> list[tuple[float, str, str]]:
        return [(t - t0_s, text, level) for t, text, level in self.events]


LIVE_LAG_S = 1.0
"""``LiveResampler`` resamples the control rows that every stream has passed by this much sim
time (the streams' samples after them are then in, as after the flight)."""
LIVE_BLOCK_ROWS = 8192
"""``LiveResampler.ready`` works once this many control rows came since it last did (33 s of
sim at 250 Hz). A block sent to Rerun costs ~14 ms of CPU whatever its rows (48 entities, a
``send_columns`` each) plus ~6-9 us per row: at 1000 control rows (4 s at 250 Hz) the ``.rrd``
written while flying cost the ground station 3.5 ms of CPU per sim s, at 8192 1.2
(docs/benchmarks.md, 2026-12-18, eighth session). Memory holds a block: 8192 control rows
resample to a few MB."""


class LiveResampler:
    """``TelemetryCollector.to_flightlog`` while flying, a block at a time: ``ready`` resamples
    the control rows of the window ``[t0, t0 + duration]`` that the control stamps and the
    truth have passed by ``lag_s`` (None: not yet, or fewer than ``block_rows`` new rows since
    it last looked), ``rest`` the rows left at the end. The rows and their values are those of
    ``to_flightlog`` (the same ``_fill`` on the same streams); each block is a small in-memory
    ``FlightLog``: memory bounded by the block, not the flight."""

    def __init__(self, col: TelemetryCollector, t0_s: float, duration_s: float,
                 control_rate_hz: float | None = None, log_rate_hz: float | None = None, *,
                 lag_s: float = LIVE_LAG_S, block_rows: int = LIVE_BLOCK_ROWS) -> None:
        if not (math.isfinite(t0_s) and math.isfinite(duration_s)):
            raise ValueError("LiveResampler: t0 and the duration must be finite")
        self.col = col
        self.t0_s = t0_s
        self.duration_s = duration_s
        self.control_rate_hz = control_rate_hz
        self.decim = (None if control_rate_hz is None or log_rate_hz is None
                      else _log_ticks(duration_s, control_rate_hz, log_rate_hz))
        self.lag_s = lag_s
        self.block_rows = block_rows
        self.rows = 0  # rows resampled so far
        self._next = 0  # the first control row not yet resampled
        self._looked = 0  # control rows there were when ``ready`` last worked

    def ready(self) -> FlightLog | None:
        n = len(self.col.control)
        if n - self._looked < self.block_rows:
            return None
        self._looked = n
        return self._take(final=False)

    def rest(self) -> FlightLog | None:
        return self._take(final=True)

    def _take(self, final: bool) -> FlightLog | None:
        col = self.col
        if not col.control:
            return None
        tol = 1e-6
        ctl = col.control.view()
        t = ctl[:, 0]
        lo = int(np.searchsorted(t, self.t0_s - tol, side="left"))
        hi = int(np.searchsorted(t, self.t0_s + self.duration_s + tol, side="right"))
        if not final:
            passed = min(float(t[-1]), col.newest_truth_s()) - self.lag_s
            hi = min(hi, int(np.searchsorted(t, passed, side="right")))
        a = max(lo, self._next)
        if hi <= a:
            return None
        self._next = hi
        part = np.asarray(ctl[a:hi])
        part = part[col._kept(part[:, 0], self.t0_s, self.control_rate_hz, self.decim)]
        if len(part) == 0:
            return None
        log = FlightLog.allocate(len(part))
        col._fill(log, 0, part, self.t0_s, col._stream_views())
        log.n = len(part)
        self.rows += log.n
        return log


def _log_ticks(duration_s: float, control_rate_hz: float, log_rate_hz: float) -> tuple[int, int]:
    """(decimation, last tick): the control ticks ``k`` from t0 the in-process run logs are
    every ``decimation``-th one and the last, ``0 <= k <= last``."""
    return (max(1, int(round(control_rate_hz / log_rate_hz))),
            int(round(duration_s * control_rate_hz)))


def expected_rows(duration_s: float, control_rate_hz: float, log_rate_hz: float) -> int:
    """The rows ``to_flightlog`` keeps from a flight whose telemetry all arrived."""
    decim, n_last = _log_ticks(duration_s, control_rate_hz, log_rate_hz)
    return n_last // decim + 1 + (1 if n_last % decim else 0)


def _hsq(row: Sequence[float]) -> Any:
    """A ``TelemetryCollector.truth_wire`` row as the HIL_STATE_QUATERNION fields, by name
    (what ``decode_hil_state_quaternion`` reads); lat..zacc are the wire's integers."""
    values: list[Any] = [int(row[0]), [float(q) for q in row[1:5]],
                         float(row[5]), float(row[6]), float(row[7]),
                         *(int(v) for v in row[8:19])]
    return SimpleNamespace(**dict(zip(_HSQ_FIELDS, values, strict=True)))


def _text(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", errors="replace")
    return raw.split("\0", 1)[0]


def _level(severity: int) -> str:
    if severity <= mav.MAV_SEVERITY_CRITICAL:
        return "CRITICAL"
    if severity <= mav.MAV_SEVERITY_ERROR:
        return "ERROR"
    if severity <= mav.MAV_SEVERITY_WARNING:
        return "WARN"
    if severity <= mav.MAV_SEVERITY_INFO:
        return "INFO"
    return "DEBUG"


def _rel(t_s: F64Array, t0_s: float) -> F64Array:
    """``t - t0`` through integer microseconds (exact for stamps in us or ms)."""
    return (np.rint(t_s * 1e6) - round(t0_s * 1e6)) * 1e-6


_AROUND_S = 0.05  # = the interpolation's slack: samples this far outside a chunk still count


def _around(tab: F64Array, t_lo: float, t_hi: float, slack: float = _AROUND_S) -> F64Array:
    """The rows of ``tab`` (time in column 0, increasing) that interpolation at times in
    [t_lo, t_hi] uses: those inside, widened by ``slack``, and one more on each side."""
    t = tab[:, 0]
    a = max(0, int(np.searchsorted(t, t_lo - slack, side="left")) - 1)
    b = min(len(t), int(np.searchsorted(t, t_hi + slack, side="right")) + 1)
    return np.asarray(tab[a:b])


def _nan_outside(t: F64Array, ts: F64Array, out: F64Array, slack_s: float) -> F64Array:
    """NaN where ``t`` lies outside the samples by more than ``slack_s``."""
    out[(t < ts[0] - slack_s) | (t > ts[-1] + slack_s)] = np.nan
    return out


def interp_linear(t: F64Array, ts: F64Array, values: F64Array,
                  slack_s: float = 0.05) -> F64Array:
    """Each column of ``values`` (sampled at ``ts``, increasing) linearly at ``t``; NaN where
    ``t`` is more than ``slack_s`` outside the samples."""
    out = np.full((len(t), values.shape[1]), np.nan)
    if len(ts) == 0:
        return out
    for i in range(values.shape[1]):
        out[:, i] = np.interp(t, ts, values[:, i])
    return _nan_outside(t, ts, out, slack_s)


def interp_angles(t: F64Array, ts: F64Array, angles: F64Array,
                  slack_s: float = 0.05) -> F64Array:
    """Angles (rad) interpolated along the short way (unwrapped, then wrapped to +-pi)."""
    if len(ts) == 0:
        return np.full((len(t), angles.shape[1]), np.nan)
    out = interp_linear(t, ts, np.unwrap(angles, axis=0), slack_s)
    return _wrap(out)


def interp_previous(t: F64Array, ts: F64Array, values: F64Array) -> F64Array:
    """The newest sample at or before each ``t`` (the first one before the first sample)."""
    out = np.full((len(t), values.shape[1]), np.nan)
    if len(ts) == 0:
        return out
    idx = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)
    out[:] = values[idx]
    return out


def collect_tlog(path: str | Path, chunk_bytes: int = 1 << 22) -> TelemetryCollector:
    """Feed every record of a ``.tlog`` (ours: API link 0 both directions, truth link 1),
    ``chunk_bytes`` of the file at a time, through the batch decoder (``gcs.rxbatch``: the
    recorded streams as columns, the rest as messages)."""
    col = TelemetryCollector()
    sc = BatchScanner(check_clock=False)
    codec = MavCodec(0, 0)
    dgrams = np.zeros((sc.frames.shape[0], 3), dtype=np.int64)
    with Path(path).open("rb") as f:
        tail = b""
        while True:
            block = f.read(chunk_bytes)
            final = not block
            data = np.frombuffer(tail + block, dtype=np.uint8)
            pos = 0
            while True:
                k, used = tlog_records_kernel(data[pos:], len(data) - pos, final, MSG_TABLE,
                                              dgrams)
                _feed(col, sc, codec, data[pos:], dgrams[:k])
                pos += int(used)
                if k < len(dgrams):
                    break
            tail = data[pos:].tobytes()
            if final:
                break
    return col


def _feed(col: TelemetryCollector, sc: BatchScanner, codec: MavCodec, buf: np.ndarray,
          dgrams: np.ndarray) -> None:
    """Frames ``dgrams`` (offset, length, link) of ``buf`` into ``col``."""
    d = 0
    while d < len(dgrams):
        sc.reset()
        code, d = sc.scan(buf, dgrams, d, 0)
        col.add_batch(sc.streams())
        frames, clocks = sc.listed()
        for (start, total, _, link, _), (_, t_ap, t_truth, _) in zip(
                frames.tolist(), clocks.tolist(), strict=True):
            for msg in codec.parse(buf[start:start + total].tobytes()):
                col.add(msg, link, t_truth if link == LINK_TRUTH else t_ap)
        if code == GENERAL:
            off, size, link = (int(v) for v in dgrams[d])
            for msg in codec.parse(buf[off:off + size].tobytes()):
                col.add(msg, link)
            d += 1


def collect(messages: Iterable[tuple[MavMessage, int]]) -> TelemetryCollector:
    col = TelemetryCollector()
    for msg, link in messages:
        col.add(msg, link)
    return col
