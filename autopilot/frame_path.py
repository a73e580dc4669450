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

# The kernel's two buffers (one argument each: every array argument costs the dispatcher an
# unboxing, ~0.15 us). ``ck`` (int64): in, the core's clock and the queue's stamps (us) and the
# reply's sequence number; out, the frame's integers.
(CK_LAST_T, CK_NEXT_CTRL, CK_LAST_CTRL, CK_NEXT_STAMP, CK_LAST_SP, CK_OF_LOSS, CK_ACTIVE_T,
 CK_SEQ, CK_SYSID, CK_COMPID, CK_MODE, CK_FLAGS,
 CK_T_TRUTH, CK_T_US, CK_FU, CK_SID, CK_EST_ST, CK_MIX_FLAGS, CK_N_TX,
 CK_NXT_OK, CK_NEXT2_STAMP, CK_ACTIVATED) = range(22)
CK_N = 22
# ``fb`` (float64): in, thresholds, the FOH step the controller is set up for and the active
# setpoint; out, the frame's floats; and arrays the core reads as its own (views of ``fb``).
(FB_HOME_Z, FB_Z_TOL, FB_VZ_TOL, FB_U1_LANDED, FB_FOH_DT, FB_SENS_TO_US, FB_INV_MASS,
 FB_ACT_YAW, FB_ACT_YAW_RATE, FB_Z, FB_VZ, FB_SP_YAW,
 FB_ABS_P, FB_DIFF_P, FB_PALT, FB_TEMP, FB_IAS, FB_TAS) = range(18)
FB_ACT_P = 18  # (3) active setpoint position, NED m
FB_ACT_V = 21  # (3) its velocity
FB_SP_P = 24  # (3) the setpoint evaluated at this tick (the core's Setpoint.p_ned)
FB_SP_V = 27  # (3) (Setpoint.v_ned)
FB_TRUTH_YPR = 30  # (3) truth attitude (--estimator truth)
FB_TRUTH_YPR_RATE = 33  # (3)
FB_ROTOR_CMD = 36  # (4) the core's rotor_cmd
FB_U = 40  # (4) the core's u (achieved)
FB_NXT_P = 44  # (3) the next queued setpoint, when activating it is plain (CK_NXT_OK)
FB_NXT_V = 47  # (3)
FB_NXT_YAW, FB_NXT_YAW_RATE = 50, 51
FB_N = 52


@njit(cache=True)
def truth_attitude(q_wxyz: F64Array, omega_frd: F64Array, ypr: F64Array,
                   ypr_rate: F64Array) -> None:
    """``ypr`` from the true quaternion and ``ypr_rate = N(ypr) omega_frd`` (eq. 1), in place
    (``--estimator truth``)."""
    ypr_from_quat_wxyz_into(q_wxyz, ypr)
    ypr_rate[:] = N_from_ypr(ypr) @ omega_frd


