"""The magnetic field follows the home position: ``protocols.geomag`` against NOAA's WMM2025
test values, bad places and dates refused, and the simulator's field and the autopilot's
declination at one non-default home agreeing (the heading the estimators settle on is north
when both take the field at the same home)."""

from __future__ import annotations

import math

import pytest

from autopilot.ekf import Ekf
from autopilot.estimator import ZURICH_MAG_DECLINATION_RAD, StateEstimator
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.geomag import MAG_EPOCH_YEAR, home_magnetic_field, magnetic_field
from protocols.units import DEFAULT_HOME, Home, home_from
from protocols.vehicle import load_vehicle
from simulator import __main__ as sim_main
from simulator.sensors import ZURICH_MAG_FIELD_NED_GAUSS

# NOAA NCEI, WMM2025_TestValues.txt (in WMM2025COF.zip, the model's official test values):
# decimal year, height above the ellipsoid (km), latitude, longitude (deg); D, I (deg, printed
# to 0.01); X, Y, Z (nT, printed to 1e-6).
NOAA_WMM2025 = [
    (2025.0, 65, 43, 93, 0.50, 64.10, 24299.852822, 210.517066, 50037.923998),
    (2025.0, 51, -33, 109, -5.49, -67.50, 21737.778822, -2090.274098, -52710.003920),
    (2028.5, 11, 34, 0, 1.57, 46.77, 29078.234597, 798.434048, 30945.577813),
]


@pytest.mark.parametrize("row", NOAA_WMM2025)
def test_the_field_matches_noaas_wmm2025_test_values(row: tuple[float, ...]) -> None:
    year, alt_km, lat, lon, d_deg, i_deg, x_nt, y_nt, z_nt = row
    m = magnetic_field(lat, lon, alt_km * 1e3, year)
    # (pygeomag is a port of NOAA's code: components within 0.01 nT, the angles within their
    # printed rounding)
    assert tuple(v * 1e5 for v in m.field_ned_gauss) == pytest.approx((x_nt, y_nt, z_nt),
                                                                      abs=0.01)
    assert math.degrees(m.declination_rad) == pytest.approx(d_deg, abs=0.005)
    assert math.degrees(m.inclination_rad) == pytest.approx(i_deg, abs=0.005)


def test_declination_and_inclination_are_those_of_the_vector() -> None:
    m = magnetic_field(-33.9, 151.2, 100.0)
    n, e, d = m.field_ned_gauss
    assert math.atan2(e, n) == pytest.approx(m.declination_rad, abs=1e-12)
    assert math.atan2(d, math.hypot(n, e)) == pytest.approx(m.inclination_rad, abs=1e-12)


def test_default_home_field_and_declination_agree() -> None:
    """Zurich (PX4 SITL's home): the simulator's default field and the estimators' default
    declination are the WMM's there at the fixed epoch: about +3.4 deg, 63.5 deg down."""
    m = home_magnetic_field(DEFAULT_HOME)
    assert m.field_ned_gauss == ZURICH_MAG_FIELD_NED_GAUSS
    assert m.declination_rad == ZURICH_MAG_DECLINATION_RAD
    assert math.degrees(m.declination_rad) == pytest.approx(3.4, abs=0.1)
    assert math.degrees(m.inclination_rad) == pytest.approx(63.5, abs=0.1)
    assert MAG_EPOCH_YEAR == 2025.0


@pytest.mark.parametrize("args", [(91.0, 0.0, 0.0), (0.0, 181.0, 0.0), (0.0, 0.0, 900e3),
                                  (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 2031.0),
                                  (0.0, 0.0, 0.0, 2024.0)])
def test_places_and_dates_outside_the_model_are_refused(args: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="magnetic field"):
        magnetic_field(*args)


SYDNEY = Home(-33.9, 151.2, 100.0)


def test_simulator_and_autopilot_agree_at_a_non_default_home() -> None:
    """``python -m simulator --home`` measures the WMM field at its home; the autopilot with the
    same home takes that field's declination (onboard filter and EKF): Sydney's +12.8 deg,
    not Zurich's."""
    args = sim_main.build_parser().parse_args(["--home=-33.9,151.2,100"])
    home = home_from(args.home, {})
    assert home == SYDNEY
    field = sim_main.sensor_config_at(args, home).mag_field_ned_gauss
    n, e, _ = field
    assert field == home_magnetic_field(SYDNEY).field_ned_gauss
    vehicle = load_vehicle("paper")
    for estimator, kind in (("onboard", StateEstimator), ("ekf", Ekf)):
        core = AutopilotCore(AutopilotConfig(vehicle, estimator=estimator, home=SYDNEY))
        assert isinstance(core.estimator, kind)
        decl = core.estimator.config.mag_declination_rad
        assert decl == pytest.approx(math.atan2(e, n), abs=1e-12)
        if estimator == "ekf":  # the southern hemisphere's field points up: a negative dip
            incl = core.estimator.config.mag_inclination_rad
            assert incl == pytest.approx(home_magnetic_field(SYDNEY).inclination_rad)
            assert incl < 0.0
        assert math.degrees(decl) == pytest.approx(12.8, abs=0.2)
