"""Arming, modes and failsafes: one table of (state, event) -> (new state, result, actions).

Rules this file keeps (read these before the table):

1. Pure. No sockets, clocks, threads or files. Time ``t_s`` is an argument; facts about the
   world (``Facts``: are sensor data fresh, are setpoints fresh, is the vehicle landed) are
   computed by the caller and passed in. ``Supervisor.poll`` turns facts and elapsed time into
   events; ``Supervisor.handle`` applies one event.
2. One table. ``TABLE[(state, event)]`` is a list of rows ``(guard, new_state, result, actions)``;
   the first row whose guard holds wins. A (state, event) pair that is not in the table leaves
   the state unchanged: a command is DENIED, a non-command event is ignored (ACCEPTED, no
   actions). Nothing else changes state.
3. Every outcome carries a ``MAV_RESULT`` so command handling can ACK it: ACCEPTED (done, or
   nothing to do), TEMPORARILY_REJECTED (would be accepted once a fact changes: stale sensors,
   no setpoint stream, failsafe in progress), DENIED (never in this state: disarm in flight
   without force, takeoff while flying).
4. Guards: arming needs fresh sensor data and a landed vehicle. Disarming while not landed needs
   ``force`` (MAV_CMD_COMPONENT_ARM_DISARM param2 = 21196, as PX4). Offboard needs a fresh
   setpoint stream (PX4 refuses offboard without one).
5. Failsafes.
   - Sensor data lost in the air -> FAILSAFE: motors to a safe output (``SAFE_OUTPUT``: level
     attitude, thrust for a slow descent; the controller owns the numbers), system_status
     CRITICAL, STATUSTEXT CRITICAL. On the ground armed -> disarm (on the ground, motors off is
     the safe output).
   - Sensor data back while in FAILSAFE -> LANDING, not HOLD. Why: while data were missing the
     x/y position came only from the open-loop observer (the paper never measures x, y), so the
     position a HOLD would freeze is not trustworthy; landing is the state that needs least of
     it, and the operator can leave LANDING for HOLD or OFFBOARD deliberately.
   - Offboard setpoint stream lost (COM_OF_LOSS_T) -> OFFBOARD_LOST: hold position; after
     COM_OBL_HOLD_T without a new mode request -> LANDING (PX4's hold-then-land behaviour).
   - Navigation lost (``Facts.nav_ok`` false: the EKF fused GPS once and has not for
     EKF_GPS_TOUT, GPS lost or rejected) in TAKEOFF, FLYING, HOLD, OFFBOARD_LOST, POSCTL,
     MISSION or RTL -> LANDING, STATUSTEXT CRITICAL. Meanwhile the EKF dead-reckons x/y on
     the IMU (its ``nav_valid`` is 0); the landing holds the x/y of its entry, as the
     controller sees it.
   - Estimator diverging (``Facts.estimate_ok`` false: one of its measurement groups failed
     the innovation gate for EKF_DIV_T without a pass) in the same states -> LANDING,
     STATUSTEXT CRITICAL. Without the EKF both facts are always true.
   - Crash -> DISARMED, motors off, from any armed state.
6a. Missions (PX4's AUTO.MISSION): MISSION needs a stored mission with an item left
   (``Facts.mission_ready``); entered in the air or armed on the ground (``Do.START_MISSION``:
   the caller flies the current item, climbing first when on the ground). The caller raises
   MISSION_DONE at the end (-> HOLD, PX4's AUTO.LOITER), MISSION_LAND for a NAV_LAND item
   (-> LANDING), MISSION_RTL for a NAV_RETURN_TO_LAUNCH item (-> RTL). Selected while
   disarmed it is the ground mode only (arming does not start it; MISSION_START does).
6b. RTL (PX4's AUTO.RTL, MAV_CMD_NAV_RETURN_TO_LAUNCH): in the air only; ``Do.START_RTL``
   climbs to RTL_RETURN_ALT above home if below, flies home; the caller raises RTL_HOME there
   (-> LANDING). REPOSITION (MAV_CMD_DO_REPOSITION) in the air -> HOLD at a new point (the
   command adds the ``GoTo`` to the accepted row's actions); on the ground it is DENIED.
6c. Position mode (PX4's POSCTL, driven by MANUAL_CONTROL sticks): needs a fresh stick stream
   (``Facts.manual_fresh``: MANUAL_CONTROL accepted within COM_RC_LOSS_T), as PX4 refuses
   POSCTL without manual control; in the air -> POSCTL (``Do.HOLD_POSITION``: the hold point
   starts here and moves with the sticks' velocity, ``autopilot.frame.posctl_setpoint``); on
   the ground it is the ground mode, kept by arming. Armed on the ground in it, the throttle
   stick above ``autopilot.manual.TAKEOFF_STICK_UP`` (``Facts.manual_climb``, PX4's 65 %
   throttle) takes off (MANUAL_TAKEOFF -> POSCTL, ``Do.MANUAL_TAKEOFF``: the controller starts
   at rest on the ground and the sticks' climb rate lifts the hold point); below it the
   motors idle. The sticks lost for COM_RC_LOSS_T in POSCTL -> HOLD (MANUAL_LOST, STATUSTEXT
   CRITICAL): the vehicle holds where it is until a mode is requested.
6. Landing completes on ``landed_detected`` -> DISARMED (PX4 disarms after landing). A caller
   that wants PX4's COM_DISARM_LAND delay raises the event after that delay.
7. ``system_status`` (MAV_STATE_*) and the PX4 mode reported in HEARTBEAT are functions of the
   state (see ``system_status`` and ``autopilot.mode_map.heartbeat_mode``), never stored.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from pymavlink.dialects.v20 import common as mav

ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED

FORCE_DISARM_MAGIC = 21196
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in flight (PX4, MAVLink spec)."""


