"""The autopilot's steady-flight frame in one kernel call. Pure: no sockets, no clocks.

In lockstep most frames are alike: the vehicle flies offboard, the supervisor has nothing to
do, the active setpoint stays active, the controller runs. For those frames
``steady_frame_kernel`` does in one call what ``AutopilotCore.on_truth`` / ``on_sensor`` /
``control_tick`` and the reply encoder do through a dozen Python calls: it decodes the datagram
(``lockstep_frame_kernel``), runs the estimator (``_step_kernel``, or the truth attitude), checks
that none of the supervisor's facts changed, evaluates the setpoint (``_foh_into``), runs the
controller, mixer and observer (``_euler_fl_core_tick``) and encodes HIL_ACTUATOR_CONTROLS
(``hil_actuator_controls_encode_kernel``). Every step is the kernel the Python path calls, with
the same arguments, so the numbers and bytes are the same (tests/test_frame_path.py flies both
paths and compares them).

It stops early, with nothing of the core written beyond what its return code says, as soon as
the frame is not a steady one, and the caller continues on the general path:

- ``NOT_DECODED``: not the common datagram (or not a new frame): nothing was written.
- ``DECODED``: the frame is decoded into ``rx_f`` (and the returned scalars); nothing else.
  (A control tick that is not due, a setpoint that becomes active at this frame, a step in
  the control period, a setpoint stream that goes stale at this frame.)
- ``ESTIMATED``: decoded and the estimator has run; the facts may change (estimate not fresh,
  a landed candidate): the supervisor must look at this frame before control.
- ``FLOWN``: everything done; the reply is ``tx[:n_tx]``.
"""

from __future__ import annotations

from typing import Any

from numba import njit

from autopilot.core import _euler_fl_core_tick
from autopilot.estimator import (
    _W,
    _X,
    _YPR,
    _YPRD,
    STATUS_HEALTHY,
    STATUS_INITIALIZED,
    _step_kernel,
)
from autopilot.mixer import _WS_CMD, _WS_UA
from autopilot.offboard import _foh_into
from protocols.kinematics import N_from_ypr, ypr_from_quat_wxyz_into
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_MAG,
    HIL_SENSOR_UPDATED_PRESSURE_ALT,
    hil_actuator_controls_encode_kernel,
    lockstep_frame_kernel,
)
from protocols.types import F64Array

NOT_DECODED, DECODED, ESTIMATED, FLOWN = 0, 1, 2, 3

# ``clock`` (int64) layout, in: the core's clock and the queue's stamps, us
CK_LAST_T, CK_NEXT_CTRL, CK_LAST_CTRL, CK_NEXT_STAMP, CK_LAST_SP, CK_OF_LOSS, CK_ACTIVE_T = range(7)
CK_N = 7
# ``lim`` (float64) layout, in: thresholds and the FOH step the controller is set up for
LM_HOME_Z, LM_Z_TOL, LM_VZ_TOL, LM_U1_LANDED, LM_FOH_DT, LM_SENS_TO_US, LM_INV_MASS = range(7)
LM_N = 7
# ``out`` (float64) layout, out: the estimate and the setpoint's yaw
OUT_Z, OUT_VZ, OUT_SP_YAW = range(3)
OUT_N = 3


@njit(cache=True)
def truth_attitude(q_wxyz: F64Array, omega_frd: F64Array, ypr: F64Array,
                   ypr_rate: F64Array) -> None:
    """``ypr`` from the true quaternion and ``ypr_rate = N(ypr) omega_frd`` (eq. 1), in place
    (``--estimator truth``)."""
    ypr_from_quat_wxyz_into(q_wxyz, ypr)
    ypr_rate[:] = N_from_ypr(ypr) @ omega_frd


