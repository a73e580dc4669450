"""The EKF in the autopilot's frame: HIL_GPS decoded by the lockstep kernel as ``parse_si``
decodes it, ``--estimator ekf`` filling the record's navigation fields, the facts that land
the vehicle (navigation lost, estimator diverging) and the supervisor's rows for them."""

from __future__ import annotations

import math

import numpy as np

from autopilot.state_machine import Do, Event, Facts, State, Supervisor
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.mavlink import LOCKSTEP_GPS, LOCKSTEP_RX_FLOATS, MavCodec, lockstep_frame_kernel
from protocols.units import DEFAULT_HOME
from protocols.vehicle import GRAVITY_M_S2, load_vehicle

H = DEFAULT_HOME
HOME = np.array([H.lat_deg, H.lon_deg, H.alt_m, H.m_per_rad_lon])
MAG_NED = np.array([0.21, 0.016, 0.43])


def test_lockstep_kernel_decodes_hil_gps_as_parse_si() -> None:
    sim = MavCodec(1, 25)
    z = [0.0, 0.0, 0.0]
    hsq = sim.hil_state_quaternion(8000, [1.0, 0, 0, 0], z, z, z, z)
    hs = sim.hil_sensor(8000, z, z, z, 95000.0, 488.0, 15.0, 0x3F)
    gps = sim.hil_gps(7900, [12.5, -3.25, -1.5], [1.5, -0.25, 0.5], eph_cm=80, epv_cm=130)
    d = hsq + gps + hs
    out = np.full(LOCKSTEP_RX_FLOATS, 7.0)
    r = lockstep_frame_kernel(np.frombuffer(d, np.uint8), len(d), -1, out, HOME)
    assert r[0] and r[2] == 8000
    g = MavCodec(1, 1).parse_si(d)[1]
    o = out[LOCKSTEP_GPS:]
    np.testing.assert_array_equal(o[0:3], g.p_ned_m)
    np.testing.assert_array_equal(o[3:6], g.v_ned_m_s)
    assert (o[6], o[7], o[8], o[9], o[10]) == (g.hdop, g.vdop, 7900.0, 3.0, 1.0)
    d = hsq + hs  # without: the flag cleared, the rest as it was
    assert lockstep_frame_kernel(np.frombuffer(d, np.uint8), len(d), -1, out, HOME)[0]
    assert o[10] == 0.0 and o[8] == 7900.0


def _datagrams(sim: MavCodec, n: int, gps_until_s: float, gps_back_s: float = math.inf,
               p_back_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[bytes]:
    """At rest at home, level, north: 250 Hz frames, GPS at 10 Hz until ``gps_until_s``, and
    from ``gps_back_s`` on again, then at ``p_back_ned``."""
    z = [0.0, 0.0, 0.0]
    out = []
    for k in range(1, n + 1):
        t = k * 4000
        d = sim.hil_state_quaternion(t, [1.0, 0, 0, 0], z, z, z, [0.0, 0.0, -GRAVITY_M_S2])
        if k % 25 == 0 and t * 1e-6 < gps_until_s:
            d += sim.hil_gps(t, z, z, eph_cm=50)
        elif k % 25 == 0 and t * 1e-6 >= gps_back_s:
            d += sim.hil_gps(t, list(p_back_ned), z, eph_cm=50)
        d += sim.hil_sensor(t, [0.0, 0.0, -GRAVITY_M_S2], z, MAG_NED.tolist(), 95000.0, 488.0,
                            15.0, 0x1FFF)
        out.append(d)
    return out


def test_estimator_ekf_fills_the_navigation_fields_and_loses_nav_after_the_timeout() -> None:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="ekf"))
    core.params.set("EKF_GPS_DELAY", 0.0)
    core.params.set("EKF_GPS_TOUT", 1.0)
    sim = MavCodec(1, 25)
    valid, nav_ok = [], []
    for d in _datagrams(sim, 2500, gps_until_s=6.0):
        b = np.frombuffer(d, np.uint8)
        core.rx[:len(b)] = b
        assert core.lockstep_frame(core.rx, len(b)) > 0  # (decoded by the kernel)
        valid.append(core.nav_valid)
        nav_ok.append(core.facts().nav_ok)
    t = np.arange(1, 2501) * 0.004
    assert all(valid[i] for i in np.flatnonzero((t > 4.0) & (t < 6.5)))
    assert not any(valid[i] for i in np.flatnonzero(t > 7.2))
    assert all(nav_ok[i] for i in np.flatnonzero(t < 6.5))
    assert not any(nav_ok[i] for i in np.flatnonzero(t > 7.2))
    assert np.abs(core.nav_p_ned).max() < 0.5 and np.abs(core.nav_v_ned).max() < 0.2
    assert abs(core.z) < 0.3 and math.isfinite(core.vz)
    assert abs(core.ypr[0]) < 0.05  # north, from the field's declination


