"""The EKF on seeded synthetic flights: consistency (NEES), convergence, the GPS delay, gating,
rejection of non-finite inputs. The truth and its IMU, GPS, barometer and magnetometer samples
are generated here from known kinematics with the noise the filter assumes."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import chi2

from autopilot import ekf as ek
from autopilot.ekf import Ekf, EkfConfig
from protocols.vehicle import GRAVITY_M_S2
from simulator.sensors import ZURICH_MAG_FIELD_NED_GAUSS

G = GRAVITY_M_S2
MAG_NED = np.array(ZURICH_MAG_FIELD_NED_GAUSS)  # the simulator's default field
DECL = math.atan2(MAG_NED[1], MAG_NED[0])
DT = 0.004
HOME_ALT = 488.0
GPS_EVERY, BARO_EVERY, MAG_EVERY = 25, 5, 10  # frames: 10, 50, 25 Hz at 250 Hz
CFG = EkfConfig(gps_delay_s=0.0, mag_declination_rad=DECL)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def _qexp(r: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(r))
    if a < 1e-15:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[math.cos(a / 2)], math.sin(a / 2) * r / a])


def _R(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@dataclass
class Frame:
    t: float
    gyro: np.ndarray
    acc: np.ndarray
    mag: np.ndarray | None
    palt: float | None
    gps: tuple[float, np.ndarray, np.ndarray, float, float] | None
    truth: np.ndarray  # q, v, p, b_g, b_a, GPS error (N, E), baro height error, GPS D error (20)


def flight(seed: int, seconds: float, cfg: EkfConfig = CFG, p0: tuple[float, ...] = (0, 0, 0),
           yaw0: float = 0.3) -> list[Frame]:
    """A smooth 3D flight: body rates and NED acceleration are chosen functions of time; the
    truth integrates them exactly per frame (rates and specific force constant over a frame);
    sensors: the filter's noise model (white IMU noise of the configured densities, bias
    random walks, GPS/baro/heading white noise of the configured sigmas, the GPS position's
    Gauss-Markov error, drawn from its stationary law, and the barometer's random walk)."""
    rng = np.random.default_rng(seed)
    q = _qexp(np.array([0.0, 0.0, yaw0]))
    v = np.zeros(3)
    p = np.array(p0, dtype=float)
    bg = rng.normal(0, cfg.gyro_bias_sigma0_rad_s, 3)
    ba = rng.normal(0, cfg.accel_bias_sigma0_m_s2, 3) * 0.5
    s_gps = cfg.gps_pos_noise_m  # (the samples' eph)
    s_white, s_err = (math.sqrt(1.0 - cfg.gps_bias_share) * s_gps,
                      math.sqrt(cfg.gps_bias_share) * s_gps)
    b_gps = rng.normal(0, s_err, 2)
    s_gps_d = 1.5 * s_gps  # (the samples' epv)
    sd_white, sd_err = (math.sqrt(1.0 - cfg.gps_bias_share) * s_gps_d,
                        math.sqrt(cfg.gps_bias_share) * s_gps_d)
    b_gps_d = rng.normal(0, sd_err)
    phi = math.exp(-DT / cfg.gps_bias_tau_s)
    b_baro = 0.0
    out: list[Frame] = []
    sg, sa = cfg.gyro_noise / math.sqrt(DT), cfg.accel_noise / math.sqrt(DT)
    for k in range(1, int(round(seconds / DT)) + 1):
        t = k * DT
        s = min(1.0, t / 5.0)  # at rest first, then moving
        w = s * np.array([0.3 * math.sin(0.7 * t), 0.3 * math.cos(0.6 * t),
                          0.2 * math.sin(0.25 * t)])
        a = s * np.array([0.8 * math.sin(0.4 * t), 0.6 * math.cos(0.3 * t) - 0.6 * (s < 1.0),
                          0.3 * math.sin(0.5 * t)])
        R = _R(q)
        f = R.T @ (a - np.array([0, 0, G]))
        gyro = w + bg + rng.normal(0, sg, 3)
        acc = f + ba + rng.normal(0, sa, 3)
        # the truth over this frame (rate and specific force of the frame's end, held over it)
        p = p + v * DT + 0.5 * a * DT * DT
        v = v + a * DT
        q = _qmul(q, _qexp(w * DT))
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        bg = bg + rng.normal(0, cfg.gyro_bias_rw * math.sqrt(DT), 3)
        ba = ba + rng.normal(0, cfg.accel_bias_rw * math.sqrt(DT), 3)
        b_gps = phi * b_gps + rng.normal(0, s_err * math.sqrt(1.0 - phi * phi), 2)
        b_gps_d = phi * b_gps_d + rng.normal(0, sd_err * math.sqrt(1.0 - phi * phi))
        b_baro += rng.normal(0, cfg.baro_bias_rw_m * math.sqrt(DT))
        mag = palt = gps = None
        if k % MAG_EVERY == 0:  # the field turned about down by the heading noise
            d = rng.normal(0, cfg.heading_noise_rad)
            c, sn = math.cos(d), math.sin(d)
            m = np.array([c * MAG_NED[0] - sn * MAG_NED[1], sn * MAG_NED[0] + c * MAG_NED[1],
                          MAG_NED[2]])
            mag = _R(q).T @ m
        if k % BARO_EVERY == 0:
            palt = HOME_ALT - p[2] + b_baro + rng.normal(0, cfg.baro_noise_m)
        if k % GPS_EVERY == 0:
            gps = (t + cfg.gps_delay_s,
                   p + np.array([*(b_gps + rng.normal(0, s_white, 2)),
                                 b_gps_d + rng.normal(0, sd_white)]),
                   v + rng.normal(0, cfg.gps_vel_noise_m_s, 3), s_gps, s_gps_d)
        out.append(Frame(t, gyro, acc, mag, palt, gps,
                         np.concatenate([q, v, p, bg, ba, b_gps, [b_baro, b_gps_d]])))
    return out


