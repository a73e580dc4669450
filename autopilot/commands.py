"""COMMAND_LONG / COMMAND_INT handling core and the telemetry-stream scheduler. Pure.

``dispatch(command, params, source_system, source_component, confirmation, ctx)`` returns a
``CommandResponse``: the MAV_RESULT for the COMMAND_ACK and the side effects for the process
loop (state-machine actions, messages to send). Rules:

- Unknown command -> MAV_RESULT_UNSUPPORTED.
- Every refusal carries a reason (``CommandResponse.reason``; the link sends it in a
  STATUSTEXT) and changes nothing.
- A parameter the command acts on (arm's param1, a mode, a message id, an interval) that is
  NaN, infinite, fractional where an integer is meant, or out of range -> MAV_RESULT_DENIED.
- NaN means "unset": it is accepted where MAVLink defines NaN as "use the default / current
  value" (takeoff and land yaw, latitude, longitude, altitude) and in a parameter this
  autopilot does not act on (reserved or empty ones; land's abort altitude and precision-land
  mode; takeoff's pitch and options): MAVSDK sends NaN for every parameter it leaves unset on
  PX4. Infinity is refused everywhere. A value given where NaN is allowed must still be in
  range: yaw within +-360 deg, latitude within +-90 deg, longitude within +-180 deg,
  altitude within +-``MAX_ALT_M``, land's abort altitude >= 0, precision-land mode 0, 1 or 2.
  The position fields are then ignored: the vehicle takes off above where it is (to
  MIS_TAKEOFF_ALT) and lands where it is.
- Retries: MAVLink senders resend a command with confirmation 1, 2, ... when no ACK arrived.
  A command from the same (system, component) with the same id and parameters, confirmation
  > 0, within ``RETRY_WINDOW_S`` of the first, is ACKed with the first result and not executed
  again. A command with confirmation 0 is always new.
- Arming: param1 1/0 arm/disarm; param2 = 21196 forces a disarm in flight (PX4). Force does not
  bypass the arming guards: without fresh sensor data there is nothing to fly on.
- MAV_CMD_DO_SET_MODE decodes PX4 custom modes (``autopilot.mode_map``); a mode we do not fly
  is DENIED.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mav

from autopilot import mode_map
from autopilot.state_machine import (
    Action,
    Event,
    Facts,
    GoTo,
    Outcome,
    SetMissionCurrent,
    Supervisor,
)

ACCEPTED = int(mav.MAV_RESULT_ACCEPTED)
DENIED = int(mav.MAV_RESULT_DENIED)
UNSUPPORTED = int(mav.MAV_RESULT_UNSUPPORTED)
TEMPORARILY_REJECTED = int(mav.MAV_RESULT_TEMPORARILY_REJECTED)

FORCE_MAGIC = 21196.0
RETRY_WINDOW_S = 5.0
MAX_ALT_M = 100_000.0
INT32_MAX = 2**31 - 1
"""COMMAND_INT's "unset" for its integer x, y (MAVLink: INT32_MAX means "not given")."""

MSG_PROTOCOL_VERSION: int | None = getattr(mav, "MAVLINK_MSG_ID_PROTOCOL_VERSION", None)
"""PROTOCOL_VERSION (300) is not in the installed pymavlink common dialect (2.4.50); while it is
missing, MAV_CMD_REQUEST_PROTOCOL_VERSION is UNSUPPORTED and tools fall back to the version
they see on the wire."""

CAPABILITIES = int(
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)
"""AUTOPILOT_VERSION.capabilities this autopilot announces (bytewise parameters, as PX4)."""


# ---------------------------------------------------------------- message intervals


