"""State -> telemetry messages (encoded MAVLink 2 frames). Pure: no sockets, no clocks.

``Telemetry.due()`` returns the frames of every stream due at the core's time (the schedule is
``autopilot.commands.MessageIntervals``, in sim time); ``Telemetry.message(msg_id)`` builds one
message on request (REQUEST_MESSAGE, AUTOPILOT_VERSION). Units are converted here, at the wire.

One encoder per stream. The streams with an encode kernel (ATTITUDE, ATTITUDE_QUATERNION,
HIGHRES_IMU, LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, ATTITUDE_TARGET, SERVO_OUTPUT_RAW,
ACTUATOR_OUTPUT_STATUS, WIND_MOMENT_ESTIMATE, EULERFL_CONTROL, EXTENDED_SYS_STATE, and with
the EKF ODOMETRY and ESTIMATOR_STATUS) are encoded only by
``_encode_stream``: a tick's due streams by one ``telemetry_tick_kernel`` call (the poll path,
and ``autopilot.sim_io.fly_frames`` on the lockstep IO kernel's path), a requested one by
``telemetry_message_kernel``, straight from the core's and the controller's arrays into a
preallocated buffer. A value a field cannot hold is sent as +-inf (float) or saturated
(integer), never refused. LOCAL_POSITION_NED carries the EKF's x, y, vx, vy when it runs, the
open-loop observer's otherwise (EULERFL_CONTROL always carries the observer's position).
EXTENDED_SYS_STATE's landed state is the supervisor's, which changes only in Python: the
workspace holds it (``_kernel_arrays`` writes it before each kernel call and before the IO
kernel's run). HEARTBEAT, SYS_STATUS and the messages sent on
request only (AUTOPILOT_VERSION, MESSAGE_INTERVAL, STATUSTEXT) have builders (``MavCodec.pack``),
called with the sequence number the tick gives them. tests/test_telemetry_fast.py decodes the
wire bytes with pymavlink against the autopilot's state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit

from autopilot import mode_map
from autopilot.commands import (
    _NEVER_US,
    CAPABILITIES,
    SCHED_COUNT,
    SCHED_NEXT,
    SCHED_ORDER,
    MessageIntervals,
    _t_us,
    default_intervals_us,
    schedule_due_kernel,
)
from autopilot.ekf import (
    EKF_NS,
    GATE_GPS_POS,
    NAV_VALID,
    NE,
    S_COV,
    S_P_NED,
    S_Q,
    S_RATIOS,
    S_STATUS,
    S_V_NED,
    S_VIS_RATIOS,
    STATUS_HEALTHY,
    STATUS_INITIALIZED,
    Ekf,
)
from autopilot.state_machine import State, StatusText, landed_state, prearm_ok, system_status
from autopilot.vehicle import AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.kinematics import omega_from_ypr_rate_into, quat_wxyz_from_ypr, wrap_pi
from protocols.mavlink import (
    MavCodec,
    actuator_output_status_encode_kernel,
    attitude_encode_kernel,
    attitude_quaternion_encode_kernel,
    attitude_target_encode_kernel,
    estimator_status_encode_kernel,
    eulerfl_control_encode_kernel,
    extended_sys_state_encode_kernel,
    global_position_int_encode_kernel,
    highres_imu_encode_kernel,
    local_position_ned_encode_kernel,
    odometry_encode_kernel,
    position_target_local_ned_encode_kernel,
    servo_output_raw_encode_kernel,
    wind_moment_estimate_encode_kernel,
)
from protocols.units import m_s_to_cm_s, ned_to_wire

EULERFL_CONTROL_HZ = 50
ACTUATOR_OUTPUT_STATUS_HZ = 10
GLOBAL_POSITION_INT_HZ = 10
HOME_POSITION_INTERVAL_US = 2_000_000  # (PX4 streams it at 0.5 Hz)
GPS_RAW_INT_HZ = 5  # (PX4's default on a normal link)
GLOBAL_STREAMS = (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_HOME_POSITION,
                  mav.MAVLINK_MSG_ID_GPS_RAW_INT)
"""The streams of the global frame (a map's vehicle and home, the GPS receiver's fix)."""
ODOMETRY_HZ = 10
ESTIMATOR_STATUS_HZ = 5
"""(Sent only while the EKF runs.)"""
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
_PREARM = _S.MAV_SYS_STATUS_PREARM_CHECK  # health bit: can arm now (MAVSDK's is_armable)


def autopilot_intervals() -> MessageIntervals:
    """The streams this autopilot produces and their default intervals (us)."""
    d = default_intervals_us(mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE)
    d[mav.MAVLINK_MSG_ID_EULERFL_CONTROL] = 1_000_000 // EULERFL_CONTROL_HZ
    d[mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS] = 1_000_000 // ACTUATOR_OUTPUT_STATUS_HZ
    d[mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] = 1_000_000 // GLOBAL_POSITION_INT_HZ
    d[mav.MAVLINK_MSG_ID_HOME_POSITION] = HOME_POSITION_INTERVAL_US
    d[mav.MAVLINK_MSG_ID_GPS_RAW_INT] = 1_000_000 // GPS_RAW_INT_HZ
    d[mav.MAVLINK_MSG_ID_ODOMETRY] = 1_000_000 // ODOMETRY_HZ
    d[mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS] = 1_000_000 // ESTIMATOR_STATUS_HZ
    return MessageIntervals(defaults_us=d)


# --- the encode kernels: the frequent streams, one kernel call per tick ---------------------

(_K_PY, _K_ATTITUDE, _K_ATTITUDE_QUATERNION, _K_HIGHRES_IMU, _K_LOCAL_POSITION_NED,
 _K_POSITION_TARGET, _K_ATTITUDE_TARGET, _K_SERVO_OUTPUT_RAW, _K_ACTUATOR_OUTPUT_STATUS,
 _K_WIND_MOMENT_ESTIMATE, _K_EULERFL_CONTROL, _K_GLOBAL_POSITION_INT,
 _K_ODOMETRY, _K_ESTIMATOR_STATUS, _K_EXTENDED_SYS_STATE) = range(15)
_KCODES: dict[int, int] = {
    mav.MAVLINK_MSG_ID_ATTITUDE: _K_ATTITUDE,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _K_ATTITUDE_QUATERNION,
    mav.MAVLINK_MSG_ID_HIGHRES_IMU: _K_HIGHRES_IMU,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _K_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _K_POSITION_TARGET,
    mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: _K_ATTITUDE_TARGET,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: _K_SERVO_OUTPUT_RAW,
    mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: _K_ACTUATOR_OUTPUT_STATUS,
    mav.MAVLINK_MSG_ID_WIND_MOMENT_ESTIMATE: _K_WIND_MOMENT_ESTIMATE,
    mav.MAVLINK_MSG_ID_EULERFL_CONTROL: _K_EULERFL_CONTROL,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _K_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_ODOMETRY: _K_ODOMETRY,
    mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: _K_ESTIMATOR_STATUS,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _K_EXTENDED_SYS_STATE,
}
"""Streams the kernels encode (msg id -> its code there); ``_K_PY`` (0) = a builder."""
_PT_MASK = int(mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
_PT_FRAME = int(mav.MAV_FRAME_LOCAL_NED)
_EST_GPS_INS = int(mav.MAV_ESTIMATOR_TYPE_GPS_INS)
_VTOL_UNDEFINED = int(mav.MAV_VTOL_STATE_UNDEFINED)
# ``meta`` (int64, bound once): the layout of the controller's telemetry array (``_tel_layout``),
# our system and component id, then the code of each schedule slot (-1: nothing sent; 0: a
# builder; > 0: the kernel).
_L_REF, _L_REF_STRIDE, _L_YPR_D, _L_YPR_RATE_D, _L_S, _L_A, _L_U = range(7)
_M_SYSID, _M_COMPID, _M_CODES = 7, 8, 9
_MAX_STREAMS = 32
_FRAME_MAX = 12 + 255
# The workspace ``ws`` (int64) of the tick kernel, so that it allocates nothing: ``meta``
# (bound once), the frames' ends (``outi``), scratch (due slots, PWM, a float32), the
# supervisor's MAV_LANDED_STATE (written by ``Telemetry._kernel_arrays``), float64s
# (scratch, 4 x the rotor's max thrust) and the frame buffer (uint8).
_W_OUT = _M_CODES + _MAX_STREAMS
_W_SLOTS = _W_OUT + _MAX_STREAMS
_W_PWM = _W_SLOTS + _MAX_STREAMS
_W_F32 = _W_PWM + 4
_W_LANDED = _W_F32 + 1
_W_F64 = _W_LANDED + 1
_WF_RATES, _WF_THRUST4, _WF_PVA, _WF_REF_P, _WF_P_OBS, _WF_NAN3 = 0, 3, 4, 13, 16, 19
# the local frame's origin (lat deg, lon deg, alt m AMSL, m per rad of longitude), the home's
# z (NED m), GLOBAL_POSITION_INT's position and velocity (NED m, m/s)
_WF_ORIGIN, _WF_HOME_Z, _WF_GP, _WF_GV = 22, 26, 27, 30
_W_BUF = _W_F64 + 33
_W_N = _W_BUF + (_MAX_STREAMS * _FRAME_MAX + 7) // 8
_F64 = np.dtype(np.float64)


@njit(cache=True)
def _clamp01(x: float) -> float:
    """``min(1.0, max(0.0, x))`` of Python (NaN -> 0.0), comparison for comparison."""
    m = x if x > 0.0 else 0.0
    return m if m < 1.0 else 1.0


@njit(cache=True)
def _local_position_ned(ws: Any, o: int, s: int, t_usec: int, obs_x: Any, z: float,
                        vz: float, ekf: Any) -> int:
    """LOCAL_POSITION_NED at ``o`` in the frame buffer of ``ws``; its length: x, y, vx, vy of
    the EKF's state array ``ekf`` when it runs (``EKF_NS`` long), else of the open-loop
    observer state ``obs_x`` ([px, py, vx, vy]); ``z``, ``vz`` of the estimate."""
    b = ws[_W_BUF:].view(np.uint8)
    if ekf.shape[0] >= EKF_NS:
        return local_position_ned_encode_kernel(b, o, s, ws[_M_SYSID], ws[_M_COMPID],
                                                t_usec // 1000, ekf[S_P_NED], ekf[S_P_NED + 1],
                                                z, ekf[S_V_NED], ekf[S_V_NED + 1], vz)
    return local_position_ned_encode_kernel(b, o, s, ws[_M_SYSID], ws[_M_COMPID],
                                            t_usec // 1000, obs_x[0], obs_x[1], z, obs_x[2],
                                            obs_x[3], vz)


_POSE = (6, 7, 8, 0, 1, 2)  # the error states of ODOMETRY's pose (x, y, z, roll, pitch, yaw)
_TWIST = (3, 4, 5, 9, 10, 11)  # of its twist (vx, vy, vz, and the rates' error: the gyro bias)


@njit(cache=True)
def _odometry(ws: Any, o: int, s: int, t_usec: int, omega: Any, ekf: Any) -> int:
    """ODOMETRY of the EKF: its position, quaternion, velocity, the bias-corrected rates, the
    covariances from its P (attitude as its body-axes error; the rates' as the gyro bias')."""
    P = ekf[S_COV:S_COV + NE * NE].reshape(NE, NE)
    pc = np.empty(21)
    vc = np.empty(21)
    k = 0
    for i in range(6):
        for j in range(i, 6):
            pc[k] = P[_POSE[i], _POSE[j]]
            vc[k] = P[_TWIST[i], _TWIST[j]]
            k += 1
    st = int(ekf[S_STATUS])
    quality = 100 if st & NAV_VALID else (50 if st & STATUS_HEALTHY else 0)
    return odometry_encode_kernel(ws[_W_BUF:].view(np.uint8), o, s, ws[_M_SYSID],
                                  ws[_M_COMPID], t_usec, _PT_FRAME, _PT_FRAME,
                                  ekf[S_P_NED:S_P_NED + 3], ekf[S_Q:S_Q + 4],
                                  ekf[S_V_NED:S_V_NED + 3], omega, pc, vc, 0, _EST_GPS_INS,
                                  quality)


@njit(cache=True)
def _estimator_status(ws: Any, o: int, s: int, t_usec: int, ekf: Any) -> int:
    """ESTIMATOR_STATUS of the EKF: its test ratios, accuracies and flags."""
    r = np.zeros(6)
    r[0] = ekf[S_RATIOS + 1]  # velocity
    r[1] = max(ekf[S_RATIOS], ekf[S_VIS_RATIOS])  # horizontal position: GPS or vision
    r[2] = ekf[S_RATIOS + 2]  # vertical position (baro)
    r[3] = ekf[S_RATIOS + 3]  # magnetometer heading
    P = ekf[S_COV:S_COV + NE * NE].reshape(NE, NE)
    st = int(ekf[S_STATUS])
    flags = 0
    if st & STATUS_INITIALIZED:
        flags |= 1  # ESTIMATOR_ATTITUDE
    if st & STATUS_HEALTHY:
        flags |= 2 | 4 | 32  # VELOCITY_HORIZ, VELOCITY_VERT, POS_VERT_ABS
    if st & NAV_VALID:
        flags |= 8 | 16 | 256 | 512  # POS_HORIZ_REL, _ABS, PRED_POS_HORIZ_REL, _ABS
    if st & GATE_GPS_POS:
        flags |= 1024  # ESTIMATOR_GPS_GLITCH
    return estimator_status_encode_kernel(ws[_W_BUF:].view(np.uint8), o, s, ws[_M_SYSID],
                                          ws[_M_COMPID], t_usec, r,
                                          math.sqrt(max(0.0, P[6, 6] + P[7, 7])),
                                          math.sqrt(max(0.0, P[8, 8])), flags)


@njit(cache=True)
def _encode_stream(ws: Any, c: int, o: int, s: int, t_usec: int, q: Any, ypr: Any, omega: Any,
                   acc: Any, gyro: Any, mag: Any, abs_pressure_pa: float,
                   pressure_alt_m: float, temperature_degc: float, fields_updated: int,
                   obs_x: Any, z: float, vz: float, tel: Any, rotor: Any, armed: bool,
                   ekf: Any) -> int:
    """The stream of kernel code ``c`` (> 0) with sequence number ``s`` at ``o`` in the frame
    buffer of ``ws``; its length. Inputs as ``telemetry_tick_kernel``'s; MAVLink units here
    (ms, hPa, PWM us, thrust as a fraction of 4 x the rotor's max thrust)."""
    b = ws[_W_BUF:].view(np.uint8)
    wf = ws[_W_F64:_W_BUF].view(np.float64)
    sysid, compid = ws[_M_SYSID], ws[_M_COMPID]
    time_boot_ms = t_usec // 1000
    ref = ws[_L_REF]
    rs = ws[_L_REF_STRIDE]
    if c == _K_ATTITUDE:
        return attitude_encode_kernel(b, o, s, sysid, compid, time_boot_ms, ypr[2], ypr[1],
                                      ypr[0], omega[0], omega[1], omega[2])
    if c == _K_ATTITUDE_QUATERNION:
        return attitude_quaternion_encode_kernel(b, o, s, sysid, compid, time_boot_ms, q,
                                                 omega[0], omega[1], omega[2], ypr[:0])
    if c == _K_HIGHRES_IMU:
        return highres_imu_encode_kernel(b, o, s, sysid, compid, t_usec, acc, gyro, mag,
                                         abs_pressure_pa * 0.01, 0.0, pressure_alt_m,
                                         temperature_degc, fields_updated, 0)
    if c == _K_LOCAL_POSITION_NED:
        return _local_position_ned(ws, o, s, t_usec, obs_x, z, vz, ekf)
    if c == _K_ODOMETRY:
        return _odometry(ws, o, s, t_usec, omega, ekf)
    if c == _K_ESTIMATOR_STATUS:
        return _estimator_status(ws, o, s, t_usec, ekf)
    if c == _K_EXTENDED_SYS_STATE:
        return extended_sys_state_encode_kernel(b, o, s, sysid, compid, _VTOL_UNDEFINED,
                                                ws[_W_LANDED])
    if c == _K_POSITION_TARGET:
        pva = wf[_WF_PVA:_WF_PVA + 9]
        for i in range(3):
            for d in range(3):
                pva[3 * d + i] = tel[ref + rs * i + d]
        return position_target_local_ned_encode_kernel(
            b, o, s, sysid, compid, time_boot_ms, _PT_FRAME, _PT_MASK, pva,
            wrap_pi(tel[ref + rs * 3]), 0.0)
    if c == _K_ATTITUDE_TARGET:
        at_rates = wf[_WF_RATES:_WF_RATES + 3]
        yd, yr = ws[_L_YPR_D], ws[_L_YPR_RATE_D]
        omega_from_ypr_rate_into(tel[yd:yd + 3], tel[yr:yr + 3], at_rates)
        thrust = tel[ws[_L_U]] / wf[_WF_THRUST4]
        return attitude_target_encode_kernel(b, o, s, sysid, compid, time_boot_ms, 0,
                                             quat_wxyz_from_ypr(tel[yd:yd + 3]), at_rates[0],
                                             at_rates[1], at_rates[2], _clamp01(thrust))
    if c == _K_SERVO_OUTPUT_RAW:
        pwm = ws[_W_PWM:_W_PWM + 4]
        for i in range(4):
            pwm[i] = int(1000 + 1000 * _clamp01(rotor[i])) if armed else 900
        return servo_output_raw_encode_kernel(b, o, s, sysid, compid, t_usec & 0xFFFFFFFF, 0,
                                              pwm)
    if c == _K_ACTUATOR_OUTPUT_STATUS:
        return actuator_output_status_encode_kernel(b, o, s, sysid, compid, t_usec, 0b1111,
                                                    rotor)
    if c == _K_WIND_MOMENT_ESTIMATE:
        a = ws[_L_A]
        nan3 = wf[_WF_NAN3:_WF_NAN3 + 3]
        nan3[:] = np.nan
        return wind_moment_estimate_encode_kernel(b, o, s, sysid, compid, t_usec, tel[a:a + 3],
                                                  nan3)
    if c == _K_GLOBAL_POSITION_INT:  # (the position LOCAL_POSITION_NED reports, geodetic)
        gp = wf[_WF_GP:_WF_GP + 3]
        gv = wf[_WF_GV:_WF_GV + 3]
        gp[0], gp[1], gp[2] = obs_x[0], obs_x[1], z
        gv[0], gv[1], gv[2] = obs_x[2], obs_x[3], vz
        return global_position_int_encode_kernel(b, o, s, sysid, compid, time_boot_ms, gp, gv,
                                                 wf[_WF_HOME_Z], ypr[0],
                                                 wf[_WF_ORIGIN:_WF_ORIGIN + 4])
    ref_p = wf[_WF_REF_P:_WF_REF_P + 3]  # _K_EULERFL_CONTROL
    for i in range(3):
        ref_p[i] = tel[ref + rs * i]
    p_obs = wf[_WF_P_OBS:_WF_P_OBS + 3]
    p_obs[0] = obs_x[0]
    p_obs[1] = obs_x[1]
    p_obs[2] = z
    yd, sv, u = ws[_L_YPR_D], ws[_L_S], ws[_L_U]
    return eulerfl_control_encode_kernel(b, o, s, sysid, compid, t_usec, ref_p,
                                         wrap_pi(tel[ref + rs * 3]), tel[yd:yd + 3],
                                         tel[sv:sv + 3], tel[u:u + 4], p_obs)


@njit(cache=True)
def telemetry_tick_kernel(ws: Any, sched: Any, t: int, seq: int, t_usec: int, q: Any,
                          ypr: Any, omega: Any, acc: Any, gyro: Any, mag: Any,
                          abs_pressure_pa: float, pressure_alt_m: float,
                          temperature_degc: float, fields_updated: int, obs_x: Any, z: float,
                          vz: float, tel: Any, rotor: Any, armed: bool,
                          ekf: Any) -> tuple[int, int, int, int, int, int]:
    """One tick of ``Telemetry.due``: the schedule (``MessageIntervals.due`` on its ``sched``
    at ``t`` us, advanced here), then the frames of the due streams one after the other in the
    frame buffer of ``ws``, the i-th with sequence number ``seq + i``: ``ws[_W_OUT + i]`` is
    where the frame ends, or ``-1 - slot`` for a stream a Python builder encodes (HEARTBEAT,
    SYS_STATUS, ...). Returns (bytes written, frames, frames left to the
    builders, the earliest next due, the earliest next due of a stream
    ``telemetry_lite_kernel`` cannot encode, the earliest next due of a stream only a builder
    encodes).

    The values: ``q``, ``ypr``, ``omega`` (the core's attitude), the sensor's ``acc``,
    ``gyro``, ``mag`` and barometer (zeros without one), the observer state ``obs_x`` ([px,
    py, vx, vy]), ``z``, ``vz``, the controller's telemetry array ``tel`` (layout in ``ws``),
    ``rotor`` (the rotor command) and the EKF's state array ``ekf`` (any shorter array when it
    does not run: LOCAL_POSITION_NED then carries the observer's x, y); EXTENDED_SYS_STATE's
    landed state from ``ws``."""
    due_slots = ws[_W_SLOTS:_W_SLOTS + _MAX_STREAMS]
    if sched.shape[1] > _MAX_STREAMS:
        return 0, 0, 0, 0, 0, 0  # (the caller binds no kernel for more streams)
    k, earliest = schedule_due_kernel(sched, t, due_slots)
    o = 0
    m = 0
    nb = 0
    for j in range(k):
        slot = due_slots[j]
        c = ws[_M_CODES + slot]
        if c < 0:
            continue
        if c == _K_PY:
            ws[_W_OUT + m] = -1 - slot
            nb += 1
        else:
            o += _encode_stream(ws, c, o, (seq + m) & 0xFF, t_usec, q, ypr, omega, acc, gyro,
                                mag, abs_pressure_pa, pressure_alt_m, temperature_degc,
                                fields_updated, obs_x, z, vz, tel, rotor, armed, ekf)
            ws[_W_OUT + m] = o
        m += 1
    e2, e3 = _earliest_not_lite(ws, sched)
    return o, m, nb, earliest, e2, e3


@njit(cache=True)
def telemetry_message_kernel(ws: Any, c: int, seq: int, t_usec: int, q: Any, ypr: Any,
                             omega: Any, acc: Any, gyro: Any, mag: Any,
                             abs_pressure_pa: float, pressure_alt_m: float,
                             temperature_degc: float, fields_updated: int, obs_x: Any,
                             z: float, vz: float, tel: Any, rotor: Any, armed: bool,
                             ekf: Any) -> int:
    """The one stream of kernel code ``c`` (> 0), on request, at the start of the frame buffer
    of ``ws`` with sequence number ``seq``; its length. Inputs as ``telemetry_tick_kernel``'s;
    the schedule is not touched."""
    return _encode_stream(ws, c, 0, seq & 0xFF, t_usec, q, ypr, omega, acc, gyro, mag,
                          abs_pressure_pa, pressure_alt_m, temperature_degc, fields_updated,
                          obs_x, z, vz, tel, rotor, armed, ekf)


@njit(cache=True)
def tick_buffer(ws: Any) -> Any:
    """The frame buffer (uint8) of a tick kernel's workspace ``ws``."""
    return ws[_W_BUF:].view(np.uint8)


@njit(cache=True)
def tick_frame_end(ws: Any, i: int) -> int:
    """Where the tick's ``i``-th frame ends in ``tick_buffer(ws)`` (< 0: left to a builder)."""
    return ws[_W_OUT + i]


@njit(cache=True)
def builder_due_us(ws: Any, sched: Any) -> int:
    """The earliest next due of a stream only a builder encodes (HEARTBEAT, SYS_STATUS, ...:
    a tick kernel cannot take that tick alone); ``_NEVER_US`` for none."""
    return _earliest_not_lite(ws, sched)[1]


@njit(cache=True)
def _lite(code: int) -> bool:
    """Streams ``telemetry_lite_kernel`` takes: LOCAL_POSITION_NED and those not sent."""
    return code == _K_LOCAL_POSITION_NED or code < 0


@njit(cache=True)
def _earliest_not_lite(ws: Any, sched: Any) -> tuple[int, int]:
    """(the earliest next due of a stream the lite kernel cannot encode, of a stream only a
    builder encodes; ``_NEVER_US`` for none / disabled)."""
    e = _NEVER_US
    py = _NEVER_US
    for j in range(sched[SCHED_COUNT, 0]):
        s = sched[SCHED_ORDER, j]
        c = ws[_M_CODES + s]
        nxt = sched[SCHED_NEXT, s]
        if not _lite(c) and nxt < e:
            e = nxt
        if c == _K_PY and nxt < py:
            py = nxt
    return e, py


@njit(cache=True)
def telemetry_lite_kernel(ws: Any, sched: Any, t: int, seq: int, t_usec: int, obs_x: Any,
                          z: float, vz: float, ekf: Any) -> tuple[int, int, int, int, int, int]:
    """``telemetry_tick_kernel`` for a tick where only LOCAL_POSITION_NED is due (the 30 Hz
    stream, mostly on ticks of its own): the same frames from its few inputs, with fewer
    arguments to pass. When a stream it does not encode is due it changes nothing and returns
    frames = -1 (the caller then runs ``telemetry_tick_kernel``)."""
    for j in range(sched[SCHED_COUNT, 0]):
        s = sched[SCHED_ORDER, j]
        if t >= sched[SCHED_NEXT, s] and not _lite(ws[_M_CODES + s]):
            return 0, -1, 0, 0, 0, 0
    due_slots = ws[_W_SLOTS:_W_SLOTS + _MAX_STREAMS]
    if sched.shape[1] > _MAX_STREAMS:
        return 0, -1, 0, 0, 0, 0
    k, earliest = schedule_due_kernel(sched, t, due_slots)
    o = 0
    m = 0
    for j in range(k):
        if ws[_M_CODES + due_slots[j]] < 0:
            continue
        o += _local_position_ned(ws, o, (seq + m) & 0xFF, t_usec, obs_x, z, vz, ekf)
        ws[_W_OUT + m] = o
        m += 1
    e2, e3 = _earliest_not_lite(ws, sched)
    return o, m, 0, earliest, e2, e3


def _alias(a: np.ndarray) -> np.ndarray:
    """The same memory as the read-only view ``a``, without the flag, for the kernel to read
    (numba's dispatcher takes a slow path for read-only arrays; the kernel never writes them).
    ``a`` itself when it is not a C-contiguous view of a writable float64 array."""
    base = a.base
    if (a.flags.writeable or not a.flags.c_contiguous or not isinstance(base, np.ndarray)
            or base.dtype != _F64 or base.ndim != 1 or not base.flags.writeable
            or not base.flags.c_contiguous):
        return a
    off = (a.ctypes.data - base.ctypes.data) // 8
    rw = base[off:off + a.shape[0]]
    return rw if rw.ctypes.data == a.ctypes.data and rw.shape == a.shape else a


def _tel_layout(controller: Any) -> tuple[np.ndarray, list[int]] | None:
    """(the controller's telemetry array, its layout for the kernel) from its public live
    views (``EulerFLController.telemetry_views``), or None (no such views: the controller's
    streams are not sent)."""
    views_fn = getattr(controller, "telemetry_views", None)
    if views_fn is None:
        return None
    v = views_fn()
    try:
        base = v["u"].base
        names = ("ref_p_ned", "ref_v_ned", "ref_a_ned", "ypr_desired", "ypr_rate_desired", "s",
                 "wind_moment_estimate_frd", "u")
        if not (isinstance(base, np.ndarray) and base.dtype == _F64 and base.ndim == 1
                and base.flags.c_contiguous and all(v[k].base is base for k in names)):
            return None
        addr = base.ctypes.data

        def off(k: str) -> int:
            return int((v[k].ctypes.data - addr) // 8)

        ref, stride = off("ref_p_ned"), int(v["ref_p_ned"].strides[0] // 8)
        lay = [ref, stride, off("ypr_desired"), off("ypr_rate_desired"), off("s"),
               off("wind_moment_estimate_frd"), off("u")]
        ok = (off("ref_v_ned") == ref + 1 and off("ref_a_ned") == ref + 2
              and all(v[k].strides == (8 * stride,) for k in names[:3])
              and ref >= 0 and ref + 3 * stride < base.shape[0]
              and all(v[k].strides == (8,) and 0 <= off(k) <= base.shape[0] - v[k].shape[0]
                      for k in names[3:]))
    except (KeyError, AttributeError):
        return None
    return (base, lay) if ok else None




_CONTROLLER_CODES = frozenset({_K_POSITION_TARGET, _K_ATTITUDE_TARGET, _K_WIND_MOMENT_ESTIMATE,
                               _K_EULERFL_CONTROL})
"""Streams read from the controller's telemetry array (not sent without its views)."""
_EKF_CODES = frozenset({_K_ODOMETRY, _K_ESTIMATOR_STATUS})
"""Streams of the EKF (not sent without it)."""


def _f64(a: Any) -> Any:
    """``a`` as a C-contiguous float64 array (itself when it is one, as the core keeps them)."""
    if isinstance(a, np.ndarray) and a.dtype is _F64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)


class Telemetry:
    """The autopilot's telemetry from an ``AutopilotCore``: the streams with an encode kernel
    through ``telemetry_tick_kernel`` / ``telemetry_message_kernel``, HEARTBEAT, SYS_STATUS,
    AUTOPILOT_VERSION, HOME_POSITION, GPS_RAW_INT, MESSAGE_INTERVAL and STATUSTEXT through the
    builders below (no kernel encodes them)."""

    def __init__(self, core: AutopilotCore, codec: MavCodec, intervals: MessageIntervals) -> None:
        self.core = core
        self.codec = codec
        self.intervals = intervals
        self._ws = np.zeros(_W_N, dtype=np.int64)
        self._meta = self._ws[:_W_OUT]
        self._outi = self._ws[_W_OUT:_W_F64]
        self._wf = self._ws[_W_F64:_W_BUF].view(np.float64)
        self._buf = self._ws[_W_BUF:].view(np.uint8)
        self._buf_mv = self._buf.data
        self._outi_mv = self._outi.data
        self._zero3 = np.zeros(3)
        self._no_tel = np.zeros(0)
        self._no_ekf = np.zeros(1)
        self._ctrl: Any = None
        self._iv: MessageIntervals | None = None
        self._tel_arr: np.ndarray | None = None
        self._model: Any = None
        self._ro: tuple[Any, ...] = (None, None, None)  # read-only views and their aliases
        self._rw: tuple[Any, ...] = (None, None, None)
        self._not_lite_us = -math.inf  # (the lite kernel's window: see ``due_pairs``)
        self._seen_us = math.nan
        self.signing_refusals = 0
        """Messages the ground link refused for their signature (``autopilot.gcs_link``):
        sent in SYS_STATUS ``errors_count1`` (saturated at 65535)."""
        self._builders: dict[int, Callable[[], bytes]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
        }
        self._wf[_WF_ORIGIN:_WF_ORIGIN + 4] = core.home

    # --- scheduling -------------------------------------------------------------------------
    def due(self) -> list[bytes]:
        """Frames of every stream due now (call once per consumed frame)."""
        return [b for _, b in self.due_pairs()]

    def due_pairs(self, dest: Any = None) -> list[tuple[Any, bytes]]:
        """``due`` as ``(dest, frame)`` pairs (``GcsLink.poll``'s output: one list, not two):
        one kernel call for the schedule and the streams it encodes."""
        c = self.core
        # (``t_s * 1e6 < earliest - 0.5`` implies ``_t_us(t_s) < earliest``: nothing due)
        if c.t_s * 1e6 < self.intervals.earliest_us - 0.5:
            return []  # most frames: nothing due, nothing built
        iv = self.intervals
        t = _t_us(c.t_s)
        seq0 = self.codec.mav.seq
        if t < self._not_lite_us and iv.earliest_us == self._seen_us and iv is self._iv:
            # Only LOCAL_POSITION_NED can be due (unless the schedule changed since the last
            # kernel call: then the kernel finds out, changes nothing, and we go on below).
            total, n, nb, e, e2, _ = telemetry_lite_kernel(
                self._ws, iv.sched, t, seq0, max(0, c.t_us), c.flight.observer.state_view, c.z,
                c.vz, self._ekf_array())
            if n >= 0:
                self.kernel_ticked(e, e2)
                return self.tick_frames(total, n, nb, seq0, dest)
        q, ypr, w, acc, gyro, mag, tel = self._kernel_arrays()
        pa, alt, temp, fu = self._baro()
        # (scalars as they are: the kernel converts each as ``float``/``struct`` would)
        total, n, nb, e, e2, _ = telemetry_tick_kernel(
            self._ws, iv.sched, t, seq0, max(0, c.t_us), q, ypr, w, acc, gyro, mag, pa, alt,
            temp, fu, c.flight.observer.state_view, c.z, c.vz, tel, c.rotor_cmd, c.armed,
            self._ekf_array())
        self.kernel_ticked(e, e2)
        return self.tick_frames(total, n, nb, seq0, dest)

    def _ekf_array(self) -> Any:
        """The EKF's state array when the core runs it, else a placeholder (length 1)."""
        est = getattr(self.core, "estimator", None)
        if isinstance(est, Ekf):
            return est.kernel_arrays()[0]
        return self._no_ekf

    def _baro(self) -> tuple[float, float, float, int]:
        """The sensor's (abs pressure Pa, pressure altitude m, temperature degC, fields
        updated); zeros without a sensor."""
        s = self.core.sensor
        if s is None:
            return 0.0, 0.0, 0.0, 0
        return s.abs_pressure_pa, s.pressure_alt_m, s.temperature_degc, s.fields_updated & 0xFFFF

    def _bind(self) -> None:
        """(Re)build ``meta`` for the current controller and schedule: the controller's
        streams are not sent (code -1) when it has no telemetry views."""
        c = self.core
        iv = self.intervals
        self._ctrl = ctrl = c.flight.controller
        self._iv = iv
        lt = _tel_layout(ctrl)
        tel, lay = lt if lt is not None else (None, [0] * 7)
        self._tel_arr = tel
        codes = [_KCODES.get(m, _K_PY if m in self._builders else -1) for m in iv.slot_ids]
        if tel is None:
            codes = [-1 if k in _CONTROLLER_CODES else k for k in codes]
        if self._ekf_array() is self._no_ekf:
            codes = [-1 if k in _EKF_CODES else k for k in codes]
        if len(codes) > _MAX_STREAMS:
            raise ValueError(f"telemetry: {len(codes)} streams, at most {_MAX_STREAMS}")
        meta = [*lay, self.codec.system_id, self.codec.component_id, *codes]
        self._meta[:] = -1
        self._meta[:len(meta)] = meta

    def _kernel_arrays(self) -> tuple[Any, ...]:
        """The kernels' array inputs as the core holds them now (q, ypr, omega, the sensor's
        acc, gyro, mag, the controller's telemetry array), the workspace bound to the current
        controller and schedule; arrays of another type are copied to float64."""
        c = self.core
        if c.flight.controller is not self._ctrl or self.intervals is not self._iv:
            self._bind()
        tel = self._no_tel if self._tel_arr is None else self._tel_arr
        s = c.sensor
        if s is None:
            acc = gyro = mag = self._zero3
        else:
            acc, gyro, mag = (_f64(s.accel_frd_m_s2), _f64(s.gyro_frd_rad_s),
                              _f64(s.mag_frd_gauss))
        q, ypr, w = _f64(c.q_wxyz), _f64(c.ypr), _f64(c.omega_frd)
        if q is self._ro[0] and ypr is self._ro[1] and w is self._ro[2]:
            q, ypr, w = self._rw
        elif not q.flags.writeable:  # the estimator's live read-only views: see ``_alias``
            self._ro = (q, ypr, w)
            self._rw = q, ypr, w = _alias(q), _alias(ypr), _alias(w)
        self._wf[_WF_HOME_Z] = c.home_z
        self._ws[_W_LANDED] = landed_state(c.state)  # (EXTENDED_SYS_STATE's)
        if c.model is not self._model:  # (the divisor of ATTITUDE_TARGET's thrust)
            self._model = c.model
            self._wf[_WF_THRUST4] = 4.0 * float(c.model.rotor.max_thrust_n)
        return q, ypr, w, acc, gyro, mag, tel

    def kernel_inputs(self) -> tuple[Any, Any, tuple[Any, ...], Any] | None:
        """For a kernel that runs ``telemetry_tick_kernel`` itself, frame after frame, on the
        core's live arrays (``autopilot.sim_io.fly_frames``): (the workspace, the schedule,
        (q, ypr, omega, acc, gyro, mag, the EKF's array), the controller's telemetry array);
        None when they are
        not the core's own live arrays (or there is no sensor yet, or no telemetry views).
        Valid while the core keeps the same arrays (steady flight); the caller reports each
        tick (``kernel_ticked``)."""
        if self.core.sensor is None:
            return None
        arrays = self._kernel_arrays()
        if self._tel_arr is None or not all(
                a.flags.c_contiguous and a.flags.writeable and a.ndim == 1 for a in arrays):
            return None  # (one array type: the burst kernel is compiled for one signature)
        return self._ws, self.intervals.sched, (*arrays[:6], self._ekf_array()), arrays[6]

    def kernel_ticked(self, earliest_us: int, not_lite_us: int) -> None:
        """A tick kernel advanced the schedule: its earliest next due, and that of the streams
        ``telemetry_lite_kernel`` cannot encode."""
        self.intervals.earliest_us = self._seen_us = earliest_us
        self._not_lite_us = not_lite_us

    def tick_frames(self, total: int, n: int, nb: int, seq0: int,
                    dest: Any) -> list[tuple[Any, bytes]]:
        """The kernel's ``n`` frames as ``(dest, frame)`` (``nb`` of them left to builders)."""
        if n == 0:
            return []
        codec = self.codec
        raw = self._buf_mv[:total].tobytes()
        ends = self._outi_mv[:n].tolist()
        codec.mav.seq = (seq0 + n) & 0xFF
        if nb == 0:  # (the common case: every frame from the kernel)
            return [(dest, raw[o:e]) for o, e in zip([0, *ends[:-1]], ends, strict=True)]
        out: list[tuple[Any, bytes]] = []
        o = 0
        for i, end in enumerate(ends):
            if end > 0:
                b = raw[o:end]
                o = end
            else:  # HEARTBEAT, SYS_STATUS, ...: the builder, with this frame's sequence number
                codec.mav.seq = (seq0 + i) & 0xFF
                b = self._builders[self.intervals.slot_ids[-1 - end]]()
            out.append((dest, b))
        codec.mav.seq = (seq0 + n) & 0xFF  # (the builders moved it)
        return out

    def restart_schedule(self) -> None:
        """The clock went back (simulator restart): restart every stream at the new time."""
        iv = self.intervals
        for msg_id, interval in list(iv.intervals_us.items()):
            iv.set_interval(msg_id, interval, self.core.t_s)

    def message(self, msg_id: int, args: tuple[float, ...] = ()) -> bytes | None:
        """One message by id, None if we do not produce it (on request: the current values,
        not those of the last tick)."""
        code = _KCODES.get(msg_id)
        if code is not None:
            return self._kernel_message(code)
        b = self._builders.get(msg_id)
        if b is None:
            if msg_id == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL and args:
                mid = int(args[0])
                return self.codec.pack(mav.MAVLink_message_interval_message,
                                       mid, self.intervals.interval_us(mid))
            return None
        return b()

    def _kernel_message(self, code: int) -> bytes | None:
        """The stream of kernel code ``code`` now, through ``telemetry_message_kernel``."""
        c = self.core
        q, ypr, w, acc, gyro, mag, tel = self._kernel_arrays()
        if self._tel_arr is None and code in _CONTROLLER_CODES:
            return None
        pa, alt, temp, fu = self._baro()
        seq0 = self.codec.mav.seq
        n = telemetry_message_kernel(
            self._ws, code, seq0, max(0, c.t_us), q, ypr, w, acc, gyro, mag, pa, alt, temp, fu,
            c.flight.observer.state_view, c.z, c.vz, tel, c.rotor_cmd, c.armed,
            self._ekf_array())
        self.codec.mav.seq = (seq0 + 1) & 0xFF
        return self._buf_mv[:n].tobytes()

    def statustext(self, st: StatusText) -> bytes:
        text = st.text.encode("ascii", errors="replace")[:50]
        return self.codec.pack(mav.MAVLink_statustext_message, st.severity, text, 0, 0)

    def heartbeat(self) -> bytes:
        return self._heartbeat()

    # --- builders of the messages no kernel encodes: each returns one encoded frame
    # (MavCodec.pack, fields in pymavlink's constructor order) ---------------------------------
    def _heartbeat(self) -> bytes:
        sup = self.core.supervisor
        base, custom = mode_map.heartbeat_mode(sup.state, sup.ground_mode, sup.landing_mode)
        status = system_status(sup.state, self.core.facts())
        return self.codec.pack(mav.MAVLink_heartbeat_message, mav.MAV_TYPE_QUADROTOR,
                               mav.MAV_AUTOPILOT_PX4, base, custom, status, 3)

    def _sys_status(self) -> bytes:
        c = self.core
        present = _SENSORS | _CONTROL | _MOTORS | _AHRS | _PREARM
        enabled = present if c.armed else (_SENSORS | _AHRS | _PREARM)
        health = present
        f = c.facts()
        if not f.sensors_fresh:
            health &= ~(_SENSORS | _AHRS)
        if not c.armed and not prearm_ok(f):  # (the spec: always healthy when armed)
            health &= ~_PREARM
        if c.saturated:
            health &= ~_MOTORS
        return self.codec.pack(mav.MAVLink_sys_status_message,
                               present, enabled, health, 0, 65535, -1, -1, 0, 0,
                               min(self.signing_refusals, 65535), 0, 0, 0, 0, 0, 0)

    def _home_position(self) -> bytes:
        """HOME_POSITION: where the vehicle armed (the navigation estimate then), geodetic
        and local NED; no approach vector."""
        c = self.core
        n, e, d = (float(x) for x in c.home_ned)
        lat, lon, alt = ned_to_wire(n, e, d, c.origin)
        return self.codec.pack(mav.MAVLink_home_position_message, lat, lon, alt, n, e, d,
                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, max(0, c.t_us))

    def _gps_raw_int(self) -> bytes:
        """GPS_RAW_INT: the last HIL_GPS fix received, at the wire: position about the origin
        (degE7, mm AMSL), eph/epv (cm, as received), ground speed (cm/s) and course over
        ground (cdeg, 0..35999) of its NED velocity, its satellites; fix type 1 (NO_FIX) for a
        receiver without a fix. Before the first fix: NO_GPS and the spec's unknown values."""
        fix = self.core.gps_fix()
        if fix is None:
            return self.codec.pack(mav.MAVLink_gps_raw_int_message, 0, mav.GPS_FIX_TYPE_NO_GPS,
                                   0, 0, 0, _U16_UNKNOWN, _U16_UNKNOWN, _U16_UNKNOWN,
                                   _U16_UNKNOWN, 255, *_GPS_EXT)
        lat, lon, alt = ned_to_wire(fix.p_ned_m[0], fix.p_ned_m[1], fix.p_ned_m[2],
                                    self.core.origin)
        vn, ve = float(fix.v_ned_m_s[0]), float(fix.v_ned_m_s[1])
        vel = min(m_s_to_cm_s(math.hypot(vn, ve)), _U16_UNKNOWN - 1)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000
        return self.codec.pack(mav.MAVLink_gps_raw_int_message, fix.time_usec,
                               max(int(mav.GPS_FIX_TYPE_NO_FIX), fix.fix_type), lat, lon, alt,
                               _u16(fix.hdop * 100.0), _u16(fix.vdop * 100.0), vel, cog,
                               min(fix.satellites_visible, 254), *_GPS_EXT)

    def _autopilot_version(self) -> bytes:
        sys_id = int(self.core.params.get("MAV_SYS_ID"))
        return self.codec.pack(
            mav.MAVLink_autopilot_version_message,
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            sys_id, [0] * 18)


_U16_UNKNOWN = 65535  # a uint16 field's "unknown" (GPS_RAW_INT)
_GPS_EXT = (0, 0, 0, 0, 0, 0)  # GPS_RAW_INT's extensions: alt_ellipsoid, accuracies, yaw unknown


def _u16(x: float) -> int:
    """``x`` rounded into uint16, 65535 (unknown) when not finite or too large."""
    return round(x) if math.isfinite(x) and 0.0 <= x < _U16_UNKNOWN else _U16_UNKNOWN


def is_airborne(state: State) -> bool:
    return state not in (State.DISARMED, State.ARMED_IDLE)
