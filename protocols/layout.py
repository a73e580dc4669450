"""Motor layout: the one geometry that the autopilot's mixer and the simulator's plant share.

Motor order follows PX4's airframe reference, so actuator channel ``i`` means the same motor here
as on PX4 (0-based here, 1-based in PX4's pictures):

- ``plus`` (PX4 "Quadrotor +"): 1 right, 2 left, 3 front, 4 rear; 1 and 2 spin CCW seen from above.
- ``x`` (PX4 "Quadrotor x"): 1 front-right, 2 rear-left, 3 front-left, 4 rear-right; 1 and 2 CCW.

``spin = +1`` marks a rotor turning counter-clockwise seen from above: its reaction torque on the
body is about +z (down) in FRD, i.e. it yaws the nose to the right.

The wrench is ``[u1, tau_x, tau_y, tau_z]``: total thrust (N, along -z body) and body torque
(N m, FRD). In the paper's notation ``u2 = tau_x / d``, ``u3 = tau_y / d``, ``u4 = tau_z``.
"""

from __future__ import annotations

import math

import numpy as np

from protocols.types import F64Array
from protocols.vehicle import VehicleParams

# (angle of the arm from body +x towards +y in degrees, spin)
_LAYOUT_ARMS: dict[str, tuple[tuple[float, int], ...]] = {
    "plus": ((90.0, 1), (-90.0, 1), (0.0, -1), (180.0, -1)),
    "x": ((45.0, 1), (-135.0, 1), (-45.0, -1), (135.0, -1)),
}


def rotor_positions_frd(layout: str, arm_length_m: float) -> F64Array:
    """(4, 3) rotor hub positions in body FRD, metres (hubs in the plane z = 0)."""
    arms = _LAYOUT_ARMS[layout]
    pos = np.zeros((4, 3))
    for i, (deg, _) in enumerate(arms):
        a = math.radians(deg)
        pos[i, 0] = arm_length_m * math.cos(a)
        pos[i, 1] = arm_length_m * math.sin(a)
    return pos


def rotor_spins(layout: str) -> F64Array:
    """(4,) +1 for CCW-from-above rotors (reaction torque +z FRD), -1 for CW."""
    return np.array([float(s) for _, s in _LAYOUT_ARMS[layout]])


def paper_input_matrix(vehicle: VehicleParams) -> F64Array:
    """(4, 4) matrix B_u with ``[u1, u2, u3, u4] = B_u @ rotor_thrusts_n`` (paper inputs).

    ``u2 = tau_x / d`` and ``u3 = tau_y / d`` do not depend on the arm length ``d``, so the mixer
    that inverts this matrix needs no ``d``: the controller's ``D^-1`` holds the model's ``d`` and
    the plant's geometry the true one, exactly as in the paper's (4) and (9).
    """
    pos = rotor_positions_frd(vehicle.layout, 1.0)
    spins = rotor_spins(vehicle.layout)
    B = np.empty((4, 4))
    B[0, :] = 1.0
    B[1, :] = -pos[:, 1]
    B[2, :] = pos[:, 0]
    B[3, :] = spins * vehicle.rotor.torque_per_thrust_m
    return B


def allocation_matrix(vehicle: VehicleParams) -> F64Array:
    """(4, 4) matrix B with ``[u1, tau_x, tau_y, tau_z] = B @ rotor_thrusts_n``.

    Thrust ``T_i`` acts along -z body at ``r_i``; torque ``r_i x (0, 0, -T_i)`` gives
    ``tau_x = -y_i T_i``, ``tau_y = x_i T_i``; the reaction torque is ``spin_i (k_m/k_f) T_i``.
    """
    D = np.diag([1.0, vehicle.arm_length, vehicle.arm_length, 1.0])
    return D @ paper_input_matrix(vehicle)


def rotor_command_from_speed(speed_rad_s: F64Array, vehicle: VehicleParams) -> F64Array:
    """Normalized actuator command in [0, 1] for a rotor speed: ``cmd = omega / omega_max``."""
    return np.asarray(speed_rad_s, dtype=np.float64) / vehicle.rotor.max_speed


def rotor_speed_from_command(cmd: F64Array, vehicle: VehicleParams) -> F64Array:
    """Rotor speed commanded by a normalized actuator command, clipped to the speed limits.

    This is the actuator contract of ``HIL_ACTUATOR_CONTROLS.controls[0..3]`` while armed
    (PX4's gz motor model likewise maps the command linearly to rotor speed).
    """
    r = vehicle.rotor
    return np.clip(np.asarray(cmd, dtype=np.float64) * r.max_speed, r.min_speed, r.max_speed)
