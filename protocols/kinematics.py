"""Attitude kinematics, written once and imported by the simulator and the autopilot.

Conventions (see README): world frame NED, body frame FRD, quaternions w, x, y, z. Euler angles
follow the paper's state ``x1 = (psi, theta, phi)`` (yaw, pitch, roll; ZYX order), so arrays
named ``ypr`` hold ``[psi, theta, phi]`` in radians, in that order.

- ``R_ned_frd``: rotation taking body (FRD) vectors to world (NED): ``v_ned = R @ v_frd``.
- ``W``: ``omega_frd = W(ypr) @ ypr_dot`` (the inverse of the paper's ``N`` in (1)).
- ``N``: ``ypr_dot = N(ypr) @ omega_frd``, eq. (1). Singular at ``theta = +-pi/2``.

All functions are numba-compiled and take float64 arrays; they allocate their result, except
the ``*_into`` variants, which write the same numbers into a given ``out`` array (for kernels
that must not allocate per call; the allocating forms call them, so each formula is written once).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from protocols.types import F64Array


@njit(cache=True, inline="always")
def R_ned_frd_e3_from_ypr(ypr: F64Array) -> tuple[float, float, float]:
    """The third column of ``R_ned_frd_from_ypr(ypr)`` (the body z axis in NED), as scalars."""
    cps, sps, cth, sth, cph, sph = ypr_trig(ypr)
    return R_ned_frd_e3_from_trig(cps, sps, cth, sth, cph, sph)


@njit(cache=True, inline="always")
def ypr_trig(ypr: F64Array) -> tuple[float, float, float, float, float, float]:
    """``(cos psi, sin psi, cos theta, sin theta, cos phi, sin phi)`` of ``ypr``: one
    attitude's trig, for a kernel that needs it in several formulas."""
    return (math.cos(ypr[0]), math.sin(ypr[0]), math.cos(ypr[1]), math.sin(ypr[1]),
            math.cos(ypr[2]), math.sin(ypr[2]))


@njit(cache=True, inline="always")
def R_ned_frd_e3_from_trig(cps: float, sps: float, cth: float, sth: float, cph: float,
                           sph: float) -> tuple[float, float, float]:
    """``R_ned_frd_e3_from_ypr`` of the attitude's trig (``ypr_trig``)."""
    return cph * cps * sth + sph * sps, cph * sth * sps - cps * sph, cth * cph


@njit(cache=True)
def R_ned_frd_from_ypr_into(ypr: F64Array, R: F64Array) -> None:
    """``R[:, :] = R_ned_frd_from_ypr(ypr)`` into a given (3, 3) array, without allocating."""
    cps, sps = math.cos(ypr[0]), math.sin(ypr[0])
    cth, sth = math.cos(ypr[1]), math.sin(ypr[1])
    cph, sph = math.cos(ypr[2]), math.sin(ypr[2])
    R[0, 0] = cth * cps
    R[0, 1] = cps * sth * sph - cph * sps
    R[1, 0] = cth * sps
    R[1, 1] = sth * sph * sps + cph * cps
    R[2, 0] = -sth
    R[2, 1] = cth * sph
    R[0, 2], R[1, 2], R[2, 2] = R_ned_frd_e3_from_ypr(ypr)


@njit(cache=True)
def R_ned_frd_from_ypr(ypr: F64Array) -> F64Array:
    """Rotation matrix body FRD -> world NED from ``[psi, theta, phi]`` (paper, section II.A)."""
    R = np.empty((3, 3))
    R_ned_frd_from_ypr_into(ypr, R)
    return R


@njit(cache=True)
def W_from_ypr_into(ypr: F64Array, W: F64Array) -> None:
    """``W[:, :] = W_from_ypr(ypr)`` into a given (3, 3) array, without allocating."""
    W_from_trig_into(math.cos(ypr[1]), math.sin(ypr[1]), math.cos(ypr[2]), math.sin(ypr[2]), W)


@njit(cache=True, inline="always")
def W_from_trig_into(cth: float, sth: float, cph: float, sph: float, W: F64Array) -> None:
    """``W_from_ypr_into`` of the cosines and sines of pitch and roll (for a kernel that
    needs them for several matrices of one attitude)."""
    _rows_into(W_from_trig(cth, sth, cph, sph), W)


