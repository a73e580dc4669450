"""MAVSDK (the native binding, ``pip install mavsdk``), as a user would point it at PX4 SITL,
against the real simulator and autopilot processes on loopback: it discovers a PX4 autopilot on
the API port (14540 + N), reads telemetry, gets and sets parameters, arms and disarms, and flies
offboard: a position setpoint 2 m up, then LAND until the autopilot disarms on the ground.

The simulator runs lockstep paced at 4x real time (``--speed-factor 4``): MAVSDK streams its
offboard setpoints on the wall clock (20 Hz), so at full lockstep speed they would be far apart
in sim time; PX4 users pace their simulator the same way for MAVSDK."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from mavsdk_sitl import flight_modes, mavsdk_vehicle, try_arm, until

from protocols.ports import find_free_instance

mavsdk = pytest.importorskip("mavsdk")
pytestmark = pytest.mark.system


@pytest.fixture(scope="module")
def vehicle() -> Iterator[Any]:
    with mavsdk_vehicle(find_free_instance(), ["--sensors", "ideal", "--speed-factor", "4"],
                        ["--estimator", "truth"]) as system:
        yield system


def test_mavsdk_discovers_a_px4_autopilot_and_reads_its_telemetry(vehicle: Any) -> None:
    from mavsdk import Autopilot
    from mavsdk.plugins.telemetry import LandedState, Telemetry

    assert vehicle.get_system_id() == 1
    assert vehicle.autopilot_type() == Autopilot.PX4
    tel = Telemetry(vehicle)
    assert until(lambda: tel.landed_state() == LandedState.ON_GROUND)
    assert not tel.armed()
    pv = tel.position_velocity_ned()
    assert abs(pv.position.down_m) < 0.05 and abs(pv.position.north_m) < 0.05
    att = tel.attitude_euler()
    assert abs(att.roll_deg) < 1.0 and abs(att.pitch_deg) < 1.0


def test_mavsdk_gets_and_sets_parameters(vehicle: Any) -> None:
    from mavsdk.plugins.param import Param

    par = Param(vehicle)
    assert par.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
    par.set_param_float("MIS_TAKEOFF_ALT", 3.0)
    assert par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(3.0)
    assert par.get_param_int("EFL_SP_STAMPED") == 0  # setpoints apply on receipt, as in PX4
    with pytest.raises(Exception):  # noqa: B017 (MAVSDK's ParamError: out of range, refused)
        par.set_param_float("MIS_TAKEOFF_ALT", 1000.0)
    assert par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(3.0)


def test_mavsdk_arms_flies_offboard_and_lands(vehicle: Any) -> None:
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

    tel, act, off = Telemetry(vehicle), Action(vehicle), Offboard(vehicle)
    # MAVSDK streams the setpoints on the wall clock (20 Hz): 1 s of the pair's clock at 4x
    # is 0.25 s of wall, which a MAVSDK thread starved of CPU misses
    Param(vehicle).set_param_float("COM_OF_LOSS_T", 10.0)
    assert until(lambda: try_arm(act))
    assert until(tel.armed)
    act.disarm()
    assert until(lambda: not tel.armed())
    assert until(lambda: try_arm(act))
    off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
    off.start()
    assert until(lambda: tel.flight_mode() == FlightMode.OFFBOARD)
    assert until(lambda: tel.position_velocity_ned().position.down_m < -1.5), \
        tel.position_velocity_ned()
    off.stop()
    with flight_modes(tel) as seen:
        act.land()
        assert until(lambda: FlightMode.LAND in seen), seen
        assert until(lambda: not tel.armed())  # landed: the autopilot disarms
    assert until(lambda: tel.landed_state() == LandedState.ON_GROUND)
    assert abs(tel.position_velocity_ned().position.down_m) < 0.1
