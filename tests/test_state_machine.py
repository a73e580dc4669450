"""State machine: transition tables, guards, failsafes, recovery, PX4 mode encoding."""

from __future__ import annotations

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from autopilot import mode_map
from autopilot.state_machine import (
    ACCEPTED,
    DENIED,
    TABLE,
    TEMPORARILY_REJECTED,
    Do,
    Event,
    Facts,
    Mode,
    State,
    StatusText,
    Supervisor,
    Timeouts,
    is_fresh,
    landed_state,
    prearm_ok,
    step,
    system_status,
)
from protocols import px4_modes as pm

OK = Facts(sensors_fresh=True, setpoints_fresh=True, landed=True)
AIR = Facts(sensors_fresh=True, setpoints_fresh=True, landed=False)
NO_SENS = Facts(sensors_fresh=False, setpoints_fresh=True, landed=True)
NO_SP = Facts(sensors_fresh=True, setpoints_fresh=False, landed=False)

# (state, event, facts, force) -> (new state, result)
TRANSITIONS = [
    (State.DISARMED, Event.ARM, OK, False, State.ARMED_IDLE, ACCEPTED),
    (State.DISARMED, Event.ARM, NO_SENS, False, State.DISARMED, TEMPORARILY_REJECTED),
    (State.DISARMED, Event.ARM, NO_SENS, True, State.DISARMED, TEMPORARILY_REJECTED),
    (State.DISARMED, Event.ARM, AIR, False, State.DISARMED, DENIED),
    (State.DISARMED, Event.TAKEOFF, OK, False, State.DISARMED, TEMPORARILY_REJECTED),
    (State.DISARMED, Event.DISARM, OK, False, State.DISARMED, ACCEPTED),
    (State.ARMED_IDLE, Event.TAKEOFF, OK, False, State.TAKEOFF, ACCEPTED),
    (State.ARMED_IDLE, Event.TAKEOFF, NO_SENS, False, State.ARMED_IDLE, TEMPORARILY_REJECTED),
    (State.ARMED_IDLE, Event.SET_MODE_OFFBOARD, OK, False, State.FLYING, ACCEPTED),
    (
        State.ARMED_IDLE,
        Event.SET_MODE_OFFBOARD,
        Facts(setpoints_fresh=False),
        False,
        State.ARMED_IDLE,
        TEMPORARILY_REJECTED,
    ),
    (State.ARMED_IDLE, Event.DISARM, OK, False, State.DISARMED, ACCEPTED),
    (State.ARMED_IDLE, Event.SENSOR_TIMEOUT, NO_SENS, False, State.DISARMED, ACCEPTED),
    (State.TAKEOFF, Event.TAKEOFF_DONE, AIR, False, State.HOLD, ACCEPTED),
    (State.TAKEOFF, Event.DISARM, OK, False, State.DISARMED, ACCEPTED),  # still on ground
    (State.HOLD, Event.SET_MODE_OFFBOARD, AIR, False, State.FLYING, ACCEPTED),
    (State.HOLD, Event.SET_MODE_OFFBOARD, NO_SP, False, State.HOLD, TEMPORARILY_REJECTED),
    (State.HOLD, Event.TAKEOFF, AIR, False, State.HOLD, DENIED),
    (State.HOLD, Event.LAND, AIR, False, State.LANDING, ACCEPTED),
    (State.FLYING, Event.DISARM, AIR, False, State.FLYING, DENIED),
    (State.FLYING, Event.DISARM, AIR, True, State.DISARMED, ACCEPTED),
    (State.FLYING, Event.SET_MODE_HOLD, AIR, False, State.HOLD, ACCEPTED),
    (State.FLYING, Event.SETPOINT_TIMEOUT, NO_SP, False, State.OFFBOARD_LOST, ACCEPTED),
    (State.FLYING, Event.SENSOR_TIMEOUT, AIR, False, State.FAILSAFE, ACCEPTED),
    (State.FLYING, Event.CRASH, AIR, False, State.DISARMED, ACCEPTED),
    (State.OFFBOARD_LOST, Event.HOLD_TIMEOUT, NO_SP, False, State.LANDING, ACCEPTED),
    (State.OFFBOARD_LOST, Event.SET_MODE_OFFBOARD, AIR, False, State.FLYING, ACCEPTED),
    (State.LANDING, Event.LANDED_DETECTED, OK, False, State.DISARMED, ACCEPTED),
    (State.LANDING, Event.SET_MODE_HOLD, AIR, False, State.HOLD, ACCEPTED),
    (State.FAILSAFE, Event.SENSOR_RECOVERED, AIR, False, State.LANDING, ACCEPTED),
    (State.FAILSAFE, Event.SET_MODE_OFFBOARD, AIR, False, State.FAILSAFE, TEMPORARILY_REJECTED),
    (State.FAILSAFE, Event.DISARM, AIR, False, State.FAILSAFE, DENIED),
    (State.FAILSAFE, Event.DISARM, AIR, True, State.DISARMED, ACCEPTED),
    (State.FAILSAFE, Event.LANDED_DETECTED, OK, False, State.DISARMED, ACCEPTED),
    (State.DISARMED, Event.SETPOINT_TIMEOUT, NO_SP, False, State.DISARMED, ACCEPTED),  # ignored
    (State.HOLD, Event.HOLD_TIMEOUT, AIR, False, State.HOLD, ACCEPTED),  # user hold: no timeout
]


