"""Seeded golden traces of the simulator core: a scripted actuator stream per scenario, the
SHA-256 of every byte the core produced (each frame's datagram, every truth-link datagram) and
a few numbers of the flight. Recorded from the code before the frame had one implementation
(``GOLDEN_RECORD=1`` rewrites tests/golden/sim_*.json); any implementation must reproduce them
bit for bit.

The scenarios: ground contact with realistic sensors (idle, arm, a hover-ish climb, a tilt,
a descent to touchdown, odd replies in between: stale, duplicate, a NaN command, a reply
beside a HEARTBEAT in one datagram), the test stand with ideal sensors at 500 Hz, a
lift-off stand, a crash (motors cut at height), HIL_GPS frames (a white-noise GPS without
latency, and the default receiver with a loss window), and the real-time path (held controls,
one integration per frame, replies only now and then).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.lab.scenarios import PAPER_DRAG_COEFFICIENT
from protocols.mavlink import HilActuatorControls, MavCodec
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

WHITE_GPS = dict(gps_pos_sigma_ne_m=0.5, gps_pos_sigma_d_m=0.8, gps_bias_sigma_ne_m=0.0,
                 gps_bias_sigma_d_m=0.0, gps_latency_s=0.0)
"""White noise on the truth of the sample time: the GPS before the receiver model."""

GOLDEN = Path(__file__).parent / "golden"
VEHICLE = load_vehicle("paper").with_rotor_drag(PAPER_DRAG_COEFFICIENT)  # the paper's model
W_HOVER = (math.sqrt(VEHICLE.hover_thrust_n / 4.0 / VEHICLE.rotor.thrust_coefficient)
           / VEHICLE.rotor.max_speed)
ARMED = 129  # MAV_MODE_FLAG_SAFETY_ARMED | CUSTOM_MODE_ENABLED


def _hover_climb_tilt(k: int) -> tuple[list[float], int]:
    """Disarmed idle, armed idle, climb, tilt (roll about FRD x), descend."""
    if k < 60:
        return [0.0] * 4, 0
    if k < 120:
        return [0.1] * 4, ARMED
    if k < 520:
        return [W_HOVER * 1.04] * 4, ARMED
    if k < 600:
        d = 0.004
        return [W_HOVER * (1.0 - d), W_HOVER * (1.0 + d), W_HOVER * (1.0 + d),
                W_HOVER * (1.0 - d)], ARMED
    return [W_HOVER * 0.985] * 4, ARMED


def _cut_at_height(k: int) -> tuple[list[float], int]:
    """Climb hard, then motors off while armed: it falls and crashes."""
    if k < 400:
        return [W_HOVER * 1.15] * 4, ARMED
    return [0.0] * 4, ARMED


def _stand(k: int) -> tuple[list[float], int]:
    """Disarmed on the stand, then armed at hover with a slow yaw differential."""
    if k < 150:
        return [0.0] * 4, 0
    d = 0.002 * math.sin(0.01 * k)
    return [W_HOVER * (1.0 + d), W_HOVER * (1.0 + d), W_HOVER * (1.0 - d),
            W_HOVER * (1.0 - d)], ARMED


def _idle_then_liftoff(k: int) -> tuple[list[float], int]:
    """Armed idle on a lift-off stand (not dropped), then a climb that lifts it off."""
    if k < 50:
        return [0.0] * 4, 0
    if k < 200:
        return [0.05] * 4, ARMED
    return [W_HOVER * 1.03] * 4, ARMED


SCENARIOS: dict[str, dict[str, object]] = {
    "ground_realistic_250": dict(script=_hover_climb_tilt, frames=1400, rate=250.0,
                                 sensors="realistic", seed=7, ground=True, odd=True),
    "stand_ideal_500": dict(script=_stand, frames=1200, rate=500.0, sensors="ideal", seed=1,
                            ground=False),
    "liftoff_stand_250": dict(script=_idle_then_liftoff, frames=700, rate=250.0,
                              sensors="realistic", seed=3, ground=False, release="liftoff"),
    "crash_ideal_250": dict(script=_cut_at_height, frames=1100, rate=250.0, sensors="ideal",
                            seed=0, ground=True),
    "gps_realistic_250": dict(script=_hover_climb_tilt, frames=800, rate=250.0,
                              sensors="realistic", seed=11, ground=True, gps=True,
                              sensor_settings=WHITE_GPS),
    "gps_receiver_loss_250": dict(script=_hover_climb_tilt, frames=800, rate=250.0,
                                  sensors="realistic", seed=12, ground=True, gps=True,
                                  sensor_settings=dict(gps_loss_start_s=1.5,
                                                       gps_loss_duration_s=0.6)),
    "realtime_realistic_250": dict(script=_hover_climb_tilt, frames=1000, rate=250.0,
                                   sensors="realistic", seed=5, ground=True, realtime=True),
}


def _replies(apc: MavCodec, k: int, t_usec: int, ctl: list[float], mode: int,
             odd: bool) -> list[bytes]:
    """The datagrams an autopilot sends for frame ``k`` (with ``odd``: now and then a stale
    reply, a HEARTBEAT, a NaN command, a reply beside a HEARTBEAT, a duplicate)."""
    c = ctl + [0.0] * 12
    if not odd:
        return [apc.hil_actuator_controls(t_usec, c, mode, 1)]
    out = []
    if k % 53 == 3:
        out.append(apc.hil_actuator_controls(t_usec + 1, c, mode, 1))  # not this frame
    if k % 61 == 7:
        out.append(apc.heartbeat())
    if k % 97 == 5:
        c = list(c)
        c[2] = math.nan  # a bad command: that motor off, counted
    reply = apc.hil_actuator_controls(t_usec, c, mode, 1)
    if k % 73 == 11:
        out.append(reply + apc.heartbeat())
    else:
        out.append(reply)
    if k % 89 == 13:
        out.append(reply)  # a duplicate: stale once the frame advanced
    return out


def _lockstep_datagram(core: SimulatorCore, data: bytes) -> None:
    """What the simulator's lockstep loop does with one datagram from its autopilot."""
    core.rx_buffer[: len(data)] = data
    if core.lockstep_reply(len(data)) >= 0:
        return
    for m in core.codec.parse_si(data):
        if type(m) is HilActuatorControls:
            core.apply_actuators(m)


