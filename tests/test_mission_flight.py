"""Missions, RTL and reposition flown in process: the autopilot core and its ground link against
the real ``simulator.core.SimulatorCore``, one datagram per frame through the lockstep kernel,
no sockets or clocks (as tests/test_golden_autopilot.py flies), ideal sensors and the truth
attitude/altitude (``estimator truth``). x/y are the autopilot's own navigation estimate (the
position the controller flies on), so "reached" is judged on it; the true position is checked
beside it."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from autopilot import mode_map
from autopilot.gcs_link import GcsLink
from autopilot.state_machine import State
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from gcs.lab.scenarios import PAPER_DRAG_COEFFICIENT
from protocols import px4_modes
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.units import DEFAULT_HOME, ned_to_geodetic
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

GCS_ADDR = ("127.0.0.1", 14550)
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
HZ = 250.0


class Flight:
    """The simulator, the autopilot core and its link, and an in-memory ground station that
    answers the mission protocol from ``items`` and records what it receives."""

    def __init__(self) -> None:
        vehicle = load_vehicle("paper").with_rotor_drag(PAPER_DRAG_COEFFICIENT)  # (the paper's)
        self.sim = SimulatorCore(vehicle, PlantConfig(), SensorConfig.ideal(), imu_rate_hz=HZ,
                                 rng=np.random.default_rng(3))
        self.core = AutopilotCore(AutopilotConfig(vehicle, rate_hz=HZ, estimator="truth"))
        self.link = GcsLink(self.core)
        self.gcs = MavCodec(255, 190)
        self.rx = MavCodec(255, 190)
        self.items: list[Any] = []
        self.got: list[tuple[float, Any]] = []  # (sim time s, message) the GCS received
        self.reached_at: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # seq: (nav p, true p)

    def send(self, cls: Any, *args: Any) -> None:
        self._receive(self.link.handle(self.gcs.pack(cls, *args), GCS_ADDR))

    def command(self, cmd: int, *p: float) -> int:
        """COMMAND_LONG; its COMMAND_ACK result."""
        n = len(self.got)
        p7 = [*p, *([math.nan] * (7 - len(p)))]
        self.send(mav.MAVLink_command_long_message, 1, 1, cmd, 0, *p7)
        acks = [m for _, m in self.got[n:] if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1
        return int(acks[0].result)

    def _receive(self, out: list[tuple[Any, bytes]]) -> None:
        for _, data in out:
            for m in self.rx.parse(data):
                self.got.append((self.core.t_s, m))
                t = m.get_type()
                if t == "MISSION_REQUEST_INT":
                    self._receive(self.link.handle(self.gcs.encode(self.items[m.seq]), GCS_ADDR))
                elif t == "MISSION_ITEM_REACHED":
                    p_true = np.array(self.sim.plant.p_ned, dtype=float)
                    self.reached_at[m.seq] = (self.core.flight.meas.p_ned.copy(), p_true)

    def upload(self, items: list[Any]) -> int:
        """The whole upload; the MISSION_ACK's type."""
        self.items = items
        n = len(self.got)
        self.send(mav.MAVLink_mission_count_message, 1, 1, len(items), 0)
        acks = [m for _, m in self.got[n:] if m.get_type() == "MISSION_ACK"]
        assert len(acks) == 1
        return int(acks[0].type)

    def run(self, seconds: float, until: Any = None) -> None:
        sim, core = self.sim, self.core
        for _ in range(round(seconds * HZ)):
            data = bytes(sim.datagram())
            n = len(data)
            core.rx[:n] = np.frombuffer(data, np.uint8)
            k = core.lockstep_frame(core.rx, n)
            assert k > 0
            self._receive(self.link.poll())
            assert sim.apply_actuators(sim.codec.parse_si(core.tx[:k].tobytes())[0])
            assert sim.crash_time_usec is None
            if until is not None and until():
                return

    def reached(self) -> list[int]:
        return [m.seq for _, m in self.got if m.get_type() == "MISSION_ITEM_REACHED"]


def _item(seq: int, cmd: int, north_m: float = 0.0, east_m: float = 0.0, alt_m: float = 0.0,
          p1: float = 0.0, p2: float = 0.0, frame: int = REL) -> Any:
    lat, lon, _ = ned_to_geodetic(north_m, east_m, 0.0)
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, 0, 1, p1, p2, 0.0, math.nan, round(lat * 1e7), round(lon * 1e7),
        alt_m, 0)


def _armed_and_ready(f: Flight) -> None:
    f.run(0.5)
    assert f.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED


MISSION = [
    _item(0, mav.MAV_CMD_NAV_TAKEOFF, alt_m=2.0),
    _item(1, mav.MAV_CMD_NAV_WAYPOINT, north_m=3.0, alt_m=2.0, p2=0.3),
    _item(2, mav.MAV_CMD_DO_CHANGE_SPEED, p1=1.0, p2=1.0, frame=mav.MAV_FRAME_MISSION),
    _item(3, mav.MAV_CMD_NAV_WAYPOINT, north_m=3.0, east_m=3.0, alt_m=3.0, p1=1.0, p2=0.3),
    _item(4, mav.MAV_CMD_NAV_LOITER_TIME, east_m=2.0, alt_m=3.0, p1=1.0),
    _item(5, mav.MAV_CMD_NAV_LAND, north_m=0.0, east_m=0.0),
]
TARGETS_NED = {1: (3.0, 0.0, -2.0), 3: (3.0, 3.0, -3.0), 4: (0.0, 2.0, -3.0)}


