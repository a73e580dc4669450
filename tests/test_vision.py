"""The external (vision) position source: the EKF's fusion of it (the Kalman gain by hand, the
delay, the gate, refusals, navigation without GPS), its parameters, its wire message and the
lockstep frame that carries it, the simulator's model of it and the ground link's dispatch."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from autopilot import ekf as ek
from autopilot import ekf_generated
from autopilot.ekf import Ekf, EkfConfig
from autopilot.gcs_link import GcsLink
from autopilot.params import ParamError, ParamStore, default_specs
from autopilot.tuning import ekf_config
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import mavlink as mv
from protocols.dialect import eulerfl as mav
from protocols.kinematics import R_ned_frd_from_quat_wxyz
from protocols.mavlink import LOCKSTEP_RX_FLOATS, LOCKSTEP_VISION, MavCodec
from protocols.units import DEFAULT_HOME
from protocols.vehicle import GRAVITY_M_S2, load_vehicle
from simulator.sensors import ZURICH_MAG_FIELD_NED_GAUSS, Fresh, SensorConfig, SensorSuite
from tests.test_ekf import DT, flight

CFG = EkfConfig(gps_delay_s=0.0, ev_delay_s=0.0, ev_ctrl=ek.EV_CTRL_HPOS)
H = DEFAULT_HOME
HOME = np.array([H.lat_deg, H.lon_deg, H.alt_m, H.m_per_rad_lon])
MAG_NED = np.array(ZURICH_MAG_FIELD_NED_GAUSS)  # the simulator's default field
G3 = np.array([0.0, 0.0, -GRAVITY_M_S2])
Z3 = np.zeros(3)


def _rest(f: Ekf, n: int, t0: float = 0.0) -> float:
    """``n`` frames at rest, level, north (mag and baro every frame); the last frame's t."""
    t = t0
    for _ in range(n):
        t += DT
        f.step(t, DT, Z3, G3, MAG_NED, 488.0, None)
    return t


def test_a_vision_fix_moves_the_estimate_by_the_kalman_gain() -> None:
    a, b = Ekf(CFG), Ekf(CFG)
    t = _rest(a, 50)
    _rest(b, 50)
    t += DT
    a.step(t, DT, Z3, G3, MAG_NED, 488.0, None)  # the prior of b's fusion, at the same frame
    P, p0 = a.P, a.p_ned_m
    z = p0 + np.array([1.5, 0.0, 0.0])
    assert b.put_vision(t, z)
    st = b.step(t, DT, Z3, G3, MAG_NED, 488.0, None)
    assert st & ek.VIS_FUSED and not st & ek.GATE_VIS_POS
    R = CFG.ev_pos_noise_m ** 2  # the reported variance is unknown: the parameter's
    # two sequential scalar updates (north, then east), by hand: K = P h / (h' P h + R)
    dx, Pk = np.zeros(ek.NE), P.copy()
    for i, y in ((6, 1.5), (7, 0.0)):
        S = Pk[i, i] + R
        K = Pk[:, i] / S
        dx += K * (y - dx[i])
        Pk = Pk - np.outer(K, Pk[i, :])
    np.testing.assert_allclose(b.p_ned_m - p0, dx[6:9], rtol=0, atol=1e-12)
    assert b.p_ned_m[0] - p0[0] == pytest.approx(1.5 * P[6, 6] / (P[6, 6] + R), rel=1e-6)
    np.testing.assert_allclose(b.P[6:9, 6:9], Pk[6:9, 6:9], rtol=1e-9, atol=1e-15)
    assert b.vision_test_ratios[0] == pytest.approx(1.5 ** 2 / (25.0 * (P[6, 6] + R)),
                                                    rel=1e-9)
    # a reported variance above the parameter is the one used
    c = Ekf(CFG)
    _rest(c, 51)
    c.put_vision(t, z, var_p_m2=np.full(3, 4.0))
    c.step(t, DT, Z3, G3, MAG_NED, 488.0, None)
    assert c.p_ned_m[0] - p0[0] == pytest.approx(P[6, 6] / (P[6, 6] + 4.0) * 1.5, rel=1e-6)


