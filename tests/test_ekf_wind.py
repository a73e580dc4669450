"""The EKF on the simulator's plant in a steady wind: a hop at lift-off (the vehicle leaves the
ground, drifts downwind on its rotor drag and is stopped by the ground contact) must reach the
filter through the accelerometer, so the filter stays on an RTK receiver's position.

This is the mechanism of the wind benchmark's inconsistent seed (docs/benchmarks.md,
"2026-12-18: the EKF in wind"): a touchdown stop the accelerometer did not see left the filter
0.24 m/s off; the RTK position then failed its 5-sigma gate from 0.1 m of error on, every
sample after it was rejected while the velocity error slowly decayed, and after 5 s of
rejection the divergence failsafe landed the vehicle."""

from __future__ import annotations

import math

import numpy as np

from autopilot import ekf as ek
from autopilot.ekf import Ekf, EkfConfig
from protocols.vehicle import GRAVITY_M_S2, load_vehicle
from simulator.plant import Plant, PlantConfig
from simulator.sensors import ZURICH_MAG_FIELD_NED_GAUSS

DT = 0.004
MAG_NED = np.array(ZURICH_MAG_FIELD_NED_GAUSS)
HOME_ALT = 488.0
RTK_SIGMA_M = 0.015  # the benchmark's EKF_GPS_P_NOISE for the RTK receiver
CFG = EkfConfig(gps_delay_s=0.0, gps_pos_noise_m=RTK_SIGMA_M,
                mag_declination_rad=math.atan2(MAG_NED[1], MAG_NED[0]))


def _hop_in_wind(seed: int) -> tuple[list[int], np.ndarray, np.ndarray, float, float]:
    """x500 at rest for 5 s in a 5 m/s wind from the south (only the EKF runs), then 0.5 s of
    3 % more than hover thrust (lift-off: the rotor drag pushes it north), then 8 % less until
    it is down, until 10 s. IMU from the plant's specific force and rates, with the
    filter's white noise; GPS at 10 Hz with the filter's white noise (no slow error);
    barometer, heading. Returns the status bits of each frame after the rest, the velocity
    and horizontal position errors (estimate - truth) of those frames, the speed the contact
    stopped, and the time of the touchdown (s)."""
    rng = np.random.default_rng(seed)
    x500 = load_vehicle("x500")
    plant = Plant(x500, PlantConfig(wind_ned_m_s=(5.0, 0.0, 0.0)))
    w_hover = math.sqrt(x500.mass * GRAVITY_M_S2 / (4.0 * x500.rotor.thrust_coefficient))
    c_hover = w_hover / x500.rotor.max_speed
    f = Ekf(CFG)
    sg, sa = CFG.gyro_noise / math.sqrt(DT), CFG.accel_noise / math.sqrt(DT)
    s_gps = math.sqrt(1.0 - CFG.gps_bias_share) * RTK_SIGMA_M
    st_after: list[int] = []
    ev: list[np.ndarray] = []
    ep: list[np.ndarray] = []
    v_stopped, t_touch, airborne = 0.0, math.nan, False
    for k in range(1, int(round(10.0 / DT)) + 1):
        t = k * DT
        if t <= 5.0:
            cmd = 0.9 * c_hover  # (armed at idle below hover: it rests)
        elif t <= 5.5:
            cmd = 1.03 * c_hover
        else:
            cmd = 0.92 * c_hover
        v_before = plant.v_ned.copy()
        plant.step(np.full(4, cmd), DT)
        if not plant.on_ground:
            airborne = True
        elif airborne and math.isnan(t_touch):
            t_touch = t
            v_stopped = float(np.hypot(v_before[0], v_before[1]))
        R = _R(np.array(plant.q_wxyz))
        gyro = np.array(plant.omega_frd) + rng.normal(0, sg, 3)
        acc = np.array(plant.specific_force_frd) + rng.normal(0, sa, 3)
        p, v = np.array(plant.p_ned), np.array(plant.v_ned)
        mag = R.T @ MAG_NED if k % 10 == 0 else None
        palt = HOME_ALT - p[2] + rng.normal(0, CFG.baro_noise_m) if k % 5 == 0 else None
        gps = None
        if k % 25 == 0:
            gps = (t, p + rng.normal(0, s_gps, 3), v + rng.normal(0, CFG.gps_vel_noise_m_s, 3),
                   RTK_SIGMA_M, 1.5 * RTK_SIGMA_M)
        st = f.step(t, DT, gyro, acc, mag, palt, gps)
        if t > 5.0:
            st_after.append(st)
            ev.append(f.v_ned_m_s - v)
            ep.append(f.p_ned_m[:2] - p[:2])
    assert plant.on_ground and not plant.crashed
    return st_after, np.array(ev), np.array(ep), v_stopped, t_touch


def _R(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_a_hop_in_the_wind_is_felt_and_the_rtk_position_is_never_rejected() -> None:
    """The contact stops a downwind drift of about 0.6 m/s; the filter's velocity follows it
    (error below 5 cm/s after the touchdown), no GPS position or velocity sample is gated out
    and the horizontal error stays at the receiver's centimetres."""
    st, ev, ep, v_stopped, t_touch = _hop_in_wind(seed=5)
    assert 0.3 < v_stopped < 0.8 and 5.5 < t_touch < 8.0
    assert not any(s & (ek.GATE_GPS_POS | ek.GATE_GPS_VEL) for s in st)
    k_touch = int(round((t_touch - 5.0) / DT))
    assert np.abs(ev[k_touch + 5:, :2]).max() < 0.05
    assert np.abs(ep).max() < 0.05