def _realtime_datagram(core: SimulatorCore, data: bytes) -> None:
    for m in core.codec.parse_si(data):
        if type(m) is HilActuatorControls:
            core.hold_actuators(m)


def _fly(name: str) -> dict[str, object]:
    sc = SCENARIOS[name]
    script: Callable[[int], tuple[list[float], int]] = sc["script"]  # type: ignore[assignment]
    sensors = SensorConfig.ideal() if sc["sensors"] == "ideal" else SensorConfig()
    sensors = replace(sensors, **sc.get("sensor_settings", {}))  # type: ignore[arg-type]
    core = SimulatorCore(VEHICLE, PlantConfig(ground=bool(sc["ground"])), sensors,
                         imu_rate_hz=float(sc["rate"]),  # type: ignore[arg-type]
                         gps=bool(sc.get("gps", False)),
                         rng=np.random.default_rng(int(sc["seed"])),  # type: ignore[call-overload]
                         stand_release=str(sc.get("release", "armed")))
    realtime = bool(sc.get("realtime", False))
    apc = MavCodec(1, 1)
    h = hashlib.sha256()
    truth_bytes = 0
    for k in range(int(sc["frames"])):  # type: ignore[call-overload]
        if realtime and k:
            core.advance()
        h.update(bytes(core.datagram()))
        truth = b"".join(core.truth_messages(core.time_usec))
        truth_bytes += len(truth)
        h.update(truth)
        ctl, mode = script(k)
        if realtime:
            if k % 3 == 0:  # the autopilot's replies come at a third of the frame rate
                _realtime_datagram(core, apc.hil_actuator_controls(core.time_usec,
                                                                   ctl + [0.0] * 12, mode, 1))
            continue
        for dg in _replies(apc, k, core.time_usec, ctl, mode, bool(sc.get("odd", False))):
            _lockstep_datagram(core, dg)
    pl = core.plant
    return {
        "sha256": h.hexdigest(),
        "frame_index": core.frame_index,
        "truth_bytes": truth_bytes,
        "stale_replies": core.stale_replies,
        "bad_controls": core.bad_controls,
        "release_time_usec": core.release_time_usec,
        "crash_time_usec": core.crash_time_usec,
        "crash_reason": pl.crash_reason,
        "on_ground": pl.on_ground,
        "p_ned_m": [float(v).hex() for v in pl.p_ned],
        "v_ned_m_s": [float(v).hex() for v in pl.v_ned],
        "q_wxyz": [float(v).hex() for v in pl.q_wxyz],
        "t_s": float(pl.t_s).hex(),
    }


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_golden_trace(name: str) -> None:
    got = _fly(name)
    path = GOLDEN / f"sim_{name}.json"
    if os.environ.get("GOLDEN_RECORD") == "1":
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    want = json.loads(path.read_text())
    assert got == want


def test_the_scenarios_cover_what_they_name() -> None:
    """Each golden flight does what its name says (else its digest guards nothing)."""
    g = {n: json.loads((GOLDEN / f"sim_{n}.json").read_text()) for n in SCENARIOS}
    assert g["crash_ideal_250"]["crash_time_usec"] is not None
    assert g["ground_realistic_250"]["crash_time_usec"] is None
    assert g["ground_realistic_250"]["stale_replies"] > 0
    assert g["ground_realistic_250"]["bad_controls"] > 0
    assert g["stand_ideal_500"]["release_time_usec"] == 150 * 2000
    assert g["liftoff_stand_250"]["release_time_usec"] >= 200 * 4000
    assert float.fromhex(g["ground_realistic_250"]["p_ned_m"][2]) < -0.5  # flew up
