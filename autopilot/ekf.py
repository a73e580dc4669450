"""Error-state extended Kalman filter: IMU prediction, GPS, barometer and magnetometer fusion.

Rules kept here (``autopilot.estimator``'s, where they apply):

- Pure: ``step(t_s, dt_s, ...)`` takes time as an argument; one numba kernel call per frame
  (``ekf_step_kernel``) on two float64 arrays, the state ``E`` and the parameters ``prm``.
- Nominal state (20): quaternion (w, x, y, z) body FRD -> NED, velocity NED (m/s), position NED
  about home (m), gyro bias FRD (rad/s), accelerometer bias FRD (m/s^2), the GPS receiver's
  horizontal position error (N, E, m), the barometer's height error (m, up) and the GPS receiver's
  down position error (m). Error state (19): attitude error dtheta in body axes (``q_true = q (x)
  exp(dtheta)``), dv, dp, db_g, db_a, db_gps (N, E), db_baro, db_gps_d, with covariance P (19 x 19).
- The sensors' slow errors are states because they are not white: a receiver's position error
  wanders over minutes (multipath, ionosphere), and fused as white noise at 10 Hz it averages down
  in the filter while it does not in the truth, which made the filter ~50x overconfident in
  position. The GPS error is a first-order Gauss-Markov process per axis (time constant
  ``gps_bias_tau_s``; stationary variance the ``gps_bias_share`` of the receiver's accuracy,
  ``max(gps_pos_noise_m, eph)^2`` horizontally, ``max(1.5 gps_pos_noise_m, epv)^2`` vertically as
  EKF2's floor, the rest is the white per-sample noise). The barometer's height error is a random
  walk (``baro_bias_rw_m``, drift of temperature and weather); z = 0 is the height at the
  initialisation (known, PX4's origin: the vehicle boots at home), and the barometer's reference
  sample's noise is its first error. GPS height (``gps_hgt``, EKF2_GPS_CTRL bit 1; the barometer
  stays the height reference, EKF2_HGT_REF baro) measures the position plus the GPS down error:
  beside the barometer it makes the barometer's drift observable, as far as the receiver's slow
  error allows (an RTK receiver's centimetres: well; a standalone receiver's ~2 m: barely, and the
  filter knows it). The horizontal GPS error is not observable without a second position source: its
  state makes P honest. Jacobians: ``autopilot.ekf_generated`` (derived by ``autopilot.ekf_derive``
  with sympy from the models written there; tests compare them with finite differences of the
  functions here).
- Prediction from each IMU sample (gyro, specific force, the frame's dt): the nominal model of
  ``ekf_derive``; ``P <- F P F' + G Q G'`` with Q from the noise densities (gyro, accel) and the
  bias random walks.
- Fusion (sequential scalar updates, then the error is injected into the nominal state): barometric
  height ``-(pressure_alt - reference)`` (the reference is the first sample, so z = 0 at the
  initialisation altitude); magnetometer heading: the measured field rotated to NED with the
  estimate, its horizontal direction against the declination. Its Jacobian is taken at the field the
  filter predicts in the body (the earth field of ``mag_declination_rad`` and
  ``mag_inclination_rad``, the simulator's), not at the noisy sample: with the sample, H's tilt term
  carries the same horizontal noise as the innovation, ``H y`` has a non-zero mean (``m_D sigma^2 /
  m_H^3``) and a hover spent it on the tilt (0.056 rad after 100 s at rest with the LIS3MDL's 3.2
  mG). ``mag_type`` (EKF2_MAG_TYPE) chooses how it is fused: 1, PX4's "magnetic heading" (the
  default), corrects the yaw and not the tilt or the accelerometer bias (a disturbed field cannot
  tilt the estimate, and a hover cannot tell tilt from a horizontal accelerometer bias), with its
  whole Jacobian in S and P updated in Joseph form for that gain, so the filter stays consistent
  (``_fuse1_heading``); 0 corrects every state through the whole Jacobian (through the inclination
  the tilt too); 6: the field only initialises the yaw (indoors, with yaw from vision). GPS velocity
  (N, E, D) and position (N, E and, with ``gps_hgt``, D; the measurement is position + GPS error,
  one gated group) with a 3D fix (``fix_type >= 3``). An external position source (vision, motion
  capture: the simulator's ``--vision``, VISION_POSITION_ESTIMATE from a ground link;
  ``ekf_put_vision``) is fused as PX4's EKF2 does with EKF2_EV_CTRL: horizontal position (N, E),
  vertical position, yaw (``ev_ctrl`` bits 1, 2, 8), noise ``max(EKF2_EVP_NOISE, reported)``, its
  own gates, delayed by EKF2_EV_DELAY through the same buffer as GPS (``_vision``); a fused
  horizontal vision position aids navigation as GPS does (``nav_valid``, ``nav_lost`` count either).
  Vision measures the true position: neither the GPS error nor the barometer's drift is in its
  measurement (its own Jacobians, ``vision_hpos_jacobian``, ``vision_vpos_jacobian``), so beside GPS
  or the barometer it makes those errors observable.
- Measurement delay: a GPS sample is of its time of validity ``time_usec - gps_delay_s``. The filter
  keeps a ring buffer of the last ``NBUF`` frames (their IMU, magnetometer and barometer inputs and
  the state and P after each); a delayed sample is fused into the state of the newest frame at or
  before its time of validity, and the frames after it are run again from the buffer (prediction and
  their own fusions). The result equals the filter that got the sample at its time of validity
  (tested). A sample older than the buffer, or not newer than the last fused one, is rejected
  (``n_gps_old``). Why re-propagation and not EKF2's delayed horizon: the filter's state is of
  the frame's time, and at 10 Hz GPS and 0.15 s delay it costs ~1.5 extra predictions per frame
  (the controller's horizontal position and velocity are its output predictor's, below).
- Gating: each group (GPS position, GPS velocity, baro, heading) has a test ratio ``max_i y_i^2 /
  (gate^2 S_i)`` (``S_i`` the innovation variance, gate in standard deviations); a group above 1 is
  not fused and counted. The ratios are kept for ESTIMATOR_STATUS.
- Reset to GPS (EKF2's velocity and position reset after a timeout): the first sample of a GPS
  velocity or position group after nothing of it was fused for ``gps_timeout_s``, when it fails its
  gate, resets the velocity, or the horizontal position, to the sample (the position to ``gps -
  b_gps``, its error then ``-(b_gps error) - white noise``, which sets its P rows), counted in
  ``N_GPS_RESET``, bit GPS_RESET, the position's step kept (``S_RESET_D_NE``). So after an outage
  the filter takes GPS again however far it dead-reckoned. A GPS present and rejected is a
  divergence first (after ``diverge_time_s``: the supervisor lands) and is reset to after
  ``gps_reject_reset_s`` of continuous rejection (EKF2 resets after its timeout alone), so the
  landing ends where GPS says.
- Rejection: a non-finite ``t``/``dt``, gyro or accelerometer sample rejects the whole update (state
  unchanged, REJECT_IMU, ``healthy`` false until the next good one); a non-finite magnetometer,
  barometer or GPS sample only drops that sample (REJECT_MAG / REJECT_BARO / REJECT_GPS). Nothing
  non-finite ever enters the state.
- Initialisation: roll and pitch from the first finite accelerometer sample, yaw from the
  tilt-compensated magnetometer, height reference from the barometer (the last sample of each,
  held); position 0 with a large variance until GPS pulls it in.
- ``healthy``: initialised, ``settle_time_s`` since, the last update accepted, IMU, mag and baro
  younger than their stale timeouts. ``nav_valid``: healthy, and a GPS sample fused within
  ``gps_timeout_s``. ``nav_lost``: GPS was fused once, and not within ``gps_timeout_s`` (lost or
  rejected): the supervisor lands. Meanwhile the filter dead-reckons on the IMU; the first sample
  after that is fused or resets the filter to it, and nav is valid again. ``diverged``: one group's
  samples failed the gate without a pass for ``diverge_time_s``.
- Output predictor (EKF2's, EKF2_TAU_POS / EKF2_TAU_VEL): the horizontal position and velocity
  the controller flies on (``S_NAV_P_NE``, ``S_NAV_V_NE``) follow the filter's IMU prediction
  at once and its GPS and vision corrections with the time constants ``output_tau_pos_s`` and
  ``output_tau_vel_s``: each correction of a frame goes into an offset of the output from the
  state, which decays as ``exp(-dt / tau)``. After a reset the filter's corrections are
  samples of the receiver's white noise (0.1-0.2 m each at 10 Hz on an M9N); published as
  steps, each is a step of the desired tilt through the x/y loop's gains. A reset itself is
  published as a step (its step is the one ``S_RESET_D_NE`` reports), and so is the first
  correction after the navigation was not valid (the x/y loop flew on the observer and moves
  its setpoints by the estimate it finds, ``frame.xy_reset``): on those frames the offset takes
  nothing in. Tau 0: the output is the state. The filter's own state stays
  what LOCAL_POSITION_NED and ODOMETRY report.
- Outputs at ``autopilot.estimator``'s offsets (``S_OMEGA``, ``S_YPR``, ``S_YPR_RATE``, ``S_Z``,
  ``S_VZ``; q at 0), so the frame's controller stage reads either estimator's array alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from autopilot.ekf_generated import (
    baro_jacobian,
    gps_hgt_jacobian,
    gps_pos_jacobian,
    gps_vel_jacobian,
    mag_heading_jacobian,
    noise_jacobian,
    transition_jacobian,
    vision_hpos_jacobian,
    vision_vpos_jacobian,
    yaw_jacobian,
)
from autopilot.estimator import (
    REJECT_BARO,
    REJECT_IMU,
    REJECT_MAG,
    S_OMEGA,
    S_VZ,
    S_YPR,
    S_YPR_RATE,
    S_Z,
    STATUS_HEALTHY,
    STATUS_INITIALIZED,
    ZURICH_MAG_DECLINATION_RAD,
)
from protocols.geomag import home_magnetic_field
from protocols.kinematics import (
    N_from_ypr,
    R_ned_frd_from_quat_wxyz_into,
    quat_wxyz_from_ypr,
    wrap_pi,
)
from protocols.types import F64Array
from protocols.units import DEFAULT_HOME
from protocols.vehicle import GRAVITY_M_S2

ZURICH_MAG_INCLINATION_RAD = home_magnetic_field(DEFAULT_HOME).inclination_rad
"""Inclination (rad, down) of the simulator's earth field at the default home (the World
Magnetic Model's, ``protocols.geomag``, as ``simulator.sensors.ZURICH_MAG_FIELD_NED_GAUSS``;
a flight elsewhere takes both angles at its own home; tested equal)."""
NX, NE = 20, 19  # nominal state, error state
NW = 16  # process noises: gyro, accel, gyro bias, accel bias (3 each), GPS error (2), baro (1),
# GPS down error (1)

EV_CTRL_HPOS, EV_CTRL_VPOS, EV_CTRL_VEL, EV_CTRL_YAW = 1, 2, 4, 8
"""EKF2_EV_CTRL bits (PX4's): horizontal position, vertical position, velocity, yaw."""
EV_CTRL_SUPPORTED = EV_CTRL_HPOS | EV_CTRL_VPOS | EV_CTRL_YAW
"""The bits this filter fuses (VISION_POSITION_ESTIMATE carries no velocity)."""
MAG_TYPE_AUTO, MAG_TYPE_HEADING, MAG_TYPE_INIT = 0, 1, 6
"""EKF2_MAG_TYPE values (PX4's): the heading correcting every state (through the inclination
the tilt too); the heading correcting the yaw and not the tilt or the accelerometer bias
(PX4's "magnetic heading", the default: a disturbed field cannot tilt the estimate); the field
initialises the yaw and is not fused after (indoors, where steel disturbs it; yaw from
vision)."""
MAG_TYPES = (MAG_TYPE_AUTO, MAG_TYPE_HEADING, MAG_TYPE_INIT)
MAX_EV_POS_M = 1.0e5
"""A vision position farther than this from home on any axis (m) is refused as absurd."""


@dataclass(frozen=True)
class EkfConfig:
    """Noise model, gates and timeouts of the EKF. SI units; gates in standard deviations."""

    gyro_noise: float = 3.0e-4  # rad/s/sqrt(Hz)
    accel_noise: float = 5.0e-3  # m/s^2/sqrt(Hz)
    gyro_bias_rw: float = 1.0e-4  # rad/s^2/sqrt(Hz)
    accel_bias_rw: float = 6.0e-3  # m/s^3/sqrt(Hz)
    gps_pos_noise_m: float = 0.5  # lower bound of the GPS position 1-sigma (eph is used above)
    # share of the GPS position variance that is the receiver's slow error (the rest white):
    # 0.94 is the m9n class of simulator.sensors.GPS_RECEIVERS (1.2 m of 1.24 m)
    gps_bias_share: float = 0.94
    gps_bias_tau_s: float = 300.0  # its correlation time
    baro_bias_rw_m: float = 0.01  # m/sqrt(s), the barometer's height drift
    # a GPS group rejected this long while present is reset to (after the divergence
    # failsafe's diverge_time_s: the vehicle lands, and where GPS says)
    gps_reject_reset_s: float = 10.0
    gps_vel_noise_m_s: float = 0.1
    baro_noise_m: float = 0.15
    heading_noise_rad: float = 0.05
    gps_delay_s: float = 0.15  # time_usec - this = the GPS sample's time of validity
    gps_pos_gate: float = 5.0
    gps_vel_gate: float = 5.0
    baro_gate: float = 5.0
    heading_gate: float = 5.0
    gps_timeout_s: float = 5.0  # no GPS fused this long: nav not valid (lost)
    diverge_time_s: float = 5.0  # a group failing its gate this long: diverged
    settle_time_s: float = 3.0
    tilt_sigma0_rad: float = 0.05
    yaw_sigma0_rad: float = 0.6
    vel_sigma0_m_s: float = 0.5
    pos_sigma0_m: float = 10.0
    gyro_bias_sigma0_rad_s: float = 0.01
    accel_bias_sigma0_m_s2: float = 0.05
    mag_declination_rad: float = ZURICH_MAG_DECLINATION_RAD
    mag_inclination_rad: float = ZURICH_MAG_INCLINATION_RAD
    imu_timeout_s: float = 0.05
    mag_timeout_s: float = 0.5
    baro_timeout_s: float = 0.5
    gravity_m_s2: float = GRAVITY_M_S2
    ev_ctrl: int = EV_CTRL_HPOS | EV_CTRL_YAW  # EKF2_EV_CTRL: which vision parts are fused
    ev_delay_s: float = 0.05  # EKF2_EV_DELAY: a vision sample's stamp - this = its validity
    ev_pos_noise_m: float = 0.1  # EKF2_EVP_NOISE: lower bound of the vision position 1-sigma
    ev_yaw_noise_rad: float = 0.05  # EKF2_EVA_NOISE: lower bound of the vision yaw 1-sigma
    ev_pos_gate: float = 5.0  # EKF2_EVP_GATE
    ev_yaw_gate: float = 5.0  # EKF2_EVA_GATE
    mag_type: int = MAG_TYPE_HEADING  # EKF2_MAG_TYPE: how the magnetometer's heading is fused
    gps_hgt: int = 1  # EKF2_GPS_CTRL bit 1: 1 fuses the GPS height (the barometer stays the
    # reference: its drift becomes observable), 0 not
    output_tau_pos_s: float = 0.25  # EKF2_TAU_POS: the output predictor's position time
    # constant (s; 0: the controller flies on the filter's state)
    output_tau_vel_s: float = 0.25  # EKF2_TAU_VEL: its velocity time constant (s)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"EkfConfig.{f.name} must be finite, got {v}")
            if f.name not in ("mag_declination_rad", "mag_inclination_rad") and v < 0.0:
                raise ValueError(f"EkfConfig.{f.name} must be >= 0, got {v}")
        if not (0.0 <= self.gps_bias_share < 1.0 and self.gps_bias_tau_s > 0.0):
            raise ValueError("EkfConfig.gps_bias_share must be in [0, 1) and gps_bias_tau_s "
                             f"> 0, got {self.gps_bias_share}, {self.gps_bias_tau_s}")
        if self.gps_delay_s > MAX_DELAY_S:
            raise ValueError(f"EkfConfig.gps_delay_s must be <= {MAX_DELAY_S}, "
                             f"got {self.gps_delay_s}")
        if self.ev_delay_s > MAX_DELAY_S:
            raise ValueError(f"EkfConfig.ev_delay_s must be <= {MAX_DELAY_S}, "
                             f"got {self.ev_delay_s}")
        if self.mag_type not in MAG_TYPES:
            raise ValueError(f"EkfConfig.mag_type must be one of {MAG_TYPES} (automatic, "
                             f"heading, init only), got {self.mag_type}")
        if self.gps_hgt not in (0, 1):
            raise ValueError(f"EkfConfig.gps_hgt must be 0 or 1, got {self.gps_hgt}")
        if int(self.ev_ctrl) != self.ev_ctrl or int(self.ev_ctrl) & ~EV_CTRL_SUPPORTED:
            raise ValueError("EkfConfig.ev_ctrl must be a bitmask of 1 (horizontal position), "
                             f"2 (vertical position), 8 (yaw), got {self.ev_ctrl}")


NBUF = 160
"""Frames in the ring buffer (0.64 s at 250 Hz, 0.32 s at 500 Hz)."""
MAX_DELAY_S = 0.5

# --- layout of the state array E ------------------------------------------------------------
_OQ, _OBG = 0, 4  # outputs: q (w, x, y, z), gyro bias; then S_OMEGA, S_YPR, S_YPR_RATE, S_Z, S_VZ
_X = 20  # nominal state: q 20, v 24, p 27, b_g 30, b_a 33, b_gps 36, b_baro 38, b_gps_d 39
_XQ, _XV, _XP, _XBG, _XBA, _XBGPS, _XBB = _X, _X + 4, _X + 7, _X + 10, _X + 13, _X + 16, _X + 18
_XBGD = _X + 19
_P = _X + NX  # P, NE x NE row-major
_DX = _P + NE * NE  # the accumulated error of a fusion group
_F = _DX + NE  # scratch: F, G, F P, H, R
_G = _F + NE * NE
_FP = _G + NE * NW
_H = _FP + NE * NE
_RM = _H + NE
_K = _RM + 9  # bookkeeping
(_T_LAST, _T_IMU, _T_MAG, _T_BARO, _T_INIT, _T_GPS_FUSED, _T_GPS_TOV, _ATT_INIT, _LAST_OK,
 _AIDED, _REF, _HAS_MAG, _HAS_BARO, _MAG0, _MAG1, _MAG2, _PALT, _T_VEL_OK, _T_POS_OK,
 _GPS_BVAR, _RESET_DN, _RESET_DE, _GPS_BVAR_D, _GPS_INNOV_D) = range(_K, _K + 24)
# (_T_VEL_OK, _T_POS_OK: the last fusion of each GPS group; _GPS_BVAR: the GPS error's
# stationary variance, m^2, from the last sample's accuracy)
# (_RESET_DN, _RESET_DE: the last position reset's step of the estimate, N, E, m;
# _GPS_BVAR_D: the GPS down error's stationary variance, m^2; _GPS_INNOV_D: the last GPS
# height innovation, m down)
_RATIO = _K + 24  # test ratios: GPS position, GPS velocity, baro, heading
_INNOV = _RATIO + 4  # last innovations: pos N, E; vel N, E, D; height; heading
_FAIL0 = _INNOV + 7  # per group: first failure since the last pass (NaN: passing)
_FAIL1 = _FAIL0 + 4  # per group: the last failure
_N = _FAIL1 + 4  # counters
(N_PRED, N_REPLAY, N_GPS_FUSED, N_REJ_POS, N_REJ_VEL, N_REJ_BARO, N_REJ_MAG, N_GPS_OLD,
 N_BAD_GPS, N_BAD_MAG, N_BAD_BARO, N_BAD_IMU, N_GPS_RESET) = range(13)
_BUF_N, _BUF_HEAD, _STATUS = _N + 13, _N + 14, _N + 15
_RING = _N + 16
# a ring slot: t, dt, gyro, accel, has_mag, mag, has_baro, palt, then x and P after the frame
_SL_T, _SL_DT, _SL_GYRO, _SL_ACC, _SL_HM, _SL_MAG, _SL_HB, _SL_PALT, _SL_X = (
    0, 1, 2, 5, 8, 9, 12, 13, 14)
_SL_P = _SL_X + NX
_SL = _SL_P + NE * NE
# The external (vision) position source, after the ring: the sample put in and not yet taken
# (new, stamp s, p NED m, yaw rad, variances of p and yaw), bookkeeping (time of validity of
# the last fused sample, frame time of the last horizontal fusion, test ratios of position
# and yaw, innovations N, E, D, yaw), counters, then one vision slot per ring slot (parts
# fused: EV_CTRL bits, p, yaw, the position and yaw variances used).
_V = _RING + NBUF * _SL
_VI_NEW, _VI_T, _VI_P, _VI_YAW, _VI_VAR, _VI_VYAW = _V, _V + 1, _V + 2, _V + 5, _V + 6, _V + 9
_V_TOV, _V_FUSED_T, _V_RATIO, _V_INNOV = _V + 10, _V + 11, _V + 12, _V + 14
_V_N = _V + 18
(NV_FUSED, NV_REJ_POS, NV_REJ_YAW, NV_OLD, NV_BAD) = range(5)
_VRING = _V_N + 5
_VS_PARTS, _VS_P, _VS_YAW, _VS_RP, _VS_RY = 0, 1, 4, 5, 8
_VSL = 9
_OUT = _VRING + NBUF * _VSL  # the output predictor: its offsets from the state (p N, E; v N, E)
_OUT_OFS, _OUT_P, _OUT_V = _OUT, _OUT + 4, _OUT + 6  # then the outputs (p N, E; v N, E)
EKF_NS = _OUT + 8
"""Length of the EKF's state array."""
S_VIS_RATIOS, S_VIS_COUNTS = _V_RATIO, _V_N
"""Vision test ratios (position, yaw) and counters (NV_*)."""
S_P_NED, S_V_NED, S_COV = _XP, _XV, _P
"""Where the position (3, NED m), velocity (3, NED m/s) and P (NE x NE) sit in the array."""
S_RATIOS, S_COUNTS, S_STATUS, S_Q = _RATIO, _N, _STATUS, _XQ
S_RESET_D_NE = _RESET_DN
"""The last GPS position reset's step of the estimate (N, E, m; with the count
``S_COUNTS + N_GPS_RESET``): what a hold setpoint moves by to keep the vehicle still across
a reset, as PX4's ``vehicle_local_position.delta_xy``."""
S_NAV_P_NE, S_NAV_V_NE = _OUT_P, _OUT_V
"""The output predictor's horizontal position (N, E, m) and velocity (N, E, m/s): what the
closed x/y loop flies on."""
"""Test ratios (GPS position, GPS velocity, baro height, heading), the counters (N_*), the last
step's status bits, the nominal quaternion."""

# --- parameters -----------------------------------------------------------------------------
(_QG, _QA, _QBG, _QBA, _RGP, _RGV, _RB, _RH, _DELAY, _GP, _GV, _GB, _GH, _TOUT, _TDIV,
 _SETTLE, _S0T, _S0Y, _S0V, _S0P, _S0BG, _S0BA, _DECL, _TO_IMU, _TO_MAG, _TO_BARO,
 _GRAV, _GPS_SHARE, _GPS_TAU, _QBB, _RRESET) = range(31)
_EVCTRL, _EVDELAY, _REVP, _REVY, _GEVP, _GEVY, _MAGTYPE, _INCL, _GPSHGT = range(31, 40)
_TAUP, _TAUV = 40, 41
_NPRM = 42

# --- status bits (the estimator's below 32) -------------------------------------------------
REJECT_GPS = 32
GATE_GPS_POS, GATE_GPS_VEL, GATE_BARO, GATE_MAG = 64, 128, 256, 512
GPS_FUSED = 1024
NAV_VALID = 2048
DIVERGED = 4096
NAV_LOST = 8192
GPS_OLD = 16384
GPS_RESET = 32768
VIS_FUSED, GATE_VIS_POS, GATE_VIS_YAW, REJECT_VIS, VIS_OLD = (65536, 131072, 262144, 524288,
                                                              1048576)
_G_POS, _G_VEL, _G_BARO, _G_MAG = 0, 1, 2, 3
_GATE_BIT = (GATE_GPS_POS, GATE_GPS_VEL, GATE_BARO, GATE_MAG)


@njit(cache=True)
def _finite3(v: F64Array) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@njit(cache=True)
def quat_step(q: F64Array, r0: float, r1: float, r2: float, out: F64Array) -> None:
    """``out = normalise(q (x) dq(r))``, w >= 0, with ``dq`` of ``ekf_derive`` (the series to
    |r|^4; the exact form above |r| = 0.05 rad, where the series' error would exceed 1e-12)."""
    t2 = r0 * r0 + r1 * r1 + r2 * r2
    if t2 < 0.0025:
        c = 1.0 - t2 / 8.0 + t2 * t2 / 384.0
        s = 0.5 - t2 / 48.0 + t2 * t2 / 3840.0
    else:
        a = math.sqrt(t2)
        c = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    dw, dx, dy, dz = c, s * r0, s * r1, s * r2
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    nw = qw * dw - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * dw + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * dw + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * dw
    inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    if nw < 0.0:
        inv = -inv
    out[0] = nw * inv
    out[1] = nx * inv
    out[2] = ny * inv
    out[3] = nz * inv


@njit(cache=True)
def nominal_predict(x: F64Array, gyro: F64Array, acc: F64Array, dt: float, g: float,
                    phi: float, out: F64Array, R: F64Array) -> None:
    """The nominal prediction of ``ekf_derive`` (x and out: the 19 nominal states; ``phi =
    exp(-dt / tau)`` of the GPS error; ``R`` a (3, 3) scratch): ``out`` may be ``x``."""
    w0 = gyro[0] - x[10]
    w1 = gyro[1] - x[11]
    w2 = gyro[2] - x[12]
    f0 = acc[0] - x[13]
    f1 = acc[1] - x[14]
    f2 = acc[2] - x[15]
    R_ned_frd_from_quat_wxyz_into(x[0:4], R)
    h = 0.5 * dt * dt
    for i in range(3):
        a = R[i, 0] * f0 + R[i, 1] * f1 + R[i, 2] * f2 + (g if i == 2 else 0.0)
        v = x[4 + i]
        out[7 + i] = x[7 + i] + v * dt + a * h
        out[4 + i] = v + a * dt
    quat_step(x[0:4], w0 * dt, w1 * dt, w2 * dt, out[0:4])
    for i in range(10, 16):
        out[i] = x[i]
    out[16] = phi * x[16]
    out[17] = phi * x[17]
    out[18] = x[18]
    out[19] = phi * x[19]


@njit(cache=True)
def inject(x: F64Array, dx: F64Array) -> None:
    """``x <- x (+) dx``: ``q (x) exp(dtheta)`` (exact exponential), the rest added."""
    quat_step(x[0:4], dx[0], dx[1], dx[2], x[0:4])
    for i in range(3, NE):
        x[i + 1] += dx[i]


@njit(cache=True)
def heading(q: F64Array) -> float:
    """The 3-2-1 Euler yaw of q (rad)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@njit(cache=True)
def _predict_cov(E: F64Array, prm: F64Array, x: F64Array, gyro: F64Array, acc: F64Array,
                 dt: float, phi: float) -> None:
    """``P <- F P F' + G Q G'`` about the nominal ``x`` at the start of the step."""
    F = E[_F:_F + NE * NE].reshape(NE, NE)
    G = E[_G:_G + NE * NW].reshape(NE, NW)
    r0, r1, r2 = (gyro[0] - x[10]) * dt, (gyro[1] - x[11]) * dt, (gyro[2] - x[12]) * dt
    f0, f1, f2 = acc[0] - x[13], acc[1] - x[14], acc[2] - x[15]
    transition_jacobian(x[0], x[1], x[2], x[3], r0, r1, r2, f0, f1, f2, dt, phi, F)
    noise_jacobian(x[0], x[1], x[2], x[3], r0, r1, r2, f0, f1, f2, dt, phi, G)
    # (flat indices into E: a 2-D view of a slice costs a stride lookup per access)
    for i in range(NE):  # A = F P
        ai = _FP + i * NE
        for j in range(NE):
            E[ai + j] = 0.0
        for k in range(NE):
            fik = E[_F + i * NE + k]
            if fik != 0.0:
                pk = _P + k * NE
                for j in range(NE):
                    E[ai + j] += fik * E[pk + j]
    for j in range(NE):  # P = A F' (upper triangle), then mirrored
        fj = _F + j * NE
        for i in range(j + 1):
            s = 0.0
            ai = _FP + i * NE
            for k in range(NE):
                fjk = E[fj + k]
                if fjk != 0.0:
                    s += E[ai + k] * fjk
            E[_P + i * NE + j] = s
    qg = prm[_QG] * prm[_QG] / dt
    qa = prm[_QA] * prm[_QA] / dt
    qbg = prm[_QBG] * prm[_QBG] * dt
    qba = prm[_QBA] * prm[_QBA] * dt
    qgps = E[_GPS_BVAR] * (1.0 - phi * phi)  # exact discrete Gauss-Markov step
    qgpsd = E[_GPS_BVAR_D] * (1.0 - phi * phi)
    qbb = prm[_QBB] * prm[_QBB] * dt
    for k in range(NW):
        if k < 6:
            qk = qg if k < 3 else qa
        elif k < 12:
            qk = qbg if k < 9 else qba
        else:
            qk = qgps if k < 14 else (qbb if k == 14 else qgpsd)
        for i in range(NE):
            gi = E[_G + i * NW + k]
            if gi != 0.0:
                gq = gi * qk
                pi = _P + i * NE
                for j in range(i, NE):
                    E[pi + j] += gq * E[_G + j * NW + k]
    for i in range(NE):
        for j in range(i + 1, NE):
            E[_P + j * NE + i] = E[_P + i * NE + j]


@njit(cache=True)
def _fuse1(E: F64Array, y: float, r: float) -> None:
    """One scalar measurement with H in ``E[_H]``, innovation ``y`` (against the state before
    the group: the group's accumulated error is taken off) and noise variance ``r``."""
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    PH = E[_FP:_FP + NE]
    dx = E[_DX:_DX + NE]
    ye, S = _innovation_terms(E, y, r, PH)
    inv = 1.0 / S
    for i in range(NE):
        dx[i] += PH[i] * inv * ye
    for i in range(NE):
        ki = PH[i] * inv
        for j in range(i, NE):
            P[i, j] -= ki * PH[j]
    _floor_and_mirror(P)


@njit(cache=True)
def _innovation_terms(E: F64Array, y: float, r: float, PH: F64Array) -> tuple[float, float]:
    """For the H in ``E[_H]``: ``PH = P H'`` (into ``PH``), the innovation with the group's
    accumulated error taken off and ``S = H P H' + r``."""
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    H = E[_H:_H + NE]
    dx = E[_DX:_DX + NE]
    ye = y
    for i in range(NE):
        ye -= H[i] * dx[i]
    for i in range(NE):
        s = 0.0
        for j in range(NE):
            if H[j] != 0.0:
                s += P[i, j] * H[j]
        PH[i] = s
    S = r
    for i in range(NE):
        S += H[i] * PH[i]
    return ye, S


@njit(cache=True)
def _floor_and_mirror(P: F64Array) -> None:
    """P's diagonal floored at 1e-12 and its upper triangle (the one updated) mirrored."""
    for i in range(NE):
        if P[i, i] < 1e-12:
            P[i, i] = 1e-12
        for j in range(i + 1, NE):
            P[j, i] = P[i, j]


@njit(cache=True)
def _innov_var(E: F64Array, r: float) -> float:
    """``H P H' + r`` for the H in ``E[_H]``."""
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    H = E[_H:_H + NE]
    s = r
    for i in range(NE):
        if H[i] != 0.0:
            for j in range(NE):
                s += H[i] * P[i, j] * H[j]
    return s


@njit(cache=True)
def _row(E: F64Array, rows: int, i: int) -> None:
    """Row ``i`` of the (rows x NE) Jacobian in the scratch ``E[_F:]`` into ``E[_H]``."""
    o = _F + i * NE
    E[_H:_H + NE] = E[o:o + NE]


@njit(cache=True)
def _jac(E: F64Array, rows: int) -> F64Array:
    """The scratch for a (rows x NE) measurement Jacobian."""
    return E[_F:_F + rows * NE].reshape(rows, NE)


@njit(cache=True)
def _gate(E: F64Array, grp: int, ratio: float, t: float, live: bool) -> bool:
    """Keep the group's test ratio, track its failures (``live``); True: fuse."""
    E[_RATIO + grp] = ratio
    ok = ratio <= 1.0
    if live:
        if ok:
            E[_FAIL0 + grp] = math.nan
        else:
            if math.isnan(E[_FAIL0 + grp]):
                E[_FAIL0 + grp] = t
            E[_FAIL1 + grp] = t
    return ok


@njit(cache=True)
def _end_group(E: F64Array) -> None:
    """Inject the group's error into the nominal state, and move P to the error about the new
    nominal: ``P <- G P G'`` with ``G = I - [dtheta / 2]x`` on the attitude block."""
    dx = E[_DX:_DX + NE]
    inject(E[_X:_X + NX], dx)
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    a0, a1, a2 = 0.5 * dx[0], 0.5 * dx[1], 0.5 * dx[2]
    tmp = E[_FP:_FP + 3 * NE].reshape(3, NE)
    for k in range(NE):  # rows 0-2 of G P, G = [[1, a2, -a1], [-a2, 1, a0], [a1, -a0, 1]]
        p0, p1, p2 = P[0, k], P[1, k], P[2, k]
        tmp[0, k] = p0 + a2 * p1 - a1 * p2
        tmp[1, k] = -a2 * p0 + p1 + a0 * p2
        tmp[2, k] = a1 * p0 - a0 * p1 + p2
    for k in range(3, NE):
        for i in range(3):
            P[i, k] = tmp[i, k]
            P[k, i] = tmp[i, k]
    for i in range(3):
        t0, t1, t2 = tmp[i, 0], tmp[i, 1], tmp[i, 2]
        P[i, 0] = t0 + a2 * t1 - a1 * t2
        P[i, 1] = -a2 * t0 + t1 + a0 * t2
        P[i, 2] = a1 * t0 - a0 * t1 + t2
    dx[:] = 0.0


@njit(cache=True)
def _fuse_baro(E: F64Array, prm: F64Array, palt: float, t: float, live: bool) -> int:
    y = -(palt - E[_REF]) - (E[_XP + 2] - E[_XBB])
    r = prm[_RB] * prm[_RB]
    baro_jacobian(_jac(E, 1))
    _row(E, 1, 0)
    s = _innov_var(E, r)
    E[_INNOV + 5] = y
    g = prm[_GB]
    if not _gate(E, _G_BARO, y * y / (g * g * s), t, live):
        return GATE_BARO
    _fuse1(E, y, r)
    _end_group(E)
    return 0


@njit(cache=True)
def _fuse_mag(E: F64Array, prm: F64Array, mag: F64Array, t: float, live: bool) -> int:
    """The heading of the measured field rotated to NED against the declination. Its Jacobian
    is that of the field the filter predicts in the body, ``R' m_earth`` (declination and
    inclination): the measured field's noise must not enter H, since ``H y`` then has a
    non-zero mean (the tilt term of H carries the horizontal noise that y carries) and a
    hover spends it on the tilt. EKF2_MAG_TYPE heading (the default): the update corrects
    neither the tilt nor the accelerometer bias (``_fuse1_heading``); automatic: every state;
    init only: not fused."""
    if prm[_MAGTYPE] == MAG_TYPE_INIT:
        return 0
    q = E[_XQ:_XQ + 4]
    R = E[_RM:_RM + 9].reshape(3, 3)
    R_ned_frd_from_quat_wxyz_into(q, R)
    hx = R[0, 0] * mag[0] + R[0, 1] * mag[1] + R[0, 2] * mag[2]
    hy = R[1, 0] * mag[0] + R[1, 1] * mag[1] + R[1, 2] * mag[2]
    hz = R[2, 0] * mag[0] + R[2, 1] * mag[1] + R[2, 2] * mag[2]
    if hx * hx + hy * hy < 0.01 * (hx * hx + hy * hy + hz * hz):
        return 0  # (the field nearly along down in the estimate: no heading)
    y = wrap_pi(prm[_DECL] - math.atan2(hy, hx))
    ci = math.cos(prm[_INCL])
    mn, me, md = ci * math.cos(prm[_DECL]), ci * math.sin(prm[_DECL]), math.sin(prm[_INCL])
    b0 = R[0, 0] * mn + R[1, 0] * me + R[2, 0] * md  # the predicted body field, R' m_earth
    b1 = R[0, 1] * mn + R[1, 1] * me + R[2, 1] * md
    b2 = R[0, 2] * mn + R[1, 2] * me + R[2, 2] * md
    H = E[_H:_H + NE]
    mag_heading_jacobian(q[0], q[1], q[2], q[3], b0, b1, b2, H.reshape(1, NE))
    r = prm[_RH] * prm[_RH]
    s = _innov_var(E, r)
    E[_INNOV + 6] = y
    g = prm[_GH]
    if not _gate(E, _G_MAG, y * y / (g * g * s), t, live):
        return GATE_MAG
    if prm[_MAGTYPE] == MAG_TYPE_HEADING:
        _fuse1_heading(E, y, r, R[2, 0], R[2, 1], R[2, 2])
    else:
        _fuse1(E, y, r)
    _end_group(E)
    return 0


@njit(cache=True)
def _fuse1_heading(E: F64Array, y: float, r: float, d0: float, d1: float, d2: float) -> None:
    """The heading (H in ``E[_H]``, innovation ``y``, noise ``r``) as PX4's EKF2 fuses a
    magnetic heading: into the yaw, not the tilt. The gain is the Kalman gain ``P H' / S`` with
    its attitude part projected on the yaw axis (world down in body axes, ``d``) and its
    accelerometer-bias part zero (tilt and horizontal accelerometer bias are one unobservable
    direction in a hover: a heading error spent on either ends in the tilt). S keeps the whole
    H (the innovation does depend on the tilt through the inclination), and P is updated for
    that gain in Joseph form, ``(I - K H) P (I - K H)' + K r K' = P - K b' - b K' + S K K'``
    with ``b = P H'``: exact for any gain, so the filter stays consistent (a yaw-only
    Jacobian, or a zeroed gain with ``P - K H P``, is not)."""
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    b = E[_FP:_FP + NE]
    K = E[_FP + NE:_FP + 2 * NE]
    dx = E[_DX:_DX + NE]
    ye, S = _innovation_terms(E, y, r, b)
    for i in range(NE):
        K[i] = b[i] / S
    kd = K[0] * d0 + K[1] * d1 + K[2] * d2
    K[0], K[1], K[2] = kd * d0, kd * d1, kd * d2
    K[12] = K[13] = K[14] = 0.0
    for i in range(NE):
        dx[i] += K[i] * ye
    for i in range(NE):
        for j in range(i, NE):
            P[i, j] += S * K[i] * K[j] - K[i] * b[j] - b[i] * K[j]
    _floor_and_mirror(P)


@njit(cache=True)
def _fuse_gps(E: F64Array, prm: F64Array, p: F64Array, v: F64Array, eph: float,
              epv: float, t: float) -> int:
    """GPS velocity, then position (horizontal and, with ``gps_hgt``, the height), each
    gated as a group (or reset to the sample, ``_reset_vel`` / ``_reset_pos``, horizontal).
    The height's 1-sigma is ``max(1.5 gps_pos_noise_m, epv)`` (EKF2's vertical floor), shared
    between the white noise and the GPS down error as the horizontal's; an unknown epv
    (NaN) is 1.5 times the horizontal's."""
    st = 0
    rv = prm[_RGV] * prm[_RGV]
    sp = prm[_RGP]
    if math.isfinite(eph) and eph > sp:
        sp = eph
    spd = 1.5 * prm[_RGP]
    if math.isfinite(epv):
        if epv > spd:
            spd = epv
    else:
        spd = 1.5 * sp
    share = prm[_GPS_SHARE]
    rp = (1.0 - share) * sp * sp
    rpd = (1.0 - share) * spd * spd
    E[_GPS_BVAR] = share * sp * sp
    E[_GPS_BVAR_D] = share * spd * spd
    if E[_AIDED] == 0.0:  # the receiver's error, not correlated with anything yet
        _set_gps_error_var(E)
    ratio = 0.0
    gps_vel_jacobian(_jac(E, 3))
    for i in range(3):
        _row(E, 3, i)
        y = v[i] - E[_XV + i]
        E[_INNOV + 2 + i] = y
        ratio = max(ratio, y * y / (prm[_GV] * prm[_GV] * _innov_var(E, rv)))
    fresh = math.isnan(E[_FAIL0 + _G_VEL])  # (no failure streak before this sample)
    if _gate(E, _G_VEL, ratio, t, True):
        for i in range(3):
            _row(E, 3, i)
            _fuse1(E, v[i] - E[_XV + i], rv)
        _end_group(E)
        E[_T_VEL_OK] = t
        st |= GPS_FUSED
    elif ((fresh and t - E[_T_VEL_OK] > prm[_TOUT])
          or (not fresh and t - E[_FAIL0 + _G_VEL] >= prm[_RRESET])):
        _reset_vel(E, v, rv)
        E[_FAIL0 + _G_VEL] = math.nan
        E[_T_VEL_OK] = t
        st |= GPS_FUSED | GPS_RESET
    else:
        st |= GATE_GPS_VEL
    ratio = 0.0
    gps_pos_jacobian(_jac(E, 2))
    for i in range(2):
        _row(E, 2, i)
        y = p[i] - (E[_XP + i] + E[_XBGPS + i])
        E[_INNOV + i] = y
        ratio = max(ratio, y * y / (prm[_GP] * prm[_GP] * _innov_var(E, rp)))
    hgt = prm[_GPSHGT] != 0.0
    if hgt:
        gps_hgt_jacobian(E[_H:_H + NE].reshape(1, NE))
        y = p[2] - (E[_XP + 2] + E[_XBGD])
        E[_GPS_INNOV_D] = y
        ratio = max(ratio, y * y / (prm[_GP] * prm[_GP] * _innov_var(E, rpd)))
    fresh = math.isnan(E[_FAIL0 + _G_POS])
    if _gate(E, _G_POS, ratio, t, True):
        gps_pos_jacobian(_jac(E, 2))
        for i in range(2):
            _row(E, 2, i)
            _fuse1(E, p[i] - (E[_XP + i] + E[_XBGPS + i]), rp)
        if hgt:
            gps_hgt_jacobian(E[_H:_H + NE].reshape(1, NE))
            _fuse1(E, p[2] - (E[_XP + 2] + E[_XBGD]), rpd)
        _end_group(E)
        E[_T_POS_OK] = t
        st |= GPS_FUSED
    elif ((fresh and t - E[_T_POS_OK] > prm[_TOUT])
          or (not fresh and t - E[_FAIL0 + _G_POS] >= prm[_RRESET])):
        _reset_pos(E, p, rp)
        E[_FAIL0 + _G_POS] = math.nan
        E[_T_POS_OK] = t
        st |= GPS_FUSED | GPS_RESET
    else:
        st |= GATE_GPS_POS
    return st


@njit(cache=True)
def _set_gps_error_var(E: F64Array) -> None:
    """The GPS error's P rows (N, E, D): its stationary variance, no correlation."""
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    for i in (15, 16, 18):
        P[i, :] = 0.0
        P[:, i] = 0.0
        P[i, i] = E[_GPS_BVAR] if i < 18 else E[_GPS_BVAR_D]


@njit(cache=True)
def _reset_vel(E: F64Array, v: F64Array, rv: float) -> None:
    """The velocity set to the GPS sample's: its error is the sample's noise (variance rv),
    uncorrelated with the rest."""
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    for i in range(3):
        E[_XV + i] = v[i]
    for i in range(3, 6):
        P[i, :] = 0.0
        P[:, i] = 0.0
        P[i, i] = rv
    E[_N + N_GPS_RESET] += 1.0


@njit(cache=True)
def _reset_pos(E: F64Array, p: F64Array, rp: float) -> None:
    """The horizontal position set to the sample less the GPS error estimate: its error is
    ``-(the GPS error's error) - white noise``, so its P rows are the GPS error's negated, and
    its variance theirs plus ``rp``."""
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    for i in range(2):
        new = p[i] - E[_XBGPS + i]
        E[_RESET_DN + i] = new - E[_XP + i]
        E[_XP + i] = new
    for i in range(2):
        for k in range(NE):
            if k != 6 and k != 7:
                P[6 + i, k] = -P[15 + i, k]
                P[k, 6 + i] = P[6 + i, k]
    for i in range(2):
        for j in range(2):
            P[6 + i, 6 + j] = P[15 + i, 15 + j] + (rp if i == j else 0.0)
    E[_N + N_GPS_RESET] += 1.0


@njit(cache=True)
def _frame_update(E: F64Array, prm: F64Array, t: float, dt: float, gyro: F64Array,
                  acc: F64Array, has_mag: bool, mag: F64Array, has_baro: bool, palt: float,
                  live: bool) -> int:
    """Prediction over ``dt`` and the frame's baro and heading fusions; the gate bits."""
    x = E[_X:_X + NX]
    phi = math.exp(-dt / prm[_GPS_TAU])
    _predict_cov(E, prm, x, gyro, acc, dt, phi)
    nominal_predict(x, gyro, acc, dt, prm[_GRAV], phi, x, E[_RM:_RM + 9].reshape(3, 3))
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    for i in range(6, 9):  # bound the dead-reckoned position variance ((1 km)^2)
        if P[i, i] > 1e6:
            s = math.sqrt(1e6 / P[i, i])
            for j in range(NE):
                P[i, j] *= s
                P[j, i] *= s
    st = 0
    if has_baro:
        st |= _fuse_baro(E, prm, palt, t, live)
    if has_mag:
        st |= _fuse_mag(E, prm, mag, t, live)
    return st


@njit(cache=True)
def _slot(E: F64Array, back: int) -> int:
    """Start of the ring slot ``back`` frames before the newest."""
    k = (int(E[_BUF_HEAD]) - back) % NBUF
    return _RING + k * _SL


@njit(cache=True)
def _push(E: F64Array, t: float, dt: float, gyro: F64Array, acc: F64Array, has_mag: bool,
          mag: F64Array, has_baro: bool, palt: float) -> None:
    E[_BUF_HEAD] = (int(E[_BUF_HEAD]) + 1) % NBUF
    E[_BUF_N] = min(E[_BUF_N] + 1.0, float(NBUF))
    o = _slot(E, 0)
    E[o + _SL_T] = t
    E[o + _SL_DT] = dt
    for i in range(3):
        E[o + _SL_GYRO + i] = gyro[i]
        E[o + _SL_ACC + i] = acc[i]
        E[o + _SL_MAG + i] = mag[i] if has_mag else 0.0
    E[o + _SL_HM] = 1.0 if has_mag else 0.0
    E[o + _SL_HB] = 1.0 if has_baro else 0.0
    E[o + _SL_PALT] = palt if has_baro else 0.0
    E[_vslot(E, 0) + _VS_PARTS] = 0.0
    _save(E, o)


@njit(cache=True)
def _save(E: F64Array, o: int) -> None:
    E[o + _SL_X:o + _SL_X + NX] = E[_X:_X + NX]
    E[o + _SL_P:o + _SL_P + NE * NE] = E[_P:_P + NE * NE]


@njit(cache=True)
def _gps(E: F64Array, prm: F64Array, t: float, tov: float, p: F64Array, v: F64Array,
         eph: float, epv: float) -> int:
    """A GPS sample of time of validity ``tov`` at frame time ``t``: fused into the buffered
    state at ``tov`` and the frames after it run again; its status bits."""
    n = int(E[_BUF_N])
    if tov <= E[_T_GPS_TOV] or n == 0:
        return GPS_OLD
    back = 0
    while back < n and E[_slot(E, back) + _SL_T] > tov + 1e-7:
        back += 1
    if back == n:
        return GPS_OLD
    o = _slot(E, back)
    if back > 0:
        E[_X:_X + NX] = E[o + _SL_X:o + _SL_X + NX]
        E[_P:_P + NE * NE] = E[o + _SL_P:o + _SL_P + NE * NE]
    st = _fuse_gps(E, prm, p, v, eph, epv, t)
    _save(E, o)
    for b in range(back - 1, -1, -1):
        o = _slot(E, b)
        _frame_update(E, prm, E[o + _SL_T], E[o + _SL_DT], E[o + _SL_GYRO:o + _SL_GYRO + 3],
                      E[o + _SL_ACC:o + _SL_ACC + 3], E[o + _SL_HM] != 0.0,
                      E[o + _SL_MAG:o + _SL_MAG + 3], E[o + _SL_HB] != 0.0, E[o + _SL_PALT],
                      False)
        _fuse_vision(E, prm, b, False)
        _save(E, o)
        E[_N + N_REPLAY] += 1.0
    if st & GPS_FUSED:
        E[_T_GPS_TOV] = tov
    return st


@njit(cache=True)
def ekf_put_vision(E: F64Array, t_s: float, p_ned: F64Array, yaw: float, var_p: F64Array,
                   var_yaw: float) -> bool:
    """Hand the EKF an external (vision) sample for its next frame: its stamp ``t_s`` (s of
    the autopilot's clock; validity ``t_s - ev_delay_s``), position NED about home (m), yaw
    (rad, NaN: none), the source's variances (m^2, rad^2; NaN: unknown, the parameters are
    used). A non-finite or absurd (beyond ``MAX_EV_POS_M``, ``|yaw| > 2 pi``) position, stamp
    or variance is refused and counted (``NV_BAD``): False, nothing else changes."""
    ok = (math.isfinite(t_s) and _finite3(p_ned)
          and not (math.isinf(yaw) or abs(yaw) > 2.0 * math.pi))
    for i in range(3):
        ok = (ok and abs(p_ned[i]) <= MAX_EV_POS_M
              and not (math.isinf(var_p[i]) or var_p[i] < 0.0))
    ok = ok and not (math.isinf(var_yaw) or var_yaw < 0.0)
    if not ok:
        E[_V_N + NV_BAD] += 1.0
        return False
    E[_VI_NEW] = 1.0
    E[_VI_T] = t_s
    for i in range(3):
        E[_VI_P + i] = p_ned[i]
        E[_VI_VAR + i] = var_p[i]
    E[_VI_YAW] = yaw
    E[_VI_VYAW] = var_yaw
    return True


@njit(cache=True)
def _vslot(E: F64Array, back: int) -> int:
    """Start of the vision slot beside the ring slot ``back`` frames before the newest."""
    k = (int(E[_BUF_HEAD]) - back) % NBUF
    return _VRING + k * _VSL


@njit(cache=True)
def _ev_pos_row(E: F64Array, i: int) -> None:
    """H of the vision position axis ``i`` (NED) into ``E[_H]``: the true position's rows
    (``vision_hpos_jacobian`` north, east; ``vision_vpos_jacobian`` down), without the GPS
    error or the barometer's drift that the GPS and baro rows carry."""
    if i < 2:
        vision_hpos_jacobian(_jac(E, 2))
        _row(E, 2, i)
    else:
        vision_vpos_jacobian(_jac(E, 1))
        _row(E, 1, 0)


@njit(cache=True)
def _fuse_vision(E: F64Array, prm: F64Array, back: int, live: bool) -> int:
    """The vision sample kept beside the ring slot ``back`` (none: 0) fused into the current
    state: its position axes as one gated group, then its yaw (gated alone). Status bits."""
    o = _vslot(E, back)
    parts = int(E[o + _VS_PARTS])
    if parts == 0:
        return 0
    st = 0
    if parts & (EV_CTRL_HPOS | EV_CTRL_VPOS):
        i0 = 0 if parts & EV_CTRL_HPOS else 2
        i1 = 3 if parts & EV_CTRL_VPOS else 2
        g2 = prm[_GEVP] * prm[_GEVP]
        ratio = 0.0
        for i in range(i0, i1):
            _ev_pos_row(E, i)
            y = E[o + _VS_P + i] - E[_XP + i]
            E[_V_INNOV + i] = y
            ratio = max(ratio, y * y / (g2 * _innov_var(E, E[o + _VS_RP + i])))
        E[_V_RATIO] = ratio
        if ratio <= 1.0:
            for i in range(i0, i1):
                _ev_pos_row(E, i)
                _fuse1(E, E[o + _VS_P + i] - E[_XP + i], E[o + _VS_RP + i])
            _end_group(E)
            st |= VIS_FUSED
        else:
            st |= GATE_VIS_POS
    if parts & EV_CTRL_YAW:
        q = E[_XQ:_XQ + 4]
        y = wrap_pi(E[o + _VS_YAW] - heading(q))
        yaw_jacobian(q[0], q[1], q[2], q[3], E[_H:_H + NE].reshape(1, NE))
        r = E[o + _VS_RY]
        E[_V_INNOV + 3] = y
        ratio = y * y / (prm[_GEVY] * prm[_GEVY] * _innov_var(E, r))
        E[_V_RATIO + 1] = ratio
        if ratio <= 1.0:
            _fuse1(E, y, r)
            _end_group(E)
            st |= VIS_FUSED
        else:
            st |= GATE_VIS_YAW
    return st


@njit(cache=True)
def _vision(E: F64Array, prm: F64Array, t: float) -> int:
    """The vision sample put in (``ekf_put_vision``), at frame time ``t``: the parts
    EKF2_EV_CTRL asks for (yaw only when the sample has one), noise ``max(parameter,
    reported)``, fused into the buffered state at its time of validity and the frames after
    it run again (their own vision samples fused again), as a GPS sample is. Refused as old
    (``VIS_OLD``): not newer than the last fused vision sample, older than the last fused GPS
    sample (a replay from there would drop that GPS fusion), older than the buffer, or a
    second sample in one frame. Status bits."""
    E[_VI_NEW] = 0.0
    parts = int(prm[_EVCTRL]) & EV_CTRL_SUPPORTED
    if math.isnan(E[_VI_YAW]):
        parts &= ~EV_CTRL_YAW
    if parts == 0:
        return 0
    tov = E[_VI_T] - prm[_EVDELAY]
    n = int(E[_BUF_N])
    back = 0
    while back < n and E[_slot(E, back) + _SL_T] > tov + 1e-7:
        back += 1
    vo = _vslot(E, back)
    if (n == 0 or back == n or tov <= E[_V_TOV] or tov < E[_T_GPS_TOV]
            or E[vo + _VS_PARTS] != 0.0):
        E[_V_N + NV_OLD] += 1.0
        return VIS_OLD
    E[vo + _VS_PARTS] = float(parts)
    E[vo + _VS_YAW] = E[_VI_YAW]
    for i in range(3):
        E[vo + _VS_P + i] = E[_VI_P + i]
        rp = prm[_REVP] * prm[_REVP]
        vr = E[_VI_VAR + i]
        E[vo + _VS_RP + i] = vr if vr > rp else rp  # (NaN: the parameter)
    ry = prm[_REVY] * prm[_REVY]
    E[vo + _VS_RY] = E[_VI_VYAW] if E[_VI_VYAW] > ry else ry
    o = _slot(E, back)
    if back > 0:
        E[_X:_X + NX] = E[o + _SL_X:o + _SL_X + NX]
        E[_P:_P + NE * NE] = E[o + _SL_P:o + _SL_P + NE * NE]
    st = _fuse_vision(E, prm, back, True)
    _save(E, o)
    for b in range(back - 1, -1, -1):
        o = _slot(E, b)
        _frame_update(E, prm, E[o + _SL_T], E[o + _SL_DT], E[o + _SL_GYRO:o + _SL_GYRO + 3],
                      E[o + _SL_ACC:o + _SL_ACC + 3], E[o + _SL_HM] != 0.0,
                      E[o + _SL_MAG:o + _SL_MAG + 3], E[o + _SL_HB] != 0.0, E[o + _SL_PALT],
                      False)
        _fuse_vision(E, prm, b, False)
        _save(E, o)
        E[_N + N_REPLAY] += 1.0
    if st & VIS_FUSED:
        E[_V_TOV] = tov
        E[_V_N + NV_FUSED] += 1.0
        if parts & EV_CTRL_HPOS and not st & GATE_VIS_POS:
            E[_AIDED] = 1.0
            E[_V_FUSED_T] = t
    if st & GATE_VIS_POS:
        E[_V_N + NV_REJ_POS] += 1.0
    if st & GATE_VIS_YAW:
        E[_V_N + NV_REJ_YAW] += 1.0
    return st



@njit(cache=True)
def _init(E: F64Array, prm: F64Array, t: float, acc: F64Array) -> None:
    """Attitude from ``acc`` and the held magnetometer sample, height reference from the held
    barometer sample, P from the initial sigmas."""
    theta = math.atan2(acc[0], math.sqrt(acc[1] * acc[1] + acc[2] * acc[2]))
    phi = math.atan2(-acc[1], -acc[2])
    ypr = np.array([0.0, theta, phi])
    R = E[_RM:_RM + 9].reshape(3, 3)
    R_ned_frd_from_quat_wxyz_into(quat_wxyz_from_ypr(ypr), R)
    m0, m1, m2 = E[_MAG0], E[_MAG1], E[_MAG2]
    hx = R[0, 0] * m0 + R[0, 1] * m1 + R[0, 2] * m2
    hy = R[1, 0] * m0 + R[1, 1] * m1 + R[1, 2] * m2
    ypr[0] = wrap_pi(prm[_DECL] - math.atan2(hy, hx))
    q = E[_XQ:_XQ + 4]
    q[:] = quat_wxyz_from_ypr(ypr)
    if q[0] < 0.0:
        for i in range(4):
            q[i] = -q[i]
    E[_XV:_XBGD + 1] = 0.0
    E[_REF] = E[_PALT]
    P = E[_P:_P + NE * NE].reshape(NE, NE)
    P[:, :] = 0.0
    for i in range(3):
        P[i, i] = prm[_S0T] ** 2
        P[3 + i, 3 + i] = prm[_S0V] ** 2
        P[6 + i, 6 + i] = prm[_S0P] ** 2
        P[9 + i, 9 + i] = prm[_S0BG] ** 2
        P[12 + i, 12 + i] = prm[_S0BA] ** 2
    E[_GPS_BVAR] = prm[_GPS_SHARE] * prm[_RGP] ** 2
    E[_GPS_BVAR_D] = prm[_GPS_SHARE] * (1.5 * prm[_RGP]) ** 2
    _set_gps_error_var(E)  # (set again from the first GPS sample's accuracy)
    # yaw about world down, in body axes R' e3: P += (s_yaw^2 - s_tilt^2) d d'
    R = E[_RM:_RM + 9].reshape(3, 3)
    R_ned_frd_from_quat_wxyz_into(q, R)
    extra = prm[_S0Y] ** 2 - prm[_S0T] ** 2
    for i in range(3):
        for j in range(3):
            P[i, j] += extra * R[2, i] * R[2, j]
    # z = 0 is the height of the initialisation (PX4's origin): known; the barometer's
    # reference sample there has its noise, the barometer's first error
    P[8, 8] = 0.0
    P[17, 17] = prm[_RB] ** 2
    E[_ATT_INIT] = 1.0
    E[_T_INIT] = t
    E[_BUF_N] = 0.0


@njit(cache=True)
def _nav_output(E: F64Array, prm: F64Array, dt: float, pn: float, pe: float, vn: float,
                ve: float, reset: bool) -> None:
    """The output predictor over a frame of ``dt`` s (module doc): the state's horizontal
    position and velocity less their values after the frame's prediction (``pn``, ``pe``,
    ``vn``, ``ve``: this frame's corrections) go into the offsets, unless the frame reset
    the state; the offsets decay; the outputs are the state plus the offsets."""
    pred = (pn, pe, vn, ve)
    for i in range(4):
        k = (_XP + i) if i < 2 else (_XV + i - 2)
        tau = prm[_TAUP] if i < 2 else prm[_TAUV]
        o = E[_OUT_OFS + i]
        if not reset:
            o -= E[k] - pred[i]
        o = o * math.exp(-dt / tau) if tau > 0.0 else 0.0
        E[_OUT_OFS + i] = o
        E[_OUT_P + i] = E[k] + o


@njit(cache=True)
def _outputs(E: F64Array, gyro: F64Array) -> None:
    x = E[_X:_X + NX]
    for i in range(4):
        E[_OQ + i] = x[i]
    for i in range(3):
        E[_OBG + i] = x[10 + i]
        E[S_OMEGA + i] = gyro[i] - x[10 + i]
    w, qx, qy, qz = x[0], x[1], x[2], x[3]
    E[S_YPR + 2] = math.atan2(2.0 * (w * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    s = min(1.0, max(-1.0, 2.0 * (w * qy - qz * qx)))
    E[S_YPR + 1] = math.asin(s)
    E[S_YPR] = heading(x[0:4])
    if abs(math.cos(E[S_YPR + 1])) > 1e-6:
        N = N_from_ypr(E[S_YPR:S_YPR + 3])
        for i in range(3):
            E[S_YPR_RATE + i] = (N[i, 0] * E[S_OMEGA] + N[i, 1] * E[S_OMEGA + 1]
                                 + N[i, 2] * E[S_OMEGA + 2])
    E[S_Z] = x[9]
    E[S_VZ] = x[6]


@njit(cache=True)
def _status(E: F64Array, prm: F64Array) -> int:
    t = E[_T_LAST]
    st = 0
    if E[_ATT_INIT] != 0.0:
        st |= STATUS_INITIALIZED
    healthy = (E[_ATT_INIT] != 0.0 and t - E[_T_INIT] >= prm[_SETTLE] and E[_LAST_OK] != 0.0
               and t - E[_T_IMU] <= prm[_TO_IMU] and t - E[_T_MAG] <= prm[_TO_MAG]
               and t - E[_T_BARO] <= prm[_TO_BARO])
    if healthy:
        st |= STATUS_HEALTHY
    if E[_AIDED] != 0.0:
        if t - max(E[_T_GPS_FUSED], E[_V_FUSED_T]) <= prm[_TOUT]:
            if healthy:
                st |= NAV_VALID
        else:
            st |= NAV_LOST
    for g in range(4):
        if not math.isnan(E[_FAIL0 + g]) and E[_FAIL1 + g] - E[_FAIL0 + g] >= prm[_TDIV]:
            st |= DIVERGED
    return st


@njit(cache=True)
def ekf_step_kernel(E: F64Array, prm: F64Array, t: float, dt: float, gyro: F64Array,
                    acc: F64Array, mag: F64Array, has_mag: bool, palt: float, has_baro: bool,
                    gps_t: float, gps_p: F64Array, gps_v: F64Array, gps_eph: float,
                    gps_epv: float,
                    has_gps: bool) -> int:
    """One frame in place on ``E``: IMU sample (FRD, rad/s, m/s^2) over ``dt`` ending at ``t``
    (s), when fresh a magnetometer sample (FRD, gauss), a pressure altitude (m AMSL) and a GPS
    sample (its time_usec in s, position NED about home m, velocity NED m/s, eph = 1-sigma
    horizontal accuracy m, epv the vertical's (NaN: unknown); only with a 3D fix). Returns the
    status bits (REJECT_*, GATE_*, STATUS_INITIALIZED, STATUS_HEALTHY, GPS_FUSED, NAV_VALID,
    NAV_LOST, DIVERGED, GPS_OLD)."""
    if not (math.isfinite(t) and math.isfinite(dt) and dt > 0.0 and _finite3(gyro)
            and _finite3(acc)):
        E[_LAST_OK] = 0.0
        E[_N + N_BAD_IMU] += 1.0
        if math.isfinite(t):
            E[_T_LAST] = max(E[_T_LAST], t)
        st = REJECT_IMU | _status(E, prm)
        E[_STATUS] = st
        return st
    E[_T_LAST] = max(E[_T_LAST], t)
    st = 0
    if has_mag and not _finite3(mag):
        st |= REJECT_MAG
        E[_N + N_BAD_MAG] += 1.0
        has_mag = False
    if has_baro and not math.isfinite(palt):
        st |= REJECT_BARO
        E[_N + N_BAD_BARO] += 1.0
        has_baro = False
    if has_gps and not (math.isfinite(gps_t) and _finite3(gps_p) and _finite3(gps_v)):
        st |= REJECT_GPS
        E[_N + N_BAD_GPS] += 1.0
        has_gps = False
    E[_LAST_OK] = 1.0
    E[_T_IMU] = t
    if has_mag:
        E[_T_MAG] = t
        E[_HAS_MAG] = 1.0
        E[_MAG0], E[_MAG1], E[_MAG2] = mag[0], mag[1], mag[2]
    if has_baro:
        E[_T_BARO] = t
        E[_HAS_BARO] = 1.0
        E[_PALT] = palt
    if E[_ATT_INIT] == 0.0:
        fn = acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]
        if E[_HAS_MAG] != 0.0 and E[_HAS_BARO] != 0.0 and fn > 1e-12:
            _init(E, prm, t, acc)
            _push(E, t, dt, gyro, acc, False, mag, False, palt)
            _outputs(E, gyro)
            _nav_output(E, prm, dt, E[_XP], E[_XP + 1], E[_XV], E[_XV + 1], True)
        st |= _status(E, prm)
        E[_STATUS] = st
        return st
    st |= _frame_update(E, prm, t, dt, gyro, acc, has_mag, mag, has_baro, palt, True)
    E[_N + N_PRED] += 1.0
    _push(E, t, dt, gyro, acc, has_mag, mag, has_baro, palt)
    n_reset = E[_N + N_GPS_RESET]
    aided = (int(E[_STATUS]) & NAV_VALID) != 0  # (the last frame's)
    pn, pe, vn, ve = E[_XP], E[_XP + 1], E[_XV], E[_XV + 1]  # predicted: before GPS, vision
    if has_gps:
        g = _gps(E, prm, t, gps_t - prm[_DELAY], gps_p, gps_v, gps_eph, gps_epv)
        st |= g
        if g & GPS_FUSED:
            E[_AIDED] = 1.0
            E[_T_GPS_FUSED] = t
            E[_N + N_GPS_FUSED] += 1.0
        if g & GPS_OLD:
            E[_N + N_GPS_OLD] += 1.0
    if E[_VI_NEW] != 0.0:
        st |= _vision(E, prm, t)
    if st & GATE_GPS_POS:
        E[_N + N_REJ_POS] += 1.0
    if st & GATE_GPS_VEL:
        E[_N + N_REJ_VEL] += 1.0
    if st & GATE_BARO:
        E[_N + N_REJ_BARO] += 1.0
    if st & GATE_MAG:
        E[_N + N_REJ_MAG] += 1.0
    _outputs(E, gyro)
    _nav_output(E, prm, dt, pn, pe, vn, ve, E[_N + N_GPS_RESET] != n_reset or not aided)
    st |= _status(E, prm)
    E[_STATUS] = st
    return st


def ekf_params(c: EkfConfig, out: F64Array | None = None) -> F64Array:
    """The parameter array of ``c`` (written into ``out`` when given: a bound kernel keeps
    its array)."""
    prm = np.zeros(_NPRM) if out is None else out
    vals = {_QG: c.gyro_noise, _QA: c.accel_noise, _QBG: c.gyro_bias_rw,
            _QBA: c.accel_bias_rw, _RGP: c.gps_pos_noise_m, _RGV: c.gps_vel_noise_m_s,
            _RB: c.baro_noise_m, _RH: c.heading_noise_rad, _DELAY: c.gps_delay_s,
            _GP: c.gps_pos_gate, _GV: c.gps_vel_gate, _GB: c.baro_gate, _GH: c.heading_gate,
            _TOUT: c.gps_timeout_s, _TDIV: c.diverge_time_s, _SETTLE: c.settle_time_s,
            _S0T: c.tilt_sigma0_rad, _S0Y: c.yaw_sigma0_rad, _S0V: c.vel_sigma0_m_s,
            _S0P: c.pos_sigma0_m, _S0BG: c.gyro_bias_sigma0_rad_s,
            _S0BA: c.accel_bias_sigma0_m_s2, _DECL: c.mag_declination_rad,
            _TO_IMU: c.imu_timeout_s, _TO_MAG: c.mag_timeout_s, _TO_BARO: c.baro_timeout_s,
            _GRAV: c.gravity_m_s2, _GPS_SHARE: c.gps_bias_share, _GPS_TAU: c.gps_bias_tau_s,
            _QBB: c.baro_bias_rw_m, _RRESET: c.gps_reject_reset_s, _EVCTRL: c.ev_ctrl,
            _EVDELAY: c.ev_delay_s, _REVP: c.ev_pos_noise_m, _REVY: c.ev_yaw_noise_rad,
            _GEVP: c.ev_pos_gate, _GEVY: c.ev_yaw_gate, _MAGTYPE: c.mag_type,
            _INCL: c.mag_inclination_rad, _GPSHGT: c.gps_hgt, _TAUP: c.output_tau_pos_s,
            _TAUV: c.output_tau_vel_s}
    for k, v in vals.items():
        prm[k] = v
    return prm


_NO3 = np.zeros(3)


class Ekf:
    """The error-state EKF: attitude, velocity, position, gyro and accelerometer biases."""

    def __init__(self, config: EkfConfig | None = None) -> None:
        self.config = config if config is not None else EkfConfig()
        self._prm = ekf_params(self.config)
        self._E = np.zeros(EKF_NS)
        self.reset()

    def configure(self, config: EkfConfig) -> None:
        """New noise model, gates or timeouts, in place (the state is kept)."""
        self.config = config
        ekf_params(config, self._prm)

    def reset(self) -> None:
        """Forget everything: the next accelerometer sample after a magnetometer and a
        barometer sample re-initialises."""
        E = self._E
        E[:] = 0.0
        E[_OQ] = 1.0
        E[_XQ] = 1.0
        for k in (_T_LAST, _T_IMU, _T_MAG, _T_BARO, _T_INIT, _T_GPS_FUSED, _T_GPS_TOV,
                  _T_VEL_OK, _T_POS_OK, _V_TOV, _V_FUSED_T):
            E[k] = -math.inf
        E[_FAIL0:_FAIL0 + 4] = math.nan
        E[_BUF_HEAD] = NBUF - 1
        self.rejected_count = 0
        """Updates (or mag/baro samples) rejected as non-finite, as the frame counts them."""

    def step(self, t_s: float, dt_s: float, gyro_frd_rad_s: F64Array,
             accel_frd_m_s2: F64Array, mag_frd_gauss: F64Array | None = None,
             pressure_alt_m: float | None = None,
             gps: tuple[float, F64Array, F64Array, float]
             | tuple[float, F64Array, F64Array, float, float] | None = None) -> int:
        """One frame (``ekf_step_kernel``); ``gps`` = (time_usec in s, p_ned m, v_ned m/s,
        eph m[, epv m]) of a sample with a 3D fix (epv left out: unknown), None when none is
        fresh. The status bits."""
        has_mag = mag_frd_gauss is not None
        has_baro = pressure_alt_m is not None
        f = np.float64
        g_t, g_p, g_v, g_e = (gps[0:4] if gps is not None else (0.0, _NO3, _NO3, 0.0))
        g_ev = gps[4] if gps is not None and len(gps) > 4 else math.nan
        st: int = ekf_step_kernel(
            self._E, self._prm, float(t_s), float(dt_s), np.asarray(gyro_frd_rad_s, f),
            np.asarray(accel_frd_m_s2, f),
            np.asarray(mag_frd_gauss, f) if has_mag else _NO3, has_mag,
            float(pressure_alt_m) if has_baro else 0.0, has_baro,  # type: ignore[arg-type]
            float(g_t), np.asarray(g_p, f), np.asarray(g_v, f), float(g_e), float(g_ev),
            gps is not None)
        self.rejected_count += bin(st & 7).count("1")
        return st

    def put_vision(self, t_s: float, p_ned_m: F64Array, yaw_rad: float = math.nan,
                   var_p_m2: F64Array | None = None, var_yaw_rad2: float = math.nan) -> bool:
        """An external position (and yaw) sample for the next ``step`` (``ekf_put_vision``):
        stamp (s), p NED about home (m), yaw (rad, NaN: none), variances (NaN: unknown).
        False: refused (non-finite or absurd), counted in ``vision_count(NV_BAD)``."""
        f = np.float64
        vp = np.full(3, math.nan) if var_p_m2 is None else np.asarray(var_p_m2, f)
        return bool(ekf_put_vision(self._E, float(t_s), np.asarray(p_ned_m, f), float(yaw_rad),
                                   vp, float(var_yaw_rad2)))

    @property
    def vision_test_ratios(self) -> F64Array:
        """Last vision test ratios: position, yaw."""
        return self._E[_V_RATIO:_V_RATIO + 2].copy()

    def vision_count(self, which: int) -> int:
        """Vision counter ``NV_*``."""
        return int(self._E[_V_N + which])

    def kernel_arrays(self) -> tuple[F64Array, F64Array]:
        """``(state, parameters)``: the arrays ``ekf_step_kernel`` takes."""
        return self._E, self._prm

    def views(self) -> tuple[F64Array, F64Array, F64Array, F64Array]:
        """Read-only live views ``(q_wxyz, ypr, ypr_rate, omega_frd)``."""
        ro = self._E.view()
        ro.flags.writeable = False
        return (ro[_OQ:_OQ + 4], ro[S_YPR:S_YPR + 3], ro[S_YPR_RATE:S_YPR_RATE + 3],
                ro[S_OMEGA:S_OMEGA + 3])

    def z_vz(self) -> tuple[float, float]:
        return float(self._E[S_Z]), float(self._E[S_VZ])

    @property
    def q_wxyz(self) -> F64Array:
        return self._E[_XQ:_XQ + 4].copy()

    @property
    def ypr(self) -> F64Array:
        return self._E[S_YPR:S_YPR + 3].copy()

    @property
    def p_ned_m(self) -> F64Array:
        return self._E[_XP:_XP + 3].copy()

    @property
    def nav_p_ne_m(self) -> F64Array:
        """The output predictor's horizontal position (N, E, m): what the x/y loop flies on."""
        return self._E[_OUT_P:_OUT_P + 2].copy()

    @property
    def nav_v_ne_m_s(self) -> F64Array:
        """The output predictor's horizontal velocity (N, E, m/s)."""
        return self._E[_OUT_V:_OUT_V + 2].copy()

    @property
    def v_ned_m_s(self) -> F64Array:
        return self._E[_XV:_XV + 3].copy()

    @property
    def gps_error_ne_m(self) -> F64Array:
        """The GPS receiver's horizontal position error (N, E), m."""
        return self._E[_XBGPS:_XBGPS + 2].copy()

    @property
    def gps_error_d_m(self) -> float:
        """The GPS receiver's down position error, m."""
        return float(self._E[_XBGD])

    @property
    def baro_error_m(self) -> float:
        """The barometer's height error (up), m."""
        return float(self._E[_XBB])

    @property
    def gyro_bias_frd_rad_s(self) -> F64Array:
        return self._E[_XBG:_XBG + 3].copy()

    @property
    def accel_bias_frd_m_s2(self) -> F64Array:
        return self._E[_XBA:_XBA + 3].copy()

    @property
    def nominal(self) -> F64Array:
        """A copy of the nominal state (20)."""
        return self._E[_X:_X + NX].copy()

    @property
    def P(self) -> F64Array:
        """A copy of the error covariance (19 x 19)."""
        return self._E[_P:_P + NE * NE].reshape(NE, NE).copy()

    @property
    def test_ratios(self) -> F64Array:
        """Last test ratios: GPS position, GPS velocity, baro height, heading."""
        return self._E[_RATIO:_RATIO + 4].copy()

    def count(self, which: int) -> int:
        """Counter ``N_*``."""
        return int(self._E[_N + which])

    @property
    def initialized(self) -> bool:
        return bool(self._E[_ATT_INIT] != 0.0)

    def status(self) -> int:
        """The status bits at the last call's time (STATUS_HEALTHY, NAV_VALID, ...)."""
        return int(_status(self._E, self._prm))

    @property
    def healthy(self) -> bool:
        return bool(self.status() & STATUS_HEALTHY)

    def state_vector(self) -> F64Array:
        return self._E.copy()
