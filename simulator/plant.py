"""The simulator's plant: a 6-DOF quadrotor rigid body, rotors, aerodynamics and ground contact.

Pure core: no sockets, clocks or files; time advances only through ``Plant.step(cmd, dt)``.

Equations (paper (1)-(4), unequal inertias ``J = diag(Ix, Iy, Iz)`` everywhere)::

    p_ned_dot   = v_ned
    m v_ned_dot = m g e3 + R_ned_frd @ (0, 0, -u1) + A_force_ned + D_ned            (3), (4)
    q_wxyz_dot  = 1/2 q (x) (0, omega_frd)                                           (1)
    J omega_dot = -omega x (J omega) + tau_rotors + A_moment_frd + disturbance_frd   (3), (4)
    w_i_dot     = (w_cmd_i - w_i) / time_constant      (w_i = w_cmd_i when time_constant == 0)

with rotor thrusts ``T_i = k_f w_i^2`` and ``[u1, tau_x, tau_y, tau_z] = allocation_matrix @ T``
(``protocols.layout``), air-relative velocity ``W = v_ned - wind_ned``, aerodynamic force
``A_i = -1/2 rho C_i |W| W_i`` (world axes) and moments ``A_j = 1/2 rho C_j |W|^2`` (body axes),
plus a constant disturbance moment (the paper's ``A_p, A_q, A_r``, scenario C: 0.02, 0.03, 0.04).

Rotor drag (not in the paper; ``RotorParams.drag_coefficient`` k_d, 0 in the paper preset): each
rotor's induced and blade-flapping drag, linear in the air-relative velocity in the rotor
plane, lumped over the four rotors (all in the body x-y plane, through the centre of mass)::

    D_frd = -k_d (w_1 + w_2 + w_3 + w_4) P R^T W,   P = I - e3 e3^T (FRD)
    D_ned = R D_frd = -k_d sum(w_i) (W - (r3 . W) r3),   r3 = R[:, 2] (body z in NED)

It has no moment (the rotor-plane velocity ``omega x r_i`` of each rotor is left out), and it
reaches the accelerometer: the specific force is ``R^T (a_ned - g e3)`` of the total force.

State vector (17,) float64: ``p_ned[0:3]`` m, ``v_ned[3:6]`` m/s, ``q_wxyz[6:10]`` (body FRD ->
world NED), ``omega_frd[10:13]`` rad/s, ``rotor_speed[13:17]`` rad/s.

Integration: fixed-step RK4, ``n = ceil(dt * physics_rate)`` equal substeps per control interval
with the commands held; the quaternion is renormalized after every substep. The rotor speeds'
ODE does not involve the body, so each substep integrates them first (the numbers RK4 of the
whole state gives them) and keeps the rotor wrench at each of the four stages; the body's RK4
then reads those. Without motor lag the speeds are the command, held over the step: one wrench
serves every stage. No substep costs more than a flying one (resting and crashed vehicles cost
less).

Kernels: ``step_kernel(buf, cmd, dt, armed, prm)`` integrates one whole control interval in one
call; ``step_batch`` does the same for N vehicles (``Buf`` (N, BUF_SIZE), ``P`` (N, PARAM_SIZE)).
``buf`` holds the state in ``buf[:17]``, then the outputs of the last step, the mode flags and
scratch space, so a step allocates nothing; ``pack_params`` and ``initial_buffer`` build them.
``Plant`` is the thin Python wrapper: one kernel call per ``step``.

Ground contact (a kinematic constraint applied per substep, deterministic):

- A resting vehicle (``on_ground``) keeps its position and attitude with zero velocity and body
  rates; only its rotor speeds evolve. It lifts off in the first substep whose net vertical force
  (weight, thrust, aero) points up, and is then integrated freely.
- A substep that ends at or below ``ground_z_ned_m`` is a touchdown: the vehicle is put on the
  ground plane with zero velocity and rates and its attitude kept (no sinking, bouncing or
  sliding). The step of a touchdown reports as its specific force the mean over the step,
  ``R^T (dv / dt - g e3)`` with ``dv`` its velocity change (``OUT_CONTACT_DV``), so an
  accelerometer reading held over the step integrates to the velocity the contact took: the
  touchdown's impulse is felt. Every other step (in the air, at rest on the ground) reports
  the specific force at its end, as before. If the vertical speed exceeds
  ``crash_speed_m_s`` or the tilt exceeds 60 deg it is a crash: the state freezes (rotors
  stopped) and every later step leaves it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from protocols.kinematics import (
    N_from_trig,
    R_ned_frd_e3_from_wxyz,
    R_ned_frd_from_wxyz,
    quat_wxyz_derivative_scalars,
    quat_wxyz_from_ypr,
    ypr_trig_from_wxyz,
)
from protocols.layout import allocation_matrix
from protocols.types import F64Array
from protocols.vehicle import GRAVITY_M_S2, VehicleParams

STATE_SIZE = 17
CRASH_TILT_RAD = math.radians(60.0)
"""A touchdown tilted more than this (angle between body z and world down) is a crash."""

# Packed parameter vector, one per vehicle (see ``pack_params``).
_P_MASS = 0
_P_G = 1
_P_INERTIA = 2  # 2, 3, 4: Ix, Iy, Iz
_P_KF = 5
_P_TAU_MOTOR = 6
_P_RHO = 7
_P_CF = 8  # 8, 9, 10
_P_CM = 11  # 11, 12, 13
_P_WIND = 14  # 14, 15, 16
_P_DIST = 17  # 17, 18, 19
_P_GROUND = 20
_P_GROUND_Z = 21
_P_CRASH_SPEED = 22
_P_COS_CRASH_TILT = 23
_P_B = 24  # 24..39: allocation matrix, row-major
_P_MAX_SPEED = 40
_P_MIN_SPEED = 41
_P_RATE = 42
_P_KD = 43  # rotor drag coefficient k_d, kg/rad
# Reciprocals, so that the derivative multiplies where it would divide:
_P_INV_MASS = 44  # 1 / mass, 1/kg
_P_INV_INERTIA = 45  # 45, 46, 47: 1 / Ix, 1 / Iy, 1 / Iz, 1/(kg m^2)
_P_INV_TAU_MOTOR = 48  # 1 / time_constant, 1/s; 0 without motor lag
PARAM_SIZE = 49

# Per-vehicle buffer: state, then the outputs of the last step, then the mode flags.
OUT = STATE_SIZE
OUT_THRUST = OUT + 0  # total rotor thrust, N
OUT_TORQUE = OUT + 1  # +1..+3: rotor torque FRD, N m
OUT_ACCEL_NED = OUT + 4  # +4..+6: total acceleration, m/s^2
OUT_SPECIFIC_FORCE = OUT + 7  # +7..+9: R^T (a - g e3), FRD, m/s^2
OUT_IMPACT_SPEED = OUT + 10  # vertical speed at the crash touchdown, m/s (down positive)
OUT_IMPACT_TILT = OUT + 11  # tilt at the crash touchdown, rad
MODE_ON_GROUND = OUT + 12  # 1.0 while resting on the ground
MODE_CRASHED = OUT + 13  # 1.0 once crashed
MODE_CRASH_CODE = OUT + 14  # CRASH_*
_SCRATCH = OUT + 15  # kernel scratch space (the rotor command etc.), so a step allocates nothing
# (_SCRATCH + 0..64: unused, kept so that the offsets after them stay put)
_S_WSTAGE = _SCRATCH + 65  # 4 x 4: the rotor speeds at the four RK4 stages (motor lag), rad/s
_S_WCMD = _S_WSTAGE + 36  # the held rotor-speed command, rad/s (+16..35: unused)
# More outputs of the last step (after the scratch space, so the offsets above stay put):
OUT_YPR = _S_WCMD + 4  # +0..+2: [psi, theta, phi], rad (``ypr_from_quat_wxyz`` of the state)
OUT_YPR_RATE = OUT_YPR + 3  # +0..+2: d/dt ypr = N(ypr) @ omega_frd, rad/s (paper (1))
# +0..+2: a step with a touchdown: its velocity change, NED m/s; 0 in any other step
OUT_CONTACT_DV = OUT_YPR_RATE + 3
BUF_SIZE = OUT_CONTACT_DV + 3
CRASH_NONE = 0
CRASH_SPEED = 1
CRASH_TILT = 2

_F64 = np.dtype(np.float64)

# Kernel return codes.
OK = 0
BAD_COMMAND = 1
BAD_DT = 2


@dataclass(frozen=True)
class PlantConfig:
    """Simulation settings that are not properties of the vehicle. SI units, NED/FRD frames."""

    physics_rate_hz: float = 1000.0  # RK4 substeps per second (upper bound on the step size)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # air velocity, NED, m/s
    # constant disturbance moment (A_p, A_q, A_r), FRD, N m; paper scenario C: 0.02, 0.03, 0.04
    disturbance_moment_frd_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ground: bool = True  # model a flat ground plane
    ground_z_ned_m: float = 0.0  # NED z of the ground plane, m (z > ground is below it)
    crash_speed_m_s: float = 2.0  # touchdown vertical speed above this is a crash, m/s

    def __post_init__(self) -> None:
        if not (_is_real(self.physics_rate_hz) and self.physics_rate_hz > 0.0):
            raise ValueError(
                f"physics_rate_hz must be positive and finite: {self.physics_rate_hz!r}"
            )
        for name in ("wind_ned_m_s", "disturbance_moment_frd_nm"):
            vec = getattr(self, name)
            if len(vec) != 3 or not all(_is_real(v) for v in vec):
                raise ValueError(f"{name} must be 3 finite numbers, got {vec!r}")
        if not _is_real(self.ground_z_ned_m):
            raise ValueError(f"ground_z_ned_m must be finite, got {self.ground_z_ned_m!r}")
        if not (_is_real(self.crash_speed_m_s) and self.crash_speed_m_s > 0.0):
            raise ValueError(
                f"crash_speed_m_s must be positive and finite: {self.crash_speed_m_s!r}"
            )


def _is_real(v: object) -> bool:
    return isinstance(v, int | float | np.floating | np.integer) and math.isfinite(float(v))


def pack_params(vehicle: VehicleParams, config: PlantConfig) -> F64Array:
    """(PARAM_SIZE,) float64 parameter vector of one vehicle for the kernels."""
    p = np.zeros(PARAM_SIZE)
    p[_P_MASS] = vehicle.mass
    p[_P_G] = GRAVITY_M_S2
    p[_P_INERTIA : _P_INERTIA + 3] = vehicle.inertia
    p[_P_KF] = vehicle.rotor.thrust_coefficient
    p[_P_TAU_MOTOR] = vehicle.rotor.time_constant
    p[_P_RHO] = vehicle.aero.air_density
    p[_P_CF : _P_CF + 3] = vehicle.aero.force_coefficients
    p[_P_CM : _P_CM + 3] = vehicle.aero.moment_coefficients
    p[_P_WIND : _P_WIND + 3] = config.wind_ned_m_s
    p[_P_DIST : _P_DIST + 3] = config.disturbance_moment_frd_nm
    p[_P_GROUND] = 1.0 if config.ground else 0.0
    p[_P_GROUND_Z] = config.ground_z_ned_m
    p[_P_CRASH_SPEED] = config.crash_speed_m_s
    p[_P_COS_CRASH_TILT] = math.cos(CRASH_TILT_RAD)
    p[_P_B : _P_B + 16] = allocation_matrix(vehicle).reshape(16)
    p[_P_MAX_SPEED] = vehicle.rotor.max_speed
    p[_P_MIN_SPEED] = vehicle.rotor.min_speed
    p[_P_RATE] = config.physics_rate_hz
    p[_P_KD] = vehicle.rotor.drag_coefficient
    p[_P_INV_MASS] = 1.0 / vehicle.mass
    p[_P_INV_INERTIA : _P_INV_INERTIA + 3] = 1.0 / np.asarray(vehicle.inertia, dtype=np.float64)
    tau_m = vehicle.rotor.time_constant
    p[_P_INV_TAU_MOTOR] = 1.0 / tau_m if tau_m > 0.0 else 0.0
    return p


def initial_buffer(
    vehicle: VehicleParams,
    config: PlantConfig,
    p_ned: object = (0.0, 0.0, 0.0),
    v_ned: object = (0.0, 0.0, 0.0),
    ypr: object = (0.0, 0.0, 0.0),
    omega_frd: object = (0.0, 0.0, 0.0),
    rotor_speed_rad_s: object = None,
) -> F64Array:
    """(BUF_SIZE,) kernel buffer of one vehicle: validated initial state, outputs and modes.

    With ``config.ground`` a vehicle starting within 1 nm of the ground plane rests on it (its
    velocity and rates are zeroed); one starting below it is an error.
    """
    tau_m = vehicle.rotor.time_constant
    if tau_m > 0.0 and 1.0 / config.physics_rate_hz > tau_m:
        raise ValueError(
            f"physics step 1/{config.physics_rate_hz:g} s exceeds the motor time constant "
            f"{tau_m:g} s; raise physics_rate_hz"
        )
    buf = np.zeros(BUF_SIZE)
    x = buf[:STATE_SIZE]
    x[0:3] = _vec("p_ned", p_ned, 3)
    x[3:6] = _vec("v_ned", v_ned, 3)
    x[6:10] = quat_wxyz_from_ypr(_vec("ypr", ypr, 3))
    x[10:13] = _vec("omega_frd", omega_frd, 3)
    if rotor_speed_rad_s is not None:
        w = _vec("rotor_speed_rad_s", rotor_speed_rad_s, 4)
        if np.any(w < 0.0):
            raise ValueError(f"rotor speeds must be >= 0, got {rotor_speed_rad_s!r}")
        x[13:17] = w
    if config.ground:
        gz = config.ground_z_ned_m
        if x[2] > gz + 1e-9:
            raise ValueError(f"initial p_ned z = {x[2]} m is below the ground at {gz} m")
        if x[2] >= gz - 1e-9:
            x[2] = gz
            x[3:6] = 0.0
            x[10:13] = 0.0
            buf[MODE_ON_GROUND] = 1.0
    refresh_outputs(buf, pack_params(vehicle, config))
    return buf


def _vec(name: str, value: object, n: int) -> F64Array:
    a = np.array(value, dtype=np.float64).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {value!r}")
    return a


# --------------------------------------------------------------------------------------------
# Kernels. One call integrates a whole control interval; nothing here touches Python objects.
# --------------------------------------------------------------------------------------------


Body = tuple[float, float, float, float, float, float, float, float, float, float, float, float,
             float]
"""The body's part of the state as 13 scalars: p_ned, v_ned, q_wxyz, omega_frd."""
Wrench = tuple[float, float, float, float, float]
"""A rotor wrench: ``[u1, tau_frd] = B @ (k_f w_i^2)`` (N, N m), then ``sum |w_i|`` (rad/s,
rotor drag's)."""


