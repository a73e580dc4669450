"""Golden traces of the autopilot's lockstep frame: seeded flights against the real
``simulator.core.SimulatorCore`` in process (no sockets, no clocks), each summarised by a
SHA-256 digest of its reply stream (every HIL_ACTUATOR_CONTROLS, byte for byte), a digest of
what the ground link sent (command ACKs, STATUSTEXTs, telemetry) and a few numbers.

The flights go through the autopilot's frame as the lockstep loop takes it: each simulator
datagram (HIL_STATE_QUATERNION + HIL_SENSOR) in, one reply out, then the ground link polled;
ground-station messages (commands, setpoint streams) are handed to ``GcsLink`` before the
frame they precede. ``tests/golden/autopilot.json`` holds the recorded values; any change of
the frame's numbers or bytes changes a digest. To re-record after a deliberate change (say why
in the commit): ``python tests/test_golden_autopilot.py --write``.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autopilot.gcs_link import GcsLink
from autopilot.telemetry import GLOBAL_STREAMS
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from gcs.lab.scenarios import PAPER_DRAG_COEFFICIENT
from protocols import px4_modes
from protocols.dialect import eulerfl as mav
from protocols.mavlink import (
    HilSensor,
    HilStateQuaternion,
    MavCodec,
)
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

GOLDEN = Path(__file__).with_name("golden") / "autopilot.json"
GCS = (1, ("127.0.0.1", 14550))  # (link, address) the ground station's messages come from


@dataclass(frozen=True)
class Scenario:
    """One seeded flight: the simulator's and the autopilot's settings and a script of
    ground-station messages by frame index (``script(k, t_us, gcs) -> frames``)."""

    estimator: str
    sensors: str  # "ideal" or "realistic"
    seconds: float
    script: Callable[[int, int, MavCodec], list[bytes]]
    imu_hz: float = 250.0
    control_hz: float = 250.0
    seed: int = 7
    sensor_loss: tuple[int, int] | None = None  # frames [a, b) never reach the autopilot,
    # whose loop then reports the sensor timeout (as its wall clock would)
    params: dict[str, float] = field(default_factory=lambda: {"EFL_SP_STAMPED": 1})


def _cmd(gcs: MavCodec, cmd: int, *params: float) -> bytes:
    p = [*params, *([0.0] * (7 - len(params)))]
    return gcs.pack(mav.MAVLink_command_long_message, 1, 1, cmd, 0, *p)


def _hb(gcs: MavCodec) -> bytes:
    return gcs.pack(mav.MAVLink_heartbeat_message, mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                    0, 0, mav.MAV_STATE_ACTIVE, 3)


def _arm(gcs: MavCodec) -> bytes:
    return _cmd(gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)


def _offboard(gcs: MavCodec) -> bytes:
    return _cmd(gcs, mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(px4_modes.MainMode.OFFBOARD))


def _land(gcs: MavCodec) -> bytes:
    return _cmd(gcs, mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                math.nan)


def _position(gcs: MavCodec, t_ms: int, p: tuple[float, float, float],
              v: tuple[float, float, float], yaw: float, yaw_rate: float,
              mask: int = 0b0000_1100_0000) -> bytes:
    return gcs.pack(mav.MAVLink_set_position_target_local_ned_message, t_ms, 1, 1,
                    mav.MAV_FRAME_LOCAL_NED, mask, *p, *v, 0.0, 0.0, 0.0, yaw, yaw_rate)


def _trajectory(gcs: MavCodec, t0_ms: int, seconds: float, rate_hz: float = 50.0) -> list[bytes]:
    """A climb to 1.5 m, then a circle of radius 1 m with a turning yaw, stamped from
    ``t0_ms`` at ``rate_hz`` (all queued ahead, as a ground station sends a trajectory)."""
    out = []
    n = int(seconds * rate_hz)
    for i in range(n):
        t = i / rate_hz
        t_ms = t0_ms + round(1000 * t)
        if t < 3.0:
            z, vz = -0.5 * t, -0.5
            p, v = (0.0, 0.0, z), (0.0, 0.0, vz)
            yaw, yaw_rate = 0.0, 0.0
        else:
            w = 0.8
            a = w * (t - 3.0)
            p = (math.sin(a), 1.0 - math.cos(a), -1.5)
            v = (w * math.cos(a), w * math.sin(a), 0.0)
            yaw, yaw_rate = 0.3 * (t - 3.0), 0.3
        out.append(_position(gcs, t_ms, p, v, math.atan2(math.sin(yaw), math.cos(yaw)),
                             yaw_rate))
    return out


def _offboard_flight(arm_s: float, hz: float) -> Callable[[int, int, MavCodec], list[bytes]]:
    """Arm, a setpoint stream then offboard, a queued trajectory, land (then disarmed by the
    landing's own detection)."""
    k_arm = round(arm_s * hz)

    def script(k: int, t_us: int, gcs: MavCodec) -> list[bytes]:
        t_ms = t_us // 1000
        if k == k_arm - 1:
            return [_hb(gcs)]
        if k == k_arm:
            return [_arm(gcs)]
        if k == k_arm + 5:  # the first setpoints "now", then the queued trajectory
            return [_position(gcs, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0),
                    *_trajectory(gcs, t_ms + 200, 10.0)]
        if k == k_arm + 10:
            return [_offboard(gcs)]
        if k == k_arm + round(9.0 * hz):
            return [_land(gcs)]
        if k % round(hz) == 0:
            return [_hb(gcs)]
        return []

    return script


def _attitude_flight(arm_s: float, hz: float) -> Callable[[int, int, MavCodec], list[bytes]]:
    """Arm, offboard on a position stream (climb), an attitude setpoint stream, back to
    position setpoints, then nothing: the stream goes stale (OFFBOARD_LOST, hold, then the
    landing of COM_OBL_HOLD_T)."""
    k_arm = round(arm_s * hz)

    def script(k: int, t_us: int, gcs: MavCodec) -> list[bytes]:
        t_ms = t_us // 1000
        j = k - k_arm
        out = []
        if j == -1:
            out.append(_hb(gcs))
        if j == 0:
            out.append(_arm(gcs))
        if 2 <= j < round(3.0 * hz) and j % 5 == 0:
            out.append(_position(gcs, t_ms + 1, (0.0, 0.0, -1.2), (0.0, 0.0, 0.0), 0.2, 0.0))
        if j == 10:
            out.append(_offboard(gcs))
        if round(3.0 * hz) <= j < round(4.0 * hz) and j % 5 == 0:
            q = (math.cos(0.05), math.sin(0.05), 0.0, 0.0)  # 0.1 rad roll
            out.append(gcs.pack(mav.MAVLink_set_attitude_target_message, t_ms + 1, 1, 1,
                                0b0000_0111, list(q), 0.0, 0.0, 0.0, 0.52, [0.0, 0.0, 0.0]))
        if round(4.0 * hz) <= j < round(6.0 * hz) and j % 5 == 0:
            out.append(_position(gcs, t_ms + 1, (0.0, 0.0, -1.2), (0.0, 0.0, 0.0), 0.2, 0.0,
                                 mask=0b0000_1100_0011))  # x, y ignored: continue from before
        if j > 0 and j % round(hz) == 0:
            out.append(_hb(gcs))
        return out

    return script


def _takeoff_flight(arm_s: float, hz: float) -> Callable[[int, int, MavCodec], list[bytes]]:
    """Arm, MAV_CMD_NAV_TAKEOFF (TAKEOFF, then HOLD at the altitude), land."""
    k_arm = round(arm_s * hz)

    def script(k: int, t_us: int, gcs: MavCodec) -> list[bytes]:
        j = k - k_arm
        if j == -1:
            return [_hb(gcs)]
        if j == 0:
            return [_arm(gcs)]
        if j == 5:
            return [_cmd(gcs, mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, math.nan,
                         math.nan, math.nan)]
        if j == round(14.0 * hz):
            return [_land(gcs)]
        if j > 0 and j % round(hz) == 0:
            return [_hb(gcs)]
        return []

    return script


SCENARIOS: dict[str, Scenario] = {
    "truth_offboard": Scenario("truth", "ideal", 20.0, _offboard_flight(0.5, 250.0)),
    "onboard_offboard": Scenario("onboard", "realistic", 30.0, _offboard_flight(3.5, 250.0)),
    "onboard_500hz_sim": Scenario("onboard", "ideal", 23.0, _offboard_flight(3.5, 500.0),
                                  imu_hz=500.0, control_hz=250.0),
    "truth_attitude_stale": Scenario("truth", "ideal", 26.0, _attitude_flight(0.5, 250.0)),
    "truth_takeoff_land": Scenario("truth", "ideal", 32.0, _takeoff_flight(0.5, 250.0),
                                   params={}),
    "truth_sensor_loss": Scenario("truth", "ideal", 14.0, _offboard_flight(0.5, 250.0),
                                  sensor_loss=(1500, 1501)),
}


def fly(sc: Scenario, frame_factory: Callable[[AutopilotCore, GcsLink], Any]
        ) -> dict[str, Any]:
    """Fly ``sc``; the digests and the summary. ``frame_factory(core, link)`` returns the
    frame taker: ``take(datagram) -> reply bytes or None``."""
    vehicle = load_vehicle("paper").with_rotor_drag(PAPER_DRAG_COEFFICIENT)  # (the paper's)
    sensors = SensorConfig.ideal() if sc.sensors == "ideal" else SensorConfig()
    sim = SimulatorCore(vehicle, PlantConfig(), sensors, imu_rate_hz=sc.imu_hz,
                        rng=np.random.default_rng(sc.seed))
    core = AutopilotCore(AutopilotConfig(vehicle, rate_hz=sc.control_hz,
                                         estimator=sc.estimator))
    for name, value in sc.params.items():
        assert core.params.set(name, value)
    link = GcsLink(core)
    for msg_id in GLOBAL_STREAMS:  # (the golden flights are pinned without these streams)
        link.intervals.set_interval(msg_id, -1)
    take = frame_factory(core, link)
    gcs = MavCodec(255, 190)
    replies = hashlib.sha256()
    ground = hashlib.sha256()
    n_ground = 0
    states: list[list[Any]] = []
    frames = round(sc.seconds * sc.imu_hz)
    for k in range(frames):
        t_us = sim.time_usec
        for data in sc.script(k, t_us, gcs):
            for _, out in link.handle(data, GCS):
                ground.update(out)
                n_ground += 1
        if sc.sensor_loss is not None and sc.sensor_loss[0] <= k < sc.sensor_loss[1]:
            if k == sc.sensor_loss[0]:
                core.on_sensor_timeout()
            reply = None
        else:
            reply = take(bytes(sim.datagram()))
        for _, out in link.poll():
            ground.update(out)
            n_ground += 1
        if not states or states[-1][1] != core.state.value:
            states.append([t_us, core.state.value])
        if reply is None:  # not answered: the simulator steps on with what it holds
            sim.advance()
            continue
        replies.update(reply)
        msgs = sim.codec.parse_si(reply)
        assert len(msgs) == 1
        assert sim.apply_actuators(msgs[0])
    p = sim.plant.p_ned
    return {
        "replies_sha256": replies.hexdigest(),
        "ground_sha256": ground.hexdigest(),
        "ground_messages": n_ground,
        "control_ticks": core.ctrl_ticks,
        "states": states,
        "final_p_ned": [float(x) for x in p],
        "final_armed": bool(core.armed),
        "crashed": sim.crash_time_usec is not None,
    }


def general_frames(core: AutopilotCore, link: GcsLink) -> Callable[[bytes], bytes | None]:
    """Each datagram parsed (``parse_si``), its messages to ``on_truth`` / ``on_sensor``, the
    reply from ``encode_reply``: the loop's path for any datagram."""
    codec = MavCodec(core.config.sys_id, 1)

    def take(data: bytes) -> bytes | None:
        reply = None
        for m in codec.parse_si(data):
            if isinstance(m, HilStateQuaternion):
                core.on_truth(m)
            elif isinstance(m, HilSensor):
                kind = core.classify(m.time_usec)
                if kind == 3:
                    core.restart()
                elif kind != 0:
                    continue
                core.on_sensor(m)
                reply = core.encode_reply()
        return reply

    return take


def lockstep_frames(core: AutopilotCore, link: GcsLink) -> Callable[[bytes], bytes | None]:
    """Each datagram decoded and flown in the kernel (``lockstep_frame``): the loop's path
    for the plain lockstep datagram."""

    def take(data: bytes) -> bytes | None:
        n = len(data)
        core.rx[:n] = np.frombuffer(data, np.uint8)
        k = core.lockstep_frame(core.rx, n)
        assert k > 0
        return core.tx[:k].tobytes()

    return take


def _load() -> dict[str, Any]:
    out: dict[str, Any] = json.loads(GOLDEN.read_text())
    return out


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_lockstep_frame_flies_the_golden_trace(name: str) -> None:
    assert fly(SCENARIOS[name], lockstep_frames) == _load()[name]


@pytest.mark.parametrize("name", ["onboard_offboard", "truth_attitude_stale",
                                  "truth_sensor_loss"])
def test_parsed_frames_fly_the_golden_trace(name: str) -> None:
    assert fly(SCENARIOS[name], general_frames) == _load()[name]


def test_golden_flights_do_what_their_scenarios_say() -> None:
    """The recorded flights themselves: each arms, flies without a crash and ends as its
    script says (so a golden file recorded from a broken autopilot would not pass)."""
    g = _load()
    for name, rec in g.items():
        seen = [s for _, s in rec["states"]]
        assert not rec["crashed"], name
        assert "armed_idle" in seen, name
        assert seen[-1] == "disarmed" and not rec["final_armed"], name
        assert abs(rec["final_p_ned"][2]) < 0.05, name  # on the ground again
    assert "flying" in [s for _, s in g["truth_offboard"]["states"]]
    assert "landing" in [s for _, s in g["truth_offboard"]["states"]]
    assert "offboard_lost" in [s for _, s in g["truth_attitude_stale"]["states"]]
    assert [s for _, s in g["truth_takeoff_land"]["states"]][1:4] == [
        "armed_idle", "takeoff", "hold"]
    assert "failsafe" in [s for _, s in g["truth_sensor_loss"]["states"]]


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_golden_autopilot.py --write")
    GOLDEN.parent.mkdir(exist_ok=True)
    rec = {name: fly(sc, general_frames) for name, sc in sorted(SCENARIOS.items())}
    GOLDEN.write_text(json.dumps(rec, indent=1) + "\n")
    for name, r in rec.items():
        print(name, r["states"], r["final_p_ned"], r["crashed"])
