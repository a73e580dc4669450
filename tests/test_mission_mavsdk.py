"""System test: MAVSDK's Mission plugin, as a user drives PX4 SITL, against the real simulator
and autopilot processes: a 6-waypoint mission uploaded, downloaded back, flown in AUTO.MISSION
(arm, ``start_mission``: the vehicle climbs to the first waypoint's altitude and flies each),
its progress followed to the end (MISSION_CURRENT / MISSION_ITEM_REACHED as MAVSDK reads them),
then the hold PX4 ends a mission in, RTL and the landing's disarm.

The upload and the download run with the lockstep clock held (``ClockHold``: flow control on
the truth link, docs/PROTOCOL.md): MAVSDK's mission timeouts are wall time, the autopilot's
re-requests and its transfer timeout are its clock's (as PX4's in lockstep SITL), and a pair
running 50x real time beside a MAVSDK starved of CPU on a busy core abandoned the upload
within a tenth of a wall second. Held, each frame waits up to the simulator's flow-control
hold (0.1 s of wall time), so the autopilot's clock runs about 50 times slower than real time
and both sides' timeouts are wall-clock scale."""

from __future__ import annotations

import contextlib
import math
import socket
import threading
from collections.abc import Iterator
from typing import Any

import pytest
from mavsdk_sitl import flight_modes, mavsdk_vehicle, try_arm, until

from protocols.mavlink import MavCodec
from protocols.ports import find_free_instance, truth_port
from protocols.units import ned_to_geodetic

mavsdk = pytest.importorskip("mavsdk")
pytestmark = pytest.mark.system
WAYPOINTS_NE = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (-1.0, 1.0), (0.0, 0.0)]


class ClockHold(threading.Thread):
    """The truth port's listener of instance ``n``: while ``held`` is set it asks the simulator
    (SIM_CLOCK_CONSUMED, every 20 ms of wall time) to run no further than the newest truth
    time it has read plus 1 us; cleared, it sends lead 0 (no flow control) once."""

    def __init__(self, n: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", truth_port(n)))
        self.sock.settimeout(0.02)
        self.codec = MavCodec(255, 190)
        self.held = threading.Event()
        self.done = threading.Event()
        self.peer: tuple[str, int] | None = None
        self.t_us = 0

    def _report(self, lead_us: int) -> None:
        if self.peer is not None:
            with contextlib.suppress(OSError):
                self.sock.sendto(self.codec.encode(self.codec.mav.sim_clock_consumed_encode(
                    self.t_us, lead_us)), self.peer)

    def run(self) -> None:
        was_held = False
        while not self.done.is_set():
            try:
                data, self.peer = self.sock.recvfrom(65535)
                for m in self.codec.parse(data):
                    if m.get_type() == "HIL_STATE_QUATERNION":
                        self.t_us = max(self.t_us, int(m.time_usec))
            except (TimeoutError, OSError):
                pass
            if self.held.is_set():
                self._report(1)
            elif was_held:
                self._report(0)
            was_held = self.held.is_set()

    @contextlib.contextmanager
    def holding(self) -> Iterator[None]:
        self.held.set()
        try:
            yield
        finally:
            self.held.clear()

    def close(self) -> None:
        self.done.set()
        self.join(2.0)
        self.sock.close()


@pytest.fixture(scope="module")
def vehicle() -> Iterator[tuple[Any, ClockHold]]:
    n = find_free_instance(521)
    hold = ClockHold(n)
    hold.start()
    try:
        with mavsdk_vehicle(n, ["--sensors", "ideal"], ["--estimator", "truth"],
                            armable=False) as system:
            yield system, hold
    finally:
        hold.close()


def test_mavsdk_mission_upload_download_fly(vehicle: tuple[Any, ClockHold]) -> None:
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    items = []
    for n, e in WAYPOINTS_NE:
        lat, lon, _ = ned_to_geodetic(n, e, 0.0)
        items.append(MissionItem(lat, lon, 2.0, 1.5, False, math.nan, math.nan,
                                 MissionItem.CameraAction.NONE, math.nan, math.nan, 0.4,
                                 math.nan, math.nan, MissionItem.VehicleAction.NONE))
    system, hold = vehicle
    mission, act, tel = Mission(system), Action(system), Telemetry(system)
    assert until(lambda: hold.peer is not None)  # (the truth stream runs)
    with hold.holding():
        mission.upload_mission(MissionPlan(items))
        back = mission.download_mission()
    assert len(back.mission_items) == 6
    for a, b in zip(items, back.mission_items, strict=True):
        assert b.latitude_deg == pytest.approx(a.latitude_deg, abs=1e-7)
        assert b.longitude_deg == pytest.approx(a.longitude_deg, abs=1e-7)
        assert b.relative_altitude_m == pytest.approx(2.0)
    assert until(lambda: try_arm(act))  # (refused until the sensor data are fresh)
    assert until(tel.armed)
    with flight_modes(tel) as seen:
        mission.start_mission()
        assert until(lambda: FlightMode.MISSION in seen), seen
        assert until(mission.is_mission_finished), mission.mission_progress()
    progress = mission.mission_progress()
    assert (progress.current, progress.total) == (6, 6)
    assert until(lambda: tel.flight_mode() == FlightMode.HOLD)  # PX4: AUTO.LOITER
    act.return_to_launch()
    assert until(lambda: not tel.armed())  # RTL lands and disarms
    p = tel.position_velocity_ned().position
    assert math.hypot(p.north_m, p.east_m) < 0.6 and abs(p.down_m) < 0.1
