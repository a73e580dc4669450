"""Every conversion between SI units (inside the stack) and MAVLink wire units, written once.

Rules kept here:

- Inside the stack everything is SI: metres, seconds, radians, m/s, m/s^2, pascal, tesla or
  gauss (the HIL_SENSOR wire unit, kept as such for the magnetometer model), kelvin or degC.
- Integer wire units are produced by rounding to the nearest integer (``round``, ties to even);
  the inverse returns ``float``. A round trip is therefore exact to half a wire step.
  Saturation to a field's integer range belongs to the encoder that knows the field
  (``protocols.mavlink``), not here.
- Geodetic model: flat earth (equirectangular) about a home location, on the WGS-84
  semi-major axis ``EARTH_RADIUS_M``. North metres map to latitude with ``1 / R`` rad/m, east
  metres to longitude with ``1 / (R cos(lat_home))`` rad/m, down is minus altitude. Simulator,
  autopilot and ground station all use this one model, so positions agree exactly between them;
  against the true ellipsoid the scale is off by ~0.2 % (at 47 deg the meridian radius is
  6.370e6 m, the prime-vertical one 6.390e6 m), i.e. ~2 m at 1 km from home, which only a map
  overlay would show.
- Barometer: International Standard Atmosphere, troposphere only (valid below 11 km):
  ``T = T0 - L h``, ``p = p0 (T / T0) ** (g0 / (R_air L))`` with p0 = 101325 Pa,
  T0 = 288.15 K, L = 0.0065 K/m, g0 = 9.80665 m/s^2, R_air = 287.05287 J/(kg K). ``h`` is
  geopotential altitude above mean sea level, used as geometric altitude (the difference is
  < 0.1 % below 10 km).

All functions are pure and scalar (Python floats and ints); the float-to-float ones also work
element-wise on numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import overload

import numpy as np

from protocols.types import F64Array

# --- constants -----------------------------------------------------------------------------------

G0_M_S2 = 9.80665
"""Standard gravity, m/s^2 (the ``g`` of the MAVLink ``mG`` unit)."""

EARTH_RADIUS_M = 6_378_137.0
"""WGS-84 semi-major axis, m: the radius of the flat-earth projection."""

ISA_P0_PA = 101_325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_R_AIR_J_KG_K = 287.05287
ISA_EXPONENT = G0_M_S2 / (ISA_R_AIR_J_KG_K * ISA_LAPSE_K_M)
"""``g0 / (R_air L)`` = 5.25588, the exponent of the ISA troposphere pressure law."""

KELVIN_AT_0_DEGC = 273.15

_DEG_PER_RAD = 180.0 / math.pi

GAUSS_PER_TESLA = 1.0e4


# --- length, speed, acceleration ---------------------------------------------------------------


def m_to_mm(m: float) -> int:
    """Metres to integer millimetres (MAVLink ``mm``)."""
    return round(m * 1000.0)


def mm_to_m(mm: int) -> float:
    """Millimetres to metres."""
    return mm * 1.0e-3


def m_s_to_cm_s(m_s: float) -> int:
    """m/s to integer cm/s (MAVLink ``cm/s``)."""
    return round(m_s * 100.0)


@overload
def cm_s_to_m_s(cm_s: float) -> float: ...
@overload
def cm_s_to_m_s(cm_s: F64Array) -> F64Array: ...
def cm_s_to_m_s(cm_s: float | F64Array) -> float | F64Array:
    """cm/s to m/s (also element-wise on a float64 array)."""
    return cm_s * 1.0e-2


def m_s2_to_mg(m_s2: float) -> int:
    """m/s^2 to integer milli-g (MAVLink ``mG``, 1 g = 9.80665 m/s^2)."""
    return round(m_s2 * (1000.0 / G0_M_S2))


@overload
def mg_to_m_s2(mg: float) -> float: ...
@overload
def mg_to_m_s2(mg: F64Array) -> F64Array: ...
def mg_to_m_s2(mg: float | F64Array) -> float | F64Array:
    """Milli-g to m/s^2 (also element-wise on a float64 array)."""
    return mg * (G0_M_S2 / 1000.0)


# --- angles --------------------------------------------------------------------------------------


def rad_to_deg(rad: float) -> float:
    """Radians to degrees."""
    return rad * (180.0 / math.pi)


def deg_to_rad(deg: float) -> float:
    """Degrees to radians."""
    return deg * (math.pi / 180.0)


def rad_to_cdeg(rad: float) -> int:
    """Radians to integer centidegrees (MAVLink ``cdeg``). No wrapping."""
    return round(rad * (18000.0 / math.pi))


def cdeg_to_rad(cdeg: int) -> float:
    """Centidegrees to radians."""
    return cdeg * (math.pi / 18000.0)


def deg_to_dege7(deg: float) -> int:
    """Degrees to integer 1e-7 degrees (MAVLink ``degE7``, lat/lon)."""
    return round(deg * 1.0e7)


def dege7_to_deg(dege7: int) -> float:
    """1e-7 degrees to degrees."""
    return dege7 * 1.0e-7


# --- magnetic field, pressure, temperature, time -----------------------------------------------


def gauss_to_tesla(gauss: float) -> float:
    """Gauss to tesla (1 G = 1e-4 T)."""
    return gauss / GAUSS_PER_TESLA


def tesla_to_gauss(tesla: float) -> float:
    """Tesla to gauss (MAVLink HIL_SENSOR ``gauss``)."""
    return tesla * GAUSS_PER_TESLA


def pa_to_hpa(pa: float) -> float:
    """Pascal to hectopascal (= mbar; MAVLink ``hPa``)."""
    return pa * 1.0e-2


def hpa_to_pa(hpa: float) -> float:
    """Hectopascal (mbar) to pascal."""
    return hpa * 100.0


def kelvin_to_degc(kelvin: float) -> float:
    """Kelvin to degrees Celsius (MAVLink ``degC``)."""
    return kelvin - KELVIN_AT_0_DEGC


def degc_to_kelvin(degc: float) -> float:
    """Degrees Celsius to kelvin."""
    return degc + KELVIN_AT_0_DEGC


def s_to_us(s: float) -> int:
    """Seconds to integer microseconds (MAVLink ``time_usec``)."""
    return round(s * 1.0e6)


def us_to_s(us: int) -> float:
    """Integer microseconds to seconds."""
    return us * 1.0e-6


# --- ISA barometer -------------------------------------------------------------------------------


def isa_temperature_k(alt_amsl_m: float) -> float:
    """ISA troposphere temperature, K, at ``alt_amsl_m`` metres above mean sea level."""
    return ISA_T0_K - ISA_LAPSE_K_M * alt_amsl_m


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """ISA troposphere static pressure, Pa, at ``alt_amsl_m`` metres above mean sea level."""
    return ISA_P0_PA * (isa_temperature_k(alt_amsl_m) / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_pa: float) -> float:
    """Pressure altitude, m AMSL, from static pressure in Pa (inverse of ``isa_pressure_pa``)."""
    return (ISA_T0_K / ISA_LAPSE_K_M) * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


# --- geodetic <-> local NED ----------------------------------------------------------------------


HOME_LAT_MAX_DEG = 85.0
"""Largest |latitude| of a home: the flat-earth model's longitude scale ``R cos(lat)`` vanishes
at the poles."""
HOME_ALT_RANGE_M = (-500.0, 10_000.0)
"""Home altitudes, m AMSL: the barometer's ISA troposphere model holds below 11 km."""
HOME_ENV = ("PX4_HOME_LAT", "PX4_HOME_LON", "PX4_HOME_ALT")
"""The environment variables PX4 SITL reads for its home (deg, deg, m AMSL)."""


