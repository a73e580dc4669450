"""The mixer: exact inversion of paper_input_matrix, saturation priorities, bad input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from autopilot.mixer import Mixer
from protocols.layout import paper_input_matrix, rotor_speed_from_command
from protocols.vehicle import load_vehicle

_PAPER = load_vehicle("paper")
# a variant with an idle speed, so the lower thrust limit is not zero
_IDLE = replace(_PAPER, name="paper-idle", rotor=replace(_PAPER.rotor, min_speed=300.0))
VEHICLES = [_PAPER, load_vehicle("x500"), _IDLE]


@pytest.mark.parametrize("vehicle", VEHICLES, ids=lambda v: v.name)
def test_exact_inversion_when_unsaturated(vehicle) -> None:
    mixer = Mixer(vehicle)
    B = paper_input_matrix(vehicle)
    rng = np.random.default_rng(7)
    tmax = vehicle.rotor.max_thrust_n
    for _ in range(100):
        T = rng.uniform(0.1 * tmax, 0.9 * tmax, 4)
        u = B @ T
        res = mixer.mix(u)
        assert not res.saturated and res.limited == ()
        np.testing.assert_allclose(B @ res.thrust_n, u, rtol=0, atol=1e-12 * tmax)
        np.testing.assert_allclose(res.u_achieved, u, rtol=0, atol=1e-12 * tmax)
        # command -> speed (the actuator contract) -> thrust gives the thrusts back
        speed = rotor_speed_from_command(res.rotor_cmd, vehicle)
        np.testing.assert_allclose(vehicle.rotor.thrust_coefficient * speed**2, T, rtol=1e-12)


def test_hover_hand_value() -> None:
    v = VEHICLES[0]
    res = Mixer(v).mix(np.array([v.hover_thrust_n, 0.0, 0.0, 0.0]))
    # each rotor carries m g / 4; speed = sqrt(m g / (4 k_f)); paper preset: ~64 % of full speed
    want = np.sqrt(v.hover_thrust_n / 4 / v.rotor.thrust_coefficient) / v.rotor.max_speed
    np.testing.assert_allclose(res.rotor_cmd, want, rtol=1e-14)
    assert 0.63 < want < 0.65


@pytest.mark.parametrize("vehicle", VEHICLES, ids=lambda v: v.name)
def test_yaw_is_reduced_first(vehicle) -> None:
    mixer = Mixer(vehicle)
    u = np.array([vehicle.hover_thrust_n, 0.5, -0.3, 100.0])  # impossible yaw torque
    res = mixer.mix(u)
    assert res.saturated and res.limited == ("u4",)
    np.testing.assert_allclose(res.u_achieved[:3], u[:3], rtol=1e-12)
    assert 0.0 < res.u_achieved[3] < u[3]
    _within_limits(vehicle, res.thrust_n)
    # and it is the largest yaw that fits: one rotor sits on a limit
    r = vehicle.rotor
    tmin, tmax = r.thrust_coefficient * r.min_speed**2, r.max_thrust_n
    assert np.isclose(res.thrust_n, tmax).any() or np.isclose(res.thrust_n, tmin).any()


@pytest.mark.parametrize("vehicle", VEHICLES, ids=lambda v: v.name)
def test_roll_pitch_scaled_together_after_yaw_dropped_thrust_kept(vehicle) -> None:
    mixer = Mixer(vehicle)
    u = np.array([vehicle.hover_thrust_n, 40.0, 20.0, 0.1])  # far beyond roll/pitch authority
    res = mixer.mix(u)
    assert res.saturated and res.limited == ("u2", "u3", "u4")
    assert res.u_achieved[0] == pytest.approx(u[0], rel=1e-12)  # thrust first
    assert res.u_achieved[3] == pytest.approx(0.0, abs=1e-12)  # yaw gone
    ratio = res.u_achieved[1] / u[1]
    assert 0.0 < ratio < 1.0
    assert res.u_achieved[2] / u[2] == pytest.approx(ratio, rel=1e-12)  # direction kept
    _within_limits(vehicle, res.thrust_n)


def test_infeasible_thrust_is_clipped_and_reported() -> None:
    v = VEHICLES[0]
    mixer = Mixer(v)
    res = mixer.mix(np.array([10 * v.rotor.max_thrust_n, 0.0, 0.0, 0.0]))
    assert res.limited == ("u1",)
    np.testing.assert_allclose(res.rotor_cmd, 1.0)
    res = mixer.mix(np.array([-5.0, 1.0, 0.0, 0.0]))
    assert res.limited == ("u1", "u2")
    np.testing.assert_allclose(res.rotor_cmd, 0.0, atol=1e-15)
    idle = Mixer(_IDLE).mix(np.array([0.0, 0.0, 0.0, 0.0]))
    assert idle.limited == ("u1",)
    np.testing.assert_allclose(idle.rotor_cmd, 300.0 / 1000.0, rtol=1e-12)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0], [20.0, np.inf, 0, 0], [1.0, 2.0, 3.0]])
def test_bad_input_raises(bad) -> None:
    with pytest.raises(ValueError):
        Mixer(VEHICLES[0]).mix(np.array(bad, dtype=float))


def _within_limits(vehicle, T: np.ndarray) -> None:
    r = vehicle.rotor
    t_min = r.thrust_coefficient * r.min_speed**2
    assert T.min() >= t_min - 1e-12
    assert T.max() <= r.max_thrust_n + 1e-12
