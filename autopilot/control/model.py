"""The controller's rigid-body model in Euler coordinates, eq. (5): ``M(x1) x1'' + K = tau``.

Built from the one kinematics module and ``J = diag(inertia)``, never from the printed K1..K3,
which are only right when ``Ix = Iy = Iz`` (paper-notes item 2):

- ``M(x1) = J W(x1)``  (eq. (5), correct as printed),
- ``K(x1, x1') = J W'(x1, x1') x1' + omega x (J omega)`` with ``omega = W(x1) x1'``.

Then ``M x1'' + K = J omega' + omega x J omega`` (Euler's equation), since
``omega' = W x1'' + W' x1'``. ``inertia`` is the (3,) array ``[Ix, Iy, Iz]`` in kg m^2 (FRD
principal axes); ``tau`` is the body torque in N m (FRD).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from protocols.kinematics import W_dot_from_trig_into, W_from_trig_into
from protocols.types import F64Array
from protocols.vehicle import VehicleParams


def inertia_vector(vehicle: VehicleParams) -> F64Array:
    """``[Ix, Iy, Iz]`` (kg m^2) of ``vehicle`` as a float64 array, for the kernels below."""
    return np.array(vehicle.inertia, dtype=np.float64)


@njit(cache=True, inline="always")
def M_matrix_into(ypr: F64Array, inertia: F64Array, M: F64Array) -> None:
    """``M[:, :] = M_matrix(ypr, inertia)`` into a given (3, 3) array, without allocating."""
    M_matrix_from_trig_into(math.cos(ypr[1]), math.sin(ypr[1]), math.cos(ypr[2]),
                            math.sin(ypr[2]), inertia, M)


@njit(cache=True, inline="always")
def M_matrix_from_trig_into(cth: float, sth: float, cph: float, sph: float, inertia: F64Array,
                            M: F64Array) -> None:
    """``M_matrix_into`` of the cosines and sines of pitch and roll."""
    W_from_trig_into(cth, sth, cph, sph, M)
    for i in range(3):
        for j in range(3):
            M[i, j] = inertia[i] * M[i, j]


@njit(cache=True)
def M_matrix(ypr: F64Array, inertia: F64Array) -> F64Array:
    """``M(x1) = J W(x1)`` (kg m^2), eq. (5)."""
    M = np.empty((3, 3))
    M_matrix_into(ypr, inertia, M)
    return M


@njit(cache=True, inline="always")
def K_vector_into(ypr: F64Array, ypr_dot: F64Array, inertia: F64Array, work: F64Array,
                  K: F64Array) -> None:
    """``K[:] = K_vector(ypr, ypr_dot, inertia)`` without allocating; ``work`` is a (3, 3)
    scratch array."""
    K_vector_from_trig_into(math.cos(ypr[1]), math.sin(ypr[1]), math.cos(ypr[2]),
                            math.sin(ypr[2]), ypr_dot, inertia, work, K)


@njit(cache=True, inline="always")
def K_vector_from_trig_into(cth: float, sth: float, cph: float, sph: float, ypr_dot: F64Array,
                            inertia: F64Array, work: F64Array, K: F64Array) -> None:
    """``K_vector_into`` of the cosines and sines of pitch and roll."""
    d0, d1, d2 = ypr_dot[0], ypr_dot[1], ypr_dot[2]
    W_from_trig_into(cth, sth, cph, sph, work)
    w0 = ((0.0 + work[0, 0] * d0) + work[0, 1] * d1) + work[0, 2] * d2
    w1 = ((0.0 + work[1, 0] * d0) + work[1, 1] * d1) + work[1, 2] * d2
    w2 = ((0.0 + work[2, 0] * d0) + work[2, 1] * d1) + work[2, 2] * d2
    W_dot_from_trig_into(cth, sth, cph, sph, d1, d2, work)
    wdx0 = ((0.0 + work[0, 0] * d0) + work[0, 1] * d1) + work[0, 2] * d2
    wdx1 = ((0.0 + work[1, 0] * d0) + work[1, 1] * d1) + work[1, 2] * d2
    wdx2 = ((0.0 + work[2, 0] * d0) + work[2, 1] * d1) + work[2, 2] * d2
    hx = inertia[0] * w0
    hy = inertia[1] * w1
    hz = inertia[2] * w2
    K[0] = inertia[0] * wdx0 + (w1 * hz - w2 * hy)
    K[1] = inertia[1] * wdx1 + (w2 * hx - w0 * hz)
    K[2] = inertia[2] * wdx2 + (w0 * hy - w1 * hx)


@njit(cache=True)
def K_vector(ypr: F64Array, ypr_dot: F64Array, inertia: F64Array) -> F64Array:
    """``K(x1, x1') = J W' x1' + omega x (J omega)`` (N m), ``omega = W x1'`` (rad/s, FRD)."""
    K = np.empty(3)
    K_vector_into(ypr, ypr_dot, inertia, np.empty((3, 3)), K)
    return K