@njit(cache=True, inline="always")
def W_from_trig(cth: float, sth: float, cph: float, sph: float) -> tuple[float, ...]:
    """``W`` of the cosines and sines of pitch and roll as a 9-tuple, row by row (a kernel's
    scalars: no array, no view)."""
    return (-sth, 0.0, 1.0,
            cth * sph, cph, 0.0,
            cth * cph, -sph, 0.0)


@njit(cache=True, inline="always")
def _rows_into(m: tuple[float, ...], out: F64Array) -> None:
    """A 9-tuple, row by row, into a (3, 3) ``out``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = m[3 * i + j]


@njit(cache=True)
def W_from_ypr(ypr: F64Array) -> F64Array:
    """``W`` with ``omega_frd = W @ ypr_dot``; ``W = N^-1`` (paper-notes, conventions)."""
    W = np.empty((3, 3))
    W_from_ypr_into(ypr, W)
    return W


@njit(cache=True)
def omega_from_ypr_rate_into(ypr: F64Array, ypr_dot: F64Array, out: F64Array) -> None:
    """``out[:] = W(ypr) @ ypr_dot``: the body rates (rad/s, FRD) of Euler rates ``ypr_dot``,
    each row summed in this order (a BLAS product may fuse the terms differently; telemetry
    needs the same bits from the kernel and from Python)."""
    cth, sth = math.cos(ypr[1]), math.sin(ypr[1])
    cph, sph = math.cos(ypr[2]), math.sin(ypr[2])
    d0, d1, d2 = ypr_dot[0], ypr_dot[1], ypr_dot[2]
    out[0] = -sth * d0 + d2
    out[1] = cth * sph * d0 + cph * d1
    out[2] = cth * cph * d0 - sph * d1


@njit(cache=True)
def W_dot_from_ypr_into(ypr: F64Array, ypr_dot: F64Array, Wd: F64Array) -> None:
    """``Wd[:, :] = W_dot_from_ypr(ypr, ypr_dot)`` into a given (3, 3) array, without
    allocating."""
    W_dot_from_trig_into(math.cos(ypr[1]), math.sin(ypr[1]), math.cos(ypr[2]), math.sin(ypr[2]),
                         ypr_dot[1], ypr_dot[2], Wd)


@njit(cache=True, inline="always")
def W_dot_from_trig_into(cth: float, sth: float, cph: float, sph: float, thd: float,
                         phd: float, Wd: F64Array) -> None:
    """``W_dot_from_ypr_into`` of the cosines and sines of pitch and roll and the pitch and
    roll rates ``thd``, ``phd`` (rad/s)."""
    _rows_into(W_dot_from_trig(cth, sth, cph, sph, thd, phd), Wd)


@njit(cache=True, inline="always")
def W_dot_from_trig(cth: float, sth: float, cph: float, sph: float, thd: float,
                    phd: float) -> tuple[float, ...]:
    """``W_dot_from_trig_into`` as a 9-tuple, row by row."""
    return (-cth * thd, 0.0, 0.0,
            -sth * thd * sph + cth * cph * phd, -sph * phd, 0.0,
            -sth * thd * cph - cth * sph * phd, -cph * phd, 0.0)


@njit(cache=True)
def W_dot_from_ypr(ypr: F64Array, ypr_dot: F64Array) -> F64Array:
    """Time derivative of ``W(ypr)`` along ``ypr_dot``."""
    Wd = np.empty((3, 3))
    W_dot_from_ypr_into(ypr, ypr_dot, Wd)
    return Wd


@njit(cache=True, inline="always")
def N_from_ypr_into(ypr: F64Array, N: F64Array) -> None:
    """``N[:, :] = N_from_ypr(ypr)`` into a given (3, 3) array, without allocating."""
    N_from_trig_into(math.cos(ypr[1]), math.tan(ypr[1]), math.cos(ypr[2]), math.sin(ypr[2]), N)


@njit(cache=True, inline="always")
def N_from_trig_into(cth: float, tth: float, cph: float, sph: float, N: F64Array) -> None:
    """``N_from_ypr_into`` of the cosine and tangent of pitch and the cosine and sine of roll."""
    _rows_into(N_from_trig(cth, tth, cph, sph), N)


@njit(cache=True, inline="always")
def N_from_trig(cth: float, tth: float, cph: float, sph: float) -> tuple[float, ...]:
    """``N`` of the cosine and tangent of pitch and the cosine and sine of roll, as nine
    scalars in row-major order (for kernels that keep no matrix in an array)."""
    return (0.0, sph / cth, cph / cth,
            0.0, cph, -sph,
            1.0, sph * tth, cph * tth)


@njit(cache=True)
def N_from_ypr(ypr: F64Array) -> F64Array:
    """``N`` of eq. (1): ``ypr_dot = N @ omega_frd``. Singular at ``theta = +-pi/2``."""
    N = np.empty((3, 3))
    N_from_ypr_into(ypr, N)
    return N


@njit(cache=True)
def quat_wxyz_from_ypr_into(ypr: F64Array, q: F64Array) -> None:
    """``q[:] = quat_wxyz_from_ypr(ypr)`` without allocating."""
    cy, sy = math.cos(0.5 * ypr[0]), math.sin(0.5 * ypr[0])
    cp, sp = math.cos(0.5 * ypr[1]), math.sin(0.5 * ypr[1])
    cr, sr = math.cos(0.5 * ypr[2]), math.sin(0.5 * ypr[2])
    q[0] = cr * cp * cy + sr * sp * sy
    q[1] = sr * cp * cy - cr * sp * sy
    q[2] = cr * sp * cy + sr * cp * sy
    q[3] = cr * cp * sy - sr * sp * cy


@njit(cache=True)
def quat_wxyz_from_ypr(ypr: F64Array) -> F64Array:
    """Unit quaternion (w, x, y, z), body FRD -> world NED, from ``[psi, theta, phi]``."""
    q = np.empty(4)
    quat_wxyz_from_ypr_into(ypr, q)
    return q


@njit(cache=True)
def quat_wxyz_from_ypr_rows(ypr: F64Array) -> F64Array:
    """``quat_wxyz_from_ypr`` of each row of ``ypr`` (n, 3): (n, 4)."""
    q = np.empty((ypr.shape[0], 4))
    for i in range(ypr.shape[0]):
        quat_wxyz_from_ypr_into(ypr[i], q[i])
    return q


@njit(cache=True)
def ypr_from_quat_wxyz_into(q: F64Array, out: F64Array) -> None:
    """``out[:] = ypr_from_quat_wxyz(q)`` without allocating."""
    out[0], out[1], out[2] = ypr_from_wxyz(q[0], q[1], q[2], q[3])


@njit(cache=True, inline="always")
def ypr_from_wxyz(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``ypr_from_quat_wxyz`` of the quaternion's four components as scalars."""
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    s = min(1.0, max(-1.0, s))
    theta = math.asin(s)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return psi, theta, phi


