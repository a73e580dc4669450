"""The simulator's clock hold (SIM_CLOCK_HOLD, docs/PROTOCOL.md): a simulator started paused
sends its first frame only; a ground station's hold at T lets the frames up to T go and no
further, for as long as it repeats the hold (longer than FLOW_HOLD_S, the bound of a
SIM_CLOCK_CONSUMED hold); meanwhile the simulator's HEARTBEAT goes to the autopilot and
SIM_CLOCK_HOLD with the time it stands at to the ground station; a release lets every frame
go, once, in order. The fake ground station moves on when the fake autopilot has counted the
simulator's heartbeats (counters, not the machine's speed). Both lockstep paths."""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import HilSensor, MavCodec
from protocols.ports import find_free_instance, simulator_port, truth_port
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.loop import FLOW_HOLD_S, LoopOptions, SimulatorLoop
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

N_FRAMES = 100
HOLD_FRAME = 40
WAIT_S = 60.0  # bounds a failure only


class _Autopilot(threading.Thread):
    """Answers each new HIL_SENSOR once; counts the simulator's HEARTBEATs."""

    def __init__(self, sim_addr: tuple[str, int]) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sim_addr = sim_addr
        self.frames: list[int] = []
        self.heartbeats = 0
        self.done = threading.Event()

    def run(self) -> None:
        codec = MavCodec(1, 1)
        hb = codec.heartbeat(autopilot=dialect.MAV_AUTOPILOT_PX4)
        while not self.done.is_set():
            if not self.frames:
                self.sock.sendto(hb, self.sim_addr)
            if not select.select([self.sock], [], [], 0.02)[0]:
                continue
            for m in codec.parse_si(self.sock.recv(65535)):
                if type(m) is HilSensor:
                    t = m.time_usec
                    if not self.frames or t > self.frames[-1]:
                        self.frames.append(t)
                        self.sock.sendto(codec.hil_actuator_controls(t, [0.0] * 4, 0, 1),
                                         self.sim_addr)
                elif type(m) is dialect.MAVLink_heartbeat_message:
                    self.heartbeats += 1


class _GroundStation(threading.Thread):
    """On the truth port: waits for two heartbeats of the paused clock, holds at frame
    ``HOLD_FRAME`` until two more came after the simulator said it stands there, releases."""

    def __init__(self, lp: SimulatorLoop, ap: _Autopilot, inst: int, dt_usec: int) -> None:
        super().__init__(daemon=True)
        self.lp, self.ap, self.dt_usec = lp, ap, dt_usec
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", truth_port(inst)))
        self.codec = MavCodec(255, 190)
        self.peer = lp.truth_sock.getsockname()
        self.paused_frames: list[int] | None = None
        self.held_frames: list[int] | None = None
        self.held_at: list[int] = []  # SIM_CLOCK_HOLD times from the simulator
        self.wall_held_s = 0.0

    def _hold(self, t_usec: int, hold: int) -> None:
        self.sock.sendto(self.codec.pack(dialect.MAVLink_sim_clock_hold_message, t_usec, hold),
                         self.peer)

    def _take(self) -> None:
        while select.select([self.sock], [], [], 0.0)[0]:
            for m in self.codec.parse(self.sock.recv(65535)):
                if m.get_msgId() == dialect.MAVLINK_MSG_ID_SIM_CLOCK_HOLD and m.hold:
                    self.held_at.append(int(m.time_usec))

    def _until(self, pred: Callable[[], bool]) -> bool:
        end = time.monotonic() + WAIT_S
        while time.monotonic() < end:
            if pred():
                return True
            if self.paused_frames is not None:  # (repeated: the hold lasts while it is)
                self._hold(HOLD_FRAME * self.dt_usec, 1)
            self._take()
            time.sleep(0.02)
        return False

    def run(self) -> None:
        try:
            self._steps()
        finally:  # released whatever happened: the run ends, the assertions tell
            self._hold(0, 0)

    def _steps(self) -> None:
        ap = self.ap
        if not self._until(lambda: ap.heartbeats >= 2):
            return
        self.paused_frames = list(ap.frames)
        t_hold = HOLD_FRAME * self.dt_usec
        if not self._until(lambda: t_hold in self.held_at):
            return
        beats = ap.heartbeats
        t0 = time.monotonic()
        if not self._until(lambda: ap.heartbeats >= beats + 2
                           and time.monotonic() - t0 > FLOW_HOLD_S):
            return
        self.wall_held_s = time.monotonic() - t0
        self.held_frames = list(ap.frames)


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
def test_a_paused_clock_is_held_where_the_ground_station_says_then_released(
        kernel_io: bool) -> None:
    inst = find_free_instance(start=40 + random.randrange(400))
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig(),
                         rng=np.random.default_rng(1))
    lp = SimulatorLoop(core, LoopOptions(instance=inst, duration_s=N_FRAMES * core.dt_s,
                                         paused=True))
    lp.kernel_io = kernel_io and lp.kernel_io
    ap = _Autopilot(("127.0.0.1", simulator_port(inst)))
    gs = _GroundStation(lp, ap, inst, core.dt_usec)
    gs.start()
    ap.start()
    try:
        lp.run()
    finally:
        ap.done.set()
        ap.join(2.0)
        gs.join(2.0)
        gs.sock.close()
        lp.close()
    dt = core.dt_usec
    assert gs.paused_frames == [0]  # paused: the first frame only
    assert gs.held_frames == [k * dt for k in range(HOLD_FRAME + 1)]  # up to the hold, no more
    assert HOLD_FRAME * dt in gs.held_at and set(gs.held_at) <= {0, HOLD_FRAME * dt}
    assert gs.wall_held_s > FLOW_HOLD_S  # held longer than a SIM_CLOCK_CONSUMED hold may
    assert ap.frames == [k * dt for k in range(N_FRAMES)]  # released: every frame, once
    assert ap.heartbeats >= 4  # every FLOW_KEEPALIVE_S of the holds
