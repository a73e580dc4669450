"""MANUAL_CONTROL sticks as position mode reads them (PX4's POSCTL). Pure.

The wire (MAVLink MANUAL_CONTROL, int16 axes): x forward (+1000) / back, y right / left, r yaw
right / left, each in [-1000, 1000]; z in [-1000, 1000] read as thrust-like, as PX4 and the
tools that drive it send it (QGroundControl, MAVSDK ``ManualControl`` with z in [0, 1] times
1000): 500 centred, 1000 full climb, 0 (and below) full descent. INT16_MAX (32767) marks an
axis as not sent: it reads centred. Anything else out of range (or not a finite number, from
an in-process caller) refuses the whole message: the previous sticks stay.

``sticks_from_manual_control`` gives the normalized sticks (forward, right, up, yaw right),
each in [-1, 1]; ``autopilot.frame``'s position-mode kernel (``posctl_setpoint``) scales them
by MPC_VEL_MANUAL, MPC_Z_VEL_MAX_UP / _DN and MPC_MAN_Y_MAX into the velocity the hold point
moves with. Armed on the ground in position mode, an up stick above ``TAKEOFF_STICK_UP`` takes
off (``autopilot.state_machine`` rule 6c).
"""

from __future__ import annotations

import math

STICK_MAX = 1000
AXIS_UNUSED = 32767  # INT16_MAX: the axis is not sent
Z_CENTRE = 500
TAKEOFF_STICK_UP = 0.3
"""Up stick (normalized, [-1, 1]) above which position mode takes off from the ground: 65 %
throttle, as PX4's FlightTaskManualAltitude::_checkTakeoff (stick z < -0.3 in its NED sign)."""


def _axis(v: float) -> float | None:
    if v == AXIS_UNUSED:
        return 0.0
    if not (isinstance(v, int | float) and math.isfinite(v) and -STICK_MAX <= v <= STICK_MAX):
        return None
    return float(v)


def sticks_from_manual_control(x: float, y: float, z: float,
                               r: float) -> tuple[float, float, float, float] | None:
    """(forward, right, up, yaw right) in [-1, 1] from MANUAL_CONTROL's x, y, z, r; None when
    one axis is out of [-1000, 1000] (and not AXIS_UNUSED) or not finite."""
    ax = [_axis(v) for v in (x, y, z, r)]
    fx, fy, fz, fr = ax
    if fx is None or fy is None or fz is None or fr is None:
        return None
    up = 0.0 if z == AXIS_UNUSED else max(-1.0, (fz - Z_CENTRE) / (STICK_MAX - Z_CENTRE))
    return fx / STICK_MAX, fy / STICK_MAX, up, fr / STICK_MAX
