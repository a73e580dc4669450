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

import numpy as np
from numba import njit

from protocols.kinematics import W_dot_from_ypr, W_from_ypr
from protocols.types import F64Array
from protocols.vehicle import VehicleParams


def inertia_vector(vehicle: VehicleParams) -> F64Array:
    """``[Ix, Iy, Iz]`` (kg m^2) of ``vehicle`` as a float64 array, for the kernels below."""
    return np.array(vehicle.inertia, dtype=np.float64)


@njit(cache=True)
def M_matrix(ypr: F64Array, inertia: F64Array) -> F64Array:
    """``M(x1) = J W(x1)`` (kg m^2), eq. (5)."""
    W = W_from_ypr(ypr)
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = inertia[i] * W[i, j]
    return M


@njit(cache=True)
def K_vector(ypr: F64Array, ypr_dot: F64Array, inertia: F64Array) -> F64Array:
    """``K(x1, x1') = J W' x1' + omega x (J omega)`` (N m), ``omega = W x1'`` (rad/s, FRD)."""
    W = W_from_ypr(ypr)
    Wd = W_dot_from_ypr(ypr, ypr_dot)
    w = np.zeros(3)
    wdx = np.zeros(3)
    for i in range(3):
        for j in range(3):
            w[i] += W[i, j] * ypr_dot[j]
            wdx[i] += Wd[i, j] * ypr_dot[j]
    hx = inertia[0] * w[0]
    hy = inertia[1] * w[1]
    hz = inertia[2] * w[2]
    K = np.empty(3)
    K[0] = inertia[0] * wdx[0] + (w[1] * hz - w[2] * hy)
    K[1] = inertia[1] * wdx[1] + (w[2] * hx - w[0] * hz)
    K[2] = inertia[2] * wdx[2] + (w[0] * hy - w[1] * hx)
    return K
