"""A configurable home: GPS_RAW_INT, GLOBAL_POSITION_INT and HOME_POSITION at a home that is
not PX4 SITL's, wire values computed by hand; the home's sources (option, PX4_HOME_*
environment) and their validation; the simulator's GPS about the same home decoded by the
autopilot as the local position it encoded."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from autopilot.gcs_link import GcsLink
from autopilot.loop import build_parser
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.units import DEFAULT_HOME, Home, home_from, parse_home
from protocols.vehicle import load_vehicle

SYDNEY = Home(-33.9, 151.2, 100.0)
R = 6_378_137.0  # WGS-84 semi-major axis, m (the flat-earth model's radius)


def _core(home: Home) -> tuple[AutopilotCore, GcsLink]:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth", home=home))
    return core, GcsLink(core)


def _decode(data: bytes | None) -> object:
    assert data is not None
    (m,) = MavCodec(255, 190).parse(data)
    return m


def _frame(core: AutopilotCore, home: Home, t_us: int, p_gps: tuple[float, float, float],
           v_gps: tuple[float, float, float]) -> None:
    """One lockstep datagram of a simulator at ``home``: truth at rest, a HIL_GPS fix."""
    sim = MavCodec(1, 25, home=home)
    z = [0.0, 0.0, 0.0]
    data = (sim.hil_state_quaternion(t_us, [1.0, 0.0, 0.0, 0.0], z, z, z, [0.0, 0.0, -9.81],
                                     home)
            + sim.hil_gps(t_us, p_gps, v_gps, home, satellites_visible=12, eph_cm=80,
                          epv_cm=130)
            + sim.hil_sensor(t_us, [0.0, 0.0, -9.81], z, [0.2, 0.0, 0.4], 100000.0, 100.0,
                             15.0, 0x1FFF))
    rx = np.frombuffer(data, np.uint8).copy()
    core.lockstep_frame(rx, len(data))


def test_gps_raw_int_at_a_non_default_home_by_hand() -> None:
    core, link = _core(SYDNEY)
    _frame(core, SYDNEY, 40_000, (100.0, -50.0, -20.0), (3.0, -4.0, 0.5))
    m = _decode(link.telemetry.message(mav.MAVLINK_MSG_ID_GPS_RAW_INT))
    # 100 m north: 100 / R rad; 50 m west: 50 / (R cos(-33.9 deg)) rad; 20 m up: 120 m AMSL
    lat = round((-33.9 + math.degrees(100.0 / R)) * 1e7)
    lon = round((151.2 - math.degrees(50.0 / (R * math.cos(math.radians(-33.9))))) * 1e7)
    assert lat == -338991017 and lon == 1511994589  # (the numbers, written out once)
    assert (m.lat, m.lon, m.alt) == (lat, lon, 120_000)  # type: ignore[attr-defined]
    assert m.time_usec == 40_000  # type: ignore[attr-defined]
    assert m.fix_type == mav.GPS_FIX_TYPE_3D_FIX  # type: ignore[attr-defined]
    assert (m.eph, m.epv, m.satellites_visible) == (80, 130, 12)  # type: ignore[attr-defined]
    assert m.vel == 500  # type: ignore[attr-defined]  (|(3, -4)| = 5 m/s)
    # course over ground atan2(-4, 3) = -53.130 deg -> 306.87 deg
    assert m.cog == 30687  # type: ignore[attr-defined]


def test_gps_raw_int_before_any_fix_says_no_gps() -> None:
    core, link = _core(SYDNEY)
    m = _decode(link.telemetry.message(mav.MAVLINK_MSG_ID_GPS_RAW_INT))
    assert m.fix_type == mav.GPS_FIX_TYPE_NO_GPS  # type: ignore[attr-defined]
    assert (m.eph, m.vel, m.satellites_visible) == (65535, 65535, 255)  # type: ignore[attr-defined]


def test_no_fix_is_reported_as_no_fix() -> None:
    core, link = _core(SYDNEY)
    sim = MavCodec(1, 25, home=SYDNEY)
    z = [0.0, 0.0, 0.0]
    data = (sim.hil_state_quaternion(8000, [1.0, 0.0, 0.0, 0.0], z, z, z, z, SYDNEY)
            + sim.hil_gps(8000, z, z, SYDNEY, fix_type=0, satellites_visible=0)
            + sim.hil_sensor(8000, z, z, z, 100000.0, 100.0, 15.0, 0x1FFF))
    core.lockstep_frame(np.frombuffer(data, np.uint8).copy(), len(data))
    m = _decode(link.telemetry.message(mav.MAVLINK_MSG_ID_GPS_RAW_INT))
    assert m.fix_type == mav.GPS_FIX_TYPE_NO_FIX  # type: ignore[attr-defined]
    assert m.satellites_visible == 0  # type: ignore[attr-defined]


def test_the_simulators_gps_about_the_same_home_is_the_local_position_it_encoded() -> None:
    core, _ = _core(SYDNEY)
    _frame(core, SYDNEY, 40_000, (100.0, -50.0, -20.0), (0.0, 0.0, 0.0))
    fix = core.gps_fix()
    assert fix is not None
    step = math.radians(1e-7) * R  # half a degE7 step on the wire, at most, each way
    assert fix.p_ned_m == pytest.approx((100.0, -50.0, -20.0), abs=step)


def test_global_position_and_home_position_follow_the_home() -> None:
    core, link = _core(SYDNEY)
    core.flight.observer.state_view[:] = (100.0, -50.0, 0.0, 0.0)
    core._r["z"] = -20.0
    core.home_ned[:] = (0.0, 0.0, 0.0)
    g = _decode(link.telemetry.message(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
    assert (g.lat, g.lon, g.alt) == (-338991017, 1511994589, 120_000)  # type: ignore[attr-defined]
    h = _decode(link.telemetry.message(mav.MAVLINK_MSG_ID_HOME_POSITION))
    assert (h.latitude, h.longitude, h.altitude) == (  # type: ignore[attr-defined]
        -339000000, 1512000000, 100_000)
    assert core.home_alt_m() == 100.0


def test_home_from_option_environment_default() -> None:
    assert home_from(None, {}) == DEFAULT_HOME
    env = {"PX4_HOME_LAT": "-33.9", "PX4_HOME_LON": "151.2", "PX4_HOME_ALT": "100"}
    assert home_from(None, env) == SYDNEY
    assert home_from(None, {"PX4_HOME_ALT": "12.5"}) == Home(DEFAULT_HOME.lat_deg,
                                                             DEFAULT_HOME.lon_deg, 12.5)
    assert home_from(parse_home("1,2,3"), env) == Home(1.0, 2.0, 3.0)


@pytest.mark.parametrize(("env", "what"), [
    ({"PX4_HOME_LAT": "91"}, "latitude"),
    ({"PX4_HOME_LAT": "nan"}, "latitude"),
    ({"PX4_HOME_LON": "-181"}, "longitude"),
    ({"PX4_HOME_ALT": "20000"}, "altitude"),
    ({"PX4_HOME_ALT": "high"}, "PX4_HOME_ALT"),
])
def test_a_bad_home_in_the_environment_is_one_line(env: dict[str, str], what: str) -> None:
    with pytest.raises(ValueError, match=what) as e:
        home_from(None, env)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text", ["1,2", "a,b,c", "90,0,0", "0,0,inf", "1,2,3,4"])
def test_a_bad_home_option_is_refused(text: str) -> None:
    with pytest.raises(ValueError):
        parse_home(text)
    from autopilot.loop import OptionError
    with pytest.raises(OptionError):
        build_parser().parse_args(["--home", text])


@pytest.mark.system
@pytest.mark.parametrize("module", ["autopilot", "simulator"])
def test_cli_bad_home_exits_2_with_one_line(module: str) -> None:
    r = subprocess.run([sys.executable, "-m", module, "--home", "95,0,0"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "latitude" in lines[0], r.stderr