class _Consts(NamedTuple):
    """The body derivative's constants of one vehicle, read from ``prm`` once per step: the
    kernels keep them in registers (read from the array, each would be loaded again after every
    write to the buffer, which the compiler cannot tell apart from ``prm``)."""

    g: float  # m/s^2
    inv_mass: float  # 1/kg
    kd: float  # rotor drag coefficient, kg/rad
    wind_n: float  # wind, NED, m/s
    wind_e: float
    wind_d: float
    hcf_n: float  # 1/2 rho C_i of the aerodynamic force (world axes), kg/m
    hcf_e: float
    hcf_d: float
    hcm_x: float  # 1/2 rho C_j of the aerodynamic moment (body axes), kg
    hcm_y: float
    hcm_z: float
    dist_x: float  # disturbance moment, FRD, N m
    dist_y: float
    dist_z: float
    iyz: float  # Iy - Iz, kg m^2
    izx: float  # Iz - Ix
    ixy: float  # Ix - Iy
    inv_ix: float  # 1 / Ix, 1/(kg m^2)
    inv_iy: float
    inv_iz: float


@njit(cache=True, inline="always", error_model="numpy")
def _consts(prm: F64Array) -> _Consts:
    """``_Consts`` of the packed parameters ``prm``."""
    half_rho = 0.5 * prm[_P_RHO]
    ix, iy, iz = prm[_P_INERTIA], prm[_P_INERTIA + 1], prm[_P_INERTIA + 2]
    return _Consts(prm[_P_G], prm[_P_INV_MASS], prm[_P_KD],
                   prm[_P_WIND], prm[_P_WIND + 1], prm[_P_WIND + 2],
                   half_rho * prm[_P_CF], half_rho * prm[_P_CF + 1], half_rho * prm[_P_CF + 2],
                   half_rho * prm[_P_CM], half_rho * prm[_P_CM + 1], half_rho * prm[_P_CM + 2],
                   prm[_P_DIST], prm[_P_DIST + 1], prm[_P_DIST + 2],
                   iy - iz, iz - ix, ix - iy,
                   prm[_P_INV_INERTIA], prm[_P_INV_INERTIA + 1], prm[_P_INV_INERTIA + 2])