def test_gps_back_after_the_timeout_far_from_the_dead_reckoning_resets_and_nav_is_valid() -> None:
    """GPS at home until 6 s, none until 8 s (lost after EKF_GPS_TOUT, 1 s), then 20 m north:
    beyond the gate of a filter that dead-reckoned 2 s at rest. The first sample resets the
    position to it (less the GPS error estimate, near 0 at rest), and navigation is valid."""
    from autopilot.ekf import N_GPS_RESET, Ekf

    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="ekf"))
    core.params.set("EKF_GPS_DELAY", 0.0)
    core.params.set("EKF_GPS_TOUT", 1.0)
    sim = MavCodec(1, 25)
    valid, nav_ok = [], []
    for d in _datagrams(sim, 2500, gps_until_s=6.0, gps_back_s=8.0, p_back_ned=(20.0, 0, 0)):
        b = np.frombuffer(d, np.uint8)
        core.rx[:len(b)] = b
        assert core.lockstep_frame(core.rx, len(b)) > 0
        valid.append(core.nav_valid)
        nav_ok.append(core.facts().nav_ok)
    t = np.arange(1, 2501) * 0.004
    assert not any(valid[i] for i in np.flatnonzero((t > 7.2) & (t < 7.99)))
    assert not any(nav_ok[i] for i in np.flatnonzero((t > 7.2) & (t < 7.99)))
    assert all(valid[i] for i in np.flatnonzero(t >= 8.0))
    assert all(nav_ok[i] for i in np.flatnonzero(t >= 8.0))
    assert isinstance(core.estimator, Ekf)
    assert core.estimator.count(N_GPS_RESET) == 1  # the position (the velocity passes)
    assert abs(core.nav_p_ned[0] - 20.0) < 0.2 and abs(core.nav_p_ned[1]) < 0.2


def _flying() -> Supervisor:
    sv = Supervisor()
    sv.state = State.FLYING
    return sv


def test_nav_lost_in_flight_lands_with_a_statustext() -> None:
    for state in (State.TAKEOFF, State.FLYING, State.HOLD, State.OFFBOARD_LOST):
        sv = _flying()
        sv.state = state
        outs = sv.poll(1.0, Facts(setpoints_fresh=True, landed=False, nav_ok=False))
        assert outs and outs[0].state is State.LANDING
        assert Do.START_LANDING in outs[0].actions
        assert any(getattr(a, "text", "").startswith("GPS lost") for a in outs[0].actions)
        assert sv.poll(2.0, Facts(setpoints_fresh=True, landed=False, nav_ok=False)) == []


def test_estimator_diverging_in_flight_lands() -> None:
    sv = _flying()
    outs = sv.poll(1.0, Facts(setpoints_fresh=True, landed=False, estimate_ok=False))
    assert outs[0].state is State.LANDING
    assert any(getattr(a, "text", "").startswith("Estimator diverging")
               for a in outs[0].actions)


def test_nav_facts_change_nothing_on_the_ground_or_when_true() -> None:
    sv = Supervisor()
    assert sv.poll(1.0, Facts(nav_ok=False, estimate_ok=False)) == []
    sv = _flying()
    assert sv.poll(1.0, Facts(setpoints_fresh=True, landed=False)) == []
    assert sv.handle(Event.NAV_LOST, 1.0, Facts()).state is State.LANDING


def test_telemetry_of_the_ekf_local_position_odometry_estimator_status() -> None:
    from autopilot.ekf import NE, S_COV
    from autopilot.telemetry import Telemetry, autopilot_intervals
    from protocols.dialect import eulerfl as mav

    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="ekf"))
    core.params.set("EKF_GPS_DELAY", 0.0)
    for d in _datagrams(MavCodec(1, 25), 1500, gps_until_s=10.0):
        b = np.frombuffer(d, np.uint8)
        core.rx[:len(b)] = b
        core.lockstep_frame(core.rx, len(b))
    core.flight.observer.state_view[:] = (5.0, 6.0, 0.5, 0.25)  # (not what LPN now carries)
    tel = Telemetry(core, MavCodec(1, 1), autopilot_intervals())
    rx = MavCodec(255, 190)
    est = core.estimator
    E = est.kernel_arrays()[0]
    lpn = rx.parse(tel.message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED))[0]
    assert abs(lpn.x - core.nav_p_ned[0]) < 1e-6 and abs(lpn.vy - core.nav_v_ned[1]) < 1e-6
    assert abs(lpn.x - 5.0) > 1.0
    ctl = rx.parse(tel.message(mav.MAVLINK_MSG_ID_EULERFL_CONTROL))[0]  # keeps the observer
    assert list(ctl.p_obs_ned[:2]) == [5.0, 6.0]
    od = rx.parse(tel.message(mav.MAVLINK_MSG_ID_ODOMETRY))[0]
    assert od.frame_id == mav.MAV_FRAME_LOCAL_NED and od.quality == 100
    np.testing.assert_allclose(od.q, est.q_wxyz, atol=1e-6)
    P = E[S_COV:S_COV + NE * NE].reshape(NE, NE)
    assert od.pose_covariance[0] == np.float32(P[6, 6])  # x-x
    assert od.pose_covariance[5] == np.float32(P[6, 2])  # x-yaw
    assert od.velocity_covariance[6] == np.float32(P[4, 4])  # vy-vy
    es = rx.parse(tel.message(mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS))[0]
    assert es.flags & 1 and es.flags & 16 and not es.flags & 1024
    assert es.pos_horiz_ratio == np.float32(est.test_ratios[0])
    assert es.mag_ratio == np.float32(est.test_ratios[3])
    assert 0.0 < es.pos_horiz_accuracy < 1.0
    # without the EKF: LOCAL_POSITION_NED is the observer's, the EKF's streams are not sent
    core2 = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="onboard"))
    core2.flight.observer.state_view[:] = (5.0, 6.0, 0.5, 0.25)
    tel2 = Telemetry(core2, MavCodec(1, 1), autopilot_intervals())
    assert rx.parse(tel2.message(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED))[0].x == 5.0
    due = [rx.parse(b)[0].get_msgId() for b in tel2.due()]
    assert mav.MAVLINK_MSG_ID_ODOMETRY not in due