class State(Enum):
    DISARMED = "disarmed"  # on the ground, motors off
    ARMED_IDLE = "armed_idle"  # on the ground, armed, motors at idle
    TAKEOFF = "takeoff"  # climbing to the takeoff altitude
    FLYING = "flying"  # tracking the offboard setpoint stream
    HOLD = "hold"  # holding position (operator's choice, or after takeoff)
    OFFBOARD_LOST = "offboard_lost"  # holding after setpoint loss; lands after COM_OBL_HOLD_T
    LANDING = "landing"  # descending to touch down
    FAILSAFE = "failsafe"  # sensor data lost: safe motor output, descending
    MISSION = "mission"  # flying the stored mission's current item (AUTO.MISSION)
    RTL = "rtl"  # returning to launch: climb, fly home, then LANDING (AUTO.RTL)
    POSCTL = "posctl"  # position mode: holding, moved by the MANUAL_CONTROL sticks (POSCTL)


class Event(Enum):
    ARM = "arm"
    DISARM = "disarm"
    TAKEOFF = "takeoff"
    LAND = "land"
    SET_MODE_OFFBOARD = "set_mode_offboard"
    SET_MODE_HOLD = "set_mode_hold"
    SET_MODE_LAND = "set_mode_land"
    SET_MODE_TAKEOFF = "set_mode_takeoff"
    SET_MODE_MISSION = "set_mode_mission"  # DO_SET_MODE AUTO.MISSION, MAV_CMD_MISSION_START
    SET_MODE_RTL = "set_mode_rtl"  # DO_SET_MODE AUTO.RTL, MAV_CMD_NAV_RETURN_TO_LAUNCH
    SET_MODE_POSCTL = "set_mode_posctl"  # DO_SET_MODE POSCTL
    MANUAL_LOST = "manual_lost"  # no MANUAL_CONTROL for COM_RC_LOSS_T in POSCTL
    MANUAL_TAKEOFF = "manual_takeoff"  # throttle up, armed on the ground in POSCTL
    REPOSITION = "reposition"  # MAV_CMD_DO_REPOSITION
    MISSION_DONE = "mission_done"  # the last item reached
    MISSION_LAND = "mission_land"  # a NAV_LAND item: land
    MISSION_RTL = "mission_rtl"  # a NAV_RETURN_TO_LAUNCH item: return
    RTL_HOME = "rtl_home"  # RTL arrived above home
    TAKEOFF_DONE = "takeoff_done"  # takeoff altitude reached
    SENSOR_TIMEOUT = "sensor_timeout"
    SENSOR_RECOVERED = "sensor_recovered"
    SETPOINT_TIMEOUT = "setpoint_timeout"
    HOLD_TIMEOUT = "hold_timeout"  # COM_OBL_HOLD_T elapsed in OFFBOARD_LOST
    LANDED_DETECTED = "landed_detected"
    NAV_LOST = "nav_lost"  # GPS lost or rejected for EKF_GPS_TOUT
    ESTIMATE_DIVERGED = "estimate_diverged"  # innovations beyond the gate for EKF_DIV_T
    CRASH = "crash"


class Mode(Enum):
    """Modes an operator can request (MAV_CMD_DO_SET_MODE, see ``autopilot.mode_map``)."""

    HOLD = "hold"
    OFFBOARD = "offboard"
    TAKEOFF = "takeoff"
    LAND = "land"
    MISSION = "mission"
    RTL = "rtl"
    POSCTL = "posctl"


