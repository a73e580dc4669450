"""Sensor models computed from the plant's truth: IMU, magnetometer, barometer, GPS, vision.

Rules kept here:

- Pure: no clocks, files or sockets. Time ``t_s`` is an argument; randomness only through the
  ``numpy.random.Generator`` handed to ``SensorSuite``. Every call uses the same number of
  normals (27) whatever sensors are fresh, so a seed reproduces a run exactly. The normals are
  drawn ahead in blocks (``_Z_BLOCK_SAMPLES`` calls' worth, one ``standard_normal`` call) and
  used in order: the values are exactly those of a draw per call (numpy fills a block
  element by element from the same stream), but the Generator's own state runs ahead of the
  suite's use, so do not share one Generator between the suite and anything else.
- Inputs are the plant's truth (NED world, FRD body, SI): ``p_ned``, ``v_ned``, ``q_wxyz`` (body
  FRD -> world NED), ``omega_frd`` and ``specific_force_frd = R^T (a_ned - g e3)``, what an ideal
  accelerometer reads (level at rest: ``(0, 0, -g)``).
- Accelerometer and gyroscope are sampled at every call (every frame). White noise is a
  continuous density ``N`` sampled over the interval ``dt`` since the previous call:
  per-sample standard deviation ``N * sqrt(1 / dt)`` = density x sqrt(rate). Biases are random
  walks ``b += K * sqrt(dt) * n`` (std after time t: ``K * sqrt(t)``) started from a turn-on
  bias drawn once at ``reset``.
- Magnetometer, barometer and GPS run at their own rates on a fixed time grid ``k / rate``;
  a sample is fresh when ``t_s`` enters a new grid cell. Between fresh samples their last value
  is held (what a register read returns), and ``fresh`` says which fields are new.
- Barometer: ISA troposphere (``protocols.units``, the one place of the formula) at
  ``home_alt_m - p_ned[2]`` metres AMSL.
- GPS, as a receiver behaves: a sample fresh at ``t`` (its grid, ``gps_rate_hz``) is the truth
  of ``t - gps_latency_s`` (linear between the two calls around it, from a ring buffer of the
  last calls' truth kept in the workspace) plus white noise on position and velocity plus a
  position bias that wanders as a first-order Gauss-Markov process per axis (stationary
  1-sigma ``gps_bias_sigma_*``, time constant ``gps_bias_time_constant_s``; exact
  discretisation ``b' = a b + sigma sqrt(1 - a^2) n``, ``a = exp(-dt / tau)``, ``dt`` between
  GPS samples; drawn from its stationary law at ``reset``). With it come the fix type (3D;
  0 inside the loss window ``[gps_loss_start_s, gps_loss_start_s + gps_loss_duration_s)``
  of simulator time, or with ``gps_loss_after_arming`` of the time since the first armed
  frame (``gps_loss_on_arming``: the simulator's ``--gps-loss``, so the loss falls in the
  flight however long the vehicle waited on the ground),
  where position and velocity are NaN: no measurement), the satellites visible (0 in the
  loss) and eph/epv, the 1-sigma accuracy of one horizontal axis / the vertical in cm
  (``sqrt(white^2 + bias^2)`` of the configured sigmas; 65535, unknown, in the loss). The
  white noise uses the call's normals like the other sensors; the bias has a stream of its
  own (a Generator spawned from the suite's at construction), so the GPS settings never move
  the other sensors' noise of a seed.

- Vision (an external position source, ``vision_sample_hz`` > 0): a sample fresh at ``t`` (its
  grid) is the truth position of ``t - vision_latency_s`` (the GPS's ring) plus white noise of
  ``vision_pos_sigma_m`` per axis, from a stream of its own (``rng.spawn``, after the GPS's):
  switching it on changes no other sensor's values of a seed.

Default (realistic) values and where they come from are beside each field of ``SensorConfig``;
``GPS_RECEIVERS`` holds the GPS figures of the receiver classes one can choose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from enum import IntFlag
from typing import Any

import numpy as np
from numba import njit
from numba.extending import register_jitable

from protocols import units
from protocols.geomag import home_magnetic_field
from protocols.kinematics import R_ned_frd_from_quat_wxyz
from protocols.types import F64Array


class Fresh(IntFlag):
    """Which fields of a ``SensorSample`` were measured at its ``t_s`` (the rest are held)."""

    ACCEL = 1
    GYRO = 2
    MAG = 4
    BARO = 8  # abs_pressure_pa, pressure_alt_m, temperature_degc
    GPS = 16
    VISION = 32


_DEG = math.pi / 180.0
_UG = 1.0e-6 * units.G0_M_S2  # one micro-g in m/s^2 (datasheets use standard gravity)

# Earth field at PX4 SITL's default home (Zurich, 47.3977 N, 8.5456 E, 488 m), gauss, NED, by
# the World Magnetic Model (``protocols.geomag``): about (0.215, 0.013, 0.432) G, declination
# +3.4 deg, inclination 63.5 deg. ``python -m simulator`` takes the field at its ``--home``.
ZURICH_MAG_FIELD_NED_GAUSS = home_magnetic_field(units.DEFAULT_HOME).field_ned_gauss


MAX_GPS_LATENCY_S = 1.0
MAX_VISION_HZ = 250.0
GPS_ACCURACY_UNKNOWN = 65535
"""eph/epv of a sample without a fix (MAVLink's UINT16_MAX: unknown)."""

GPS_RECEIVERS: dict[str, dict[str, Any]] = {
    # u-blox NEO-M9N datasheet (UBX-19014285): horizontal position accuracy 1.5 m CEP (PVT, 24 h
    # static), velocity 0.05 m/s (50 %). CEP 1.5 m is a 1-sigma of 1.27 m per axis, nearly all
    # of it slow (multipath, ionosphere): 0.3 m of it white here, 1.2 m the Gauss-Markov bias;
    # the vertical about 1.7x the horizontal (the datasheet gives none). Time constant of the
    # slow error: minutes (satellite geometry); 300 s assumed.
    "m9n": dict(gps_pos_sigma_ne_m=0.3, gps_pos_sigma_d_m=0.5, gps_bias_sigma_ne_m=1.2,
                gps_bias_sigma_d_m=2.0, gps_bias_time_constant_s=300.0,
                gps_vel_sigma_ne_m_s=0.05, gps_vel_sigma_d_m_s=0.08),
    # u-blox ZED-F9P datasheet (UBX-17051259), RTK fixed: 0.01 m + 1 ppm CEP horizontal (and
    # R50 vertical), velocity 0.05 m/s: centimetre white noise, a centimetre slow error.
    "rtk": dict(gps_pos_sigma_ne_m=0.01, gps_pos_sigma_d_m=0.015, gps_bias_sigma_ne_m=0.01,
                gps_bias_sigma_d_m=0.02, gps_bias_time_constant_s=60.0,
                gps_vel_sigma_ne_m_s=0.05, gps_vel_sigma_d_m_s=0.08),
}
"""GPS figures of receiver classes (``SensorConfig.with_gps_receiver``); the default
``SensorConfig`` is "m9n"."""


def _accuracy_cm(white_m: float, bias_m: float) -> int:
    return min(GPS_ACCURACY_UNKNOWN - 1, round(100.0 * math.hypot(white_m, bias_m)))


def _is_real(v: object) -> bool:
    """A finite number; not a bool."""
    return (isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
            and math.isfinite(v))


_M9N = GPS_RECEIVERS["m9n"]


@dataclass(frozen=True)
class SensorConfig:
    """Noise, bias and rate parameters of the sensor suite (SI units, gauss for the field).

    The default is realistic; ``SensorConfig.ideal()`` returns exact truth (for the paper).
    """

    # --- gyroscope: TDK InvenSense ICM-42688-P datasheet (DS-000347), Table 1 "Gyroscope
    # specifications": rate noise spectral density 0.0028 deg/s/sqrt(Hz); zero-rate output
    # (board level) +-0.5 deg/s, used here as the 1-sigma turn-on bias. The datasheet gives no
    # bias instability / random walk; K below is of the order found for MEMS gyros of this
    # class by Allan variance and to PX4's classic Gazebo IMU plugin default (3.8785e-5
    # rad/s^2/sqrt(Hz), twice the ADIS16448 figure): 1-sigma drift ~0.06 deg/s after 10 min.
    gyro_noise_density: float = 0.0028 * _DEG  # rad/s/sqrt(Hz)
    gyro_bias_random_walk: float = 4.0e-5  # rad/s^2/sqrt(Hz) = rad/s/sqrt(s)
    gyro_turn_on_bias_sigma: float = 0.5 * _DEG  # rad/s
    # --- accelerometer: ICM-42688-P datasheet, Table 2 "Accelerometer specifications": noise
    # spectral density 70 ug/sqrt(Hz). Zero-g offset +-20 mg board level; that raw value would
    # tilt "level" by up to 1.1 deg (unobservable at rest), so the turn-on bias is the residual
    # after the usual six-face calibration (~2 mg). Random walk: half of PX4's classic Gazebo
    # IMU plugin default (6e-3 m/s^3/sqrt(Hz), twice the ADIS16448 figure), i.e. the ADIS value.
    accel_noise_density: float = 70.0 * _UG  # m/s^2/sqrt(Hz)
    accel_bias_random_walk: float = 3.0e-3  # m/s^3/sqrt(Hz)
    accel_turn_on_bias_sigma: float = 2.0e-3 * units.G0_M_S2  # m/s^2
    # --- magnetometer: ST LIS3MDL datasheet, Table 3 "Sensor characteristics": RMS noise
    # 3.2 mgauss (X, Y) at +-4 gauss, ultra-high-performance mode (per sample, at its ODR).
    # Turn-on bias: hard-iron residual after calibration; slow random walk (temperature).
    mag_field_ned_gauss: tuple[float, float, float] = ZURICH_MAG_FIELD_NED_GAUSS
    mag_noise_sigma_gauss: float = 3.2e-3  # gauss per sample
    mag_bias_random_walk: float = 1.0e-5  # gauss/sqrt(s)
    mag_turn_on_bias_sigma: float = 2.0e-3  # gauss
    mag_rate_hz: float = 100.0
    # --- barometer: TE MS5611-01BA03 datasheet, "Operating range / Resolution RMS" table: 0.012
    # mbar (1.2 Pa, ~0.1 m) at OSR 4096 and 0.002 degC; absolute accuracy +-1.5 mbar, of which a
    # third is used as the 1-sigma turn-on offset. The slow drift (self-heating, weather) is a
    # random walk of ~0.8 Pa (~7 cm) per minute.
    baro_noise_sigma_pa: float = 1.2  # Pa per sample
    baro_bias_random_walk: float = 0.1  # Pa/sqrt(s)
    baro_turn_on_bias_sigma_pa: float = 50.0  # Pa
    temperature_noise_sigma_degc: float = 0.002
    baro_rate_hz: float = 50.0
    home_alt_m: float = units.DEFAULT_HOME.alt_m  # m AMSL of p_ned = 0 (PX4 SITL: 488 m)
    # --- GPS: a standalone u-blox NEO-M9N class receiver in open sky (GPS_RECEIVERS["m9n"],
    # where the source of each figure is given). Latency and rate as PX4 and ArduPilot SITL model
    # them (gazebo GPS plugin gps_delay 0.12 s, ArduPilot SIM_GPS_LAG_MS 100 ms; 5-10 Hz).
    gps_pos_sigma_ne_m: float = _M9N["gps_pos_sigma_ne_m"]  # white, per sample, m
    gps_pos_sigma_d_m: float = _M9N["gps_pos_sigma_d_m"]
    # Gauss-Markov position bias, stationary 1-sigma, m
    gps_bias_sigma_ne_m: float = _M9N["gps_bias_sigma_ne_m"]
    gps_bias_sigma_d_m: float = _M9N["gps_bias_sigma_d_m"]
    gps_bias_time_constant_s: float = _M9N["gps_bias_time_constant_s"]
    gps_vel_sigma_ne_m_s: float = _M9N["gps_vel_sigma_ne_m_s"]  # white, per sample, m/s
    gps_vel_sigma_d_m_s: float = _M9N["gps_vel_sigma_d_m_s"]
    gps_rate_hz: float = 10.0
    gps_latency_s: float = 0.15  # a sample sent at t is the truth of t - latency
    gps_satellites: int = 10  # satellites visible with a fix (PX4 SITL sends 10)
    gps_loss_start_s: float = 0.0  # loss window [start, start + duration), sim time, s
    gps_loss_duration_s: float = 0.0  # 0: no loss
    gps_loss_after_arming: bool = False  # the window counted from the first armed frame
    # --- external position source (vision / motion capture, indoor): the truth position of
    # ``t - vision_latency_s`` plus white noise per axis, at ``vision_sample_hz`` (0: none).
    # Motion-capture systems give ~1 mm at 100-250 Hz with 5-20 ms latency; visual-inertial
    # odometry a few cm at 30 Hz with 30-100 ms; the default is between the two.
    vision_sample_hz: float = 0.0
    vision_latency_s: float = 0.05
    vision_pos_sigma_m: float = 0.02  # white, per sample and axis, m
    # dt assumed for the first IMU sample (there is no previous call to measure it from).
    imu_rate_hz: float = 500.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "gps_loss_after_arming":
                if not isinstance(v, bool):
                    raise ValueError(f"SensorConfig.gps_loss_after_arming must be a bool, got "
                                     f"{v!r}")
                continue
            if f.name == "mag_field_ned_gauss":
                if len(v) != 3 or not all(_is_real(x) for x in v):
                    raise ValueError("mag_field_ned_gauss must be three finite numbers")
                continue
            if not _is_real(v) or (v < 0.0 and f.name != "home_alt_m"):
                raise ValueError(f"SensorConfig.{f.name} must be finite and >= 0, got {v!r}")
            if f.name.endswith("_rate_hz") and v <= 0.0:
                raise ValueError(f"SensorConfig.{f.name} must be > 0, got {v}")
        if not self.gps_bias_time_constant_s > 0.0:
            raise ValueError("SensorConfig.gps_bias_time_constant_s must be > 0, got "
                             f"{self.gps_bias_time_constant_s}")
        if self.vision_latency_s > MAX_GPS_LATENCY_S or self.vision_sample_hz > MAX_VISION_HZ:
            raise ValueError(f"SensorConfig.vision_latency_s must be in [0, {MAX_GPS_LATENCY_S:g}]"
                             f" s and vision_sample_hz in [0, {MAX_VISION_HZ:g}] Hz, got "
                             f"{self.vision_latency_s}, {self.vision_sample_hz}")
        if self.gps_latency_s > MAX_GPS_LATENCY_S:
            raise ValueError(f"SensorConfig.gps_latency_s must be in [0, {MAX_GPS_LATENCY_S:g}] "
                             f"s, got {self.gps_latency_s}")
        if not (isinstance(self.gps_satellites, int | np.integer)
                and 0 <= self.gps_satellites <= 255):
            raise ValueError(f"SensorConfig.gps_satellites must be an integer in [0, 255], got "
                             f"{self.gps_satellites!r}")

    @classmethod
    def ideal(cls, **overrides: float) -> SensorConfig:
        """No noise, no bias, no GPS latency: every fresh field is exact truth (reproducing the
        paper)."""
        zero: dict[str, Any] = {name: 0.0 for name in _NOISE_FIELDS}
        zero["gps_latency_s"] = 0.0
        zero["vision_latency_s"] = 0.0
        zero.update(overrides)
        return replace(cls(), **zero)

    def with_gps_receiver(self, name: str) -> SensorConfig:
        """This configuration with the GPS figures of ``GPS_RECEIVERS[name]``."""
        if name not in GPS_RECEIVERS:
            raise ValueError(f"GPS receiver must be one of {sorted(GPS_RECEIVERS)}, got {name!r}")
        return replace(self, **GPS_RECEIVERS[name])

    @property
    def gps_eph_cm(self) -> int:
        """1-sigma accuracy of one horizontal position axis, cm (HIL_GPS eph; not a DOP)."""
        return _accuracy_cm(self.gps_pos_sigma_ne_m, self.gps_bias_sigma_ne_m)

    @property
    def gps_epv_cm(self) -> int:
        """1-sigma accuracy of the vertical position, cm (HIL_GPS epv; not a DOP)."""
        return _accuracy_cm(self.gps_pos_sigma_d_m, self.gps_bias_sigma_d_m)


_NOISE_FIELDS = tuple(
    f.name
    for f in fields(SensorConfig)
    if any(k in f.name for k in ("noise", "random_walk", "bias_sigma", "_sigma_"))
)
"""Every noise and bias parameter: what ``SensorConfig.ideal`` sets to zero."""


@dataclass(frozen=True, slots=True)
class SensorSample:
    """One call's measurements. FRD body, NED world, SI units (field in gauss).

    Fields not set in ``fresh`` hold the value of their last fresh sample.
    """

    t_s: float
    accel_frd_m_s2: F64Array  # specific force, m/s^2 (level at rest: (0, 0, -g))
    gyro_frd_rad_s: F64Array
    mag_frd_gauss: F64Array
    abs_pressure_pa: float
    pressure_alt_m: float  # ISA pressure altitude of abs_pressure_pa, m AMSL
    temperature_degc: float
    gps_p_ned_m: F64Array  # of t_s - gps_latency_s; NaN without a fix
    gps_v_ned_m_s: F64Array
    fresh: int  # bit set of ``Fresh`` (a plain int: IntFlag arithmetic is slow per step)
    vision_p_ned_m: F64Array | None = None  # of t_s - vision_latency_s (Fresh.VISION)
    gps_fix_type: int = 0  # 3: 3D fix, 0: none (the loss window)
    gps_satellites: int = 0
    gps_eph_cm: int = GPS_ACCURACY_UNKNOWN  # 1-sigma of one horizontal axis, cm
    gps_epv_cm: int = GPS_ACCURACY_UNKNOWN  # 1-sigma vertical, cm


# Layout of the normal draw of one call (fixed length: determinism does not depend on rates).
_Z_GYRO, _Z_GYRO_RW, _Z_ACC, _Z_ACC_RW, _Z_MAG, _Z_MAG_RW = 0, 3, 6, 9, 12, 15
_Z_BARO, _Z_BARO_RW, _Z_TEMP, _Z_GPS = 18, 19, 20, 21
_NZ = 27
# Bias state layout.
_B_GYRO, _B_ACC, _B_MAG, _B_BARO = 0, 3, 6, 9
_NB = 10
# Parameter vector layout.
(_P_GND, _P_GRW, _P_AND, _P_ARW, _P_MN, _P_MRW, _P_BN, _P_BRW, _P_TN,
 _P_GPN, _P_GPD, _P_GVN, _P_GVD, _P_MF) = range(14)
_NP = 17


# Layout of the held-output buffer: accel, gyro, mag, gps position, gps velocity, baro, then
# the GPS fix type, satellites, eph and epv (cm).
_O_ACC, _O_GYRO, _O_MAG, _O_GPS_P, _O_GPS_V = 0, 3, 6, 9, 12
_O_PRESSURE, _O_PRESSURE_ALT, _O_TEMPERATURE = 15, 16, 17
_O_GPS_FIX, _O_GPS_SATS, _O_GPS_EPH, _O_GPS_EPV = 18, 19, 20, 21
_NO = 22
# Schedule and scalar parameters (after the 17 noise parameters of ``prm``), then the GPS's.
_P_IMU_RATE, _P_MAG_RATE, _P_BARO_RATE, _P_GPS_RATE, _P_HOME_ALT = 17, 18, 19, 20, 21
(_P_GPS_BIAS_NE, _P_GPS_BIAS_D, _P_GPS_TAU, _P_GPS_LATENCY, _P_GPS_SATS, _P_GPS_EPH,
 _P_GPS_EPV, _P_GPS_LOSS_T0, _P_GPS_LOSS_T1) = range(22, 31)
# the loss window counted from arming (1.0) or not; its start and duration, s
_P_GPS_LOSS_ARM, _P_GPS_LOSS_START, _P_GPS_LOSS_DUR = 31, 32, 33
_NPW = 34
# Suite state: previous t (NaN before the first call), last grid index of mag/baro/gps, next
# unused normal in the block buffer; next unused normal of the GPS bias block, the ring's
# newest entry and its number of entries, the GPS samples whose delayed truth was older than
# the ring held, the time of the last GPS sample (NaN before the first).
_S_T_PREV, _S_TICK_MAG, _S_TICK_BARO, _S_TICK_GPS, _S_ZPOS = 0, 1, 2, 3, 4
_S_GZPOS, _S_RING_HEAD, _S_RING_COUNT, _S_GPS_SHORT, _S_T_GPS = 5, 6, 7, 8, 9
_NS = 10
_Z_BLOCK_SAMPLES = 64  # calls' worth of normals per draw from the Generator
_NGZ = 3  # normals of the GPS bias stream per GPS sample
_NGB = 3  # GPS bias, NED, m
_RING = 7  # one ring entry: t, p_ned, v_ned
# One workspace array: prm | bias | out | state | GPS bias | block of normals | block of the GPS
# bias's normals | ring of truth (one kernel argument).
_W_PRM, _W_BIAS, _W_OUT, _W_ST = 0, _NPW, _NPW + _NB, _NPW + _NB + _NO
_W_GBIAS = _W_ST + _NS
_W_Z = _W_GBIAS + _NGB
_W_GZ = _W_Z + _NZ * _Z_BLOCK_SAMPLES + _NB
# The vision source: rate, latency, sigma, grid index, next unused normal of its block,
# the sample (p_ned, m), then its block of normals (a stream of its own).
_W_VIS = _W_GZ + _NGZ * _Z_BLOCK_SAMPLES + _NGB
_V_RATE, _V_LAT, _V_SIG, _V_TICK, _V_ZPOS, _V_OUT, _V_Z = 0, 1, 2, 3, 4, 5, 8
_NVZ = 3  # normals per vision sample
_W_RING = _W_VIS + _V_Z + _NVZ * _Z_BLOCK_SAMPLES
W_VIS_P, W_VIS_SIGMA = _W_VIS + _V_OUT, _W_VIS + _V_SIG
"""Where a fused kernel finds the latest vision sample (p_ned, m) and the vision noise's
1-sigma (m) in the workspace."""
SAMPLE_BAD_DT = -1  # ``sample_kernel``: t_s did not increase
# Where a fused kernel finds the held outputs in the workspace: accel, gyro, mag (9 values from
# W_OUT), GPS position and velocity (O_GPS_P..+6), then pressure (Pa), pressure altitude (m),
# temperature (degC) at W_OUT + O_PRESSURE.., then the GPS fix type, satellites, eph, epv
# (O_GPS_FIX..+4).
W_OUT, O_PRESSURE, O_GPS_P, O_GPS_FIX = _W_OUT, _O_PRESSURE, _O_GPS_P, _O_GPS_FIX
N_OUT = _NO
assert (_O_ACC, _O_GYRO, _O_MAG, _O_PRESSURE_ALT, _O_TEMPERATURE) == (0, 3, 6, 16, 17)

for _fn in (units.isa_temperature_k, units.isa_pressure_pa, units.isa_altitude_m,
            units.kelvin_to_degc):
    register_jitable(_fn)


@njit(cache=True)
def _ring_push(w: F64Array, t_s: float, p_ned: F64Array, v_ned: F64Array) -> None:
    """Keep the call's truth as the ring's newest entry (the oldest goes when it is full)."""
    ring = w[_W_RING:]
    n = len(ring) // _RING
    st = w[_W_ST:_W_ST + _NS]
    head = (int(st[_S_RING_HEAD]) + 1) % n
    st[_S_RING_HEAD] = head
    st[_S_RING_COUNT] = min(n, int(st[_S_RING_COUNT]) + 1)
    e = ring[head * _RING:(head + 1) * _RING]
    e[0] = t_s
    for i in range(3):
        e[1 + i] = p_ned[i]
        e[4 + i] = v_ned[i]


@njit(cache=True)
def _ring_at(w: F64Array, t_s: float, pv: F64Array) -> None:
    """``pv`` (6,) = truth p_ned, v_ned at ``t_s``: linear between the ring's two entries
    around it (an entry within 1 ns is taken as it is); the newest entry for a later time, the
    oldest for an earlier one (before the first call the vehicle is taken as at the first;
    a full ring that does not reach back is counted in ``_S_GPS_SHORT``)."""
    ring = w[_W_RING:]
    n = len(ring) // _RING
    st = w[_W_ST:_W_ST + _NS]
    head = int(st[_S_RING_HEAD])
    count = int(st[_S_RING_COUNT])
    newer = head
    j = head
    for k in range(count):
        j = (head - k) % n
        t_j = ring[j * _RING]
        if t_j <= t_s + 1e-9:
            if k == 0 or t_s - t_j <= 1e-9:
                for i in range(6):
                    pv[i] = ring[j * _RING + 1 + i]
                return
            f = (t_s - t_j) / (ring[newer * _RING] - t_j)
            for i in range(6):
                a = ring[j * _RING + 1 + i]
                pv[i] = a + f * (ring[newer * _RING + 1 + i] - a)
            return
        newer = j
    if count == n:
        st[_S_GPS_SHORT] += 1
    for i in range(6):
        pv[i] = ring[j * _RING + 1 + i]


@njit(cache=True)
def _gps_sample(w: F64Array, t_s: float, z: F64Array) -> None:
    """The GPS sample due at ``t_s`` into the held outputs: the truth of ``t_s - latency``
    from the ring, white noise from the call's normals ``z``, the Gauss-Markov bias advanced
    by the time since the last GPS sample (normals from the GPS bias block), fix and
    accuracy; NaN position and velocity, fix 0, no satellites inside the loss window."""
    prm = w[_W_PRM:_W_PRM + _NPW]
    st = w[_W_ST:_W_ST + _NS]
    out = w[_W_OUT:_W_OUT + _NO]
    gb = w[_W_GBIAS:_W_GBIAS + _NGB]
    t_last = st[_S_T_GPS]
    st[_S_T_GPS] = t_s
    if not math.isnan(t_last):
        a = math.exp(-(t_s - t_last) / prm[_P_GPS_TAU])
        b = math.sqrt(max(0.0, 1.0 - a * a))
        zpos = int(st[_S_GZPOS])
        gz = w[_W_GZ + zpos:_W_GZ + zpos + _NGZ]
        st[_S_GZPOS] = zpos + _NGZ
        for i in range(3):
            sigma = prm[_P_GPS_BIAS_D] if i == 2 else prm[_P_GPS_BIAS_NE]
            gb[i] = a * gb[i] + sigma * b * gz[i]
    if prm[_P_GPS_LOSS_T0] <= t_s + 1e-9 and t_s + 1e-9 < prm[_P_GPS_LOSS_T1]:
        for i in range(6):
            out[_O_GPS_P + i] = math.nan
        out[_O_GPS_FIX] = 0.0
        out[_O_GPS_SATS] = 0.0
        out[_O_GPS_EPH] = GPS_ACCURACY_UNKNOWN
        out[_O_GPS_EPV] = GPS_ACCURACY_UNKNOWN
        return
    pv = out[_O_GPS_P:_O_GPS_P + 6]
    _ring_at(w, t_s - prm[_P_GPS_LATENCY], pv)
    for i in range(3):
        sp = prm[_P_GPD] if i == 2 else prm[_P_GPN]
        sv = prm[_P_GVD] if i == 2 else prm[_P_GVN]
        pv[i] += gb[i] + sp * z[_Z_GPS + i]
        pv[3 + i] += sv * z[_Z_GPS + 3 + i]
    out[_O_GPS_FIX] = 3.0
    out[_O_GPS_SATS] = prm[_P_GPS_SATS]
    out[_O_GPS_EPH] = prm[_P_GPS_EPH]
    out[_O_GPS_EPV] = prm[_P_GPS_EPV]


@njit(cache=True)
def _sample_kernel(
    dt: float,
    p_ned: F64Array,
    v_ned: F64Array,
    q_wxyz: F64Array,
    omega_frd: F64Array,
    f_frd: F64Array,
    mag_fresh: bool,
    prm: F64Array,
    z: F64Array,
    bias: F64Array,
    out: F64Array,
) -> None:
    """Advance the bias random walks by ``dt``; write the IMU sample and, when fresh, the mag
    sample into the held-output buffer ``out``."""
    sq = math.sqrt(dt)
    isq = 1.0 / sq
    for i in range(3):
        bias[_B_GYRO + i] += prm[_P_GRW] * sq * z[_Z_GYRO_RW + i]
        bias[_B_ACC + i] += prm[_P_ARW] * sq * z[_Z_ACC_RW + i]
        bias[_B_MAG + i] += prm[_P_MRW] * sq * z[_Z_MAG_RW + i]
    bias[_B_BARO] += prm[_P_BRW] * sq * z[_Z_BARO_RW]
    for i in range(3):
        out[_O_GYRO + i] = omega_frd[i] + bias[_B_GYRO + i] + prm[_P_GND] * isq * z[_Z_GYRO + i]
        out[_O_ACC + i] = f_frd[i] + bias[_B_ACC + i] + prm[_P_AND] * isq * z[_Z_ACC + i]
    if mag_fresh:
        R = R_ned_frd_from_quat_wxyz(q_wxyz)
        for i in range(3):  # m_frd = R^T m_ned
            m = R[0, i] * prm[_P_MF] + R[1, i] * prm[_P_MF + 1] + R[2, i] * prm[_P_MF + 2]
            out[_O_MAG + i] = m + bias[_B_MAG + i] + prm[_P_MN] * z[_Z_MAG + i]


_F_ACCEL_GYRO, _F_MAG, _F_BARO, _F_GPS, _F_VISION = int(Fresh.ACCEL | Fresh.GYRO), 4, 8, 16, 32


@njit(cache=True)
def _vision_sample(w: F64Array, t_s: float) -> None:
    """The vision sample due at ``t_s``: the truth position of ``t_s - latency`` from the
    ring, white noise from the vision block's next normals."""
    vis = w[_W_VIS:_W_RING]
    pv = np.empty(6)
    _ring_at(w, t_s - vis[_V_LAT], pv)
    zpos = int(vis[_V_ZPOS])
    vis[_V_ZPOS] = zpos + _NVZ
    for i in range(3):
        vis[_V_OUT + i] = pv[i] + vis[_V_SIG] * vis[_V_Z + zpos + i]


@njit(cache=True)
def _due(st: F64Array, i: int, t_s: float, rate_hz: float) -> bool:
    k = math.floor(t_s * rate_hz + 1e-9)
    if k != st[i]:
        st[i] = k
        return True
    return False


@njit(cache=True)
def gps_loss_on_arming(w: F64Array, t_s: float) -> None:
    """A frame at ``t_s`` (simulator time, s) integrated armed: with the loss window counted
    from arming, the first such frame places it at ``t_s + start``; nothing otherwise."""
    prm = w[_W_PRM:_W_PRM + _NPW]
    if prm[_P_GPS_LOSS_ARM] != 0.0 and math.isinf(prm[_P_GPS_LOSS_T0]):
        prm[_P_GPS_LOSS_T0] = t_s + prm[_P_GPS_LOSS_START]
        prm[_P_GPS_LOSS_T1] = prm[_P_GPS_LOSS_T0] + prm[_P_GPS_LOSS_DUR]


@njit(cache=True)
def sample_kernel(
    t_s: float,
    p_ned: F64Array,
    v_ned: F64Array,
    q_wxyz: F64Array,
    omega_frd: F64Array,
    f_frd: F64Array,
    w: F64Array,
) -> int:
    """One ``SensorSuite.sample`` in place on the suite's workspace ``w``: schedule, bias
    walks, the truth ring, held outputs, the next 27 normals of its block (and 3 of the GPS
    bias block on a GPS sample). Returns the ``Fresh`` bits, or SAMPLE_BAD_DT (nothing
    changed). The caller keeps a call's normals unused in both blocks
    (``SensorSuite.ensure_normals``; ``needs_normals`` says when they run short)."""
    zb = w[_W_Z:]
    prm = w[_W_PRM:_W_PRM + _NPW]
    st = w[_W_ST:_W_ST + _NS]
    t_prev = st[_S_T_PREV]
    if math.isnan(t_prev):
        dt = 1.0 / prm[_P_IMU_RATE]
    else:
        dt = t_s - t_prev
        if not dt > 0.0:
            return SAMPLE_BAD_DT
    st[_S_T_PREV] = t_s
    zpos = int(st[_S_ZPOS])
    z = zb[zpos:zpos + _NZ]
    st[_S_ZPOS] = zpos + _NZ
    bias = w[_W_BIAS:_W_BIAS + _NB]
    out = w[_W_OUT:_W_OUT + _NO]
    fresh = _F_ACCEL_GYRO
    mag_fresh = _due(st, _S_TICK_MAG, t_s, prm[_P_MAG_RATE])
    _sample_kernel(dt, p_ned, v_ned, q_wxyz, omega_frd, f_frd, mag_fresh, prm, z, bias, out)
    if mag_fresh:
        fresh |= _F_MAG
    _ring_push(w, t_s, p_ned, v_ned)
    if _due(st, _S_TICK_GPS, t_s, prm[_P_GPS_RATE]):
        _gps_sample(w, t_s, z)
        fresh |= _F_GPS
    vis = w[_W_VIS:_W_RING]
    if vis[_V_RATE] > 0.0 and _due(vis, _V_TICK, t_s, vis[_V_RATE]):
        _vision_sample(w, t_s)
        fresh |= _F_VISION
    if _due(st, _S_TICK_BARO, t_s, prm[_P_BARO_RATE]):
        fresh |= _F_BARO
        alt_amsl_m = prm[_P_HOME_ALT] - p_ned[2]
        p = units.isa_pressure_pa(alt_amsl_m) + bias[_B_BARO] + prm[_P_BN] * z[_Z_BARO]
        out[_O_PRESSURE] = p
        out[_O_PRESSURE_ALT] = units.isa_altitude_m(p)
        out[_O_TEMPERATURE] = (units.kelvin_to_degc(units.isa_temperature_k(alt_amsl_m))
                               + prm[_P_TN] * z[_Z_TEMP])
    return fresh


@njit(cache=True)
def needs_normals(w: F64Array) -> bool:
    """True when a block of the workspace ``w`` holds fewer normals than one call may use
    (``SensorSuite.ensure_normals`` refills them)."""
    main_left = _W_GZ - _W_Z - int(w[_W_ST + _S_ZPOS])
    gps_left = _W_VIS - _W_GZ - int(w[_W_ST + _S_GZPOS])
    vis_left = _NVZ * _Z_BLOCK_SAMPLES - int(w[_W_VIS + _V_ZPOS])
    return main_left < _NZ or gps_left < _NGZ or vis_left < _NVZ


class SensorSuite:
    """IMU + magnetometer + barometer + GPS of one vehicle, driven by truth and an RNG.

    ``sample`` must be called with strictly increasing ``t_s``. ``reset`` draws new turn-on
    biases and forgets the schedule and the truth ring (the next call makes every sensor
    fresh).

    The whole suite state (parameters, biases, held outputs, schedule, the ring of the last
    calls' truth for the GPS latency) lives in one float64 workspace and ``sample_kernel`` does
    one call's work in place, so a per-frame caller (the simulator's fused frame kernel) can
    run it inside its own kernel; ``sample`` wraps it. The ring holds
    ``ceil(1.5 gps_latency_s imu_rate_hz) + 4`` calls: enough when calls come at most at
    ``imu_rate_hz`` (``gps_latency_shortfalls`` counts GPS samples it could not reach back
    for).

    The GPS bias draws from ``rng.spawn(1)[0]`` (which leaves ``rng``'s own stream as it is).
    """

    def __init__(self, config: SensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._gps_rng = rng.spawn(1)[0]
        self._vis_rng = rng.spawn(1)[0]
        c = config
        lat = max(c.gps_latency_s, c.vision_latency_s if c.vision_sample_hz > 0.0 else 0.0)
        n_ring = math.ceil(1.5 * lat * c.imu_rate_hz) + 4
        self._w = np.zeros(_W_RING + _RING * n_ring)
        prm = self._w[_W_PRM:_W_PRM + _NPW]
        prm[_P_GND], prm[_P_GRW] = c.gyro_noise_density, c.gyro_bias_random_walk
        prm[_P_AND], prm[_P_ARW] = c.accel_noise_density, c.accel_bias_random_walk
        prm[_P_MN], prm[_P_MRW] = c.mag_noise_sigma_gauss, c.mag_bias_random_walk
        prm[_P_BN], prm[_P_BRW] = c.baro_noise_sigma_pa, c.baro_bias_random_walk
        prm[_P_TN] = c.temperature_noise_sigma_degc
        prm[_P_GPN], prm[_P_GPD] = c.gps_pos_sigma_ne_m, c.gps_pos_sigma_d_m
        prm[_P_GVN], prm[_P_GVD] = c.gps_vel_sigma_ne_m_s, c.gps_vel_sigma_d_m_s
        prm[_P_MF:_P_MF + 3] = c.mag_field_ned_gauss
        prm[_P_IMU_RATE], prm[_P_MAG_RATE] = c.imu_rate_hz, c.mag_rate_hz
        prm[_P_BARO_RATE], prm[_P_GPS_RATE] = c.baro_rate_hz, c.gps_rate_hz
        prm[_P_HOME_ALT] = c.home_alt_m
        prm[_P_GPS_BIAS_NE], prm[_P_GPS_BIAS_D] = c.gps_bias_sigma_ne_m, c.gps_bias_sigma_d_m
        prm[_P_GPS_TAU], prm[_P_GPS_LATENCY] = c.gps_bias_time_constant_s, c.gps_latency_s
        prm[_P_GPS_SATS] = c.gps_satellites
        prm[_P_GPS_EPH], prm[_P_GPS_EPV] = c.gps_eph_cm, c.gps_epv_cm
        prm[_P_GPS_LOSS_ARM] = 1.0 if c.gps_loss_after_arming else 0.0
        prm[_P_GPS_LOSS_START] = c.gps_loss_start_s
        prm[_P_GPS_LOSS_DUR] = c.gps_loss_duration_s
        self._prm = prm
        self._gps_loss_window()
        self._bias = self._w[_W_BIAS:_W_BIAS + _NB]
        self._gps_bias = self._w[_W_GBIAS:_W_GBIAS + _NGB]
        self._out = self._w[_W_OUT:_W_OUT + _NO]
        self._st = self._w[_W_ST:_W_ST + _NS]
        # Blocks of normals, used in order from _st[_S_ZPOS] / _st[_S_GZPOS]; after a refill
        # each holds at least one call's worth unused.
        self._zb = self._w[_W_Z:_W_GZ]
        self._gzb = self._w[_W_GZ:_W_VIS]
        self._vis = self._w[_W_VIS:_W_RING]
        self._vis[_V_RATE], self._vis[_V_LAT] = c.vision_sample_hz, c.vision_latency_s
        self._vis[_V_SIG] = c.vision_pos_sigma_m
        self._vzb = self._vis[_V_Z:]
        self._vis[_V_ZPOS] = len(self._vzb)
        self._st[_S_ZPOS] = len(self._zb)  # empty: the first use draws a block
        self._st[_S_GZPOS] = len(self._gzb)
        self.reset()

    def _normals(self, n: int) -> F64Array:
        """The next ``n`` normals of the stream (refilling the block first when needed)."""
        self._refill(self._zb, _S_ZPOS, self._rng, n)
        i = int(self._st[_S_ZPOS])
        self._st[_S_ZPOS] = i + n
        return self._zb[i:i + n]

    def _gps_normals(self, n: int) -> F64Array:
        """The next ``n`` normals of the GPS bias stream."""
        self._refill(self._gzb, _S_GZPOS, self._gps_rng, n)
        i = int(self._st[_S_GZPOS])
        self._st[_S_GZPOS] = i + n
        return self._gzb[i:i + n]

    def ensure_normals(self, n: int = _NZ) -> None:
        """Keep at least ``n`` unused normals in the block (and a GPS sample's in the GPS bias
        block): move the unused rest to the front and draw the remainder from the Generator in
        one call."""
        self._refill(self._zb, _S_ZPOS, self._rng, n)
        self._refill(self._gzb, _S_GZPOS, self._gps_rng, _NGZ)
        self._refill(self._vzb, _V_ZPOS, self._vis_rng, _NVZ, self._vis)

    def _refill(self, zb: F64Array, pos: int, rng: np.random.Generator, n: int,
                st: F64Array | None = None) -> None:
        st = self._st if st is None else st
        i = int(st[pos])
        left = len(zb) - i
        if left >= n:
            return
        zb[:left] = zb[i:]
        rng.standard_normal(out=zb[left:])
        st[pos] = 0

    @property
    def workspace(self) -> F64Array:
        """The suite's state for ``sample_kernel`` (a fused per-frame kernel's argument)."""
        return self._w

    def reset(self) -> None:
        """Draw turn-on biases (from the suite's RNG) and restart the sensor schedule."""
        c = self.config
        n = self._normals(_NB)
        self._bias[_B_GYRO:_B_GYRO + 3] = c.gyro_turn_on_bias_sigma * n[0:3]
        self._bias[_B_ACC:_B_ACC + 3] = c.accel_turn_on_bias_sigma * n[3:6]
        self._bias[_B_MAG:_B_MAG + 3] = c.mag_turn_on_bias_sigma * n[6:9]
        self._bias[_B_BARO] = c.baro_turn_on_bias_sigma_pa * n[9]
        g = self._gps_normals(_NGB)  # the Gauss-Markov bias, from its stationary law
        self._gps_bias[0:2] = c.gps_bias_sigma_ne_m * g[0:2]
        self._gps_bias[2] = c.gps_bias_sigma_d_m * g[2]
        self._st[_S_T_PREV] = math.nan
        self._st[_S_TICK_MAG:_S_TICK_GPS + 1] = -1.0
        self._st[_S_RING_HEAD] = -1.0
        self._st[_S_RING_COUNT] = 0.0
        self._st[_S_T_GPS] = math.nan
        self._vis[_V_TICK] = -1.0
        self._vis[_V_OUT:_V_OUT + 3] = math.nan
        self._out[:] = math.nan
        self._out[_O_GPS_FIX:_O_GPS_SATS + 1] = 0.0  # no GPS sample yet: no fix
        self._out[_O_GPS_EPH:_O_GPS_EPV + 1] = GPS_ACCURACY_UNKNOWN
        self._gps_loss_window()
        self.ensure_normals()

    def _gps_loss_window(self) -> None:
        """The loss window in simulator time; counted from arming: none until
        ``gps_loss_on_arming`` places it."""
        prm = self._prm
        t0 = math.inf if prm[_P_GPS_LOSS_ARM] != 0.0 else prm[_P_GPS_LOSS_START]
        prm[_P_GPS_LOSS_T0] = t0
        prm[_P_GPS_LOSS_T1] = t0 + prm[_P_GPS_LOSS_DUR]

    @property
    def gps_loss_window_s(self) -> tuple[float, float]:
        """The GPS loss window ``[start, end)`` in simulator time, s (inf, inf: not placed)."""
        return float(self._prm[_P_GPS_LOSS_T0]), float(self._prm[_P_GPS_LOSS_T1])

    # Truth of the error states, for tests and logs (the autopilot never sees these).
    @property
    def gyro_bias_frd_rad_s(self) -> F64Array:
        return self._bias[_B_GYRO:_B_GYRO + 3].copy()

    @property
    def accel_bias_frd_m_s2(self) -> F64Array:
        return self._bias[_B_ACC:_B_ACC + 3].copy()

    @property
    def mag_bias_frd_gauss(self) -> F64Array:
        return self._bias[_B_MAG:_B_MAG + 3].copy()

    @property
    def baro_bias_pa(self) -> float:
        return float(self._bias[_B_BARO])

    @property
    def gps_bias_ned_m(self) -> F64Array:
        """The GPS position bias (Gauss-Markov), NED, m."""
        return self._gps_bias.copy()

    @property
    def gps_latency_shortfalls(self) -> int:
        """GPS samples whose delayed truth was older than the ring held (calls faster than
        ``imu_rate_hz``): they carry the oldest truth kept."""
        return int(self._st[_S_GPS_SHORT])

    def sample(
        self,
        t_s: float,
        p_ned: F64Array,
        v_ned: F64Array,
        q_wxyz: F64Array,
        omega_frd: F64Array,
        specific_force_frd: F64Array,
    ) -> SensorSample:
        """Measure the truth at time ``t_s`` (s). Arrays are float64, NED/FRD, SI."""
        fresh = sample_kernel(float(t_s), p_ned, v_ned, q_wxyz, omega_frd, specific_force_frd,
                              self._w)
        if fresh == SAMPLE_BAD_DT:
            raise ValueError(f"t_s must increase: {t_s} after {self._st[_S_T_PREV]}")
        self.ensure_normals()
        o = self._out.copy()
        return SensorSample(
            t_s=t_s,
            accel_frd_m_s2=o[_O_ACC:_O_ACC + 3],
            gyro_frd_rad_s=o[_O_GYRO:_O_GYRO + 3],
            mag_frd_gauss=o[_O_MAG:_O_MAG + 3],
            abs_pressure_pa=float(o[_O_PRESSURE]),
            pressure_alt_m=float(o[_O_PRESSURE_ALT]),
            temperature_degc=float(o[_O_TEMPERATURE]),
            gps_p_ned_m=o[_O_GPS_P:_O_GPS_P + 3],
            gps_v_ned_m_s=o[_O_GPS_V:_O_GPS_V + 3],
            fresh=fresh,
            gps_fix_type=int(o[_O_GPS_FIX]),
            gps_satellites=int(o[_O_GPS_SATS]),
            gps_eph_cm=int(o[_O_GPS_EPH]),
            gps_epv_cm=int(o[_O_GPS_EPV]),
            vision_p_ned_m=self._vis[_V_OUT:_V_OUT + 3].copy(),
        )
