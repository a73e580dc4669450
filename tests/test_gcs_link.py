"""GcsLink with messages encoded by pymavlink's own dialect objects (no sockets)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from procs import Gcs
from pymavlink.dialects.v20 import common as mav

from autopilot.gcs_link import PARAM_BURST, GcsLink
from autopilot.state_machine import State
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.dialect import eulerfl
from protocols.mavlink import HilSensor, HilStateQuaternion
from protocols.param_wire import REAL32, value_from_wire
from protocols.vehicle import load_vehicle

SRC = ("gcs", 14550)




def make() -> tuple[AutopilotCore, GcsLink, Gcs]:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    return core, GcsLink(core), Gcs()


def feed(core: AutopilotCore, link: GcsLink, n: int, t0_us: int = 0) -> list[bytes]:
    """n frames of a vehicle resting at the origin (truth estimator); telemetry returned."""
    out: list[bytes] = []
    z = np.zeros(3)
    for k in range(n):
        t = t0_us + k * 4000
        core.on_truth(HilStateQuaternion(t, np.array([1.0, 0, 0, 0]), z, z, z, z))
        core.on_sensor(HilSensor(t, np.array([0, 0, -9.81]), z, z, 95000.0, 488.0, 15.0, 0x1FFF))
        out.extend(b for _, b in link.poll())
    return out


def cmd_long(g: Gcs, command: int, *p: float, confirmation: int = 0, target: int = 1) -> bytes:
    p7 = list(p) + [0.0] * (7 - len(p))
    return g.enc(mav.MAVLink_command_long_message(target, 1, command, confirmation, *p7))


def acks(msgs: list[Any]) -> list[Any]:
    return [m for m in msgs if m.get_type() == "COMMAND_ACK"]


def test_heartbeat_fields() -> None:
    core, link, g = make()
    hb = g.rx.parse(link.heartbeat())[0]
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_PX4
    assert hb.system_status == mav.MAV_STATE_BOOT  # no sensor data yet: it cannot arm
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert (hb.custom_mode >> 16) & 0xFF == 4 and hb.custom_mode >> 24 == 3  # AUTO / LOITER
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def test_command_acks_good_unknown_bad_and_retry_not_executed_twice() -> None:
    core, link, g = make()
    feed(core, link, 10)
    arm = mav.MAV_CMD_COMPONENT_ARM_DISARM
    a = acks(g.parse(link.handle(cmd_long(g, arm, 1), SRC)))
    assert [(x.command, x.result) for x in a] == [(arm, mav.MAV_RESULT_ACCEPTED)]
    assert a[0].target_system == 255 and a[0].target_component == 190
    assert core.state is State.ARMED_IDLE
    a = acks(g.parse(link.handle(cmd_long(g, 31999), SRC)))
    assert a[0].result == mav.MAV_RESULT_UNSUPPORTED
    a = acks(g.parse(link.handle(cmd_long(g, arm, math.nan), SRC)))
    assert a[0].result == mav.MAV_RESULT_DENIED and core.armed
    # disarm, then a retry (confirmation 1) of it after re-arming must not disarm again
    disarm = cmd_long(g, arm, 0)
    assert acks(g.parse(link.handle(disarm, SRC)))[0].result == mav.MAV_RESULT_ACCEPTED
    assert not core.armed
    retry = cmd_long(g, arm, 0, confirmation=1)
    core.supervisor.state = State.ARMED_IDLE  # someone armed in between
    a = acks(g.parse(link.handle(retry, SRC)))
    assert a[0].result == mav.MAV_RESULT_ACCEPTED and core.armed


def test_other_target_system_and_garbage_change_nothing() -> None:
    core, link, g = make()
    feed(core, link, 10)
    assert link.handle(cmd_long(g, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=7), SRC) == []
    assert not core.armed
    assert link.handle(b"\xfd\x09garbage\x00\xff" * 10, SRC) == []
    nan_sp = g.enc(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert link.handle(nan_sp, SRC) == [] and core.queue.active is None


def test_param_set_accepted_and_refused_with_param_value() -> None:
    core, link, g = make()
    msgs = g.parse(link.handle(g.enc(mav.MAVLink_param_set_message(
        1, 1, b"MIS_TAKEOFF_ALT", 4.0, REAL32)), SRC))
    pv = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert len(pv) == 1 and pv[0].param_id == "MIS_TAKEOFF_ALT" and pv[0].param_value == 4.0
    assert link.params_dirty and core.takeoff_alt_m == 4.0
    link.params_dirty = False
    msgs = g.parse(link.handle(g.enc(mav.MAVLink_param_set_message(
        1, 1, b"MIS_TAKEOFF_ALT", 1000.0, REAL32)), SRC))  # out of range
    pv = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert pv[0].param_value == 4.0 and not link.params_dirty
    msgs = g.parse(link.handle(g.enc(mav.MAVLink_param_set_message(
        1, 1, b"EFL_KV", 0.0, REAL32)), SRC))  # the controller refuses a zero gain
    assert [m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"] == [8.0]


def test_param_list_is_paced_and_complete() -> None:
    core, link, g = make()
    assert link.handle(g.enc(mav.MAVLink_param_request_list_message(1, 1)), SRC) == []
    got: list[Any] = []
    for _ in range(10):
        out = [(d, b) for d, b in link.poll() if d == SRC]
        assert len(out) <= PARAM_BURST
        got += g.parse(out)
    names = [m.param_id for m in got if m.get_type() == "PARAM_VALUE"]
    assert len(names) == core.params.count == len(set(names))
    sysid = [m for m in got if m.param_id == "MAV_SYS_ID"][0]
    assert value_from_wire(sysid.param_value, sysid.param_type) == 1  # bytewise INT32


def test_mission_messages_go_to_the_mission_protocol() -> None:
    core, link, g = make()
    msgs = g.parse(link.handle(g.enc(mav.MAVLink_mission_request_list_message(1, 1, 0)), SRC))
    assert [(m.get_type(), m.count) for m in msgs] == [("MISSION_COUNT", 0)]
    msgs = g.parse(link.handle(g.enc(mav.MAVLink_mission_count_message(1, 1, 3, 0)), SRC))
    assert [(m.get_type(), m.seq) for m in msgs] == [("MISSION_REQUEST_INT", 0)]
    msgs = g.parse(link.handle(g.enc(mav.MAVLink_mission_count_message(1, 1, 3, 1)), SRC))
    assert msgs[0].get_type() == "MISSION_ACK" and msgs[0].type == mav.MAV_MISSION_UNSUPPORTED


def _count(frames: list[bytes], g: Gcs, name: str) -> int:
    return sum(1 for b in frames for m in g.rx.parse(b) if m.get_type() == name)


def test_message_interval_changes_the_stream_rate() -> None:
    core, link, g = make()
    assert _count(feed(core, link, 250), g, "ATTITUDE") == 50  # 1 s at the default 50 Hz
    a = acks(g.parse(link.handle(cmd_long(g, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                                          mav.MAVLINK_MSG_ID_ATTITUDE, 100_000), SRC)))
    assert a[0].result == mav.MAV_RESULT_ACCEPTED
    # due at once (the change is at t = 0.996 s: sent at the next tick, 1.0 s), then on the
    # stream's 100 ms grid: 1.1, 1.2 ... 1.9 (the frames 1.0 ... 1.996)
    assert _count(feed(core, link, 250, 1_000_000), g, "ATTITUDE") == 10
    link.handle(cmd_long(g, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                         mav.MAVLINK_MSG_ID_ATTITUDE, -1), SRC)
    assert _count(feed(core, link, 250, 2_000_000), g, "ATTITUDE") == 0
    ctl = eulerfl.MAVLINK_MSG_ID_EULERFL_CONTROL
    assert link.intervals.interval_us(ctl) == 20_000  # 50 Hz default, settable
    link.handle(cmd_long(g, mav.MAV_CMD_SET_MESSAGE_INTERVAL, ctl, 4000), SRC)
    assert _count(feed(core, link, 250, 3_000_000), g, "EULERFL_CONTROL") == 250


def test_request_message_autopilot_version() -> None:
    core, link, g = make()
    msgs = g.parse(link.handle(cmd_long(g, mav.MAV_CMD_REQUEST_MESSAGE,
                                        mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION), SRC))
    assert [m.get_type() for m in msgs] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert msgs[1].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_statustext_and_wind_estimate_streamed() -> None:
    core, link, g = make()
    frames = feed(core, link, 5)
    link.handle(cmd_long(g, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), SRC)
    frames += [b for _, b in link.poll()]
    texts = [m.text for b in frames for m in g.rx.parse(b) if m.get_type() == "STATUSTEXT"]
    assert "Armed" in texts
    w = [m for b in frames for m in g.rx.parse(b) if m.get_type() == "WIND_MOMENT_ESTIMATE"]
    assert w and all(math.isnan(x) for x in w[0].truth)


def _position_target(g: Gcs, time_boot_ms: int, x: float) -> bytes:
    return g.enc(mav.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000, x, 0.0, -1.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def test_setpoint_time_boot_ms_is_the_senders_timestamp_unless_stamped_setpoints_are_on() -> None:
    """PX4 takes a setpoint's time_boot_ms as the sender's timestamp (MAVSDK puts its own uptime
    there, which may run ahead of a simulator's clock): by default a setpoint applies on
    receipt whatever it says. With EFL_SP_STAMPED = 1 (set over the parameter protocol, as
    ``gcs fly`` does) one stamped ahead of the autopilot's clock waits for that time."""
    core, link, g = make()
    feed(core, link, 10)  # the clock at 36 ms
    assert link.handle(_position_target(g, 5_000, 1.0), SRC) == []
    assert core.queue.active is not None and core.queue.active.p_ned[0] == 1.0
    assert core.queue.queued == 0
    msgs = g.parse(link.handle(g.enc(mav.MAVLink_param_set_message(
        1, 1, b"EFL_SP_STAMPED", value_from_wire_int(1), mav.MAV_PARAM_TYPE_INT32)), SRC))
    assert [m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"]
    assert core.params.get("EFL_SP_STAMPED") == 1
    assert link.handle(_position_target(g, 5_000, 2.0), SRC) == []
    assert core.queue.active.p_ned[0] == 1.0  # still the first: the second waits for 5 s
    assert core.queue.queued == 1 and core.queue.next_stamp_us() == 5_000_000
    assert link.handle(_position_target(g, 0, 3.0), SRC) == []  # 0: now, either way
    assert core.queue.active.p_ned[0] == 3.0 and core.queue.queued == 1


def value_from_wire_int(v: int) -> float:
    """An INT32 parameter's value as PARAM_SET carries it (the int's bytes in the float)."""
    import struct

    return float(struct.unpack("<f", struct.pack("<i", v))[0])


def test_valid_counts_mavlink_messages_only() -> None:
    core, link, g = make()
    link.handle(b"\xfd\x09garbage\x00\xff" * 10, SRC)
    assert link.valid == 0
    hb = g.enc(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mav.MAV_STATE_ACTIVE, 3))
    link.handle(hb + b"junk" + hb, SRC)
    assert link.valid == 2


def test_refused_command_says_why_in_a_statustext() -> None:
    core, link, g = make()
    feed(core, link, 10)
    land = cmd_long(g, mav.MAV_CMD_NAV_LAND, 0, 7, 0, math.nan, math.nan, math.nan, math.nan)
    assert acks(g.parse(link.handle(land, SRC)))[0].result == mav.MAV_RESULT_DENIED
    texts = [m.text for m in g.parse(link.poll()) if m.get_type() == "STATUSTEXT"]
    assert texts == ["Cmd 21: param2 precision-land mode 7: 0, 1 or 2"]
