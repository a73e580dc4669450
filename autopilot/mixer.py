"""Mixer: the paper's inputs ``u = [u1, u2, u3, u4]`` -> normalized rotor commands.

``u = B_u T`` with ``B_u = protocols.layout.paper_input_matrix`` and ``T`` the four rotor thrusts
(N); the mixer solves ``T = B_u^-1 u``, then ``speed = sqrt(T / k_f)`` and
``cmd = speed / max_speed`` (the inverse of ``protocols.layout.rotor_speed_from_command``).

Saturation. Each thrust must stay in ``[k_f min_speed^2, k_f max_speed^2]``. Priorities, highest
first: thrust ``u1`` (clipped only if it alone is infeasible), roll/pitch ``(u2, u3)``, yaw ``u4``.
With ``T = T1(u1) + T23(u2, u3) + T4(u4)`` (linear), the mixer keeps ``T1``, then the largest
fraction ``alpha`` of ``T23`` that fits with no yaw; if all of it fits, the largest fraction
``beta`` of ``T4`` on top. So yaw is reduced first, then roll/pitch are scaled together (their
ratio, i.e. the tilt direction, is kept), and u1 is kept whenever it is feasible.
``MixResult.u_achieved = B_u T`` is what the rotors will actually produce.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from protocols.layout import paper_input_matrix
from protocols.smallmat import mat4_flat_vec_at
from protocols.types import F64Array
from protocols.vehicle import VehicleParams

CHANNELS = ("u1", "u2", "u3", "u4")


@dataclass(frozen=True)
class MixResult:
    """Outcome of one ``Mixer.mix``: commands in [0, 1], thrusts (N), what is produced and
    which channels were limited (names from ``CHANNELS``; empty when not saturated)."""

    rotor_cmd: F64Array  # (4,) normalized command, speed / max_speed
    thrust_n: F64Array  # (4,) rotor thrusts, N
    u_achieved: F64Array  # (4,) paper_input_matrix @ thrust_n
    saturated: bool
    limited: tuple[str, ...]


@njit(cache=True, inline="always")
def _max_fraction(base: tuple[float, float, float, float], d: tuple[float, float, float, float],
                  lo: float, hi: float) -> float:
    """Largest ``k`` in [0, 1] with ``lo <= base + k d <= hi`` (``base`` assumed feasible)."""
    k = 1.0
    for i in range(4):
        if d[i] > 0.0:
            k = min(k, (hi - base[i]) / d[i])
        elif d[i] < 0.0:
            k = min(k, (lo - base[i]) / d[i])
    return max(0.0, k)


@njit(cache=True, inline="always")
def _column(ws: F64Array, o: int, j: int, s: float) -> tuple[float, float, float, float]:
    """``M[:, j] * s`` of the (4, 4) matrix held row-major in ``ws[o:o + 16]``."""
    return ws[o + j] * s, ws[o + 4 + j] * s, ws[o + 8 + j] * s, ws[o + 12 + j] * s


@njit(cache=True, inline="always")
def _axpy(a: tuple[float, float, float, float], k: float, b: tuple[float, float, float, float]
          ) -> tuple[float, float, float, float]:
    """``a + k b`` of 4-vectors."""
    return a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2], a[3] + k * b[3]


@njit(cache=True)
def _mix_kernel(u: F64Array, ws: F64Array) -> tuple[F64Array, F64Array, F64Array, int]:
    """``mix_workspace`` on a copy of the workspace ``ws``: returns (cmd, thrust, u_achieved,
    flags); flags bit i = channel i limited, -1 = not finite (then u, u, u)."""
    own = ws.copy()
    flags = mix_workspace(u, own)
    if flags < 0:
        return u, u, u, flags
    return (own[_WS_CMD:_WS_CMD + 4], own[_WS_T:_WS_T + 4], own[_WS_UA:_WS_UA + 4], flags)


# Layout of ``Mixer.workspace``: B, B^-1 (row-major), lim = [T_min, T_max, k_f, max_speed],
# then the outputs cmd, thrust, u_achieved.
_WS_B, _WS_BINV, _WS_LIM, _WS_CMD, _WS_T, _WS_UA = 0, 16, 32, 36, 40, 44
WS_U1_ACHIEVED = _WS_UA
"""Index of the achieved u1 (N) in ``Mixer.workspace`` after ``mix_workspace``."""
WS_ROTOR_CMD, WS_U_ACHIEVED = _WS_CMD, _WS_UA
"""Where the rotor commands (4, 0..1) and the achieved u (4) sit after ``mix_workspace``."""
_WS_N = 48


@njit(cache=True, inline="always")
def mix_workspace(u: F64Array, ws: F64Array) -> int:
    """Rotor commands, thrusts and the achieved u for ``u`` (4,) into the workspace ``ws``
    (``Mixer.workspace``: its matrices and limits in, its outputs written; indexed at its
    offsets, no views). Returns the flags (see ``Mixer.result_for``); -1 (``u`` not finite)
    leaves the outputs untouched."""
    lo, hi, k_f, max_speed = ws[_WS_LIM], ws[_WS_LIM + 1], ws[_WS_LIM + 2], ws[_WS_LIM + 3]
    for i in range(4):
        if not math.isfinite(u[i]):
            return -1
    T = mat4_flat_vec_at(ws, _WS_BINV, u[0], u[1], u[2], u[3])  # T = B^-1 u
    flags = 0
    tol = 1e-12 * hi
    if min(T[0], T[1], T[2], T[3]) < lo - tol or max(T[0], T[1], T[2], T[3]) > hi + tol:
        u1 = u[0]
        if u1 > 4.0 * hi:
            u1, flags = 4.0 * hi, flags | 1
        elif u1 < 4.0 * lo:
            u1, flags = 4.0 * lo, flags | 1
        T1 = _column(ws, _WS_BINV, 0, u1)
        T23 = _axpy(_column(ws, _WS_BINV, 1, u[1]), 1.0, _column(ws, _WS_BINV, 2, u[2]))
        T4 = _column(ws, _WS_BINV, 3, u[3])
        alpha = _max_fraction(T1, T23, lo, hi)
        if alpha < 1.0:
            T = _axpy(T1, alpha, T23)
            if u[1] != 0.0:
                flags |= 2
            if u[2] != 0.0:
                flags |= 4
            if u[3] != 0.0:
                flags |= 8
        else:
            base = (T1[0] + T23[0], T1[1] + T23[1], T1[2] + T23[2], T1[3] + T23[3])
            beta = _max_fraction(base, T4, lo, hi)
            T = _axpy(base, beta, T4)
            if beta < 1.0:
                flags |= 8
    for i in range(4):
        t_i = min(max(T[i], lo), hi)
        ws[_WS_T + i] = t_i
        ws[_WS_CMD + i] = math.sqrt(t_i / k_f) / max_speed
    ua = mat4_flat_vec_at(ws, _WS_B, ws[_WS_T], ws[_WS_T + 1], ws[_WS_T + 2], ws[_WS_T + 3])
    for i in range(4):
        ws[_WS_UA + i] = ua[i]
    return flags


class Mixer:
    """Inverts ``paper_input_matrix(model)`` with the saturation priorities of the module doc."""

    def __init__(self, model: VehicleParams) -> None:
        self.model = model
        self.B = paper_input_matrix(model)
        self.B_inv: F64Array = np.asarray(np.linalg.inv(self.B), dtype=np.float64)
        r = model.rotor
        self.thrust_min_n = r.thrust_coefficient * r.min_speed**2
        self.thrust_max_n = r.max_thrust_n
        self._lim = np.array([self.thrust_min_n, self.thrust_max_n, r.thrust_coefficient,
                              r.max_speed])
        ws = np.zeros(_WS_N)
        ws[_WS_B:_WS_B + 16] = self.B.reshape(16)
        ws[_WS_BINV:_WS_BINV + 16] = self.B_inv.reshape(16)
        ws[_WS_LIM:_WS_LIM + 4] = self._lim
        self._ws = ws
        self.workspace: F64Array = ws
        """The kernel's workspace (layout above): for callers that run ``mix_workspace`` inside
        their own kernel. Only the kernel writes it."""
        # The results ``mix_inplace`` hands out, one per flags value, all sharing ws's outputs.
        outs = (ws[_WS_CMD:_WS_CMD + 4], ws[_WS_T:_WS_T + 4], ws[_WS_UA:_WS_UA + 4])
        self._reused = tuple(
            MixResult(*outs, flags != 0, tuple(CHANNELS[i] for i in range(4) if flags & (1 << i)))
            for flags in range(16))

    def mix(self, u: F64Array) -> MixResult:
        """Rotor commands for ``u = [u1 (N), u2 (N), u3 (N), u4 (N m)]``; ValueError on NaN/inf."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (4,):
            raise ValueError(f"u must have shape (4,), got {u.shape}")
        cmd, T, ua, flags = _mix_kernel(u, self._ws)
        if flags == 0:
            return MixResult(cmd, T, ua, False, ())
        if flags < 0:
            raise ValueError(f"u must be finite, got {u!r}")
        limited = tuple(CHANNELS[i] for i in range(4) if flags & (1 << i))
        return MixResult(cmd, T, ua, True, limited)

    def mix_inplace(self, u: F64Array) -> MixResult:
        """``mix(u)`` without allocating, for a per-tick loop: the same numbers, in a
        ``MixResult`` whose arrays this mixer owns and overwrites on the next ``mix_inplace``
        (copy what must outlive the tick)."""
        if type(u) is not np.ndarray or u.dtype != np.float64 or u.shape != (4,):
            return self._mix_inplace_checked(u)
        return self.result_for(mix_workspace(u, self._ws), u)

    def result_for(self, flags: int, u: object = None) -> MixResult:
        """The reused ``MixResult`` of ``mix_inplace`` for the flags ``mix_workspace`` returned
        (ValueError for -1, a non-finite ``u``)."""
        if flags < 0:
            raise ValueError(f"u must be finite, got {u!r}")
        return self._reused[flags]

    def _mix_inplace_checked(self, u: object) -> MixResult:
        a = np.asarray(u, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"u must have shape (4,), got {a.shape}")
        return self.mix_inplace(np.ascontiguousarray(a))