@dataclass(frozen=True, slots=True)
class Home:
    """Origin of the local NED frame: WGS-84 latitude/longitude in degrees, altitude m AMSL.

    The default is PX4 SITL's home (Zurich, ETH Hoenggerberg). Simulator and autopilot take
    theirs from the same source (``home_from``), so the simulator's GPS and the autopilot's
    global frame agree. ValueError when a value is not finite or out of range.
    """

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0
    m_per_rad_lon: float = field(init=False, repr=False, compare=False)
    """East metres per radian of longitude at the home latitude (derived)."""

    def __post_init__(self) -> None:
        lo, hi = HOME_ALT_RANGE_M
        for name, v, vlo, vhi in (("latitude", self.lat_deg, -HOME_LAT_MAX_DEG, HOME_LAT_MAX_DEG),
                                  ("longitude", self.lon_deg, -180.0, 180.0),
                                  ("altitude", self.alt_m, lo, hi)):
            if not (isinstance(v, int | float) and math.isfinite(v) and vlo <= v <= vhi):
                raise ValueError(f"home {name} must be in [{vlo:g}, {vhi:g}], got {v!r}")
        lon_scale = EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        object.__setattr__(self, "m_per_rad_lon", lon_scale)

    def as_array(self) -> F64Array:
        """(lat_deg, lon_deg, alt_m, m_per_rad_lon), the layout the wire kernels take."""
        return np.array([self.lat_deg, self.lon_deg, self.alt_m, self.m_per_rad_lon])


