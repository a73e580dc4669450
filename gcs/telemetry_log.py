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

from gcs.flightlog import FlightLog
from gcs.tlog import LINK_TRUTH, read_tlog
from protocols.dialect import eulerfl as mav
from protocols.kinematics import ypr_from_quat_wxyz
from protocols.mavlink import MavMessage, decode_hil_state_quaternion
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

    def add(self, msg: MavMessage, link: int) -> None:
        mid = msg.get_msgId()
        if link == LINK_TRUTH:
            # Raw wire values now, SI after the flight (``_truth_si``): this runs per message
            # while the simulator may be waiting for CPU.
            if mid == mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self.truth_wire.append((msg.time_usec, *msg.attitude_quaternion, msg.rollspeed,
                                        msg.pitchspeed, msg.yawspeed, msg.lat, msg.lon,
                                        msg.alt, msg.vx, msg.vy, msg.vz, msg.ind_airspeed,
                                        msg.true_airspeed, msg.xacc, msg.yacc, msg.zacc))
                self.truth_time_s = msg.time_usec * 1e-6
            elif mid == mav.MAVLINK_MSG_ID_ODOMETRY:
                self.odometry.append((msg.time_usec * 1e-6, msg.x, msg.y, msg.z, msg.vx, msg.vy,
                                      msg.vz, *msg.q))
            elif mid == mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE:
                self.wind_true.append((msg.time_usec * 1e-6, *msg.truth))
            elif mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
                self.events.append((self.truth_time_s, "sim: " + _text(msg.text),
                                    _level(msg.severity)))
            return
        if mid == mav.MAVLINK_MSG_ID_EULERFL_CONTROL:
            self.control.append((msg.time_usec * 1e-6, *msg.ref_p_ned, *msg.ypr_desired, *msg.s,
                                 *msg.u, *msg.p_obs_ned))
        elif mid == mav.MAVLINK_MSG_ID_ATTITUDE:
            self.attitude.append((msg.time_boot_ms * 1e-3, msg.yaw, msg.pitch, msg.roll))
        elif mid == mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE:
            self.wind_est.append((msg.time_usec * 1e-6, *msg.estimate))
        elif mid == mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            self.rotors.append((msg.time_usec * 1e-6, *msg.actuator[:4]))
        elif mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self.nav.append((msg.time_boot_ms * 1e-3, msg.x, msg.y, msg.z, msg.vx, msg.vy,
                             msg.vz))
        elif mid == mav.MAVLINK_MSG_ID_ODOMETRY:
            c = msg.pose_covariance  # (row-major upper triangle of 6x6: xx, yy, zz at 0, 6, 11)
            self.nav_odometry.append((msg.time_usec * 1e-6, msg.x, msg.y, msg.z, msg.vx,
                                      msg.vy, msg.vz, c[0], c[6], c[11]))
        elif mid == mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            # hold points (velocity ignored: gcs.client.HOLD_TYPE_MASK) are not the trajectory
            if not msg.type_mask & mav.POSITION_TARGET_TYPEMASK_VX_IGNORE:
                self.setpoints.append((msg.time_boot_ms * 1e-3, msg.x, msg.y, msg.z))
        elif mid == mav.MAVLINK_MSG_ID_STATUSTEXT:
            t = self.control.last()[0] if self.control else 0.0
            self.events.append((t, "autopilot: " + _text(msg.text), _level(msg.severity)))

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
                     log_rate_hz: float | None = None) -> FlightLog:
        """Resample onto the EULERFL_CONTROL stamps in [t0, t0 + duration], time t - t0.

        With both rates, keep only the control ticks ``gcs.lab.reproduce.run_inprocess`` logs: every
        ``round(control / log)``-th tick from t0, and the last one (the ground station records
        EULERFL_CONTROL on every tick, so the kept stamps do not depend on stream phases)."""
        ctl = self.control.table()
        # A stamp may repeat (a resent frame): keep the last of each.
        ctl = _sorted_unique(ctl)
        tol = 1e-6
        sel = (ctl[:, 0] >= t0_s - tol) & (ctl[:, 0] <= t0_s + duration_s + tol)
        ctl = ctl[sel]
        if control_rate_hz is not None and log_rate_hz is not None and len(ctl):
            decim, n_last = _log_ticks(duration_s, control_rate_hz, log_rate_hz)
            k = np.rint((ctl[:, 0] - t0_s) * control_rate_hz).astype(np.int64)
            on_tick = np.abs((ctl[:, 0] - t0_s) * control_rate_hz - k) < 1e-3
            ctl = ctl[on_tick & ((k % decim == 0) | (k == n_last))]
        n = len(ctl)
        if n == 0:
            raise ValueError("no EULERFL_CONTROL telemetry in the flight window "
                             f"[{t0_s:.3f}, {t0_s + duration_s:.3f}] s: is the autopilot "
                             "streaming it?")
        log = FlightLog.allocate(n)
        d = log.data
        # Every stream on the time axis t - t0, exact (stamps are integer us or ms): the same
        # flight flown from another t0 resamples to the same numbers, bit for bit.
        t = _rel(ctl[:, 0], t0_s)
        d["t"][:, 0] = t
        d["ref_p_ned"][:] = ctl[:, 1:4]
        d["ypr_desired"][:] = ctl[:, 4:7]
        d["s"][:] = ctl[:, 7:10]
        d["u"][:] = ctl[:, 10:14]
        d["p_obs_ned"][:] = ctl[:, 14:17]
        # ODOMETRY carries the truth as floats; HIL_STATE_QUATERNION's degE7/mm/cm/s quantize
        # position to ~1 cm, which swamps the paper's sub-millimetre tracking errors.
        truth = _sorted_unique(self._truth_si())
        tt = _rel(truth[:, 0], t0_s)
        d["p_true_ned"][:] = interp_linear(t, tt, truth[:, 1:4])
        d["v_true_ned"][:] = interp_linear(t, tt, truth[:, 4:7])
        d["ypr_true"][:] = interp_angles(t, tt, truth[:, 7:10])
        att = _sorted_unique(self.attitude.table())
        d["ypr_est"][:] = interp_angles(t, _rel(att[:, 0], t0_s), att[:, 1:4])
        west = _sorted_unique(self.wind_est.table())
        d["wind_est_frd"][:] = interp_linear(t, _rel(west[:, 0], t0_s), west[:, 1:4])
        wtrue = _sorted_unique(self.wind_true.table())
        d["wind_true_frd"][:] = interp_previous(t, _rel(wtrue[:, 0], t0_s), wtrue[:, 1:4])
        if self.rotors:
            rot = _sorted_unique(self.rotors.table())
            d["rotor_cmd"][:] = interp_previous(t, _rel(rot[:, 0], t0_s), rot[:, 1:5])
        self._fill_nav(d, t, t0_s)
        log.n = n
        return log

    def _fill_nav(self, d: dict[str, F64Array], t: F64Array, t0_s: float) -> None:
        """The navigation estimate's channels: from the autopilot's ODOMETRY (with its
        position variances) when it sends it, else LOCAL_POSITION_NED; NaN without either."""
        if self.nav_odometry:
            od = _sorted_unique(self.nav_odometry.table())
            tt = _rel(od[:, 0], t0_s)
            d["p_nav_ned"][:] = interp_linear(t, tt, od[:, 1:4])
            d["v_nav_ned"][:] = interp_linear(t, tt, od[:, 4:7])
            d["p_nav_var_ned"][:] = interp_linear(t, tt, od[:, 7:10])
        elif self.nav:
            lp = _sorted_unique(self.nav.table())
            tt = _rel(lp[:, 0], t0_s)
            d["p_nav_ned"][:] = interp_linear(t, tt, lp[:, 1:4])
            d["v_nav_ned"][:] = interp_linear(t, tt, lp[:, 4:7])

    def _truth_si(self) -> F64Array:
        """(n, 10) t, p_ned, v_ned, ypr from ODOMETRY if any, else HIL_STATE_QUATERNION."""
        if self.odometry:
            raw = self.odometry.table()
            out = np.empty((len(raw), 10))
            out[:, 0:7] = raw[:, 0:7]
            for i in range(len(raw)):
                out[i, 7:10] = ypr_from_quat_wxyz(np.ascontiguousarray(raw[i, 7:11]))
            return out
        rows = self.truth_wire.table()
        out = np.empty((len(rows), 10))
        for i, row in enumerate(rows):
            hs = decode_hil_state_quaternion(_hsq(row))
            out[i, 0] = hs.time_usec * 1e-6
            out[i, 1:4] = hs.p_ned_m
            out[i, 4:7] = hs.v_ned_m_s
            out[i, 7:10] = ypr_from_quat_wxyz(hs.q_wxyz)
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


