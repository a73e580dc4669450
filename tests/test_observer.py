"""The open-loop x/y observer: analytic parabola under constant tilt and thrust."""

from __future__ import annotations

import math

import numpy as np

from autopilot.observer import XYObserver
from protocols.vehicle import load_vehicle

PAPER = load_vehicle("paper")


def test_constant_tilt_and_thrust_gives_the_parabola() -> None:
    obs = XYObserver(PAPER)
    p0, v0 = np.array([1.0, -2.0]), np.array([0.3, 0.1])
    obs.reset(p0, v0)
    psi, theta, phi, u1 = 0.7, -0.1, 0.05, 21.0
    # third column of R (paper II.A), written out by hand
    r13 = math.cos(phi) * math.cos(psi) * math.sin(theta) + math.sin(phi) * math.sin(psi)
    r23 = math.cos(phi) * math.sin(theta) * math.sin(psi) - math.cos(psi) * math.sin(phi)
    a = -np.array([r13, r23]) * u1 / PAPER.mass
    dt, n = 0.004, 1000
    ypr = np.array([psi, theta, phi])
    for _ in range(n):
        obs.update(dt, ypr, u1)
    t = n * dt
    np.testing.assert_allclose(obs.p_ned_xy, p0 + v0 * t + 0.5 * a * t * t, rtol=1e-12)
    np.testing.assert_allclose(obs.v_ned_xy, v0 + a * t, rtol=1e-12)
    # sign sanity: nose down (theta < 0) at psi = 0.7 accelerates towards +x (north)
    assert a[0] > 0.0


def test_level_hover_stays_put_and_uses_model_mass() -> None:
    obs = XYObserver(PAPER)
    obs.reset((0.5, 0.5))
    for _ in range(100):
        obs.update(0.01, np.array([1.0, 0.0, 0.0]), PAPER.hover_thrust_n)
    np.testing.assert_array_equal(obs.p_ned_xy, [0.5, 0.5])
    # the model mass, not the plant's: a 20 % lighter model believes 1.25x the acceleration
    heavy, light = XYObserver(PAPER), XYObserver(PAPER.scaled(0.8))
    for o in (heavy, light):
        o.update(1.0, np.array([0.0, 0.0, 0.1]), 10.0)
    np.testing.assert_allclose(light.v_ned_xy, 1.25 * heavy.v_ned_xy, rtol=1e-12)
    # properties are copies
    v = light.v_ned_xy
    v[:] = 99.0
    assert light.v_ned_xy[0] != 99.0
