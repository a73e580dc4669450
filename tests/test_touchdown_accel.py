"""The touchdown is felt: the ground contact's velocity change reaches the accelerometer
(``simulator.plant``, the step of a touchdown reports its mean specific force), while at rest
and in the air the reading is the rigid body's at the end of the step, as it was."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocols.kinematics import R_ned_frd_from_quat_wxyz
from protocols.vehicle import GRAVITY_M_S2, load_vehicle
from simulator.plant import Plant, PlantConfig

DT = 0.004  # s, one frame


def _drop(height_m: float, ypr: tuple[float, float, float] = (0.0, 0.0, 0.0)
          ) -> tuple[Plant, list[np.ndarray], list[np.ndarray], int]:
    """Disarmed (no thrust) from rest ``height_m`` above the ground; per step the specific
    force (FRD) and R (NED <- FRD) at its end; the index of the touchdown step."""
    plant = Plant(load_vehicle("paper"), PlantConfig(), p_ned=(0.0, 0.0, -height_m), ypr=ypr)
    f, rot = [], []
    k_touch = -1
    for k in range(200):
        plant.step(np.zeros(4), DT, armed=False)
        f.append(plant.specific_force_frd)
        rot.append(R_ned_frd_from_quat_wxyz(np.array(plant.q_wxyz, dtype=float)))
        if plant.on_ground and k_touch < 0:
            k_touch = k
    assert k_touch > 0 and not plant.crashed
    return plant, f, rot, k_touch


def test_a_drop_integrates_to_the_velocity_change_and_the_touchdown_shows_the_impulse() -> None:
    """From rest 0.1 m up: free fall (reading 0) until the touchdown at sqrt(2 g h) = 1.40 m/s;
    the velocity change from rest to rest is 0, so the readings plus gravity, integrated
    over the steps, are 0: the touchdown step carries -v_touchdown (upward)."""
    h = 0.1
    _, f, rot, k = _drop(h)
    e3 = np.array([0.0, 0.0, GRAVITY_M_S2])
    a_ned = [R @ fi + e3 for R, fi in zip(rot, f, strict=True)]
    for i in range(k):
        np.testing.assert_allclose(f[i], 0.0, atol=1e-12)  # free fall: the accelerometer reads 0
    v_touch = math.sqrt(2.0 * GRAVITY_M_S2 * h)
    dv_contact = a_ned[k][2] * DT
    assert dv_contact == pytest.approx(-GRAVITY_M_S2 * k * DT, abs=1e-9)  # the fall's speed
    assert -dv_contact == pytest.approx(v_touch, abs=GRAVITY_M_S2 * DT)
    np.testing.assert_allclose(sum(a * DT for a in a_ned), 0.0, atol=1e-9)
    for i in range(k + 1, len(f)):  # at rest afterwards: exactly what it read before
        assert list(f[i]) == [0.0, 0.0, -GRAVITY_M_S2]


def test_a_tilted_touchdown_rotates_the_impulse_into_the_body() -> None:
    """10 deg of roll: the contact's (vertical) velocity change is read along body y and z."""
    _, f, rot, k = _drop(0.05, ypr=(0.0, 0.0, math.radians(10.0)))
    a_ned = rot[k] @ f[k] + np.array([0.0, 0.0, GRAVITY_M_S2])
    assert a_ned[2] * DT == pytest.approx(-GRAVITY_M_S2 * k * DT, abs=1e-9)
    assert abs(a_ned[0]) < 1e-9 and abs(a_ned[1]) < 1e-9
    assert abs(f[k][1]) > 1.0  # (roll: body y sees part of it)