def test_a_vision_fix_measures_the_true_position_not_the_gps_error_or_the_baro_drift() -> None:
    cfg = replace(CFG, ev_ctrl=ek.EV_CTRL_HPOS | ek.EV_CTRL_VPOS)
    a, b = Ekf(cfg), Ekf(cfg)
    t = 0.0
    for k in range(250):  # 1 s at rest, GPS at 10 Hz: p, the GPS error and b_baro correlated
        t += DT
        gps = (t, Z3, Z3, 1.0) if k % 25 == 0 else None
        a.step(t, DT, Z3, G3, MAG_NED, 488.0, gps)
        b.step(t, DT, Z3, G3, MAG_NED, 488.0, gps)
    t += DT
    a.step(t, DT, Z3, G3, MAG_NED, 488.0, None)  # the prior of b's fusion, at the same frame
    P, x0 = a.P, a.nominal
    assert P[6, 15] != 0.0 and P[8, 17] != 0.0
    y = np.array([0.8, -0.5, -0.3])
    assert b.put_vision(t, a.p_ned_m + y)
    assert b.step(t, DT, Z3, G3, MAG_NED, 488.0, None) & ek.VIS_FUSED
    R = cfg.ev_pos_noise_m ** 2
    # sequential scalar updates with h = the unit row of p_N, p_E, p_D (no GPS error, no
    # baro drift in the measurement), by hand
    dx, Pk = np.zeros(ek.NE), P.copy()
    for i in range(3):
        j = 6 + i
        K = Pk[:, j] / (Pk[j, j] + R)
        dx += K * (y[i] - dx[j])
        Pk = Pk - np.outer(K, Pk[j, :])
    x1 = b.nominal
    np.testing.assert_allclose(x1[7:10] - x0[7:10], dx[6:9], rtol=0, atol=1e-12)
    np.testing.assert_allclose(x1[16:19] - x0[16:19], dx[15:18], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.P[6:, 6:], Pk[6:, 6:], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("bad", [
    dict(p=[math.nan, 0.0, 0.0]), dict(p=[0.0, math.inf, 0.0]), dict(p=[2e5, 0.0, 0.0]),
    dict(t=math.nan), dict(yaw=7.0), dict(yaw=math.inf), dict(var=[-1.0, 0.0, 0.0]),
    dict(var=[math.inf, 0.0, 0.0]), dict(var_yaw=-0.1)])
def test_a_non_finite_or_absurd_fix_is_refused_counted_and_changes_nothing(bad: dict) -> None:
    a, b = Ekf(CFG), Ekf(CFG)
    t = _rest(a, 40)
    _rest(b, 40)
    ok = b.put_vision(bad.get("t", t + DT), np.array(bad.get("p", [1.0, 0.0, 0.0])),
                      bad.get("yaw", math.nan), np.array(bad.get("var", [math.nan] * 3)),
                      bad.get("var_yaw", math.nan))
    assert not ok and b.vision_count(ek.NV_BAD) == 1
    for f in (a, b):
        st = f.step(t + DT, DT, Z3, G3, MAG_NED, 488.0, None)
        assert not st & ek.VIS_FUSED
    va, vb = a.state_vector(), b.state_vector()
    vb[ek.S_VIS_COUNTS + ek.NV_BAD] = 0.0
    np.testing.assert_array_equal(va, vb)


def _vision_run(f: Ekf, frames: list, dv: int, dg: int, with_gps: bool) -> list[int]:
    """Feed ``frames``: vision every 10 frames (index % 10 == 3, never a GPS frame) of the
    truth position plus noise, GPS (if ``with_gps``) every 25; each arrives ``dv`` / ``dg``
    frames after its time of validity, stamped then; samples that would arrive after the last
    frame are left out."""
    rng = np.random.default_rng(7)
    n = len(frames)
    vis: dict[int, tuple[float, np.ndarray]] = {}
    gps: dict[int, tuple] = {}
    sts = []
    for k, fr in enumerate(frames):
        p = fr.truth[7:10] + rng.normal(0, 0.05, 3)
        if k % 10 == 3 and k + 40 < n:
            vis[k + dv] = (fr.t + dv * DT, p)
        if with_gps and fr.gps is not None and k + 40 < n:
            gps[k + dg] = (fr.gps[0] + dg * DT, *fr.gps[1:])
        if k in vis:
            f.put_vision(*vis.pop(k))
        sts.append(f.step(fr.t, DT, fr.gyro, fr.acc, fr.mag, fr.palt, gps.pop(k, None)))
    return sts


@pytest.mark.parametrize("with_gps", [False, True])
def test_a_late_fix_is_fused_at_its_time_of_validity(with_gps: bool) -> None:
    frames = flight(11, 8.0)
    cfg = replace(CFG, ev_ctrl=ek.EV_CTRL_HPOS | ek.EV_CTRL_VPOS)
    now = Ekf(cfg)  # every sample at its time of validity
    _vision_run(now, frames, 0, 0, with_gps)
    late = Ekf(replace(cfg, ev_delay_s=12 * DT, gps_delay_s=37 * DT))
    sts = _vision_run(late, frames, 12, 37, with_gps)
    assert sum(bool(s & ek.VIS_FUSED) for s in sts) > 150
    # (the one sample before the filter initialised is older than its buffer, in both)
    assert late.vision_count(ek.NV_OLD) == now.vision_count(ek.NV_OLD) == 1
    assert late.count(ek.N_REPLAY) > 0
    np.testing.assert_allclose(late.nominal, now.nominal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(late.P, now.P, rtol=0, atol=1e-12)
    # the same late samples taken as current give another estimate
    naive = Ekf(replace(cfg, gps_delay_s=37 * DT))
    _vision_run(naive, frames, 12, 37, with_gps)
    assert np.abs(naive.nominal[4:10] - now.nominal[4:10]).max() > 1e-3


def test_an_outlier_fix_is_gated_counted_and_its_ratio_published() -> None:
    f = Ekf(CFG)
    t = _rest(f, 10)
    for _ in range(300):  # converge on the origin
        t += DT
        f.put_vision(t, Z3)
        f.step(t, DT, Z3, G3, MAG_NED, 488.0, None)
    p = f.p_ned_m
    t += DT
    f.put_vision(t, np.array([30.0, 0.0, 0.0]))
    st = f.step(t, DT, Z3, G3, MAG_NED, 488.0, None)
    assert st & ek.GATE_VIS_POS and not st & ek.VIS_FUSED
    assert f.vision_count(ek.NV_REJ_POS) == 1 and f.vision_test_ratios[0] > 1.0
    assert np.abs(f.p_ned_m - p).max() < 1e-3


def test_vision_alone_keeps_navigation_valid_and_its_loss_is_nav_lost() -> None:
    f = Ekf(replace(CFG, gps_timeout_s=1.0))
    t, sts = 0.0, []
    for k in range(2000):  # 8 s: vision at 25 Hz for 6 s, no GPS ever
        t += DT
        if k % 10 == 0 and t < 6.0:
            f.put_vision(t, Z3)
        sts.append(f.step(t, DT, Z3, G3, MAG_NED, 488.0, None))
    tt = np.arange(1, 2001) * DT
    assert all(sts[i] & ek.NAV_VALID for i in np.flatnonzero((tt > 3.5) & (tt < 6.5)))
    assert not any(sts[i] & ek.NAV_LOST for i in np.flatnonzero(tt < 6.9))
    assert all(sts[i] & ek.NAV_LOST for i in np.flatnonzero(tt > 7.1))


def test_vision_yaw_is_fused_when_asked_with_the_generated_jacobian() -> None:
    f = Ekf(replace(CFG, ev_ctrl=ek.EV_CTRL_YAW, heading_noise_rad=10.0))
    t = _rest(f, 10)
    y0 = f.ypr[0]
    for _ in range(200):
        t += DT
        f.put_vision(t, Z3, yaw_rad=0.2, var_yaw_rad2=1e-4)
        st = f.step(t, DT, Z3, G3, MAG_NED, 488.0, None)
        assert st & ek.VIS_FUSED
    assert abs(f.ypr[0] - 0.2) < 0.02 < abs(y0 - 0.2)
    g = Ekf(replace(CFG, ev_ctrl=ek.EV_CTRL_HPOS))  # without the yaw bit: yaw not fused
    _rest(g, 10)
    g.put_vision(t, Z3, yaw_rad=0.2)
    g.step(t + DT, DT, Z3, G3, MAG_NED, 488.0, None)
    assert g.vision_test_ratios[1] == 0.0


def test_ev_parameters_are_bounded_and_reach_the_filter() -> None:
    ps = ParamStore(default_specs())
    assert ps.get("EKF2_EV_CTRL") == 9 and ps.get("EKF2_EV_DELAY") == 50.0
    for name, value in (("EKF2_EV_CTRL", 4), ("EKF2_EV_CTRL", 13), ("EKF2_EV_CTRL", 16),
                        ("EKF2_EV_DELAY", 301.0), ("EKF2_EVP_NOISE", 0.0),
                        ("EKF2_EVP_NOISE", math.nan)):
        with pytest.raises(ParamError):
            ps.set(name, value)
    ps.set("EKF2_EV_CTRL", 3)
    ps.set("EKF2_EV_DELAY", 120.0)
    ps.set("EKF2_EVP_NOISE", 0.25)
    c = ekf_config(ps)
    assert (c.ev_ctrl, c.ev_delay_s, c.ev_pos_noise_m) == (3, pytest.approx(0.12), 0.25)
    with pytest.raises(ValueError, match="ev_ctrl"):
        EkfConfig(ev_ctrl=4)


def _vision_msg(codec: MavCodec, usec: int, p: list[float], yaw: float,
                cov0: float) -> bytes:
    cov = [0.0] * 21
    cov[0], cov[6], cov[11], cov[20] = cov0, 2.0 * cov0, 3.0 * cov0, 0.01
    return codec.encode(codec.mav.vision_position_estimate_encode(
        usec, p[0], p[1], p[2], math.nan, math.nan, yaw, cov, 0))


def test_the_encoder_kernel_writes_pymavlinks_bytes_and_the_frame_kernel_reads_them() -> None:
    sim = MavCodec(1, 25)
    b = np.zeros(256, np.uint8)
    sim.mav.seq = 7
    ref = _vision_msg(sim, 123456, [1.25, -2.5, -0.75], 0.3, 0.0004)
    n = mv.vision_position_estimate_kernel(b, 0, 7, 1, 25, 123456, np.array([1.25, -2.5, -0.75]),
                                           0.3, np.array([0.0004, 0.0008, 0.0012, 0.01]))
    assert bytes(b[:n]) == ref
    assert mv.vision_position_estimate_kernel(b, 0, 0, 1, 25, 0, np.array([1e39, 0, 0]), 0.0,
                                              np.zeros(4)) == mv.WIRE_BAD
    z = [0.0, 0.0, 0.0]
    d = (sim.hil_state_quaternion(8000, [1.0, 0, 0, 0], z, z, z, z) + ref
         + sim.hil_sensor(8000, z, z, z, 95000.0, 488.0, 15.0, 0x3F))
    out = np.full(LOCKSTEP_RX_FLOATS, 7.0)
    r = mv.lockstep_frame_kernel(np.frombuffer(d, np.uint8), len(d), -1, out, HOME)
    assert r[0] and r[2] == 8000
    m = MavCodec(1, 1).parse(ref)[0]
    o = out[LOCKSTEP_VISION:]
    assert list(o[0:5]) == [m.x, m.y, m.z, m.yaw, 123456.0]
    assert list(o[5:9]) == [m.covariance[0], m.covariance[6], m.covariance[11], m.covariance[20]]
    assert o[9] == 1.0
    unknown = _vision_msg(sim, 1, z, 0.0, math.nan)  # covariance[0] NaN: all unknown
    d = (sim.hil_state_quaternion(12000, [1.0, 0, 0, 0], z, z, z, z) + unknown
         + sim.hil_sensor(12000, z, z, z, 95000.0, 488.0, 15.0, 0x3F))
    assert mv.lockstep_frame_kernel(np.frombuffer(d, np.uint8), len(d), -1, out, HOME)[0]
    assert np.isnan(o[5:9]).all()


def _frames(sim: MavCodec, n: int, vision_until_s: float) -> list[bytes]:
    """At rest at home, level, north: 250 Hz frames, vision at 25 Hz until ``vision_until_s``,
    no GPS."""
    z = [0.0, 0.0, 0.0]
    b = np.zeros(256, np.uint8)
    out = []
    for k in range(1, n + 1):
        t = k * 4000
        d = sim.hil_state_quaternion(t, [1.0, 0, 0, 0], z, z, z, [0.0, 0.0, -GRAVITY_M_S2])
        if k % 10 == 0 and t * 1e-6 < vision_until_s:
            m = mv.vision_position_estimate_kernel(b, 0, 0, 1, 25, t, np.array([0.3, -0.2, 0.0]),
                                                   math.nan, np.full(4, math.nan))
            d += bytes(b[:m])
        d += sim.hil_sensor(t, [0.0, 0.0, -GRAVITY_M_S2], z, MAG_NED.tolist(), 95000.0, 488.0,
                            15.0, 0x1FFF)
        out.append(d)
    return out


def test_the_frame_fuses_vision_and_the_gps_loss_failsafe_stays_quiet_while_it_comes() -> None:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="ekf"))
    core.params.set("EKF_GPS_TOUT", 1.0)
    sim = MavCodec(1, 25)
    valid, nav_ok = [], []
    for d in _frames(sim, 2500, vision_until_s=6.0):
        b = np.frombuffer(d, np.uint8)
        core.rx[:len(b)] = b
        assert core.lockstep_frame(core.rx, len(b)) > 0
        valid.append(core.nav_valid)
        nav_ok.append(core.facts().nav_ok)
    t = np.arange(1, 2501) * 0.004
    assert all(valid[i] for i in np.flatnonzero((t > 4.0) & (t < 6.5)))
    assert all(nav_ok[i] for i in np.flatnonzero(t < 6.9))
    assert not any(nav_ok[i] for i in np.flatnonzero(t > 7.2))
    np.testing.assert_allclose(core.nav_p_ned[0:2], [0.3, -0.2], atol=0.05)


