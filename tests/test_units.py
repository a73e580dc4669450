"""Unit conversions: hand values, round trips within one wire step, ISA table, geodesy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import units as u

finite = st.floats(-1.0e4, 1.0e4, allow_nan=False, allow_infinity=False)
FAST = settings(max_examples=60, deadline=None)


# --- hand-derivable values -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("fn", "arg", "expected"),
    [
        (u.m_to_mm, 1.5, 1500),
        (u.mm_to_m, 488000, 488.0),
        (u.m_s_to_cm_s, -2.5, -250),
        (u.cm_s_to_m_s, 250, 2.5),
        (u.m_s2_to_mg, 9.80665, 1000),
        (u.m_s2_to_mg, -9.80665 / 2, -500),
        (u.mg_to_m_s2, 1000, 9.80665),
        (u.rad_to_cdeg, math.pi, 18000),
        (u.cdeg_to_rad, 9000, math.pi / 2),
        (u.rad_to_deg, math.pi / 4, 45.0),
        (u.deg_to_rad, 180.0, math.pi),
        (u.deg_to_dege7, 47.397742, 473977420),
        (u.dege7_to_deg, 85455940, 8.545594),
        (u.gauss_to_tesla, 0.5, 5.0e-5),
        (u.tesla_to_gauss, 5.0e-5, 0.5),
        (u.pa_to_hpa, 101325.0, 1013.25),
        (u.hpa_to_pa, 1013.25, 101325.0),
        (u.kelvin_to_degc, 288.15, 15.0),
        (u.degc_to_kelvin, -273.15, 0.0),
        (u.s_to_us, 1.5, 1_500_000),
        (u.us_to_s, 2_000_000, 2.0),
    ],
)
def test_hand_values(fn, arg, expected):
    got = fn(arg)
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert type(got) is type(expected)


def test_integer_outputs_are_int_for_struct_packing():
    for fn in (u.m_to_mm, u.m_s_to_cm_s, u.m_s2_to_mg, u.rad_to_cdeg, u.deg_to_dege7, u.s_to_us):
        assert type(fn(np.float64(1.234))) is int


# --- round trips: SI -> wire -> SI within half a wire step; float pairs exact to 1e-12 ---------


@FAST
@given(finite)
def test_integer_round_trips_within_half_step(x):
    pairs = [
        (u.m_to_mm, u.mm_to_m, 1e-3),
        (u.m_s_to_cm_s, u.cm_s_to_m_s, 1e-2),
        (u.m_s2_to_mg, u.mg_to_m_s2, u.G0_M_S2 / 1000.0),
        (u.rad_to_cdeg, u.cdeg_to_rad, math.pi / 18000.0),
        (u.s_to_us, u.us_to_s, 1e-6),
    ]
    for to_wire, from_wire, step in pairs:
        assert abs(from_wire(to_wire(x)) - x) <= 0.5 * step * (1 + 1e-9) + 1e-12 * abs(x)


@FAST
@given(st.floats(-180.0, 180.0))
def test_dege7_round_trip(deg):
    assert abs(u.dege7_to_deg(u.deg_to_dege7(deg)) - deg) <= 0.5e-7 + 1e-15


@FAST
@given(finite)
def test_float_round_trips(x):
    for a, b in [
        (u.rad_to_deg, u.deg_to_rad),
        (u.gauss_to_tesla, u.tesla_to_gauss),
        (u.pa_to_hpa, u.hpa_to_pa),
        (u.kelvin_to_degc, u.degc_to_kelvin),
    ]:
        assert b(a(x)) == pytest.approx(x, rel=1e-12, abs=1e-9)


def test_array_forms_match_scalar_forms():
    cm = np.array([-250.0, 0.0, 3.0])
    mg = np.array([1000.0, -12.0, 0.0])
    np.testing.assert_allclose(u.cm_s_to_m_s(cm), [u.cm_s_to_m_s(int(v)) for v in cm])
    np.testing.assert_allclose(u.mg_to_m_s2(mg), [u.mg_to_m_s2(int(v)) for v in mg])


# --- ISA: reference table (ICAO standard atmosphere, geopotential altitude) ---------------------

ISA_TABLE = [  # h m, p Pa, T K
    (0.0, 101325.0, 288.15),
    (500.0, 95460.8, 284.9),
    (1000.0, 89874.6, 281.65),
    (2000.0, 79495.2, 275.15),
    (5000.0, 54019.9, 255.65),
    (11000.0, 22632.1, 216.65),
]


@pytest.mark.parametrize(("h", "p", "t"), ISA_TABLE)
def test_isa_table(h, p, t):
    assert u.isa_pressure_pa(h) == pytest.approx(p, abs=2.0)
    assert u.isa_temperature_k(h) == pytest.approx(t, abs=1e-3)
    assert u.isa_altitude_m(p) == pytest.approx(h, abs=0.3)


def test_isa_exponent():
    assert pytest.approx(5.25588, abs=1e-5) == u.ISA_EXPONENT


@FAST
@given(st.floats(-400.0, 11000.0))
def test_isa_round_trip(h):
    assert u.isa_altitude_m(u.isa_pressure_pa(h)) == pytest.approx(h, abs=1e-6)


def test_isa_slope_is_minus_rho_g():
    # hydrostatic check, a second derivation: dp/dh = -rho g with rho = p / (R T)
    h, dh = 488.0, 0.01
    dpdh = (u.isa_pressure_pa(h + dh) - u.isa_pressure_pa(h - dh)) / (2 * dh)
    rho = u.isa_pressure_pa(h) / (u.ISA_R_AIR_J_KG_K * u.isa_temperature_k(h))
    assert dpdh == pytest.approx(-rho * u.G0_M_S2, rel=1e-6)


# --- geodetic <-> NED ---------------------------------------------------------------------------


def test_home_default_is_px4_sitl():
    h = u.DEFAULT_HOME
    assert (h.lat_deg, h.lon_deg, h.alt_m) == (47.397742, 8.545594, 488.0)
    assert u.ned_to_geodetic(0.0, 0.0, 0.0) == (47.397742, 8.545594, 488.0)
    assert u.ned_to_wire(0.0, 0.0, 0.0) == (473977420, 85455940, 488000)


def test_one_km_north_and_east_by_hand():
    lat, lon, alt = u.ned_to_geodetic(1000.0, 1000.0, -10.0)
    assert lat - 47.397742 == pytest.approx(math.degrees(1000.0 / 6378137.0), rel=1e-12)
    r_east = 6378137.0 * math.cos(math.radians(47.397742))
    assert lon - 8.545594 == pytest.approx(math.degrees(1000.0 / r_east), rel=1e-12)
    assert alt == 498.0


def _haversine_m(lat1, lon1, lat2, lon2, r=u.EARTH_RADIUS_M):
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


@FAST
@given(st.floats(-2000.0, 2000.0), st.floats(-2000.0, 2000.0))
def test_flat_earth_agrees_with_great_circle_near_home(n, e):
    lat, lon, _ = u.ned_to_geodetic(n, e, 0.0)
    d = _haversine_m(47.397742, 8.545594, lat, lon)
    assert d == pytest.approx(math.hypot(n, e), rel=1e-3, abs=1e-6)


@FAST
@given(st.floats(-5000.0, 5000.0), st.floats(-5000.0, 5000.0), st.floats(-3000.0, 400.0))
def test_ned_wire_round_trip_within_resolution(n, e, d):
    n2, e2, d2 = u.wire_to_ned(*u.ned_to_wire(n, e, d))
    assert abs(n2 - n) <= 0.5e-7 * math.pi / 180 * u.EARTH_RADIUS_M + 1e-9  # 5.6 mm
    assert abs(e2 - e) <= 0.5e-7 * math.pi / 180 * u.DEFAULT_HOME.m_per_rad_lon + 1e-9
    assert abs(d2 - d) <= 0.5e-3 + 1e-9
    n3, e3, d3 = u.geodetic_to_ned(*u.ned_to_geodetic(n, e, d))
    assert (n3, e3, d3) == pytest.approx((n, e, d), abs=1e-8)


def test_other_home():
    home = u.Home(-33.9, 151.2, 10.0)
    n, e, d = u.wire_to_ned(*u.ned_to_wire(100.0, -50.0, -5.0, home), home)
    assert (n, e, d) == pytest.approx((100.0, -50.0, -5.0), abs=0.01)


@FAST
@given(st.floats(-5000.0, 5000.0), st.floats(-5000.0, 5000.0), st.floats(-3000.0, 400.0))
def test_ned_to_wire_equals_composition_of_the_scalar_conversions(n, e, d):
    lat, lon, alt = u.ned_to_geodetic(n, e, d)
    expected = (u.deg_to_dege7(lat), u.deg_to_dege7(lon), u.m_to_mm(alt))
    got = u.ned_to_wire(n, e, d)
    assert all(abs(a - b) <= 1 for a, b in zip(got, expected, strict=True))  # last-ulp ties
