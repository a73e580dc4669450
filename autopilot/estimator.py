"""Onboard state estimation from IMU, magnetometer and barometer (what HIL_SENSOR carries).

Rules kept here:

- Pure: ``update(t_s, dt_s, ...)`` takes time as an argument; no clocks, files or sockets.
- Attitude: Mahony's explicit complementary filter on the unit quaternion (body FRD -> world
  NED) with gyro-bias integral. The accelerometer corrects roll and pitch only: it is taken as
  the direction of ``-g`` (measured specific force ``f ~ -g R^T e3``) and ignored when
  ``| |f| - g |`` exceeds a gate. The magnetometer corrects heading only: its measurement is
  (the last one, held between samples while younger than ``mag_timeout_s``) is
  rotated to NED with the current estimate, projected on the horizontal plane and compared with
  the configured declination, so magnetic inclination or vertical disturbances never tilt the
  estimate. The correction ``e`` (rad, body axes) enters ``omega = gyro - b + Kp e`` and
  ``b_dot = -Ki e``; the quaternion is propagated with the exact exponential of ``omega dt``.
  For ``settle_time_s`` after initialisation the gains are the fast ``kp_init, ki_init``
  (double pole at -2 rad/s by default), then ``kp, ki``.
- Initialisation: roll/pitch from the first finite accelerometer sample, yaw from the
  tilt-compensated magnetometer; altitude reference from the first barometer sample,
  re-referenced at the end of the settle time to the filtered value (so ``z = 0`` is the mean
  initial altitude, not one noisy sample).
- Altitude: 3-state Kalman filter ``x = [z, vz, b_az]`` (NED, m, m/s, m/s^2). Prediction
  integrates the vertical acceleration ``a_z = (R f)_z + g - b_az``; the barometer measures
  ``z = -(pressure_alt - reference)``.
- Outputs: ``q_wxyz``, ``ypr = [psi, theta, phi]``, ``omega_frd`` (bias-corrected gyro,
  optionally first-order low-passed), ``ypr_rate = N(ypr) omega_frd`` (eq. 1), ``z_ned_m``,
  ``vz_ned_m_s``.
- Rejection: a non-finite ``t_s``/``dt_s``, gyro or accelerometer sample rejects the whole
  update (state unchanged, ``rejected_count`` + 1, ``healthy`` false until the next good one).
  A non-finite magnetometer or barometer sample only drops that correction (+ 1 as well).
- ``healthy``: initialised, settled, the last update accepted, and each input younger than its
  stale timeout at the time of the last call.

Every update is one numba kernel call; the class is a thin wrapper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from protocols.geomag import home_magnetic_field
from protocols.kinematics import (
    N_from_ypr,
    R_ned_frd_from_quat_wxyz,
    quat_wxyz_from_ypr,
    wrap_pi,
    ypr_from_quat_wxyz,
)
from protocols.types import F64Array
from protocols.units import DEFAULT_HOME
from protocols.vehicle import GRAVITY_M_S2

# Declination at PX4 SITL's default home (Zurich) by the World Magnetic Model
# (``protocols.geomag``), the simulator's default field (simulator.sensors
# ZURICH_MAG_FIELD_NED_GAUSS) there; a flight elsewhere takes it at its own home.
ZURICH_MAG_DECLINATION_RAD = home_magnetic_field(DEFAULT_HOME).declination_rad


@dataclass(frozen=True)
class EstimatorConfig:
    """Gains and noise model of the estimator. SI units."""

    kp: float = 0.5  # rad/s per rad of attitude error (in flight)
    ki: float = 0.05  # rad/s^2 per rad: gyro-bias integral gain (in flight)
    kp_init: float = 4.0  # during settle_time_s after initialisation
    ki_init: float = 4.0
    settle_time_s: float = 3.0
    mag_weight: float = 1.0  # heading correction weight relative to the accelerometer's
    mag_declination_rad: float = ZURICH_MAG_DECLINATION_RAD  # true north = magnetic + this
    accel_gate_m_s2: float = 2.0  # drop the tilt correction when | |f| - g | exceeds this
    gyro_bias_limit_rad_s: float = 0.2  # clamp of the estimated gyro bias, per axis
    rate_lpf_hz: float = 0.0  # cut-off of omega_frd's first-order low-pass; 0 = none
    # Altitude filter noise model.
    alt_accel_noise: float = 0.1  # m/s^2/sqrt(Hz): vertical accel white noise (incl. vibration)
    alt_accel_bias_rw: float = 1.0e-3  # m/s^3/sqrt(Hz): accel bias random walk
    alt_baro_sigma_m: float = 0.15  # m: barometer altitude noise per sample
    alt_vz_sigma0_m_s: float = 0.5  # initial 1-sigma of vz
    alt_bias_sigma0_m_s2: float = 0.2  # initial 1-sigma of the vertical accel bias
    # Staleness timeouts, s.
    imu_timeout_s: float = 0.05
    mag_timeout_s: float = 0.5
    baro_timeout_s: float = 0.5
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"EstimatorConfig.{f.name} must be finite, got {v}")
            if f.name != "mag_declination_rad" and v < 0.0:
                raise ValueError(f"EstimatorConfig.{f.name} must be >= 0, got {v}")


# State vector layout.
_Q, _B, _W, _YPR, _YPRD = 0, 4, 7, 10, 13  # quaternion, gyro bias, omega out, ypr, ypr_rate
_X, _P = 16, 19  # altitude state [z, vz, b_az] and its 3x3 covariance (row-major)
S_OMEGA, S_YPR, S_YPR_RATE, S_Z, S_VZ = _W, _YPR, _YPRD, _X, _X + 1
"""Where the outputs sit in the state array (``kernel_arrays``): omega_frd (3, rad/s), ypr
(3, rad), ypr_rate (3, rad/s), z (NED m), vz (NED m/s)."""
_REF = 28  # pressure-altitude reference, m AMSL
_T_LAST, _T_IMU, _T_MAG, _T_BARO, _T_INIT = 29, 30, 31, 32, 33
_ATT_INIT, _ALT_INIT, _SETTLED, _LAST_OK = 34, 35, 36, 37
_MAG = 38  # last accepted magnetometer sample (held between samples), gauss FRD
_NS = 41
# Parameter layout.
(_KP, _KI, _KPI, _KII, _SETTLE, _WMAG, _DECL, _GATE, _BLIM, _LPF, _QA, _QB, _RB, _V0, _B0,
 _TO_IMU, _TO_MAG, _TO_BARO, _G) = range(19)
_NPRM = 19
# Rejection bits returned by the kernel.
REJECT_IMU = 1
REJECT_MAG = 2
REJECT_BARO = 4


@njit(cache=True)
def _finite3(v: F64Array) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@njit(cache=True)
def _update_kernel(
    S: F64Array,
    prm: F64Array,
    t: float,
    dt: float,
    gyro: F64Array,
    acc: F64Array,
    mag: F64Array,
    has_mag: bool,
    palt: float,
    has_baro: bool,
) -> int:
    """One estimator step in place on ``S``; returns the rejection bits."""
    if not (math.isfinite(t) and math.isfinite(dt) and dt > 0.0):
        S[_LAST_OK] = 0.0
        return REJECT_IMU
    S[_T_LAST] = max(S[_T_LAST], t)
    if not (_finite3(gyro) and _finite3(acc)):
        S[_LAST_OK] = 0.0
        return REJECT_IMU
    rej = 0
    mag_ok = has_mag
    if has_mag and not _finite3(mag):
        rej |= REJECT_MAG
        mag_ok = False
    baro_ok = has_baro
    if has_baro and not math.isfinite(palt):
        rej |= REJECT_BARO
        baro_ok = False
    S[_LAST_OK] = 1.0
    S[_T_IMU] = t
    if mag_ok:
        S[_T_MAG] = t
        for i in range(3):
            S[_MAG + i] = mag[i]
    if baro_ok:
        S[_T_BARO] = t
    g = prm[_G]
    fn = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])

    # --- attitude -------------------------------------------------------------------------
    if S[_ATT_INIT] == 0.0:
        if mag_ok and fn > 1e-6:
            theta = math.atan2(acc[0], math.sqrt(acc[1] * acc[1] + acc[2] * acc[2]))
            phi = math.atan2(-acc[1], -acc[2])
            ypr0 = np.array([0.0, theta, phi])
            Rt = R_ned_frd_from_quat_wxyz(quat_wxyz_from_ypr(ypr0))
            hx = Rt[0, 0] * mag[0] + Rt[0, 1] * mag[1] + Rt[0, 2] * mag[2]
            hy = Rt[1, 0] * mag[0] + Rt[1, 1] * mag[1] + Rt[1, 2] * mag[2]
            ypr0[0] = wrap_pi(prm[_DECL] - math.atan2(hy, hx))
            S[_Q:_Q + 4] = quat_wxyz_from_ypr(ypr0)
            S[_B:_B + 3] = 0.0
            for i in range(3):
                S[_W + i] = gyro[i]
            S[_ATT_INIT] = 1.0
            S[_T_INIT] = t
    else:
        R = R_ned_frd_from_quat_wxyz(S[_Q:_Q + 4])
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        if fn > 1e-6 and abs(fn - g) < prm[_GATE]:
            # measured a = f/|f| against estimated v = -R^T e3 (both "gravity as read"); e = a x v
            a0, a1, a2 = acc[0] / fn, acc[1] / fn, acc[2] / fn
            v0, v1, v2 = -R[2, 0], -R[2, 1], -R[2, 2]
            e0 += a1 * v2 - a2 * v1
            e1 += a2 * v0 - a0 * v2
            e2 += a0 * v1 - a1 * v0
        if t - S[_T_MAG] <= prm[_TO_MAG]:
            # the last sample, held: the heading correction acts every step, whatever mag rate
            m0, m1, m2 = S[_MAG], S[_MAG + 1], S[_MAG + 2]
            hx = R[0, 0] * m0 + R[0, 1] * m1 + R[0, 2] * m2
            hy = R[1, 0] * m0 + R[1, 1] * m1 + R[1, 2] * m2
            if hx * hx + hy * hy > 1e-12:
                # heading too large by d -> rotate by -d about world down: body R^T (0,0,-d)
                d = wrap_pi(math.atan2(hy, hx) - prm[_DECL]) * prm[_WMAG]
                e0 -= d * R[2, 0]
                e1 -= d * R[2, 1]
                e2 -= d * R[2, 2]
        settling = (t - S[_T_INIT]) < prm[_SETTLE]
        kp = prm[_KPI] if settling else prm[_KP]
        ki = prm[_KII] if settling else prm[_KI]
        lim = prm[_BLIM]
        S[_B] = min(lim, max(-lim, S[_B] - ki * e0 * dt))
        S[_B + 1] = min(lim, max(-lim, S[_B + 1] - ki * e1 * dt))
        S[_B + 2] = min(lim, max(-lim, S[_B + 2] - ki * e2 * dt))
        w0 = gyro[0] - S[_B]
        w1 = gyro[1] - S[_B + 1]
        w2 = gyro[2] - S[_B + 2]
        # q <- q (x) exp(0.5 (omega + kp e) dt), exact for a constant rate over dt
        r0 = (w0 + kp * e0) * dt
        r1 = (w1 + kp * e1) * dt
        r2 = (w2 + kp * e2) * dt
        ang = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if ang > 1e-12:
            c = math.cos(0.5 * ang)
            s = math.sin(0.5 * ang) / ang
        else:
            c = 1.0
            s = 0.5
        dw, dx, dy, dz = c, s * r0, s * r1, s * r2
        qw, qx, qy, qz = S[_Q], S[_Q + 1], S[_Q + 2], S[_Q + 3]
        nw = qw * dw - qx * dx - qy * dy - qz * dz
        nx = qw * dx + qx * dw + qy * dz - qz * dy
        ny = qw * dy - qx * dz + qy * dw + qz * dx
        nz = qw * dz + qx * dy - qy * dx + qz * dw
        inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        if nw < 0.0:  # keep w >= 0 (same rotation) so outputs are continuous
            inv = -inv
        S[_Q] = nw * inv
        S[_Q + 1] = nx * inv
        S[_Q + 2] = ny * inv
        S[_Q + 3] = nz * inv
        alpha = dt / (dt + 1.0 / (2.0 * math.pi * prm[_LPF])) if prm[_LPF] > 0.0 else 1.0
        S[_W] += alpha * (w0 - S[_W])
        S[_W + 1] += alpha * (w1 - S[_W + 1])
        S[_W + 2] += alpha * (w2 - S[_W + 2])
    if S[_ATT_INIT] != 0.0:
        ypr = ypr_from_quat_wxyz(S[_Q:_Q + 4])
        S[_YPR:_YPR + 3] = ypr
        if abs(math.cos(ypr[1])) > 1e-6:  # N is singular at theta = +-pi/2: hold the rate
            N = N_from_ypr(ypr)
            for i in range(3):
                S[_YPRD + i] = N[i, 0] * S[_W] + N[i, 1] * S[_W + 1] + N[i, 2] * S[_W + 2]

    # --- altitude -------------------------------------------------------------------------
    if S[_ALT_INIT] != 0.0 and S[_ATT_INIT] != 0.0:
        R = R_ned_frd_from_quat_wxyz(S[_Q:_Q + 4])  # after this step's attitude update
        az = R[2, 0] * acc[0] + R[2, 1] * acc[1] + R[2, 2] * acc[2] + g - S[_X + 2]
        S[_X] += S[_X + 1] * dt + 0.5 * az * dt * dt
        S[_X + 1] += az * dt
        # P <- F P F' + Q, F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]]
        # P <- F P F' + Q, F = I + [[0, dt, -dt^2/2], [0, 0, -dt], [0, 0, 0]] (P symmetric)
        h = 0.5 * dt * dt
        p00, p01, p02 = S[_P], S[_P + 1], S[_P + 2]
        p11, p12, p22 = S[_P + 4], S[_P + 5], S[_P + 8]
        a00 = p00 + dt * p01 - h * p02  # rows of F P
        a01 = p01 + dt * p11 - h * p12
        a02 = p02 + dt * p12 - h * p22
        a11 = p11 - dt * p12
        a12 = p12 - dt * p22
        qa = prm[_QA] * prm[_QA]
        qb = prm[_QB] * prm[_QB]
        n00 = a00 + dt * a01 - h * a02 + qa * dt * dt * dt / 3.0
        n01 = a01 - dt * a02 + qa * dt * dt / 2.0
        n02 = a02
        n11 = a11 - dt * a12 + qa * dt
        n12 = a12
        n22 = p22 + qb * dt
        S[_P], S[_P + 1], S[_P + 2] = n00, n01, n02
        S[_P + 3], S[_P + 4], S[_P + 5] = n01, n11, n12
        S[_P + 6], S[_P + 7], S[_P + 8] = n02, n12, n22
    if baro_ok:
        if S[_ALT_INIT] == 0.0:
            S[_REF] = palt
            S[_X:_X + 3] = 0.0
            S[_P:_P + 9] = 0.0
            S[_P] = prm[_RB] * prm[_RB]
            S[_P + 4] = prm[_V0] * prm[_V0]
            S[_P + 8] = prm[_B0] * prm[_B0]
            S[_ALT_INIT] = 1.0
        else:
            P = S[_P:_P + 9].reshape(3, 3)
            y = -(palt - S[_REF]) - S[_X]
            s_inv = 1.0 / (P[0, 0] + prm[_RB] * prm[_RB])
            k0, k1, k2 = P[0, 0] * s_inv, P[1, 0] * s_inv, P[2, 0] * s_inv
            S[_X] += k0 * y
            S[_X + 1] += k1 * y
            S[_X + 2] += k2 * y
            # P <- (I - K H) P, H = [1, 0, 0]; symmetrised
            p00, p01, p02 = P[0, 0], P[0, 1], P[0, 2]
            for i, k in ((0, k0), (1, k1), (2, k2)):
                P[i, 0] -= k * p00
                P[i, 1] -= k * p01
                P[i, 2] -= k * p02
            for i in range(3):
                for j in range(i + 1, 3):
                    m = 0.5 * (P[i, j] + P[j, i])
                    P[i, j] = m
                    P[j, i] = m

    # --- settle: re-reference z so that 0 is the filtered initial altitude -------------------
    if (S[_SETTLED] == 0.0 and S[_ATT_INIT] != 0.0 and S[_ALT_INIT] != 0.0
            and t - S[_T_INIT] >= prm[_SETTLE]):
        S[_REF] -= S[_X]
        S[_X] = 0.0
        S[_SETTLED] = 1.0
    return rej


@njit(cache=True)
def _healthy_kernel(S: F64Array, prm: F64Array) -> bool:
    t = S[_T_LAST]
    return bool(
        S[_SETTLED] != 0.0
        and S[_LAST_OK] != 0.0
        and t - S[_T_IMU] <= prm[_TO_IMU]
        and t - S[_T_MAG] <= prm[_TO_MAG]
        and t - S[_T_BARO] <= prm[_TO_BARO]
    )


# Status bits of ``step_kernel`` (above the rejection bits).
STATUS_INITIALIZED = 8
STATUS_HEALTHY = 16


@njit(cache=True)
def step_kernel(
    S: F64Array,
    prm: F64Array,
    t: float,
    dt: float,
    gyro: F64Array,
    acc: F64Array,
    mag: F64Array,
    has_mag: bool,
    palt: float,
    has_baro: bool,
) -> int:
    """``_update_kernel`` and, in the same call, the ``initialized`` and ``healthy`` flags:
    rejection bits | STATUS_INITIALIZED | STATUS_HEALTHY."""
    st = _update_kernel(S, prm, t, dt, gyro, acc, mag, has_mag, palt, has_baro)
    if S[_ATT_INIT] != 0.0 and S[_ALT_INIT] != 0.0:
        st |= STATUS_INITIALIZED
    if _healthy_kernel(S, prm):
        st |= STATUS_HEALTHY
    return st


_NO_MAG = np.zeros(3)


class StateEstimator:
    """Attitude, rates, altitude and vertical speed from gyro, accelerometer, mag and baro."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config if config is not None else EstimatorConfig()
        c = self.config
        prm = np.zeros(_NPRM)
        prm[_KP], prm[_KI], prm[_KPI], prm[_KII] = c.kp, c.ki, c.kp_init, c.ki_init
        prm[_SETTLE], prm[_WMAG] = c.settle_time_s, c.mag_weight
        prm[_DECL] = c.mag_declination_rad
        prm[_GATE], prm[_BLIM] = c.accel_gate_m_s2, c.gyro_bias_limit_rad_s
        prm[_LPF] = c.rate_lpf_hz
        prm[_QA], prm[_QB], prm[_RB] = c.alt_accel_noise, c.alt_accel_bias_rw, c.alt_baro_sigma_m
        prm[_V0], prm[_B0] = c.alt_vz_sigma0_m_s, c.alt_bias_sigma0_m_s2
        prm[_TO_IMU], prm[_TO_MAG] = c.imu_timeout_s, c.mag_timeout_s
        prm[_TO_BARO] = c.baro_timeout_s
        prm[_G] = c.gravity_m_s2
        self._prm = prm
        self._S = np.zeros(_NS)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next accelerometer + magnetometer sample re-initialises."""
        S = self._S
        S[:] = 0.0
        S[_Q] = 1.0
        S[_T_LAST] = -math.inf
        S[_T_IMU] = S[_T_MAG] = S[_T_BARO] = S[_T_INIT] = -math.inf
        self.rejected_count = 0
        """Number of updates (or mag/baro samples) rejected as non-finite."""

    def update(
        self,
        t_s: float,
        dt_s: float,
        gyro_frd_rad_s: F64Array,
        accel_frd_m_s2: F64Array,
        mag_frd_gauss: F64Array | None = None,
        pressure_alt_m: float | None = None,
    ) -> None:
        """Advance over ``dt_s`` (s) ending at ``t_s`` (s) with one IMU sample (FRD, rad/s and
        specific force m/s^2) and, when fresh, a magnetometer sample (FRD, gauss) and a
        barometric pressure altitude (m AMSL). ``None`` means "not fresh this step"."""
        has_mag = mag_frd_gauss is not None
        has_baro = pressure_alt_m is not None
        rej = _update_kernel(
            self._S, self._prm, float(t_s), float(dt_s),
            np.asarray(gyro_frd_rad_s, dtype=np.float64),
            np.asarray(accel_frd_m_s2, dtype=np.float64),
            np.asarray(mag_frd_gauss, dtype=np.float64) if has_mag else _NO_MAG, has_mag,
            float(pressure_alt_m) if has_baro else 0.0, has_baro,  # type: ignore[arg-type]
        )
        if rej:
            self.rejected_count += bin(rej).count("1")

    def step(
        self,
        t_s: float,
        dt_s: float,
        gyro_frd_rad_s: F64Array,
        accel_frd_m_s2: F64Array,
        mag_frd_gauss: F64Array | None,
        pressure_alt_m: float | None,
    ) -> int:
        """``update`` for a per-frame loop: the same numbers, one kernel call that also
        returns the status (``STATUS_INITIALIZED | STATUS_HEALTHY`` bits, plus the rejection
        bits). Arrays must be float64 (what ``MavCodec.parse_si`` gives); read the outputs
        through the live ``*_view`` arrays instead of the copying properties."""
        has_mag = mag_frd_gauss is not None
        has_baro = pressure_alt_m is not None
        st: int = step_kernel(
            self._S, self._prm, t_s, dt_s, gyro_frd_rad_s, accel_frd_m_s2,
            mag_frd_gauss if has_mag else _NO_MAG, has_mag,  # type: ignore[arg-type]
            pressure_alt_m if has_baro else 0.0, has_baro,  # type: ignore[arg-type]
        )
        if st & (REJECT_IMU | REJECT_MAG | REJECT_BARO):
            self.rejected_count += bin(st & 7).count("1")
        return st

    def kernel_arrays(self) -> tuple[F64Array, F64Array]:
        """``(state, parameters)``: the arrays ``step_kernel`` takes, for a caller that runs
        it inside its own kernel (``autopilot.frame``); only kernels write them."""
        return self._S, self._prm

    def views(self) -> tuple[F64Array, F64Array, F64Array, F64Array]:
        """Read-only live views ``(q_wxyz, ypr, ypr_rate, omega_frd)`` of the state: every
        update changes them in place (the properties return copies)."""
        ro = self._S.view()
        ro.flags.writeable = False
        return (ro[_Q:_Q + 4], ro[_YPR:_YPR + 3], ro[_YPRD:_YPRD + 3], ro[_W:_W + 3])

    def z_vz(self) -> tuple[float, float]:
        """``(z_ned_m, vz_ned_m_s)`` in one call."""
        S = self._S
        return float(S[_X]), float(S[_X + 1])

    # --- outputs (copies) ------------------------------------------------------------------
    @property
    def q_wxyz(self) -> F64Array:
        """Attitude quaternion (w, x, y, z), body FRD -> world NED."""
        return self._S[_Q:_Q + 4].copy()

    @property
    def ypr(self) -> F64Array:
        """``[psi, theta, phi]`` (rad)."""
        return self._S[_YPR:_YPR + 3].copy()

    @property
    def ypr_rate(self) -> F64Array:
        """``N(ypr) omega_frd`` (rad/s), eq. (1)."""
        return self._S[_YPRD:_YPRD + 3].copy()

    @property
    def omega_frd(self) -> F64Array:
        """Bias-corrected (optionally low-passed) body rates, FRD, rad/s."""
        return self._S[_W:_W + 3].copy()

    @property
    def gyro_bias_frd_rad_s(self) -> F64Array:
        """Estimated gyro bias, FRD, rad/s."""
        return self._S[_B:_B + 3].copy()

    @property
    def z_ned_m(self) -> float:
        """Down position relative to the initial (home) altitude, m."""
        return float(self._S[_X])

    @property
    def vz_ned_m_s(self) -> float:
        """Down velocity, m/s."""
        return float(self._S[_X + 1])

    @property
    def accel_bias_z_m_s2(self) -> float:
        """Estimated bias of the NED vertical acceleration, m/s^2."""
        return float(self._S[_X + 2])

    @property
    def reference_alt_m(self) -> float:
        """Pressure altitude (m AMSL) that ``z_ned_m = 0`` stands for."""
        return float(self._S[_REF])

    @property
    def initialized(self) -> bool:
        """Attitude and altitude have been initialised (maybe not yet settled)."""
        return bool(self._S[_ATT_INIT] != 0.0 and self._S[_ALT_INIT] != 0.0)

    @property
    def healthy(self) -> bool:
        """Settled, last update accepted and no input stale (ages at the last call)."""
        return bool(_healthy_kernel(self._S, self._prm))

    def state_vector(self) -> F64Array:
        """A copy of the whole internal state (for logs and tests)."""
        return self._S.copy()
