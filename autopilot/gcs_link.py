"""Ground-station link: datagrams from a GCS in, replies and telemetry out. Pure (no sockets).

``GcsLink.handle(data, src)`` parses one datagram and returns ``[(dest, frame), ...]``:
``dest`` is ``src`` for a reply to the sender, ``None`` for every known peer (broadcast).
``GcsLink.poll()`` returns what is due without input: telemetry streams (sim time), STATUSTEXTs
queued by the core, and the paced rest of a parameter list. The loop does the IO.

Rules:
- Messages for another system (target_system not ours and not 0) or component (not ours and not
  0) are ignored. Garbage bytes, bad CRCs, NaN fields: nothing changes, nothing raises.
- COMMAND_LONG/COMMAND_INT -> ``autopilot.commands.dispatch`` -> COMMAND_ACK to the sender;
  state-machine actions are applied to the core, ``SendMessage`` effects are answered after
  the ACK (to the sender).
- PARAM_REQUEST_LIST -> PARAM_VALUE for every parameter, at most ``PARAM_BURST`` per call of
  ``poll`` (a socket buffer never sees the whole list at once); PARAM_REQUEST_READ -> one
  PARAM_VALUE (unknown: no reply); PARAM_SET -> PARAM_VALUE with the current value (accepted
  or not) broadcast; an accepted set raises ``params_dirty`` so the loop saves the file.
- MISSION_REQUEST_LIST -> MISSION_COUNT 0; MISSION_COUNT (an upload) -> MISSION_ACK
  MAV_MISSION_UNSUPPORTED; MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED.
- SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET -> the offboard queue (no reply).
- SET_MODE (deprecated message, MAVProxy/QGC may send it) -> the supervisor.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from typing import Any

from autopilot import mode_map
from autopilot.commands import (
    CommandContext,
    CommandResponse,
    SendMessage,
    dispatch,
    dispatch_int,
)
from autopilot.state_machine import Action, Do, StatusText
from autopilot.telemetry import Telemetry, autopilot_intervals
from autopilot.vehicle import AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.param_wire import encode_param_id

PARAM_BURST = 8
COMPONENT_ID = 1

Addr = Hashable
Out = list[tuple[Addr | None, bytes]]


class GcsLink:
    """MAVLink services of the autopilot for its ground-station links (GCS and API)."""

    def __init__(self, core: AutopilotCore, codec: MavCodec | None = None) -> None:
        self.core = core
        self.sys_id = int(core.params.get("MAV_SYS_ID"))
        self.codec = codec if codec is not None else MavCodec(self.sys_id, COMPONENT_ID)
        self.rx = MavCodec(self.sys_id, COMPONENT_ID)  # parser state separate from the encoder
        self.intervals = autopilot_intervals()
        self.ctx = CommandContext(core.supervisor, self.intervals)
        self.telemetry = Telemetry(core, self.codec, self.intervals)
        self.params_dirty = False
        self._param_lists: list[tuple[Addr, int]] = []  # (requester, next index)
        self._restarts = core.restarts
        self.errors = 0
        self.ignored = 0

    # --- input ------------------------------------------------------------------------------
    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sys_id) and tc in (0, COMPONENT_ID)

    def handle(self, data: bytes, src: Addr) -> Out:
        """One datagram from ``src``. Never raises on its content."""
        out: Out = []
        try:
            msgs = self.rx.parse(data)
        except Exception:  # noqa: BLE001 - the parser promises not to, but never trust input
            self.errors += 1
            return out
        for msg in msgs:
            try:
                self._handle_one(msg, src, out)
            except Exception:  # noqa: BLE001 - a bad field must not take the autopilot down
                self.errors += 1
        return out

    def _handle_one(self, msg: Any, src: Addr, out: Out) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" or t == "BAD_DATA":
            return
        if not self._for_us(msg):
            self.ignored += 1
            return
        core = self.core
        if t == "COMMAND_LONG":
            self._refresh_ctx()
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                      msg.param7)
            resp = dispatch(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent(),
                            msg.confirmation, self.ctx)
            self._respond(msg, resp, src, out)
        elif t == "COMMAND_INT":
            self._refresh_ctx()
            resp = dispatch_int(msg.command, msg.frame, (msg.param1, msg.param2, msg.param3,
                                msg.param4), msg.x, msg.y, msg.z, msg.get_srcSystem(),
                                msg.get_srcComponent(), self.ctx)
            self._respond(msg, resp, src, out)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            core.queue.submit_local_ned(
                max(0, core.t_us), self._stamp_ms(msg.time_boot_ms), msg.coordinate_frame,
                msg.type_mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), msg.yaw,
                msg.yaw_rate)
        elif t == "SET_ATTITUDE_TARGET":
            core.queue.submit_attitude(max(0, core.t_us), self._stamp_ms(msg.time_boot_ms),
                                       msg.type_mask, tuple(msg.q), msg.thrust)
        elif t == "PARAM_REQUEST_LIST":
            self._param_lists = [(a, i) for a, i in self._param_lists if a != src]
            self._param_lists.append((src, 0))
        elif t == "PARAM_REQUEST_READ":
            pv = core.params.request_read(msg.param_id, msg.param_index)
            if pv is not None:
                out.append((src, self._param_value(pv)))
        elif t == "PARAM_SET":
            res = core.handle_param_set(msg.param_id, msg.param_value, msg.param_type)
            if res.accepted:
                self.params_dirty = True
            elif res.error:
                core.status_texts.append(StatusText(f"Param: {res.error}"[:50], 4))
            if res.reply is not None:
                out.append((None, self._param_value(res.reply)))
        elif t == "MISSION_REQUEST_LIST":
            out.append((src, self.codec.encode(mav.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))))
        elif t == "MISSION_COUNT":
            out.append((src, self._mission_ack(msg, mav.MAV_MISSION_UNSUPPORTED)))
        elif t == "MISSION_CLEAR_ALL":
            out.append((src, self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)))
        elif t == "SET_MODE":
            mode = mode_map.decode_set_mode_message(msg.base_mode, msg.custom_mode)
            if mode is not None:
                outcome = core.supervisor.set_mode(mode, core.t_s, core.facts())
                core.apply_actions(outcome.actions)

    def _mission_ack(self, msg: Any, result: int) -> bytes:
        return self.codec.encode(mav.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result,
            getattr(msg, "mission_type", 0)))

    def _stamp_ms(self, time_boot_ms: int) -> int:
        """A setpoint's schedule stamp: its ``time_boot_ms`` with EFL_SP_STAMPED (it waits for
        that time of the autopilot's clock), 0 (now) without: PX4 takes ``time_boot_ms`` as the
        sender's own timestamp, and MAVSDK sends its uptime there, which may run ahead of a
        simulator's clock."""
        return time_boot_ms if self.core.params.get("EFL_SP_STAMPED") else 0

    def _refresh_ctx(self) -> None:
        self.ctx.t_s = self.core.t_s
        self.ctx.facts = self.core.facts()

    def _respond(self, msg: Any, resp: CommandResponse, src: Addr, out: Out) -> None:
        out.append((src, self.codec.encode(mav.MAVLink_command_ack_message(
            msg.command, resp.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))))
        actions: list[Action] = []
        for e in resp.effects:
            if isinstance(e, SendMessage):
                b = self.telemetry.message(e.msg_id, e.args)
                if b is not None:
                    out.append((src, b))
            elif isinstance(e, Do | StatusText):
                actions.append(e)
        if actions:
            self.core.apply_actions(actions)

    def _param_value(self, pv: Any) -> bytes:
        return self.codec.encode(mav.MAVLink_param_value_message(
            encode_param_id(pv.param_id), pv.param_value, pv.param_type, pv.param_count,
            pv.param_index))

    # --- output -----------------------------------------------------------------------------
    def quiet_until_us(self) -> float:
        """The core time (us) before which ``poll`` has nothing to send, as things stand (no
        STATUSTEXT queued, no parameter list going, the schedule as it is): the next telemetry
        due (-inf: something is pending now)."""
        core = self.core
        if core.status_texts or self._param_lists or core.restarts != self._restarts:
            return -math.inf
        return self.intervals.earliest_us - 0.5

    def poll(self) -> Out:
        """Telemetry due at the core's time, queued STATUSTEXTs, paced parameter lists."""
        core = self.core
        if not core.status_texts and not self._param_lists and core.restarts == self._restarts:
            # Most frames: nothing due (``t_s * 1e6 < earliest - 0.5`` implies
            # ``_t_us(t_s) < earliest``, what ``due`` checks; at equality ``due`` decides), or
            # only telemetry: its list is the output.
            if core.t_s * 1e6 < self.intervals.earliest_us - 0.5 or core.t_us < 0:
                return []
            return self.telemetry.due_pairs(None)
        out: Out = []
        if core.restarts != self._restarts:
            self._restarts = core.restarts
            self.telemetry.restart_schedule()
        if core.status_texts:
            for st in core.drain_status_texts():
                out.append((None, self.telemetry.statustext(st)))
        if core.t_us >= 0:
            out += self.telemetry.due_pairs(None)
        if self._param_lists:
            out.extend(self._pace_params())
        return out

    def _pace_params(self) -> Out:
        out: Out = []
        params = self.core.params
        budget = PARAM_BURST
        keep: list[tuple[Addr, int]] = []
        for addr, i in self._param_lists:
            while budget > 0 and i < params.count:
                out.append((addr, self._param_value(params.value_message(i))))
                i += 1
                budget -= 1
            if i < params.count:
                keep.append((addr, i))
        self._param_lists = keep
        return out

    @property
    def param_list_pending(self) -> bool:
        return bool(self._param_lists)

    def heartbeat(self) -> bytes:
        return self.telemetry.heartbeat()


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)
