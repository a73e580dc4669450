"""The kernels' shortcuts give the numbers of the forms they stand for, bit for bit: ``wrap_pi``
without its ``fmod`` call in range, the ``*_from_trig_into`` forms of one attitude's trig, the
scalar forms of R and the Euler angles, the flat 4x4 product of the mixer's workspace; and the
pitch/roll trig taken from a quaternion's R row equals the angles' own to rounding."""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.model import K_vector, M_matrix
from protocols.kinematics import (
    N_from_trig,
    N_from_trig_into,
    N_from_ypr,
    R_ned_frd_from_quat_wxyz,
    R_ned_frd_from_wxyz,
    W_dot_from_trig_into,
    W_dot_from_ypr,
    W_from_trig_into,
    W_from_ypr,
    quat_wxyz_from_ypr,
    wrap_pi,
    ypr_from_quat_wxyz,
    ypr_trig_from_wxyz,
)
from protocols.smallmat import mat4_flat_vec_into


def test_wrap_pi_is_the_floor_modulo_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    edges = [0.0, -0.0, math.pi, -math.pi, math.pi - 1e-16, -math.pi + 1e-16, 2 * math.pi,
             -2 * math.pi, 3 * math.pi, 1e-300, -1e-300, 1e6, -1e6]
    for a in edges + list(rng.uniform(-20.0, 20.0, 500)):
        want = float(np.remainder(np.float64(a) + math.pi, 2.0 * math.pi) - math.pi)
        got = wrap_pi(float(a))
        assert math.copysign(1.0, got) == math.copysign(1.0, want) and got == want, a
    assert math.isnan(wrap_pi(math.nan))


def test_trig_forms_equal_the_ypr_forms() -> None:
    rng = np.random.default_rng(4)
    out = np.empty((3, 3))
    for _ in range(50):
        ypr = rng.uniform(-1.4, 1.4, 3)
        rate = rng.normal(size=3)
        cth, sth, cph, sph = (math.cos(ypr[1]), math.sin(ypr[1]), math.cos(ypr[2]),
                              math.sin(ypr[2]))
        W_from_trig_into(cth, sth, cph, sph, out)
        assert np.array_equal(out, W_from_ypr(ypr))
        W_dot_from_trig_into(cth, sth, cph, sph, rate[1], rate[2], out)
        assert np.array_equal(out, W_dot_from_ypr(ypr, rate))
        N_from_trig_into(cth, math.tan(ypr[1]), cph, sph, out)
        assert np.array_equal(out, N_from_ypr(ypr))
        inertia = rng.uniform(0.5, 2.0, 3)
        W = W_from_ypr(ypr)
        assert np.array_equal(M_matrix(ypr, inertia), inertia[:, None] * W)
        w = W @ rate
        Jw = inertia * w
        assert np.allclose(K_vector(ypr, rate, inertia),
                           inertia * (W_dot_from_ypr(ypr, rate) @ rate) + np.cross(w, Jw),
                           rtol=1e-12, atol=1e-12)


def test_flat_4x4_product_is_the_matmul() -> None:
    rng = np.random.default_rng(5)
    out = np.empty(4)
    for _ in range(50):
        M = rng.normal(size=(4, 4))
        x = rng.normal(size=4)
        mat4_flat_vec_into(M.reshape(16), x, out)
        assert np.array_equal(out, M @ x)


def test_quaternion_scalar_forms_and_the_trig_of_R_last_row() -> None:
    rng = np.random.default_rng(6)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = (float(c) for c in q)
        assert np.array_equal(np.array(R_ned_frd_from_wxyz(w, x, y, z)).reshape(3, 3),
                              R_ned_frd_from_quat_wxyz(q))
        psi, theta, phi, cth, sth, cph, sph = ypr_trig_from_wxyz(w, x, y, z)
        assert np.array_equal([psi, theta, phi], ypr_from_quat_wxyz(q))
        np.testing.assert_allclose([cth, sth, cph, sph], [math.cos(theta), math.sin(theta),
                                                          math.cos(phi), math.sin(phi)],
                                   rtol=0.0, atol=1e-14)
        if cth > 1e-3:  # (N's entries grow as 1 / cos theta; so does their rounding)
            n = np.array(N_from_trig(cth, sth / cth, cph, sph)).reshape(3, 3)
            np.testing.assert_allclose(n, N_from_ypr(np.array([psi, theta, phi])),
                                       rtol=1e-12, atol=1e-12)


def test_trig_of_R_last_row_at_exactly_90_degrees_pitch_is_the_angles_own() -> None:
    # q = (1, 1, 1, -1) / 2: R's last row is (-1, 0, 0) exactly, roll undefined (atan2(0, 0)).
    psi, theta, phi, cth, sth, cph, sph = ypr_trig_from_wxyz(0.5, 0.5, 0.5, -0.5)
    assert theta == math.pi / 2 and sth == 1.0
    assert (cth, cph, sph) == (math.cos(theta), math.cos(phi), math.sin(phi))
    assert np.all(np.isfinite(N_from_trig(cth, sth / cth, cph, sph)))
    # Next to it (pitch 90 deg from the angles, rounded): the R row gives a nonzero cos theta.
    q = quat_wxyz_from_ypr(np.array([0.3, math.pi / 2, -0.2]))
    _, _, _, cth, sth, _, _ = ypr_trig_from_wxyz(*(float(c) for c in q))
    assert 0.0 < cth < 1e-7 and np.isfinite(sth / cth)
