"""The autopilot's per-frame computation, written once and compiled. Pure: no sockets, clocks.

One simulator frame (HIL_STATE_QUATERNION + HIL_SENSOR) goes through four stages, each one
kernel; ``frame`` runs them all on a datagram and encodes the reply:

1. ``frame_estimate``: the new frame's clock, the estimate (``estimator.step_kernel`` on the
   IMU, mag and baro, ``ekf.ekf_step_kernel`` on those, the HIL_GPS and the
   VISION_POSITION_ESTIMATE (``ekf.ekf_put_vision``), or the truth
   attitude), and the facts the supervisor needs (estimate fresh, landed, takeoff altitude
   reached, setpoints fresh, navigation not lost, estimator not diverging); a step of the
   position the closed x/y loop flies on (an EKF reset, the estimate back after the
   observer's dead reckoning) moves the setpoints generated from it (``xy_reset``). ``EV_POLL`` when
   the supervisor must look at this frame (a fact changed, a state that polls every frame, a
   state not polled yet).
2. ``frame_tick_begin``: the control deadline (the first frame at or after each deadline runs
   the controller; the deadline then moves one period on, or past this frame).
3. ``frame_select``: the setpoint of the supervisor's state (OFFBOARD: the queue's active
   setpoint, queued ones activated at their stamp, first-order hold; HOLD / OFFBOARD_LOST /
   TAKEOFF: the hold point; MISSION / RTL / a reposition in HOLD: the hold point moving along
   a leg to its target, EV_ARRIVED once the position the controller flies on is within the
   target's acceptance radius for its hold time; POSCTL: the hold point moving with the
   velocity the MANUAL_CONTROL sticks command (``posctl_setpoint``), still when they are
   centred; LANDING: the hold point with z ramping down;
   DISARMED, ARMED_IDLE, FAILSAFE, offboard on the ground: a fixed output and no controller).
4. ``frame_step``: controller, mixer, observer (``core.euler_fl_core_tick``, the x/y loop
   closed on the record's navigation estimate ``nav_*`` when the controller closes it), the
   saturation episode.

A stage returns an event code when Python must decide (a supervisor poll, a controller reset,
an attitude setpoint, a controller that is not a kernel, a STATUSTEXT); ``AutopilotCore``
handles it and continues with the next stage: the same kernels, whichever way a frame came
in. The state is one record per core (``FRAME_DTYPE``), the setpoint queue's record
(``offboard.QUEUE_DTYPE``) and each law's own arrays (estimator, controller, mixer, observer).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from autopilot.control.euler_fl import shift_reference_xy
from autopilot.core import (
    MEAS_P_NED,
    MEAS_SHIFT,
    XY_SRC_INDEX,
    XY_SRC_NAV,
    XY_SRC_OBSERVER,
    euler_fl_core_tick,
)
from autopilot.ekf import (
    DIVERGED,
    N_GPS_RESET,
    NAV_LOST,
    NAV_VALID,
    S_COUNTS,
    S_NAV_P_NE,
    S_NAV_V_NE,
    S_P_NED,
    S_RESET_D_NE,
    S_V_NED,
    ekf_put_vision,
    ekf_step_kernel,
)
from autopilot.estimator import (
    S_OMEGA,
    S_VZ,
    S_YPR,
    S_YPR_RATE,
    S_Z,
    STATUS_HEALTHY,
    STATUS_INITIALIZED,
    step_kernel,
)
from autopilot.mixer import WS_ROTOR_CMD, WS_U_ACHIEVED
from autopilot.offboard import KIND_ATTITUDE, queue_evaluate, queue_fresh
from protocols.kinematics import N_from_ypr, ypr_from_quat_wxyz_into
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_MAG,
    HIL_SENSOR_UPDATED_PRESSURE_ALT,
    LOCKSTEP_GPS,
    LOCKSTEP_RX_FLOATS,
    LOCKSTEP_VISION,
    MAV_MODE_FLAG_SAFETY_ARMED,
    hil_actuator_controls_encode_kernel,
    lockstep_frame_kernel,
)
from protocols.types import F64Array
from protocols.vehicle import GRAVITY_M_S2

# Supervisor states as the kernels see them (``state_machine.State``, in this order).
(S_DISARMED, S_ARMED_IDLE, S_TAKEOFF, S_FLYING, S_HOLD, S_OFFBOARD_LOST, S_LANDING,
 S_FAILSAFE, S_MISSION, S_RTL, S_POSCTL) = range(11)

IDLE_CMD = 0.1
"""Normalized rotor command while armed on the ground (motors spinning, far below lift-off)."""
TAKEOFF_TRIGGER_M = 0.2
TAKEOFF_TRIGGER_VZ_M_S = 0.3
"""Offboard entered on the ground: the rotors idle (the controller does not run, so nothing
integrates against the ground) until a setpoint asks to climb more than ``TAKEOFF_TRIGGER_M``
above home or faster than ``TAKEOFF_TRIGGER_VZ_M_S``; the controller starts at rest at that tick
(PX4's offboard takeoff handling works the same way)."""
LAND_SPEED_M_S = 0.5
LAND_BELOW_GROUND_M = 1.0
LANDED_Z_TOL_M = 0.1
LANDED_VZ_M_S = 0.1
LANDED_THRUST_FRAC = 0.7
LANDED_TIME_S = 1.0
LANDED_ACCEL_TOL = 0.3  # m/s^2
LANDED_GYRO_RAD_S = 0.05
TAKEOFF_TOL_M = 0.1
MC_ALT_RAD_M = 0.8
"""A target is reached only within this height of it (PX4's NAV_MC_ALT_RAD default)."""
TAKEOFF_VZ_M_S = 0.2
POSCTL_LEASH_M = 2.0
"""Position mode: the hold point stays within this distance (horizontal, and vertical) of the
position the controller flies on, so that centred sticks stop the vehicle near where it is
even when it lagged behind the commanded velocity."""
SATURATION_CLEAR_S = 1.0
"""A saturation episode ends after this long without saturation (one STATUSTEXT per episode)."""

# Stage results. ``frame`` returns DONE (reply in tx[:n_tx]), NOT_DECODED (not the plain
# datagram of a new frame: nothing written), or the stage it stopped after, with its events.
DONE, NOT_DECODED = 0, 1
AT_ESTIMATE, AT_RETUNE, AT_SELECT, AT_STEP = 0x100, 0x200, 0x300, 0x400
AT_MASK = 0xF00
# frame_estimate's events
EV_POLL, EV_REJECT, EV_EST_INIT = 1, 2, 4
# frame_tick_begin
NO_TICK, TICK = 0, 1
# frame_select: what comes next (OUTPUT: the output is set, no controller this tick);
# EV_ARRIVED: the hold point's target was reached (and held) with ``nav_check`` set
OUTPUT, STEP, EV_RESET, EV_PYSTEP, EV_ATTITUDE, EV_ARRIVED = 0, 1, 2, 4, 8, 16
# frame_step
EV_SATURATION, EV_BAD_U = 1, 2

FRAME_DTYPE = np.dtype([
    # clock (us of the simulator's time_usec)
    ("t_us", np.int64), ("period_us", np.int64), ("next_ctrl_us", np.int64),
    ("last_ctrl_us", np.int64), ("dt_s", np.float64), ("t_truth_us", np.int64),
    ("sens_to_us", np.float64), ("of_loss_us", np.int64),
    # the frame as received: rx_f as ``lockstep_frame_kernel`` lays it out (truth, sensor)
    ("rx_f", np.float64, (LOCKSTEP_RX_FLOATS,)), ("has_sensor", np.int64), ("fu", np.int64),
    ("sid", np.int64), ("abs_p", np.float64), ("diff_p", np.float64), ("palt", np.float64),
    ("temp", np.float64), ("ias", np.float64), ("tas", np.float64),
    # estimate: z, vz (NED m, m/s); truth attitude; the estimator's status bits
    ("onboard", np.int64), ("est_st", np.int64), ("est_live", np.int64), ("z", np.float64),
    ("vz", np.float64), ("truth_ypr", np.float64, (3,)), ("truth_ypr_rate", np.float64, (3,)),
    ("held_q", np.float64, (4,)), ("held_ypr", np.float64, (3,)),
    ("held_ypr_rate", np.float64, (3,)), ("held_omega", np.float64, (3,)),
    # navigation estimate (NED m, m/s; nav_valid 1 when usable): the truth with
    # ``--estimator truth``, with ``--estimator ekf`` the EKF's output predictor's horizontal
    # position and velocity and its state's down ones (1 while
    # GPS-aided and healthy); what the closed x/y loop uses. ``gps_new``: a HIL_GPS in rx_f
    # not yet taken by the EKF; ``vis_new``: a VISION_POSITION_ESTIMATE there
    # ``gps_seen``: a HIL_GPS was ever received (its values stay in rx_f: GPS_RAW_INT)
    ("ekf", np.int64), ("gps_new", np.int64), ("gps_seen", np.int64), ("vis_new", np.int64),
    ("nav_p_ned", np.float64, (3,)),
    ("nav_v_ned", np.float64, (3,)), ("nav_valid", np.int64),
    # supervisor: its state (S_*), the state of the last quiet poll (-1: poll), the facts
    ("state", np.int64), ("poll_state", np.int64), ("f_sensors", np.int64),
    ("f_setpoints", np.int64), ("f_landed", np.int64), ("f_reached", np.int64),
    ("f_nav", np.int64), ("f_est", np.int64), ("f_manual", np.int64),
    ("landed_timing", np.int64), ("landed_since_s", np.float64), ("sensor_lost", np.int64),
    ("home_z", np.float64), ("takeoff_alt_m", np.float64), ("u1_landed_n", np.float64),
    # setpoint modes: hold point, landing ramp, attitude mode, offboard on the ground
    ("hold_p", np.float64, (3,)), ("hold_yaw", np.float64), ("land_z0", np.float64),
    ("land_t0", np.float64), ("att_mode", np.int64), ("ground_idle", np.int64),
    ("retune_pending", np.int64),
    # a leg: the hold point moving from leg_p0 to hold_p at leg_speed (m/s) from leg_t0 (s);
    # nav_check: report arrival within acc_rad_m (horizontal) and MC_ALT_RAD_M, held for
    # arrive_hold_s, of the position the controller flies on
    ("leg", np.int64), ("leg_p0", np.float64, (3,)), ("leg_t0", np.float64),
    ("leg_speed", np.float64), ("nav_check", np.int64), ("acc_rad_m", np.float64),
    ("arrive_hold_s", np.float64), ("arrive_timing", np.int64), ("arrive_since_s", np.float64),
    # position mode: the sticks (forward, right, up, yaw right in [-1, 1], ``autopilot.manual``)
    # accepted last at man_t_us (-1: never), fresh for man_loss_us (COM_RC_LOSS_T); the
    # velocities at full stick (MPC_VEL_MANUAL, MPC_Z_VEL_MAX_UP, _DN m/s; MPC_MAN_Y_MAX rad/s)
    ("man_sticks", np.float64, (4,)), ("man_t_us", np.int64), ("man_loss_us", np.int64),
    ("man_limits", np.float64, (4,)),
    # the tick's setpoint (NED m, m/s, rad, rad/s; attitude ypr rad, thrust N)
    ("sp_p", np.float64, (3,)), ("sp_v", np.float64, (3,)), ("sp_yaw", np.float64),
    ("sp_yaw_rate", np.float64), ("sp_att", np.float64, (3,)),
    # outputs: rotor commands (0..1), achieved u (N, N, N, N m), failsafe output
    ("rotor_cmd", np.float64, (4,)), ("u", np.float64, (4,)), ("safe_cmd", np.float64, (4,)),
    # the x/y loop: where the last tick's x/y came from (core.XY_SRC_*)
    ("xy_src", np.int64),
    # steps of the position the closed x/y loop flies on (``xy_reset``): hold_abs 1 when
    # hold_p is a target in the world (a mission item, home, a reposition; not moved by a
    # step); the EKF's reset count and step last seen; the steps taken (count, last N, E m)
    ("hold_abs", np.int64), ("xy_reset_n", np.float64), ("xy_reset_d", np.float64, (2,)),
    ("xy_step_n", np.int64), ("xy_step_ne", np.float64, (2,)),
    ("safe_u1_n", np.float64), ("mix_flags", np.int64), ("saturated", np.int64),
    ("sat_episode", np.int64), ("sat_clear_us", np.int64), ("ctrl_ticks", np.int64),
    # the controller kernel: 1 when it runs in frame_step; the FOH step it is set up for
    ("kernel_ctrl", np.int64), ("foh_dt", np.float64), ("inv_mass", np.float64),
    # the reply (HIL_ACTUATOR_CONTROLS): sequence, ids, flags, length of the last encoded
    ("seq", np.int64), ("sysid", np.int64), ("compid", np.int64), ("reply_flags", np.int64),
    ("n_tx", np.int64),
], align=True)
"""The frame's state record (one element per core): named fields, SI units."""


def new_frame_state(period_us: int) -> np.ndarray:
    """A record at rest: no frame yet, disarmed."""
    fs = np.zeros(1, FRAME_DTYPE)
    r = fs[0]
    r["t_us"] = -1
    r["period_us"] = period_us
    r["last_ctrl_us"] = -1
    r["t_truth_us"] = -1
    r["rx_f"][0] = 1.0  # (a unit quaternion before the first truth)
    r["held_q"][0] = 1.0
    r["poll_state"] = -1
    r["compid"] = 1
    r["f_nav"] = 1
    r["f_est"] = 1
    r["man_t_us"] = -1
    return fs


@njit(cache=True)
def truth_attitude(q_wxyz: F64Array, omega_frd: F64Array, ypr: F64Array,
                   ypr_rate: F64Array) -> None:
    """``ypr`` from the true quaternion and ``ypr_rate = N(ypr) omega_frd`` (eq. 1), in place
    (``--estimator truth``)."""
    ypr_from_quat_wxyz_into(q_wxyz, ypr)
    ypr_rate[:] = N_from_ypr(ypr) @ omega_frd


@njit(cache=True)
def _landed(r: Any, fresh: bool, t_s: float) -> bool:
    """Landed (PX4-like): on the ground states are landed; with a trusted estimate, within
    ``LANDED_Z_TOL_M`` of home, ``|vz| < LANDED_VZ_M_S`` and ``u1 < LANDED_THRUST_FRAC`` of
    hover thrust; in FAILSAFE or with a stale estimate, specific force within
    ``LANDED_ACCEL_TOL`` of g and rates below ``LANDED_GYRO_RAD_S``; for ``LANDED_TIME_S``."""
    st = r.state
    if st in (S_DISARMED, S_ARMED_IDLE):
        r.landed_timing = 0
        return True
    if st == S_FAILSAFE or not fresh:
        f = r.rx_f[16:19]
        g = r.rx_f[19:22]
        fn = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        gn = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
        ok = (r.has_sensor != 0 and abs(fn - GRAVITY_M_S2) < LANDED_ACCEL_TOL
              and gn < LANDED_GYRO_RAD_S)
    else:
        ok = (abs(r.z - r.home_z) < LANDED_Z_TOL_M and abs(r.vz) < LANDED_VZ_M_S
              and r.u[0] < r.u1_landed_n)
    if not ok:
        r.landed_timing = 0
        return False
    if r.landed_timing == 0:
        r.landed_timing = 1
        r.landed_since_s = t_s
    return t_s - r.landed_since_s >= LANDED_TIME_S


@njit(cache=True)
def _shift_xy(fs: Any, qs: Any, st: F64Array, dn: float, de: float, dvn: float,
              dve: float) -> None:
    """Move every position setpoint the autopilot generated from the estimate by (dn, de)
    (NED m): the hold point unless it is a target in the world (``hold_abs``), a leg's start,
    the offboard queue's base, the controller's reference filter (its x and y, and their
    rates by the velocity's step (dvn, dve) m/s; so the x/y errors it feeds back are
    unchanged at this instant, the filter brings the reference back to the setpoint, and a
    world target that did not move is approached through the filter, not as a step)."""
    r = fs[0]
    if r.hold_abs == 0:
        r.hold_p[0] += dn
        r.hold_p[1] += de
    if r.leg != 0:
        r.leg_p0[0] += dn
        r.leg_p0[1] += de
    q = qs[0]
    q.base_p[0] += dn
    q.base_p[1] += de
    if r.kernel_ctrl != 0:
        shift_reference_xy(st, dn, de, dvn, dve)
    r.xy_step_n += 1
    r.xy_step_ne[0] = dn
    r.xy_step_ne[1] = de


@njit(cache=True)
def xy_reset(fs: Any, S: F64Array, qs: Any, meas: F64Array, st: F64Array,
             obs_x: F64Array) -> None:
    """Keep the vehicle still across a step of the position the closed x/y loop flies on
    (PX4's position controller with ``xy_reset_counter`` / ``delta_xy``): the setpoints of
    ``_shift_xy`` move with the step. Two steps exist:

    - the loop flew on the navigation estimate and still does, and the EKF reset its
      horizontal position (its reset count ``N_GPS_RESET`` moved and the step
      ``S_RESET_D_NE`` changed; the count also moves for a velocity reset, which leaves the
      step as it was): the step is the EKF's (a position step; the EKF publishes no velocity
      step);
    - the loop flew on the shifted observer (the estimate not valid) and the estimate is valid
      again (after a reset or not): the step is the estimate less the observer's position
      and velocity with its shift (``core``'s fallback), which then continues from the
      estimate. The velocity's step moves the reference's rate: the vehicle drifted while
      the observer dead-reckoned, and a step of the velocity error would ask for a step of
      tilt (which saturates the paper's vehicle).

    The open x/y loop (the paper) flies on no x/y estimate: nothing moves."""
    r = fs[0]
    if r.ekf != 0:
        n = S[S_COUNTS + N_GPS_RESET]
        if n != r.xy_reset_n:
            dn = S[S_RESET_D_NE]
            de = S[S_RESET_D_NE + 1]
            moved = dn != r.xy_reset_d[0] or de != r.xy_reset_d[1]
            r.xy_reset_n = n
            r.xy_reset_d[0] = dn
            r.xy_reset_d[1] = de
            if moved and r.xy_src == XY_SRC_NAV and r.nav_valid != 0:
                _shift_xy(fs, qs, st, dn, de, 0.0, 0.0)
    if r.xy_src == XY_SRC_OBSERVER and r.nav_valid != 0:
        d = np.empty(4)
        for i in range(2):
            d[i] = r.nav_p_ned[i] - (obs_x[i] + meas[MEAS_SHIFT + i])
            d[2 + i] = r.nav_v_ned[i] - (obs_x[2 + i] + meas[MEAS_SHIFT + 2 + i])
            meas[MEAS_SHIFT + i] = r.nav_p_ned[i] - obs_x[i]
            meas[MEAS_SHIFT + 2 + i] = r.nav_v_ned[i] - obs_x[2 + i]
        r.xy_src = XY_SRC_NAV
        _shift_xy(fs, qs, st, d[0], d[1], d[2], d[3])


@njit(cache=True)
def manual_fresh(fs: Any, t_us: int) -> bool:
    """Sticks were accepted no longer than ``man_loss_us`` (COM_RC_LOSS_T) before ``t_us``."""
    r = fs[0]
    return r.man_t_us >= 0 and 0 <= t_us - r.man_t_us <= r.man_loss_us


@njit(cache=True)
def frame_estimate(fs: Any, t_us: int, S: F64Array, prm: F64Array, qs: Any, meas: F64Array,
                   st: F64Array, obs_x: F64Array) -> int:
    """Stage 1 for the frame at ``t_us`` whose values are in the record: clock, estimate,
    the internal setpoints moved with a step of the estimate (``xy_reset``), facts. Returns
    its events (``EV_*``; 0: the supervisor need not look)."""
    r = fs[0]
    dt_us = t_us - r.t_us if r.t_us >= 0 else r.period_us
    r.t_us = t_us
    t_s = t_us * 1e-6
    ev = 0
    nav_ok = True
    est_ok = True
    if r.onboard != 0:
        fu = r.fu
        if r.ekf != 0:
            g = LOCKSTEP_GPS
            rx = r.rx_f
            if r.vis_new != 0:
                v = LOCKSTEP_VISION
                ekf_put_vision(S, rx[v + 4] * 1e-6, rx[v:v + 3], rx[v + 3], rx[v + 5:v + 8],
                               rx[v + 8])
                r.vis_new = 0
            est = ekf_step_kernel(S, prm, t_s, dt_us * 1e-6, rx[19:22], rx[16:19], rx[22:25],
                                  (fu & HIL_SENSOR_UPDATED_MAG) != 0, r.palt,
                                  (fu & HIL_SENSOR_UPDATED_PRESSURE_ALT) != 0, rx[g + 8] * 1e-6,
                                  rx[g:g + 3], rx[g + 3:g + 6], rx[g + 6], rx[g + 7],
                                  r.gps_new != 0 and rx[g + 9] >= 3.0)
            r.gps_new = 0
            for i in range(2):  # the output predictor's (ekf module doc)
                r.nav_p_ned[i] = S[S_NAV_P_NE + i]
                r.nav_v_ned[i] = S[S_NAV_V_NE + i]
            r.nav_p_ned[2] = S[S_P_NED + 2]
            r.nav_v_ned[2] = S[S_V_NED + 2]
            r.nav_valid = (est & NAV_VALID) != 0
            nav_ok = (est & NAV_LOST) == 0
            est_ok = (est & DIVERGED) == 0
        else:
            est = step_kernel(S, prm, t_s, dt_us * 1e-6, r.rx_f[19:22], r.rx_f[16:19],
                              r.rx_f[22:25], (fu & HIL_SENSOR_UPDATED_MAG) != 0, r.palt,
                              (fu & HIL_SENSOR_UPDATED_PRESSURE_ALT) != 0)
        r.est_st = est
        if est & 7:
            ev |= EV_REJECT
        fresh = False
        if est & STATUS_INITIALIZED:
            if r.est_live == 0:
                r.est_live = 1
                ev |= EV_EST_INIT
            r.z = S[S_Z]
            r.vz = S[S_VZ]
            fresh = (est & STATUS_HEALTHY) != 0
    elif r.t_truth_us >= 0:
        truth_attitude(r.rx_f[0:4], r.rx_f[4:7], r.truth_ypr, r.truth_ypr_rate)
        r.z = r.rx_f[9]
        r.vz = r.rx_f[12]
        d = t_us - r.t_truth_us
        fresh = d >= 0 and d <= r.sens_to_us
        for i in range(3):  # ideal measurements: the navigation estimate is the truth
            r.nav_p_ned[i] = r.rx_f[7 + i]
            r.nav_v_ned[i] = r.rx_f[10 + i]
        r.nav_valid = 1 if fresh else 0
    else:
        fresh = False
    xy_reset(fs, S, qs, meas, st, obs_x)
    r.sensor_lost = 0
    reached = (r.state == S_TAKEOFF and abs(r.z - (r.home_z - r.takeoff_alt_m)) < TAKEOFF_TOL_M
               and abs(r.vz) < TAKEOFF_VZ_M_S)
    sp_fresh = queue_fresh(qs, t_us, r.of_loss_us)
    landed = _landed(r, fresh, t_s)
    man_fresh = manual_fresh(fs, t_us)
    if (r.f_sensors != fresh or r.f_setpoints != sp_fresh or r.f_landed != landed
            or r.f_reached != reached or r.f_nav != nav_ok or r.f_est != est_ok
            or r.f_manual != man_fresh):
        r.f_sensors = fresh
        r.f_setpoints = sp_fresh
        r.f_landed = landed
        r.f_reached = reached
        r.f_nav = nav_ok
        r.f_est = est_ok
        r.f_manual = man_fresh
        ev |= EV_POLL
    elif r.state == S_OFFBOARD_LOST or r.poll_state != r.state:
        ev |= EV_POLL
    return ev


@njit(cache=True)
def frame_tick_begin(fs: Any, at_deadline: bool) -> int:
    """Stage 2: TICK when the controller runs at this frame (``at_deadline``: only at or after
    the control deadline), its step in ``dt_s`` and the next deadline set; NO_TICK."""
    r = fs[0]
    t_us = r.t_us
    if at_deadline and t_us < r.next_ctrl_us:
        return NO_TICK
    if t_us < 0 or t_us == r.last_ctrl_us:
        return NO_TICK
    dt_us = t_us - r.last_ctrl_us if r.last_ctrl_us >= 0 else r.period_us
    r.dt_s = dt_us * 1e-6
    r.last_ctrl_us = t_us
    nxt = r.next_ctrl_us + r.period_us
    r.next_ctrl_us = nxt if nxt > t_us else t_us + r.period_us
    return TICK


@njit(cache=True)
def _output(r: Any, cmd: float) -> None:
    for i in range(4):
        r.rotor_cmd[i] = cmd
        r.u[i] = 0.0


@njit(cache=True)
def _hold(r: Any, p: F64Array, yaw: float) -> None:
    for i in range(3):
        r.sp_p[i] = p[i]
        r.sp_v[i] = 0.0
    r.sp_yaw = yaw
    r.sp_yaw_rate = 0.0


@njit(cache=True)
def _along_leg(r: Any, t_s: float) -> None:
    """The hold point of a leg at ``t_s``: ``leg_p0`` moving straight to ``hold_p`` at
    ``leg_speed`` (the velocity as its feed-forward), then ``hold_p``; the leg ends there."""
    d0 = r.hold_p[0] - r.leg_p0[0]
    d1 = r.hold_p[1] - r.leg_p0[1]
    d2 = r.hold_p[2] - r.leg_p0[2]
    length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    s = r.leg_speed * (t_s - r.leg_t0)
    if s >= length or length <= 0.0:
        r.leg = 0
        _hold(r, r.hold_p, r.hold_yaw)
        return
    f = s / length
    k = r.leg_speed / length
    r.sp_p[0] = r.leg_p0[0] + f * d0
    r.sp_p[1] = r.leg_p0[1] + f * d1
    r.sp_p[2] = r.leg_p0[2] + f * d2
    r.sp_v[0] = k * d0
    r.sp_v[1] = k * d1
    r.sp_v[2] = k * d2
    r.sp_yaw = r.hold_yaw
    r.sp_yaw_rate = 0.0


@njit(cache=True)
def _arrived(r: Any, nav_p: F64Array, t_s: float) -> bool:
    """The leg is over and ``nav_p`` (the position the controller flies on) has been within
    ``acc_rad_m`` horizontally and ``MC_ALT_RAD_M`` vertically of ``hold_p`` for
    ``arrive_hold_s``; the check then ends (``nav_check`` 0)."""
    dx = nav_p[0] - r.hold_p[0]
    dy = nav_p[1] - r.hold_p[1]
    inside = (r.leg == 0 and dx * dx + dy * dy <= r.acc_rad_m * r.acc_rad_m
              and abs(nav_p[2] - r.hold_p[2]) <= MC_ALT_RAD_M)
    if not inside:
        r.arrive_timing = 0
        return False
    if r.arrive_timing == 0:
        r.arrive_timing = 1
        r.arrive_since_s = t_s
    if t_s - r.arrive_since_s < r.arrive_hold_s:
        return False
    r.nav_check = 0
    r.arrive_timing = 0
    return True


@njit(cache=True)
def posctl_setpoint(r: Any, nav_p: F64Array) -> None:
    """Position mode's setpoint for this tick (``dt_s``): the velocity the sticks command
    (forward / right at the hold yaw, up, yaw rate: ``man_sticks`` times ``man_limits``), the
    hold point and yaw moved by it over ``dt_s``, the hold point then kept within
    ``POSCTL_LEASH_M`` of ``nav_p`` (horizontally and vertically) and no lower than home.
    Centred sticks: a velocity of zero, the hold point still (position hold)."""
    s = r.man_sticks
    lim = r.man_limits
    dt = r.dt_s
    c = math.cos(r.hold_yaw)
    sn = math.sin(r.hold_yaw)
    fwd = s[0] * lim[0]
    right = s[1] * lim[0]
    vn = c * fwd - sn * right
    ve = sn * fwd + c * right
    vd = -s[2] * (lim[1] if s[2] > 0.0 else lim[2])
    yaw_rate = s[3] * lim[3]
    r.hold_p[0] += vn * dt
    r.hold_p[1] += ve * dt
    r.hold_p[2] += vd * dt
    dx = r.hold_p[0] - nav_p[0]
    dy = r.hold_p[1] - nav_p[1]
    h = math.sqrt(dx * dx + dy * dy)
    if h > POSCTL_LEASH_M:
        r.hold_p[0] = nav_p[0] + dx * (POSCTL_LEASH_M / h)
        r.hold_p[1] = nav_p[1] + dy * (POSCTL_LEASH_M / h)
    dz = r.hold_p[2] - nav_p[2]
    if abs(dz) > POSCTL_LEASH_M:
        r.hold_p[2] = nav_p[2] + math.copysign(POSCTL_LEASH_M, dz)
    if r.hold_p[2] > r.home_z:
        r.hold_p[2] = r.home_z
        vd = min(vd, 0.0)
    y = r.hold_yaw + yaw_rate * dt
    r.hold_yaw = math.atan2(math.sin(y), math.cos(y))
    _hold(r, r.hold_p, r.hold_yaw)
    r.sp_v[0] = vn
    r.sp_v[1] = ve
    r.sp_v[2] = vd
    r.sp_yaw_rate = yaw_rate


@njit(cache=True)
def frame_select(fs: Any, qs: Any, stamps: Any, rows: F64Array, nav_p: F64Array) -> int:
    """Stage 3: the setpoint of the supervisor's state into ``sp_*``. OUTPUT (the output is
    set: no controller), STEP (run ``frame_step``), or for Python first: EV_RESET (restart the
    controller at rest here, then step), EV_PYSTEP (a controller or a step ``frame_step``
    does not run: Python steps), EV_ATTITUDE (the active setpoint is an attitude one, its ypr
    in ``sp_att``: Python steps); EV_RESET with one of the others."""
    r = fs[0]
    st = r.state
    if st == S_DISARMED:
        _output(r, 0.0)
        return OUTPUT
    if st == S_ARMED_IDLE:
        _output(r, IDLE_CMD)
        return OUTPUT
    if st == S_FAILSAFE:
        for i in range(4):
            r.rotor_cmd[i] = r.safe_cmd[i]
            r.u[i] = 0.0
        r.u[0] = r.safe_u1_n
        return OUTPUT
    ev = 0
    if st == S_FLYING:
        ok, yaw, yaw_rate = queue_evaluate(qs, stamps, rows, r.t_us, r.sp_p, r.sp_v)
        q = qs[0]
        if ok:
            r.sp_yaw = yaw
            r.sp_yaw_rate = yaw_rate
            if r.ground_idle != 0:
                if r.sp_p[2] > r.home_z - TAKEOFF_TRIGGER_M and r.sp_v[2] > -TAKEOFF_TRIGGER_VZ_M_S:
                    _output(r, IDLE_CMD)
                    return OUTPUT
                r.ground_idle = 0  # take off: the controller starts here, at rest
                ev = EV_RESET
            elif r.att_mode != 0:  # back from attitude control: restart the reference here
                ev = EV_RESET
        elif q.act_kind == KIND_ATTITUDE:
            if r.ground_idle != 0:
                r.ground_idle = 0
                ev = EV_RESET
            for i in range(3):
                r.sp_att[i] = q.act_att[i]
            return ev | EV_ATTITUDE
        elif r.ground_idle != 0:
            _output(r, IDLE_CMD)
            return OUTPUT
        else:
            _hold(r, q.base_p, q.base_yaw)
    elif st == S_LANDING:
        _hold(r, r.hold_p, r.hold_yaw)
        z_end = r.home_z + LAND_BELOW_GROUND_M
        z = min(r.land_z0 + LAND_SPEED_M_S * (r.t_us * 1e-6 - r.land_t0), z_end)
        r.sp_p[2] = z
        r.sp_v[2] = LAND_SPEED_M_S if z < z_end else 0.0
    elif st == S_POSCTL:
        posctl_setpoint(r, nav_p)
    elif r.leg == 0 and r.nav_check == 0:  # TAKEOFF, HOLD, OFFBOARD_LOST, MISSION, RTL
        _hold(r, r.hold_p, r.hold_yaw)
    else:  # a leg (MISSION, RTL, a reposition in HOLD) and its target
        t_s = r.t_us * 1e-6
        if r.leg != 0:
            _along_leg(r, t_s)
        else:
            _hold(r, r.hold_p, r.hold_yaw)
        if r.nav_check != 0 and _arrived(r, nav_p, t_s):
            ev |= EV_ARRIVED
    if r.kernel_ctrl == 0 or r.dt_s != r.foh_dt:
        return ev | EV_PYSTEP
    return ev | STEP


@njit(cache=True)
def saturation(fs: Any, flags: int) -> int:
    """The saturation episode after a tick whose mixer returned ``flags``: EV_SATURATION when
    one begins (one STATUSTEXT each), 0 otherwise."""
    r = fs[0]
    r.mix_flags = flags
    r.saturated = flags != 0
    if flags != 0:
        r.sat_clear_us = r.t_us + int(round(SATURATION_CLEAR_S * 1e6))
        if r.sat_episode == 0:
            r.sat_episode = 1
            return EV_SATURATION
    elif r.sat_episode != 0 and r.t_us >= r.sat_clear_us:
        r.sat_episode = 0
    return 0


@njit(cache=True)
def frame_step(fs: Any, S: F64Array, meas: F64Array, foh: F64Array, par: F64Array,
               st: F64Array, tel: F64Array, u: F64Array, mix_ws: F64Array,
               obs_x: F64Array) -> int:
    """Stage 4: the controller's tick on the setpoint, the mixer, the observer (the paper's
    controller on a position setpoint); its events (EV_SATURATION, EV_BAD_U: u not finite,
    nothing written)."""
    r = fs[0]
    if r.onboard != 0:  # (one call each: the record's arrays are of another numba type)
        flags = euler_fl_core_tick(meas, S[S_YPR:S_YPR + 3], S[S_YPR_RATE:S_YPR_RATE + 3],
                                   S[S_OMEGA:S_OMEGA + 3], r.z, r.vz, r.sp_p, r.sp_yaw,
                                   r.sp_v, r.sp_yaw_rate, r.dt_s, foh, par, st, tel, u,
                                   mix_ws, obs_x, r.inv_mass, r.nav_p_ned, r.nav_v_ned,
                                   r.nav_valid)
    else:
        flags = euler_fl_core_tick(meas, r.truth_ypr, r.truth_ypr_rate, r.rx_f[4:7], r.z,
                                   r.vz, r.sp_p, r.sp_yaw, r.sp_v, r.sp_yaw_rate, r.dt_s,
                                   foh, par, st, tel, u, mix_ws, obs_x, r.inv_mass,
                                   r.nav_p_ned, r.nav_v_ned, r.nav_valid)
    if flags < 0:
        r.mix_flags = flags
        return EV_BAD_U
    r.xy_src = int(meas[XY_SRC_INDEX])
    for i in range(4):
        r.rotor_cmd[i] = mix_ws[WS_ROTOR_CMD + i]
        r.u[i] = mix_ws[WS_U_ACHIEVED + i]
    r.ctrl_ticks += 1
    return saturation(fs, flags)


@njit(cache=True)
def encode_reply(fs: Any, tx: Any) -> int:
    """HIL_ACTUATOR_CONTROLS for the current frame into ``tx`` (the rotor commands, the armed
    flag, the record's flags and next sequence number); its length (``n_tx``), or WIRE_BAD."""
    r = fs[0]
    mode = MAV_MODE_FLAG_SAFETY_ARMED if r.state != S_DISARMED else 0
    n = hil_actuator_controls_encode_kernel(tx, r.seq, r.sysid, r.compid, r.t_us, r.rotor_cmd,
                                            mode, r.reply_flags)
    if n > 0:
        r.seq = (r.seq + 1) & 0xFF
    r.n_tx = n
    return n


@njit(cache=True)
def decode(fs: Any, rx: Any, n: int, home: F64Array) -> int:
    """The plain lockstep datagram ``rx[:n]`` of a new frame into the record; its time_usec,
    or -1 (anything else: nothing written)."""
    r = fs[0]
    (ok, t_truth, t_us, fu, sid, abs_p, diff_p, palt, temp, ias,
     tas) = lockstep_frame_kernel(rx, n, r.t_us, r.rx_f, home)
    if not ok:
        return -1
    r.t_truth_us = t_truth
    if r.rx_f[LOCKSTEP_GPS + 10] != 0.0:
        r.gps_new = 1
        r.gps_seen = 1
    if r.rx_f[LOCKSTEP_VISION + 9] != 0.0:
        r.vis_new = 1
    r.has_sensor = 1
    r.fu = fu
    r.sid = sid
    r.abs_p = abs_p
    r.diff_p = diff_p
    r.palt = palt
    r.temp = temp
    r.ias = ias
    r.tas = tas
    return t_us


@njit(cache=True)
def frame(fs: Any, rx: Any, n: int, home: F64Array, tx: Any, S: F64Array,
          prm: F64Array, qs: Any, stamps: Any, rows: F64Array, meas: F64Array, foh: F64Array,
          par: F64Array, st: F64Array, tel: F64Array, u: F64Array, mix_ws: F64Array,
          obs_x: F64Array) -> int:
    """One lockstep datagram through every stage and the reply (``tx[:n_tx]``): DONE;
    NOT_DECODED; or the stage it stopped after (``AT_*``) with that stage's events, for
    Python to continue from."""
    t_us = decode(fs, rx, n, home)
    if t_us < 0:
        return NOT_DECODED
    ev = frame_estimate(fs, t_us, S, prm, qs, meas, st, obs_x)
    if ev != 0:
        return AT_ESTIMATE | ev
    r = fs[0]
    if frame_tick_begin(fs, True) == TICK:
        if r.retune_pending != 0:
            return AT_RETUNE
        ev = frame_select(fs, qs, stamps, rows, meas[MEAS_P_NED:MEAS_P_NED + 3])
        if ev != STEP and ev != OUTPUT:
            return AT_SELECT | ev
        if ev == STEP:
            ev = frame_step(fs, S, meas, foh, par, st, tel, u, mix_ws, obs_x)
            if ev != 0:
                return AT_STEP | ev
    encode_reply(fs, tx)
    return DONE
