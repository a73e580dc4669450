"""Sensor models: exact truth when ideal, noise and bias statistics, schedule, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocols import units
from protocols.kinematics import quat_wxyz_from_ypr
from simulator.sensors import (
    ZURICH_MAG_FIELD_NED_GAUSS,
    Fresh,
    SensorConfig,
    SensorSample,
    SensorSuite,
)

G = 9.81
Z3 = np.zeros(3)
Q_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
F_REST = np.array([0.0, 0.0, -G])


def _rest(suite: SensorSuite, t: float, q: np.ndarray = Q_LEVEL) -> SensorSample:
    return suite.sample(t, Z3, Z3, q, Z3, F_REST)


def test_isa_hand_values() -> None:
    assert units.isa_pressure_pa(0.0) == 101325.0
    # by hand: T = 288.15 - 0.0065 * 488 = 284.978 K; p = 101325 (284.978 / 288.15)^5.25588
    hand = 101325.0 * (284.978 / 288.15) ** 5.25588
    assert hand == pytest.approx(95598.3, abs=0.5)
    assert units.isa_pressure_pa(488.0) == pytest.approx(hand, abs=0.05)


def test_ideal_at_rest_is_exact_truth() -> None:
    suite = SensorSuite(SensorConfig.ideal(), np.random.default_rng(0))
    s = _rest(suite, 0.002)
    assert s.fresh == Fresh.ACCEL | Fresh.GYRO | Fresh.MAG | Fresh.BARO | Fresh.GPS
    np.testing.assert_array_equal(s.accel_frd_m_s2, [0.0, 0.0, -9.81])
    np.testing.assert_array_equal(s.gyro_frd_rad_s, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(s.mag_frd_gauss, ZURICH_MAG_FIELD_NED_GAUSS)
    assert s.abs_pressure_pa == units.isa_pressure_pa(488.0)
    assert s.abs_pressure_pa == pytest.approx(95598.28, abs=0.05)
    assert s.pressure_alt_m == pytest.approx(488.0, abs=1e-6)
    assert s.temperature_degc == pytest.approx(288.15 - 0.0065 * 488.0 - 273.15, abs=1e-9)
    np.testing.assert_array_equal(s.gps_p_ned_m, Z3)


def test_ideal_mag_rotates_into_body_and_baro_follows_altitude() -> None:
    suite = SensorSuite(SensorConfig.ideal(), np.random.default_rng(0))
    q_east = quat_wxyz_from_ypr(np.array([math.pi / 2, 0.0, 0.0]))  # nose east, right wing south
    s = suite.sample(0.01, np.array([0.0, 0.0, -100.0]), Z3, q_east, Z3, F_REST)
    n, e, d = ZURICH_MAG_FIELD_NED_GAUSS
    np.testing.assert_allclose(s.mag_frd_gauss, [e, -n, d], atol=1e-15)
    assert s.pressure_alt_m == pytest.approx(588.0, abs=1e-6)
    assert s.abs_pressure_pa < units.isa_pressure_pa(488.0) - 1100.0  # ~12 Pa/m near ground


def test_ideal_zeroes_every_noise_and_keeps_the_rest() -> None:
    ideal, real = SensorConfig.ideal(), SensorConfig()
    for name in (
        "gyro_noise_density",
        "accel_bias_random_walk",
        "mag_noise_sigma_gauss",
        "baro_turn_on_bias_sigma_pa",
        "gps_vel_sigma_d_m_s",
        "temperature_noise_sigma_degc",
    ):
        assert getattr(ideal, name) == 0.0 < getattr(real, name)
    assert ideal.home_alt_m == real.home_alt_m == 488.0
    assert ideal.mag_field_ned_gauss == real.mag_field_ned_gauss
    with pytest.raises(ValueError):
        SensorConfig(mag_rate_hz=0.0)
    with pytest.raises(ValueError):
        SensorConfig(gyro_noise_density=-1.0)


def test_white_noise_std_is_density_times_sqrt_rate() -> None:
    dt, n = 0.002, 20000  # 500 Hz
    cfg = SensorConfig.ideal(
        gyro_noise_density=1e-3,
        accel_noise_density=2e-3,
        mag_noise_sigma_gauss=3e-3,
        baro_noise_sigma_pa=1.5,
    )
    suite = SensorSuite(cfg, np.random.default_rng(42))
    gyro, acc, mag, baro = [], [], [], []
    for k in range(1, n + 1):
        s = _rest(suite, k * dt)
        gyro.append(s.gyro_frd_rad_s)
        acc.append(s.accel_frd_m_s2 - F_REST)
        if s.fresh & Fresh.MAG:
            mag.append(s.mag_frd_gauss - ZURICH_MAG_FIELD_NED_GAUSS)
        if s.fresh & Fresh.BARO:
            baro.append(s.abs_pressure_pa - units.isa_pressure_pa(488.0))
    # relative sampling error of a std from N samples ~ 1/sqrt(2N): 0.5 % (IMU), 2 % (baro)
    np.testing.assert_allclose(np.std(gyro, axis=0), 1e-3 * math.sqrt(500.0), rtol=0.03)
    np.testing.assert_allclose(np.std(acc, axis=0), 2e-3 * math.sqrt(500.0), rtol=0.03)
    np.testing.assert_allclose(np.std(mag, axis=0), 3e-3, rtol=0.06)
    assert np.std(baro) == pytest.approx(1.5, rel=0.12)
    assert abs(np.mean(gyro)) < 4 * 1e-3 * math.sqrt(500.0) / math.sqrt(3 * n)
    assert len(mag) == n // 5 + 1 and len(baro) == n // 10 + 1  # t = 0.002 .. 40 s, both ends


def test_bias_random_walk_grows_like_sqrt_t() -> None:
    k_g, k_a, dt, steps, runs = 2e-3, 5e-3, 0.01, 400, 64
    cfg = SensorConfig.ideal(gyro_bias_random_walk=k_g, accel_bias_random_walk=k_a)
    b1: list[np.ndarray] = []  # normalised biases at t = 1 s
    b4: list[np.ndarray] = []  # and t = 4 s
    for seed in range(runs):
        suite = SensorSuite(cfg, np.random.default_rng(seed))
        for k in range(1, steps + 1):
            _rest(suite, k * dt)
            if k in (100, 400):
                b = np.concatenate(
                    [suite.gyro_bias_frd_rad_s / k_g, suite.accel_bias_frd_m_s2 / k_a]
                )
                (b1 if k == 100 else b4).append(b)
    # the first call uses 1/imu_rate_hz = 2 ms: t = 0.992 s and 3.992 s of walk
    var1 = np.mean(np.square(b1)) / (0.99 + 0.002)
    var4 = np.mean(np.square(b4)) / (3.99 + 0.002)
    # 384 independent walks: a variance estimate is good to sqrt(2/384) = 7 % (1 sigma)
    assert var1 == pytest.approx(1.0, rel=0.25)
    assert var4 == pytest.approx(1.0, rel=0.25)


def test_schedule_and_held_values() -> None:
    suite = SensorSuite(SensorConfig(), np.random.default_rng(3))
    counts = {f: 0 for f in Fresh}
    last_mag = None
    for k in range(1, 500):  # t in (0, 1) s at 500 Hz: grid cells 0..rate-1
        s = _rest(suite, k * 0.002)
        for f in Fresh:
            counts[f] += bool(s.fresh & f)
        if not s.fresh & Fresh.MAG:
            np.testing.assert_array_equal(s.mag_frd_gauss, last_mag)
        last_mag = s.mag_frd_gauss
    assert counts == {
        Fresh.ACCEL: 499,
        Fresh.GYRO: 499,
        Fresh.MAG: 100,
        Fresh.BARO: 50,
        Fresh.GPS: 10,
        Fresh.VISION: 0,  # (off by default)
    }
    with pytest.raises(ValueError):
        _rest(suite, 0.5)


def test_seeded_determinism() -> None:
    def run(seed: int) -> np.ndarray:
        suite = SensorSuite(SensorConfig(), np.random.default_rng(seed))
        rows = []
        for k in range(1, 301):
            s = _rest(suite, k * 0.002)
            rows.append(
                np.concatenate(
                    [
                        s.accel_frd_m_s2,
                        s.gyro_frd_rad_s,
                        s.mag_frd_gauss,
                        [s.abs_pressure_pa, s.temperature_degc],
                        s.gps_p_ned_m,
                    ]
                )
            )
        return np.array(rows)

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a, b)
    assert not np.any(a == c)


def test_realistic_turn_on_bias_is_drawn_and_applied() -> None:
    suite = SensorSuite(SensorConfig(), np.random.default_rng(11))
    b = suite.gyro_bias_frd_rad_s
    assert np.all(b != 0.0) and np.all(np.abs(b) < 5 * math.radians(0.5))
    gyro = np.mean([_rest(suite, k * 0.002).gyro_frd_rad_s for k in range(1, 2001)], axis=0)
    np.testing.assert_allclose(gyro, b, atol=2e-4)


# Recorded with the per-call SensorSuite.sample and the Python encoders (commit a454eb9), whose
# GPS was white noise of 0.5 m / 0.8 m on the truth of the sample time: the same GPS settings
# (no bias, no latency) give the same stream.
SENSOR_STREAM_SHA256 = "d67d5b2ee739f6f2e37bdb3efca904e1bd10be8856435680342b683f42f14d84"
WHITE_GPS = dict(gps_pos_sigma_ne_m=0.5, gps_pos_sigma_d_m=0.8, gps_bias_sigma_ne_m=0.0,
                 gps_bias_sigma_d_m=0.0, gps_latency_s=0.0)


def test_sensor_stream_equals_the_recorded_per_call_draws() -> None:
    import hashlib

    suite = SensorSuite(SensorConfig(**WHITE_GPS, mag_field_ned_gauss=(0.21, 0.016, 0.43)),
                        np.random.default_rng(5))  # (the field the digest was recorded with)
    h = hashlib.sha256()
    for k in range(1, 701):
        p = np.array([0.1 * k, -0.05 * k, -0.02 * k])
        v = np.array([1.0, -0.5, -0.2])
        q = quat_wxyz_from_ypr(np.array([0.01 * k, 0.2 * math.sin(0.01 * k), -0.1]))
        w = np.array([0.1, -0.2, 0.3 * math.cos(0.02 * k)])
        f = np.array([0.3, -0.1, -9.7])
        s = suite.sample(k * 0.004, p, v, q, w, f)
        h.update(np.concatenate([s.accel_frd_m_s2, s.gyro_frd_rad_s, s.mag_frd_gauss,
                                 [s.abs_pressure_pa, s.pressure_alt_m, s.temperature_degc],
                                 s.gps_p_ned_m, s.gps_v_ned_m_s, [s.t_s, s.fresh]]).tobytes())
        if k == 350:
            suite.reset()  # draws from the same stream, as before
    assert h.hexdigest() == SENSOR_STREAM_SHA256


def test_block_draws_are_the_per_call_stream() -> None:
    rng = np.random.default_rng(9)
    ref = np.random.default_rng(9)
    suite = SensorSuite(SensorConfig(), rng)
    sigma = SensorConfig().gyro_turn_on_bias_sigma
    np.testing.assert_array_equal(suite.gyro_bias_frd_rad_s, sigma * ref.standard_normal(10)[:3])
    for _ in range(200):  # crosses several block refills
        z = suite._normals(27).copy()
        np.testing.assert_array_equal(z, ref.standard_normal(27))
