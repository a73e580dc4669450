"""Onboard estimator against truth generated analytically (no plant): rest, rotation, climb,
gyro bias, NaN rejection, health."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from autopilot.estimator import ZURICH_MAG_DECLINATION_RAD, EstimatorConfig, StateEstimator
from protocols.kinematics import R_ned_frd_from_quat_wxyz, quat_wxyz_from_ypr
from simulator.sensors import (
    ZURICH_MAG_FIELD_NED_GAUSS,
    Fresh,
    SensorConfig,
    SensorSample,
    SensorSuite,
)

G = 9.81
DT = 0.002
Z3 = np.zeros(3)
# truth(t) -> p_ned, v_ned, q_wxyz, omega_frd, specific_force_frd
Truth = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _feed(est: StateEstimator, s: SensorSample) -> None:
    est.update(
        s.t_s,
        DT,
        s.gyro_frd_rad_s,
        s.accel_frd_m_s2,
        s.mag_frd_gauss if s.fresh & Fresh.MAG else None,
        s.pressure_alt_m if s.fresh & Fresh.BARO else None,
    )


def _run(
    truth: Truth,
    t_end: float,
    cfg: SensorConfig,
    seed: int = 1,
    probe: Callable[[float, StateEstimator], None] | None = None,
) -> tuple[StateEstimator, SensorSuite]:
    suite = SensorSuite(cfg, np.random.default_rng(seed))
    est = StateEstimator()
    for k in range(1, int(round(t_end / DT)) + 1):
        t = k * DT
        _feed(est, suite.sample(t, *truth(t)))
        if probe is not None:
            probe(t, est)
    return est, suite


def _static(ypr: np.ndarray) -> Truth:
    q = quat_wxyz_from_ypr(ypr)
    f = R_ned_frd_from_quat_wxyz(q).T @ np.array([0.0, 0.0, -G])
    return lambda t: (Z3, Z3, q, Z3, f)


def _angle_between(q1: np.ndarray, q2: np.ndarray) -> float:
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(q1, q2)))))


def test_declination_matches_the_simulated_field() -> None:
    n, e, _ = ZURICH_MAG_FIELD_NED_GAUSS
    assert math.atan2(e, n) == pytest.approx(ZURICH_MAG_DECLINATION_RAD, abs=1e-15)
    assert EstimatorConfig().mag_declination_rad == ZURICH_MAG_DECLINATION_RAD


def test_ideal_sensors_initialise_exactly() -> None:
    ypr = np.array([math.radians(-120.0), math.radians(7.0), math.radians(-4.0)])
    est, _ = _run(_static(ypr), 0.1, SensorConfig.ideal())
    np.testing.assert_allclose(est.ypr, ypr, atol=1e-9)
    np.testing.assert_allclose(est.omega_frd, Z3, atol=1e-12)
    assert est.z_ned_m == pytest.approx(0.0, abs=1e-9)
    assert est.initialized and not est.healthy  # not settled yet


def test_rest_with_realistic_noise_converges_level_heading_and_bias() -> None:
    ypr = np.array([math.radians(40.0), math.radians(1.0), math.radians(-2.0)])
    seen: dict[str, bool] = {}

    def probe(t: float, est: StateEstimator) -> None:
        if t < 2.9:
            seen["early_healthy"] = seen.get("early_healthy", False) or est.healthy

    est, suite = _run(_static(ypr), 30.0, SensorConfig(), seed=5, probe=probe)
    err = np.degrees(est.ypr - ypr)
    assert abs(err[1]) < 0.5 and abs(err[2]) < 0.5  # level within the accel-bias tilt
    assert abs(err[0]) < 1.5  # heading: mag bias residual 2 mG on 0.21 G ~ 0.5 deg per axis
    assert est.healthy and not seen["early_healthy"]
    # turn-on gyro bias ~0.5 deg/s per axis, estimated to a few hundredths
    b_err = np.degrees(est.gyro_bias_frd_rad_s - suite.gyro_bias_frd_rad_s)
    assert np.all(np.abs(b_err[:2]) < 0.03) and abs(b_err[2]) < 0.06
    assert np.linalg.norm(np.degrees(suite.gyro_bias_frd_rad_s)) > 0.3  # there was one
    assert abs(est.z_ned_m) < 0.2 and abs(est.vz_ned_m_s) < 0.1


# Body-fixed accel and mag turn-on biases cannot be told from attitude error by this filter:
# while the vehicle turns they make a heading/tilt error that varies with heading (~1-1.5 deg
# here), which it partly reads as gyro bias. Without them (noise and random walks only) the
# error stays well below 0.5 deg.
@pytest.mark.parametrize(
    ("cfg", "tol_deg", "rate_tol_deg_s"),
    [
        (SensorConfig(), 2.0, 0.3),
        (SensorConfig(mag_turn_on_bias_sigma=0.0, accel_turn_on_bias_sigma=0.0), 0.5, 0.1),
    ],
)
def test_tracks_constant_rate_rotation(
    cfg: SensorConfig, tol_deg: float, rate_tol_deg_s: float
) -> None:
    # Rotation about world down at r with a fixed tilt R0: R(t) = Rz(r t) R0, body rates
    # omega = r R0^T e3 (constant), ypr_rate = (r, 0, 0) exactly.
    r = math.radians(30.0)
    ypr0 = np.array([0.2, math.radians(-8.0), math.radians(12.0)])
    R0 = R_ned_frd_from_quat_wxyz(quat_wxyz_from_ypr(ypr0))
    omega = r * R0.T @ np.array([0.0, 0.0, 1.0])

    def truth(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ypr = ypr0 + np.array([r * t, 0.0, 0.0])
        q = quat_wxyz_from_ypr(ypr)
        f = R_ned_frd_from_quat_wxyz(q).T @ np.array([0.0, 0.0, -G])
        return Z3, Z3, q, omega, f

    worst = [0.0]
    rates: list[np.ndarray] = []

    def probe(t: float, est: StateEstimator) -> None:
        if t > 5.0:
            worst[0] = max(worst[0], _angle_between(est.q_wxyz, truth(t)[2]))
        if t > 9.0:
            rates.append(est.ypr_rate)

    est, suite = _run(truth, 10.0, cfg, seed=2, probe=probe)
    assert math.degrees(worst[0]) < tol_deg
    tol = math.radians(rate_tol_deg_s)
    np.testing.assert_allclose(np.mean(rates, axis=0), [r, 0.0, 0.0], atol=tol)
    np.testing.assert_allclose(est.omega_frd, omega, atol=tol + math.radians(0.2))  # + noise


def test_tracks_climb() -> None:
    # Level, at rest for 5 s, then z(t) = -v (s - tau (1 - exp(-s / tau))), s = t - 5:
    # vz = -v (1 - exp(-s / tau)), az = -(v / tau) exp(-s / tau); accel reads az - g.
    v, tau, t0 = 1.0, 1.0, 5.0
    q = quat_wxyz_from_ypr(np.array([0.3, 0.0, 0.0]))

    def kin(t: float) -> tuple[float, float, float]:
        s = max(0.0, t - t0)
        e = math.exp(-s / tau)
        return -v * (s - tau * (1.0 - e)), -v * (1.0 - e), (-(v / tau) * e if t > t0 else 0.0)

    def truth(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        z, vz, az = kin(t)
        return np.array([0.0, 0.0, z]), np.array([0.0, 0.0, vz]), q, Z3, np.array([0, 0, az - G])

    errs: list[tuple[float, float]] = []

    def probe(t: float, est: StateEstimator) -> None:
        if t > 7.0:
            z, vz, _ = kin(t)
            errs.append((est.z_ned_m - z, est.vz_ned_m_s - vz))

    est, _ = _run(truth, 20.0, SensorConfig(), seed=4, probe=probe)
    e = np.abs(np.array(errs))
    assert kin(20.0)[0] < -13.0  # it did climb
    assert e[:, 0].max() < 0.3 and e[:, 1].max() < 0.15
    assert np.sqrt(np.mean(e[:, 1] ** 2)) < 0.06


def _converged() -> tuple[StateEstimator, SensorSuite, float]:
    est, suite = _run(_static(np.array([0.5, 0.01, 0.02])), 4.0, SensorConfig(), seed=9)
    assert est.healthy
    return est, suite, 4.0


def _outputs(est: StateEstimator) -> np.ndarray:
    return np.concatenate(
        [
            est.q_wxyz,
            est.ypr,
            est.ypr_rate,
            est.omega_frd,
            est.gyro_bias_frd_rad_s,
            [est.z_ned_m, est.vz_ned_m_s],
        ]
    )


@pytest.mark.parametrize("bad", ["gyro", "accel", "dt", "t"])
def test_rejects_non_finite_imu_without_changing_state(bad: str) -> None:
    est, _, t = _converged()
    before = _outputs(est)
    gyro, acc = np.zeros(3), np.array([0.0, 0.0, -G])
    dt, tt = DT, t + DT
    if bad == "gyro":
        gyro[1] = math.nan
    elif bad == "accel":
        acc[2] = math.inf
    elif bad == "dt":
        dt = math.nan
    else:
        tt = math.nan
    est.update(tt, dt, gyro, acc, np.array(ZURICH_MAG_FIELD_NED_GAUSS), 488.0)
    np.testing.assert_array_equal(_outputs(est), before)
    assert est.rejected_count == 1 and not est.healthy
    est.update(t + 2 * DT, DT, np.zeros(3), np.array([0.0, 0.0, -G]))
    assert est.healthy and np.all(np.isfinite(_outputs(est)))


def test_non_finite_mag_or_baro_only_drops_that_correction() -> None:
    a, _, t = _converged()
    b, _, _ = _converged()
    gyro, acc = np.array([0.001, 0.0, 0.0]), np.array([0.0, 0.0, -G])
    a.update(t + DT, DT, gyro, acc, np.array([math.nan, 0.2, 0.4]), math.inf)
    b.update(t + DT, DT, gyro, acc)
    np.testing.assert_array_equal(_outputs(a), _outputs(b))
    assert a.rejected_count == 2 and b.rejected_count == 0


def test_stale_baro_makes_unhealthy() -> None:
    est, _, t = _converged()
    acc = np.array([0.0, 0.0, -G])
    for k in range(1, 400):  # 0.8 s of IMU only
        est.update(t + k * DT, DT, np.zeros(3), acc, np.array(ZURICH_MAG_FIELD_NED_GAUSS), None)
    assert not est.healthy
    est.update(t + 400 * DT, DT, np.zeros(3), acc, None, est.reference_alt_m)
    assert est.healthy
    est.reset()
    assert not est.initialized and not est.healthy and est.rejected_count == 0