@njit(cache=True, inline="always", error_model="numpy")
def _rotor_wrench(buf: F64Array, so: int, prm: F64Array) -> Wrench:
    """The wrench of the rotor speeds ``buf[so:so + 4]``: rotor thrusts ``T_i = k_f w_i^2 ->
    [u1, tau_x, tau_y, tau_z] = B @ T`` (protocols.layout), summed rotor by rotor, then
    ``sum |w_i|``."""
    kf = prm[_P_KF]
    u1 = tx = ty = tz = 0.0
    for i in range(4):
        t_i = kf * buf[so + i] * buf[so + i]
        u1 += prm[_P_B + i] * t_i
        tx += prm[_P_B + 4 + i] * t_i
        ty += prm[_P_B + 8 + i] * t_i
        tz += prm[_P_B + 12 + i] * t_i
    return (u1, tx, ty, tz,
            abs(buf[so]) + abs(buf[so + 1]) + abs(buf[so + 2]) + abs(buf[so + 3]))


@njit(cache=True, inline="always", error_model="numpy")
def _rotor_rk4(buf: F64Array, h: float, prm: F64Array) -> tuple[Wrench, Wrench, Wrench, Wrench]:
    """One classical RK4 substep of ``h`` s of the rotor speeds ``buf[13:17]`` (first-order lag
    toward the held command ``buf[_S_WCMD:]``) in place; returns the wrench at each of its four
    stages. The rotors' ODE does not involve the body, so these are the numbers RK4 of the
    whole state gives them."""
    inv_tau = prm[_P_INV_TAU_MOTOR]
    for i in range(4):
        w = buf[13 + i]
        c = buf[_S_WCMD + i]
        k1 = (c - w) * inv_tau
        w2 = w + 0.5 * h * k1
        k2 = (c - w2) * inv_tau
        w3 = w + 0.5 * h * k2
        k3 = (c - w3) * inv_tau
        w4 = w + h * k3
        k4 = (c - w4) * inv_tau
        buf[_S_WSTAGE + i] = w
        buf[_S_WSTAGE + 4 + i] = w2
        buf[_S_WSTAGE + 8 + i] = w3
        buf[_S_WSTAGE + 12 + i] = w4
        buf[13 + i] = w + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return (_rotor_wrench(buf, _S_WSTAGE, prm), _rotor_wrench(buf, _S_WSTAGE + 4, prm),
            _rotor_wrench(buf, _S_WSTAGE + 8, prm), _rotor_wrench(buf, _S_WSTAGE + 12, prm))