MODE_EVENTS: dict[Mode, Event] = {
    Mode.HOLD: Event.SET_MODE_HOLD,
    Mode.OFFBOARD: Event.SET_MODE_OFFBOARD,
    Mode.TAKEOFF: Event.SET_MODE_TAKEOFF,
    Mode.LAND: Event.SET_MODE_LAND,
    Mode.MISSION: Event.SET_MODE_MISSION,
    Mode.RTL: Event.SET_MODE_RTL,
    Mode.POSCTL: Event.SET_MODE_POSCTL,
}

COMMAND_EVENTS = frozenset(
    {Event.ARM, Event.DISARM, Event.TAKEOFF, Event.LAND, Event.REPOSITION,
     *MODE_EVENTS.values()}
)
"""Events that come from a MAVLink command and must be ACKed."""

ARMED_STATES = frozenset(set(State) - {State.DISARMED})
AIRBORNE_STATES = frozenset(
    {State.TAKEOFF, State.FLYING, State.HOLD, State.OFFBOARD_LOST, State.LANDING, State.FAILSAFE,
     State.MISSION, State.RTL, State.POSCTL}
)


class Do(Enum):
    """Side effects for the process loop and the controller."""

    MOTORS_ARM = "motors_arm"  # motors to idle, accept control output
    MOTORS_OFF = "motors_off"
    SAFE_OUTPUT = "safe_output"  # level attitude, descent thrust, no position feedback
    HOLD_POSITION = "hold_position"  # freeze the setpoint at the current position estimate
    MANUAL_TAKEOFF = "manual_takeoff"  # controller at rest here, position mode's hold point
    START_TAKEOFF = "start_takeoff"
    START_LANDING = "start_landing"
    TRACK_SETPOINTS = "track_setpoints"  # follow the offboard stream
    START_MISSION = "start_mission"  # fly the mission's current item
    START_RTL = "start_rtl"  # climb to RTL_RETURN_ALT if below, fly home


@dataclass(frozen=True)
class GoTo:
    """Fly to a point and hold there (MAV_CMD_DO_REPOSITION): latitude, longitude (deg),
    altitude (m AMSL), yaw (rad); NaN: keep the present one."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    yaw_rad: float


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT to send: ``severity`` is a MAV_SEVERITY_* value, text <= 50 chars."""

    text: str
    severity: int


@dataclass(frozen=True)
class SetMissionCurrent:
    """Make mission item ``seq`` the current one (MAV_CMD_DO_SET_MISSION_CURRENT,
    MAV_CMD_MISSION_START's first item); in MISSION the vehicle flies to it."""

    seq: int


Action = Do | StatusText | GoTo | SetMissionCurrent


@dataclass(frozen=True)
class Facts:
    """What the caller knows at the time of the event."""

    sensors_fresh: bool = True
    setpoints_fresh: bool = False
    landed: bool = True
    takeoff_altitude_reached: bool = False
    mission_ready: bool = False  # a mission is stored and its current item not yet flown
    nav_ok: bool = True  # the navigation estimate is GPS-aided (or was never needed)
    estimate_ok: bool = True  # no measurement group beyond its gate for EKF_DIV_T
    manual_fresh: bool = False  # MANUAL_CONTROL accepted within COM_RC_LOSS_T
    manual_climb: bool = False  # its throttle above autopilot.manual.TAKEOFF_STICK_UP
    position_ok: bool = True  # a closed x/y loop on the EKF has a valid position (or none needed)


@dataclass(frozen=True)
class Ctx:
    """Everything a guard may look at."""

    facts: Facts
    force: bool
    ground_mode: Mode


Guard = Callable[[Ctx], bool]


def always(_: Ctx) -> bool:
    return True


def prearm_ok(facts: Facts) -> bool:
    """The vehicle can arm now (the arm command's guard; HEARTBEAT says STANDBY, not BOOT, and
    SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health bit is set, only when it holds): fresh
    sensor data and, when the x/y loop is closed on the EKF, a valid position estimate (PX4
    refuses to arm in a position mode without one: a closed loop on an unaided estimate runs
    away)."""
    return facts.sensors_fresh and facts.position_ok


def sensors_stale(c: Ctx) -> bool:
    return not c.facts.sensors_fresh


def no_position(c: Ctx) -> bool:
    return not c.facts.position_ok


def not_landed(c: Ctx) -> bool:
    return not c.facts.landed


