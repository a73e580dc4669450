"""PX4's custom_mode encoding, so standard tools read and set our modes as they do PX4's.

The wire side only: which of these modes the vehicle flies and which one each of its states
reports is the autopilot's (``autopilot.mode_map``); the ground station decodes and names them.

``custom_mode`` (HEARTBEAT.custom_mode, uint32) is PX4's ``union px4_custom_mode``: bytes 0-1
reserved, byte 2 (bits 16-23) the main mode, byte 3 (bits 24-31) the sub mode (used by AUTO and
POSCTL). Numbers checked against PX4-Autopilot ``src/modules/commander/px4_custom_mode.h``
(enums PX4_CUSTOM_MAIN_MODE, PX4_CUSTOM_SUB_MODE_AUTO, PX4_CUSTOM_SUB_MODE_POSCTL), against
MAVSDK ``SystemImpl::make_command_px4_mode`` (how MAVSDK's set_flight_mode / offboard start
build MAV_CMD_DO_SET_MODE) and against pymavlink ``mavutil.px4_map`` /
``interpret_px4_mode`` (what MAVProxy sends and shows).

HEARTBEAT.base_mode follows PX4's ``MavlinkStreamHeartbeat``: always CUSTOM_MODE_ENABLED;
SAFETY_ARMED when armed; STABILIZE when attitude is controlled (all our modes); AUTO | GUIDED |
STABILIZE in the AUTO_* modes (hold, takeoff, land and the failsafe descent); MANUAL_INPUT |
GUIDED | STABILIZE in POSCTL (sticks drive a position-controlled vehicle); offboard sets
STABILIZE only.

MAV_CMD_DO_SET_MODE: param1 base mode (must include CUSTOM_MODE_ENABLED; other bits, such as
the SAFETY_ARMED that MAVSDK adds when armed or MAVProxy's 29, are ignored because arming is
MAV_CMD_COMPONENT_ARM_DISARM's job), param2 main mode, param3 sub mode.
"""

from __future__ import annotations

import math
from enum import IntEnum

from pymavlink.dialects.v20 import common as mav


class MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE_*."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8  # PX4_CUSTOM_MAIN_MODE_RATTITUDE_LEGACY in newer PX4
    SIMPLE = 9  # reserved, unused by PX4


class AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_*."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3  # "Hold" in QGroundControl and MAVSDK
    MISSION = 4
    RTL = 5
    LAND = 6
    RESERVED_DO_NOT_USE = 7  # was RTGS, deleted from PX4 2020-03-05
    FOLLOW_TARGET = 8
    PRECLAND = 9


class PosctlSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_POSCTL_*."""

    POSCTL = 0
    ORBIT = 1


F_CUSTOM = int(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
F_ARMED = int(mav.MAV_MODE_FLAG_SAFETY_ARMED)
F_STABILIZE = int(mav.MAV_MODE_FLAG_STABILIZE_ENABLED)
F_AUTO = int(mav.MAV_MODE_FLAG_AUTO_ENABLED)
F_GUIDED = int(mav.MAV_MODE_FLAG_GUIDED_ENABLED)
F_MANUAL = int(mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """custom_mode uint32 with ``main`` in byte 2 and ``sub`` in byte 3."""
    if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
        raise ValueError(f"main/sub mode must be bytes, got {main}, {sub}")
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from a custom_mode uint32."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


_AUTO_NAMES: dict[int, str] = {
    AutoSubMode.READY: "Ready",
    AutoSubMode.TAKEOFF: "Takeoff",
    AutoSubMode.LOITER: "Hold",
    AutoSubMode.MISSION: "Mission",
    AutoSubMode.RTL: "Return",
    AutoSubMode.LAND: "Land",
    AutoSubMode.FOLLOW_TARGET: "Follow Me",
    AutoSubMode.PRECLAND: "Precision Land",
}
_MAIN_NAMES: dict[int, str] = {
    MainMode.MANUAL: "Manual",
    MainMode.ALTCTL: "Altitude",
    MainMode.POSCTL: "Position",
    MainMode.ACRO: "Acro",
    MainMode.OFFBOARD: "Offboard",
    MainMode.STABILIZED: "Stabilized",
    MainMode.RATTITUDE: "Rattitude",
}


def heartbeat_base_mode(main: int, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 sets it for main mode ``main``."""
    base = F_CUSTOM | F_STABILIZE
    if main == MainMode.AUTO:
        base |= F_AUTO | F_GUIDED
    elif main == MainMode.POSCTL:
        base |= F_MANUAL | F_GUIDED
    if armed:
        base |= F_ARMED
    return base


def _byte_param(x: float) -> int | None:
    if not math.isfinite(x) or x != int(x) or not 0 <= x <= 0xFF:
        return None
    return int(x)


def decode_do_set_mode(param1: float, param2: float, param3: float) -> tuple[int, int] | None:
    """(main, sub) requested by MAV_CMD_DO_SET_MODE(param1 base mode, param2 main, param3 sub).

    None when the parameters are not PX4 custom-mode bytes (NaN, fractional, out of 0..255) or
    when CUSTOM_MODE_ENABLED is not set.
    """
    base, main, sub = _byte_param(param1), _byte_param(param2), _byte_param(param3)
    if base is None or main is None or sub is None or not base & F_CUSTOM:
        return None
    return main, sub


def decode_set_mode_message(base_mode: int, custom_mode: int) -> tuple[int, int] | None:
    """(main, sub) requested by the (deprecated) SET_MODE message, which QGC and MAVProxy may
    still send; None without CUSTOM_MODE_ENABLED."""
    if not base_mode & F_CUSTOM:
        return None
    return decode_custom_mode(custom_mode)


def mode_name(main: int, sub: int) -> str:
    """Human-readable PX4 mode name as QGroundControl shows it."""
    if main == MainMode.AUTO:
        return _AUTO_NAMES.get(sub, f"Auto({sub})")
    return _MAIN_NAMES.get(main, f"Unknown({main},{sub})")