@njit(cache=True, inline="always", error_model="numpy")
def _body_of(buf: F64Array) -> Body:
    """The body's state ``buf[:13]`` as scalars."""
    return (buf[0], buf[1], buf[2], buf[3], buf[4], buf[5], buf[6], buf[7], buf[8], buf[9],
            buf[10], buf[11], buf[12])


@njit(cache=True, inline="always", error_model="numpy")
def _put_body(buf: F64Array, x: Body) -> None:
    """``buf[:13] = x``."""
    (buf[0], buf[1], buf[2], buf[3], buf[4], buf[5], buf[6], buf[7], buf[8], buf[9], buf[10],
     buf[11], buf[12]) = x


@njit(cache=True, inline="always", error_model="numpy")
def _axpy(x: Body, a: float, k: Body) -> Body:
    """``x + a k``, entry by entry."""
    return (x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3],
            x[4] + a * k[4], x[5] + a * k[5], x[6] + a * k[6], x[7] + a * k[7],
            x[8] + a * k[8], x[9] + a * k[9], x[10] + a * k[10], x[11] + a * k[11],
            x[12] + a * k[12])


@njit(cache=True, inline="always", error_model="numpy")
def _rk4_slope(k1: Body, k2: Body, k3: Body, k4: Body) -> Body:
    """``k1 + 2 k2 + 2 k3 + k4``, entry by entry (RK4's weighted slope, times 6)."""
    return (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0], k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1],
            k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2], k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3],
            k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4], k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5],
            k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6], k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7],
            k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8], k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9],
            k1[10] + 2.0 * k2[10] + 2.0 * k3[10] + k4[10],
            k1[11] + 2.0 * k2[11] + 2.0 * k3[11] + k4[11],
            k1[12] + 2.0 * k2[12] + 2.0 * k3[12] + k4[12])