@njit(cache=True)
def steady_frame_kernel(
    rx: Any, n: int, rx_f: F64Array, home: F64Array, f32: Any,
    onboard: bool, S: F64Array, prm: F64Array, truth_ypr: F64Array, truth_ypr_rate: F64Array,
    clock: Any, lim: F64Array,
    act_p: F64Array, act_v: F64Array, act_yaw: float, act_yaw_rate: float,
    sp_p: F64Array, sp_v: F64Array,
    meas: F64Array, foh: F64Array, par: F64Array, st: F64Array, tel: F64Array, u: F64Array,
    mix_ws: F64Array, obs_x: F64Array, rotor_cmd: F64Array, u_achieved: F64Array, out: F64Array,
    tx: Any, seq: int, sysid: int, compid: int, mode: int, flags_word: int,
) -> tuple[int, int, int, int, int, float, float, float, float, float, float, int, int, int]:
    """One frame (see the module doc). Returns (code, truth time_usec, sensor time_usec,
    fields_updated, sensor id, abs_pressure_pa, diff_pressure_pa, pressure_alt_m,
    temperature_degc, ind_airspeed, true_airspeed, estimator status, mixer flags, reply length)."""
    (ok, t_truth, t_us, fu, sid, abs_p, diff_p, palt, temp, ias,
     tas) = lockstep_frame_kernel(rx, n, clock[CK_LAST_T], rx_f, home, f32)
    if not ok:
        return (NOT_DECODED, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0)
    dec = (t_truth, t_us, fu, sid, abs_p, diff_p, palt, temp, ias, tas)
    # what the Python path would do differently at this frame, before anything changes
    last_t = clock[CK_LAST_T]
    if (last_t < 0 or t_us < clock[CK_NEXT_CTRL] or clock[CK_LAST_CTRL] < 0
            or t_us >= clock[CK_NEXT_STAMP]
            or t_us - clock[CK_LAST_SP] > clock[CK_OF_LOSS]
            or (t_us - clock[CK_LAST_CTRL]) * 1e-6 != lim[LM_FOH_DT]):
        return (DECODED,) + dec + (0, 0, 0)
    # estimate (AutopilotCore._estimate)
    t_s = t_us * 1e-6
    dt_s = (t_us - last_t) * 1e-6
    est_st = 0
    if onboard:
        est_st = _step_kernel(S, prm, t_s, dt_s, rx_f[19:22], rx_f[16:19], rx_f[22:25],
                              (fu & HIL_SENSOR_UPDATED_MAG) != 0, palt,
                              (fu & HIL_SENSOR_UPDATED_PRESSURE_ALT) != 0)
        fresh = (est_st & STATUS_INITIALIZED) != 0 and (est_st & STATUS_HEALTHY) != 0
        z = S[_X]
        vz = S[_X + 1]
        ypr = S[_YPR:_YPR + 3]
        ypr_rate = S[_YPRD:_YPRD + 3]
        omega = S[_W:_W + 3]
    else:
        truth_attitude(rx_f[0:4], rx_f[4:7], truth_ypr, truth_ypr_rate)
        d = t_us - t_truth
        fresh = d >= 0 and d <= lim[LM_SENS_TO_US]
        z = rx_f[9]
        vz = rx_f[12]
        ypr = truth_ypr
        ypr_rate = truth_ypr_rate
        omega = rx_f[4:7]
    out[OUT_Z] = z
    out[OUT_VZ] = vz
    # the facts stay (sensors fresh, setpoints fresh, not landed, no takeoff)
    if (not fresh or (abs(z - lim[LM_HOME_Z]) < lim[LM_Z_TOL] and abs(vz) < lim[LM_VZ_TOL]
                      and u_achieved[0] < lim[LM_U1_LANDED])):
        return (ESTIMATED,) + dec + (est_st, 0, 0)
    # control (AutopilotCore.control_tick, SetpointQueue.evaluate, FlightCore.step_inplace)
    dt = (t_us - clock[CK_LAST_CTRL]) * 1e-6
    yaw = _foh_into(sp_p, sp_v, act_p, act_v, act_yaw, act_yaw_rate,
                    (t_us - clock[CK_ACTIVE_T]) * 1e-6)
    out[OUT_SP_YAW] = yaw
    mflags = _euler_fl_core_tick(meas, ypr, ypr_rate, omega, z, vz, sp_p, yaw, sp_v,
                                 act_yaw_rate, dt, foh, par, st, tel, u, mix_ws, obs_x,
                                 lim[LM_INV_MASS])
    if mflags < 0:  # u not finite: the caller raises, as the Python path does
        return (FLOWN,) + dec + (est_st, mflags, 0)
    for i in range(4):
        rotor_cmd[i] = mix_ws[_WS_CMD + i]
        u_achieved[i] = mix_ws[_WS_UA + i]
    k = hil_actuator_controls_encode_kernel(tx, seq, sysid, compid, t_us, rotor_cmd, mode,
                                            flags_word, f32)
    return (FLOWN,) + dec + (est_st, mflags, k)
