"""The setpoints the autopilot generated from its position estimate move with a step of that
estimate (``autopilot.frame.xy_reset``, PX4's ``delta_xy`` / ``xy_reset_counter``): a GPS
reset of 20 m after an outage leaves the commanded position relative to the position the
controller flies on unchanged, with and without vision fused. In process, simulator time:
synthetic lockstep frames at rest (the vehicle does not respond; the test is about the
setpoints)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from autopilot import frame as fr
from autopilot.core import MEAS_P_NED, XY_SRC_OBSERVER, XY_SRC_OPEN
from autopilot.ekf import N_GPS_RESET, S_RESET_D_NE, Ekf
from autopilot.offboard import SetpointQueue
from autopilot.state_machine import Do, State
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import mavlink as mv
from protocols.mavlink import MavCodec
from protocols.vehicle import GRAVITY_M_S2, load_vehicle

MAG_NED = [0.21, 0.016, 0.43]
GPS_BACK_NED = (20.0, -5.0, 0.0)
GPS_LOST_S, GPS_BACK_S = 6.0, 8.0


def _frames(n: int, vision: bool) -> list[bytes]:
    """250 Hz frames at rest, level, north: GPS at 10 Hz at home until GPS_LOST_S, none until
    GPS_BACK_S, then at GPS_BACK_NED; with ``vision``, a vision position at home at 25 Hz."""
    sim = MavCodec(1, 25)
    z = [0.0, 0.0, 0.0]
    buf = np.zeros(256, np.uint8)
    out = []
    for k in range(1, n + 1):
        t = k * 4000
        d = sim.hil_state_quaternion(t, [1.0, 0, 0, 0], z, z, z, [0.0, 0.0, -GRAVITY_M_S2])
        if k % 25 == 0 and t * 1e-6 < GPS_LOST_S:
            d += sim.hil_gps(t, z, z, eph_cm=50)
        elif k % 25 == 0 and t * 1e-6 >= GPS_BACK_S:
            d += sim.hil_gps(t, list(GPS_BACK_NED), z, eph_cm=50)
        if vision and k % 10 == 0:
            m = mv.vision_position_estimate_kernel(buf, 0, 0, 1, 25, t, np.zeros(3), math.nan,
                                                   np.full(4, math.nan))
            d += bytes(buf[:m])
        d += sim.hil_sensor(t, [0.0, 0.0, -GRAVITY_M_S2], z, MAG_NED, 95000.0, 488.0, 15.0,
                            0x1FFF)
        out.append(d)
    return out


@cache  # (one flight per case for the tests that read it; nothing mutates it)
def _fly(vision: bool) -> tuple[AutopilotCore, np.ndarray, list[State]]:
    """HOLD from 5 s (home 20 m below, so no landing completes), closed x/y loop on the EKF;
    per frame: (t s, hold N, E, reference filter N, E, the position flown on N, E)."""
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="ekf"))
    core.params.set("EKF_GPS_DELAY", 0.0)
    core.params.set("EKF_GPS_TOUT", 1.0)
    assert core.flight.xy_closed()
    r = core.fs[0]
    ctrl = core.flight.kernel_controller()
    assert ctrl is not None
    ref = ctrl.telemetry_views()["ref_p_ned"]
    rows, states = [], []
    for k, d in enumerate(_frames(2750, vision), start=1):
        if k == 1250:
            core.apply_actions([Do.MOTORS_ARM])
            r["home_z"] = core.z + 20.0
            core.supervisor.state = State.HOLD
            core.apply_actions([Do.HOLD_POSITION])
        if k == 1600:  # (6.4 s: the observer 3 m, -2 m off the estimate: the shift is not 0)
            core.flight.observer.state_view[0:2] += (3.0, -2.0)
        b = np.frombuffer(d, np.uint8)
        core.rx[:len(b)] = b
        assert core.lockstep_frame(core.rx, len(b)) > 0
        p = core.flight.meas_buffer[MEAS_P_NED:MEAS_P_NED + 2]
        rows.append((k * 0.004, r["hold_p"][0], r["hold_p"][1], ref[0], ref[1], p[0], p[1]))
        states.append(core.supervisor.state)
    return core, np.array(rows), states


def _offsets(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hold - flown on, reference - flown on), N and E, per frame."""
    return rows[:, 1:3] - rows[:, 5:7], rows[:, 3:5] - rows[:, 5:7]