@njit(cache=True)
def steady_frame_kernel(
    rx: Any, n: int, rx_f: F64Array, home: F64Array, f32: Any, tx: Any,
    onboard: bool, S: F64Array, prm: F64Array, ck: Any, fb: F64Array,
    meas: F64Array, foh: F64Array, par: F64Array, st: F64Array, tel: F64Array, u: F64Array,
    mix_ws: F64Array, obs_x: F64Array,
) -> int:
    """One frame (see the module doc); the return code, the frame's values in ``ck``/``fb``."""
    (ok, t_truth, t_us, fu, sid, abs_p, diff_p, palt, temp, ias,
     tas) = lockstep_frame_kernel(rx, n, ck[CK_LAST_T], rx_f, home, f32)
    if not ok:
        return NOT_DECODED
    ck[CK_T_TRUTH] = t_truth
    ck[CK_T_US] = t_us
    ck[CK_FU] = fu
    ck[CK_SID] = sid
    ck[CK_EST_ST] = 0
    ck[CK_MIX_FLAGS] = 0
    ck[CK_N_TX] = 0
    ck[CK_ACTIVATED] = 0
    fb[FB_ABS_P] = abs_p
    fb[FB_DIFF_P] = diff_p
    fb[FB_PALT] = palt
    fb[FB_TEMP] = temp
    fb[FB_IAS] = ias
    fb[FB_TAS] = tas
    # what the Python path would do differently at this frame, before anything changes
    last_t = ck[CK_LAST_T]
    if (last_t < 0 or t_us < ck[CK_NEXT_CTRL] or ck[CK_LAST_CTRL] < 0
            or t_us - ck[CK_LAST_SP] > ck[CK_OF_LOSS]
            or (t_us - ck[CK_LAST_CTRL]) * 1e-6 != fb[FB_FOH_DT]):
        return DECODED
    # a queued setpoint due at this frame: taken here when it is the only one due and its
    # activation is a plain assignment (the caller then activates it in the queue)
    activate = t_us >= ck[CK_NEXT_STAMP]
    if activate and (ck[CK_NXT_OK] == 0 or t_us >= ck[CK_NEXT2_STAMP]):
        return DECODED
    # estimate (AutopilotCore._estimate)
    t_s = t_us * 1e-6
    dt_s = (t_us - last_t) * 1e-6
    if onboard:
        est_st = _step_kernel(S, prm, t_s, dt_s, rx_f[19:22], rx_f[16:19], rx_f[22:25],
                              (fu & HIL_SENSOR_UPDATED_MAG) != 0, palt,
                              (fu & HIL_SENSOR_UPDATED_PRESSURE_ALT) != 0)
        ck[CK_EST_ST] = est_st
        fresh = (est_st & STATUS_INITIALIZED) != 0 and (est_st & STATUS_HEALTHY) != 0
        z = S[_X]
        vz = S[_X + 1]
        ypr = S[_YPR:_YPR + 3]
        ypr_rate = S[_YPRD:_YPRD + 3]
        omega = S[_W:_W + 3]
    else:
        ypr = fb[FB_TRUTH_YPR:FB_TRUTH_YPR + 3]
        ypr_rate = fb[FB_TRUTH_YPR_RATE:FB_TRUTH_YPR_RATE + 3]
        truth_attitude(rx_f[0:4], rx_f[4:7], ypr, ypr_rate)
        d = t_us - t_truth
        fresh = d >= 0 and d <= fb[FB_SENS_TO_US]
        z = rx_f[9]
        vz = rx_f[12]
        omega = rx_f[4:7]
    fb[FB_Z] = z
    fb[FB_VZ] = vz
    # the facts stay (sensors fresh, setpoints fresh, not landed, no takeoff)
    if (not fresh or (abs(z - fb[FB_HOME_Z]) < fb[FB_Z_TOL] and abs(vz) < fb[FB_VZ_TOL]
                      and fb[FB_U] < fb[FB_U1_LANDED])):
        return ESTIMATED
    # control (AutopilotCore.control_tick, SetpointQueue.evaluate, FlightCore.step_inplace)
    if activate:
        for i in range(6):  # p, v, yaw, yaw rate of the next become the active setpoint's
            fb[FB_ACT_P + i] = fb[FB_NXT_P + i]
        fb[FB_ACT_YAW] = fb[FB_NXT_YAW]
        fb[FB_ACT_YAW_RATE] = fb[FB_NXT_YAW_RATE]
        ck[CK_ACTIVE_T] = ck[CK_NEXT_STAMP]
        ck[CK_ACTIVATED] = 1
    dt = (t_us - ck[CK_LAST_CTRL]) * 1e-6
    sp_p = fb[FB_SP_P:FB_SP_P + 3]
    sp_v = fb[FB_SP_V:FB_SP_V + 3]
    act_yaw_rate = fb[FB_ACT_YAW_RATE]
    yaw = _foh_into(sp_p, sp_v, fb[FB_ACT_P:FB_ACT_P + 3], fb[FB_ACT_V:FB_ACT_V + 3],
                    fb[FB_ACT_YAW], act_yaw_rate, (t_us - ck[CK_ACTIVE_T]) * 1e-6)
    fb[FB_SP_YAW] = yaw
    mflags = _euler_fl_core_tick(meas, ypr, ypr_rate, omega, z, vz, sp_p, yaw, sp_v,
                                 act_yaw_rate, dt, foh, par, st, tel, u, mix_ws, obs_x,
                                 fb[FB_INV_MASS])
    ck[CK_MIX_FLAGS] = mflags
    if mflags < 0:  # u not finite: the caller raises, as the Python path does
        return FLOWN
    rotor_cmd = fb[FB_ROTOR_CMD:FB_ROTOR_CMD + 4]
    for i in range(4):
        rotor_cmd[i] = mix_ws[_WS_CMD + i]
        fb[FB_U + i] = mix_ws[_WS_UA + i]
    ck[CK_N_TX] = hil_actuator_controls_encode_kernel(
        tx, ck[CK_SEQ], ck[CK_SYSID], ck[CK_COMPID], t_us, rotor_cmd, ck[CK_MODE],
        ck[CK_FLAGS], f32)
    return FLOWN