@pytest.mark.parametrize(("state", "event", "facts", "force", "new", "result"), TRANSITIONS)
def test_transition_table(
    state: State, event: Event, facts: Facts, force: bool, new: State, result: int
) -> None:
    out, _ = step(state, event, facts, force=force)
    assert (out.state, out.result) == (new, result)


def test_every_row_list_ends_in_a_catch_all() -> None:
    for key, rows in TABLE.items():
        assert rows[-1].guard.__name__ == "always", key


def test_refused_arm_says_why_and_changes_nothing() -> None:
    sv = Supervisor()
    out = sv.handle(Event.ARM, 1.0, NO_SENS)
    assert out.result == TEMPORARILY_REJECTED and sv.state is State.DISARMED and not sv.armed
    texts = [a for a in out.actions if isinstance(a, StatusText)]
    assert texts and "sensor" in texts[0].text and texts[0].severity == mav.MAV_SEVERITY_CRITICAL
    assert Do.MOTORS_ARM not in out.actions


def test_arming_without_a_position_estimate_is_refused_and_says_why() -> None:
    """A closed x/y loop on an EKF without a valid position (no GPS) would run away: the arm
    command is refused, the heartbeat says BOOT, and it arms once the position is there."""
    no_pos = Facts(position_ok=False)
    sv = Supervisor()
    out = sv.handle(Event.ARM, 1.0, no_pos)
    assert out.result == TEMPORARILY_REJECTED and sv.state is State.DISARMED and not sv.armed
    texts = [a.text for a in out.actions if isinstance(a, StatusText)]
    assert texts == ["Arming denied: no position estimate (GPS)"]
    assert not prearm_ok(no_pos) and system_status(State.DISARMED, no_pos) == mav.MAV_STATE_BOOT
    assert sv.handle(Event.ARM, 2.0, OK).result == ACCEPTED


def test_failsafe_then_recovery_lands() -> None:
    sv = Supervisor()
    sv.handle(Event.ARM, 0.0, OK)
    sv.handle(Event.TAKEOFF, 0.1, OK)
    sv.poll(3.0, Facts(landed=False, takeoff_altitude_reached=True))
    assert sv.state is State.HOLD
    outs = sv.poll(4.0, Facts(sensors_fresh=False, landed=False))
    assert sv.state is State.FAILSAFE
    assert system_status(sv.state, Facts(sensors_fresh=False)) == mav.MAV_STATE_CRITICAL
    assert Do.SAFE_OUTPUT in outs[0].actions
    assert any(
        isinstance(a, StatusText) and a.severity == mav.MAV_SEVERITY_CRITICAL
        for a in outs[0].actions
    )
    assert sv.poll(4.5, Facts(sensors_fresh=False, landed=False)) == []  # no repeat
    assert sv.set_mode(Mode.OFFBOARD, 4.6, AIR).result == TEMPORARILY_REJECTED
    sv.poll(5.0, Facts(sensors_fresh=True, landed=False))
    assert sv.state is State.LANDING and system_status(sv.state, OK) == mav.MAV_STATE_ACTIVE
    sv.poll(9.0, Facts(sensors_fresh=True, landed=True))
    assert sv.state is State.DISARMED and system_status(sv.state, OK) == mav.MAV_STATE_STANDBY