def _sorted_unique(tab: F64Array) -> F64Array:
    """Rows sorted by time (column 0), the last row kept for a repeated stamp."""
    if len(tab) == 0:
        return tab
    order = np.argsort(tab[:, 0], kind="stable")
    tab = tab[order]
    keep = np.ones(len(tab), dtype=bool)
    keep[:-1] = tab[1:, 0] != tab[:-1, 0]
    return tab[keep]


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


def observer_vs_truth(log: FlightLog) -> dict[str, Any]:
    """The open-loop x/y observer against truth: error statistics, drift rate (least-squares
    slope of the error over time, m/s) and final offset, per axis and horizontally."""
    t = log["t"]
    err = log["p_obs_ned"][:, 0:2] - log["p_true_ned"][:, 0:2]
    ok = np.all(np.isfinite(err), axis=1)
    t, err = t[ok], err[ok]
    out: dict[str, Any] = {"samples": int(len(t))}
    if len(t) < 2:
        return out
    for i, name in enumerate(("x", "y")):
        e = err[:, i]
        slope = float(np.polyfit(t, e, 1)[0])
        out[name] = {"rms": float(np.sqrt(np.mean(e**2))), "mean": float(np.mean(e)),
                     "max_abs": float(np.max(np.abs(e))), "final": float(e[-1]),
                     "drift_m_s": slope}
    h = np.hypot(err[:, 0], err[:, 1])
    out["horizontal"] = {"rms": float(np.sqrt(np.mean(h**2))), "max": float(np.max(h)),
                         "final": float(h[-1]), "drift_m_s": float(np.polyfit(t, h, 1)[0])}
    return out


def collect_tlog(path: str | Path) -> TelemetryCollector:
    """Feed every record of a ``.tlog`` (ours: API link 0 both directions, truth link 1)."""
    col = TelemetryCollector()
    for rec in read_tlog(path):
        col.add(rec.msg, rec.link)
    return col


def collect(messages: Iterable[tuple[MavMessage, int]]) -> TelemetryCollector:
    col = TelemetryCollector()
    for msg, link in messages:
        col.add(msg, link)
    return col