@njit(cache=True, inline="always", error_model="numpy")
def _body_derivative(x: Body, wr: Wrench, c: _Consts) -> Body:
    """The body's ``dx = f(x)`` of its state ``x`` (p_ned, v_ned, q_wxyz, omega_frd) and the
    rotor wrench ``wr``. Scalars in, scalars out: the RK4 stages stay in registers (a stage in
    an array is 13 stores and 26 loads, and this runs nine times per step)."""
    # Thrust direction: third column of R for the normalized quaternion (RK4 stages are slightly
    # off the unit sphere). Off the diagonal's constant 1, every entry of R is quadratic in q,
    # so R(q/|q|)[:, 2] = (R(q)[:, 2] - e3) / |q|^2 + e3 (no normalized copy needed).
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    R02, R12, R22 = R_ned_frd_e3_from_wxyz(qw, qx, qy, qz)
    inv_n2 = 1.0 / (qw ** 2 + qx ** 2 + qy ** 2 + qz ** 2)
    r02 = R02 * inv_n2
    r12 = R12 * inv_n2
    r22 = (R22 - 1.0) * inv_n2 + 1.0
    u1, tx, ty, tz, w_sum = wr

    # Aerodynamics from the air-relative velocity W = v - wind.
    vx, vy, vz = x[3], x[4], x[5]
    wx = vx - c.wind_n
    wy = vy - c.wind_e
    wz = vz - c.wind_d
    w2 = wx * wx + wy * wy + wz * wz
    wn = math.sqrt(w2)

    # (2), (3), (4): thrust along -z body, i.e. -u1 R[:, 2] in NED.
    inv_m = c.inv_mass
    ax = (-r02 * u1 - c.hcf_n * wn * wx) * inv_m
    ay = (-r12 * u1 - c.hcf_e * wn * wy) * inv_m
    az = c.g + (-r22 * u1 - c.hcf_d * wn * wz) * inv_m
    if c.kd > 0.0:
        # Rotor drag: -k_d sum(w_i) times W's part in the rotor plane (W - (r3 . W) r3).
        cd = c.kd * w_sum * inv_m
        w3 = r02 * wx + r12 * wy + r22 * wz
        ax -= cd * (wx - w3 * r02)
        ay -= cd * (wy - w3 * r12)
        az -= cd * (wz - w3 * r22)

    # (1) in quaternion form.
    p, q, r = x[10], x[11], x[12]
    dqw, dqx, dqy, dqz = quat_wxyz_derivative_scalars(qw, qx, qy, qz, p, q, r)

    # (3): J omega_dot = -omega x (J omega) + tau, written out for diagonal J.
    ap = c.hcm_x * w2 + c.dist_x
    aq = c.hcm_y * w2 + c.dist_y
    ar = c.hcm_z * w2 + c.dist_z
    return (vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz,
            (c.iyz * q * r + tx + ap) * c.inv_ix,
            (c.izx * r * p + ty + aq) * c.inv_iy,
            (c.ixy * p * q + tz + ar) * c.inv_iz)


@njit(cache=True, inline="always", error_model="numpy")
def _body_rk4(x: Body, k1: Body, h: float, w2: Wrench, w3: Wrench, w4: Wrench,
              c: _Consts) -> Body:
    """One classical RK4 step of ``h`` s of the body's state ``x`` with ``k1 = f(x)`` given,
    stages 2..4 driven by the rotor wrenches ``w2``..``w4``; the quaternion renormalized."""
    a = 0.5 * h
    k2 = _body_derivative(_axpy(x, a, k1), w2, c)
    k3 = _body_derivative(_axpy(x, a, k2), w3, c)
    k4 = _body_derivative(_axpy(x, h, k3), w4, c)
    y = _axpy(x, h / 6.0, _rk4_slope(k1, k2, k3, k4))
    qn = math.sqrt(y[6] ** 2 + y[7] ** 2 + y[8] ** 2 + y[9] ** 2)
    return (y[0], y[1], y[2], y[3], y[4], y[5], y[6] / qn, y[7] / qn, y[8] / qn, y[9] / qn,
            y[10], y[11], y[12])