def test_offboard_loss_holds_then_lands_after_hold_time() -> None:
    sv = Supervisor(Timeouts(offboard_hold_s=5.0))
    sv.handle(Event.ARM, 0.0, OK)
    sv.set_mode(Mode.OFFBOARD, 0.5, OK)
    assert sv.state is State.FLYING
    sv.poll(10.0, NO_SP)
    assert sv.state is State.OFFBOARD_LOST
    assert system_status(sv.state, NO_SP) == mav.MAV_STATE_CRITICAL
    sv.poll(14.9, NO_SP)
    assert sv.state is State.OFFBOARD_LOST
    sv.poll(15.0, NO_SP)
    assert sv.state is State.LANDING


def test_mavros_flow_offboard_selected_before_arming() -> None:
    sv = Supervisor()
    assert sv.set_mode(Mode.OFFBOARD, 0.0, OK).result == ACCEPTED
    assert sv.state is State.DISARMED
    assert mode_map.heartbeat_mode(sv.state, sv.ground_mode)[1] == pm.encode_custom_mode(6, 0)
    sv.handle(Event.ARM, 0.1, OK)
    assert sv.state is State.FLYING
    sv.handle(Event.DISARM, 0.2, OK)  # landed -> allowed, ground mode back to hold
    assert sv.ground_mode is Mode.HOLD


def test_system_and_landed_state_derived() -> None:
    stale = Facts(sensors_fresh=False)
    assert system_status(State.DISARMED, OK) == mav.MAV_STATE_STANDBY
    assert system_status(State.DISARMED, stale) == mav.MAV_STATE_BOOT  # cannot arm yet
    assert system_status(State.FLYING, OK) == mav.MAV_STATE_ACTIVE
    assert system_status(State.FAILSAFE, stale) == mav.MAV_STATE_CRITICAL
    assert not prearm_ok(stale) and prearm_ok(OK)
    # the one rule: the arm command is refused exactly when prearm_ok is false
    assert Supervisor().handle(Event.ARM, 0.0, stale).result != ACCEPTED
    assert Supervisor().handle(Event.ARM, 0.0, OK).result == ACCEPTED
    assert landed_state(State.ARMED_IDLE) == mav.MAV_LANDED_STATE_ON_GROUND
    assert landed_state(State.TAKEOFF) == mav.MAV_LANDED_STATE_TAKEOFF
    assert landed_state(State.HOLD) == mav.MAV_LANDED_STATE_IN_AIR


def test_is_fresh() -> None:
    assert is_fresh(1.0, 0.6, 0.5) and not is_fresh(1.0, 0.4, 0.5) and not is_fresh(1.0, None, 9)


# ---------------------------------------------------------------- PX4 modes


def test_px4_numbers() -> None:
    """Against px4_custom_mode.h, via pymavlink's copy of the same enums."""
    assert [m.value for m in pm.MainMode][:8] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert pm.MainMode.OFFBOARD == mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD
    assert pm.MainMode.STABILIZED == mavutil.PX4_CUSTOM_MAIN_MODE_STABILIZED
    assert pm.AutoSubMode.LOITER == mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER == 3
    assert pm.AutoSubMode.LAND == mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND == 6
    assert pm.AutoSubMode.TAKEOFF == 2 and pm.AutoSubMode.RTL == 5
    assert pm.encode_custom_mode(4, 3) == 0x03040000  # main in byte 2, sub in byte 3


@pytest.mark.parametrize("main", range(0, 256, 17))
@pytest.mark.parametrize("sub", [0, 1, 3, 6, 255])
def test_custom_mode_round_trip(main: int, sub: int) -> None:
    assert pm.decode_custom_mode(pm.encode_custom_mode(main, sub)) == (main, sub)


