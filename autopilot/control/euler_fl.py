"""The seed paper's controller: feedback linearization of the Euler angles and the altitude
(section III.A) with the optional adaptive estimator of the wind moments (section III.B).

Per tick (``update``), one numba kernel does, in the paper's notation (NED, ``x1 = ypr``):

1. Reference: the filter ``H_f`` (``autopilot.control.reference``) on ``x_d, y_d, z_d, psi_d``
   gives each filtered value and its derivatives up to the 4th, in closed form.
2. Desired angles (paper-notes item 8) as pure functions of the filtered reference: with
   ``a_d = (x_d'', y_d'', z_d'')``, ``f = g e3 - a_d``, ``u1_d = m |f|``, ``a = f_x/|f|``,
   ``b = f_y/|f|``::

       phi_d   = asin(a sin psi_d - b cos psi_d)
       theta_d = asin((a cos psi_d + b sin psi_d) / cos phi_d)

   (``R(psi_d, theta_d, phi_d) e3 = f/|f|``). Their first and second time derivatives are exact:
   the functions are evaluated on second-order Taylor jets ``(value, d/dt, d2/dt2)`` of ``a_d``
   (needs the filter's 3rd and 4th derivatives) and ``psi_d``, i.e. the chain rule, mechanised.
3. Altitude (III.A): ``v1 = z_d'' + lambda_v e_z' + lambda_p e_z`` (``e = desired - measured``),
   ``u1 = m (g - v1) / (cos theta cos phi)`` with the measured angles, clamped to ``u1 >= 0``.
4. Angles, non-adaptive (III.A): ``v = x1_d'' + lambda_v e' + lambda_p e``,
   ``[u2, u3, u4] = D^-1 (M(x1) v + K(x1, x1'))``, ``D = diag(d, d, 1)``.
   Adaptive (III.B, eq. (9)): ``e = x1 - x1_d``, ``s = e' + lam e``, ``x1r'' = x1_d'' - lam e'``,
   ``u = D^-1 [M (x1r'' - k_v s) + K - A_hat]`` and ``A_hat' = +Gamma (M^-1)^T s`` (the sign
   that makes ``V = s's/2 + A_tilde' Gamma^-1 A_tilde/2`` non-increasing; the paper's (10)/(11)
   print the opposite sign, paper-notes item 4), integrated once per tick (explicit Euler) and
   clipped to ``+-moment_bound_nm`` per component.

The yaw error is wrapped to [-pi, pi). M and K come from ``autopilot.control.model`` with the
controller's model (its belief; it may differ from the plant).

x and y (``EulerFLGains.xy_loop``):

- ``"open"``: exactly the paper: ``a_d`` is the filtered reference's acceleration and
  ``meas.p_ned[:2]``, ``meas.v_ned[:2]`` are not used.
- ``"closed"``: an outer position loop around step 2. With the navigation estimate ``p, v``
  (``meas.p_ned[:2]``, ``meas.v_ned[:2]``; ``autopilot.core`` chooses where they come from)
  and ``e = x_d - p``::

      f   = k_v (x_d' - v) + k_p (x_d - p)         (PD feedback, m/s^2)
      a_d = x_d'' + f                              (horizontal components)

  The jets of ``a_d`` need ``f'`` and ``f''``: with ``e2 = x_d'' - a`` and ``e3 = x_d''' - a'``,
  where ``a``, ``a'`` are the vehicle's horizontal acceleration and jerk as the model gives them
  from the measured attitude, its rate and this tick's thrust (``a = -(R e3)_xy u1 / m``,
  ``a'`` from jets of ``R e3`` on ``(ypr, ypr')``, ``u1`` held over the tick)::

      f'  = k_v e2 + k_p e'
      f'' = k_v e3 + k_p e2

  These are the time derivatives of ``f`` along the flight itself (dynamic extension), so the
  angle law keeps its own error dynamics whatever the outer loop asks: linearised about hover
  the closed loop has the poles of both loops, uncoupled, ``{-w, -w}`` of the PD and
  ``{-8, -8}`` of the angles. (Derivatives taken along the outer loop's ideal dynamics instead,
  ``v' = a_d``, are wrong exactly while the attitude has not caught up: at the start of a
  1 m step their pitch rate was off by its whole value, 1.4 rad/s.) ``tests/test_xy_loop.py``
  checks the desired angles' derivatives against finite differences and the step response
  against the linear model of both loops. The horizontal ``a_d`` is then limited to the tilt
  ``|a_d,xy| <= (g - a_d,z) tan(tilt_max)``; when the limit acts, ``a_d,xy`` and its two
  derivatives are scaled by the same factor (the factor's own derivative is neglected).
  Without the integral (``xy_ki = 0``), with a double pole at ``-w`` (``k_v = 2 w``,
  ``k_p = w^2``) the error from a position offset ``e0`` at rest is
  ``e(t) = e0 (1 + w t) exp(-w t)``: no overshoot, within 2 % after ``w t = 5.83``.

  Integrals (closed loop only; PX4's velocity-loop integrators MPC_XY_VEL_I_ACC and
  MPC_Z_VEL_I_ACC): a steady force (the wind through the rotor drag, a model's mass error)
  would leave a steady offset ``a / k_p`` in x/y and ``a / lambda_p`` in z. The PD
  ``k_v e' + k_p e = k_v e_v`` is the cascade of a position loop ``v_sp = x_d' + (k_p/k_v) e``
  and a velocity loop of gain ``k_v`` on ``e_v = v_sp - v = e' + (k_p/k_v) e``; as PX4 does,
  the integral is that of the velocity error: ``I' = k_i e_v``, and the feedback
  ``f = k_v e' + k_p e + I``, so its jets gain ``k_i e_v`` and ``k_i e_v'``. The altitude law's
  desired acceleration becomes ``v1 = z_d'' + I_z + lambda_v e_z' + lambda_p e_z`` (the
  paper's law stays the inner loop) with ``I_z' = k_i,z (e_z' + (lambda_p/lambda_v) e_z)``.
  About hover each error then obeys ``e^(3) + k_v e'' + (k_p + k_i) e' + k_i (k_p/k_v) e = 0``
  (EulerFLGains for the poles). A step of the setpoint overshoots little (2 % with the
  defaults, ``tests/test_integral.py``): the integral returns to 0 with ``int e dt =
  e(0) k_v/k_p``, where one of the position error would need ``int e dt = 0``, an overshoot
  as large as the step's area (12 % measured with such an integral, ``k_i = 1``). The
  integrals advance after this tick's u (explicit Euler), each component clipped to its bound,
  and freeze while the thrust is at a limit (``u1 <= 0``: also the landing's reference below
  the ground; ``u1 >=`` the four rotors' most) and, for x/y, while the tilt limit acts. They
  are zero at every controller reset (each takeoff; the controller does not run on the
  ground before one) and stay as they are when the position the loop flies on steps
  (``shift_reference_xy``): they hold a force, which the step does not change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from autopilot.control.base import Measurement, Setpoint
from autopilot.control.model import K_from_trig, M_from_trig
from autopilot.control.reference import (
    foh_matrices,
    reference_advance_at,
    reference_derivatives_of,
)
from protocols.kinematics import N_from_trig, wrap_pi, ypr_trig
from protocols.smallmat import mat3_t_vec, mat3_vec
from protocols.types import F64Array
from protocols.vehicle import GRAVITY_M_S2, VehicleParams

_ASIN_LIMIT = math.sin(math.radians(85.0))
"""asin arguments are clipped to +-sin(85 deg) so an extreme reference cannot produce NaN."""
_MIN_TILT_COS = 0.1
"""Floor of cos(theta) cos(phi) in the altitude law (|tilt| beyond ~84 deg): u1 stays finite."""
_MIN_LIFT_M_S2 = 0.1
"""Floor of g - a_d,z in the tilt limit of the closed x/y loop (a commanded free fall)."""
XY_LOOPS = ("open", "closed")
"""The x/y modes: ``open`` is the paper (x/y never fed back), ``closed`` the outer loop."""
XY_LOOP_DEFAULT = {"truth": "open", "onboard": "open", "ekf": "closed"}
"""The x/y mode a flight gets when it does not say, per estimator (the autopilot's
``--estimator``): open on the paper's ideal measurements (truth) and on the attitude/altitude
filter that measures no x/y (onboard); closed on the EKF, which fuses GPS. The one place that
decides it."""


def default_xy_loop(estimator: str) -> str:
    """The x/y mode of a flight with ``estimator`` that does not choose one."""
    return XY_LOOP_DEFAULT[estimator]


@dataclass(frozen=True)
class EulerFLGains:
    """Gains of the paper's controller. Units: 1/s, 1/s^2; ``gamma`` in (N m)^2 s / rad.

    - ``lambda_v, lambda_p`` (III.A): 16 and 64 put a double pole at -8 (paper, section IV).
    - ``lam, k_v`` (III.B): ``s = e' + lam e``, ``s' = -k_v s``; 8 and 8 give the same poles.
    - ``gamma``: ``Gamma = diag(gamma)`` of the adaptation law. The paper gives none. ``None``
      (default) means ``Gamma_j = (k_v/2)^2 I_j^2`` with the model's inertia: linearised about
      hover, each axis of the error/estimate loop is ``p^2 + k_v p + Gamma_j/I_j^2``, so this
      choice places a critically damped double pole at ``-k_v/2 = -4 /s`` on any airframe. On
      the paper's vehicle (I = 1.2416 kg m^2) that is Gamma = 24.66 and the estimate of
      A_m = (0.02, 0.03, 0.04) N m is within 2 % after about 1.5 s; an absolute Gamma = 0.05
      (the order of magnitude one might guess) would give a slow pole at ~ -0.004 /s, i.e. a
      time constant of ~ 250 s (``tests/test_euler_fl.py::test_gamma_effect``).
    - ``adaptive``: use III.B (estimate A_hat) instead of III.A.
    - ``adaptation_sign``: +1 is the correct law; -1 is the paper's printed sign, kept only to
      demonstrate that it diverges.
    - ``moment_bound_nm``: each component of A_hat is clipped to +- this (N m), so a bad
      transient cannot wind the estimate up.
    - ``xy_loop``: ``"open"`` (the paper) or ``"closed"`` (the outer x/y loop, module docstring).
    - ``xy_kp`` (1/s^2), ``xy_kv`` (1/s): the outer loop's PD gains. 4 and 4 put a double pole
      at -2 rad/s, a quarter of the attitude loop's -8.
    - ``xy_tilt_max``: tilt limit of the outer loop's horizontal acceleration, rad (0.6: 34 deg).
    - ``xy_ki`` (1/s^2), ``xy_i_max`` (m/s^2): the closed loop's x/y integral gain on the
      velocity error and its bound (PX4's MPC_XY_VEL_I_ACC and its limit); 0 disables. The
      characteristic polynomial ``p (p + 2)^2 + k_i (p + 1)`` (``k_p = k_v = 4``) keeps the
      PD's double pole near -2 and moves the integral's pole from 0 towards the zero at -1:
      1 gives -0.25 (a time constant of 4 s) and -1.88 +- 0.75j (damping 0.93); 2 would give
      -0.46 and damping 0.85, but on the paper's vehicle, whose rotors saturate in a 0.3 m
      step already with the PD alone, 2 turns that step into a growing oscillation and 1
      does not (``tests/test_integral.py``).
    - ``z_ki`` (1/s^2), ``z_i_max`` (m/s^2): the same for the altitude (MPC_Z_VEL_I_ACC); 0
      disables. 16 with ``lambda_v, lambda_p = 16, 64`` is the x/y choice at 4 times the
      bandwidth (``p -> p/4``, ``k_i -> 16 k_i``): -0.98 and -7.5 +- 3.0j (damping 0.93).
    """

    lambda_v: float = 16.0
    lambda_p: float = 64.0
    lam: float = 8.0
    k_v: float = 8.0
    gamma: tuple[float, float, float] | None = None
    adaptive: bool = False
    adaptation_sign: float = +1.0
    moment_bound_nm: float = 0.5
    xy_loop: str = "open"
    xy_kp: float = 4.0
    xy_kv: float = 4.0
    xy_tilt_max: float = 0.6
    xy_ki: float = 0.0
    xy_i_max: float = 2.0
    z_ki: float = 16.0
    z_i_max: float = 3.0

    def __post_init__(self) -> None:
        if self.xy_loop not in XY_LOOPS:
            raise ValueError(f"xy_loop must be one of {XY_LOOPS}, got {self.xy_loop!r}")
        if not (math.isfinite(self.xy_tilt_max) and 0.0 < self.xy_tilt_max < 1.5):
            raise ValueError(f"xy_tilt_max must be in (0, 1.5) rad, got {self.xy_tilt_max!r}")
        for name in ("lambda_v", "lambda_p", "lam", "k_v", "moment_bound_nm", "xy_kp", "xy_kv"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        for name in ("xy_ki", "z_ki"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("xy_i_max", "z_i_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if self.gamma is not None and (
            len(self.gamma) != 3 or not all(math.isfinite(g) and g > 0.0 for g in self.gamma)
        ):
            raise ValueError(f"gamma must be None or 3 positive finite numbers, got {self.gamma!r}")
        if self.adaptation_sign not in (1.0, -1.0):
            raise ValueError(f"adaptation_sign must be +1.0 or -1.0, got {self.adaptation_sign!r}")

    def gamma_for(self, model: VehicleParams) -> F64Array:
        """The (3,) diagonal of Gamma used with ``model`` (see ``gamma`` above)."""
        if self.gamma is not None:
            return np.array(self.gamma, dtype=np.float64)
        return (0.5 * self.k_v * np.array(model.inertia, dtype=np.float64)) ** 2


# --- layout of the kernel's arrays -------------------------------------------------------------
# par: parameters (constant)
_P_M, _P_G, _P_D, _P_I, _P_LV, _P_LP, _P_LAM, _P_KV, _P_GAM, _P_SIGN, _P_BOUND, _P_ADAPT = (
    0, 1, 2, 3, 6, 7, 8, 9, 10, 13, 14, 15)
_P_XY, _P_XKP, _P_XKV, _P_XTAN = 16, 17, 18, 19  # closed x/y loop: on, k_p, k_v, tan(tilt_max)
# closed loop's integrals: x/y k_i and bound, z k_i and bound, the largest u1 (4 rotors, N)
_P_XKI, _P_XIMAX, _P_ZKI, _P_ZIMAX, _P_U1MAX = 20, 21, 22, 23, 24
_PAR_N = 25
# st: state: filter (4 channels x (y, y', y'')), A_hat, last unwrapped yaw setpoint, the closed
# loop's integrals (x, y, z; m/s^2)
_S_F, _S_A, _S_YAW, _S_INT = 0, 12, 15, 16
_ST_N = 19
# tel: telemetry of the last tick
_T_REF = 0  # (4 channels x 5 derivatives): x, y, z, psi
_T_YPR_D, _T_YPR_RATE_D, _T_YPR_ACC_D, _T_S, _T_A, _T_U, _T_U1D, _T_E = (
    20, 23, 26, 29, 32, 35, 39, 40)
_T_AFB, _T_XSAT = 43, 45  # closed x/y loop: horizontal feedback f (2, m/s^2), tilt limit acted
_T_INT = 46  # closed loop: the integrals used in this tick's u (x, y, z; m/s^2)
_TEL_N = 49
# The kernels index these arrays at the offsets above and keep their intermediate values in
# scalars: a view (``tel[a:b]``) of an array inside a kernel costs two atomic updates of its
# reference count, which numba cannot prune across the tick's branches.


@njit(cache=True, inline="always")
def _jmul(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float
          ) -> tuple[float, float, float]:
    return a0 * b0, a1 * b0 + a0 * b1, a2 * b0 + 2.0 * a1 * b1 + a0 * b2


@njit(cache=True, inline="always")
def _jdiv(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float
          ) -> tuple[float, float, float]:
    q0 = a0 / b0
    q1 = (a1 - q0 * b1) / b0
    return q0, q1, (a2 - 2.0 * q1 * b1 - q0 * b2) / b0


@njit(cache=True, inline="always")
def _jsqrt(x0: float, x1: float, x2: float) -> tuple[float, float, float]:
    r0 = math.sqrt(x0)
    r1 = x1 / (2.0 * r0)
    return r0, r1, (x2 - 2.0 * r1 * r1) / (2.0 * r0)


@njit(cache=True, inline="always")
def _jsincos(x0: float, x1: float, x2: float
             ) -> tuple[float, float, float, float, float, float]:
    return _jsincos_of(math.sin(x0), math.cos(x0), x1, x2)


@njit(cache=True, inline="always")
def _jsincos_of(s: float, c: float, x1: float, x2: float
                ) -> tuple[float, float, float, float, float, float]:
    """``_jsincos`` of an angle whose sine ``s`` and cosine ``c`` are known."""
    return s, c * x1, c * x2 - s * x1 * x1, c, -s * x1, -s * x2 - c * x1 * x1


@njit(cache=True, inline="always")
def _asin_arg(x: float) -> float:
    """The argument ``_jasin`` takes the arcsine of: ``x`` limited to +-sin(85 deg)."""
    return min(_ASIN_LIMIT, max(-_ASIN_LIMIT, x))


@njit(cache=True, inline="always")
def _jasin(x0: float, x1: float, x2: float) -> tuple[float, float, float]:
    x0 = _asin_arg(x0)
    q = 1.0 / (1.0 - x0 * x0)
    g1 = math.sqrt(q)
    return math.asin(x0), g1 * x1, g1 * x2 + x0 * q * g1 * x1 * x1


@njit(cache=True)
def desired_attitude_jets(a_ned: F64Array, j_ned: F64Array, s_ned: F64Array,
                          psi: float, psi_dot: float, psi_ddot: float,
                          g: float) -> F64Array:
    """Desired pitch and roll and their first two derivatives (paper-notes item 8, exact).

    Inputs: desired acceleration ``a_ned`` (m/s^2), its derivative ``j_ned`` (m/s^3) and second
    derivative ``s_ned`` (m/s^4); desired yaw and its two derivatives. Returns (7,):
    ``[theta, theta', theta'', phi, phi', phi'', |f|]`` with ``f = g e3 - a`` (so the desired
    thrust is ``u1_d = m |f|``, N).
    """
    out = np.empty(7)
    desired_attitude_jets_into(a_ned, j_ned, s_ned, psi, psi_dot, psi_ddot, g, out)
    return out


@njit(cache=True, inline="always")
def desired_attitude_jets_into(a_ned: F64Array, j_ned: F64Array, s_ned: F64Array,
                               psi: float, psi_dot: float, psi_ddot: float, g: float,
                               out: F64Array) -> None:
    """``out[:7] = desired_attitude_jets(...)`` without allocating."""
    jet = desired_attitude_jet_values(a_ned[0], a_ned[1], a_ned[2], j_ned[0], j_ned[1],
                                      j_ned[2], s_ned[0], s_ned[1], s_ned[2], psi, psi_dot,
                                      psi_ddot, g)
    for i in range(7):
        out[i] = jet[i]


@njit(cache=True, inline="always")
def desired_attitude_jet_values(ax: float, ay: float, az: float, jx: float, jy: float,
                                jz: float, sx: float, sy: float, sz: float, psi: float,
                                psi_dot: float, psi_ddot: float, g: float
                                ) -> tuple[float, float, float, float, float, float, float]:
    """``desired_attitude_jets`` of the acceleration, jerk and snap (NED) as scalars: the
    7-tuple ``(theta, theta', theta'', phi, phi', phi'', |f|)``."""
    fx0, fx1, fx2 = -ax, -jx, -sx
    fy0, fy1, fy2 = -ay, -jy, -sy
    fz0, fz1, fz2 = g - az, -jz, -sz
    xx = _jmul(fx0, fx1, fx2, fx0, fx1, fx2)
    yy = _jmul(fy0, fy1, fy2, fy0, fy1, fy2)
    zz = _jmul(fz0, fz1, fz2, fz0, fz1, fz2)
    n0, n1, n2 = _jsqrt(xx[0] + yy[0] + zz[0], xx[1] + yy[1] + zz[1], xx[2] + yy[2] + zz[2])
    a0, a1, a2 = _jdiv(fx0, fx1, fx2, n0, n1, n2)
    b0, b1, b2 = _jdiv(fy0, fy1, fy2, n0, n1, n2)
    sp0, sp1, sp2, cp0, cp1, cp2 = _jsincos(psi, psi_dot, psi_ddot)
    t1 = _jmul(a0, a1, a2, sp0, sp1, sp2)
    t2 = _jmul(b0, b1, b2, cp0, cp1, cp2)
    sph = _asin_arg(t1[0] - t2[0])
    ph0, ph1, ph2 = _jasin(sph, t1[1] - t2[1], t1[2] - t2[2])
    # cos phi's jets: sin(asin x) = x, cos(asin x) = sqrt(1 - x^2) (|x| < 1: no cos call)
    _, _, _, cf0, cf1, cf2 = _jsincos_of(sph, math.sqrt(1.0 - sph * sph), ph1, ph2)
    t3 = _jmul(a0, a1, a2, cp0, cp1, cp2)
    t4 = _jmul(b0, b1, b2, sp0, sp1, sp2)
    q0, q1, q2 = _jdiv(t3[0] + t4[0], t3[1] + t4[1], t3[2] + t4[2], cf0, cf1, cf2)
    th0, th1, th2 = _jasin(q0, q1, q2)
    return th0, th1, th2, ph0, ph1, ph2, n0


@njit(cache=True, inline="always")
def xy_loop_closed(par: F64Array) -> bool:
    """Whether the controller parameters ``par`` close the x/y loop."""
    return par[_P_XY] != 0.0


@njit(cache=True, inline="always")
def _thrust_accel_jets(trig: tuple[float, float, float, float, float, float],
                       ypr_rate: F64Array, u1_over_m: float
                       ) -> tuple[float, float, float, float]:
    """``(a_x, a_x', a_y, a_y')`` of ``a = -(R e3) u1 / m`` (m/s^2, m/s^3) for the attitude
    whose trig is ``trig`` (``ypr_trig``) moving at ``ypr_rate``, u1 constant; ``R e3 =
    (c psi s th c ph + s psi s ph, s psi s th c ph - c psi s ph, c th c ph)``."""
    cps, sps, cth, sth, cph, sph = trig
    sy0, sy1, _, cy0, cy1, _ = _jsincos_of(sps, cps, ypr_rate[0], 0.0)
    st0, st1, _, _, _, _ = _jsincos_of(sth, cth, ypr_rate[1], 0.0)
    sp0, sp1, _, cp0, cp1, _ = _jsincos_of(sph, cph, ypr_rate[2], 0.0)
    stcp = _jmul(st0, st1, 0.0, cp0, cp1, 0.0)
    t1 = _jmul(cy0, cy1, 0.0, stcp[0], stcp[1], 0.0)
    t2 = _jmul(sy0, sy1, 0.0, sp0, sp1, 0.0)
    t3 = _jmul(sy0, sy1, 0.0, stcp[0], stcp[1], 0.0)
    t4 = _jmul(cy0, cy1, 0.0, sp0, sp1, 0.0)
    return (-(t1[0] + t2[0]) * u1_over_m, -(t1[1] + t2[1]) * u1_over_m,
            -(t3[0] - t4[0]) * u1_over_m, -(t3[1] - t4[1]) * u1_over_m)


@njit(cache=True)
def shift_reference_xy(st: F64Array, dn: float, de: float, dvn: float, dve: float) -> None:
    """Move the reference filter's x and y in the kernel state ``st`` by (dn, de) (NED m) and
    their rates by (dvn, dve) (m/s), the accelerations unchanged, the closed loop's integrals
    kept (a force the step of the estimate does not change). A position shift alone with
    the setpoint moved by as much gives the same trajectory, moved (unit DC gain); a rate
    shift makes the reference start at the vehicle's new velocity and the filter bring it
    back to its setpoint smoothly."""
    st[_S_F] += dn
    st[_S_F + 1] += dvn
    st[_S_F + 3] += de
    st[_S_F + 4] += dve


@njit(cache=True)
def xy_feedback(acc: F64Array, jerk: F64Array, snap: F64Array, ref: F64Array, p_ned: F64Array,
                v_ned: F64Array, ypr: F64Array, ypr_rate: F64Array, u1_over_m: float, g: float,
                dt: float, hold: bool, par: F64Array, st: F64Array, tel: F64Array) -> None:
    """``xy_feedback_of`` on arrays: the desired acceleration ``acc`` (m/s^2), jerk and snap
    (3 each) updated in place; ``ref`` is the reference's (4 x 5) block."""
    a, j, s = xy_feedback_of((acc[0], acc[1], acc[2]), (jerk[0], jerk[1], jerk[2]),
                             (snap[0], snap[1], snap[2]), ref, 0, p_ned, v_ned, ypr_trig(ypr),
                             ypr_rate, u1_over_m, g, dt, hold, par, st, tel)
    for i in range(3):
        acc[i], jerk[i], snap[i] = a[i], j[i], s[i]


@njit(cache=True, inline="always")
def xy_feedback_of(acc: tuple[float, float, float], jerk: tuple[float, float, float],
                   snap: tuple[float, float, float], ref: F64Array, ro: int,
                   p_ned: F64Array | tuple[float, float, float],
                   v_ned: F64Array | tuple[float, float, float],
                   trig: tuple[float, float, float, float, float, float],
                   ypr_rate: F64Array, u1_over_m: float, g: float, dt: float, hold: bool,
                   par: F64Array, st: F64Array, tel: F64Array
                   ) -> tuple[tuple[float, float, float], tuple[float, float, float],
                              tuple[float, float, float]]:
    """The closed x/y loop (module docstring): the horizontal desired acceleration ``acc``
    (m/s^2), jerk and snap with the PID feedback ``f`` and its derivatives along the flight
    added, the tilt limited, returned; the integral in ``st`` advanced over ``dt`` (s) unless
    the tilt limit acted or ``hold`` (the thrust is at a limit). ``ref[ro:ro + 20]`` is the
    reference's (4 x 5) block; ``trig`` the measured attitude's (``ypr_trig``);
    ``u1_over_m`` this tick's thrust over the model mass (m/s^2)."""
    kp, kv, ki = par[_P_XKP], par[_P_XKV], par[_P_XKI]
    r = kp / kv  # e_v = e' + r e: the velocity error of the equivalent cascade
    ax, ax1, ay, ay1 = _thrust_accel_jets(trig, ypr_rate, u1_over_m)
    a = (ax, ay)
    a1 = (ax1, ay1)
    e0 = (ref[ro] - p_ned[0], ref[ro + 5] - p_ned[1])
    e1 = (ref[ro + 1] - v_ned[0], ref[ro + 6] - v_ned[1])
    fx = kv * e1[0] + kp * e0[0] + st[_S_INT]
    fy = kv * e1[1] + kp * e0[1] + st[_S_INT + 1]
    ax, ay = acc[0] + fx, acc[1] + fy
    tel[_T_AFB], tel[_T_AFB + 1] = fx, fy
    tel[_T_INT], tel[_T_INT + 1] = st[_S_INT], st[_S_INT + 1]
    limit = max(g - acc[2], _MIN_LIFT_M_S2) * par[_P_XTAN]
    n = math.sqrt(ax * ax + ay * ay)
    sat = n > limit
    integrate = ki != 0.0 and not sat and not hold
    jx, jy, sx, sy = jerk[0], jerk[1], snap[0], snap[1]
    e2x, e2y = ref[ro + 2] - a[0], ref[ro + 7] - a[1]
    e3x, e3y = ref[ro + 3] - a1[0], ref[ro + 8] - a1[1]
    if integrate:  # the integral's derivatives: k_i e_v, k_i e_v'
        jx += kv * e2x + kp * e1[0] + ki * (e1[0] + r * e0[0])
        sx += kv * e3x + kp * e2x + ki * (e2x + r * e1[0])
        jy += kv * e2y + kp * e1[1] + ki * (e1[1] + r * e0[1])
        sy += kv * e3y + kp * e2y + ki * (e2y + r * e1[1])
    else:
        jx += kv * e2x + kp * e1[0]
        sx += kv * e3x + kp * e2x
        jy += kv * e2y + kp * e1[1]
        sy += kv * e3y + kp * e2y
    if sat:
        c = limit / n
        ax, ay, jx, jy, sx, sy = ax * c, ay * c, jx * c, jy * c, sx * c, sy * c
    tel[_T_XSAT] = 1.0 if sat else 0.0
    if integrate:
        bound = par[_P_XIMAX]
        for i in range(2):
            ii = st[_S_INT + i] + dt * ki * (e1[i] + r * e0[i])
            st[_S_INT + i] = min(bound, max(-bound, ii))
    return (ax, ay, acc[2]), (jx, jy, jerk[2]), (sx, sy, snap[2])


@njit(cache=True, inline="always")
def _angle_torque(trig: tuple[float, float, float, float, float, float],
                  ypr_rate: F64Array, x1d2: tuple[float, float, float],
                  e: tuple[float, float, float], ed: tuple[float, float, float],
                  s: tuple[float, float, float], dt: float, par: F64Array, st: F64Array,
                  tel: F64Array) -> tuple[float, float, float]:
    """Body torque ``tau`` (N m, FRD) of the angle law, (III.A) or the adaptive (9) with its
    update (11) of the moment estimate A_hat in ``st`` (bounded), for desired accelerations
    ``x1d2``; ``trig`` of the measured attitude (``ypr_trig``)."""
    _, _, cth, sth, cph, sph = trig
    ix, iy, iz = par[_P_I], par[_P_I + 1], par[_P_I + 2]
    M = M_from_trig(cth, sth, cph, sph, ix, iy, iz)
    K = K_from_trig(cth, sth, cph, sph, ypr_rate[0], ypr_rate[1], ypr_rate[2], ix, iy, iz)
    a0, a1, a2 = st[_S_A], st[_S_A + 1], st[_S_A + 2]
    tel[_T_A], tel[_T_A + 1], tel[_T_A + 2] = a0, a1, a2
    if par[_P_ADAPT] != 0.0:
        lam, kv = par[_P_LAM], par[_P_KV]
        Mw = mat3_vec(M, x1d2[0] - lam * ed[0] - kv * s[0], x1d2[1] - lam * ed[1] - kv * s[1],
                      x1d2[2] - lam * ed[2] - kv * s[2])
        tau = (Mw[0] + K[0] - a0, Mw[1] + K[1] - a1, Mw[2] + K[2] - a2)
        # A_hat' = sign Gamma M^-T s, M^-T = J^-1 N^T (W^-1 = N)
        Nt_s = mat3_t_vec(N_from_trig(cth, sth / cth, cph, sph), s[0], s[1], s[2])
        bound = par[_P_BOUND]
        for i in range(3):
            ai = (st[_S_A + i]
                  + dt * par[_P_SIGN] * par[_P_GAM + i] * Nt_s[i] / par[_P_I + i])
            st[_S_A + i] = min(bound, max(-bound, ai))
        return tau
    lv, lp = par[_P_LV], par[_P_LP]
    Mw = mat3_vec(M, x1d2[0] - lv * ed[0] - lp * e[0], x1d2[1] - lv * ed[1] - lp * e[1],
                  x1d2[2] - lv * ed[2] - lp * e[2])
    return Mw[0] + K[0], Mw[1] + K[1], Mw[2] + K[2]


@njit(cache=True, inline="always")
def _euler_fl_step(ypr: F64Array, ypr_rate: F64Array,
                   p_ned: F64Array | tuple[float, float, float],
                   v_ned: F64Array | tuple[float, float, float], sp_p: F64Array,
                   sp_yaw: float, sp_v: F64Array, sp_yaw_rate: float,
                   dt: float, foh: F64Array, par: F64Array, st: F64Array, tel: F64Array,
                   u: F64Array, trig: tuple[float, float, float, float, float, float]) -> None:
    m, g, d = par[_P_M], par[_P_G], par[_P_D]
    # 1. reference: the yaw setpoint is unwrapped against the previous one, so the filter takes
    #    the short way across +-pi.
    psi_in = st[_S_YAW] + wrap_pi(sp_yaw - st[_S_YAW])
    st[_S_YAW] = psi_in
    u_in = (sp_p[0], sp_p[1], sp_p[2], psi_in)
    ud_in = (sp_v[0], sp_v[1], sp_v[2], sp_yaw_rate)
    for c in range(4):
        o = _S_F + 3 * c
        ref_c = reference_derivatives_of(st[o], st[o + 1], st[o + 2], u_in[c], ud_in[c])
        for i in range(5):
            tel[_T_REF + 5 * c + i] = ref_c[i]
    r = _T_REF  # tel[r + 5 c + k]: channel c's k-th derivative
    acc = (tel[r + 2], tel[r + 7], tel[r + 12])
    jerk = (tel[r + 3], tel[r + 8], tel[r + 13])
    snap = (tel[r + 4], tel[r + 9], tel[r + 14])
    psi_d, psi_d1, psi_d2 = tel[r + 15], tel[r + 16], tel[r + 17]
    # 3. altitude (NED; e = desired - measured), first: the closed x/y loop takes this u1
    ez = tel[r + 10] - p_ned[2]
    ezd = tel[r + 11] - v_ned[2]
    v1 = tel[r + 12] + par[_P_LV] * ezd + par[_P_LP] * ez
    closed = par[_P_XY] != 0.0
    if closed:  # the altitude integral (closed loop only, module docstring)
        v1 += st[_S_INT + 2]
        tel[_T_INT + 2] = st[_S_INT + 2]
    ctc = max(trig[2] * trig[4], _MIN_TILT_COS)
    u1 = m * (g - v1) / ctc
    hold = u1 <= 0.0 or u1 >= par[_P_U1MAX]  # the thrust at a limit: the integrals freeze
    u1 = max(0.0, u1)
    if closed:
        acc, jerk, snap = xy_feedback_of(acc, jerk, snap, tel, r, p_ned, v_ned, trig,
                                         ypr_rate, u1 / m, g, dt, hold, par, st, tel)
        zki = par[_P_ZKI]
        if zki != 0.0 and not hold:
            bound = par[_P_ZIMAX]
            iz = st[_S_INT + 2] + dt * zki * (ezd + par[_P_LP] / par[_P_LV] * ez)
            st[_S_INT + 2] = min(bound, max(-bound, iz))
    # 2. desired angles
    jet = desired_attitude_jet_values(acc[0], acc[1], acc[2], jerk[0], jerk[1], jerk[2],
                                      snap[0], snap[1], snap[2], psi_d, psi_d1, psi_d2, g)
    x1d = (psi_d, jet[0], jet[3])
    x1d1 = (psi_d1, jet[1], jet[4])
    x1d2 = (psi_d2, jet[2], jet[5])
    # 4. angles: e = x1 - x1_d (yaw wrapped), s = e' + lam e
    lam = par[_P_LAM]
    e = (wrap_pi(ypr[0] - x1d[0]), ypr[1] - x1d[1], ypr[2] - x1d[2])
    ed = (ypr_rate[0] - x1d1[0], ypr_rate[1] - x1d1[1], ypr_rate[2] - x1d1[2])
    s = (ed[0] + lam * e[0], ed[1] + lam * e[1], ed[2] + lam * e[2])
    for i in range(3):
        tel[_T_YPR_D + i] = x1d[i]
        tel[_T_YPR_RATE_D + i] = x1d1[i]
        tel[_T_YPR_ACC_D + i] = x1d2[i]
        tel[_T_E + i] = e[i]
        tel[_T_S + i] = s[i]
    tau = _angle_torque(trig, ypr_rate, x1d2, e, ed, s, dt, par, st, tel)
    u[0] = u1
    u[1] = tau[0] / d
    u[2] = tau[1] / d
    u[3] = tau[2]
    # 5. advance the reference to t + dt
    for c in range(4):
        reference_advance_at(st, _S_F + 3 * c, u_in[c], ud_in[c], foh)
    for i in range(4):
        tel[_T_U + i] = u[i]
    tel[_T_U1D] = m * jet[6]


@njit(cache=True)
def _euler_fl_attitude_step(ypr: F64Array, ypr_rate: F64Array, att_ypr: F64Array, u1: float,
                            dt: float, par: F64Array, st: F64Array, tel: F64Array) -> F64Array:
    """Attitude setpoint (SET_ATTITUDE_TARGET): the angle law of step 4 with ``x1_d`` given and
    its rates and accelerations zero, ``u1`` given. The reference filter is not advanced."""
    d = par[_P_D]
    lam = par[_P_LAM]
    e = (wrap_pi(ypr[0] - att_ypr[0]), ypr[1] - att_ypr[1], ypr[2] - att_ypr[2])
    ed = (ypr_rate[0], ypr_rate[1], ypr_rate[2])
    s = (ed[0] + lam * e[0], ed[1] + lam * e[1], ed[2] + lam * e[2])
    tau = _angle_torque(ypr_trig(ypr), ypr_rate, (0.0, 0.0, 0.0), e, ed, s, dt, par,
                        st, tel)
    u = np.empty(4)
    u[0] = max(0.0, u1)
    u[1] = tau[0] / d
    u[2] = tau[1] / d
    u[3] = tau[2]
    for i in range(3):
        tel[_T_YPR_D + i] = wrap_pi(att_ypr[i]) if i == 0 else att_ypr[i]
        tel[_T_YPR_RATE_D + i] = 0.0
        tel[_T_YPR_ACC_D + i] = 0.0
        tel[_T_S + i] = s[i]
        tel[_T_E + i] = e[i]
    tel[_T_U:_T_U + 4] = u
    tel[_T_U1D] = u[0]
    return u


@njit(cache=True, inline="always")
def euler_fl_tick(ypr: F64Array, ypr_rate: F64Array, p_ned: F64Array, v_ned: F64Array,
                   sp_p: F64Array, sp_yaw: float, sp_v: F64Array, sp_yaw_rate: float,
                   dt: float, foh: F64Array, par: F64Array, st: F64Array, tel: F64Array,
                   u_out: F64Array) -> None:
    """``_euler_fl_step`` with u written into ``u_out`` (4,) instead of a new array: the kernel
    of ``update_inplace`` with the arrays of ``EulerFLController.kernel_state``."""
    _euler_fl_step(ypr, ypr_rate, p_ned, v_ned, sp_p, sp_yaw, sp_v, sp_yaw_rate, dt, foh,
                   par, st, tel, u_out, ypr_trig(ypr))


@njit(cache=True, inline="always")
def euler_fl_tick_trig(ypr: F64Array, ypr_rate: F64Array, p_ned: tuple[float, float, float],
                       v_ned: tuple[float, float, float], sp_p: F64Array, sp_yaw: float,
                       sp_v: F64Array, sp_yaw_rate: float, dt: float, foh: F64Array,
                       par: F64Array, st: F64Array, tel: F64Array, u_out: F64Array,
                       trig: tuple[float, float, float, float, float, float]) -> None:
    """``euler_fl_tick`` for a caller that has the measured attitude's trig (``ypr_trig``,
    ``autopilot.core.FlightCore``'s one-kernel tick, which shares it with the observer) and
    the position and velocity as scalars (``p_ned``, ``v_ned``: 3-tuples, NED m, m/s)."""
    _euler_fl_step(ypr, ypr_rate, p_ned, v_ned, sp_p, sp_yaw, sp_v, sp_yaw_rate, dt, foh,
                   par, st, tel, u_out, trig)


class EulerFLController:
    """The paper's controller behind ``autopilot.control.base.Controller``.

    ``EulerFLController(model, gains)``: ``model`` is the controller's belief of the vehicle
    (mass, inertia, arm length), which may differ from the plant. ``update`` returns
    ``u = [u1 (N), u2 (N), u3 (N), u4 (N m)]`` for ``[t, t + dt)``, computed from the reference
    at ``t``; it then advances the reference filter to ``t + dt``. Measurement arrays should be
    float64 (numba compiles one specialization per dtype).
    """

    name = "euler-fl"

    def __init__(self, model: VehicleParams, gains: EulerFLGains | None = None) -> None:
        self._par = self._pack(model, EulerFLGains() if gains is None else gains)
        self._st = np.zeros(_ST_N)
        self._tel = np.zeros(_TEL_N)
        self._foh_dt = -1.0
        self._foh = foh_matrices(0.002)
        self._t = 0.0
        self._u = np.zeros(4)
        self._tel_views: dict[str, F64Array] = self._views(self._tel)
        self.reset(0.0, Measurement())

    @staticmethod
    def _views(tel: F64Array) -> dict[str, F64Array]:
        ro = tel.view()
        ro.flags.writeable = False
        ref = ro[_T_REF:_T_REF + 20].reshape(4, 5)
        return {
            "ref_p_ned": ref[:3, 0],
            "ref_v_ned": ref[:3, 1],
            "ref_a_ned": ref[:3, 2],
            "ypr_desired": ro[_T_YPR_D:_T_YPR_D + 3],
            "ypr_rate_desired": ro[_T_YPR_RATE_D:_T_YPR_RATE_D + 3],
            "ypr_accel_desired": ro[_T_YPR_ACC_D:_T_YPR_ACC_D + 3],
            "ypr_error": ro[_T_E:_T_E + 3],
            "s": ro[_T_S:_T_S + 3],
            "wind_moment_estimate_frd": ro[_T_A:_T_A + 3],
            "u": ro[_T_U:_T_U + 4],
            "xy_feedback_ned": ro[_T_AFB:_T_AFB + 2],
            "integral_ned": ro[_T_INT:_T_INT + 3],
        }

    def _pack(self, model: VehicleParams, gains: EulerFLGains) -> F64Array:
        self.model = model
        self.gains = gains
        gm = gains
        par = np.zeros(_PAR_N)
        par[_P_M], par[_P_G], par[_P_D] = model.mass, GRAVITY_M_S2, model.arm_length
        par[_P_I:_P_I + 3] = model.inertia
        par[_P_LV], par[_P_LP], par[_P_LAM], par[_P_KV] = gm.lambda_v, gm.lambda_p, gm.lam, gm.k_v
        par[_P_GAM:_P_GAM + 3] = gm.gamma_for(model)
        par[_P_SIGN] = gm.adaptation_sign
        par[_P_BOUND] = gm.moment_bound_nm
        par[_P_ADAPT] = 1.0 if gm.adaptive else 0.0
        par[_P_XY] = 1.0 if gm.xy_loop == "closed" else 0.0
        par[_P_XKP], par[_P_XKV] = gm.xy_kp, gm.xy_kv
        par[_P_XTAN] = math.tan(gm.xy_tilt_max)
        par[_P_XKI], par[_P_XIMAX] = gm.xy_ki, gm.xy_i_max
        par[_P_ZKI], par[_P_ZIMAX] = gm.z_ki, gm.z_i_max
        par[_P_U1MAX] = 4.0 * model.rotor.max_thrust_n
        return par

    def retune(self, model: VehicleParams, gains: EulerFLGains) -> None:
        """New model and gains between ticks, keeping the reference filter and A_hat (a gain
        change in flight must not restart the reference). A_hat is re-clipped to the new bound,
        the closed loop's integrals to theirs; an integral whose gain is now 0 (or the x/y
        loop open) is cleared."""
        self._par = self._pack(model, gains)
        b = gains.moment_bound_nm
        self._st[_S_A:_S_A + 3] = np.clip(self._st[_S_A:_S_A + 3], -b, b)
        closed = gains.xy_loop == "closed"
        ixy = self._st[_S_INT:_S_INT + 2]
        ixy[:] = np.clip(ixy, -gains.xy_i_max, gains.xy_i_max) if closed and gains.xy_ki else 0.0
        iz = self._st[_S_INT + 2]
        self._st[_S_INT + 2] = (min(gains.z_i_max, max(-gains.z_i_max, iz))
                                if closed and gains.z_ki else 0.0)

    @property
    def closed_loop_integral_ned(self) -> F64Array:
        """The closed loop's integrals (x, y, z; NED m/s^2) the next tick uses (copy)."""
        return self._st[_S_INT:_S_INT + 3].copy()

    @property
    def gamma(self) -> F64Array:
        """The diagonal of Gamma in use (copy)."""
        return self._par[_P_GAM:_P_GAM + 3].copy()

    def reset(self, t: float, meas: Measurement) -> None:
        """At rest at ``t``: reference filters at ``(meas.p_ned, meas.ypr[0])`` with zero
        derivatives (zero initial conditions when starting at the origin), A_hat = 0, the
        closed loop's integrals 0 (every takeoff starts here)."""
        self._t = float(t)
        self._st[:] = 0.0
        p = np.asarray(meas.p_ned, dtype=np.float64)
        for c in range(3):
            self._st[_S_F + 3 * c] = p[c]
        yaw = float(meas.ypr[0])
        self._st[_S_F + 9] = yaw
        self._st[_S_YAW] = yaw
        self._tel[:] = 0.0

    def update(self, t: float, dt: float, meas: Measurement, sp: Setpoint) -> F64Array:
        """``u = [u1, u2, u3, u4]`` for ``[t, t + dt)`` (see the module docstring)."""
        if dt != self._foh_dt:
            self._foh = foh_matrices(dt)
            self._foh_dt = dt
        self._t = t
        if sp.attitude_ypr is not None:
            return _euler_fl_attitude_step(meas.ypr, meas.ypr_rate,
                                           np.asarray(sp.attitude_ypr, dtype=np.float64),
                                           float(sp.thrust_n), dt, self._par, self._st, self._tel)
        u = np.empty(4)
        euler_fl_tick(meas.ypr, meas.ypr_rate, meas.p_ned, meas.v_ned, sp.p_ned,
                      float(sp.yaw), sp.v_ned, float(sp.yaw_rate), dt, self._foh,
                      self._par, self._st, self._tel, u)
        return u

    def update_inplace(self, t: float, dt: float, meas: Measurement, sp: Setpoint) -> F64Array:
        """``update`` without allocating: the same u, in an array that this controller owns and
        the next tick overwrites (copy it to keep it; do not write it). Measurement and setpoint
        arrays must be float64 (and, for the fastest call, writeable: numba's dispatcher takes a
        slow path for read-only arrays)."""
        if sp.attitude_ypr is not None:
            self._u[:] = self.update(t, dt, meas, sp)
            return self._u
        foh, par, st, tel, u = self.kernel_state(t, dt)
        euler_fl_tick(meas.ypr, meas.ypr_rate, meas.p_ned, meas.v_ned, sp.p_ned,
                      float(sp.yaw), sp.v_ned, float(sp.yaw_rate), dt, foh, par, st, tel, u)
        return u

    def kernel_state(self, t: float, dt: float
                     ) -> tuple[F64Array, F64Array, F64Array, F64Array, F64Array]:
        """``(foh, par, st, tel, u)``: the arrays that ``euler_fl_tick`` takes for a position
        setpoint tick at ``t`` over ``dt`` (the FOH matrices made current for ``dt``). For a
        caller that runs this controller's kernel inside its own (``FlightCore``)."""
        if dt != self._foh_dt:
            self._foh = foh_matrices(dt)
            self._foh_dt = dt
        self._t = t
        return self._foh, self._par, self._st, self._tel, self._u

    def kernel_arrays(self) -> tuple[F64Array, float, F64Array, F64Array, F64Array, F64Array]:
        """``(foh, foh_dt, par, st, tel, u)`` as the last ``kernel_state`` left them, changing
        nothing: for a caller whose kernel checks that the next tick's step is ``foh_dt``
        (``autopilot.frame``)."""
        return self._foh, self._foh_dt, self._par, self._st, self._tel, self._u

    def telemetry_views(self) -> dict[str, F64Array]:
        """Read-only views of the array entries of ``telemetry()`` (all but ``ref_yaw`` and
        ``u1_desired``), live: every tick updates them in place. For loggers that copy them
        into their own rows each tick without building a dict of copies."""
        return self._tel_views

    def telemetry(self) -> dict[str, F64Array | float]:
        """Copies of the last tick's values (frames NED/FRD, SI):

        ``ref_p_ned``, ``ref_v_ned``, ``ref_a_ned`` (3, filtered reference), ``ref_yaw`` (rad,
        wrapped), ``ypr_desired`` ([psi_d, theta_d, phi_d]), ``ypr_rate_desired``,
        ``ypr_accel_desired``, ``ypr_error`` (x1 - x1_d, yaw wrapped), ``s`` (composite error
        e' + lam e, computed in both modes), ``wind_moment_estimate_frd`` (A_hat used in this
        tick's u, N m), ``u`` (4), ``u1_desired`` (m |g e3 - a_d|, N).
        """
        tel = self._tel
        ref = tel[_T_REF:_T_REF + 20].reshape(4, 5)
        return {
            "ref_p_ned": ref[:3, 0].copy(),
            "ref_v_ned": ref[:3, 1].copy(),
            "ref_a_ned": ref[:3, 2].copy(),
            "ref_yaw": wrap_pi(float(ref[3, 0])),
            "ypr_desired": tel[_T_YPR_D:_T_YPR_D + 3].copy(),
            "ypr_rate_desired": tel[_T_YPR_RATE_D:_T_YPR_RATE_D + 3].copy(),
            "ypr_accel_desired": tel[_T_YPR_ACC_D:_T_YPR_ACC_D + 3].copy(),
            "ypr_error": tel[_T_E:_T_E + 3].copy(),
            "s": tel[_T_S:_T_S + 3].copy(),
            "wind_moment_estimate_frd": tel[_T_A:_T_A + 3].copy(),
            "u": tel[_T_U:_T_U + 4].copy(),
            "u1_desired": float(tel[_T_U1D]),
            "xy_feedback_ned": tel[_T_AFB:_T_AFB + 2].copy(),
            "xy_tilt_limited": float(tel[_T_XSAT]),
            "integral_ned": tel[_T_INT:_T_INT + 3].copy(),
        }

    @property
    def wind_moment_estimate_frd(self) -> F64Array:
        """Current A_hat (after the last tick's adaptation step), N m, body FRD."""
        return self._st[_S_A:_S_A + 3].copy()
