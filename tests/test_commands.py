"""Command dispatcher: results, guards, retries, and the stream scheduler."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.commands import (
    ACCEPTED,
    DENIED,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    CommandContext,
    MessageIntervals,
    SendMessage,
    default_intervals_us,
    dispatch,
    dispatch_int,
)
from autopilot.state_machine import Do, Facts, State, Supervisor

NAN = math.nan
GROUND = Facts(sensors_fresh=True, setpoints_fresh=True, landed=True)
AIR = Facts(sensors_fresh=True, setpoints_fresh=True, landed=False)
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


def ctx(facts: Facts = GROUND) -> CommandContext:
    return CommandContext(Supervisor(), facts=facts)


def cmd(
    c: CommandContext, command: int, *p: float, conf: int = 0, src: tuple[int, int] = (255, 190)
):
    return dispatch(command, p, src[0], src[1], conf, c)


def test_arm_takeoff_land_flow() -> None:
    c = ctx()
    r = cmd(c, ARM, 1)
    assert r.result == ACCEPTED and Do.MOTORS_ARM in r.effects
    assert cmd(c, mav.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN).result == ACCEPTED
    assert c.supervisor.state is State.TAKEOFF
    c.facts = AIR
    assert cmd(c, mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN).result == ACCEPTED
    assert c.supervisor.state is State.LANDING


def test_arm_refused_without_sensors() -> None:
    c = ctx(Facts(sensors_fresh=False))
    assert cmd(c, ARM, 1).result == TEMPORARILY_REJECTED
    assert cmd(c, ARM, 1, 21196).result == TEMPORARILY_REJECTED  # force does not bypass
    assert not c.supervisor.armed


def test_disarm_in_flight_needs_force() -> None:
    c = ctx()
    cmd(c, ARM, 1)
    cmd(c, mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    c.facts = AIR
    assert cmd(c, ARM, 0).result == DENIED and c.supervisor.state is State.FLYING
    assert cmd(c, ARM, 0, 21196).result == ACCEPTED and c.supervisor.state is State.DISARMED


@pytest.mark.parametrize(
    ("command", "params"),
    [
        (ARM, (NAN,)),
        (ARM, (2,)),
        (ARM, (0.5,)),
        (ARM, (1, math.inf)),
        (mav.MAV_CMD_DO_SET_MODE, (1, NAN, 0)),
        (mav.MAV_CMD_DO_SET_MODE, (1, 300, 0)),
        (mav.MAV_CMD_DO_SET_MODE, (1, 4, 8)),  # follow target: a mode we do not fly
        (mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, math.inf)),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 1000)),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, (mav.MAVLINK_MSG_ID_ATTITUDE, -5)),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, (mav.MAVLINK_MSG_ID_ATTITUDE, NAN)),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, (mav.MAVLINK_MSG_ID_GPS_RAW_INT, 1000)),  # not ours
        (mav.MAV_CMD_REQUEST_MESSAGE, (1e9,)),
        (mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (NAN,)),
        (mav.MAV_CMD_NAV_LAND, (0, 0, 0, math.inf, NAN, NAN, NAN)),
        (mav.MAV_CMD_NAV_LAND, (0, 0, 0, NAN, NAN, NAN, -math.inf)),
        (mav.MAV_CMD_NAV_LAND, (-5, 0, 0, NAN, NAN, NAN, NAN)),  # abort altitude < 0
        (mav.MAV_CMD_NAV_LAND, (0, 7, 0, NAN, NAN, NAN, NAN)),  # no precision-land mode 7
        (mav.MAV_CMD_NAV_LAND, (0, 0.5, 0, NAN, NAN, NAN, NAN)),
        (mav.MAV_CMD_NAV_LAND, (0, 0, 0, 1e9, NAN, NAN, NAN)),  # yaw, deg
        (mav.MAV_CMD_NAV_LAND, (0, 0, 0, NAN, 91, NAN, NAN)),  # latitude
        (mav.MAV_CMD_NAV_LAND, (0, 0, 0, NAN, NAN, 3e38, NAN)),  # longitude
        (mav.MAV_CMD_NAV_LAND, (0, 0, 0, NAN, NAN, NAN, 1e30)),  # altitude
        (mav.MAV_CMD_NAV_TAKEOFF, (NAN, 0, 0, NAN, -100, NAN, NAN)),
        (mav.MAV_CMD_DO_SET_MODE, (1, 4, 3, math.inf)),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, (mav.MAVLINK_MSG_ID_ATTITUDE, 1e30)),
    ],
)
def test_bad_parameters_denied_and_nothing_changes(command: int, params: tuple[float, ...]) -> None:
    c = ctx()
    before = (c.supervisor.state, c.supervisor.ground_mode, dict(c.intervals.intervals_us))
    r = cmd(c, command, *params)
    assert r.result == DENIED and r.effects == () and r.reason
    assert (c.supervisor.state, c.supervisor.ground_mode, dict(c.intervals.intervals_us)) == before


def test_land_in_the_air_with_unset_parameters() -> None:
    """NaN is "unset": MAVSDK sends it in every parameter it leaves out (land: all but yaw),
    the gcs sends (0, 0, 0, NaN, NaN, NaN, NaN); both land."""
    for params in ((NAN,) * 7, (0, 0, 0, NAN, NAN, NAN, NAN), (10, 2, 0, 90, 47.4, 8.5, 400)):
        c = ctx(AIR)
        c.supervisor.state = State.FLYING
        r = cmd(c, mav.MAV_CMD_NAV_LAND, *params)
        assert r.result == ACCEPTED and c.supervisor.state is State.LANDING, params


def test_command_int_position_in_degrees_e7_and_unset() -> None:
    c = ctx(AIR)
    c.supervisor.state = State.FLYING
    r = dispatch_int(mav.MAV_CMD_NAV_LAND, mav.MAV_FRAME_GLOBAL_INT, (0, 0, 0, NAN),
                     473977418, 85455939, 488.0, 255, 190, c)
    assert r.result == ACCEPTED
    c = ctx(AIR)
    c.supervisor.state = State.FLYING
    r = dispatch_int(mav.MAV_CMD_NAV_LAND, mav.MAV_FRAME_GLOBAL_INT, (0, 0, 0, NAN),
                     2**31 - 1, 2**31 - 1, NAN, 255, 190, c)  # INT32_MAX: not given
    assert r.result == ACCEPTED
    r = dispatch_int(mav.MAV_CMD_NAV_LAND, mav.MAV_FRAME_LOCAL_NED, (0, 0, 0, NAN),
                     473977418, 0, NAN, 255, 190, ctx(AIR))  # not degrees e7 there: out of range
    assert r.result == DENIED and "latitude" in r.reason


def test_unknown_command_unsupported() -> None:
    assert cmd(ctx(), mav.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == UNSUPPORTED
    assert cmd(ctx(), 65000).result == UNSUPPORTED


def test_retry_acked_with_first_result_not_executed_twice() -> None:
    c = ctx()
    first = cmd(c, ARM, 1, conf=0)
    assert first.result == ACCEPTED and Do.MOTORS_ARM in first.effects
    c.t_s = 0.5
    again = cmd(c, ARM, 1, conf=1)
    assert again.retry and again.result == ACCEPTED and again.effects == ()
    # A refused command's retry is refused again, even if the facts changed since.
    c2 = ctx(Facts(sensors_fresh=False))
    assert cmd(c2, ARM, 1).result == TEMPORARILY_REJECTED
    c2.facts = GROUND
    assert cmd(c2, ARM, 1, conf=1).result == TEMPORARILY_REJECTED and not c2.supervisor.armed
    # confirmation 0 is a new command; another source is a new command.
    assert cmd(c2, ARM, 1, conf=0).result == ACCEPTED
    c3 = ctx()
    cmd(c3, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    other = cmd(
        c3, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, conf=1, src=(1, 1)
    )
    assert not other.retry and other.effects


def test_retry_expires() -> None:
    c = ctx()
    cmd(c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    c.t_s = 100.0
    assert not cmd(
        c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, conf=1
    ).retry


def test_request_message_and_capabilities() -> None:
    c = ctx()
    r = cmd(c, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert r.result == ACCEPTED
    assert r.effects == (SendMessage(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION),)
    r = cmd(c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HEARTBEAT)
    assert r.result == ACCEPTED and r.effects[0].msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT
    r = cmd(c, mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE)
    assert r.effects == (SendMessage(mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL, (30.0,)),)
    assert cmd(c, mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1).result in (ACCEPTED, UNSUPPORTED)


def test_command_int_goes_through_same_dispatcher() -> None:
    c = ctx()
    cmd(c, ARM, 1)
    r = dispatch_int(
        mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_FRAME_GLOBAL, (NAN, 0, 0, NAN), 0, 0, NAN, 255, 190, c
    )
    assert r.result == ACCEPTED and c.supervisor.state is State.TAKEOFF


def test_set_message_interval_command() -> None:
    c = ctx()
    att = mav.MAVLINK_MSG_ID_ATTITUDE
    assert cmd(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000).result == ACCEPTED
    assert c.intervals.interval_us(att) == 100_000
    assert cmd(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1).result == ACCEPTED
    assert c.intervals.interval_us(att) == -1
    assert cmd(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0).result == ACCEPTED
    assert c.intervals.interval_us(att) == default_intervals_us()[att] == 20_000


# ---------------------------------------------------------------- scheduler


def _count(mi: MessageIntervals, seconds: float, dt: float) -> dict[int, int]:
    counts: dict[int, int] = {}
    for k in range(round(seconds / dt)):
        for m in mi.due(k * dt):
            counts[m] = counts.get(m, 0) + 1
    return counts


def test_scheduler_rates_at_500hz_loop() -> None:
    mi = MessageIntervals()
    counts = _count(mi, 10.0, 0.002)
    assert counts[mav.MAVLINK_MSG_ID_HEARTBEAT] == 10  # 1 Hz
    assert counts[mav.MAVLINK_MSG_ID_ATTITUDE] == 500  # 50 Hz
    assert counts[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 300  # 30 Hz (33333 us grid)
    assert counts[mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW] == 100


def test_scheduler_slow_loop_no_bursts_and_disable() -> None:
    mi = MessageIntervals()
    mi.set_interval(mav.MAVLINK_MSG_ID_HIGHRES_IMU, -1)
    counts = _count(mi, 2.0, 0.1)  # loop at 10 Hz: a 50 Hz stream can only go at 10 Hz
    assert counts[mav.MAVLINK_MSG_ID_ATTITUDE] == 20
    assert mav.MAVLINK_MSG_ID_HIGHRES_IMU not in counts
    mi2 = MessageIntervals()
    mi2.due(0.0)
    assert mav.MAVLINK_MSG_ID_ATTITUDE in mi2.due(5.0)  # after a stall: one message, not 250
    assert mav.MAVLINK_MSG_ID_ATTITUDE not in mi2.due(5.001)


def test_wind_moment_stream_optional() -> None:
    assert 42000 in default_intervals_us(42000)
    assert 42000 not in default_intervals_us()


def test_streams_fall_on_their_intervals_grid_whenever_they_were_set() -> None:
    """A stream's ticks are the multiples of its interval in the clock's time (after the first,
    at the call that found it set): two streams of one rate set at different moments are due
    on the same ticks afterwards, and so are the ground station's setpoints on a 20 ms grid;
    the phase no longer depends on when (in wall-clock latency) the interval command came."""
    mi = MessageIntervals()
    for m in list(mi.intervals_us):
        mi.set_interval(m, -1)
    att, eul = mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    ticks: dict[int, list[int]] = {att: [], eul: []}
    for k in range(250):  # 1 s of 4 ms frames
        t_us = k * 4000
        if k == 3:
            mi.set_interval(att, 20_000)
        if k == 7:
            mi.set_interval(eul, 20_000)
        for m in mi.due(t_us * 1e-6):
            ticks[m].append(t_us)
    assert ticks[att][:3] == [12_000, 20_000, 40_000]  # at once, then on the 20 ms grid
    assert ticks[eul][:3] == [28_000, 40_000, 60_000]
    assert ticks[att][2:] == ticks[eul][1:]  # from then on the same ticks
    assert all(t % 20_000 == 0 for t in ticks[att][1:])