@pytest.mark.parametrize(
    ("state", "name", "base"),
    [
        (State.DISARMED, "LOITER", 1 | 4 | 8 | 16),
        (State.ARMED_IDLE, "LOITER", 1 | 4 | 8 | 16 | 128),
        (State.TAKEOFF, "TAKEOFF", 1 | 4 | 8 | 16 | 128),
        (State.FLYING, "OFFBOARD", 1 | 16 | 128),
        (State.HOLD, "LOITER", 1 | 4 | 8 | 16 | 128),
        (State.OFFBOARD_LOST, "LOITER", 1 | 4 | 8 | 16 | 128),
        (State.LANDING, "LAND", 1 | 4 | 8 | 16 | 128),
        (State.FAILSAFE, "LAND", 1 | 4 | 8 | 16 | 128),
        (State.MISSION, "MISSION", 1 | 4 | 8 | 16 | 128),
        (State.RTL, "RTL", 1 | 4 | 8 | 16 | 128),
    ],
)
def test_heartbeat_read_by_pymavlink(state: State, name: str, base: int) -> None:
    b, cm = mode_map.heartbeat_mode(state)
    assert b == base
    assert mavutil.interpret_px4_mode(b, cm) == name


@pytest.mark.parametrize(
    ("px4_name", "mode"),
    [
        ("OFFBOARD", Mode.OFFBOARD),
        ("LOITER", Mode.HOLD),
        ("LAND", Mode.LAND),
        ("TAKEOFF", Mode.TAKEOFF),
        ("MISSION", Mode.MISSION),
        ("POSCTL", Mode.POSCTL),
        ("RTL", Mode.RTL),
    ],
)
def test_do_set_mode_as_mavproxy_sends_it(px4_name: str, mode: Mode | None) -> None:
    base, main, sub = mavutil.px4_map[px4_name]
    assert mode_map.decode_do_set_mode(base, main, sub) is mode


def test_do_set_mode_as_mavsdk_sends_it() -> None:
    # MAVSDK make_command_px4_mode: param1 = CUSTOM_MODE_ENABLED | SAFETY_ARMED when armed.
    assert mode_map.decode_do_set_mode(1 | 128, 6, 0) is Mode.OFFBOARD
    assert mode_map.decode_do_set_mode(1, 4, 3) is Mode.HOLD
    assert mode_map.decode_do_set_mode(0, 4, 3) is None  # custom mode flag missing
    assert mode_map.decode_do_set_mode(float("nan"), 6, 0) is None
    assert mode_map.decode_do_set_mode(1, 6.5, 0) is None
    assert mode_map.decode_set_mode_message(1, pm.encode_custom_mode(4, 6)) is Mode.LAND


@pytest.mark.parametrize("state", list(State))
def test_reported_mode_decodes_back_to_a_mode_that_keeps_the_state(state: State) -> None:
    _, cm = mode_map.heartbeat_mode(state)
    mode = mode_map.decode_set_mode_message(1, cm)
    assert mode is not None
    names = {"Hold", "Offboard", "Takeoff", "Land", "Mission", "Return", "Position"}
    assert pm.mode_name(*pm.decode_custom_mode(cm)) in names


def _reported(sv: Supervisor) -> str:
    b, cm = mode_map.heartbeat_mode(sv.state, sv.ground_mode, sv.landing_mode)
    return str(mavutil.interpret_px4_mode(b, cm))


def test_rtl_and_mission_landings_keep_their_mode_other_landings_report_land() -> None:
    # PX4 stays in AUTO.RTL through the descent its RTL ends with, and in AUTO.MISSION through
    # a NAV_LAND item's; a LAND request or a failsafe landing is AUTO.LAND.
    sv = Supervisor(state=State.HOLD)
    assert sv.set_mode(Mode.RTL, 1.0, AIR).result == ACCEPTED
    assert _reported(sv) == "RTL"
    sv.handle(Event.RTL_HOME, 2.0, AIR)
    assert sv.state is State.LANDING and _reported(sv) == "RTL"
    sv.handle(Event.LANDED_DETECTED, 3.0, OK)
    assert sv.state is State.DISARMED
    sv = Supervisor(state=State.HOLD, landing_mode=Mode.RTL)  # (an earlier RTL's landing)
    sv.handle(Event.LAND, 1.0, AIR)
    assert sv.state is State.LANDING and _reported(sv) == "LAND"
    sv = Supervisor(state=State.MISSION)
    sv.handle(Event.MISSION_LAND, 1.0, AIR)
    assert sv.state is State.LANDING and _reported(sv) == "MISSION"
    sv = Supervisor(state=State.RTL, landing_mode=Mode.RTL)
    sv.poll(1.0, Facts(sensors_fresh=True, setpoints_fresh=True, landed=False, nav_ok=False))
    assert sv.state is State.LANDING and _reported(sv) == "LAND"