DEFAULT_HOME = Home()


def parse_home(text: str) -> Home:
    """``LAT,LON,ALT`` (deg, deg, m AMSL) as a Home; ValueError (one line) if malformed."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"home must be LAT,LON,ALT (deg, deg, m AMSL), got {text!r}")
    try:
        lat, lon, alt = (float(x) for x in parts)
    except ValueError:
        raise ValueError(f"home must be three numbers LAT,LON,ALT, got {text!r}") from None
    return Home(lat, lon, alt)


def home_from(option: Home | None, environ: Mapping[str, str]) -> Home:
    """The home a process flies about: ``option`` (a command line's) when given, else PX4
    SITL's ``PX4_HOME_LAT`` / ``PX4_HOME_LON`` / ``PX4_HOME_ALT`` (each one unset: the
    default's), else ``DEFAULT_HOME``. ValueError (one line) for a value that is not a number
    or out of range."""
    if option is not None:
        return option
    values = [DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, DEFAULT_HOME.alt_m]
    for i, name in enumerate(HOME_ENV):
        text = environ.get(name)
        if text is None or not text.strip():
            continue
        try:
            values[i] = float(text)
        except ValueError:
            raise ValueError(f"{name} must be a number, got {text!r}") from None
    try:
        return Home(*values)
    except ValueError as e:
        raise ValueError(f"{e} (from {', '.join(HOME_ENV)})") from None


def ned_to_geodetic(
    north_m: float, east_m: float, down_m: float, home: Home = DEFAULT_HOME
) -> tuple[float, float, float]:
    """Local NED metres about ``home`` to (lat deg, lon deg, alt m AMSL), flat-earth model."""
    lat_deg = home.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon_deg = home.lon_deg + math.degrees(east_m / home.m_per_rad_lon)
    return lat_deg, lon_deg, home.alt_m - down_m


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_m: float, home: Home = DEFAULT_HOME
) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) to local NED metres about ``home`` (inverse of the above)."""
    north_m = math.radians(lat_deg - home.lat_deg) * EARTH_RADIUS_M
    east_m = math.radians(lon_deg - home.lon_deg) * home.m_per_rad_lon
    return north_m, east_m, home.alt_m - alt_m


def ned_to_wire(
    north_m: float, east_m: float, down_m: float, home: Home = DEFAULT_HOME
) -> tuple[int, int, int]:
    """Local NED metres to MAVLink (lat degE7, lon degE7, alt mm AMSL).

    Same as ``deg_to_dege7``/``m_to_mm`` of ``ned_to_geodetic`` (tested), in one body because the
    lockstep loop calls it every frame.
    """
    return (
        round((home.lat_deg + north_m * _DEG_PER_RAD / EARTH_RADIUS_M) * 1.0e7),
        round((home.lon_deg + east_m * _DEG_PER_RAD / home.m_per_rad_lon) * 1.0e7),
        round((home.alt_m - down_m) * 1000.0),
    )


def wire_to_ned(
    lat_dege7: int, lon_dege7: int, alt_mm: int, home: Home = DEFAULT_HOME
) -> tuple[float, float, float]:
    """MAVLink (lat degE7, lon degE7, alt mm AMSL) to local NED metres about ``home``."""
    return geodetic_to_ned(dege7_to_deg(lat_dege7), dege7_to_deg(lon_dege7), mm_to_m(alt_mm), home)
