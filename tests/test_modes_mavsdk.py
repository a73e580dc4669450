"""System test: the modes a user drives with MAVSDK's Action and ManualControl plugins, as with
PX4 SITL, against the real simulator and autopilot processes, both at a home that is not PX4's
(``--home``, Sydney): ``Action.takeoff`` to the takeoff altitude (then AUTO.LOITER), ``hold``,
``goto_location`` 2 m north, ``return_to_launch`` (climb, home, land, disarm); and position
mode: ``ManualControl.start_position_control`` with the sticks streamed, a forward stick flies
north, centred sticks hold, the sticks stopped: HOLD, then ``land``. The map's view (HOME_POSITION,
GLOBAL_POSITION_INT, GPS_RAW_INT as MAVSDK reads them) is at the configured home.

Verdicts wait generously for each state (the simulator paced at 4x real time, since MAVSDK
streams the sticks on the wall clock); none hangs on how fast the machine is."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from mavsdk_sitl import flight_modes, mavsdk_vehicle
from mavsdk_sitl import try_arm as _arm
from mavsdk_sitl import until as _until

from protocols.ports import find_free_instance

mavsdk = pytest.importorskip("mavsdk")
pytestmark = pytest.mark.system
HOME = (-33.9, 151.2, 100.0)
HOME_ARG = ",".join(f"{x:g}" for x in HOME)
R = 6_378_137.0  # the flat-earth model's radius, m


@pytest.fixture(scope="module")
def vehicle() -> Iterator[Any]:
    with mavsdk_vehicle(find_free_instance(531),
                        ["--sensors", "ideal", "--gps", "--speed-factor", "4",
                         f"--home={HOME_ARG}"],
                        ["--estimator", "truth", f"--home={HOME_ARG}"]) as system:
        yield system


def _take_off(act: Any, tel: Any) -> None:
    from mavsdk.plugins.telemetry import FlightMode

    act.set_takeoff_altitude(1.5)
    assert _until(lambda: _arm(act))
    with flight_modes(tel) as seen:
        act.takeoff()
        assert _until(lambda: FlightMode.TAKEOFF in seen), seen
        assert _until(lambda: seen[-1] == FlightMode.HOLD  # takeoff done
                      and FlightMode.TAKEOFF in seen), seen
    assert tel.position().relative_altitude_m == pytest.approx(1.5, abs=0.2)


def test_mavsdk_takeoff_hold_goto_return_to_launch(vehicle: Any) -> None:
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import FixType, FlightMode, Telemetry

    act, tel = Action(vehicle), Telemetry(vehicle)
    act.set_return_to_launch_altitude(1.5)
    _take_off(act, tel)
    home = tel.home()
    assert (home.latitude_deg, home.longitude_deg) == pytest.approx(HOME[:2], abs=1e-6)
    assert home.absolute_altitude_m == pytest.approx(HOME[2], abs=0.1)
    assert _until(lambda: tel.gps_info().fix_type == FixType.FIX_3D)
    assert tel.gps_info().num_satellites > 0
    raw = tel.raw_gps()
    assert raw.absolute_altitude_m == pytest.approx(HOME[2] + 1.5, abs=0.3)
    act.hold()
    assert _until(lambda: tel.flight_mode() == FlightMode.HOLD)
    lat = HOME[0] + math.degrees(2.0 / R)
    act.goto_location(lat, HOME[1], HOME[2] + 1.5, 0.0)

    def north_at_2_m() -> bool:
        p = tel.position_velocity_ned().position
        return abs(p.north_m - 2.0) < 0.3 and abs(p.east_m) < 0.3

    assert _until(north_at_2_m), tel.position_velocity_ned()
    pos = tel.position()
    assert pos.latitude_deg == pytest.approx(lat, abs=0.3 / R * 180 / math.pi * 2)
    assert pos.relative_altitude_m == pytest.approx(1.5, abs=0.3)
    with flight_modes(tel) as seen:
        act.return_to_launch()
        assert _until(lambda: FlightMode.RETURN_TO_LAUNCH in seen), seen
        assert _until(lambda: not tel.armed())  # RTL lands and disarms
    # PX4 stays in AUTO.RTL through the descent that ends its RTL (it is not AUTO.LAND)
    assert FlightMode.LAND not in seen[seen.index(FlightMode.RETURN_TO_LAUNCH):], seen
    p = tel.position_velocity_ned().position
    assert math.hypot(p.north_m, p.east_m) < 0.6 and abs(p.down_m) < 0.1


class _Sticks:
    """MANUAL_CONTROL streamed at 20 Hz (wall clock) as a joystick would, until stopped."""

    def __init__(self, mc: Any) -> None:
        self.mc = mc
        self.xyzr = (0.0, 0.0, 0.5, 0.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.mc.set_manual_control_input(*self.xyzr)
            time.sleep(0.05)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def test_mavsdk_manual_control_position_hold(vehicle: Any) -> None:
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.manual_control import ManualControl, ManualControlError
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    act, tel = Action(vehicle), Telemetry(vehicle)
    # (the sticks come on the wall clock, 20 Hz: 4 s of the pair's clock at 4x is 1 s of wall,
    # the longest a starved test thread may stall them)
    Param(vehicle).set_param_float("COM_RC_LOSS_T", 4.0)
    assert _until(lambda: not tel.armed())  # (after the test before)
    _take_off(act, tel)
    sticks = _Sticks(ManualControl(vehicle))
    try:
        mc = sticks.mc

        def start_posctl() -> bool:
            try:
                mc.start_position_control()
            except ManualControlError:  # (refused until the stick stream is fresh)
                time.sleep(0.1)
                return False
            return True

        assert _until(start_posctl)
        assert _until(lambda: tel.flight_mode() == FlightMode.POSCTL)
        north0 = tel.position_velocity_ned().position.north_m
        sticks.xyzr = (0.2, 0.0, 0.5, 0.0)  # forward at 0.2: 1 m/s north (heading north)
        assert _until(lambda: tel.position_velocity_ned().position.north_m > north0 + 1.0,
                      60.0)
        sticks.xyzr = (0.0, 0.0, 0.5, 0.0)
        last = [tel.position_velocity_ned().position]

        def still() -> bool:  # two positions 0.5 s apart within 5 cm of each other
            time.sleep(0.5)
            p = tel.position_velocity_ned().position
            q, last[0] = last[0], p
            return math.hypot(p.north_m - q.north_m, p.east_m - q.east_m) < 0.05
        assert _until(still)
        assert tel.flight_mode() == FlightMode.POSCTL
        assert last[0].north_m > north0 + 1.0 and abs(last[0].down_m + 1.5) < 0.3
    finally:
        sticks.stop()
    assert _until(lambda: tel.flight_mode() == FlightMode.HOLD)  # sticks lost
    act.land()
    assert _until(lambda: not tel.armed())
