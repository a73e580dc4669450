"""The kernels' shortcuts give the numbers of the forms they stand for, bit for bit: ``wrap_pi``
without its ``fmod`` call in range, the ``*_from_trig_into`` forms of one attitude's trig, the
flat 4x4 product of the mixer's workspace."""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.model import K_vector, M_matrix
from protocols.kinematics import (
    N_from_trig_into,
    N_from_ypr,
    W_dot_from_trig_into,
    W_dot_from_ypr,
    W_from_trig_into,
    W_from_ypr,
    wrap_pi,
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
