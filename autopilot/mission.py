"""The MAVLink mission protocol (https://mavlink.io/en/services/mission.html), PX4's way. Pure.

``MissionProtocol.handle(msg, t_us)`` takes one decoded mission message (a pymavlink message
object) and returns the messages to send back to its sender; ``poll(t_us)`` returns what a
running upload must resend (to ``upload_peer``). Time is an argument (the autopilot's clock,
us); nothing here touches a socket or reads a clock. The link encodes and sends.

Rules this file keeps:

1. One mission (MAV_MISSION_TYPE_MISSION). Every message of another mission type (fence,
   rally, all) is answered MISSION_ACK MAV_MISSION_UNSUPPORTED and changes nothing.
2. Upload: MISSION_COUNT(n) -> MISSION_REQUEST_INT(0); each MISSION_ITEM_INT(seq) ->
   MISSION_REQUEST_INT(seq + 1), the last one -> MISSION_ACK ACCEPTED and the new mission
   replaces the old one at once (current item 0, nothing reached). n = 0 clears the mission.
   A MISSION_ITEM (float) is accepted as PX4 does: from then on the requests are
   MISSION_REQUEST (float). A request not answered within ``RETRY_US`` is sent again; a
   transfer without progress for ``TIMEOUT_US`` is abandoned (the old mission kept). A
   duplicate of an item already received is ignored; an item of another sequence number
   gets the expected request again. MISSION_COUNT from the peer of a running upload restarts
   it; from another peer it is refused (MAV_MISSION_DENIED). A MISSION_ACK from the peer
   cancels the upload.
3. Validation, per item as it arrives: a refused item ends the upload with MISSION_ACK of
   the first error found (``check_item``) and nothing is stored: the previous mission is kept.
   Items a multicopter flies: NAV_WAYPOINT, NAV_LOITER_TIME, NAV_TAKEOFF, NAV_LAND,
   NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED (others: MAV_MISSION_UNSUPPORTED). Frames:
   GLOBAL(_INT), GLOBAL_RELATIVE_ALT(_INT), LOCAL_NED; MISSION for DO_CHANGE_SPEED and
   NAV_RETURN_TO_LAUNCH (which have no position); others: MAV_MISSION_UNSUPPORTED_FRAME.
   More than ``MAX_ITEMS`` items: MAV_MISSION_NO_SPACE.
4. Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT(seq) ->
   MISSION_ITEM_INT, MISSION_REQUEST(seq) -> MISSION_ITEM, a sequence number out of range ->
   MISSION_ACK MAV_MISSION_INVALID_SEQUENCE. Items go back as they were uploaded (a float
   item's coordinates at 1e-7 deg / 0.1 mm). The ground station's closing MISSION_ACK needs
   no answer.
5. MISSION_CLEAR_ALL -> the mission emptied, MISSION_ACK ACCEPTED. MISSION_SET_CURRENT(seq)
   -> current item ``seq`` (its reached flag cleared), MISSION_CURRENT; out of range: a
   STATUSTEXT-worthy refusal (``set_current`` returns False), nothing changes.
6. MISSION_ITEM_REACHED goes out once per item per pass (``reached``); MISSION_CURRENT
   reports ``current``, the item count and ``state`` (MISSION_STATE_*).

Coordinates are stored as the wire has them (x, y ints: degE7 in the global frames, m * 1e4
in LOCAL_NED, as MISSION_ITEM_INT defines); ``item_target_ned`` turns one into local NED
metres about a home when it is flown, so a mission uploaded before arming flies about the home
set at arming.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from protocols.dialect import eulerfl as mav
from protocols.units import Home, geodetic_to_ned

MAX_ITEMS = 500
RETRY_US = 250_000
"""Resend an unanswered MISSION_REQUEST(_INT) after this (PX4's mission retry timeout)."""
TIMEOUT_US = 5_000_000
"""Abandon an upload without progress for this long (PX4's mission protocol timeout)."""
MAX_ALT_M = 100_000.0
MAX_SPEED_M_S = 100.0
LOCAL_SCALE = 1.0e4
"""MISSION_ITEM_INT x, y in MAV_FRAME_LOCAL_NED: metres * 1e4."""
GLOBAL_SCALE = 1.0e7
"""MISSION_ITEM_INT x, y in the global frames: degrees * 1e7."""

TYPE_MISSION = int(mav.MAV_MISSION_TYPE_MISSION)
ACCEPTED = int(mav.MAV_MISSION_ACCEPTED)

NAV_WAYPOINT = int(mav.MAV_CMD_NAV_WAYPOINT)
NAV_LOITER_TIME = int(mav.MAV_CMD_NAV_LOITER_TIME)
NAV_TAKEOFF = int(mav.MAV_CMD_NAV_TAKEOFF)
NAV_LAND = int(mav.MAV_CMD_NAV_LAND)
NAV_RTL = int(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)
DO_CHANGE_SPEED = int(mav.MAV_CMD_DO_CHANGE_SPEED)

FRAME_GLOBAL = frozenset({int(mav.MAV_FRAME_GLOBAL), int(mav.MAV_FRAME_GLOBAL_INT)})
FRAME_RELATIVE = frozenset({int(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT),
                            int(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)})
FRAME_LOCAL_NED = int(mav.MAV_FRAME_LOCAL_NED)
FRAME_MISSION = int(mav.MAV_FRAME_MISSION)
POSITION_FRAMES = FRAME_GLOBAL | FRAME_RELATIVE | {FRAME_LOCAL_NED}

POSITION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_TAKEOFF, NAV_LAND})
"""Items with a position (x, y, z); NAV_RTL and DO_CHANGE_SPEED have none."""
COMMANDS = POSITION_COMMANDS | {NAV_RTL, DO_CHANGE_SPEED}