def no_setpoints(c: Ctx) -> bool:
    return not c.facts.setpoints_fresh


def landed(c: Ctx) -> bool:
    return c.facts.landed


def forced(c: Ctx) -> bool:
    return c.force


def no_mission(c: Ctx) -> bool:
    return not c.facts.mission_ready


def no_manual(c: Ctx) -> bool:
    return not c.facts.manual_fresh


def offboard_selected(c: Ctx) -> bool:
    return c.ground_mode is Mode.OFFBOARD and c.facts.setpoints_fresh


def posctl_selected(c: Ctx) -> bool:
    return c.ground_mode is Mode.POSCTL


@dataclass(frozen=True)
class Row:
    guard: Guard
    new_state: State
    result: int
    actions: tuple[Action, ...] = ()
    ground_mode: Mode | None = None  # set the mode shown while on the ground


def _txt(text: str, severity: int = mav.MAV_SEVERITY_INFO) -> StatusText:
    return StatusText(text, severity)


_WARN = mav.MAV_SEVERITY_WARNING
_CRIT = mav.MAV_SEVERITY_CRITICAL
_EMERG = mav.MAV_SEVERITY_EMERGENCY

_DENY_ARM_SENSORS = Row(
    sensors_stale,
    State.DISARMED,
    TEMPORARILY_REJECTED,
    (_txt("Arming denied: sensor data not fresh", _CRIT),),
)
_DENY_ARM_POSITION = Row(
    no_position,
    State.DISARMED,
    TEMPORARILY_REJECTED,
    (_txt("Arming denied: no position estimate (GPS)", _CRIT),),
)
_DENY_OFFBOARD = _txt("Offboard denied: no setpoint stream", _WARN)
_DENY_MISSION = _txt("Mission denied: no mission to fly", _WARN)
_DENY_POSCTL = _txt("Position mode denied: no manual control", _WARN)
_DENY_GROUND = _txt("Denied: on the ground (take off first)", _WARN)
_DISARM_DENIED = (_txt("Disarm denied: in flight, not forced", _CRIT),)
_CRASHED = Row(
    always, State.DISARMED, ACCEPTED, (Do.MOTORS_OFF, _txt("Crash detected: motors off", _EMERG))
)
_TO_FAILSAFE = Row(
    always,
    State.FAILSAFE,
    ACCEPTED,
    (Do.SAFE_OUTPUT, _txt("Failsafe: sensor data lost, descending", _CRIT)),
)


NAV_STATES = frozenset({State.TAKEOFF, State.FLYING, State.HOLD, State.OFFBOARD_LOST,
                        State.POSCTL, State.MISSION, State.RTL})
"""States that leave for LANDING when navigation is lost or the estimator diverges."""
_NAV_LOST_LAND = Row(always, State.LANDING, ACCEPTED,
                     (Do.START_LANDING, _txt("GPS lost: landing (x/y dead-reckoned)", _CRIT)))
_DIVERGED_LAND = Row(always, State.LANDING, ACCEPTED,
                     (Do.START_LANDING, _txt("Estimator diverging: landing", _CRIT)))


def _disarm_rows(state: State) -> list[Row]:
    """Disarm when landed; in the air only when forced (param2 = 21196)."""
    return [
        Row(landed, State.DISARMED, ACCEPTED, (Do.MOTORS_OFF, _txt("Disarmed")), Mode.HOLD),
        Row(
            forced,
            State.DISARMED,
            ACCEPTED,
            (Do.MOTORS_OFF, _txt("Disarmed by force in flight", _CRIT)),
            Mode.HOLD,
        ),
        Row(always, state, DENIED, _DISARM_DENIED),
    ]


