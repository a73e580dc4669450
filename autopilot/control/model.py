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

from protocols.kinematics import W_dot_from_trig, W_from_trig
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
    m = M_from_trig(cth, sth, cph, sph, inertia[0], inertia[1], inertia[2])
    for i in range(3):
        for j in range(3):
            M[i, j] = m[3 * i + j]


@njit(cache=True, inline="always")
def M_from_trig(cth: float, sth: float, cph: float, sph: float, ix: float, iy: float,
                iz: float) -> tuple[float, ...]:
    """``M = J W`` of the cosines and sines of pitch and roll and the inertia (kg m^2) as a
    9-tuple, row by row (a kernel's scalars: no array, no view)."""
    w = W_from_trig(cth, sth, cph, sph)
    return (ix * w[0], ix * w[1], ix * w[2],
            iy * w[3], iy * w[4], iy * w[5],
            iz * w[6], iz * w[7], iz * w[8])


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
    """``K_vector_into`` of the cosines and sines of pitch and roll (``work`` unused: kept
    for the callers' signature)."""
    k = K_from_trig(cth, sth, cph, sph, ypr_dot[0], ypr_dot[1], ypr_dot[2], inertia[0],
                    inertia[1], inertia[2])
    for i in range(3):
        K[i] = k[i]


@njit(cache=True, inline="always")
def _row_dot(m: tuple[float, ...], i: int, d0: float, d1: float, d2: float) -> float:
    """Row ``i`` of a 9-tuple matrix times ``d``, summed as ``M.T``'s BLAS order does."""
    return ((0.0 + m[3 * i] * d0) + m[3 * i + 1] * d1) + m[3 * i + 2] * d2


@njit(cache=True, inline="always")
def K_from_trig(cth: float, sth: float, cph: float, sph: float, d0: float, d1: float,
                d2: float, ix: float, iy: float, iz: float) -> tuple[float, float, float]:
    """``K(x1, x1')`` (N m) of the cosines and sines of pitch and roll, the Euler rates
    ``d`` (rad/s) and the inertia (kg m^2), as scalars."""
    W = W_from_trig(cth, sth, cph, sph)
    w0, w1, w2 = _row_dot(W, 0, d0, d1, d2), _row_dot(W, 1, d0, d1, d2), _row_dot(W, 2, d0, d1, d2)
    Wd = W_dot_from_trig(cth, sth, cph, sph, d1, d2)
    wdx0 = _row_dot(Wd, 0, d0, d1, d2)
    wdx1 = _row_dot(Wd, 1, d0, d1, d2)
    wdx2 = _row_dot(Wd, 2, d0, d1, d2)
    hx = ix * w0
    hy = iy * w1
    hz = iz * w2
    return (ix * wdx0 + (w1 * hz - w2 * hy),
            iy * wdx1 + (w2 * hx - w0 * hz),
            iz * wdx2 + (w0 * hy - w1 * hx))


@njit(cache=True)
def K_vector(ypr: F64Array, ypr_dot: F64Array, inertia: F64Array) -> F64Array:
    """``K(x1, x1') = J W' x1' + omega x (J omega)`` (N m), ``omega = W x1'`` (rad/s, FRD)."""
    K = np.empty(3)
    K_vector_into(ypr, ypr_dot, inertia, np.empty((3, 3)), K)
    return K