def _err(truth: np.ndarray, est: np.ndarray) -> np.ndarray:
    """The error state taking the estimate to the truth (18)."""
    qe = _qmul(est[0:4] * np.array([1, -1, -1, -1]), truth[0:4])
    qe = qe if qe[0] >= 0 else -qe
    return np.concatenate([2.0 * qe[1:4], truth[4:] - est[4:]])


def _run(f: Ekf, frames: list[Frame], delay_frames: int = 0) -> list[int]:
    """Feed ``frames``; each GPS sample ``delay_frames`` frames after its time of validity."""
    sts = []
    late: dict[int, tuple[float, np.ndarray, np.ndarray, float, float]] = {}
    for k, fr in enumerate(frames):
        if fr.gps is not None:
            late[k + delay_frames] = fr.gps
        sts.append(f.step(fr.t, DT, fr.gyro, fr.acc, fr.mag, fr.palt, late.pop(k, None)))
    return sts


def _baro_ref(frames: list[Frame]) -> float:
    """The filter's height reference (z = 0): the barometer sample it holds when it
    initialises, at the first frame by which both a magnetometer and a barometer sample came."""
    ref = None
    mag = False
    for fr in frames:
        ref = fr.palt if fr.palt is not None else ref
        mag = mag or fr.mag is not None
        if mag and ref is not None:
            return ref
    raise AssertionError("never initialised")