def test_a_gps_reset_after_the_landing_began_moves_the_hold_point_with_the_estimate() -> None:
    """GPS lost at 6 s, nav lost at 7 s: LANDING, the controller flies on the observer with
    its shift; the first fix at 8 s resets the EKF 20 m north, 5 m west. Across that frame
    the hold point and the reference relative to the position flown on stay (within the
    observer's drift over one frame), where without the shift they would step by the reset."""
    core, rows, states = _fly(vision=False)
    assert isinstance(core.estimator, Ekf)
    assert core.estimator.count(N_GPS_RESET) >= 1
    t = rows[:, 0]
    i = int(np.flatnonzero(t >= GPS_BACK_S)[0])
    assert states[i - 1] is State.LANDING and states[i] is State.LANDING
    assert abs(rows[i, 5] - rows[i - 1, 5] - GPS_BACK_NED[0]) < 1.0  # the step flown on
    assert abs(rows[i, 6] - rows[i - 1, 6] - GPS_BACK_NED[1]) < 1.0
    hold, ref = _offsets(rows)
    np.testing.assert_allclose(hold[i], hold[i - 1], atol=0.01)
    np.testing.assert_allclose(ref[i], ref[i - 1], atol=0.01)
    assert core.fs[0]["xy_step_n"] == 1


def test_the_landing_starts_where_the_controller_flies_not_at_the_raw_observer() -> None:
    """Nav lost (7 s): the landing's hold point is the position the controller flies on
    (the observer with the fallback's shift, 3 m and -2 m here), so the hold's offset does
    not step (it stepped by the shift when the hold was the raw observer's)."""
    _, rows, states = _fly(vision=False)
    i = states.index(State.LANDING)
    hold, _ = _offsets(rows)
    np.testing.assert_allclose(hold[i], hold[i - 1], atol=0.01)


def test_a_gps_reset_while_vision_is_fused_shifts_by_the_ekfs_step() -> None:
    """Vision at home keeps navigation valid through the GPS outage (no landing); the GPS
    back 20 m off fails its gate after the timeout and resets the EKF's position: the loop
    flies on the estimate before and after, and the setpoints move by the EKF's step."""
    core, rows, states = _fly(vision=True)
    assert State.LANDING not in states
    assert isinstance(core.estimator, Ekf)
    E = core.estimator.kernel_arrays()[0]
    r = core.fs[0]
    assert core.estimator.count(N_GPS_RESET) >= 1 and r["xy_step_n"] >= 1
    t = rows[:, 0]
    hold, ref = _offsets(rows)
    jumps = np.flatnonzero(np.hypot(*np.diff(rows[:, 5:7], axis=0).T) > 1.0) + 1
    assert len(jumps) >= 1
    for i in jumps:
        assert t[i] >= GPS_BACK_S
        np.testing.assert_allclose(hold[i], hold[i - 1], atol=0.01)
        np.testing.assert_allclose(ref[i], ref[i - 1], atol=0.01)
    np.testing.assert_array_equal(r["xy_step_ne"], E[S_RESET_D_NE:S_RESET_D_NE + 2])


def test_an_open_xy_loop_moves_nothing_and_a_world_target_stays() -> None:
    """The paper's open loop flies on no x/y estimate: no shift. From the shifted observer
    (shift 0) to the estimate: the step of position and velocity moves the reference filter's
    x, y and rates; a hold point that is a target in the world (``hold_abs``) stays."""
    fs = fr.new_frame_state(4000)
    r = fs[0]
    q = SetpointQueue()
    st = np.zeros(16)
    meas = np.zeros(23)
    obs = np.array([1.0, 2.0, 0.5, 0.25])
    r["hold_p"][:] = (3.0, 4.0, -5.0)
    r["nav_valid"] = 1
    r["nav_p_ned"][:] = (11.0, 12.0, -5.0)
    r["nav_v_ned"][:] = (1.5, -0.75, 0.0)
    r["xy_src"] = XY_SRC_OPEN
    fr.xy_reset(fs, np.zeros(1), q.state, meas, st, obs)
    assert r["xy_step_n"] == 0 and list(r["hold_p"]) == [3.0, 4.0, -5.0]
    r["kernel_ctrl"] = 1
    r["hold_abs"] = 1
    r["xy_src"] = XY_SRC_OBSERVER  # (its shift 0)
    fr.xy_reset(fs, np.zeros(1), q.state, meas, st, obs)
    assert r["xy_step_n"] == 1 and list(r["xy_step_ne"]) == [10.0, 10.0]
    assert list(r["hold_p"]) == [3.0, 4.0, -5.0]
    assert (st[0], st[3]) == (10.0, 10.0)  # the reference's x, y
    assert (st[1], st[4]) == (1.0, -1.0)  # and rates: the velocity's step
    assert list(q.state[0]["base_p"][:2]) == [10.0, 10.0]
    assert list(meas[15:19]) == [10.0, 10.0, 1.0, -1.0]
