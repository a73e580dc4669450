"""The GPS receiver model (simulator.sensors) and its HIL_GPS frames: latency, loss window,
Gauss-Markov bias statistics, accuracy fields, seeding; the HIL_GPS contract of the frame."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from protocols.mavlink import HilGps, MavCodec
from protocols.units import DEFAULT_HOME
from protocols.vehicle import GRAVITY_M_S2, load_vehicle
from simulator.core import SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import (
    GPS_ACCURACY_UNKNOWN,
    GPS_RECEIVERS,
    Fresh,
    SensorConfig,
    SensorSuite,
)

Z3 = np.zeros(3)
Q0 = np.array([1.0, 0.0, 0.0, 0.0])
F_REST = np.array([0.0, 0.0, -9.81])
EXACT = SensorConfig.ideal()  # no noise, no bias, no latency


def truth(t: float) -> tuple[np.ndarray, np.ndarray]:
    """A curved flight: p_ned(t), v_ned(t)."""
    return (np.array([t * t, math.sin(t), -2.0 * t]),
            np.array([2.0 * t, math.cos(t), -2.0]))


def fly(suite: SensorSuite, dt: float, n: int):  # type: ignore[no-untyped-def]
    """(t, sample) of every fresh GPS sample of ``n`` calls ``dt`` apart."""
    out = []
    for k in range(n):
        t = k * dt
        p, v = truth(t)
        s = suite.sample(t, p, v, Q0, Z3, F_REST)
        if s.fresh & Fresh.GPS:
            out.append((t, s))
    return out


def test_latency_is_exact_on_the_frame_grid() -> None:
    """0.16 s at 250 Hz is 40 calls: the sample at t is the truth of t - 0.16 exactly."""
    suite = SensorSuite(replace(EXACT, gps_latency_s=0.16, imu_rate_hz=250.0),
                        np.random.default_rng(0))
    got = fly(suite, 0.004, 500)
    assert len(got) == 20  # 10 Hz over 2 s
    for t, s in got:
        k = round(t / 0.004)  # the call of t; its truth 40 calls earlier (before 0: as at 0)
        p, v = truth(max(0, k - 40) * 0.004)
        np.testing.assert_array_equal(s.gps_p_ned_m, p)
        np.testing.assert_array_equal(s.gps_v_ned_m_s, v)
        assert (s.gps_fix_type, s.gps_satellites, s.gps_eph_cm, s.gps_epv_cm) == (3, 10, 0, 0)
    assert suite.gps_latency_shortfalls == 0


def test_latency_between_frames_is_linear() -> None:
    """0.15 s at 250 Hz is 37.5 calls: halfway between the two calls around t - 0.15."""
    suite = SensorSuite(replace(EXACT, gps_latency_s=0.15, imu_rate_hz=250.0),
                        np.random.default_rng(0))
    for t, s in fly(suite, 0.004, 500)[2:]:
        (p0, v0), (p1, v1) = truth(t - 0.152), truth(t - 0.148)
        np.testing.assert_allclose(s.gps_p_ned_m, (p0 + p1) / 2, rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.gps_v_ned_m_s, (v0 + v1) / 2, rtol=0, atol=1e-12)
        # and close to the truth of t - 0.15 itself (the flight curves slowly)
        np.testing.assert_allclose(s.gps_p_ned_m, truth(t - 0.15)[0], atol=1e-5)


def test_loss_window_is_exact() -> None:
    cfg = replace(SensorConfig(), gps_loss_start_s=1.0, gps_loss_duration_s=0.5,
                  imu_rate_hz=250.0)
    got = fly(SensorSuite(cfg, np.random.default_rng(3)), 0.004, 600)
    lost = [round(t, 6) for t, s in got if s.gps_fix_type == 0]
    assert lost == [1.0, 1.1, 1.2, 1.3, 1.4]  # [1.0, 1.5): fresh samples still come, no fix
    for _t, s in got:
        if s.gps_fix_type == 0:
            assert np.all(np.isnan(s.gps_p_ned_m)) and np.all(np.isnan(s.gps_v_ned_m_s))
            assert (s.gps_satellites, s.gps_eph_cm, s.gps_epv_cm) == (0, GPS_ACCURACY_UNKNOWN,
                                                                     GPS_ACCURACY_UNKNOWN)
        else:
            assert s.gps_fix_type == 3 and s.gps_satellites == 10
            assert np.all(np.isfinite(s.gps_p_ned_m))


def test_gauss_markov_bias_is_stationary_with_its_sigma_and_time_constant() -> None:
    """Bias only (no white noise, no latency), 10 Hz for 4000 s, tau = 2 s: the sample
    variance of each axis is sigma^2 and the lag-one correlation exp(-0.1 / tau). With 1000
    correlation times the variance's relative standard error is about 5 %."""
    sigma_ne, sigma_d, tau = 0.7, 1.3, 2.0
    cfg = replace(EXACT, gps_bias_sigma_ne_m=sigma_ne, gps_bias_sigma_d_m=sigma_d,
                  gps_bias_time_constant_s=tau, imu_rate_hz=10.0)
    suite = SensorSuite(cfg, np.random.default_rng(2026))
    n = 40000
    err = np.empty((n, 3))
    for k in range(n):
        s = suite.sample(k * 0.1, Z3, Z3, Q0, Z3, F_REST)
        assert s.fresh & Fresh.GPS
        err[k] = s.gps_p_ned_m
        if k == 0:
            np.testing.assert_array_equal(err[0], suite.gps_bias_ned_m)
    var = err.var(axis=0)
    np.testing.assert_allclose(var, [sigma_ne**2, sigma_ne**2, sigma_d**2], rtol=0.15)
    lag1 = [np.corrcoef(err[:-1, i], err[1:, i])[0, 1] for i in range(3)]
    np.testing.assert_allclose(lag1, math.exp(-0.1 / tau), atol=0.01)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=0.25)