def _in_air_common(state: State) -> dict[Event, list[Row]]:
    """Rows shared by every state in the air except FAILSAFE (which overrides some)."""
    same_denied = Row(always, state, DENIED, (_txt("Takeoff denied: already flying", _WARN),))
    return {
        Event.ARM: [Row(always, state, ACCEPTED)],
        Event.DISARM: _disarm_rows(state),
        Event.TAKEOFF: [same_denied],
        Event.SET_MODE_TAKEOFF: [same_denied],
        Event.LAND: [Row(always, State.LANDING, ACCEPTED, (Do.START_LANDING,))],
        Event.SET_MODE_LAND: [Row(always, State.LANDING, ACCEPTED, (Do.START_LANDING,))],
        Event.SET_MODE_HOLD: [Row(always, State.HOLD, ACCEPTED, (Do.HOLD_POSITION,))],
        Event.SET_MODE_OFFBOARD: [
            Row(no_setpoints, state, TEMPORARILY_REJECTED, (_DENY_OFFBOARD,)),
            Row(always, State.FLYING, ACCEPTED, (Do.TRACK_SETPOINTS,)),
        ],
        Event.SENSOR_TIMEOUT: [_TO_FAILSAFE],
        Event.CRASH: [_CRASHED],
        Event.SET_MODE_MISSION: [
            Row(no_mission, state, DENIED, (_DENY_MISSION,)),
            Row(always, State.MISSION, ACCEPTED, (Do.START_MISSION,)),
        ],
        Event.SET_MODE_RTL: [Row(always, State.RTL, ACCEPTED, (Do.START_RTL,))],
        Event.REPOSITION: [Row(always, State.HOLD, ACCEPTED, (Do.HOLD_POSITION,))],
        Event.SET_MODE_POSCTL: [
            Row(no_manual, state, TEMPORARILY_REJECTED, (_DENY_POSCTL,)),
            Row(always, State.POSCTL, ACCEPTED, (Do.HOLD_POSITION,)),
        ],
    }


