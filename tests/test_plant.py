"""simulator.plant: hand-derivable motions, conservation laws, convergence order, rotor signs,
motor lag, aerodynamics, ground contact, the batched kernel, and input validation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from protocols.kinematics import R_ned_frd_from_quat_wxyz, W_from_ypr
from protocols.layout import rotor_speed_from_command
from protocols.vehicle import GRAVITY_M_S2 as G
from protocols.vehicle import AeroParams, VehicleParams, load_vehicle
from simulator.plant import (
    BAD_COMMAND,
    OK,
    STATE_SIZE,
    Plant,
    PlantConfig,
    initial_buffer,
    pack_params,
    step_batch,
)

DT = 0.002  # 500 Hz control
AIR = PlantConfig(ground=False)
PAPER = load_vehicle("paper").with_rotor_drag(0.0)  # the paper's model: no rotor drag
PAPER_PRESET = load_vehicle("paper")  # with its rotor drag (protocols/presets/paper.toml)
X500 = load_vehicle("x500")
X500_NO_ROTOR_DRAG = replace(X500, rotor=replace(X500.rotor, drag_coefficient=0.0))


def hover_speed(v: VehicleParams, thrust_ratio: float = 1.0) -> float:
    """Rotor speed with T_i = ratio * m g / 4, rad/s."""
    return math.sqrt(thrust_ratio * v.hover_thrust_n / 4.0 / v.rotor.thrust_coefficient)


def hover_cmd(v: VehicleParams, thrust_ratio: float = 1.0) -> np.ndarray:
    return np.full(4, hover_speed(v, thrust_ratio) / v.rotor.max_speed)


def run(plant: Plant, cmd: np.ndarray, t_s: float, dt: float = DT, armed: bool = True) -> None:
    for _ in range(round(t_s / dt)):
        plant.step(cmd, dt, armed)


def rigid(inertia: tuple[float, float, float]) -> VehicleParams:
    return replace(X500, name="rigid", inertia=inertia)


# --- hover and free motion --------------------------------------------------------------------


@pytest.mark.parametrize("vehicle", [PAPER, X500], ids=["paper", "x500"])
@pytest.mark.parametrize("ground", [False, True], ids=["no-ground", "ground"])
def test_hover_holds_position_and_attitude(vehicle: VehicleParams, ground: bool) -> None:
    w_h = hover_speed(vehicle)
    p0, ypr0 = (1.0, -2.0, -5.0), (0.7, 0.0, 0.0)
    plant = Plant(
        vehicle, PlantConfig(ground=ground), p_ned=p0, ypr=ypr0, rotor_speed_rad_s=[w_h] * 4
    )
    cmd = hover_cmd(vehicle)
    run(plant, cmd, 10.0)
    assert plant.t_s == pytest.approx(10.0)
    np.testing.assert_allclose(plant.p_ned, p0, atol=1e-8)
    np.testing.assert_allclose(plant.v_ned, 0.0, atol=1e-9)
    np.testing.assert_allclose(plant.ypr, ypr0, atol=1e-9)
    np.testing.assert_allclose(plant.omega_frd, 0.0, atol=1e-9)
    assert plant.thrust_n == pytest.approx(vehicle.hover_thrust_n, rel=1e-12)
    np.testing.assert_allclose(plant.specific_force_frd, [0.0, 0.0, -G], atol=1e-9)
    assert not plant.on_ground and not plant.crashed


def test_free_fall_is_exact_parabola() -> None:
    z0 = -100.0
    plant = Plant(PAPER, AIR, p_ned=(0.0, 0.0, z0))
    for k in range(1, 1001):
        plant.step(np.zeros(4), DT, armed=False)
        if k % 100 == 0:
            t = k * DT
            assert plant.p_ned[2] - z0 == pytest.approx(0.5 * G * t * t, rel=1e-9)
            assert plant.v_ned[2] == pytest.approx(G * t, rel=1e-9)
    np.testing.assert_allclose(plant.accel_ned, [0.0, 0.0, G], atol=1e-12)
    np.testing.assert_allclose(plant.specific_force_frd, 0.0, atol=1e-12)  # weightless


def _rot_energy_and_momentum(plant: Plant, J: np.ndarray) -> tuple[float, np.ndarray]:
    w = plant.omega_frd
    R = R_ned_frd_from_quat_wxyz(plant.q_wxyz)
    return float(0.5 * w @ (J * w)), R @ (J * w)


def test_torque_free_body_conserves_energy_and_world_angular_momentum() -> None:
    inertia = (0.02, 0.03, 0.045)
    J = np.array(inertia)
    plant = Plant(rigid(inertia), AIR, p_ned=(0, 0, -10), omega_frd=(1.0, 0.2, 0.5))
    e0, L0 = _rot_energy_and_momentum(plant, J)
    w_min = np.full(3, np.inf)
    w_max = np.full(3, -np.inf)
    # 10 s, checked every 10 ms.
    for _ in range(1000):
        run(plant, np.zeros(4), 5 * DT, armed=False)
        e, L = _rot_energy_and_momentum(plant, J)
        w_min, w_max = np.minimum(w_min, plant.omega_frd), np.maximum(w_max, plant.omega_frd)
        assert e == pytest.approx(e0, rel=1e-10)
        np.testing.assert_allclose(L, L0, atol=1e-10 * float(np.linalg.norm(L0)))
    # The body rates really precess (the gyroscopic term matters), so the check has teeth.
    assert np.all(w_max - w_min > 0.1)


def test_ballistic_flight_conserves_mechanical_energy() -> None:
    inertia = (0.02, 0.03, 0.045)
    J = np.array(inertia)
    v = rigid(inertia)
    plant = Plant(v, AIR, p_ned=(0, 0, -50), v_ned=(3.0, -1.0, -8.0), omega_frd=(0.5, -0.3, 0.2))

    def energy() -> float:
        vel, w = plant.v_ned, plant.omega_frd
        return 0.5 * v.mass * vel @ vel + 0.5 * w @ (J * w) - v.mass * G * plant.p_ned[2]

    e0 = energy()
    for _ in range(1500):
        plant.step(np.zeros(4), DT, armed=False)
        assert energy() == pytest.approx(e0, rel=1e-11)
    assert plant.v_ned[2] > 0.0  # it went up and came down


def test_rk4_converges_with_fourth_order() -> None:
    """Full model (thrust, unequal torques, motor lag, drag, aero moments, disturbance)."""
    vehicle = replace(
        X500,
        aero=AeroParams(force_coefficients=(0.1, 0.2, 0.3), moment_coefficients=(0.01, 0.02, 0.0)),
    )
    cmd = hover_cmd(vehicle) * np.array([1.02, 0.98, 1.01, 0.97])

    def final_state(rate_hz: float) -> np.ndarray:
        cfg = PlantConfig(
            physics_rate_hz=rate_hz,
            ground=False,
            wind_ned_m_s=(2.0, -1.0, 0.5),
            disturbance_moment_frd_nm=(0.002, -0.003, 0.001),
        )
        plant = Plant(vehicle, cfg, p_ned=(0, 0, -10), v_ned=(3, 1, -1), omega_frd=(1, -2, 0.5))
        run(plant, cmd, 1.0, dt=0.02)
        return plant.state

    # h/tau_motor = 0.2 .. 0.05: in the asymptotic range (at h/tau = 0.8 the ratio is still 21).
    ref = final_state(12800.0)
    errors = [np.max(np.abs(final_state(rate) - ref)) for rate in (400.0, 800.0, 1600.0)]
    assert errors[-1] > 1e-10  # above round-off: the ratios below mean something
    for coarse, fine in zip(errors, errors[1:], strict=False):
        assert 14.0 < coarse / fine < 18.0


def test_one_control_interval_of_two_substeps_equals_two_intervals_of_one() -> None:
    a = Plant(X500, AIR, p_ned=(0, 0, -5), omega_frd=(0.3, -0.2, 0.1))
    b = Plant(X500, AIR, p_ned=(0, 0, -5), omega_frd=(0.3, -0.2, 0.1))
    cmd = np.array([0.7, 0.8, 0.75, 0.72])
    for _ in range(50):
        a.step(cmd, 0.002)
        b.step(cmd, 0.001)
        b.step(cmd, 0.001)
    np.testing.assert_array_equal(a.state, b.state)


# --- rotors -----------------------------------------------------------------------------------


# (preset, rotor index) -> expected signs of (tau_x, tau_y, tau_z) from protocols.layout's picture
ROTOR_SIGNS = [
    ("paper", 0, (-1, 0, 1)),  # right, CCW: lifts the right side -> roll left
    ("paper", 1, (1, 0, 1)),  # left, CCW
    ("paper", 2, (0, 1, -1)),  # front, CW: pitches the nose up
    ("paper", 3, (0, -1, -1)),  # rear, CW
    ("x500", 0, (-1, 1, 1)),  # front-right, CCW
    ("x500", 1, (1, -1, 1)),  # rear-left, CCW
    ("x500", 2, (1, 1, -1)),  # front-left, CW
    ("x500", 3, (-1, -1, -1)),  # rear-right, CW
]


@pytest.mark.parametrize(("preset", "index", "signs"), ROTOR_SIGNS)
def test_single_rotor_torque_signs(preset: str, index: int, signs: tuple[int, int, int]) -> None:
    v = replace(load_vehicle(preset), rotor=replace(load_vehicle(preset).rotor, time_constant=0.0))
    plant = Plant(v, AIR, p_ned=(0, 0, -10))
    cmd = np.zeros(4)
    cmd[index] = 0.5
    plant.step(cmd, DT)
    thrust = v.rotor.thrust_coefficient * (0.5 * v.rotor.max_speed) ** 2
    assert plant.thrust_n == pytest.approx(thrust, rel=1e-12)
    lever = v.arm_length * (1.0 if v.layout == "plus" else math.sqrt(0.5))
    expected = np.array(
        [
            signs[0] * lever * thrust,
            signs[1] * lever * thrust,
            signs[2] * v.rotor.torque_per_thrust_m * thrust,
        ]
    )
    np.testing.assert_allclose(plant.torque_frd_nm, expected, atol=1e-12)
    # The body responds in the same sense: pitch-up torque -> q > 0 and theta > 0, etc.
    for axis in range(3):
        if signs[axis] != 0:
            assert np.sign(plant.omega_frd[axis]) == signs[axis]
    if signs[1] != 0:
        assert np.sign(plant.ypr[1]) == signs[1]


def test_rotor_speed_follows_the_layout_command_contract() -> None:
    v = replace(PAPER, rotor=replace(PAPER.rotor, min_speed=150.0))
    plant = Plant(v, AIR, p_ned=(0, 0, -100))
    for cmd in ([0.0, 0.3, 1.0, 0.999], [-0.5, 1.7, 0.15, 0.16], [1e9, -1e9, 0.5, 0.0]):
        c = np.array(cmd)
        plant.step(c, DT)
        np.testing.assert_array_equal(plant.rotor_speed_rad_s, rotor_speed_from_command(c, v))
    plant.step(np.full(4, 0.8), DT, armed=False)
    np.testing.assert_array_equal(plant.rotor_speed_rad_s, 0.0)
    assert plant.thrust_n == 0.0


def test_motor_lag_reaches_63_percent_at_one_time_constant() -> None:
    tau = X500.rotor.time_constant
    plant = Plant(X500, AIR, p_ned=(0, 0, -100))
    cmd = np.full(4, 0.6)
    plant.step(cmd, tau)  # one interval of ceil(12.5) = 13 substeps
    target = 0.6 * X500.rotor.max_speed
    np.testing.assert_allclose(plant.rotor_speed_rad_s, target * (1.0 - math.exp(-1.0)), rtol=1e-6)
    run(plant, cmd, 20 * tau, dt=tau / 5)
    np.testing.assert_allclose(plant.rotor_speed_rad_s, target, rtol=1e-8)
    # Spinning down when disarmed follows the same law.
    plant.step(cmd, tau, armed=False)
    np.testing.assert_allclose(plant.rotor_speed_rad_s, target * math.exp(-1.0), rtol=1e-6)


def test_motor_lag_step_is_rk4_of_the_whole_state() -> None:
    """The plant integrates the rotor speeds first and the body with each RK4 stage's wrench:
    the same numbers as classical RK4 of the coupled state (here a level climb: z, v_z and the
    four equal rotor speeds, written out below). A body that saw the first stage's wrench in
    all four would climb at half the rate after this step."""
    v = replace(X500_NO_ROTOR_DRAG, aero=AeroParams(air_density=1.225))
    tau, kf, m = v.rotor.time_constant, v.rotor.thrust_coefficient, v.mass
    w0 = hover_speed(v)
    plant = Plant(v, AIR, p_ned=(0, 0, -10), rotor_speed_rad_s=[w0] * 4)
    cmd = np.full(4, 0.8)
    c = 0.8 * v.rotor.max_speed

    def f(x: np.ndarray) -> np.ndarray:  # (z, v_z, w): level attitude, no aerodynamics
        return np.array([x[1], G - 4.0 * kf * x[2] * x[2] / m, (c - x[2]) / tau])

    x = np.array([-10.0, 0.0, w0])
    h = DT / 2  # two substeps at 1 kHz
    for _ in range(2):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    plant.step(cmd, DT)
    np.testing.assert_allclose(plant.rotor_speed_rad_s, x[2], rtol=1e-14)
    assert plant.v_ned[2] == pytest.approx(x[1], rel=1e-12, abs=1e-15)
    assert plant.p_ned[2] == pytest.approx(x[0], rel=1e-14)
    assert plant.v_ned[2] < -1e-4  # (the climb is under way)


# --- aerodynamics and disturbances ------------------------------------------------------------


def test_drag_decelerates_with_the_quadratic_law() -> None:
    cx = 0.1
    v = replace(X500_NO_ROTOR_DRAG, aero=AeroParams(force_coefficients=(cx, 0.3, 0.3)))
    u0 = 10.0
    plant = Plant(
        v, AIR, p_ned=(0, 0, -10), v_ned=(u0, 0, 0), rotor_speed_rad_s=[hover_speed(v)] * 4
    )
    k = 0.5 * v.aero.air_density * cx / v.mass  # u_dot = -k u |u|
    cmd = hover_cmd(v)
    for step in range(1, 1001):
        plant.step(cmd, DT)
        if step % 250 == 0:
            t = step * DT
            assert plant.v_ned[0] == pytest.approx(u0 / (1.0 + k * u0 * t), rel=1e-9)
            assert plant.p_ned[0] == pytest.approx(math.log1p(k * u0 * t) / k, rel=1e-9)
    assert plant.v_ned[0] < 0.9 * u0  # the drag is large enough to matter
    np.testing.assert_allclose(plant.v_ned[1:], 0.0, atol=1e-9)


def test_wind_pushes_downwind_and_aero_moments_act_in_body_axes() -> None:
    cy, cq = 0.2, 0.01
    v = replace(
        X500_NO_ROTOR_DRAG,
        aero=AeroParams(force_coefficients=(0.0, cy, 0.0), moment_coefficients=(0.0, cq, 0.0)),
    )
    wind = 5.0  # m/s towards east
    cfg = PlantConfig(ground=False, wind_ned_m_s=(0.0, wind, 0.0))
    plant = Plant(v, cfg, p_ned=(0, 0, -10), rotor_speed_rad_s=[hover_speed(v)] * 4)
    dt = 1e-4
    plant.step(hover_cmd(v), dt)
    rho = v.aero.air_density
    a_expected = 0.5 * rho * cy * wind * wind / v.mass  # W = -wind: force along +y
    assert plant.v_ned[1] / dt == pytest.approx(a_expected, rel=1e-3)
    q_dot_expected = 0.5 * rho * cq * wind * wind / v.inertia[1]
    assert plant.omega_frd[1] / dt == pytest.approx(q_dot_expected, rel=1e-3)
    assert plant.omega_frd[0] == 0.0 and plant.omega_frd[2] == 0.0


def with_rotor_drag(v: VehicleParams, k_d: float) -> VehicleParams:
    return replace(v, rotor=replace(v.rotor, drag_coefficient=k_d))


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2], ids=["north", "east"])
def test_rotor_drag_force_by_hand(yaw: float) -> None:
    """Level: D = -k_d sum(w) (W_n, W_e, 0) whatever the heading (P drops the body z part)."""
    v = with_rotor_drag(PAPER, 1e-4)
    w = [600.0, 700.0, 800.0, 900.0]  # sum 3000 rad/s: k_d sum(w) = 0.3 N/(m/s)
    cfg = PlantConfig(ground=False, wind_ned_m_s=(1.0, 1.0, 0.0))
    plant = Plant(v, cfg, p_ned=(0, 0, -10), v_ned=(3.0, -2.0, 1.0), ypr=(yaw, 0.0, 0.0),
                  rotor_speed_rad_s=w)  # W = v - wind = (2, -3, 1)
    drag_ned = np.array([-0.3 * 2.0, -0.3 * -3.0, 0.0])  # (-0.6, 0.9, 0) N
    no_drag = Plant(PAPER, cfg, p_ned=(0, 0, -10), v_ned=(3.0, -2.0, 1.0), ypr=(yaw, 0.0, 0.0),
                    rotor_speed_rad_s=w)
    np.testing.assert_allclose((plant.accel_ned - no_drag.accel_ned) * v.mass, drag_ned,
                               atol=1e-12)
    R = R_ned_frd_from_quat_wxyz(plant.q_wxyz)
    np.testing.assert_allclose((plant.specific_force_frd - no_drag.specific_force_frd) * v.mass,
                               R.T @ drag_ned, atol=1e-12)


def test_paper_preset_rotor_drag_by_hand() -> None:
    """The paper preset's k_d = 2.8017e-4 kg/rad, level at hover speed (w_h = sqrt(m g /
    (4 k_f)) = 639.3 rad/s) flying 5 m/s north in still air: D = -4 k_d w_h 5 = -3.58 N north,
    -1.79 m/s^2; in a 5 m/s wind from the south it holds still at a tilt of atan(D / m g)."""
    v = PAPER_PRESET
    w_h = hover_speed(v)
    assert w_h == pytest.approx(639.34, abs=0.01)
    plant = Plant(v, AIR, p_ned=(0, 0, -10), v_ned=(5.0, 0.0, 0.0), rotor_speed_rad_s=[w_h] * 4)
    np.testing.assert_allclose(plant.accel_ned * v.mass,
                               [-4.0 * 2.8017e-4 * w_h * 5.0, 0.0, 0.0], atol=1e-12)
    assert plant.accel_ned[0] == pytest.approx(-1.791, abs=1e-3)
    a, w = _wind_hover_tilt(v, 5.0)
    # (w a little below w_h: the thrust is m g cos a)
    assert a == pytest.approx(math.atan(3.583 / 19.62), abs=2e-3)
    held = Plant(v, PlantConfig(ground=False, wind_ned_m_s=(5.0, 0.0, 0.0)), p_ned=(0, 0, -10),
                 ypr=(0.0, a, 0.0), rotor_speed_rad_s=[w] * 4)
    np.testing.assert_allclose(held.accel_ned, 0.0, atol=1e-12)


def test_rotor_drag_in_any_attitude_is_the_rotor_plane_part_of_W() -> None:
    k_d = 2e-4
    v = with_rotor_drag(X500, k_d)
    w = np.array([650.0, 700.0, 720.0, 810.0])
    cfg = PlantConfig(ground=False, wind_ned_m_s=(-2.0, 4.0, 0.5))
    kw = dict(p_ned=(0, 0, -10), v_ned=(3.0, -1.0, 2.0), ypr=(0.4, 0.3, -0.5),
              rotor_speed_rad_s=w)
    plant, no_drag = Plant(v, cfg, **kw), Plant(X500_NO_ROTOR_DRAG, cfg, **kw)
    R = R_ned_frd_from_quat_wxyz(plant.q_wxyz)
    W_frd = R.T @ (np.array([3.0, -1.0, 2.0]) - np.array([-2.0, 4.0, 0.5]))
    drag_frd = -k_d * w.sum() * np.array([W_frd[0], W_frd[1], 0.0])
    np.testing.assert_allclose((plant.accel_ned - no_drag.accel_ned) * v.mass, R @ drag_frd,
                               atol=1e-12)


def _wind_hover_tilt(v: VehicleParams, wind_m_s: float) -> tuple[float, float]:
    """Hover in a steady horizontal wind: thrust m g cos(a) along body -z, tilt a into the wind
    with tan(a) = k_d sum(w) |wind| / (m g), each rotor at w = sqrt(m g cos(a) / (4 k_f)).
    Returns (a, w) by fixed-point iteration."""
    mg, kf, kd = v.hover_thrust_n, v.rotor.thrust_coefficient, v.rotor.drag_coefficient
    a = 0.0
    for _ in range(100):
        w = math.sqrt(mg * math.cos(a) / (4.0 * kf))
        a = math.atan(kd * 4.0 * w * wind_m_s / mg)
    return a, math.sqrt(mg * math.cos(a) / (4.0 * kf))


def test_hover_in_a_steady_wind_holds_at_the_predicted_tilt() -> None:
    v = with_rotor_drag(X500, 3e-4)
    wind = 5.0  # m/s towards north: lean into it, nose up (pitch > 0)
    a, w = _wind_hover_tilt(v, wind)
    assert 0.05 < a < 0.5
    cfg = PlantConfig(ground=False, wind_ned_m_s=(wind, 0.0, 0.0))
    plant = Plant(v, cfg, p_ned=(0, 0, -10), ypr=(0.0, a, 0.0), rotor_speed_rad_s=[w] * 4)
    np.testing.assert_allclose(plant.accel_ned, 0.0, atol=1e-12)
    run(plant, np.full(4, w / v.rotor.max_speed), 5.0)
    np.testing.assert_allclose(plant.p_ned, [0.0, 0.0, -10.0], atol=1e-9)
    # 10 % less tilt: the wind wins and carries the vehicle north.
    plant = Plant(v, cfg, p_ned=(0, 0, -10), ypr=(0.0, 0.9 * a, 0.0), rotor_speed_rad_s=[w] * 4)
    assert plant.accel_ned[0] > 0.01


def test_level_vehicle_in_wind_drifts_to_the_wind_speed_with_time_constant_m_over_c() -> None:
    """Level, hover thrust, no torque: v_n(t) = wind (1 - exp(-t / tau)), tau = m / (k_d sum w)."""
    v = with_rotor_drag(X500, 3e-4)
    wind = 4.0
    w_h = hover_speed(v)
    plant = Plant(v, PlantConfig(ground=False, wind_ned_m_s=(wind, 0.0, 0.0)), p_ned=(0, 0, -10),
                  rotor_speed_rad_s=[w_h] * 4)
    tau = v.mass / (v.rotor.drag_coefficient * 4.0 * w_h)
    cmd = hover_cmd(v)
    for step in range(1, 2001):
        plant.step(cmd, DT)
        if step % 500 == 0:
            t = step * DT
            assert plant.v_ned[0] == pytest.approx(wind * -math.expm1(-t / tau), rel=1e-9)
    np.testing.assert_allclose(plant.v_ned[1:], 0.0, atol=1e-12)


@pytest.mark.parametrize("k_d", [0.0, 3e-4], ids=["off", "on"])
def test_accelerometer_in_level_flight_at_constant_velocity_reads_the_rotor_drag(
        k_d: float) -> None:
    """Steady flight at 5 m/s north in still air: level without drag, leaning forward (pitch
    -a) with it. The accelerometer reads thrust and drag only: (0, 0, -g) without drag, a
    nonzero x with it (the drag, which is what makes velocity observable)."""
    v = with_rotor_drag(X500, k_d)
    speed = 5.0
    a, w = _wind_hover_tilt(v, speed) if k_d else (0.0, hover_speed(v))
    plant = Plant(v, AIR, p_ned=(0, 0, -10), v_ned=(speed, 0.0, 0.0), ypr=(0.0, -a, 0.0),
                  rotor_speed_rad_s=[w] * 4)
    np.testing.assert_allclose(plant.accel_ned, 0.0, atol=1e-12)  # constant velocity
    f = plant.specific_force_frd
    if k_d == 0.0:
        np.testing.assert_array_equal(f[:2], 0.0)
        assert f[2] == pytest.approx(-G, rel=1e-12)
    else:
        # f_x = D_x / m = -k_d sum(w) (speed cos a) / m: the body x component of W.
        assert f[0] == pytest.approx(-k_d * 4 * w * speed * math.cos(a) / v.mass, rel=1e-9)
        assert f[0] < -0.1
        assert abs(f[1]) < 1e-12


def test_disturbance_moment_gives_omega_dot_equal_A_over_I() -> None:
    A = np.array([0.02, 0.03, 0.04])  # paper, scenario C
    cfg = PlantConfig(ground=False, disturbance_moment_frd_nm=tuple(A))
    # Equal inertias: no gyroscopic coupling, so omega = A t / I exactly.
    plant = Plant(PAPER, cfg, p_ned=(0, 0, -100))
    run(plant, np.zeros(4), 1.0, armed=False)
    np.testing.assert_allclose(plant.omega_frd, A / np.array(PAPER.inertia) * 1.0, rtol=1e-12)
    # Unequal inertias: the same from rest, to first order.
    plant = Plant(X500, cfg, p_ned=(0, 0, -100))
    plant.step(np.zeros(4), 1e-3, armed=False)
    np.testing.assert_allclose(plant.omega_frd / 1e-3, A / np.array(X500.inertia), rtol=1e-5)


# --- ground contact ---------------------------------------------------------------------------


def test_resting_vehicle_with_thrust_below_weight_stays_put() -> None:
    plant = Plant(X500, p_ned=(2.0, 3.0, 0.0), ypr=(1.0, 0.0, 0.0))
    assert plant.on_ground
    cmd = hover_cmd(X500, 0.9) * np.array([1.05, 0.95, 1.0, 1.0])  # with a roll/pitch torque
    run(plant, cmd, 2.0)
    assert plant.on_ground and not plant.crashed
    np.testing.assert_array_equal(plant.p_ned, [2.0, 3.0, 0.0])
    np.testing.assert_array_equal(plant.v_ned, 0.0)
    np.testing.assert_array_equal(plant.omega_frd, 0.0)
    np.testing.assert_allclose(plant.ypr, [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(plant.accel_ned, 0.0)
    np.testing.assert_allclose(plant.specific_force_frd, [0.0, 0.0, -G], atol=1e-12)
    # The rotors still spin up behind their lag.
    share = (1.05**2 + 0.95**2 + 2.0) / 4.0
    assert plant.thrust_n == pytest.approx(0.9 * share * X500.hover_thrust_n, rel=1e-6)


def test_exact_hover_thrust_on_the_ground_does_not_lift_off() -> None:
    plant = Plant(PAPER)
    run(plant, hover_cmd(PAPER), 1.0)
    assert plant.on_ground
    assert plant.p_ned[2] == 0.0


def test_lift_off_then_soft_landing() -> None:
    plant = Plant(X500, PlantConfig(ground_z_ned_m=-3.0), p_ned=(0.0, 0.0, -3.0))
    assert plant.on_ground
    run(plant, hover_cmd(X500, 1.1), 1.0)
    assert not plant.on_ground
    # 0.1 g upwards for 1 s minus the rotor spin-up delay: about 0.49 m.
    assert -3.0 - 0.4905 < plant.p_ned[2] < -3.0 - 0.40
    # Slightly below hover thrust: a slow descent and a soft touchdown.
    run(plant, hover_cmd(X500, 0.9), 3.0)
    assert plant.on_ground and not plant.crashed and plant.crash_reason == ""
    run(plant, hover_cmd(X500, 0.9), 0.5)
    np.testing.assert_array_equal(plant.p_ned[2], -3.0)  # no sinking, no bouncing
    np.testing.assert_array_equal(plant.v_ned, 0.0)


def test_gentle_drop_lands_without_crash() -> None:
    plant = Plant(PAPER, p_ned=(0.5, 0.0, -0.1), v_ned=(0.5, 0.0, 0.0))  # touchdown at 1.4 m/s
    run(plant, np.zeros(4), 1.0, armed=False)
    assert plant.on_ground and not plant.crashed
    x_landed = plant.p_ned[0]
    run(plant, np.zeros(4), 1.0, armed=False)
    assert plant.p_ned[0] == x_landed and plant.p_ned[2] == 0.0  # no sliding, no sinking


def test_hard_landing_is_a_crash_and_freezes_the_state() -> None:
    plant = Plant(PAPER, p_ned=(0.0, 0.0, -5.0))
    run(plant, np.zeros(4), 2.0, armed=False)
    assert plant.crashed and plant.on_ground
    assert "hard landing" in plant.crash_reason
    assert "9.9" in plant.crash_reason  # sqrt(2 g 5) = 9.90 m/s
    frozen = plant.state
    assert frozen[2] == 0.0
    run(plant, np.ones(4), 1.0)  # full throttle does nothing any more
    np.testing.assert_array_equal(plant.state, frozen)
    assert plant.thrust_n == 0.0


def test_tilted_touchdown_is_a_crash() -> None:
    plant = Plant(X500, p_ned=(0.0, 0.0, -0.01), ypr=(0.0, 0.0, math.radians(70.0)))
    run(plant, np.zeros(4), 0.5, armed=False)
    assert plant.crashed
    assert "tipped over" in plant.crash_reason and "70.0 deg" in plant.crash_reason


def test_start_below_ground_is_rejected() -> None:
    with pytest.raises(ValueError, match="below the ground"):
        Plant(PAPER, p_ned=(0.0, 0.0, 0.5))
    Plant(PAPER, AIR, p_ned=(0.0, 0.0, 0.5))  # fine without a ground


# --- batch ------------------------------------------------------------------------------------


def test_batch_equals_single() -> None:
    rng = np.random.default_rng(42)
    setups = [
        (X500, PlantConfig(), dict(p_ned=(0, 0, 0))),  # on the ground, will lift off
        (PAPER, AIR, dict(p_ned=(1, 2, -5), omega_frd=(0.1, -0.2, 0.3))),
        (
            replace(X500, aero=AeroParams(force_coefficients=(0.1, 0.1, 0.2))),
            PlantConfig(physics_rate_hz=2000.0, wind_ned_m_s=(3, 0, 0), ground=False),
            dict(p_ned=(0, 0, -20), ypr=(0.5, 0.1, -0.2), v_ned=(1, 0, 0)),
        ),
        (PAPER, PlantConfig(), dict(p_ned=(0, 0, -6.0))),  # falls and crashes
    ]
    singles = [Plant(v, c, **kw) for v, c, kw in setups]  # type: ignore[arg-type]
    Buf = np.stack([initial_buffer(v, c, **kw) for v, c, kw in setups])  # type: ignore[arg-type]
    P = np.stack([pack_params(v, c) for v, c, _ in setups])
    armed = np.array([1.0, 1.0, 1.0, 0.0])
    for _ in range(600):
        Cmd = np.stack([hover_cmd(v, 1.05) for v, _, _ in setups]) + rng.normal(0.0, 0.02, (4, 4))
        for plant, cmd, a in zip(singles, Cmd, armed, strict=True):
            plant.step(cmd, DT, armed=bool(a))
        assert step_batch(Buf, Cmd, DT, armed, P) == OK
    for plant, buf in zip(singles, Buf, strict=True):
        np.testing.assert_array_equal(plant.state, buf[:STATE_SIZE])
    assert not singles[0].on_ground and singles[3].crashed


def test_batch_rejects_a_bad_row_without_changing_anything() -> None:
    Buf = np.stack([initial_buffer(PAPER, AIR, p_ned=(0, 0, -5))] * 2)
    P = np.stack([pack_params(PAPER, AIR)] * 2)
    before = Buf.copy()
    Cmd = np.array([[0.5] * 4, [0.5, np.nan, 0.5, 0.5]])
    assert step_batch(Buf, Cmd, DT, np.ones(2), P) == BAD_COMMAND
    np.testing.assert_array_equal(Buf, before)


# --- validation -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cmd", "dt"),
    [
        ([0.5, np.nan, 0.5, 0.5], DT),
        ([0.5, 0.5, np.inf, 0.5], DT),
        ([-np.inf, 0.5, 0.5, 0.5], DT),
        ([0.5, 0.5, 0.5], DT),
        ([[0.5, 0.5], [0.5, 0.5]], DT),
        ([0.5] * 4, 0.0),
        ([0.5] * 4, -0.002),
        ([0.5] * 4, math.nan),
        ([0.5] * 4, math.inf),
    ],
)
def test_bad_step_inputs_raise_and_change_nothing(cmd: list[float], dt: float) -> None:
    plant = Plant(X500, AIR, p_ned=(0, 0, -5), omega_frd=(0.1, 0.2, 0.3))
    plant.step(np.full(4, 0.7), DT)
    before = (plant.state, plant.t_s, plant.thrust_n, plant.accel_ned, plant.on_ground)
    with pytest.raises(ValueError):
        plant.step(cmd, dt)
    after = (plant.state, plant.t_s, plant.thrust_n, plant.accel_ned, plant.on_ground)
    np.testing.assert_array_equal(after[0], before[0])
    assert after[1:3] == before[1:3] and after[4] == before[4]
    np.testing.assert_array_equal(after[3], before[3])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(physics_rate_hz=0.0),
        dict(physics_rate_hz=-100.0),
        dict(physics_rate_hz=math.nan),
        dict(physics_rate_hz=math.inf),
        dict(wind_ned_m_s=(0.0, math.nan, 0.0)),
        dict(wind_ned_m_s=(0.0, 0.0)),
        dict(disturbance_moment_frd_nm=(math.inf, 0.0, 0.0)),
        dict(ground_z_ned_m=math.nan),
        dict(crash_speed_m_s=0.0),
        dict(crash_speed_m_s=math.inf),
    ],
)
def test_bad_config_raises(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        PlantConfig(**kwargs)  # type: ignore[arg-type]


def test_bad_initial_state_raises() -> None:
    with pytest.raises(ValueError):
        Plant(PAPER, AIR, p_ned=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError):
        Plant(PAPER, AIR, omega_frd=(0.0, 0.0))
    with pytest.raises(ValueError):
        Plant(PAPER, AIR, rotor_speed_rad_s=(-1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="time constant"):
        Plant(X500, PlantConfig(physics_rate_hz=50.0))  # 20 ms step > 12.5 ms motor lag


def test_ideal_accelerometer_reads_thrust_over_mass_in_any_attitude() -> None:
    plant = Plant(PAPER, AIR, p_ned=(0, 0, -10), ypr=(0.4, 0.3, -0.5), omega_frd=(0.2, 0.1, -0.3))
    cmd = np.array([0.6, 0.62, 0.61, 0.63])
    for _ in range(20):
        plant.step(cmd, DT)
        np.testing.assert_allclose(
            plant.specific_force_frd, [0.0, 0.0, -plant.thrust_n / PAPER.mass], atol=1e-12
        )
        R = R_ned_frd_from_quat_wxyz(plant.q_wxyz)
        np.testing.assert_allclose(
            plant.accel_ned, R @ plant.specific_force_frd + [0.0, 0.0, G], atol=1e-12
        )
    np.testing.assert_allclose(
        plant.ypr_rate, np.linalg.solve(W_from_ypr(plant.ypr), plant.omega_frd), atol=1e-12
    )