def test_white_noise_and_accuracy_fields_follow_the_configured_sigmas() -> None:
    cfg = SensorConfig(imu_rate_hz=10.0)
    assert cfg.gps_eph_cm == round(100 * math.hypot(cfg.gps_pos_sigma_ne_m,
                                                    cfg.gps_bias_sigma_ne_m))
    assert cfg.gps_epv_cm == round(100 * math.hypot(cfg.gps_pos_sigma_d_m,
                                                    cfg.gps_bias_sigma_d_m))
    suite = SensorSuite(cfg, np.random.default_rng(4))
    rows = [suite.sample(k * 0.1, Z3, Z3, Q0, Z3, F_REST) for k in range(3000)]
    err = np.array([s.gps_p_ned_m for s in rows])
    dv = np.array([s.gps_v_ned_m_s for s in rows])
    white = np.diff(err, axis=0)  # the bias barely moves in 0.1 s: differences are sqrt(2) white
    np.testing.assert_allclose(white.std(axis=0) / math.sqrt(2),
                               [0.3, 0.3, 0.5], rtol=0.1)
    np.testing.assert_allclose(dv.std(axis=0), [0.05, 0.05, 0.08], rtol=0.1)
    assert {s.gps_eph_cm for s in rows} == {cfg.gps_eph_cm}