@njit(cache=True, inline="always")
def ypr_trig_from_wxyz(w: float, x: float, y: float, z: float) -> tuple[
        float, float, float, float, float, float, float]:
    """``ypr_from_wxyz`` and the cosine and sine of pitch and roll, ``(psi, theta, phi, cos
    theta, sin theta, cos phi, sin phi)``, for a unit quaternion (w, x, y, z).

    The cosines and sines come from R's last row, ``R[2, :] = (-sin theta, cos theta sin phi,
    cos theta cos phi)``, without further trig calls; they equal the angles' own to a few
    rounding errors (``tests/test_trig_forms.py``). Where that row leaves roll undefined
    (pitch of exactly +-90 deg: ``cos theta`` rounds to 0) they are the angles' own, so ``N``
    of them is as finite as ``N_from_ypr`` of the angles."""
    psi, theta, phi = ypr_from_wxyz(w, x, y, z)
    a = 2.0 * (w * x + y * z)  # cos theta sin phi
    b = 1.0 - 2.0 * (x * x + y * y)  # cos theta cos phi
    sth = min(1.0, max(-1.0, 2.0 * (w * y - z * x)))
    cth = math.sqrt(a * a + b * b)
    if cth > 0.0:
        return psi, theta, phi, cth, sth, b / cth, a / cth
    return psi, theta, phi, math.cos(theta), sth, math.cos(phi), math.sin(phi)