def test_nees_averaged_over_seeds_is_inside_its_95_percent_interval() -> None:
    seeds = range(16)
    checks = (15.0, 20.0)  # (at 10 s, 5 s into the motion, the gyro biases are still converging)
    nees = {c: [] for c in checks}
    for seed in seeds:
        frames = flight(seed, max(checks))
        f = Ekf(CFG)
        shift = None
        for fr in frames:
            f.step(fr.t, DT, fr.gyro, fr.acc, fr.mag, fr.palt, fr.gps)
            if shift is None and f.initialized:
                # the barometer's error in the filter's frame (z = 0: the initialisation's
                # height, home's): its reference sample's error taken off
                shift = HOME_ALT - _baro_ref(frames)
            c = round(fr.t, 6)
            if c in nees:
                truth = fr.truth.copy()
                truth[18] += shift
                e = _err(truth, f.nominal)
                nees[c].append(float(e @ np.linalg.solve(f.P, e)))
    m = len(seeds)
    n = ek.NE
    lo, hi = chi2.ppf(0.025, n * m) / m, chi2.ppf(0.975, n * m) / m
    for c, vals in nees.items():
        assert lo <= np.mean(vals) <= hi, (c, np.mean(vals), lo, hi)


def _level_tilt_after(seconds: float, yaw_rate: float, cfg: EkfConfig, seed: int = 0) -> float:
    """The tilt error (rad) of the filter after ``seconds`` level and still or turning about
    down at ``yaw_rate``, with unbiased sensors: white IMU noise, a 3-axis magnetometer
    noise of the LIS3MDL's 3.2 mG (the simulator's), GPS at rest."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / DT))
    sg, sa = cfg.gyro_noise / math.sqrt(DT), cfg.accel_noise / math.sqrt(DT)
    gyro = rng.normal(0.0, sg, (n, 3)) + np.array([0.0, 0.0, yaw_rate])
    acc = rng.normal(0.0, sa, (n, 3)) + np.array([0.0, 0.0, -G])
    nmag = rng.normal(0.0, 3.2e-3, (n, 3))
    f = Ekf(cfg)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(1, n + 1):
        t = k * DT
        q = _qexp(np.array([0.0, 0.0, 1.06 + yaw_rate * t]))
        mag = _R(q).T @ MAG_NED + nmag[k - 1] if k % 4 == 0 else None
        palt = HOME_ALT + 0.1 * rng.standard_normal() if k % BARO_EVERY == 0 else None
        gps = ((t, 0.3 * rng.standard_normal(3), 0.05 * rng.standard_normal(3), 1.24)
               if k % GPS_EVERY == 0 else None)
        f.step(t, DT, gyro[k - 1], acc[k - 1], mag, palt, gps)
    e = _err(np.concatenate([q, np.zeros(ek.NX - 4)]), f.nominal)
    d = _R(q).T @ np.array([0.0, 0.0, 1.0])  # (the yaw axis in body axes)
    return float(np.linalg.norm(e[0:3] - d * (d @ e[0:3])))


def test_the_heading_fusion_leaves_a_level_tilt_still() -> None:
    """Still and in a slow turn, unbiased sensors: the tilt error stays at the noise's
    (~0.5 mrad). With the heading's Jacobian at the noisy field sample it was 0.0074 rad
    after 20 s (0.056 after 100 s)."""
    for rate in (0.0, 0.05):
        assert _level_tilt_after(20.0, rate, EkfConfig(gps_delay_s=0.0)) < 0.003, rate


def test_the_filter_field_is_the_simulator_field() -> None:
    from simulator.sensors import ZURICH_MAG_FIELD_NED_GAUSS

    m, c = ZURICH_MAG_FIELD_NED_GAUSS, EkfConfig()
    assert math.isclose(c.mag_declination_rad, math.atan2(m[1], m[0]), abs_tol=1e-9)
    assert math.isclose(c.mag_inclination_rad, math.atan2(m[2], math.hypot(m[0], m[1])),
                        abs_tol=1e-9)


def test_converges_from_a_wrong_yaw_and_position() -> None:
    frames = flight(3, 30.0, p0=(30.0, -20.0, 0.0))
    first = next(i for i, fr in enumerate(frames) if fr.mag is not None)
    wrong = _qexp(np.array([0.0, 0.0, 0.8]))  # the first field sample 0.8 rad off in yaw
    frames[first].mag = _R(wrong).T @ frames[first].mag
    f = Ekf(CFG)
    f.step(frames[0].t, DT, frames[0].gyro, frames[0].acc, frames[0].mag, frames[0].palt)
    for fr in frames[1:first + 2]:
        f.step(fr.t, DT, fr.gyro, fr.acc, fr.mag, fr.palt, fr.gps)
    yaw_err0 = abs(_err(frames[first + 1].truth, f.nominal)[2])
    assert yaw_err0 > 0.5 and np.linalg.norm(f.p_ned_m[0:2] - [30, -20]) > 30
    _run(f, frames[first + 2:])
    e = _err(frames[-1].truth, f.nominal)
    assert np.linalg.norm(e[0:3]) < 0.03
    # what GPS sees, position + its error, converges; the split between the two is the
    # GPS error's prior (0.48 m), and the position is within 3 sigma of it
    assert np.linalg.norm(e[6:8] + e[15:17]) < 0.5
    assert np.all(np.abs(e[6:8]) < 3.0 * np.sqrt(np.diag(f.P)[6:8]))
    assert f.status() & ek.NAV_VALID


def test_delayed_gps_gives_the_estimate_of_gps_at_its_time_of_validity() -> None:
    delay = 0.15
    frames = flight(4, 12.0)
    for fr in frames[-60:]:  # (samples the late filter would get after the end)
        fr.gps = None
    now = Ekf(CFG)  # gets each sample at its time of validity
    _run(now, frames)
    late_cfg = replace(CFG, gps_delay_s=delay)
    late = Ekf(late_cfg)  # gets each sample 0.15 s later, stamped time_usec = arrival
    dframes = [replace(fr, gps=None if fr.gps is None else (fr.gps[0] + delay, *fr.gps[1:]))
               for fr in frames]
    sts = _run(late, dframes, delay_frames=round(delay / DT))
    assert sum(bool(s & ek.GPS_FUSED) for s in sts) > 30
    np.testing.assert_allclose(late.nominal, now.nominal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(late.P, now.P, rtol=0, atol=1e-12)
    assert late.count(ek.N_REPLAY) > 0
    # the same late samples taken as current (no delay configured) give another estimate
    naive = Ekf(CFG)
    _run(naive, dframes, delay_frames=round(delay / DT))
    assert np.abs(naive.nominal[4:10] - now.nominal[4:10]).max() > 1e-3


def test_gps_older_than_the_buffer_is_rejected_and_counted() -> None:
    frames = flight(5, 6.0)
    f = Ekf(CFG)
    _run(f, frames)
    before = f.nominal
    n = f.count(ek.N_GPS_OLD)
    st = f.step(frames[-1].t + DT, DT, frames[-1].gyro, frames[-1].acc, None, None,
                (frames[-1].t - 1.0, np.zeros(3), np.zeros(3), 0.5))
    assert st & ek.GPS_OLD and f.count(ek.N_GPS_OLD) == n + 1
    assert not st & ek.GPS_FUSED
    assert np.abs(f.nominal[4:10] - before[4:10]).max() < 0.01


def test_gating_rejects_an_outlier_and_counts_it() -> None:
    frames = flight(6, 15.0)
    k = next(i for i, fr in enumerate(frames) if fr.t > 12.0 and fr.gps is not None)
    t, p, v, eph, epv = frames[k].gps
    frames[k].gps = (t, p + np.array([40.0, 0.0, 0.0]), v, eph, epv)
    f = Ekf(CFG)
    sts = _run(f, frames)
    assert sts[k] & ek.GATE_GPS_POS and not sts[k] & ek.GATE_GPS_VEL
    assert f.count(ek.N_REJ_POS) == 1
    assert f.test_ratios[0] <= 1.0  # (the next samples pass again)
    e = _err(frames[-1].truth, f.nominal)
    assert np.linalg.norm(e[6:8] + e[15:17]) < 0.5  # (position + GPS error: what GPS sees)
    assert not sts[-1] & ek.DIVERGED


def test_gps_rejected_for_longer_than_the_divergence_time_is_diverged_and_lost() -> None:
    cfg = replace(CFG, diverge_time_s=2.0, gps_timeout_s=3.0)
    frames = flight(7, 14.0, cfg)
    for fr in frames:
        if fr.gps is not None and fr.t > 8.0:
            fr.gps = (fr.gps[0], fr.gps[1] + np.array([80.0, 0.0, 0.0]), *fr.gps[2:])
    f = Ekf(cfg)
    sts = _run(f, frames)
    t = np.array([fr.t for fr in frames])
    div = np.array([bool(s & ek.DIVERGED) for s in sts])
    lost = np.array([bool(s & ek.NAV_LOST) for s in sts])
    assert not div[t < 9.9].any() and div[t > 10.2].all()
    # velocity still fuses: GPS is not lost, only its position is rejected; a GPS rejected
    # while present is never reset to
    assert not lost.any()
    assert f.count(ek.N_GPS_RESET) == 0 and not any(s & ek.GPS_RESET for s in sts)


def test_gps_rejected_for_the_reject_reset_time_is_reset_to() -> None:
    """Position rejected from 8 s (80 m off): diverged after 2 s, reset to the sample after
    4 s of continuous rejection (the first failure at the first sample after 8 s), then
    fused: not diverged, the estimate where GPS says."""
    cfg = replace(CFG, diverge_time_s=2.0, gps_timeout_s=3.0, gps_reject_reset_s=4.0)
    frames = flight(7, 16.0, cfg)
    off = np.array([80.0, 0.0, 0.0])
    for fr in frames:
        if fr.gps is not None and fr.t > 8.0:
            fr.gps = (fr.gps[0], fr.gps[1] + off, *fr.gps[2:])
    first = next(fr.t for fr in frames if fr.gps is not None and fr.t > 8.0)
    f = Ekf(cfg)
    sts = _run(f, frames)
    t = np.array([fr.t for fr in frames])
    div = np.array([bool(s & ek.DIVERGED) for s in sts])
    reset = [i for i, s in enumerate(sts) if s & ek.GPS_RESET]
    assert len(reset) == 1 and abs(t[reset[0]] - (first + 4.0)) < 1e-6
    assert div[(t > first + 2.01) & (t < first + 3.99)].all() and not div[t > first + 4.1].any()
    assert f.count(ek.N_GPS_RESET) == 1
    d = f.state_vector()[ek.S_RESET_D_NE:ek.S_RESET_D_NE + 2]
    assert abs(d[0] - 80.0) < 2.0 and abs(d[1]) < 2.0
    e = _err(frames[-1].truth, f.nominal)
    assert abs(e[6] + e[15] + 80.0) < 0.5  # (position + GPS error: what the offset GPS sees)


def test_gps_loss_dead_reckons_then_nav_is_lost() -> None:
    cfg = replace(CFG, gps_timeout_s=2.0)
    frames = flight(8, 12.0, cfg)
    for fr in frames:
        if fr.t > 8.0:
            fr.gps = None
    f = Ekf(cfg)
    sts = _run(f, frames)
    t = np.array([fr.t for fr in frames])
    valid = np.array([bool(s & ek.NAV_VALID) for s in sts])
    lost = np.array([bool(s & ek.NAV_LOST) for s in sts])
    assert valid[(t > 5) & (t < 9.9)].all() and not valid[t > 10.1].any()
    assert lost[t > 10.1].all() and not lost[t < 9.9].any()
    e = _err(frames[-1].truth, f.nominal)
    assert np.linalg.norm(e[6:8]) < 3.0  # dead-reckoned 4 s


def test_after_an_outage_a_rejected_gps_resets_position_and_velocity_and_nav_is_valid() -> None:
    """GPS absent 8-14 s while the accelerometer reads 0.5 m/s^2 too much north (a disturbance
    the filter does not model): 6 s of dead reckoning put it ~9 m and ~3 m/s off, beyond the
    gates. The first sample after the outage resets the velocity to the sample and the
    position to the sample less the GPS error estimate, exactly; the filter then tracks."""
    cfg = replace(CFG, gps_timeout_s=2.0)
    frames = flight(11, 20.0, cfg)
    for fr in frames:
        if 8.0 < fr.t <= 14.0:
            fr.gps = None
            R = _R(fr.truth[0:4])
            fr.acc = fr.acc + R.T @ np.array([0.5, 0.0, 0.0])
    k = next(i for i, fr in enumerate(frames) if fr.t > 14.0 and fr.gps is not None)
    f = Ekf(cfg)
    sts = _run(f, frames[:k])
    assert sts[-1] & ek.NAV_LOST and not sts[-1] & ek.NAV_VALID
    off = frames[k - 1].truth[7:9] - f.p_ned_m[0:2]
    assert abs(off[0]) > 5.0  # (~9 m north off, about 0.25 t^2)
    fr = frames[k]
    st = f.step(fr.t, DT, fr.gyro, fr.acc, fr.mag, fr.palt, fr.gps)
    assert st & ek.GPS_RESET and st & ek.GPS_FUSED and st & ek.NAV_VALID
    assert f.count(ek.N_GPS_RESET) == 2  # velocity and position
    np.testing.assert_array_equal(f.v_ned_m_s, fr.gps[2])
    np.testing.assert_array_equal(f.p_ned_m[0:2], fr.gps[1][0:2] - f.gps_error_ne_m)
    P = f.P
    rp = (1.0 - cfg.gps_bias_share) * cfg.gps_pos_noise_m ** 2
    assert P[6, 6] == P[15, 15] + rp and P[6, 15] == -P[15, 15]
    assert P[3, 3] == cfg.gps_vel_noise_m_s ** 2 and P[3, 0] == 0.0
    sts = _run(f, frames[k + 1:])
    assert f.count(ek.N_GPS_RESET) == 2 and sts[-1] & ek.NAV_VALID
    assert not any(s & ek.GATE_GPS_POS for s in sts[250:])  # (fusing again after 1 s)
    e = _err(frames[-1].truth, f.nominal)
    assert np.linalg.norm(e[6:8]) < 1.0 and np.linalg.norm(e[3:6]) < 0.3


def test_non_finite_inputs_are_rejected_with_the_state_unchanged() -> None:
    frames = flight(9, 6.0)
    a, b = Ekf(CFG), Ekf(CFG)
    _run(a, frames)
    _run(b, frames)
    fr = frames[-1]
    t = fr.t + DT
    nan3 = np.array([np.nan, 0.0, 0.0])
    before = a.state_vector()
    for bad in ((nan3, fr.acc), (fr.gyro, nan3)):
        st = a.step(t, DT, *bad, fr.mag, fr.palt)
        assert st & ek.REJECT_IMU
        np.testing.assert_array_equal(a.nominal, before[ek._X:ek._X + ek.NX])
        np.testing.assert_array_equal(a.P, b.P)
    assert a.step(math.nan, DT, fr.gyro, fr.acc) & ek.REJECT_IMU
    assert not a.healthy
    np.testing.assert_array_equal(a.nominal, b.nominal)
    # a bad mag / baro / GPS sample only drops that sample
    st = a.step(t, DT, fr.gyro, fr.acc, nan3, math.inf, (t, nan3, np.zeros(3), 0.5))
    assert st & ek.REJECT_MAG and st & ek.REJECT_BARO and st & ek.REJECT_GPS
    b.step(t, DT, fr.gyro, fr.acc, None, None, None)
    np.testing.assert_array_equal(a.nominal, b.nominal)
    np.testing.assert_array_equal(a.P, b.P)
    assert a.count(ek.N_BAD_GPS) == 1 and a.count(ek.N_BAD_IMU) == 3
    assert np.isfinite(a.state_vector()[ek._X:ek._DX]).all()