def test_same_seed_same_gps_and_the_gps_settings_leave_the_other_sensors_alone() -> None:
    def run(cfg: SensorConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
        suite = SensorSuite(cfg, np.random.default_rng(seed))
        gps, imu = [], []
        for _t, s in fly(suite, 0.004, 400):
            gps.append(np.concatenate([s.gps_p_ned_m, s.gps_v_ned_m_s]))
            imu.append(np.concatenate([s.accel_frd_m_s2, s.gyro_frd_rad_s]))
        return np.array(gps), np.array(imu)

    cfg = SensorConfig(imu_rate_hz=250.0)
    a, b, c = run(cfg, 7), run(cfg, 7), run(cfg, 8)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.any(a[0] == c[0])
    other = run(cfg.with_gps_receiver("rtk"), 7)
    np.testing.assert_array_equal(other[1], a[1])  # the IMU stream of seed 7 is unchanged
    assert not np.any(other[0][:, :3] == a[0][:, :3])


def test_receivers_and_bad_gps_settings() -> None:
    assert SensorConfig() == SensorConfig().with_gps_receiver("m9n")
    rtk = SensorConfig().with_gps_receiver("rtk")
    assert rtk.gps_eph_cm < 5 < 100 < SensorConfig().gps_eph_cm
    assert set(GPS_RECEIVERS) == {"m9n", "rtk"}
    for bad in (dict(gps_latency_s=1.5), dict(gps_latency_s=-0.1), dict(gps_satellites=2.5),
                dict(gps_satellites=300), dict(gps_bias_time_constant_s=0.0),
                dict(gps_loss_duration_s=math.nan), dict(gps_rate_hz=0.0),
                dict(gps_satellites=True)):
        with pytest.raises(ValueError, match="gps_"):
            SensorConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="receiver"):
        SensorConfig().with_gps_receiver("zed")


# --- the HIL_GPS contract of the simulator's frame --------------------------------------------


def test_hil_gps_time_is_the_frame_and_its_position_the_truth_latency_earlier() -> None:
    """Free fall from rest (no ground, no stand): p_d(t) = g t^2 / 2. The frame at time t
    carries HIL_GPS with time_usec = t and the position and velocity of t - 0.15 s; inside
    the loss window fix_type 0 and satellites 0; eph/epv the configured accuracy in cm."""
    latency = 0.15
    sensors = SensorConfig.ideal(gps_latency_s=latency, gps_loss_start_s=0.8,
                                 gps_loss_duration_s=0.3)
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(ground=False), sensors,
                         imu_rate_hz=250.0, gps=True, rng=np.random.default_rng(0),
                         hold_until_armed=False)
    codec = MavCodec(1, 1, home=DEFAULT_HOME)
    seen: list[HilGps] = []
    for k in range(400):
        if k:
            core.advance()
        assert core.time_usec == k * 4000
        seen += [m for m in codec.parse_si(bytes(core.datagram())) if isinstance(m, HilGps)]
    assert [g.time_usec for g in seen] == [100_000 * i for i in range(16)]
    for g in seen:
        t = g.time_usec * 1e-6
        if 0.8 - 1e-9 <= t < 1.1 - 1e-9:
            assert (g.fix_type, g.satellites_visible) == (0, 0)
            continue
        assert (g.fix_type, g.satellites_visible, g.hdop, g.vdop) == (3, 10, 0.0, 0.0)
        td = max(0.0, t - latency)
        assert g.p_ned_m[2] == pytest.approx(0.5 * GRAVITY_M_S2 * td * td, abs=1e-3)
        assert g.v_ned_m_s[2] == pytest.approx(GRAVITY_M_S2 * td, abs=0.01)
    assert [g.fix_type for g in seen].count(0) == 3  # 0.8, 0.9, 1.0 s


# --- the simulator's options ------------------------------------------------------------------


