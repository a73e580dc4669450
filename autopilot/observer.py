"""The paper's open-loop x/y observer (section II.B, paper-notes item 11).

x and y are never measured. The observer integrates the horizontal force equation with the
MEASURED Euler angles and the COMMANDED thrust, and the controller's model mass::

    m_model [x'', y''] = -(R(x1) e3)_xy u1

Any model error, sensor bias or unmodelled force (A_x, A_y) makes it drift: comparing it with
truth is part of the product, so no truth enters here. Over one tick the acceleration is held
constant: ``p += v dt + a dt^2/2``, ``v += a dt`` (exact for a constant acceleration).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from protocols.kinematics import R_ned_frd_e3_from_ypr
from protocols.types import F64Array
from protocols.vehicle import VehicleParams


@njit(cache=True, inline="always")
def observer_step(x: F64Array, dt: float, ypr: F64Array, u1_over_m: float) -> None:
    """x = [px, py, vx, vy] (NED, m and m/s), advanced in place by dt (s)."""
    r02, r12, _ = R_ned_frd_e3_from_ypr(ypr)
    observer_step_e3(x, dt, r02, r12, u1_over_m)


@njit(cache=True, inline="always")
def observer_step_e3(x: F64Array, dt: float, r02: float, r12: float, u1_over_m: float) -> None:
    """``observer_step`` of the body z axis' north and east components ``r02``, ``r12``
    (``R_ned_frd_e3_from_trig``: for a kernel that has the attitude's trig already)."""
    ax = -r02 * u1_over_m
    ay = -r12 * u1_over_m
    x[0] += x[2] * dt + 0.5 * ax * dt * dt
    x[1] += x[3] * dt + 0.5 * ay * dt * dt
    x[2] += ax * dt
    x[3] += ay * dt


class XYObserver:
    """Open-loop x/y observer of the paper with the controller's model ``model`` (mass only)."""

    def __init__(self, model: VehicleParams) -> None:
        self.model = model
        self._inv_m = 1.0 / model.mass
        self.inv_mass: float = self._inv_m
        """1 / model mass (1/kg): ``observer_step`` takes ``u1 * inv_mass``."""
        self._x = np.zeros(4)
        self.state_view: F64Array = self._x.view()
        """A view of the state ``[px, py, vx, vy]`` (m, m/s, NED), updated in place by every
        ``update``: read it, never write it (it is not flagged read-only because numba's
        dispatcher takes a slow path for read-only arrays)."""

    def reset(self, p_ned_xy: tuple[float, float] | F64Array = (0.0, 0.0),
              v_ned_xy: tuple[float, float] | F64Array = (0.0, 0.0)) -> None:
        """Start from ``p_ned_xy`` (m) and ``v_ned_xy`` (m/s), NED."""
        self._x[0:2] = np.asarray(p_ned_xy, dtype=np.float64)
        self._x[2:4] = np.asarray(v_ned_xy, dtype=np.float64)

    def update(self, dt: float, ypr: F64Array, u1_n: float) -> None:
        """Integrate one tick of ``dt`` s with measured ``ypr`` (rad) and commanded u1 (N)."""
        if type(ypr) is not np.ndarray:
            ypr = np.asarray(ypr, dtype=np.float64)
        observer_step(self._x, float(dt), ypr, float(u1_n) * self._inv_m)

    @property
    def p_ned_xy(self) -> F64Array:
        """Observed [x, y] (m, NED), a copy."""
        return self._x[0:2].copy()

    @property
    def v_ned_xy(self) -> F64Array:
        """Observed [vx, vy] (m/s, NED), a copy."""
        return self._x[2:4].copy()
