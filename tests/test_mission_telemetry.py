"""The global frame's telemetry: GLOBAL_POSITION_INT (compiled encoder) and HOME_POSITION,
decoded by pymavlink and checked against ``protocols.units``' conversion of the autopilot's
own estimate; both streamed by default."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.gcs_link import GcsLink
from autopilot.telemetry import GLOBAL_STREAMS
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec, global_position_int_encode_kernel
from protocols.units import DEFAULT_HOME, m_s_to_cm_s, ned_to_wire, rad_to_cdeg
from protocols.vehicle import load_vehicle


def _core() -> tuple[AutopilotCore, GcsLink]:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    return core, GcsLink(core)


def _decode(data: bytes | None) -> object:
    assert data is not None
    (m,) = MavCodec(255, 190).parse(data)
    return m


@pytest.mark.parametrize(("p", "v", "home_z"), [
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0),
    ((12.5, -7.25, -3.5), (1.5, -0.25, 0.5), -0.2),
    ((-1500.0, 2200.0, -120.0), (-20.0, 30.0, -4.0), 1.0),
])
def test_global_position_int_is_the_local_estimate_about_the_home(
        p: tuple[float, float, float], v: tuple[float, float, float], home_z: float) -> None:
    core, link = _core()
    obs = core.flight.observer.state_view
    obs[:] = (p[0], p[1], v[0], v[1])
    core._r["z"], core._r["vz"] = p[2], v[2]
    core.home_z = home_z
    m = _decode(link.telemetry.message(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
    lat, lon, alt = ned_to_wire(*p, DEFAULT_HOME)
    assert (m.lat, m.lon, m.alt) == (lat, lon, alt)  # type: ignore[attr-defined]
    assert m.relative_alt == round((home_z - p[2]) * 1000)  # type: ignore[attr-defined]
    assert (m.vx, m.vy, m.vz) == tuple(round(x * 100) for x in v)  # type: ignore[attr-defined]
    assert m.hdg == 0  # type: ignore[attr-defined]  (yaw 0: north)


def test_home_position_is_where_the_vehicle_armed() -> None:
    core, link = _core()
    core.home_ned[:] = (1.0, -2.0, -0.5)
    m = _decode(link.telemetry.message(mav.MAVLINK_MSG_ID_HOME_POSITION))
    lat, lon, alt = ned_to_wire(1.0, -2.0, -0.5, DEFAULT_HOME)
    assert (m.latitude, m.longitude, m.altitude) == (lat, lon, alt)  # type: ignore[attr-defined]
    assert (m.x, m.y, m.z) == pytest.approx((1.0, -2.0, -0.5))  # type: ignore[attr-defined]
    assert core.home_alt_m() == pytest.approx(DEFAULT_HOME.alt_m + 0.5)


def test_global_streams_are_on_by_default() -> None:
    _, link = _core()
    assert [link.intervals.interval_us(m) for m in GLOBAL_STREAMS] == [100_000, 2_000_000,
                                                                       200_000]


def test_global_position_int_kernel_bytes_equal_pymavlink() -> None:
    """The kernel's frame against pymavlink's encoder of ``protocols.units``' wire values,
    random positions, velocities and yaws; beyond a field's range it saturates."""
    rng = np.random.default_rng(33)
    buf = np.zeros(64, np.uint8)
    origin = np.array([DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg, DEFAULT_HOME.alt_m,
                       DEFAULT_HOME.m_per_rad_lon])
    for k in range(300):
        p = rng.normal(size=3) * 10.0 ** rng.uniform(-1, 4)
        v = rng.normal(size=3) * 10.0 ** rng.uniform(-2, 2)
        home_z, yaw = float(rng.normal()), float(rng.uniform(-4.0, 4.0))
        t_ms = int(rng.integers(0, 2**32))
        n = global_position_int_encode_kernel(buf, 0, k & 0xFF, 1, 1, t_ms, p, v, home_z, yaw,
                                              origin)
        lat, lon, alt = ned_to_wire(*p, DEFAULT_HOME)
        ref = mav.MAVLink_global_position_int_message(
            t_ms, lat, lon, alt, round((home_z - p[2]) * 1000.0),
            *(max(-32767, min(32767, m_s_to_cm_s(x))) for x in v),
            rad_to_cdeg(yaw) % 36000)
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        m.seq = k & 0xFF
        assert bytes(buf[:n]) == ref.pack(m), (p, v, home_z, yaw)
    n = global_position_int_encode_kernel(buf, 0, 0, 1, 1, 0, np.array([1e12, -1e12, math.nan]),
                                          np.array([1e9, -1e9, 0.0]), 0.0, math.nan, origin)
    (g,) = MavCodec(255, 190).parse(bytes(buf[:n]))
    assert (g.lat, g.lon, g.alt, g.vx, g.vy, g.hdg) == (2**31 - 1, -(2**31 - 1), 0, 32767,
                                                        -32767, 65535)
