"""State -> telemetry messages (encoded MAVLink 2 frames). Pure: no sockets, no clocks.

``Telemetry.due()`` returns the frames of every stream due at the core's time (the schedule is
``autopilot.commands.MessageIntervals``, in sim time); ``Telemetry.message(msg_id)`` builds one
message on request (REQUEST_MESSAGE, AUTOPILOT_VERSION). Units are converted here, at the wire.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from autopilot import px4_modes
from autopilot.commands import CAPABILITIES, MessageIntervals, default_intervals_us
from autopilot.state_machine import State, StatusText, landed_state
from autopilot.vehicle import AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.kinematics import W_from_ypr, quat_wxyz_from_ypr
from protocols.mavlink import MavCodec

EULERFL_CONTROL_HZ = 50
ACTUATOR_OUTPUT_STATUS_HZ = 10
FLIGHT_SW_VERSION = (1 << 24) | (0 << 16) | (0 << 8) | 0xFF  # 1.0.0 official (PX4 layout)

_S = mav  # MAV_SYS_STATUS_SENSOR_* constants
_SENSORS = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
_CONTROL = (_S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
_MOTORS = _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
_AHRS = _S.MAV_SYS_STATUS_AHRS


def autopilot_intervals() -> MessageIntervals:
    """The streams this autopilot produces and their default intervals (us)."""
    d = default_intervals_us(mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE)
    d[mav.MAVLINK_MSG_ID_EULERFL_CONTROL] = 1_000_000 // EULERFL_CONTROL_HZ
    d[mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS] = 1_000_000 // ACTUATOR_OUTPUT_STATUS_HZ
    return MessageIntervals(defaults_us=d)


def _f(x: float) -> float:
    return float(x)


def _fl(x: Any) -> list[float]:
    """Python floats of an array (``tolist`` is one call, not one per element)."""
    return [float(v) for v in x] if not isinstance(x, np.ndarray) else x.astype(float).tolist()


_ZERO3 = [0.0, 0.0, 0.0]
_ZERO4 = [0.0, 0.0, 0.0, 0.0]
_NAN3 = [math.nan] * 3


class Telemetry:
    """Builds the autopilot's telemetry from an ``AutopilotCore``."""

    def __init__(self, core: AutopilotCore, codec: MavCodec, intervals: MessageIntervals) -> None:
        self.core = core
        self.codec = codec
        self.intervals = intervals
        self._builders: dict[int, Callable[[], bytes]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mav.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mav.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target,
            mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._attitude_target,
            mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._servo_output_raw,
            mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: self._actuator_output_status,
            mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE: self._wind_moment_estimate,
            mav.MAVLINK_MSG_ID_EULERFL_CONTROL: self._eulerfl_control,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    # --- scheduling -------------------------------------------------------------------------
    def due(self) -> list[bytes]:
        """Frames of every stream due now (call once per consumed frame)."""
        ids = self.intervals.due(self.core.t_s)
        if not ids:  # most frames: nothing due, nothing built
            return []
        out = []
        self._tel_cache = None
        for msg_id in ids:
            b = self.message(msg_id)
            if b is not None:
                out.append(b)
        return out

    def restart_schedule(self) -> None:
        """The clock went back (simulator restart): restart every stream at the new time."""
        iv = self.intervals
        for msg_id, interval in list(iv.intervals_us.items()):
            iv.set_interval(msg_id, interval, self.core.t_s)

    def message(self, msg_id: int, args: tuple[float, ...] = ()) -> bytes | None:
        """One message by id, None if we do not produce it."""
        b = self._builders.get(msg_id)
        if b is None:
            if msg_id == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL and args:
                mid = int(args[0])
                return self.codec.pack(mav.MAVLink_message_interval_message,
                                       mid, self.intervals.interval_us(mid))
            return None
        return b()

    def statustext(self, st: StatusText) -> bytes:
        text = st.text.encode("ascii", errors="replace")[:50]
        return self.codec.pack(mav.MAVLink_statustext_message, st.severity, text, 0, 0)

    def heartbeat(self) -> bytes:
        return self._heartbeat()

    # --- builders: each returns one encoded frame (MavCodec.pack, fields in pymavlink's
    # constructor order; byte-identical to encoding the pymavlink message object) -------------
    def _heartbeat(self) -> bytes:
        sup = self.core.supervisor
        base, custom = px4_modes.heartbeat_mode(sup.state, sup.ground_mode)
        return self.codec.pack(mav.MAVLink_heartbeat_message, mav.MAV_TYPE_QUADROTOR,
                               mav.MAV_AUTOPILOT_PX4, base, custom, sup.system_status, 3)

    def _sys_status(self) -> bytes:
        c = self.core
        present = _SENSORS | _CONTROL | _MOTORS | _AHRS
        enabled = present if c.armed else (_SENSORS | _AHRS)
        health = present
        f = c.facts()
        if not f.sensors_fresh:
            health &= ~(_SENSORS | _AHRS)
        if c.saturated:
            health &= ~_MOTORS
        return self.codec.pack(mav.MAVLink_sys_status_message,
                               present, enabled, health, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0, 0,
                               0, 0)

    def _extended_sys_state(self) -> bytes:
        return self.codec.pack(mav.MAVLink_extended_sys_state_message,
                               mav.MAV_VTOL_STATE_UNDEFINED, landed_state(self.core.state))

    def _attitude(self) -> bytes:
        c = self.core
        y = c.ypr.tolist()
        w = c.omega_frd.tolist()
        return self.codec.pack(mav.MAVLink_attitude_message, c.time_boot_ms, y[2], y[1], y[0],
                               w[0], w[1], w[2])

    def _attitude_quaternion(self) -> bytes:
        c = self.core
        q = c.q_wxyz.tolist()
        w = c.omega_frd.tolist()
        return self.codec.pack(mav.MAVLink_attitude_quaternion_message,
                               c.time_boot_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], _ZERO4)

    def _highres_imu(self) -> bytes:
        c = self.core
        s = c.sensor
        if s is None:
            a = g = m = _ZERO3
            pa, alt, temp, fu = 0.0, 0.0, 0.0, 0
        else:
            a, g, m = (s.accel_frd_m_s2.tolist(), s.gyro_frd_rad_s.tolist(),
                       s.mag_frd_gauss.tolist())
            pa, alt, temp, fu = s.abs_pressure_pa, s.pressure_alt_m, s.temperature_degc, \
                s.fields_updated
        return self.codec.pack(
            mav.MAVLink_highres_imu_message,
            max(0, c.t_us), a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
            _f(pa) * 0.01, 0.0, _f(alt), _f(temp), fu & 0xFFFF, 0)

    def _local_position_ned(self) -> bytes:
        c = self.core
        obs = c.flight.observer
        p = obs.p_ned_xy
        v = obs.v_ned_xy
        return self.codec.pack(mav.MAVLink_local_position_ned_message,
                               c.time_boot_ms, _f(p[0]), _f(p[1]), _f(c.z), _f(v[0]), _f(v[1]),
                               _f(c.vz))

    _tel_cache: dict[str, Any] | None = None

    def _tel(self) -> dict[str, Any]:
        """The controller's telemetry, built once per ``due`` call."""
        if self._tel_cache is None:
            self._tel_cache = self.core.flight.controller.telemetry()
        return self._tel_cache

    def _position_target(self) -> bytes:
        tel = self._tel()
        p, v, a = _fl(tel["ref_p_ned"]), _fl(tel["ref_v_ned"]), _fl(tel["ref_a_ned"])
        mask = 0  # position, velocity, acceleration and yaw of the filtered reference
        mask |= mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        return self.codec.pack(
            mav.MAVLink_position_target_local_ned_message,
            self.core.time_boot_ms, mav.MAV_FRAME_LOCAL_NED, mask, p[0], p[1], p[2],
            v[0], v[1], v[2], a[0], a[1], a[2], _f(tel["ref_yaw"]), 0.0)

    def _attitude_target(self) -> bytes:
        c = self.core
        tel = self._tel()
        ypr_d = np.asarray(tel["ypr_desired"], dtype=np.float64)
        q = quat_wxyz_from_ypr(ypr_d).tolist()
        rates = (W_from_ypr(ypr_d) @ np.asarray(tel["ypr_rate_desired"], dtype=np.float64)
                 ).tolist()
        u1 = float(np.asarray(tel["u"])[0])
        thrust = u1 / (4.0 * c.model.rotor.max_thrust_n)
        return self.codec.pack(
            mav.MAVLink_attitude_target_message,
            c.time_boot_ms, 0, q, rates[0], rates[1], rates[2], min(1.0, max(0.0, thrust)))

    def _pwm(self) -> list[int]:
        c = self.core
        if not c.armed:
            return [900] * 4
        return [int(1000 + 1000 * min(1.0, max(0.0, x))) for x in c.rotor_cmd.tolist()]

    def _servo_output_raw(self) -> bytes:
        c = self.core
        pwm = self._pwm()
        return self.codec.pack(
            mav.MAVLink_servo_output_raw_message,
            max(0, c.t_us) & 0xFFFFFFFF, 0, *pwm, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _actuator_output_status(self) -> bytes:
        c = self.core
        act = c.rotor_cmd.tolist() + [0.0] * 28
        return self.codec.pack(mav.MAVLink_actuator_output_status_message,
                               max(0, c.t_us), 0b1111, act)

    def _wind_moment_estimate(self) -> bytes:
        c = self.core
        est = _fl(self._tel()["wind_moment_estimate_frd"])
        return self.codec.pack(mav.MAVLink_wind_moment_estimate_message,
                               max(0, c.t_us), est, _NAN3)

    def _eulerfl_control(self) -> bytes:
        c = self.core
        tel = self._tel()
        p = c.belief_p_ned().tolist()
        return self.codec.pack(
            mav.MAVLink_eulerfl_control_message,
            max(0, c.t_us), _fl(tel["ref_p_ned"]), _f(tel["ref_yaw"]), _fl(tel["ypr_desired"]),
            _fl(tel["s"]), _fl(tel["u"]), p)

    def _autopilot_version(self) -> bytes:
        sys_id = int(self.core.params.get("MAV_SYS_ID"))
        return self.codec.pack(
            mav.MAVLink_autopilot_version_message,
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            sys_id, [0] * 18)


def is_airborne(state: State) -> bool:
    return state not in (State.DISARMED, State.ARMED_IDLE)
