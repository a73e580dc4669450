"""M and K of eq. (5) against Euler's rigid-body equation, and the printed K1..K3 (misprint)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.model import K_vector, M_matrix, inertia_vector
from protocols.kinematics import W_dot_from_ypr, W_from_ypr
from protocols.vehicle import load_vehicle

UNEQUAL = np.array([0.02, 0.03, 0.045])
EQUAL = np.array([1.2416, 1.2416, 1.2416])


def _random_states(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x1 = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-1.2, 1.2),
                       rng.uniform(-1.2, 1.2)])
        out.append((x1, rng.normal(0.0, 2.0, 3), rng.normal(0.0, 5.0, 3)))
    return out


def _euler_rhs(x1: np.ndarray, x1d: np.ndarray, x1dd: np.ndarray, inertia: np.ndarray
               ) -> np.ndarray:
    """J omega' + omega x (J omega) with omega = W x1', omega' = W x1'' + W' x1'."""
    W = W_from_ypr(x1)
    w = W @ x1d
    wd = W @ x1dd + W_dot_from_ypr(x1, x1d) @ x1d
    J = np.diag(inertia)
    return J @ wd + np.cross(w, J @ w)


def _printed_K(x1: np.ndarray, x1d: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """K1..K3 exactly as printed in the paper (section II.B), transcribed for this test only."""
    _, th, ph = x1
    psd, thd, phd = x1d
    Ix, Iy, _Iz = inertia
    S, C = math.sin, math.cos
    K1 = (-Ix * C(th) * thd * psd + C(th) ** 2 * S(ph) * psd**2 * Ix * C(ph)
          - C(th) * S(ph) ** 2 * psd * Ix * thd + C(ph) ** 2 * thd * Ix * C(th) * psd
          - C(ph) * thd**2 * Ix * S(ph) - C(th) ** 2 * C(ph) * psd**2 * Iy * S(ph)
          - C(th) * C(ph) ** 2 * psd * Iy * thd + S(ph) ** 2 * thd * Iy * C(th) * psd
          + S(ph) * thd**2 * Iy * C(ph))
    K2 = (-Iy * psd * S(th) * S(ph) * thd + Iy * psd * C(th) * C(ph) * phd
          - Iy * S(ph) * phd * thd - C(th) * C(ph) * psd**2 * Ix * S(th)
          + C(th) * C(ph) * psd * Ix * phd + S(ph) * thd * Ix * S(th) * psd
          - S(ph) * thd * Ix * phd + S(th) * psd**2 * Ix * C(th) * C(ph)
          - S(th) * psd * Ix * S(ph) * thd - phd * Ix * C(th) * C(ph) * psd
          + phd * Ix * S(ph) * thd)
    K3 = (-Ix * psd * S(th) * C(ph) * thd - Ix * psd * C(th) * S(ph) * phd
          - Ix * C(ph) * phd * thd - S(th) * psd**2 * Iy * C(th) * S(ph)
          - S(th) * psd * Iy * C(ph) * thd + phd * Iy * C(th) * S(ph) * psd
          + phd * Iy * C(ph) * thd + C(th) * S(ph) * psd**2 * Ix * S(th)
          - C(th) * S(ph) * psd * Ix * phd + C(ph) * thd * Ix * S(th) * psd
          - C(ph) * thd * Ix * phd)
    return np.array([K1, K2, K3])


@pytest.mark.parametrize("inertia", [UNEQUAL, EQUAL])
def test_M_K_match_rigid_body(inertia: np.ndarray) -> None:
    for x1, x1d, x1dd in _random_states(50, seed=1):
        lhs = M_matrix(x1, inertia) @ x1dd + K_vector(x1, x1d, inertia)
        rhs = _euler_rhs(x1, x1d, x1dd, inertia)
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-12 * (1 + np.abs(rhs).max()))


def test_M_is_J_W_and_hand_value() -> None:
    # level, yaw only: W = [[0,0,1],[0,1,0],[1,0,0]], so M = J W permutes onto (Ix, Iy, Iz).
    M = M_matrix(np.array([0.7, 0.0, 0.0]), UNEQUAL)
    np.testing.assert_allclose(M, [[0, 0, 0.02], [0, 0.03, 0], [0.045, 0, 0]], atol=1e-15)
    # pure yaw rate at level: omega = (0, 0, r), J W' x1' = 0, omega x J omega = 0 -> K = 0
    np.testing.assert_allclose(K_vector(np.zeros(3), np.array([2.0, 0, 0]), UNEQUAL), 0.0,
                               atol=1e-15)
    np.testing.assert_array_equal(inertia_vector(load_vehicle("x500")),
                                  np.array(load_vehicle("x500").inertia))


def test_printed_K_holds_only_for_equal_inertias() -> None:
    states = _random_states(50, seed=2)
    for x1, x1d, x1dd in states:
        rhs = _euler_rhs(x1, x1d, x1dd, EQUAL)
        printed = M_matrix(x1, EQUAL) @ x1dd + _printed_K(x1, x1d, EQUAL)
        np.testing.assert_allclose(printed, rhs, atol=1e-10)
    worst = 0.0
    for x1, x1d, x1dd in states:
        rhs = _euler_rhs(x1, x1d, x1dd, UNEQUAL)
        printed = M_matrix(x1, UNEQUAL) @ x1dd + _printed_K(x1, x1d, UNEQUAL)
        worst = max(worst, float(np.abs(printed - rhs).max() / (np.abs(rhs).max() + 1e-3)))
    assert worst > 0.05, f"printed K unexpectedly matches for unequal inertias ({worst:.3g})"