@njit(cache=True, inline="always", error_model="numpy")
def _outputs(buf: F64Array, prm: F64Array, c: _Consts) -> None:
    """Fill the output slots of ``buf`` at its current state (rotor command in
    ``buf[_S_WCMD:]``). Scalars and offsets into the buffer only (no views of it, no matrix
    in an array: a view costs a reference count update)."""
    wr = _rotor_wrench(buf, 13, prm)
    k = _body_derivative(_body_of(buf), wr, c)  # (only its acceleration is kept)
    buf[OUT_THRUST] = wr[0]
    buf[OUT_TORQUE], buf[OUT_TORQUE + 1], buf[OUT_TORQUE + 2] = wr[1], wr[2], wr[3]
    held = buf[MODE_ON_GROUND] != 0.0 or buf[MODE_CRASHED] != 0.0
    if held:
        buf[OUT_ACCEL_NED], buf[OUT_ACCEL_NED + 1], buf[OUT_ACCEL_NED + 2] = 0.0, 0.0, 0.0
    else:
        buf[OUT_ACCEL_NED], buf[OUT_ACCEL_NED + 1], buf[OUT_ACCEL_NED + 2] = k[3], k[4], k[5]
    _put_specific_force(buf, buf[OUT_ACCEL_NED], buf[OUT_ACCEL_NED + 1],
                        buf[OUT_ACCEL_NED + 2] - prm[_P_G])
    # Euler angles and their rates for the autopilot's ideal measurement (paper (1)), N's trig
    # from the quaternion (``ypr_trig_from_wxyz``).
    psi, theta, phi, cth, sth, cph, sph = ypr_trig_from_wxyz(buf[6], buf[7], buf[8], buf[9])
    buf[OUT_YPR] = psi
    buf[OUT_YPR + 1] = theta
    buf[OUT_YPR + 2] = phi
    n00, n01, n02, n10, n11, n12, n20, n21, n22 = N_from_trig(cth, sth / cth, cph, sph)
    p, q, r = buf[10], buf[11], buf[12]
    buf[OUT_YPR_RATE] = n00 * p + n01 * q + n02 * r
    buf[OUT_YPR_RATE + 1] = n10 * p + n11 * q + n12 * r
    buf[OUT_YPR_RATE + 2] = n20 * p + n21 * q + n22 * r