def _build_table() -> dict[tuple[State, Event], list[Row]]:
    t: dict[tuple[State, Event], list[Row]] = {}

    def put(state: State, rows: dict[Event, list[Row]]) -> None:
        for event, rs in rows.items():
            t[(state, event)] = rs

    put(
        State.DISARMED,
        {
            Event.ARM: [
                _DENY_ARM_SENSORS,
                _DENY_ARM_POSITION,
                Row(
                    not_landed,
                    State.DISARMED,
                    DENIED,
                    (_txt("Arming denied: not landed", _CRIT),),
                ),
                Row(
                    offboard_selected,
                    State.FLYING,
                    ACCEPTED,
                    (Do.MOTORS_ARM, Do.TRACK_SETPOINTS, _txt("Armed")),
                ),
                Row(posctl_selected, State.ARMED_IDLE, ACCEPTED, (Do.MOTORS_ARM, _txt("Armed"))),
                Row(always, State.ARMED_IDLE, ACCEPTED, (Do.MOTORS_ARM, _txt("Armed")), Mode.HOLD),
            ],
            Event.DISARM: [Row(always, State.DISARMED, ACCEPTED)],
            Event.TAKEOFF: [
                Row(
                    always,
                    State.DISARMED,
                    TEMPORARILY_REJECTED,
                    (_txt("Takeoff denied: disarmed", _WARN),),
                )
            ],
            Event.SET_MODE_TAKEOFF: [
                Row(
                    always,
                    State.DISARMED,
                    TEMPORARILY_REJECTED,
                    (_txt("Takeoff denied: disarmed", _WARN),),
                )
            ],
            Event.LAND: [Row(always, State.DISARMED, ACCEPTED, (), Mode.HOLD)],
            Event.SET_MODE_LAND: [Row(always, State.DISARMED, ACCEPTED, (), Mode.HOLD)],
            Event.SET_MODE_HOLD: [Row(always, State.DISARMED, ACCEPTED, (), Mode.HOLD)],
            Event.SET_MODE_OFFBOARD: [
                Row(no_setpoints, State.DISARMED, TEMPORARILY_REJECTED, (_DENY_OFFBOARD,)),
                Row(always, State.DISARMED, ACCEPTED, (), Mode.OFFBOARD),
            ],
            Event.SET_MODE_MISSION: [Row(always, State.DISARMED, ACCEPTED, (), Mode.MISSION)],
            Event.SET_MODE_POSCTL: [
                Row(no_manual, State.DISARMED, TEMPORARILY_REJECTED, (_DENY_POSCTL,)),
                Row(always, State.DISARMED, ACCEPTED, (), Mode.POSCTL),
            ],
            Event.SET_MODE_RTL: [Row(always, State.DISARMED, DENIED, (_DENY_GROUND,))],
            Event.REPOSITION: [Row(always, State.DISARMED, DENIED, (_DENY_GROUND,))],
        },
    )
    put(
        State.ARMED_IDLE,
        {
            Event.ARM: [Row(always, State.ARMED_IDLE, ACCEPTED)],
            Event.DISARM: [
                Row(always, State.DISARMED, ACCEPTED, (Do.MOTORS_OFF, _txt("Disarmed")), Mode.HOLD)
            ],
            Event.TAKEOFF: [
                Row(
                    sensors_stale,
                    State.ARMED_IDLE,
                    TEMPORARILY_REJECTED,
                    (_txt("Takeoff denied: sensor data not fresh", _CRIT),),
                ),
                Row(always, State.TAKEOFF, ACCEPTED, (Do.START_TAKEOFF,)),
            ],
            Event.LAND: [Row(always, State.LANDING, ACCEPTED, (Do.START_LANDING,))],
            Event.SET_MODE_LAND: [Row(always, State.LANDING, ACCEPTED, (Do.START_LANDING,))],
            Event.SET_MODE_HOLD: [Row(always, State.ARMED_IDLE, ACCEPTED, (), Mode.HOLD)],
            Event.SET_MODE_OFFBOARD: [
                Row(no_setpoints, State.ARMED_IDLE, TEMPORARILY_REJECTED, (_DENY_OFFBOARD,)),
                Row(always, State.FLYING, ACCEPTED, (Do.TRACK_SETPOINTS,)),
            ],
            Event.SET_MODE_MISSION: [
                Row(sensors_stale, State.ARMED_IDLE, TEMPORARILY_REJECTED,
                    (_txt("Mission denied: sensor data not fresh", _CRIT),)),
                Row(no_mission, State.ARMED_IDLE, DENIED, (_DENY_MISSION,)),
                Row(always, State.MISSION, ACCEPTED, (Do.START_MISSION,)),
            ],
            Event.SET_MODE_RTL: [Row(always, State.ARMED_IDLE, DENIED, (_DENY_GROUND,))],
            Event.REPOSITION: [Row(always, State.ARMED_IDLE, DENIED, (_DENY_GROUND,))],
            Event.SET_MODE_POSCTL: [
                Row(no_manual, State.ARMED_IDLE, TEMPORARILY_REJECTED, (_DENY_POSCTL,)),
                Row(always, State.ARMED_IDLE, ACCEPTED, (), Mode.POSCTL),
            ],
            Event.MANUAL_TAKEOFF: [
                Row(always, State.POSCTL, ACCEPTED,
                    (Do.MANUAL_TAKEOFF, _txt("Position mode: taking off")))
            ],
            Event.SENSOR_TIMEOUT: [
                Row(
                    always,
                    State.DISARMED,
                    ACCEPTED,
                    (Do.MOTORS_OFF, _txt("Sensor data lost on ground: disarmed", _CRIT)),
                    Mode.HOLD,
                )
            ],
            Event.CRASH: [_CRASHED],
        },
    )
    # Asking for takeoff again while taking off: nothing to do.
    put(State.TAKEOFF, _in_air_common(State.TAKEOFF))
    t[(State.TAKEOFF, Event.TAKEOFF)] = [Row(always, State.TAKEOFF, ACCEPTED)]
    t[(State.TAKEOFF, Event.SET_MODE_TAKEOFF)] = [Row(always, State.TAKEOFF, ACCEPTED)]
    t[(State.TAKEOFF, Event.TAKEOFF_DONE)] = [
        Row(always, State.HOLD, ACCEPTED, (Do.HOLD_POSITION, _txt("Takeoff complete: holding")))
    ]

    put(State.FLYING, _in_air_common(State.FLYING))
    t[(State.FLYING, Event.SET_MODE_OFFBOARD)] = [Row(always, State.FLYING, ACCEPTED)]
    t[(State.FLYING, Event.SETPOINT_TIMEOUT)] = [
        Row(
            always,
            State.OFFBOARD_LOST,
            ACCEPTED,
            (Do.HOLD_POSITION, _txt("Offboard setpoints lost: holding, then land", _CRIT)),
        )
    ]

    put(State.HOLD, _in_air_common(State.HOLD))
    put(State.OFFBOARD_LOST, _in_air_common(State.OFFBOARD_LOST))
    t[(State.OFFBOARD_LOST, Event.HOLD_TIMEOUT)] = [
        Row(
            always,
            State.LANDING,
            ACCEPTED,
            (Do.START_LANDING, _txt("Offboard lost: landing", _CRIT)),
        )
    ]

    put(State.MISSION, _in_air_common(State.MISSION))
    t[(State.MISSION, Event.SET_MODE_MISSION)] = [Row(always, State.MISSION, ACCEPTED)]
    t[(State.MISSION, Event.MISSION_DONE)] = [
        Row(always, State.HOLD, ACCEPTED, (Do.HOLD_POSITION, _txt("Mission finished: holding")))
    ]
    t[(State.MISSION, Event.MISSION_LAND)] = [
        Row(always, State.LANDING, ACCEPTED, (Do.START_LANDING, _txt("Mission: landing")))
    ]
    t[(State.MISSION, Event.MISSION_RTL)] = [
        Row(always, State.RTL, ACCEPTED, (Do.START_RTL, _txt("Mission: returning to launch")))
    ]

    put(State.RTL, _in_air_common(State.RTL))
    t[(State.RTL, Event.SET_MODE_RTL)] = [Row(always, State.RTL, ACCEPTED)]
    t[(State.RTL, Event.RTL_HOME)] = [
        Row(always, State.LANDING, ACCEPTED, (Do.START_LANDING, _txt("RTL: home, landing")))
    ]

    put(State.POSCTL, _in_air_common(State.POSCTL))
    t[(State.POSCTL, Event.SET_MODE_POSCTL)] = [Row(always, State.POSCTL, ACCEPTED)]
    t[(State.POSCTL, Event.MANUAL_LOST)] = [
        Row(always, State.HOLD, ACCEPTED,
            (Do.HOLD_POSITION, _txt("Manual control lost: holding", _CRIT)))
    ]

    put(State.LANDING, _in_air_common(State.LANDING))
    t[(State.LANDING, Event.LAND)] = [Row(always, State.LANDING, ACCEPTED)]
    t[(State.LANDING, Event.SET_MODE_LAND)] = [Row(always, State.LANDING, ACCEPTED)]
    t[(State.LANDING, Event.LANDED_DETECTED)] = [
        Row(always, State.DISARMED, ACCEPTED, (Do.MOTORS_OFF, _txt("Landed: disarmed")), Mode.HOLD)
    ]

    busy = _txt("Failsafe active: request rejected", _WARN)
    put(
        State.FAILSAFE,
        {
            Event.ARM: [Row(always, State.FAILSAFE, ACCEPTED)],
            Event.DISARM: _disarm_rows(State.FAILSAFE),
            **{
                e: [Row(always, State.FAILSAFE, TEMPORARILY_REJECTED, (busy,))]
                for e in (Event.TAKEOFF, Event.LAND, Event.REPOSITION, *MODE_EVENTS.values())
            },
            Event.SENSOR_RECOVERED: [
                Row(
                    always,
                    State.LANDING,
                    ACCEPTED,
                    (Do.START_LANDING, _txt("Sensor data back: landing", _WARN)),
                )
            ],
            Event.LANDED_DETECTED: [
                Row(
                    always,
                    State.DISARMED,
                    ACCEPTED,
                    (Do.MOTORS_OFF, _txt("Landed: disarmed")),
                    Mode.HOLD,
                )
            ],
            Event.CRASH: [_CRASHED],
        },
    )
    for st in NAV_STATES:
        t[(st, Event.NAV_LOST)] = [_NAV_LOST_LAND]
        t[(st, Event.ESTIMATE_DIVERGED)] = [_DIVERGED_LAND]
    return t


