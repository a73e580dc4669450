"""The Earth's magnetic field at a place: the World Magnetic Model (WMM2025, through pygeomag,
a port of NOAA's reference code). Pure: the coefficients are the package's data file.

One function, ``magnetic_field``, for both processes: the simulator's magnetometer measures this
field at its home and the autopilot's estimators take the declination from it at the same home
(as PX4's EKF2 looks the declination up from its position in WMM tables), so the two agree
wherever ``--home`` puts them. The date is an argument fixed per flight, ``MAG_EPOCH_YEAR`` by
default: a flight is reproducible whatever day it is flown.

Heights: the model takes the height above the WGS-84 ellipsoid; the callers pass the home's
altitude above mean sea level (the geoid lies within about 100 m of the ellipsoid, which moves
the field by about 0.1 nT here, below a magnetometer's resolution).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from pygeomag import GeoMag

from protocols.units import Home

WMM_COEFFICIENTS = "wmm/WMM_2025.COF"
"""The model (pygeomag's copy of NOAA's WMM2025 coefficient file), valid 2025.0 to 2030.0."""
WMM_VALID_YEARS = (2025.0, 2030.0)
MAG_EPOCH_YEAR = 2025.0
"""The date every flight's field is computed at (decimal year): WMM2025's epoch."""
WMM_ALT_RANGE_M = (-1_000.0, 850_000.0)
NT_PER_GAUSS = 1.0e5


@dataclass(frozen=True)
class MagneticField:
    """The geomagnetic field at one place and date."""

    field_ned_gauss: tuple[float, float, float]  # north, east, down components, gauss
    declination_rad: float  # true north = magnetic north + this (east positive)
    inclination_rad: float  # below the horizontal, positive down (northern hemisphere)


@lru_cache(maxsize=1)
def _model() -> GeoMag:
    return GeoMag(coefficients_file=WMM_COEFFICIENTS)


@lru_cache(maxsize=64)
def magnetic_field(lat_deg: float, lon_deg: float, alt_m: float,
                   decimal_year: float = MAG_EPOCH_YEAR) -> MagneticField:
    """The WMM2025 field at geodetic ``lat_deg``, ``lon_deg`` (degrees), ``alt_m`` (m, see the
    module's note on heights) and ``decimal_year``. ValueError (one line) for a place or date
    outside the model: latitude beyond +-90, longitude beyond +-180, height outside
    ``WMM_ALT_RANGE_M``, a year outside ``WMM_VALID_YEARS``, or a value that is not finite."""
    values = (lat_deg, lon_deg, alt_m, decimal_year)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        raise ValueError(f"magnetic field: not finite numbers: {values!r}")
    if not -90.0 <= lat_deg <= 90.0 or not -180.0 <= lon_deg <= 180.0:
        raise ValueError(f"magnetic field: latitude {lat_deg} or longitude {lon_deg} out of range")
    if not WMM_ALT_RANGE_M[0] <= alt_m <= WMM_ALT_RANGE_M[1]:
        raise ValueError(f"magnetic field: height {alt_m} m outside the model's "
                         f"{WMM_ALT_RANGE_M[0]:g} .. {WMM_ALT_RANGE_M[1]:g} m")
    if not WMM_VALID_YEARS[0] <= decimal_year < WMM_VALID_YEARS[1]:
        raise ValueError(f"magnetic field: year {decimal_year} outside WMM2025's "
                         f"{WMM_VALID_YEARS[0]:g} .. {WMM_VALID_YEARS[1]:g}")
    r = _model().calculate(glat=float(lat_deg), glon=float(lon_deg), alt=float(alt_m) * 1e-3,
                           time=float(decimal_year))
    return MagneticField(
        field_ned_gauss=(r.x / NT_PER_GAUSS, r.y / NT_PER_GAUSS, r.z / NT_PER_GAUSS),
        declination_rad=math.radians(r.d),
        inclination_rad=math.radians(r.i),
    )


def home_magnetic_field(home: Home, decimal_year: float = MAG_EPOCH_YEAR) -> MagneticField:
    """``magnetic_field`` at ``home`` (its latitude, longitude, altitude AMSL)."""
    return magnetic_field(home.lat_deg, home.lon_deg, home.alt_m, decimal_year)
