"""System test: MAVSDK's Mission plugin, as a user drives PX4 SITL, against the real simulator
and autopilot processes: a 6-waypoint mission uploaded, downloaded back, flown in AUTO.MISSION
(arm, ``start_mission``: the vehicle climbs to the first waypoint's altitude and flies each),
its progress followed to the end (MISSION_CURRENT / MISSION_ITEM_REACHED as MAVSDK reads them),
then the hold PX4 ends a mission in, RTL and the landing's disarm."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from procs import start, stop

from protocols.ports import api_remote_port, find_free_instance
from protocols.units import ned_to_geodetic

mavsdk = pytest.importorskip("mavsdk")
pytestmark = pytest.mark.system
WAYPOINTS_NE = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (-1.0, 1.0), (0.0, 0.0)]


def _until(cond: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return cond()


def _arm(act: Any) -> bool:
    from mavsdk.plugins.action import ActionError

    try:
        act.arm()
    except ActionError:
        time.sleep(0.5)
        return False
    return True


@pytest.fixture(scope="module")
def vehicle() -> Iterator[Any]:
    from mavsdk import ComponentType, Configuration, Mavsdk

    n = find_free_instance(521)
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(m.add_any_connection(f"udpin://127.0.0.1:{api_remote_port(n)}")) == 0
        system = m.first_autopilot(300.0)  # (a cold numba cache: the autopilot compiles first)
        assert system is not None, "MAVSDK found no autopilot"
        yield system
    finally:
        assert stop(ap) == 0
        assert stop(sim) == 0


@pytest.mark.wallclock  # failed on one busy core (make test-loaded): RELIABILITY.md
def test_mavsdk_mission_upload_download_fly(vehicle: Any) -> None:
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    items = []
    for n, e in WAYPOINTS_NE:
        lat, lon, _ = ned_to_geodetic(n, e, 0.0)
        items.append(MissionItem(lat, lon, 2.0, 1.5, False, math.nan, math.nan,
                                 MissionItem.CameraAction.NONE, math.nan, math.nan, 0.4,
                                 math.nan, math.nan, MissionItem.VehicleAction.NONE))
    mission, act, tel = Mission(vehicle), Action(vehicle), Telemetry(vehicle)
    mission.upload_mission(MissionPlan(items))
    back = mission.download_mission()
    assert len(back.mission_items) == 6
    for a, b in zip(items, back.mission_items, strict=True):
        assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=1e-7)
        assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=1e-7)
        assert b.relative_altitude_m == pytest.approx(2.0)
    assert _until(lambda: _arm(act), 60.0)  # (refused until the sensor data are fresh)
    assert _until(tel.armed, 10.0)
    mission.start_mission()
    assert _until(lambda: tel.flight_mode() == FlightMode.MISSION, 10.0)
    assert _until(mission.is_mission_finished, 120.0), mission.mission_progress()
    progress = mission.mission_progress()
    assert (progress.current, progress.total) == (6, 6)
    assert _until(lambda: tel.flight_mode() == FlightMode.HOLD, 10.0)  # PX4: AUTO.LOITER
    act.return_to_launch()
    assert _until(lambda: not tel.armed(), 120.0)  # RTL lands and disarms
    p = tel.position_velocity_ned().position
    assert math.hypot(p.north_m, p.east_m) < 0.6 and abs(p.down_m) < 0.1
