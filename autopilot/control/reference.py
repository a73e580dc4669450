"""The paper's reference filter ``H_f(p) = 0.125 / (p^3 + 1.5 p^2 + 0.7 p + 0.125)`` (section IV).

One independent third-order filter per channel (``x_d, y_d, z_d, psi_d``), unit DC gain, state
``(y, y', y'')`` in controllable canonical form::

    y''' = 0.125 (u - y) - 0.7 y' - 1.5 y''
    y''''= 0.125 u' - 0.7 y'' - 1.5 y''' - 0.125 y'        (time derivative of the line above)

so the filtered value and its derivatives up to the 4th are closed-form functions of the state,
the raw setpoint ``u`` and its time derivative ``u'`` (the setpoint's velocity / yaw rate; zero
when unknown). The 4th derivative is what the desired angles' second derivatives need
(paper-notes item 8).

Discretization is exact for a first-order-hold input ``u(t + tau) = u + u' tau`` on
``[t, t + dt]``: ``x+ = Phi x + G_u u + G_ud u'`` from the matrix exponential of the augmented
system ``d/dt [x, u, u'] = [[A, B, 0], [0, 0, 1], [0, 0, 0]] [x, u, u']``, computed once per
``dt`` with scipy and cached.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.linalg
from numba import njit

from protocols.types import F64Array

HF_GAIN = 0.125
"""Numerator of ``H_f``."""
HF_A2, HF_A1, HF_A0 = 1.5, 0.7, 0.125
"""Denominator ``p^3 + A2 p^2 + A1 p + A0`` of ``H_f``."""


def hf_state_space() -> tuple[F64Array, F64Array]:
    """``(A, B)`` of ``H_f`` with state ``(y, y', y'')``."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-HF_A0, -HF_A1, -HF_A2]])
    B = np.array([0.0, 0.0, HF_GAIN])
    return A, B


@lru_cache(maxsize=64)
def foh_matrices(dt: float) -> F64Array:
    """(3, 5) array ``[Phi | G_u | G_ud]``: exact step of ``H_f`` over ``dt`` s (FOH input)."""
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    A, B = hf_state_space()
    aug = np.zeros((5, 5))
    aug[:3, :3] = A
    aug[:3, 3] = B
    aug[3, 4] = 1.0
    E = scipy.linalg.expm(aug * dt)
    out = np.ascontiguousarray(E[:3, :5])
    out.setflags(write=False)
    return out


@njit(cache=True, inline="always")
def reference_derivatives(state: F64Array, u: float, u_dot: float, out: F64Array) -> None:
    """Fill ``out[0:5]`` with ``y, y', y'', y''', y''''`` of one channel, state ``(y, y', y'')``."""
    d = reference_derivatives_of(state[0], state[1], state[2], u, u_dot)
    for i in range(5):
        out[i] = d[i]


@njit(cache=True, inline="always")
def reference_derivatives_of(y0: float, y1: float, y2: float, u: float, u_dot: float
                             ) -> tuple[float, float, float, float, float]:
    """The filtered value and its four derivatives of one channel in state ``(y0, y1, y2)``,
    as scalars (``reference_derivatives``)."""
    y3 = HF_GAIN * u - HF_A0 * y0 - HF_A1 * y1 - HF_A2 * y2
    return y0, y1, y2, y3, HF_GAIN * u_dot - HF_A0 * y1 - HF_A1 * y2 - HF_A2 * y3


@njit(cache=True, inline="always")
def reference_advance(state: F64Array, u: float, u_dot: float, foh: F64Array) -> None:
    """Advance one channel's state ``(y, y', y'')`` in place by the ``dt`` of ``foh``."""
    reference_advance_at(state, 0, u, u_dot, foh)


@njit(cache=True, inline="always")
def reference_advance_at(st: F64Array, o: int, u: float, u_dot: float, foh: F64Array) -> None:
    """``reference_advance`` of the channel whose state is ``st[o:o + 3]`` (no view of
    ``st``: a kernel's view of an array costs two atomic reference-count updates)."""
    x0, x1, x2 = st[o], st[o + 1], st[o + 2]
    for i in range(3):
        st[o + i] = (foh[i, 0] * x0 + foh[i, 1] * x1 + foh[i, 2] * x2
                     + foh[i, 3] * u + foh[i, 4] * u_dot)


class ReferenceFilter:
    """``n`` independent ``H_f`` channels (default 4: x_d, y_d, z_d, psi_d), from rest.

    ``derivatives(u, u_dot)`` gives the (n, 5) array of the filtered value and its first four
    time derivatives at the current time; ``advance(dt, u, u_dot)`` moves the state to ``t + dt``
    with ``u`` first-order-held over the interval.
    """

    def __init__(self, n_channels: int = 4) -> None:
        self.n = int(n_channels)
        self._x = np.zeros((self.n, 3))

    def reset(self, values: F64Array | None = None) -> None:
        """Rest at ``values`` (state ``(value, 0, 0)`` per channel); zeros when ``None``."""
        self._x[:] = 0.0
        if values is not None:
            self._x[:, 0] = np.asarray(values, dtype=np.float64)

    @property
    def state(self) -> F64Array:
        """Copy of the (n, 3) state ``(y, y', y'')`` per channel."""
        return self._x.copy()

    def derivatives(self, u: F64Array, u_dot: F64Array | None = None) -> F64Array:
        """(n, 5) array ``[y, y', y'', y''', y'''']`` for the raw inputs ``u`` and ``u_dot``."""
        u = np.asarray(u, dtype=np.float64).reshape(self.n)
        ud = np.zeros(self.n) if u_dot is None else np.asarray(u_dot, dtype=np.float64)
        out = np.empty((self.n, 5))
        for c in range(self.n):
            reference_derivatives(self._x[c], float(u[c]), float(ud[c]), out[c])
        return out

    def advance(self, dt: float, u: F64Array, u_dot: F64Array | None = None) -> None:
        """Exact step over ``dt`` s of the FOH input ``u + u_dot tau``."""
        foh = foh_matrices(float(dt))
        u = np.asarray(u, dtype=np.float64).reshape(self.n)
        ud = np.zeros(self.n) if u_dot is None else np.asarray(u_dot, dtype=np.float64)
        for c in range(self.n):
            reference_advance(self._x[c], float(u[c]), float(ud[c]), foh)