def test_the_ground_link_hands_vision_to_the_ekf_and_refuses_nan_with_a_statustext() -> None:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="ekf"))
    link = GcsLink(core)
    gcs = MavCodec(255, 190)
    assert isinstance(core.estimator, Ekf)
    E = core.estimator.kernel_arrays()[0]
    link.handle(_vision_msg(gcs, 1, [1.0, 2.0, -0.5], 0.1, 0.0004), ("gcs", 14550))
    assert E[ek._VI_NEW] == 1.0 and list(E[ek._VI_P:ek._VI_P + 3]) == [1.0, 2.0, -0.5]
    assert E[ek._VI_VAR] == pytest.approx(0.0004)
    E[ek._VI_NEW] = 0.0
    for p in ([math.nan, 0.0, 0.0], [1e7, 0.0, 0.0]):
        link.handle(_vision_msg(gcs, 2, p, 0.0, 0.0004), ("gcs", 14550))
    assert E[ek._VI_NEW] == 0.0 and link.vision_refused == 2
    assert core.estimator.vision_count(ek.NV_BAD) == 2
    texts = [s.text for s in core.status_texts]
    assert any(s.startswith("Vision: 1 refused") for s in texts)
    truth = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    tl = GcsLink(truth)
    tl.handle(_vision_msg(gcs, 1, [1.0, 2.0, -0.5], 0.1, 0.0004), ("gcs", 14550))
    assert tl.vision_ignored == 1 and tl.errors == 0