@njit(cache=True)
def ypr_from_quat_wxyz(q: F64Array) -> F64Array:
    """``[psi, theta, phi]`` from a unit quaternion (w, x, y, z); ``psi, phi`` in (-pi, pi]."""
    out = np.empty(3)
    ypr_from_quat_wxyz_into(q, out)
    return out


@njit(cache=True)
def ypr_from_quat_wxyz_rows(q: F64Array) -> F64Array:
    """``ypr_from_quat_wxyz`` of each row of ``q`` (n, 4, w x y z): (n, 3)."""
    out = np.empty((q.shape[0], 3))
    for i in range(q.shape[0]):
        ypr_from_quat_wxyz_into(q[i], out[i])
    return out


@njit(cache=True, inline="always")
def R_ned_frd_e3_from_wxyz(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``R_ned_frd_e3_from_quat_wxyz`` of the quaternion's four components as scalars."""
    return 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, inline="always")
def R_ned_frd_e3_from_quat_wxyz(q: F64Array) -> tuple[float, float, float]:
    """The third column of ``R_ned_frd_from_quat_wxyz(q)`` (the body z axis in NED), as
    scalars."""
    return R_ned_frd_e3_from_wxyz(q[0], q[1], q[2], q[3])


@njit(cache=True)
def R_ned_frd_from_quat_wxyz_into(q: F64Array, R: F64Array) -> None:
    """``R[:, :] = R_ned_frd_from_quat_wxyz(q)`` into a given (3, 3) array, without allocating."""
    (R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1],
     R[2, 2]) = R_ned_frd_from_wxyz(q[0], q[1], q[2], q[3])


@njit(cache=True, inline="always")
def R_ned_frd_from_wxyz(w: float, x: float, y: float, z: float) -> tuple[
        float, float, float, float, float, float, float, float, float]:
    """``R_ned_frd_from_quat_wxyz`` of the quaternion's four components as nine scalars in
    row-major order."""
    r02, r12, r22 = R_ned_frd_e3_from_wxyz(w, x, y, z)
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), r02,
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), r12,
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), r22)


@njit(cache=True)
def R_ned_frd_from_quat_wxyz(q: F64Array) -> F64Array:
    """Rotation matrix body FRD -> world NED from a unit quaternion (w, x, y, z)."""
    R = np.empty((3, 3))
    R_ned_frd_from_quat_wxyz_into(q, R)
    return R


@njit(cache=True, inline="always")
def quat_wxyz_derivative_scalars(w: float, x: float, y: float, z: float, p: float, qq: float,
                                 r: float) -> tuple[float, float, float, float]:
    """``quat_wxyz_derivative`` of scalars: the quaternion (w, x, y, z) and the body rates
    (p, q, r) rad/s FRD, for kernels that keep their state in one flat array."""
    return (0.5 * (-x * p - y * qq - z * r), 0.5 * (w * p + y * r - z * qq),
            0.5 * (w * qq + z * p - x * r), 0.5 * (w * r + x * qq - y * p))


@njit(cache=True)
def quat_wxyz_derivative_into(q: F64Array, omega_frd: F64Array, out: F64Array) -> None:
    """``out[:] = quat_wxyz_derivative(q, omega_frd)`` without allocating (``out`` may be a
    slice of a larger array, e.g. a state derivative)."""
    out[0], out[1], out[2], out[3] = quat_wxyz_derivative_scalars(
        q[0], q[1], q[2], q[3], omega_frd[0], omega_frd[1], omega_frd[2])


@njit(cache=True)
def quat_wxyz_derivative(q: F64Array, omega_frd: F64Array) -> F64Array:
    """``q_dot = 0.5 * q (x) (0, omega_frd)`` for q body FRD -> world NED."""
    d = np.empty(4)
    quat_wxyz_derivative_into(q, omega_frd, d)
    return d


@njit(cache=True, inline="always")
def wrap_pi(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    a = angle + math.pi
    if 0.0 <= a < 2.0 * math.pi:  # (the floor modulo of such an ``a`` is ``a``: no fmod call)
        return a - math.pi
    return a % (2.0 * math.pi) - math.pi