@dataclass(frozen=True)
class Item:
    """One stored mission item, as MISSION_ITEM_INT carries it (x, y ints; see the module)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1

    @property
    def is_global(self) -> bool:
        return self.frame in FRAME_GLOBAL or self.frame in FRAME_RELATIVE


def _scale(frame: int) -> float:
    return LOCAL_SCALE if frame == FRAME_LOCAL_NED else GLOBAL_SCALE


def _wire_float(x: float) -> float:
    return float(x) if x is not None else math.nan


def item_from_msg(msg: Any) -> tuple[Item | None, int]:
    """An ``Item`` from a MISSION_ITEM_INT or MISSION_ITEM, and ACCEPTED; or None and the
    MAV_MISSION_* error of its first bad field (``check_item``)."""
    frame, command = int(msg.frame), int(msg.command)
    p1, p2, p3, p4 = (_wire_float(v) for v in (msg.param1, msg.param2, msg.param3, msg.param4))
    z = _wire_float(msg.z)
    if msg.get_type() == "MISSION_ITEM_INT":
        x, y = int(msg.x), int(msg.y)
    else:  # float coordinates: degrees or metres, stored at the INT item's resolution
        fx, fy = _wire_float(msg.x), _wire_float(msg.y)
        s = _scale(frame)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            if command in POSITION_COMMANDS and not (command == NAV_LAND and math.isnan(fx)
                                                     and math.isnan(fy)):
                bad = int(mav.MAV_MISSION_INVALID_PARAM5_X if not math.isfinite(fx)
                          else mav.MAV_MISSION_INVALID_PARAM6_Y)
                return None, bad
            fx = fy = 0.0 if command != NAV_LAND else math.nan
        if math.isnan(fx):  # NAV_LAND without a position: land where it is
            x = y = _LAND_HERE
        else:
            if not (abs(fx * s) < 2**31 and abs(fy * s) < 2**31):
                return None, int(mav.MAV_MISSION_INVALID_PARAM5_X if abs(fx * s) >= 2**31
                                 else mav.MAV_MISSION_INVALID_PARAM6_Y)
            x, y = round(fx * s), round(fy * s)
    item = Item(int(msg.seq), frame, command, p1, p2, p3, p4, x, y, z, int(msg.autocontinue))
    err = check_item(item)
    return (item, ACCEPTED) if err == ACCEPTED else (None, err)


_LAND_HERE = 2**31 - 1
"""x = y = INT32_MAX: a NAV_LAND without a position (MAVLink's "not given" for an int
coordinate): the vehicle lands where it is."""


def check_item(item: Item) -> int:
    """ACCEPTED, or the MAV_MISSION_* error of the first field a multicopter cannot fly."""
    c, f = item.command, item.frame
    if c not in COMMANDS:
        return int(mav.MAV_MISSION_UNSUPPORTED)
    if c in POSITION_COMMANDS:
        if f not in POSITION_FRAMES:
            return int(mav.MAV_MISSION_UNSUPPORTED_FRAME)
    elif f not in POSITION_FRAMES and f != FRAME_MISSION:
        return int(mav.MAV_MISSION_UNSUPPORTED_FRAME)
    p1, p2 = item.param1, item.param2
    if c in (NAV_WAYPOINT, NAV_LOITER_TIME):  # param1 hold/loiter time s, param2 radius m
        if not (math.isfinite(p1) and 0.0 <= p1 <= 3600.0):
            return int(mav.MAV_MISSION_INVALID_PARAM1)
        if c == NAV_WAYPOINT and not (math.isfinite(p2) and 0.0 <= p2 <= 1000.0):
            return int(mav.MAV_MISSION_INVALID_PARAM2)
    if c == DO_CHANGE_SPEED:  # param1 speed type (0 air, 1 ground, 2 climb, 3 descent)
        if not (math.isfinite(p1) and p1 == int(p1) and 0 <= p1 <= 3):
            return int(mav.MAV_MISSION_INVALID_PARAM1)
        if not (math.isfinite(p2) and (p2 in (-1.0, -2.0) or 0.0 < p2 <= MAX_SPEED_M_S)):
            return int(mav.MAV_MISSION_INVALID_PARAM2)
    if c in POSITION_COMMANDS:
        land_here = c == NAV_LAND and item.x == _LAND_HERE and item.y == _LAND_HERE
        if item.is_global and not land_here:
            if not -90 * GLOBAL_SCALE <= item.x <= 90 * GLOBAL_SCALE:
                return int(mav.MAV_MISSION_INVALID_PARAM5_X)
            if not -180 * GLOBAL_SCALE <= item.y <= 180 * GLOBAL_SCALE:
                return int(mav.MAV_MISSION_INVALID_PARAM6_Y)
        if not (math.isfinite(item.z) and abs(item.z) <= MAX_ALT_M):
            return int(mav.MAV_MISSION_INVALID_PARAM7)
    return ACCEPTED


def item_target_ned(item: Item, origin: Home, home_ned: tuple[float, float, float],
                    here_ned: tuple[float, float, float]) -> tuple[float, float, float]:
    """Where ``item`` flies to in local NED metres: ``origin`` is the local frame's geodetic
    origin, ``home_ned`` the home position (GLOBAL_RELATIVE_ALT altitudes are above it),
    ``here_ned`` the vehicle's position (a NAV_TAKEOFF climbs above it; a NAV_LAND without a
    position lands below it). Items without a position return ``here_ned``."""
    c = item.command
    if c not in POSITION_COMMANDS:
        return here_ned
    if item.frame == FRAME_LOCAL_NED:
        n, e, d = item.x / LOCAL_SCALE, item.y / LOCAL_SCALE, item.z
    else:
        n, e, d = geodetic_to_ned(item.x / GLOBAL_SCALE, item.y / GLOBAL_SCALE, item.z, origin)
        if item.frame in FRAME_RELATIVE:
            d = home_ned[2] - item.z
    if c == NAV_TAKEOFF:
        return here_ned[0], here_ned[1], d
    if c == NAV_LAND:
        if item.x == _LAND_HERE and item.y == _LAND_HERE:
            return here_ned
        return n, e, here_ned[2]  # fly there at the present altitude, then the landing
    return n, e, d


def item_int_message(item: Item) -> Any:
    """MISSION_ITEM_INT for a download (target ids filled by ``MissionProtocol``)."""
    return mav.MAVLink_mission_item_int_message(
        0, 0, item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
        item.param2, item.param3, item.param4, item.x, item.y, item.z, TYPE_MISSION)


def item_float_message(item: Item) -> Any:
    """MISSION_ITEM (float coordinates) for a download."""
    s = _scale(item.frame)
    here = item.x == _LAND_HERE and item.y == _LAND_HERE
    x = math.nan if here else item.x / s
    y = math.nan if here else item.y / s
    return mav.MAVLink_mission_item_message(
        0, 0, item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
        item.param2, item.param3, item.param4, x, y, item.z, TYPE_MISSION)


@dataclass
class _Upload:
    peer: tuple[int, int]
    count: int
    int_mode: bool = True
    items: list[Item] = field(default_factory=list)
    requested_us: int = 0
    progress_us: int = 0


@dataclass
class MissionProtocol:
    """The stored mission, its progress (``current``, ``reached``, ``state``) and the
    transfers. See the module's rules."""

    sys_id: int = 1
    comp_id: int = 1
    items: tuple[Item, ...] = ()
    current: int = 0
    state: int = int(mav.MISSION_STATE_NO_MISSION)
    version: int = 0
    """Raised whenever the stored mission or its current item changes."""
    upload: _Upload | None = None
    upload_peer_addr: Any = None
    """The link address of the running upload's peer (set by the link; resends go there)."""
    _reached: set[int] = field(default_factory=set)

    # --- the stored mission ---------------------------------------------------------------
    @property
    def count(self) -> int:
        return len(self.items)

    def _replace(self, items: tuple[Item, ...]) -> None:
        self.items = items
        self.current = 0
        self._reached.clear()
        self.state = int(mav.MISSION_STATE_NOT_STARTED if items else mav.MISSION_STATE_NO_MISSION)
        self.version += 1

    def clear(self) -> None:
        self._replace(())

    def set_current(self, seq: int) -> bool:
        """Make item ``seq`` the current one (its reached flag cleared); False when out of
        range (nothing changes)."""
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        self._reached.discard(seq)
        if self.state == int(mav.MISSION_STATE_COMPLETE):
            self.state = int(mav.MISSION_STATE_NOT_STARTED)
        self.version += 1
        return True

    def reached(self, seq: int) -> list[Any]:
        """MISSION_ITEM_REACHED(seq) the first time item ``seq`` is reached in this pass."""
        if seq in self._reached or not 0 <= seq < len(self.items):
            return []
        self._reached.add(seq)
        return [mav.MAVLink_mission_item_reached_message(seq)]

    def advance(self) -> bool:
        """The item after the current one becomes current; False (and the state COMPLETE) at
        the end of the mission."""
        self.version += 1
        if self.current + 1 < len(self.items):
            self.current += 1
            return True
        self.state = int(mav.MISSION_STATE_COMPLETE)
        return False

    def restart_pass(self) -> None:
        """A new pass from the current item: items may be reached again."""
        self._reached.clear()
        self.state = int(mav.MISSION_STATE_ACTIVE)
        self.version += 1

    def current_message(self) -> Any:
        return mav.MAVLink_mission_current_message(self.current, len(self.items), self.state,
                                                   0)

    # --- messages -------------------------------------------------------------------------
    def _ack(self, peer: tuple[int, int], result: int, mission_type: int = TYPE_MISSION) -> Any:
        return mav.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload, seq: int, t_us: int) -> Any:
        up.requested_us = t_us
        cls = (mav.MAVLink_mission_request_int_message if up.int_mode
               else mav.MAVLink_mission_request_message)
        return cls(up.peer[0], up.peer[1], seq, TYPE_MISSION)

    def handle(self, msg: Any, t_us: int) -> list[Any]:
        """One mission message from its sender: the replies to that sender."""
        t = msg.get_type()
        peer = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        mtype = int(getattr(msg, "mission_type", TYPE_MISSION) or 0)
        if mtype != TYPE_MISSION:
            if t == "MISSION_ACK":
                return []
            return [self._ack(peer, int(mav.MAV_MISSION_UNSUPPORTED), mtype)]
        if t == "MISSION_COUNT":
            return self._on_count(peer, int(msg.count), t_us)
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(peer, msg, t_us)
        if t == "MISSION_REQUEST_LIST":
            return [mav.MAVLink_mission_count_message(peer[0], peer[1], len(self.items),
                                                      TYPE_MISSION)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(peer, int(msg.seq), t == "MISSION_REQUEST_INT")
        if t == "MISSION_CLEAR_ALL":
            self.upload = None
            self.clear()
            return [self._ack(peer, ACCEPTED)]
        if t == "MISSION_SET_CURRENT":
            return [self.current_message()] if self.set_current(int(msg.seq)) else []
        if t == "MISSION_ACK":
            if self.upload is not None and self.upload.peer == peer:
                self.upload = None  # the peer cancelled its upload
            return []
        return []

    def _on_count(self, peer: tuple[int, int], count: int, t_us: int) -> list[Any]:
        up = self.upload
        if up is not None and up.peer != peer:
            return [self._ack(peer, int(mav.MAV_MISSION_DENIED))]
        if count > MAX_ITEMS:
            self.upload = None
            return [self._ack(peer, int(mav.MAV_MISSION_NO_SPACE))]
        if count <= 0:
            self.upload = None
            self.clear()
            return [self._ack(peer, ACCEPTED)]
        up = self.upload = _Upload(peer, count, progress_us=t_us)
        return [self._request(up, 0, t_us)]

    def _on_item(self, peer: tuple[int, int], msg: Any, t_us: int) -> list[Any]:
        up = self.upload
        if up is None or up.peer != peer:
            return [self._ack(peer, int(mav.MAV_MISSION_DENIED))] if up is None else []
        up.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        seq = int(msg.seq)
        expected = len(up.items)
        if seq < expected:  # a duplicate (our request crossed its resend): nothing to do
            return []
        if seq > expected:
            return [self._request(up, expected, t_us)]
        item, err = item_from_msg(msg)
        if item is None:
            self.upload = None
            return [self._ack(peer, err)]
        up.items.append(item)
        up.progress_us = t_us
        if len(up.items) < up.count:
            return [self._request(up, len(up.items), t_us)]
        self.upload = None
        self._replace(tuple(up.items))
        return [self._ack(peer, ACCEPTED)]

    def _on_request(self, peer: tuple[int, int], seq: int, int_mode: bool) -> list[Any]:
        if not 0 <= seq < len(self.items):
            return [self._ack(peer, int(mav.MAV_MISSION_INVALID_SEQUENCE))]
        item = self.items[seq]
        m = item_int_message(item) if int_mode else item_float_message(item)
        m.target_system, m.target_component = peer
        return [m]

    def poll(self, t_us: int) -> list[Any]:
        """Resends a running upload needs at ``t_us`` (to ``upload_peer_addr``); an upload
        without progress for ``TIMEOUT_US`` is dropped (the stored mission unchanged)."""
        up = self.upload
        if up is None:
            return []
        if t_us - up.progress_us >= TIMEOUT_US or t_us < up.progress_us:
            self.upload = None
            return []
        if t_us - up.requested_us >= RETRY_US:
            return [self._request(up, len(up.items), t_us)]
        return []