def test_the_simulators_vision_is_the_delayed_truth_and_moves_no_other_sensor() -> None:
    base = SensorConfig(imu_rate_hz=250.0)
    on = replace(base, vision_sample_hz=25.0, vision_latency_s=0.04, vision_pos_sigma_m=0.0)
    a = SensorSuite(base, np.random.default_rng(3))
    b = SensorSuite(on, np.random.default_rng(3))
    n_vis = 0
    q = np.array([1.0, 0, 0, 0])
    for k in range(1, 250):  # t in (0, 1) s: grid cells 0..24
        t = k * 0.004
        p = np.array([t, -2.0 * t, 0.5 * t])
        sa = a.sample(t, p, Z3, q, Z3, G3)
        sb = b.sample(t, p, Z3, q, Z3, G3)
        np.testing.assert_array_equal(sa.accel_frd_m_s2, sb.accel_frd_m_s2)
        np.testing.assert_array_equal(sa.gps_p_ned_m, sb.gps_p_ned_m)
        assert sb.fresh & ~int(Fresh.VISION) == sa.fresh
        if sb.fresh & Fresh.VISION:
            n_vis += 1
            tv = max(t - 0.04, 0.004)
            assert sb.vision_p_ned_m is not None
            np.testing.assert_allclose(sb.vision_p_ned_m, [tv, -2.0 * tv, 0.5 * tv], atol=1e-12)
    assert n_vis == 25
    noisy = SensorSuite(replace(on, vision_pos_sigma_m=0.1), np.random.default_rng(3))
    errs = []
    for k in range(1, 2501):
        t = k * 0.004
        s = noisy.sample(t, Z3, Z3, q, Z3, G3)
        if s.fresh & Fresh.VISION:
            errs.append(s.vision_p_ned_m)
    assert np.std(np.array(errs)) == pytest.approx(0.1, rel=0.15)
    with pytest.raises(ValueError, match="vision"):
        SensorConfig(vision_sample_hz=1000.0)