@pytest.mark.parametrize("args, message", [
    (["--gps-loss", "5"], "START,DURATION"),
    (["--gps-loss", "5,0"], "DURATION > 0"),
    (["--gps-loss=-1,2"], "START must be >= 0"),
    (["--gps-loss", "nan,2"], "START must be >= 0"),
    (["--gps-loss", "1e7,1"], "ending by 1e+07 s"),
    (["--gps-latency", "2"], "[0, 1] s"),
    (["--gps-latency", "nan"], "finite"),
    (["--gps-rate", "0.5"], "[1, 50] Hz"),
    (["--gps-receiver", "zed"], "invalid choice"),
    (["--wind-ned", "1e9,0,0"], "[-100, 100] m/s"),
    (["--wind-ned", "1,2"], "three"),
    (["--wind-ned", "1,inf,2"], "finite"),
])
def test_bad_gps_and_wind_options_exit_2_with_one_line(
        args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    from simulator.__main__ import build_parser

    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_gps_options_reach_the_sensor_configuration() -> None:
    from simulator.__main__ import build_parser, sensor_config

    cfg = sensor_config(build_parser().parse_args([]))
    assert cfg == SensorConfig()  # m9n, 10 Hz, 0.15 s, no loss
    cfg = sensor_config(build_parser().parse_args(
        ["--gps-receiver", "rtk", "--gps-rate", "5", "--gps-latency", "0.1",
         "--gps-loss", "30,10"]))
    assert cfg == replace(SensorConfig().with_gps_receiver("rtk"), gps_rate_hz=5.0,
                          gps_latency_s=0.1, gps_loss_start_s=30.0, gps_loss_duration_s=10.0,
                          gps_loss_after_arming=True)
    ideal = sensor_config(build_parser().parse_args(["--sensors", "ideal", "--gps-loss", "1,2"]))
    assert ideal == SensorConfig.ideal(gps_loss_start_s=1.0, gps_loss_duration_s=2.0,
                                       gps_loss_after_arming=True)


def test_scenario_wind_and_gps_loss_reach_the_simulator_the_runners_start() -> None:
    """``--wind-ned`` and ``--gps-loss`` of demo/reproduce are FlightSpec fields; the two-process
    runner passes them to ``python -m simulator``, whose parser reads them back as given."""
    import argparse

    from gcs.lab.processes import simulator_argv
    from gcs.lab.scenarios import FlightSpec, add_flight_arguments, spec_from_args
    from simulator.__main__ import build_parser, sensor_config

    p = argparse.ArgumentParser()
    add_flight_arguments(p)
    spec = spec_from_args(p.parse_args(["--wind-ned", "5,-1.5,0.25", "--gps-loss", "30,10",
                                        "--sensors", "realistic"]), default_rate_hz=250.0)
    assert spec.wind_ned_m_s == (5.0, -1.5, 0.25) and spec.gps_loss == (30.0, 10.0)
    assert FlightSpec().wind_ned_m_s == (0.0, 0.0, 0.0) and FlightSpec().gps_loss is None
    argv = simulator_argv(spec, 0, realtime=False)
    assert argv[1:3] == ["-m", "simulator"]
    sim = build_parser().parse_args(argv[3:])
    assert sim.wind_ned == spec.wind_ned_m_s
    cfg = sensor_config(sim)
    assert (cfg.gps_loss_start_s, cfg.gps_loss_duration_s) == (30.0, 10.0)
    assert "--gps-loss" not in " ".join(simulator_argv(FlightSpec(), 0, realtime=False))


def test_in_process_runner_flies_the_scenario_wind_through_the_rotor_drag() -> None:
    """x500 (rotor drag) hovering 3 s in a 5 m/s north wind: the paper's open x/y loop drifts
    north; without wind it stays; a GPS loss is refused (no GPS in process)."""
    from gcs.lab.reproduce import run_inprocess
    from gcs.lab.scenarios import FlightSpec

    base = FlightSpec(vehicle="x500", trajectory="hover", duration_s=3.0, ground=False,
                      drag_coefficient=None)  # (x500's own rotor drag)
    calm = run_inprocess(base).log
    windy = run_inprocess(replace(base, wind_ned_m_s=(5.0, 0.0, 0.0))).log
    n_calm, n_windy = calm["p_true_ned"][-1, 0], windy["p_true_ned"][-1, 0]
    assert abs(n_calm) < 0.01 < 0.5 < n_windy
    with pytest.raises(ValueError, match="no GPS"):
        run_inprocess(replace(base, gps_loss=(1.0, 1.0)))