TABLE: dict[tuple[State, Event], list[Row]] = _build_table()


def system_status(state: State, facts: Facts) -> int:
    """MAV_STATE_* for HEARTBEAT.system_status: disarmed, BOOT until the vehicle can arm
    (``prearm_ok``: a ground station that waits for STANDBY can arm at once), then STANDBY;
    ACTIVE armed, CRITICAL when armed in a failsafe (as PX4)."""
    if state is State.DISARMED:
        return int(mav.MAV_STATE_STANDBY if prearm_ok(facts) else mav.MAV_STATE_BOOT)
    if state in (State.FAILSAFE, State.OFFBOARD_LOST):
        return int(mav.MAV_STATE_CRITICAL)
    return int(mav.MAV_STATE_ACTIVE)


def landed_state(state: State) -> int:
    """MAV_LANDED_STATE_* for EXTENDED_SYS_STATE."""
    if state in (State.DISARMED, State.ARMED_IDLE):
        return int(mav.MAV_LANDED_STATE_ON_GROUND)
    if state is State.TAKEOFF:
        return int(mav.MAV_LANDED_STATE_TAKEOFF)
    if state is State.LANDING:
        return int(mav.MAV_LANDED_STATE_LANDING)
    return int(mav.MAV_LANDED_STATE_IN_AIR)


@dataclass(frozen=True)
class Outcome:
    state: State  # state after the event
    result: int  # MAV_RESULT_*
    actions: tuple[Action, ...] = ()

    @property
    def accepted(self) -> bool:
        return self.result == ACCEPTED


