"""The one interface every controller implements, so that a flight can select its controller.

A controller is pure: no sockets, clocks or files. Time is an argument. It receives a
``Measurement`` (from the onboard estimator, or from truth in the paper's ideal case) and a raw
``Setpoint`` (what the ground station streams), and returns the paper's inputs
``u = [u1, u2, u3, u4]``: total thrust u1 (N, along -z body), u2 = tau_x/d and u3 = tau_y/d (N),
u4 = tau_z (N m). The mixer (``autopilot.mixer``) turns ``u`` into rotor commands.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from protocols.types import F64Array


def _zeros3() -> F64Array:
    return np.zeros(3)


@dataclass
class Measurement:
    """What a controller may use. Frames: NED world, FRD body; SI units.

    ``ypr`` = [psi, theta, phi] (rad), ``ypr_rate`` its time derivative (rad/s), ``omega_frd``
    body rates (rad/s). ``p_ned``/``v_ned``: x, y come from the open-loop observer (never
    measured, as in the paper), z from the altitude estimate.
    """

    ypr: F64Array = field(default_factory=_zeros3)
    ypr_rate: F64Array = field(default_factory=_zeros3)
    omega_frd: F64Array = field(default_factory=_zeros3)
    p_ned: F64Array = field(default_factory=_zeros3)
    v_ned: F64Array = field(default_factory=_zeros3)


@dataclass
class Setpoint:
    """Raw setpoint before the reference filter: position (m, NED), yaw (rad) and optional
    velocity feedforward ``v_ned`` (m/s) and yaw rate (rad/s) = the time derivative of the
    position/yaw stream, used by the filter's exact derivatives. Zero when not known."""

    p_ned: F64Array = field(default_factory=_zeros3)
    yaw: float = 0.0
    v_ned: F64Array = field(default_factory=_zeros3)
    yaw_rate: float = 0.0
    attitude_ypr: F64Array | None = None
    """Attitude setpoint (SET_ATTITUDE_TARGET): when set, ``[psi_d, theta_d, phi_d]`` (rad) go
    straight to the attitude law (desired rates and accelerations zero), position/yaw above are
    ignored and ``thrust_n`` is used as u1."""
    thrust_n: float = 0.0
    """Total thrust u1 (N) of an attitude setpoint; unused without ``attitude_ypr``."""


class Controller(Protocol):
    """Contract of every controller. ``update`` is called once per control tick."""

    name: str

    def reset(self, t: float, meas: Measurement) -> None:
        """Start from rest at time ``t`` (s): filter states from ``meas``, estimates to zero."""
        ...

    def update(self, t: float, dt: float, meas: Measurement, sp: Setpoint) -> F64Array:
        """Return ``u = [u1, u2, u3, u4]`` for the interval [t, t + dt) (held constant)."""
        ...

    def telemetry(self) -> dict[str, F64Array | float]:
        """What the controller tracks and estimates, for logs: see each implementation."""
        ...