def default_intervals_us(wind_moment_msg_id: int | None = None) -> dict[int, int]:
    """Default stream intervals, us. The wind-moment message lives in our dialect (not in
    common); pass its id to stream it at 10 Hz."""
    hz = {
        mav.MAVLINK_MSG_ID_HEARTBEAT: 1,
        mav.MAVLINK_MSG_ID_SYS_STATUS: 1,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1,
        mav.MAVLINK_MSG_ID_ATTITUDE: 50,
        mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50,
        mav.MAVLINK_MSG_ID_HIGHRES_IMU: 50,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30,
        mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10,
        mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10,
        mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10,
    }
    if wind_moment_msg_id is not None:
        hz[wind_moment_msg_id] = 10
    return {int(k): 1_000_000 // v for k, v in hz.items()}


def _t_us(t_s: float) -> int:
    return round(t_s * 1e6)


_UNSET_US = -(1 << 62)
"""``next`` of a stream that has none yet: due at the next call (``t >= _UNSET_US`` always,
and ``_UNSET_US + interval <= t``, so the stream restarts from ``t`` as a new one does)."""
_NEVER_US = 1 << 62
"""Earliest due time when no stream is enabled."""


SCHED_ORDER, SCHED_INTERVAL, SCHED_NEXT, SCHED_COUNT = 0, 1, 2, 3
"""Rows of ``MessageIntervals.sched`` (``sched[SCHED_COUNT, 0]``: how many are enabled)."""


@njit(cache=True)
def schedule_due_kernel(sched: Any, t: int, due_slots: Any) -> tuple[int, int]:
    """``MessageIntervals.due`` on its array ``sched``: the enabled slots (in table order) due
    at ``t`` (us) into ``due_slots``, their next times advanced to the next multiple of their
    interval after ``t``; returns (how many, the earliest next time)."""
    earliest = _NEVER_US
    k = 0
    for j in range(sched[SCHED_COUNT, 0]):
        s = sched[SCHED_ORDER, j]
        nxt = sched[SCHED_NEXT, s]
        if t >= nxt:
            due_slots[k] = s
            k += 1
            iv = sched[SCHED_INTERVAL, s]
            nxt = (t // iv + 1) * iv
            sched[SCHED_NEXT, s] = nxt
        if nxt < earliest:
            earliest = nxt
    return k, earliest


@dataclass(eq=False)
class MessageIntervals:
    """Message id -> interval (us) for the streams, and a pure scheduler over them.

    ``set_interval(id, -1)`` disables a stream, ``0`` restores its default, ``> 0`` sets it.
    Only ids with a default (the streams we can produce) are accepted. ``intervals_us`` is the
    current table (read it; change it with ``set_interval``): its order is the order of ``due``.

    The schedule lives in one array, one column per stream of ``defaults_us`` (``slot_ids``),
    so one kernel can run it (``schedule_due_kernel``, also inside ``autopilot.telemetry``'s
    encoder): ``sched[SCHED_ORDER, :n_enabled]`` the enabled slots in table order,
    ``sched[SCHED_INTERVAL]`` their intervals, ``sched[SCHED_NEXT]`` their next due times (us)
    and ``sched[SCHED_COUNT, 0]`` = ``n_enabled``.
    """

    defaults_us: Mapping[int, int] = field(default_factory=default_intervals_us)
    intervals_us: dict[int, int] = field(init=False)
    earliest_us: float = field(init=False, default=-math.inf)
    """No stream is due before this (us): ``due`` returns at once until then. Reset by
    ``set_interval``; recomputed by ``due`` when it finds something due."""

    def __post_init__(self) -> None:
        self.defaults_us = dict(self.defaults_us)
        self.intervals_us = dict(self.defaults_us)
        self.slot_ids: list[int] = list(self.defaults_us)
        self._slot = {m: i for i, m in enumerate(self.slot_ids)}
        n = max(1, len(self.slot_ids))
        self.sched = np.zeros((4, n), dtype=np.int64)
        self.sched[SCHED_NEXT] = _UNSET_US
        self.n_enabled = 0
        self.due_slots = np.zeros(n, dtype=np.int64)
        self._sync_order()

    def slot(self, msg_id: int) -> int:
        """The column of ``msg_id`` in ``sched`` (KeyError if not a stream we have)."""
        return self._slot[msg_id]

    def _sync_order(self) -> None:
        slot, sched = self._slot, self.sched
        for k, (m, iv) in enumerate(self.intervals_us.items()):
            sched[SCHED_ORDER, k] = slot[m]
            sched[SCHED_INTERVAL, slot[m]] = iv
        self.n_enabled = len(self.intervals_us)
        sched[SCHED_COUNT, 0] = self.n_enabled

    def supports(self, msg_id: int) -> bool:
        return msg_id in self.defaults_us

    def interval_us(self, msg_id: int) -> int:
        """Current interval, us; -1 when disabled, 0 when not a stream we have."""
        if msg_id not in self.defaults_us:
            return 0
        return self.intervals_us.get(msg_id, -1)

    def set_interval(self, msg_id: int, interval_us: int, t_s: float | None = None) -> None:
        """Change a stream. With ``t_s`` the stream's next message is due at ``t_s``."""
        if msg_id not in self.defaults_us:
            raise KeyError(msg_id)
        if interval_us < -1:
            raise ValueError(f"interval {interval_us} us: use -1, 0 or > 0")
        s = self._slot[msg_id]
        self.sched[SCHED_NEXT, s] = _UNSET_US
        self.earliest_us = -math.inf
        if interval_us == -1:
            self.intervals_us.pop(msg_id, None)
        else:
            self.intervals_us[msg_id] = (self.defaults_us[msg_id] if interval_us == 0
                                         else interval_us)
            if t_s is not None:
                self.sched[SCHED_NEXT, s] = _t_us(t_s)
        self._sync_order()

    def due(self, t_s: float) -> list[int]:
        """Ids of the messages to send at ``t_s`` (call once per loop tick, t non-decreasing).

        Each stream is due first at its first call, then at the first call at or after each
        multiple of its interval (a grid in the clock's time, the same whenever the stream was
        set: streams of one rate, and the ground station's setpoints on its 20 ms grid, fall
        on the same ticks); a stream that fell behind skips what it missed (no bursts).
        """
        t = _t_us(t_s)
        if t < self.earliest_us:  # the common case: nothing due (one compare per tick)
            return []
        k, self.earliest_us = schedule_due_kernel(self.sched, t, self.due_slots)
        ids = self.slot_ids
        return [ids[s] for s in self.due_slots[:k].tolist()]


# ---------------------------------------------------------------- dispatcher


@dataclass(frozen=True)
class SendMessage:
    """Send message ``msg_id`` after the ACK. ``args`` are REQUEST_MESSAGE params 2..7 (or the
    message id whose interval MESSAGE_INTERVAL reports)."""

    msg_id: int
    args: tuple[float, ...] = ()


Effect = Action | SendMessage


@dataclass(frozen=True)
class CommandResponse:
    result: int  # MAV_RESULT_*
    effects: tuple[Effect, ...] = ()
    retry: bool = False  # True: ACK repeated from a retry, nothing executed
    reason: str = ""  # why it was refused ("" when accepted, or refused by the supervisor)


@dataclass
class RetryCache:
    """First results of recent commands, by (source system, source component, command)."""

    window_s: float = RETRY_WINDOW_S
    _seen: dict[tuple[int, int, int], tuple[bytes, float, int]] = field(default_factory=dict)

    @staticmethod
    def key_params(params: Sequence[float]) -> bytes:
        return struct.pack("<7f", *params)  # bit-exact, so NaN params compare equal

    def lookup(
        self, src: tuple[int, int, int], params: Sequence[float], confirmation: int, t_s: float
    ) -> int | None:
        if confirmation <= 0:
            return None
        hit = self._seen.get(src)
        if hit is None:
            return None
        raw, t0, result = hit
        if raw != self.key_params(params) or not 0.0 <= t_s - t0 <= self.window_s:
            return None
        return result

    def remember(
        self, src: tuple[int, int, int], params: Sequence[float], t_s: float, result: int
    ) -> None:
        self._seen[src] = (self.key_params(params), t_s, result)
        for k in [k for k, (_, t0, _) in self._seen.items() if t_s - t0 > self.window_s]:
            del self._seen[k]


@dataclass
class CommandContext:
    """What commands act on. ``facts``/``t_s`` are refreshed by the loop before each dispatch."""

    supervisor: Supervisor
    intervals: MessageIntervals = field(default_factory=MessageIntervals)
    facts: Facts = field(default_factory=Facts)
    t_s: float = 0.0
    requestable: frozenset[int] = frozenset({int(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)})
    """Messages REQUEST_MESSAGE may ask for besides the streams."""
    retries: RetryCache = field(default_factory=RetryCache)
    mission_count: Callable[[], int] = lambda: 0
    """How many mission items are stored (the mission commands check their item number)."""
    int_frame: int | None = None
    """The MAV_FRAME_* of the COMMAND_INT being dispatched (None: a COMMAND_LONG)."""
    home_alt_m: Callable[[], float] = lambda: 0.0
    """The home's altitude, m AMSL (a relative-altitude reposition is above it)."""


Handler = Callable[[Sequence[float], "CommandContext"], CommandResponse]


def _finite(x: float) -> bool:
    return math.isfinite(x)


def _nan_or_finite(x: float) -> bool:
    return math.isnan(x) or math.isfinite(x)


def _int_in(x: float, lo: int, hi: int) -> int | None:
    if not math.isfinite(x) or x != int(x) or not lo <= x <= hi:
        return None
    return int(x)


def _denied(reason: str) -> CommandResponse:
    return CommandResponse(DENIED, reason=reason)


def _from_outcome(out: Outcome) -> CommandResponse:
    return CommandResponse(out.result, out.actions)


def _unset_or(x: float, lo: float, hi: float) -> bool:
    """NaN ("unset"), or a finite number in [lo, hi]."""
    return math.isnan(x) or (math.isfinite(x) and lo <= x <= hi)


def _no_infinity(p: Sequence[float]) -> str:
    bad = [i + 1 for i, x in enumerate(p) if math.isinf(x)]
    return f"param{bad[0]} is infinite" if bad else ""


def _arm_disarm(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    arm = _int_in(p[0], 0, 1)
    if arm is None:
        return _denied(f"param1 {p[0]:g}: 0 or 1")
    why = _no_infinity(p)
    if why:
        return _denied(why)
    force = p[1] == FORCE_MAGIC
    event = Event.ARM if arm else Event.DISARM
    return _from_outcome(ctx.supervisor.handle(event, ctx.t_s, ctx.facts, force=force))


def _set_mode(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    why = _no_infinity(p)
    if why:
        return _denied(why)
    mode = mode_map.decode_do_set_mode(p[0], p[1], p[2])
    if mode is None:
        return _denied(f"mode {p[0]:g}/{p[1]:g}/{p[2]:g} not flown")
    return _from_outcome(ctx.supervisor.set_mode(mode, ctx.t_s, ctx.facts))


def _position_refusal(p: Sequence[float]) -> str:
    """params 4-7 of a takeoff or land: yaw (deg), latitude, longitude (deg), altitude (m)."""
    for i, (lo, hi, what) in enumerate(((-360.0, 360.0, "yaw"), (-90.0, 90.0, "latitude"),
                                        (-180.0, 180.0, "longitude"),
                                        (-MAX_ALT_M, MAX_ALT_M, "altitude")), start=3):
        if not _unset_or(p[i], lo, hi):
            return f"param{i + 1} {what} {p[i]:g} out of range"
    return ""


def _land(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    why = _no_infinity(p) or _position_refusal(p)
    if why:
        return _denied(why)
    if not _unset_or(p[0], 0.0, MAX_ALT_M):
        return _denied(f"param1 abort altitude {p[0]:g} out of range")
    if not (math.isnan(p[1]) or _int_in(p[1], 0, 2) is not None):
        return _denied(f"param2 precision-land mode {p[1]:g}: 0, 1 or 2")
    return _from_outcome(ctx.supervisor.handle(Event.LAND, ctx.t_s, ctx.facts))


def _takeoff(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    why = _no_infinity(p) or _position_refusal(p)
    if why:
        return _denied(why)
    return _from_outcome(ctx.supervisor.handle(Event.TAKEOFF, ctx.t_s, ctx.facts))


def _set_message_interval(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    msg_id = _int_in(p[0], 0, 0xFFFFFF)
    if msg_id is None or not ctx.intervals.supports(msg_id):
        return _denied(f"message id {p[0]:g} not streamed")
    if not _finite(p[1]) or p[1] < -1 or p[1] > 2**31:
        return _denied(f"interval {p[1]:g} us: -1, 0 or > 0")
    ctx.intervals.set_interval(msg_id, round(p[1]), ctx.t_s)
    return CommandResponse(ACCEPTED)


def _get_message_interval(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    msg_id = _int_in(p[0], 0, 0xFFFF)  # (MESSAGE_INTERVAL.message_id is a uint16)
    if msg_id is None:
        return _denied(f"message id {p[0]:g} invalid (0-65535)")
    return CommandResponse(
        ACCEPTED, (SendMessage(int(mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL), (float(msg_id),)),)
    )


def _request_message(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    msg_id = _int_in(p[0], 0, 0xFFFFFF)
    if msg_id is None or not (ctx.intervals.supports(msg_id) or msg_id in ctx.requestable):
        return _denied(f"message id {p[0]:g} not available")
    why = _no_infinity(p)
    if why:
        return _denied(why)
    return CommandResponse(ACCEPTED, (SendMessage(msg_id, tuple(p[1:])),))


def _request_capabilities(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    if _int_in(p[0], 0, 1) is None:
        return _denied(f"param1 {p[0]:g}: 0 or 1")
    if p[0] == 0:
        return CommandResponse(ACCEPTED)  # param1 = 0: "do nothing"
    return CommandResponse(ACCEPTED, (SendMessage(int(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)),))


def _request_protocol_version(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    if MSG_PROTOCOL_VERSION is None:
        return CommandResponse(UNSUPPORTED, reason="PROTOCOL_VERSION not in this dialect")
    if _int_in(p[0], 0, 1) is None:
        return _denied(f"param1 {p[0]:g}: 0 or 1")
    return CommandResponse(ACCEPTED, (SendMessage(MSG_PROTOCOL_VERSION),))


def _mission_item_param(x: float, ctx: CommandContext) -> int | None:
    return _int_in(x, 0, ctx.mission_count() - 1)


def _mission_start(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    """MAV_CMD_MISSION_START: param1 first item (NaN or 0 with nothing else: the current
    item), param2 last item (not acted on; NaN, or an item number). AUTO.MISSION."""
    why = _no_infinity(p)
    if why:
        return _denied(why)
    n = ctx.mission_count()
    if n == 0:
        return _denied("no mission")
    first = None if math.isnan(p[0]) else _mission_item_param(p[0], ctx)
    if first is None and not math.isnan(p[0]):
        return _denied(f"param1 first item {p[0]:g}: 0..{n - 1}")
    if not (math.isnan(p[1]) or _int_in(p[1], -1, n - 1) is not None):
        return _denied(f"param2 last item {p[1]:g}: -1..{n - 1}")
    facts = ctx.facts
    effects: tuple[Action, ...] = ()
    if first is not None:
        effects = (SetMissionCurrent(first),)
        facts = replace(facts, mission_ready=True)
    out = ctx.supervisor.handle(Event.SET_MODE_MISSION, ctx.t_s, facts)
    if not out.accepted:
        return _from_outcome(out)
    return CommandResponse(out.result, (*effects, *out.actions))


def _set_mission_current(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item number."""
    seq = _mission_item_param(p[0], ctx)
    if seq is None:
        return _denied(f"param1 item {p[0]:g}: 0..{ctx.mission_count() - 1}")
    return CommandResponse(ACCEPTED, (SetMissionCurrent(seq),))


def _return_to_launch(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    why = _no_infinity(p)
    if why:
        return _denied(why)
    return _from_outcome(ctx.supervisor.handle(Event.SET_MODE_RTL, ctx.t_s, ctx.facts))


_RELATIVE_FRAMES = frozenset(int(getattr(mav, n)) for n in (
    "MAV_FRAME_GLOBAL_RELATIVE_ALT", "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT"))


def _reposition(p: Sequence[float], ctx: CommandContext) -> CommandResponse:
    """MAV_CMD_DO_REPOSITION: param4 yaw (deg, NaN: keep), param5/6 latitude/longitude
    (deg, NaN: here), param7 altitude (m AMSL; above home in a GLOBAL_RELATIVE_ALT
    COMMAND_INT; NaN: the present one); speed and flags (params 1-3) not acted on."""
    why = _no_infinity(p) or _position_refusal(p)
    if why:
        return _denied(why)
    out = ctx.supervisor.handle(Event.REPOSITION, ctx.t_s, ctx.facts)
    if not out.accepted:
        return _from_outcome(out)
    alt = p[6]
    if ctx.int_frame in _RELATIVE_FRAMES and math.isfinite(alt):
        alt = ctx.home_alt_m() + alt
    yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
    return CommandResponse(out.result, (*out.actions, GoTo(p[4], p[5], alt, yaw)))


HANDLERS: dict[int, Handler] = {
    int(mav.MAV_CMD_COMPONENT_ARM_DISARM): _arm_disarm,
    int(mav.MAV_CMD_DO_SET_MODE): _set_mode,
    int(mav.MAV_CMD_NAV_TAKEOFF): _takeoff,
    int(mav.MAV_CMD_NAV_LAND): _land,
    int(mav.MAV_CMD_SET_MESSAGE_INTERVAL): _set_message_interval,
    int(mav.MAV_CMD_GET_MESSAGE_INTERVAL): _get_message_interval,
    int(mav.MAV_CMD_REQUEST_MESSAGE): _request_message,
    int(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES): _request_capabilities,
    int(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION): _request_protocol_version,
    int(mav.MAV_CMD_MISSION_START): _mission_start,
    int(mav.MAV_CMD_DO_SET_MISSION_CURRENT): _set_mission_current,
    int(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH): _return_to_launch,
    int(mav.MAV_CMD_DO_REPOSITION): _reposition,
}


def _params7(params: Iterable[float]) -> tuple[float, ...]:
    p = tuple(float(x) for x in params)
    if len(p) > 7:
        raise ValueError("a MAVLink command has at most 7 parameters")
    return p + (math.nan,) * (7 - len(p))


def dispatch(
    command: int,
    params: Iterable[float],
    source_system: int,
    source_component: int,
    confirmation: int,
    ctx: CommandContext,
) -> CommandResponse:
    """Handle one COMMAND_LONG. Missing trailing params count as NaN."""
    p = _params7(params)
    src = (source_system, source_component, command)
    first = ctx.retries.lookup(src, p, confirmation, ctx.t_s)
    if first is not None:
        return CommandResponse(first, (), retry=True)
    handler = HANDLERS.get(command)
    resp = (CommandResponse(UNSUPPORTED, reason="unknown command") if handler is None
            else handler(p, ctx))
    ctx.retries.remember(src, p, ctx.t_s, resp.result)
    return resp


_GLOBAL_FRAMES = frozenset(int(getattr(mav, n)) for n in (
    "MAV_FRAME_GLOBAL", "MAV_FRAME_GLOBAL_RELATIVE_ALT", "MAV_FRAME_GLOBAL_INT",
    "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT", "MAV_FRAME_GLOBAL_TERRAIN_ALT",
    "MAV_FRAME_GLOBAL_TERRAIN_ALT_INT") if hasattr(mav, n))


def dispatch_int(
    command: int,
    frame: int,
    params4: Sequence[float],
    x: int,
    y: int,
    z: float,
    source_system: int,
    source_component: int,
    ctx: CommandContext,
) -> CommandResponse:
    """Handle one COMMAND_INT: param1-4, x, y (lat/lon 1e7 or plain ints), z as params 1-7.

    COMMAND_INT has no confirmation field, so it is never treated as a retry. x, y are
    degrees * 1e7 in the global frames, INT32_MAX "not given" (NaN); the commands here check
    and then ignore their position fields.
    """
    scale = 1e-7 if frame in _GLOBAL_FRAMES else 1.0
    fx = math.nan if x == INT32_MAX else x * scale
    fy = math.nan if y == INT32_MAX else y * scale
    p = (*params4, fx, fy, z)
    ctx.int_frame = frame
    try:
        return dispatch(command, p, source_system, source_component, 0, ctx)
    finally:
        ctx.int_frame = None
