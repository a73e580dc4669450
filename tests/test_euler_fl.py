"""The Euler-angle feedback-linearizing controller: desired-angle inversion, its exact
derivatives, closed loops on an independent rigid-body integrator, and the adaptation sign."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numba import njit

from autopilot.control import make_controller
from autopilot.control.base import Controller, Measurement, Setpoint
from autopilot.control.euler_fl import EulerFLController, EulerFLGains, desired_attitude_jets
from autopilot.control.reference import ReferenceFilter
from protocols.kinematics import N_from_ypr, R_ned_frd_from_ypr
from protocols.vehicle import GRAVITY_M_S2 as G
from protocols.vehicle import load_vehicle

PAPER = load_vehicle("paper")
A_M = np.array([0.02, 0.03, 0.04])  # paper's wind moments, N m (body FRD)
E3 = np.array([0.0, 0.0, 1.0])
ZERO3 = np.zeros(3)


# --- an independent plant: Newton-Euler in (p, v, ypr, omega), RK4; no M or K ----------------
@njit(cache=True)
def _plant_rhs(x: np.ndarray, u: np.ndarray, mass: float, J: np.ndarray, d: float,
               a_m: np.ndarray) -> np.ndarray:
    ypr, w = x[6:9], x[9:12]
    tau = np.array([u[1] * d, u[2] * d, u[3]]) + a_m
    Jw = J * w
    dx = np.empty(12)
    dx[0:3] = x[3:6]
    dx[3:6] = G * E3 - R_ned_frd_from_ypr(ypr)[:, 2] * u[0] / mass
    dx[6:9] = N_from_ypr(ypr) @ w
    dx[9] = (tau[0] - (w[1] * Jw[2] - w[2] * Jw[1])) / J[0]
    dx[10] = (tau[1] - (w[2] * Jw[0] - w[0] * Jw[2])) / J[1]
    dx[11] = (tau[2] - (w[0] * Jw[1] - w[1] * Jw[0])) / J[2]
    return dx


@njit(cache=True)
def _rk4(x: np.ndarray, u: np.ndarray, dt: float, mass: float, J: np.ndarray, d: float,
         a_m: np.ndarray) -> np.ndarray:
    k1 = _plant_rhs(x, u, mass, J, d, a_m)
    k2 = _plant_rhs(x + 0.5 * dt * k1, u, mass, J, d, a_m)
    k3 = _plant_rhs(x + 0.5 * dt * k2, u, mass, J, d, a_m)
    k4 = _plant_rhs(x + dt * k3, u, mass, J, d, a_m)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _fly(ctrl: EulerFLController, sp_fn, t_end: float, dt: float = 0.002,
         a_m: np.ndarray = ZERO3, plant=PAPER, x0: np.ndarray | None = None
         ) -> dict[str, np.ndarray]:
    """Closed loop with truth as measurement (the paper's ideal case)."""
    J = np.array(plant.inertia, dtype=np.float64)
    x = np.zeros(12) if x0 is None else x0.copy()
    meas = Measurement()
    meas.p_ned, meas.v_ned, meas.ypr = x[0:3].copy(), x[3:6].copy(), x[6:9].copy()
    ctrl.reset(0.0, meas)
    log: dict[str, list] = {k: [] for k in ("t", "x", "s", "A", "ypr_d", "ref_p", "u")}
    n = int(round(t_end / dt))
    for k in range(n):
        t = k * dt
        meas.p_ned, meas.v_ned, meas.ypr = x[0:3].copy(), x[3:6].copy(), x[6:9].copy()
        meas.omega_frd = x[9:12].copy()
        meas.ypr_rate = N_from_ypr(x[6:9]) @ x[9:12]
        u = ctrl.update(t, dt, meas, sp_fn(t))
        tel = ctrl.telemetry()
        for key, val in (("t", t), ("x", x.copy()), ("s", tel["s"]),
                         ("A", tel["wind_moment_estimate_frd"]), ("ypr_d", tel["ypr_desired"]),
                         ("ref_p", tel["ref_p_ned"]), ("u", u.copy())):
            log[key].append(val)
        x = _rk4(x, u, dt, plant.mass, J, plant.arm_length, a_m)
    return {k: np.array(v) for k, v in log.items()}


def _paper_setpoint(t: float) -> Setpoint:
    """Section IV: x = cos(t/2)/2, y = sin(t/2)/2, z = -1 - t/10, psi = pi/3 (with rates)."""
    return Setpoint(
        p_ned=np.array([0.5 * math.cos(t / 2), 0.5 * math.sin(t / 2), -1.0 - t / 10]),
        yaw=math.pi / 3,
        v_ned=np.array([-0.25 * math.sin(t / 2), 0.25 * math.cos(t / 2), -0.1]),
        yaw_rate=0.0,
    )


# --- desired angles ---------------------------------------------------------------------------
def test_desired_angle_inversion_round_trip() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = rng.normal(0.0, 3.0, 3)
        psi = rng.uniform(-math.pi, math.pi)
        jet = desired_attitude_jets(a, np.zeros(3), np.zeros(3), psi, 0.0, 0.0, G)
        theta, phi, nf = jet[0], jet[3], jet[6]
        R = R_ned_frd_from_ypr(np.array([psi, theta, phi]))
        # m a_d = -R e3 u1_d + m g e3 with u1_d = m |f|
        np.testing.assert_allclose(-(R @ E3) * nf + G * E3, a, atol=1e-12)
    # hand value: accelerating north at g tan(0.3) at psi = 0 needs theta = -0.3, phi = 0
    jet = desired_attitude_jets(np.array([G * math.tan(0.3), 0, 0]), np.zeros(3), np.zeros(3),
                                0.0, 0.0, 0.0, G)
    np.testing.assert_allclose([jet[0], jet[3], jet[6]], [-0.3, 0.0, G / math.cos(0.3)],
                               atol=1e-14)


def test_desired_angle_derivatives_match_finite_differences() -> None:
    # A simulated reference (4 channels of H_f) driven by a brisk smooth setpoint; the jets give
    # theta', theta'', phi', phi'' in closed form, compared with central differences of theta, phi.
    dt = 1e-3
    t = np.arange(0.0, 12.0, dt)
    f = ReferenceFilter(4)
    f.reset()
    ang = np.empty((len(t), 6))
    for k, tk in enumerate(t):
        u = np.array([30 * math.cos(1.3 * tk), 20 * math.sin(0.9 * tk), -1 - 0.5 * tk, 2 * tk])
        ud = np.array([-39 * math.sin(1.3 * tk), 18 * math.cos(0.9 * tk), -0.5, 2.0])
        d = f.derivatives(u, ud)
        ang[k] = desired_attitude_jets(d[:3, 2].copy(), d[:3, 3].copy(), d[:3, 4].copy(),
                                       d[3, 0], d[3, 1], d[3, 2], G)[:6]
        f.advance(dt, u, ud)
    assert np.abs(ang[:, 0]).max() > 0.05 and np.abs(ang[:, 3]).max() > 0.05  # non-trivial
    for col in (0, 3):
        d1 = (ang[2:, col] - ang[:-2, col]) / (2 * dt)
        np.testing.assert_allclose(ang[1:-1, col + 1], d1, atol=1e-6)
        d2 = (ang[2:, col + 1] - ang[:-2, col + 1]) / (2 * dt)
        np.testing.assert_allclose(ang[1:-1, col + 2], d2, rtol=1e-5, atol=1e-6)


# --- hand values and edge cases ----------------------------------------------------------------
def test_hover_at_rest_is_mg_and_zero_torque() -> None:
    for gains in (EulerFLGains(), EulerFLGains(adaptive=True)):
        c = EulerFLController(PAPER, gains)
        meas = Measurement(p_ned=np.array([1.0, 2.0, -3.0]), ypr=np.array([0.4, 0.0, 0.0]))
        c.reset(0.0, meas)
        u = c.update(0.0, 0.002, meas, Setpoint(p_ned=np.array([1.0, 2.0, -3.0]), yaw=0.4))
        np.testing.assert_allclose(u, [PAPER.mass * G, 0, 0, 0], atol=1e-12)


def test_altitude_law_hand_value_and_clamp() -> None:
    c = EulerFLController(PAPER)
    meas = Measurement(p_ned=np.array([0.0, 0.0, -1.0]), v_ned=np.array([0.0, 0.0, 0.5]),
                       ypr=np.array([0.0, 0.2, -0.1]))
    c.reset(0.0, Measurement())  # reference at rest at the origin
    u = c.update(0.0, 0.002, meas, Setpoint())
    # e_z = 0 - (-1) = 1, e_z' = -0.5: v1 = 64 - 8 = 56 -> u1 = m (g - 56)/(c th c ph) < 0 -> 0
    assert u[0] == 0.0
    meas.p_ned = np.array([0.0, 0.0, 0.05])
    u = c.update(0.0, 0.002, meas, Setpoint())
    # the reference rests at 0: v1 = 16 (0 - 0.5) + 64 (0 - 0.05) = -11.2 m/s^2
    v1 = -11.2
    np.testing.assert_allclose(u[0], PAPER.mass * (G - v1) / (math.cos(0.2) * math.cos(-0.1)),
                               rtol=1e-12)


def test_yaw_error_is_wrapped() -> None:
    c = EulerFLController(PAPER)
    meas = Measurement(ypr=np.array([math.pi - 0.01, 0.0, 0.0]))
    c.reset(0.0, meas)
    # the setpoint just across -pi: the error is 0.02 rad, not 2 pi - 0.02
    c.update(0.0, 0.002, meas, Setpoint(yaw=-math.pi + 0.01))
    meas.ypr = np.array([-math.pi + 0.005, 0.0, 0.0])
    u = c.update(0.002, 0.002, meas, Setpoint(yaw=-math.pi + 0.01))
    e = np.asarray(c.telemetry()["ypr_error"])
    assert abs(e[0]) < 0.02
    # u4 ~ Iz lambda_p e ~ 1.2 N m; the unwrapped error (2 pi) would give ~ 500 N m
    assert abs(u[3]) < PAPER.inertia[2] * 64 * 0.03


def test_telemetry_contract_and_factory() -> None:
    direct: Controller = EulerFLController(PAPER)  # mypy checks the structural protocol
    assert direct.name == "euler-fl"
    c: Controller = make_controller("euler-fl", PAPER, adaptive=True)
    assert c.name == "euler-fl"
    c.reset(0.0, Measurement())
    u = c.update(0.0, 0.002, Measurement(), _paper_setpoint(0.0))
    assert u.shape == (4,) and u.dtype == np.float64
    tel = c.telemetry()
    for key, shape in (("ref_p_ned", (3,)), ("ref_v_ned", (3,)), ("ypr_desired", (3,)),
                       ("ypr_rate_desired", (3,)), ("s", (3,)),
                       ("wind_moment_estimate_frd", (3,)), ("u", (4,))):
        assert np.shape(tel[key]) == shape, key
    assert isinstance(tel["ref_yaw"], float)
    np.testing.assert_array_equal(tel["u"], u)
    with pytest.raises(ValueError):
        EulerFLGains(adaptation_sign=0.5)
    with pytest.raises(ValueError):
        EulerFLGains(gamma=(1.0, -1.0, 1.0))


# --- closed loops ------------------------------------------------------------------------------
def _smooth_setpoint(t: float) -> Setpoint:
    """Like the paper's circle and climb, but starting at the vehicle (no step at t = 0)."""
    return Setpoint(
        p_ned=np.array([0.5 * (1 - math.cos(t / 2)), 0.5 * math.sin(t / 2), -0.1 * t]),
        yaw=0.0,
        v_ned=np.array([0.25 * math.sin(t / 2), 0.25 * math.cos(t / 2), -0.1]),
    )


def test_smooth_trajectory_tracked_with_exact_model() -> None:
    # exact model and exact inversion: x, y (open loop) follow the filtered reference
    c = EulerFLController(PAPER)
    log = _fly(c, _smooth_setpoint, t_end=20.0)
    x, ref = log["x"], log["ref_p"]
    assert np.abs(x[:, 0:3] - ref).max() < 5e-5
    assert np.abs(x[:, 6:9] - log["ypr_d"]).max() < 1e-6
    assert ref[-1, 2] < -1.0 and np.ptp(ref[:, 0]) > 0.5  # the reference is not trivial


def test_paper_trajectory_start_step_leaves_open_loop_x_drift() -> None:
    # The paper's x_0d(0) = 0.5 is a step into H_f: the filtered jerk, hence theta_d', jumps at
    # t = 0 while the vehicle's pitch rate is 0. The resulting ~3e-4 rad pitch transient (gone in
    # ~1 s) leaves a constant x-velocity offset that nothing removes (x is open loop): ~1 mm/s.
    c = EulerFLController(PAPER)
    log = _fly(c, _paper_setpoint, t_end=20.0)
    x, ref, att = log["x"], log["ref_p"], log["x"][:, 6:9] - log["ypr_d"]
    assert 1e-4 < np.abs(att[:, 1]).max() < 5e-4
    assert np.abs(att[1000:]).max() < 1e-6  # after 2 s the angles track exactly
    ex = x[:, 0] - ref[:, 0]
    drift = np.polyfit(log["t"][2500:], ex[2500:], 1)[0]  # m/s, after the transient
    assert -1.2e-3 < drift < -0.7e-3
    assert np.abs(x[:, 1:3] - ref[:, 1:3]).max() < 5e-5


def test_attitude_error_has_double_pole_at_minus_8() -> None:
    # From a 0.1 rad roll error at rest, non-adaptive: e(t) = e0 (1 + 8 t) exp(-8 t).
    c = EulerFLController(PAPER)
    x0 = np.zeros(12)
    x0[8] = 0.1
    log = _fly(c, lambda t: Setpoint(), t_end=1.0, x0=x0)
    t = log["t"]
    phi_err = log["x"][:, 8] - log["ypr_d"][:, 2]
    want = 0.1 * (1 + 8 * t) * np.exp(-8 * t)
    np.testing.assert_allclose(phi_err, want, atol=1e-3)


def _lyapunov(log: dict[str, np.ndarray], gamma: np.ndarray) -> np.ndarray:
    At = log["A"] - A_M
    return 0.5 * (log["s"] ** 2).sum(axis=1) + 0.5 * (At**2 / gamma).sum(axis=1)


def _wind_setpoint(t: float) -> Setpoint:
    return Setpoint(p_ned=np.array([1.0, -0.5, 0.0]), yaw=0.5)


def _convergence_time(log: dict[str, np.ndarray], rel: float) -> float:
    bad = np.any(np.abs(log["A"] - A_M) > rel * A_M, axis=1)
    idx = np.nonzero(bad)[0]
    if len(idx) == 0:
        return 0.0
    return float(log["t"][idx[-1] + 1]) if idx[-1] + 1 < len(log["t"]) else math.inf


def test_adaptive_lyapunov_decreases_and_estimate_converges() -> None:
    c = EulerFLController(PAPER, EulerFLGains(adaptive=True))
    gamma = c.gamma
    np.testing.assert_allclose(gamma, 16 * 1.2416**2)  # (k_v/2)^2 I^2
    log = _fly(c, _wind_setpoint, t_end=6.0, a_m=A_M)
    V = _lyapunov(log, gamma)
    # V' = -s' K_v s <= 0: never increases (tolerance for the 2 ms zero-order hold)
    assert np.diff(V).max() <= 1e-8 * V[0]
    assert V[-1] < 1e-3 * V[0]
    assert _convergence_time(log, 0.02) < 2.5
    np.testing.assert_allclose(log["A"][-1], A_M, rtol=1e-3)
    assert np.abs(log["x"][-500:, 6:9] - log["ypr_d"][-500:]).max() < 1e-5


def test_printed_adaptation_sign_fails() -> None:
    c = EulerFLController(PAPER, EulerFLGains(adaptive=True, adaptation_sign=-1.0))
    log = _fly(c, _wind_setpoint, t_end=6.0, a_m=A_M)
    V = _lyapunov(log, c.gamma)
    assert V.max() > 50 * V[0]  # V grows
    assert np.abs(log["A"][-1]).max() == pytest.approx(0.5)  # driven to the projection bound
    att_err = np.abs(log["x"][-1, 6:9] - log["ypr_d"][-1]).max()
    good = EulerFLController(PAPER, EulerFLGains(adaptive=True))
    glog = _fly(good, _wind_setpoint, t_end=6.0, a_m=A_M)
    assert att_err > 100 * np.abs(glog["x"][-1, 6:9] - glog["ypr_d"][-1]).max()


def test_without_bound_printed_sign_diverges_exponentially() -> None:
    # Linearised about hover the printed law gives p^2 + k_v p - Gamma/I^2 = 0: a root at
    # (-8 + sqrt(128))/2 = +1.657 /s. Unbounded, |A_hat| grows by ~ e^(1.657 t).
    gains = EulerFLGains(adaptive=True, adaptation_sign=-1.0, moment_bound_nm=1e9)
    c = EulerFLController(PAPER, gains)
    log = _fly(c, _wind_setpoint, t_end=3.01, a_m=A_M)
    a = np.linalg.norm(log["A"], axis=1)
    rate = math.log(a[1500] / a[1000]) / (log["t"][1500] - log["t"][1000])  # 2 s .. 3 s
    assert rate == pytest.approx(-4 + math.sqrt(32), rel=0.05)


def test_gamma_effect() -> None:
    # Gamma sets the adaptation bandwidth: the default (critical, double pole at -4 /s) converges
    # within 2 % in < 2.5 s; an absolute Gamma of 0.05 on the paper's inertia barely moves in 6 s
    # (slow pole ~ -Gamma/(k_v I^2) = -0.004 /s), leaving the attitude error the PD would have.
    slow = EulerFLController(PAPER, replace(EulerFLGains(adaptive=True), gamma=(0.05,) * 3))
    log = _fly(slow, _wind_setpoint, t_end=6.0, a_m=A_M)
    assert np.all(np.abs(log["A"][-1]) < 0.2 * A_M)
    V = _lyapunov(log, slow.gamma)
    assert np.diff(V).max() <= 1e-4 * V[0]  # still a Lyapunov function, just slow