def test_mission_flies_every_item_in_order_and_lands() -> None:
    f = Flight()
    assert f.upload(MISSION) == mav.MAV_MISSION_ACCEPTED
    _armed_and_ready(f)
    assert f.command(mav.MAV_CMD_MISSION_START, 0, 5) == mav.MAV_RESULT_ACCEPTED
    assert f.core.state is State.MISSION
    inside_3: list[float] = []  # when the estimate first came within item 3's radius

    def done() -> bool:
        p = f.core.flight.meas.p_ned
        t = TARGETS_NED[3]
        if (not inside_3 and f.core.mission.current == 3
                and math.hypot(p[0] - t[0], p[1] - t[1]) <= 0.3 and abs(p[2] - t[2]) <= 0.8):
            inside_3.append(f.core.t_s)
        return f.core.state is State.DISARMED

    f.run(60.0, until=done)
    assert f.reached() == [0, 1, 2, 3, 4, 5]
    acc = {1: 0.3, 3: 0.3, 4: 2.0}  # (item 4: NAV_ACC_RAD)
    tick = 0.02  # (the check saw the position one control tick before the GCS's record)
    for seq, target in TARGETS_NED.items():
        nav, true = f.reached_at[seq]
        assert math.hypot(nav[0] - target[0], nav[1] - target[1]) <= acc[seq] + tick
        assert abs(nav[2] - target[2]) <= 0.8 + tick
        assert np.linalg.norm(true - nav) < 0.2  # ideal sensors: the estimate is near truth
    nav, true = f.reached_at[5]  # landed at the NAV_LAND item's position
    assert math.hypot(true[0], true[1]) < 0.5 and abs(true[2]) < 0.1
    currents = [m for _, m in f.got if m.get_type() == "MISSION_CURRENT"]
    assert [m.seq for m in currents][:1] == [0]
    seqs = [m.seq for m in currents]
    assert seqs == sorted(seqs)  # never back
    assert sorted(set(seqs)) == [0, 1, 3, 4, 5]  # (item 2, DO_CHANGE_SPEED, is passed at once)
    assert currents[-1].mission_state == mav.MISSION_STATE_COMPLETE
    t_reach = {m.seq: t for t, m in f.got if m.get_type() == "MISSION_ITEM_REACHED"}
    assert 0.99 <= t_reach[3] - inside_3[0] <= 1.1  # item 3's hold time, 1 s (+- a tick)


def test_mission_ending_in_a_waypoint_holds_there() -> None:
    f = Flight()
    f.upload(MISSION[:2])
    _armed_and_ready(f)
    assert f.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     px4_modes.MainMode.AUTO, px4_modes.AutoSubMode.MISSION) == 0
    f.run(20.0, until=lambda: f.core.state is State.HOLD)
    assert f.reached() == [0, 1] and f.core.state is State.HOLD
    f.run(2.0)
    assert np.allclose(f.core.flight.meas.p_ned, TARGETS_NED[1], atol=0.35)
    assert mode_map.px4_mode(f.core.state) == (px4_modes.MainMode.AUTO,
                                               px4_modes.AutoSubMode.LOITER)


def test_mission_refused_without_a_mission_and_on_the_ground_rtl_denied() -> None:
    f = Flight()
    _armed_and_ready(f)
    assert f.command(mav.MAV_CMD_MISSION_START, 0, 0) == mav.MAV_RESULT_DENIED
    assert f.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     px4_modes.MainMode.AUTO, px4_modes.AutoSubMode.MISSION) \
        == mav.MAV_RESULT_DENIED
    assert f.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_DENIED
    assert f.core.state is State.ARMED_IDLE


def test_takeoff_reposition_then_return_to_launch() -> None:
    f = Flight()
    _armed_and_ready(f)
    f.core.params.set("RTL_RETURN_ALT", 4.0)
    assert f.command(mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    f.run(15.0, until=lambda: f.core.state is State.HOLD)
    lat, lon, alt = ned_to_geodetic(2.0, -3.0, -2.0)
    assert f.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, alt) == 0
    f.run(16.0)
    assert f.core.state is State.HOLD
    assert np.allclose(f.sim.plant.p_ned, (2.0, -3.0, -2.0), atol=0.3)
    assert f.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_ACCEPTED
    assert f.core.state is State.RTL
    top = [0.0]

    def landing() -> bool:
        top[0] = min(top[0], float(f.sim.plant.p_ned[2]))
        return f.core.state is not State.RTL

    f.run(20.0, until=landing)
    assert f.core.state is State.LANDING
    assert top[0] == pytest.approx(-4.0, abs=0.3)  # climbed to RTL_RETURN_ALT first
    f.run(20.0, until=lambda: f.core.state is State.DISARMED)
    p = f.sim.plant.p_ned
    assert f.core.state is State.DISARMED and math.hypot(p[0], p[1]) < 0.5
    assert DEFAULT_HOME.alt_m == pytest.approx(f.core.home_alt_m())