@njit(cache=True, inline="always", error_model="numpy")
def _put_specific_force(buf: F64Array, fx: float, fy: float, fz: float) -> None:
    """``buf[OUT_SPECIFIC_FORCE:] = R^T f`` (FRD) of ``f = (fx, fy, fz)`` (NED, m/s^2), ``R`` of
    the state's attitude."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R_ned_frd_from_wxyz(buf[6], buf[7], buf[8],
                                                                      buf[9])
    buf[OUT_SPECIFIC_FORCE] = r00 * fx + r10 * fy + r20 * fz
    buf[OUT_SPECIFIC_FORCE + 1] = r01 * fx + r11 * fy + r21 * fz
    buf[OUT_SPECIFIC_FORCE + 2] = r02 * fx + r12 * fy + r22 * fz


@njit(cache=True, inline="always", error_model="numpy")
def _speed_command(cmd: F64Array, armed: bool, prm: F64Array, buf: F64Array) -> None:
    """Commanded rotor speeds, rad/s, into ``buf[_S_WCMD:]``: exactly
    ``protocols.layout.rotor_speed_from_command`` (``clip(cmd * max_speed, min_speed,
    max_speed)``, a test pins the equality), 0 disarmed."""
    mx = prm[_P_MAX_SPEED]
    mn = prm[_P_MIN_SPEED]
    for i in range(4):
        buf[_S_WCMD + i] = min(max(cmd[i] * mx, mn), mx) if armed else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def _integrate(buf: F64Array, n_sub: int, h: float, prm: F64Array) -> None:
    """Advance one vehicle by ``n_sub`` RK4 substeps of ``h`` s with the rotor command
    (``buf[_S_WCMD:]``) held: per substep the rotor speeds' RK4 (their ODE does not involve the
    body) with its stages' wrenches, then the body's RK4 driven by them. Without motor lag the
    speeds are the command, held over the step, and one wrench serves every stage."""
    ground = prm[_P_GROUND] != 0.0
    gz = prm[_P_GROUND_Z]
    lag = prm[_P_INV_TAU_MOTOR] > 0.0
    c = _consts(prm)
    if not lag and buf[MODE_CRASHED] == 0.0:
        for i in range(4):
            buf[13 + i] = buf[_S_WCMD + i]  # the rotors follow the command at once
    w1 = w2 = w3 = w4 = _rotor_wrench(buf, 13, prm)
    for j in range(3):
        buf[OUT_CONTACT_DV + j] = buf[3 + j]  # (the step's initial velocity until its end)
    contact = False
    for _ in range(n_sub):
        if buf[MODE_CRASHED] != 0.0:
            break
        if lag:
            w1, w2, w3, w4 = _rotor_rk4(buf, h, prm)
        x = _body_of(buf)
        k1 = _body_derivative(x, w1, c)
        if buf[MODE_ON_GROUND] != 0.0:
            if k1[5] < 0.0:
                buf[MODE_ON_GROUND] = 0.0  # net force points up: lift off in this substep
            else:
                continue  # resting: the ground holds the body; only the rotor speeds evolve
        _put_body(buf, _body_rk4(x, k1, h, w2, w3, w4, c))
        # Touchdown: the substep ended on or below the ground plane (moving down onto it).
        if ground and (buf[2] > gz or (buf[2] == gz and buf[5] >= 0.0)):
            vz = buf[5]
            cos_tilt = 1.0 - 2.0 * (buf[7] * buf[7] + buf[8] * buf[8])  # R[2, 2]
            buf[2] = gz
            contact = True
            for j in range(3):
                buf[3 + j] = 0.0
                buf[10 + j] = 0.0
            buf[MODE_ON_GROUND] = 1.0
            code = CRASH_NONE
            if vz > prm[_P_CRASH_SPEED]:
                code = CRASH_SPEED
            elif cos_tilt < prm[_P_COS_CRASH_TILT]:
                code = CRASH_TILT
            if code != CRASH_NONE:
                buf[MODE_CRASHED] = 1.0
                buf[MODE_CRASH_CODE] = code
                buf[OUT_IMPACT_SPEED] = vz
                buf[OUT_IMPACT_TILT] = math.acos(min(1.0, max(-1.0, cos_tilt)))
                for i in range(4):
                    buf[13 + i] = 0.0  # a crashed vehicle's rotors stop
    _outputs(buf, prm, c)
    if contact:
        # The step's specific force as its mean, R^T (dv / dt - g e3), R at its end.
        for j in range(3):
            buf[OUT_CONTACT_DV + j] = buf[3 + j] - buf[OUT_CONTACT_DV + j]
        dt_s = n_sub * h
        _put_specific_force(buf, buf[OUT_CONTACT_DV] / dt_s, buf[OUT_CONTACT_DV + 1] / dt_s,
                            buf[OUT_CONTACT_DV + 2] / dt_s - prm[_P_G])
    else:
        for j in range(3):
            buf[OUT_CONTACT_DV + j] = 0.0


@njit(cache=True, error_model="numpy")
def _substeps(dt_s: float, rate_hz: float) -> int:
    # A relative slack of 1e-9 keeps 0.002 s * 1000 Hz at 2 substeps despite rounding.
    return max(1, math.ceil(dt_s * rate_hz * (1.0 - 1e-9)))


@njit(cache=True, error_model="numpy")
def step_kernel(buf: F64Array, cmd: F64Array, dt_s: float, armed: bool, prm: F64Array) -> int:
    """One control interval of one vehicle, in place: ``ceil(dt * rate)`` equal RK4 substeps.

    ``buf`` (BUF_SIZE,) from ``initial_buffer``, ``cmd`` (4,) normalized rotor commands,
    ``prm`` from ``pack_params``. Returns OK, or BAD_COMMAND / BAD_DT with ``buf`` unchanged.
    """
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        return BAD_DT
    for i in range(4):
        if not math.isfinite(cmd[i]):
            return BAD_COMMAND
    _speed_command(cmd, armed, prm, buf)
    n = _substeps(dt_s, prm[_P_RATE])
    _integrate(buf, n, dt_s / n, prm)
    return OK


@njit(cache=True, error_model="numpy")
def step_batch(Buf: F64Array, Cmd: F64Array, dt_s: float, armed: F64Array, P: F64Array) -> int:
    """N vehicles, one control interval, in place: ``Buf`` (N, BUF_SIZE), ``Cmd`` (N, 4),
    ``armed`` (N,) (nonzero = armed), ``P`` (N, PARAM_SIZE); vehicles may differ in parameters
    but share ``dt_s``. Returns OK, or BAD_DT / BAD_COMMAND with nothing changed."""
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        return BAD_DT
    for k in range(Cmd.shape[0]):
        for i in range(4):
            if not math.isfinite(Cmd[k, i]):
                return BAD_COMMAND
    for k in range(Buf.shape[0]):
        buf = Buf[k]
        _speed_command(Cmd[k], armed[k] != 0.0, P[k], buf)
        n = _substeps(dt_s, P[k, _P_RATE])
        _integrate(buf, n, dt_s / n, P[k])
    return OK


@njit(cache=True, error_model="numpy")
def refresh_outputs(buf: F64Array, prm: F64Array) -> None:
    """Fill the output slots of ``buf`` at its state without integrating (rotors as they are)."""
    for i in range(4):
        buf[_S_WCMD + i] = buf[13 + i]
    _outputs(buf, prm, _consts(prm))


# --------------------------------------------------------------------------------------------
# Python wrapper
# --------------------------------------------------------------------------------------------


class Plant:
    """One simulated quadrotor. ``step`` advances it by one control interval (one kernel call).

    All properties return copies. Frames: NED world, FRD body; SI units.

    For a per-tick loop that must not allocate, ``p_ned_view``, ``v_ned_view``, ``ypr_view``,
    ``ypr_rate_view`` and ``omega_frd_view`` are read-only views of the kernel buffer: the same
    numbers as the properties, updated in place by every ``step`` (copy them to keep a value).
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        config: PlantConfig = PlantConfig(),  # noqa: B008 (frozen, immutable default)
        *,
        p_ned: object = (0.0, 0.0, 0.0),
        v_ned: object = (0.0, 0.0, 0.0),
        ypr: object = (0.0, 0.0, 0.0),
        omega_frd: object = (0.0, 0.0, 0.0),
        rotor_speed_rad_s: object = None,
    ) -> None:
        self.vehicle = vehicle
        self.config = config
        self._prm = pack_params(vehicle, config)
        self._buf = initial_buffer(vehicle, config, p_ned, v_ned, ypr, omega_frd, rotor_speed_rad_s)
        self._x = self._buf[:STATE_SIZE]
        self.t_s = 0.0
        ro = self._buf.view()
        ro.flags.writeable = False
        self.p_ned_view: F64Array = ro[0:3]
        self.v_ned_view: F64Array = ro[3:6]
        self.omega_frd_view: F64Array = ro[10:13]
        self.ypr_view: F64Array = ro[OUT_YPR : OUT_YPR + 3]
        self.ypr_rate_view: F64Array = ro[OUT_YPR_RATE : OUT_YPR_RATE + 3]

    def step(self, rotor_cmd: object, dt_s: float, armed: bool = True) -> None:
        """Advance by ``dt_s`` seconds in ``ceil(dt_s * physics_rate)`` equal RK4 substeps.

        ``rotor_cmd``: 4 normalized commands (protocols.layout motor order), mapped to rotor
        speed as ``protocols.layout.rotor_speed_from_command`` does (clipped to the speed
        limits); speed command 0 when not ``armed``. Raises ``ValueError`` and changes nothing
        on a non-finite command or a non-positive or non-finite ``dt_s``.
        """
        cmd = rotor_cmd
        if type(cmd) is not np.ndarray or cmd.dtype is not _F64:  # (the common case is cheap)
            cmd = np.asarray(rotor_cmd, dtype=np.float64)
        if cmd.shape != (4,):
            raise ValueError(f"rotor_cmd must have 4 entries, got shape {cmd.shape}")
        if type(dt_s) is not float:
            if not isinstance(dt_s, int | float):
                raise ValueError(f"dt_s must be a number, got {dt_s!r}")
            dt_s = float(dt_s)
        code = step_kernel(self._buf, cmd, dt_s, armed is True or bool(armed), self._prm)
        if code != OK:
            what = (
                "dt_s must be positive and finite" if code == BAD_DT else "rotor_cmd must be finite"
            )
            raise ValueError(f"{what}, got rotor_cmd={rotor_cmd!r}, dt_s={dt_s!r}")
        self.t_s += dt_s

    def kernel_arrays(self) -> tuple[F64Array, F64Array]:
        """(buffer, parameters) of ``step_kernel``, for a caller that fuses the step into its
        own kernel (simulator.core). Advancing through them skips ``t_s``: add ``dt`` to it."""
        return self._buf, self._prm

    # --- state -----------------------------------------------------------------------------
    @property
    def state(self) -> F64Array:
        """(17,) copy: p_ned, v_ned, q_wxyz, omega_frd, rotor_speed."""
        return self._x.copy()

    @property
    def p_ned(self) -> F64Array:
        return self._x[0:3].copy()

    @property
    def v_ned(self) -> F64Array:
        return self._x[3:6].copy()

    @property
    def q_wxyz(self) -> F64Array:
        """Attitude, body FRD -> world NED, unit quaternion (w, x, y, z)."""
        return self._x[6:10].copy()

    @property
    def omega_frd(self) -> F64Array:
        return self._x[10:13].copy()

    @property
    def rotor_speed_rad_s(self) -> F64Array:
        return self._x[13:17].copy()

    @property
    def ypr(self) -> F64Array:
        """[psi, theta, phi], rad (``ypr_from_quat_wxyz`` of the state, kept by the kernel)."""
        return self._buf[OUT_YPR : OUT_YPR + 3].copy()

    @property
    def ypr_rate(self) -> F64Array:
        """Time derivative of ``ypr``, rad/s: ``N(ypr) @ omega_frd`` (paper (1))."""
        return self._buf[OUT_YPR_RATE : OUT_YPR_RATE + 3].copy()

    # --- outputs of the last step ------------------------------------------------------------
    @property
    def accel_ned(self) -> F64Array:
        """Total acceleration at the end of the last step, m/s^2 (zero while on the ground)."""
        return self._buf[OUT_ACCEL_NED : OUT_ACCEL_NED + 3].copy()

    @property
    def specific_force_frd(self) -> F64Array:
        """Ideal accelerometer reading, FRD, m/s^2: ``R^T (a_ned - g e3)``."""
        return self._buf[OUT_SPECIFIC_FORCE : OUT_SPECIFIC_FORCE + 3].copy()

    @property
    def thrust_n(self) -> float:
        """Total rotor thrust at the end of the last step, N."""
        return float(self._buf[OUT_THRUST])

    @property
    def torque_frd_nm(self) -> F64Array:
        """Rotor torque (tau_x, tau_y, tau_z) at the end of the last step, FRD, N m."""
        return self._buf[OUT_TORQUE : OUT_TORQUE + 3].copy()

    @property
    def on_ground(self) -> bool:
        return bool(self._buf[MODE_ON_GROUND] != 0.0)

    @property
    def crashed(self) -> bool:
        return self._buf.item(MODE_CRASHED) != 0.0

    @property
    def crash_reason(self) -> str:
        """Why the vehicle crashed; empty unless ``crashed``."""
        code = int(self._buf[MODE_CRASH_CODE])
        if code == CRASH_SPEED:
            return (
                f"hard landing: touchdown at {self._buf[OUT_IMPACT_SPEED]:.2f} m/s vertical "
                f"speed > {self.config.crash_speed_m_s:g} m/s"
            )
        if code == CRASH_TILT:
            return (
                f"tipped over: touchdown at {math.degrees(self._buf[OUT_IMPACT_TILT]):.1f} deg "
                f"tilt > {math.degrees(CRASH_TILT_RAD):.0f} deg"
            )
        return ""
