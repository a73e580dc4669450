"""protocols.kinematics: R, W, N, W_dot and the quaternion forms, cross-checked against each other
and against scipy's independent ZYX rotation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from protocols.kinematics import (
    N_from_ypr,
    R_ned_frd_from_quat_wxyz,
    R_ned_frd_from_ypr,
    W_dot_from_ypr,
    W_from_ypr,
    quat_wxyz_derivative,
    quat_wxyz_from_ypr,
    wrap_pi,
    ypr_from_quat_wxyz,
)


def _grid(n: int = 200, seed: int = 1) -> np.ndarray:
    """Random [psi, theta, phi] with |theta| < pi/2 (kept 0.05 rad off the singularity)."""
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-np.pi, np.pi, n)
    theta = rng.uniform(-np.pi / 2 + 0.05, np.pi / 2 - 0.05, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.stack([psi, theta, phi], axis=1)


def _trajectory(t: float) -> np.ndarray:
    """A smooth attitude history, rad (theta stays within +-0.9 rad)."""
    return np.array(
        [0.3 + 0.7 * np.sin(1.3 * t), 0.9 * np.sin(0.8 * t + 0.2), -0.5 * np.cos(1.7 * t)]
    )


def _trajectory_dot(t: float) -> np.ndarray:
    return np.array(
        [
            0.7 * 1.3 * np.cos(1.3 * t),
            0.9 * 0.8 * np.cos(0.8 * t + 0.2),
            0.5 * 1.7 * np.sin(1.7 * t),
        ]
    )


def test_W_is_inverse_of_N() -> None:
    for ypr in _grid():
        np.testing.assert_allclose(W_from_ypr(ypr) @ N_from_ypr(ypr), np.eye(3), atol=1e-12)
        np.testing.assert_allclose(N_from_ypr(ypr) @ W_from_ypr(ypr), np.eye(3), atol=1e-12)


def test_R_from_ypr_matches_R_from_quaternion_and_scipy() -> None:
    for ypr in _grid():
        R = R_ned_frd_from_ypr(ypr)
        np.testing.assert_allclose(R, R_ned_frd_from_quat_wxyz(quat_wxyz_from_ypr(ypr)), atol=1e-14)
        # Independent derivation: intrinsic z-y'-x'' (yaw, pitch, roll), body -> world.
        np.testing.assert_allclose(R, Rotation.from_euler("ZYX", ypr).as_matrix(), atol=1e-14)


def test_hand_values() -> None:
    # Yaw 90 deg: body forward points world east.
    R = R_ned_frd_from_ypr(np.array([np.pi / 2, 0.0, 0.0]))
    np.testing.assert_allclose(R @ np.array([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    # Pitch +90 deg (nose up): body forward points world up (-z in NED).
    R = R_ned_frd_from_ypr(np.array([0.0, np.pi / 2, 0.0]))
    np.testing.assert_allclose(R @ np.array([1.0, 0.0, 0.0]), [0.0, 0.0, -1.0], atol=1e-15)
    # Roll +90 deg (right wing down): body right points world down.
    R = R_ned_frd_from_ypr(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R @ np.array([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0], atol=1e-15)


def test_R_is_orthonormal_and_proper() -> None:
    for ypr in _grid():
        for R in (R_ned_frd_from_ypr(ypr), R_ned_frd_from_quat_wxyz(quat_wxyz_from_ypr(ypr))):
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
            assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


def test_ypr_quaternion_round_trip() -> None:
    for ypr in _grid(500, seed=7):
        q = quat_wxyz_from_ypr(ypr)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        back = ypr_from_quat_wxyz(q)
        assert back[1] == pytest.approx(ypr[1], abs=1e-9)
        for j in (0, 2):
            assert wrap_pi(back[j] - ypr[j]) == pytest.approx(0.0, abs=1e-9)
        # -q is the same rotation.
        np.testing.assert_allclose(ypr_from_quat_wxyz(-q), back, atol=1e-12)


def test_W_dot_matches_central_difference() -> None:
    h = 1e-5
    for t in np.linspace(0.0, 6.0, 25):
        ypr, ypr_dot = _trajectory(t), _trajectory_dot(t)
        fd = (W_from_ypr(_trajectory(t + h)) - W_from_ypr(_trajectory(t - h))) / (2.0 * h)
        np.testing.assert_allclose(W_dot_from_ypr(ypr, ypr_dot), fd, atol=1e-9)


def test_quaternion_derivative_consistent_with_N() -> None:
    """Along a trajectory, omega = W ypr_dot; then q_dot(q, omega) must equal d/dt q(ypr(t)),
    and N omega must give back ypr_dot."""
    h = 1e-5
    for t in np.linspace(0.0, 6.0, 25):
        ypr, ypr_dot = _trajectory(t), _trajectory_dot(t)
        omega = W_from_ypr(ypr) @ ypr_dot
        np.testing.assert_allclose(N_from_ypr(ypr) @ omega, ypr_dot, atol=1e-12)
        q = quat_wxyz_from_ypr(ypr)
        fd = (quat_wxyz_from_ypr(_trajectory(t + h)) - quat_wxyz_from_ypr(_trajectory(t - h))) / (
            2.0 * h
        )
        np.testing.assert_allclose(quat_wxyz_derivative(q, omega), fd, atol=1e-9)


def test_wrap_pi() -> None:
    assert wrap_pi(np.pi) == pytest.approx(-np.pi)
    assert wrap_pi(3.0 * np.pi / 2) == pytest.approx(-np.pi / 2)
    assert wrap_pi(-0.1) == pytest.approx(-0.1)


def test_omega_from_ypr_rate_into_is_W_times_the_rates() -> None:
    from protocols.kinematics import omega_from_ypr_rate_into

    rng = np.random.default_rng(3)
    out = np.empty(3)
    for _ in range(20):
        ypr = rng.uniform(-1.2, 1.2, 3)
        rates = rng.normal(0.0, 2.0, 3)
        omega_from_ypr_rate_into(ypr, rates, out)
        np.testing.assert_allclose(out, W_from_ypr(ypr) @ rates, rtol=0, atol=1e-14)
    # hand-derived: pure yaw rate at theta = 0, phi = 0 is a body z rate
    omega_from_ypr_rate_into(np.zeros(3), np.array([0.5, 0.0, 0.0]), out)
    np.testing.assert_array_equal(out, [0.0, 0.0, 0.5])
