"""Our states and modes in PX4's custom-mode encoding (``protocols.px4_modes``).

Which PX4 mode each state of ``autopilot.state_machine`` reports in HEARTBEAT, and which PX4
mode requested by MAV_CMD_DO_SET_MODE or SET_MODE is which of the modes we fly.
"""

from __future__ import annotations

from autopilot.state_machine import Mode, State
from protocols import px4_modes
from protocols.px4_modes import AutoSubMode, MainMode, PosctlSubMode

# What each state reports. Ground states report the selected ground mode instead.
_STATE_MODE: dict[State, tuple[MainMode, int]] = {
    State.TAKEOFF: (MainMode.AUTO, AutoSubMode.TAKEOFF),
    State.FLYING: (MainMode.OFFBOARD, 0),
    State.HOLD: (MainMode.AUTO, AutoSubMode.LOITER),
    State.OFFBOARD_LOST: (MainMode.AUTO, AutoSubMode.LOITER),
    State.LANDING: (MainMode.AUTO, AutoSubMode.LAND),
    # PX4 reports its DESCEND failsafe (no position estimate) as AUTO / LAND.
    State.FAILSAFE: (MainMode.AUTO, AutoSubMode.LAND),
    State.MISSION: (MainMode.AUTO, AutoSubMode.MISSION),
    State.RTL: (MainMode.AUTO, AutoSubMode.RTL),
    State.POSCTL: (MainMode.POSCTL, PosctlSubMode.POSCTL),
}
_GROUND_MODE: dict[Mode, tuple[MainMode, int]] = {
    Mode.HOLD: (MainMode.AUTO, AutoSubMode.LOITER),
    Mode.OFFBOARD: (MainMode.OFFBOARD, 0),
    Mode.TAKEOFF: (MainMode.AUTO, AutoSubMode.TAKEOFF),
    Mode.LAND: (MainMode.AUTO, AutoSubMode.LAND),
    Mode.MISSION: (MainMode.AUTO, AutoSubMode.MISSION),
    Mode.RTL: (MainMode.AUTO, AutoSubMode.RTL),
    Mode.POSCTL: (MainMode.POSCTL, PosctlSubMode.POSCTL),
}
_AUTO_SUB_TO_MODE: dict[int, Mode] = {
    AutoSubMode.LOITER: Mode.HOLD,
    AutoSubMode.TAKEOFF: Mode.TAKEOFF,
    AutoSubMode.LAND: Mode.LAND,
    AutoSubMode.MISSION: Mode.MISSION,
    AutoSubMode.RTL: Mode.RTL,
}


def px4_mode(state: State, ground_mode: Mode = Mode.HOLD,
             landing_mode: Mode = Mode.LAND) -> tuple[int, int]:
    """(main, sub) PX4 mode reported for ``state`` (``ground_mode`` when on the ground;
    ``landing_mode`` while LANDING: RTL's and a mission's own descent keep their mode, as in
    PX4)."""
    if state in (State.DISARMED, State.ARMED_IDLE):
        main, sub = _GROUND_MODE[ground_mode]
    elif state is State.LANDING:
        main, sub = _GROUND_MODE[landing_mode]
    else:
        main, sub = _STATE_MODE[state]
    return int(main), int(sub)


def heartbeat_mode(state: State, ground_mode: Mode = Mode.HOLD,
                   landing_mode: Mode = Mode.LAND) -> tuple[int, int]:
    """(base_mode, custom_mode) for HEARTBEAT, as PX4 sets them."""
    main, sub = px4_mode(state, ground_mode, landing_mode)
    base = px4_modes.heartbeat_base_mode(main, armed=state is not State.DISARMED)
    return base, px4_modes.encode_custom_mode(main, sub)


def mode_from_px4(main: int, sub: int) -> Mode | None:
    """Our mode for a PX4 (main, sub); None if we do not fly that mode."""
    if main == MainMode.OFFBOARD:
        return Mode.OFFBOARD
    if main == MainMode.AUTO:
        return _AUTO_SUB_TO_MODE.get(sub)
    if main == MainMode.POSCTL and sub == PosctlSubMode.POSCTL:
        return Mode.POSCTL
    return None


def decode_do_set_mode(param1: float, param2: float, param3: float) -> Mode | None:
    """Our mode for MAV_CMD_DO_SET_MODE(param1 base mode, param2 main, param3 sub); None when
    the parameters are not a PX4 custom mode (``protocols.px4_modes.decode_do_set_mode``) or
    we do not fly the requested mode."""
    px4 = px4_modes.decode_do_set_mode(param1, param2, param3)
    return None if px4 is None else mode_from_px4(*px4)


def decode_set_mode_message(base_mode: int, custom_mode: int) -> Mode | None:
    """Our mode for the (deprecated) SET_MODE message, which QGC and MAVProxy may still send."""
    px4 = px4_modes.decode_set_mode_message(base_mode, custom_mode)
    return None if px4 is None else mode_from_px4(*px4)