def test_the_ground_link_covariance_and_mav_ids() -> None:
    assert mav.MAVLINK_MSG_ID_VISION_POSITION_ESTIMATE == mv.MSG_ID_VISION_POSITION_ESTIMATE
    assert mv.VISION_COV_INDEX == (0, 6, 11, 20)


def _att_change(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """The rotation vector (body) taking qa to qb (small angles)."""
    w, x, y, z = qa * np.array([1, -1, -1, -1])
    bw, bx, by, bz = qb
    v = np.array([w * bx + x * bw + y * bz - z * by, w * by - x * bz + y * bw + z * bx,
                  w * bz + x * by - y * bx + z * bw])
    return 2.0 * v


def test_mag_type_heading_fuses_the_heading_into_the_yaw_only() -> None:
    cfg = replace(CFG, mag_type=ek.MAG_TYPE_HEADING)
    a, b = Ekf(cfg), Ekf(cfg)
    t = _rest(a, 30)
    _rest(b, 30)
    t += DT
    c, sn = math.cos(0.05), math.sin(0.05)  # the field turned 0.05 rad about down
    m = np.array([c * MAG_NED[0] - sn * MAG_NED[1], sn * MAG_NED[0] + c * MAG_NED[1],
                  MAG_NED[2]])
    a.step(t, DT, Z3, G3, None, 488.0, None)  # the prior of b's heading fusion
    st = b.step(t, DT, Z3, G3, m, 488.0, None)
    assert not st & ek.GATE_MAG
    q, P = a.q_wxyz, a.P
    R = R_ned_frd_from_quat_wxyz(q)
    Hm = np.empty((1, ek.NE))  # (at the predicted body field, R' MAG_NED)
    ekf_generated.mag_heading_jacobian(*q, *(R.T @ MAG_NED), Hm)
    h = R @ m
    y = math.remainder(cfg.mag_declination_rad - math.atan2(h[1], h[0]), 2 * math.pi)
    K = P @ Hm[0] / (Hm[0] @ P @ Hm[0] + cfg.heading_noise_rad ** 2)
    d = R[2]  # (world down in body axes: the yaw axis)
    np.testing.assert_allclose(_att_change(q, b.q_wxyz), d * (d @ K[0:3]) * y, rtol=1e-6,
                               atol=1e-12)
    np.testing.assert_allclose(b.p_ned_m - a.p_ned_m, K[6:9] * y, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(b.accel_bias_frd_m_s2, a.accel_bias_frd_m_s2)
    auto = Ekf(replace(CFG, mag_type=ek.MAG_TYPE_AUTO))  # every state, the tilt too
    _rest(auto, 30)
    auto.step(t, DT, Z3, G3, m, 488.0, None)
    assert np.abs(auto.q_wxyz - b.q_wxyz).max() > 1e-6


def test_mag_type_init_takes_the_initial_yaw_and_fuses_no_heading_after() -> None:
    cfg = replace(CFG, mag_type=ek.MAG_TYPE_INIT)
    a, b = Ekf(cfg), Ekf(cfg)
    t = _rest(a, 5)
    _rest(b, 5)
    assert a.initialized and abs(a.ypr[0]) < 1e-6  # yaw from the field at initialisation
    off = np.array([0.05, -0.04, 0.0])  # a disturbed field: ignored after initialisation
    for _ in range(100):
        t += DT
        a.step(t, DT, Z3, G3, MAG_NED + off, 488.0, None)
        b.step(t, DT, Z3, G3, MAG_NED, 488.0, None)
    np.testing.assert_array_equal(a.nominal, b.nominal)
    np.testing.assert_array_equal(a.P, b.P)
    ps = ParamStore(default_specs())
    with pytest.raises(ParamError, match="not supported"):
        ps.set("EKF2_MAG_TYPE", 2)
    ps.set("EKF2_MAG_TYPE", 6)
    assert ekf_config(ps).mag_type == ek.MAG_TYPE_INIT
    with pytest.raises(ValueError, match="mag_type"):
        EkfConfig(mag_type=5)