def step(
    state: State, event: Event, facts: Facts, *, force: bool = False, ground_mode: Mode = Mode.HOLD
) -> tuple[Outcome, Mode]:
    """Apply one event to ``state`` by the table. Returns the outcome and the ground mode."""
    rows = TABLE.get((state, event))
    if rows is None:
        result = DENIED if event in COMMAND_EVENTS else ACCEPTED
        return Outcome(state, result), ground_mode
    ctx = Ctx(facts, force, ground_mode)
    for row in rows:
        if row.guard(ctx):
            gm = row.ground_mode if row.ground_mode is not None else ground_mode
            return Outcome(row.new_state, row.result, row.actions), gm
    raise AssertionError(f"no row matched for {state}, {event}: table must end in `always`")


@dataclass
class Timeouts:
    """Durations the supervisor enforces (from parameters COM_OBL_HOLD_T etc.), s."""

    offboard_hold_s: float = 5.0


_LANDING_MODES = {Event.RTL_HOME: Mode.RTL, Event.MISSION_LAND: Mode.MISSION}
"""The events whose landing reports the mode that started it (``Supervisor.landing_mode``)."""


@dataclass
class Supervisor:
    """The state machine with its memory: current state, when it was entered, ground mode."""

    timeouts: Timeouts = field(default_factory=Timeouts)
    state: State = State.DISARMED
    ground_mode: Mode = Mode.HOLD
    entered_s: float = 0.0
    # The mode LANDING reports: PX4 stays in AUTO.RTL through the descent its RTL ends with,
    # and in AUTO.MISSION through a NAV_LAND item's; any other landing is AUTO.LAND.
    landing_mode: Mode = Mode.LAND

    @property
    def armed(self) -> bool:
        # == ``self.state in ARMED_STATES`` (every state but DISARMED), without hashing an Enum
        # (a Python-level __hash__): read on every frame.
        return self.state is not State.DISARMED

    def handle(self, event: Event, t_s: float, facts: Facts, *, force: bool = False) -> Outcome:
        out, self.ground_mode = step(
            self.state, event, facts, force=force, ground_mode=self.ground_mode
        )
        if out.state is not self.state:
            if out.state is State.LANDING:
                self.landing_mode = _LANDING_MODES.get(event, Mode.LAND)
            self.entered_s = t_s
            self.state = out.state
        return out

    def set_mode(self, mode: Mode, t_s: float, facts: Facts) -> Outcome:
        return self.handle(MODE_EVENTS[mode], t_s, facts)

    def pending_events(self, t_s: float, facts: Facts) -> list[Event]:
        """Events the facts and the clock imply now (edges only; pure, no state change)."""
        s = self.state
        events: list[Event] = []
        if s is State.FAILSAFE:
            if facts.sensors_fresh:
                events.append(Event.SENSOR_RECOVERED)
        elif s in ARMED_STATES and not facts.sensors_fresh:
            events.append(Event.SENSOR_TIMEOUT)
        if s in NAV_STATES and not facts.nav_ok:
            events.append(Event.NAV_LOST)
        if s in NAV_STATES and not facts.estimate_ok:
            events.append(Event.ESTIMATE_DIVERGED)
        if s is State.TAKEOFF and facts.takeoff_altitude_reached:
            events.append(Event.TAKEOFF_DONE)
        if s is State.FLYING and not facts.setpoints_fresh:
            events.append(Event.SETPOINT_TIMEOUT)
        if s is State.POSCTL and not facts.manual_fresh:
            events.append(Event.MANUAL_LOST)
        if (s is State.ARMED_IDLE and self.ground_mode is Mode.POSCTL and facts.manual_fresh
                and facts.manual_climb and facts.sensors_fresh):
            events.append(Event.MANUAL_TAKEOFF)
        if s is State.OFFBOARD_LOST and t_s - self.entered_s >= self.timeouts.offboard_hold_s:
            events.append(Event.HOLD_TIMEOUT)
        if s in (State.LANDING, State.FAILSAFE) and facts.landed:
            events.append(Event.LANDED_DETECTED)
        return events

    def poll(self, t_s: float, facts: Facts) -> list[Outcome]:
        """Apply the events ``pending_events`` finds, one at a time, re-checking after each."""
        outcomes: list[Outcome] = []
        for _ in range(len(Event)):  # bounded: each event changes state or is not repeated
            events = self.pending_events(t_s, facts)
            if not events:
                break
            before = self.state
            out = self.handle(events[0], t_s, facts)
            outcomes.append(out)
            if out.state is before:
                break
        return outcomes


def is_fresh(t_s: float, last_s: float | None, timeout_s: float) -> bool:
    """True when a stream last seen at ``last_s`` is no older than ``timeout_s`` at ``t_s``."""
    return last_s is not None and 0.0 <= t_s - last_s <= timeout_s
