"""Ground-station link: datagrams from a GCS in, replies and telemetry out. Pure (no sockets).

``GcsLink.handle(data, src)`` parses one datagram and returns ``[(dest, frame), ...]``:
``dest`` is ``src`` for a reply to the sender, ``None`` for every known peer (broadcast).
``GcsLink.poll()`` returns what is due without input: telemetry streams (sim time), STATUSTEXTs
queued by the core, and the paced rest of a parameter list. The loop does the IO.

Rules:
- Messages for another system (target_system not ours and not 0) or component (not ours and not
  0) are ignored. Garbage bytes, bad CRCs, NaN fields: nothing changes, nothing raises.
  ``valid`` is how many MAVLink messages the latest datagram held (the loop lets only a sender
  of a valid message join its peer table, ``autopilot.peers``).
- An exception inside a handler is caught: counted in ``errors``, its text in ``last_error``,
  and reported in a STATUSTEXT (at most one per ``REPORT_INTERVAL_US`` of the autopilot's
  clock); the datagram's other messages are still handled.
- COMMAND_LONG/COMMAND_INT -> ``autopilot.commands.dispatch`` -> COMMAND_ACK to the sender;
  state-machine actions are applied to the core, ``SendMessage`` effects are answered after
  the ACK (to the sender). A refusal with a reason also sends that reason in a STATUSTEXT
  (rate-limited as above).
- PARAM_REQUEST_LIST -> PARAM_VALUE for every parameter, at most ``PARAM_BURST`` per call of
  ``poll`` (a socket buffer never sees the whole list at once); PARAM_REQUEST_READ -> one
  PARAM_VALUE (unknown: no reply); a refused PARAM_SET -> PARAM_VALUE with the current value
  broadcast at once, and a STATUSTEXT saying why. An accepted PARAM_SET changes the value and
  raises ``params_dirty``; with ``hold_param_replies`` (the loop, which saves the file) its
  PARAM_VALUE is held until ``commit_params``: after a good save the held PARAM_VALUEs go out
  (so an acknowledged value is on disk), after a failed one every unsaved value is set back,
  the old values go out and a STATUSTEXT says why. Without it the reply goes out at once.
- Mission messages (MISSION_COUNT, _ITEM(_INT), _REQUEST(_INT), _REQUEST_LIST, _CLEAR_ALL,
  _SET_CURRENT, _ACK) -> ``autopilot.mission.MissionProtocol`` (the core's ``mission``): its
  replies to the sender, an upload's resends to the upload's peer, the core's
  MISSION_CURRENT / MISSION_ITEM_REACHED broadcast; MISSION_CURRENT at least once a second
  while a mission is stored.
- SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET -> the offboard queue (no reply: MAVLink
  has no ACK for setpoints). The queue's envelope follows the EFL_SP_MAX_* parameters. A
  refused setpoint changes nothing; refusals are counted (``core.queue.rejected``,
  ``core.queue.refusals`` by rule) and reported in a STATUSTEXT with the reason and the count
  (at most one per ``REPORT_INTERVAL_US``, as PX4 rate-limits its messages).
- SET_MODE (deprecated message, MAVProxy/QGC may send it) -> the supervisor.
- VISION_POSITION_ESTIMATE (a motion-capture or VIO bridge; x, y, z NED m about home, yaw
  rad, covariance) -> the EKF (``Ekf.put_vision``), stamped at reception; a non-finite or
  absurd sample is refused, counted (``vision_refused``) and reported in a STATUSTEXT (rate
  limited as above); without the EKF it is counted in ``vision_ignored``.
- Signing (``signing`` set: a ``protocols.signing.Signing`` with the key): every message is
  checked before anything reads it (``Signing.check``: signed with the key, newer than the
  last of its stream, a new stream within the spec's minute and newer than the timestamp
  stored before this start: ``protocols.signing``, rule 6). A refused message is dropped
  unanswered (as the spec and PX4 do), counted by reason (``signing.refused``, and their total
  in SYS_STATUS ``errors_count1``) and reported in a STATUSTEXT ``Signing: N refused (reason)``
  (at most one per ``REPORT_INTERVAL_US``). Only RADIO_STATUS passes unsigned, and it makes
  nobody a peer (``valid`` counts authenticated messages only). Heartbeats and read-only
  requests (PARAM_REQUEST_*, MISSION_REQUEST_LIST, REQUEST_MESSAGE) need a signature too, as
  on PX4 and ArduPilot: a sender without the key gets nothing. Everything this link sends
  (``handle``, ``poll``, ``commit_params``, ``heartbeat``) is signed, one timestamp a frame.
- SETUP_SIGNING (it passed the check, so it is signed with the current key): the new key is
  saved through ``save_key`` (the loop writes the key file atomically) and used from the next
  message on; a save that fails keeps the old key; an all-zero key (disable) is refused. Without
  a key, SETUP_SIGNING is ignored (signing is started with ``--signing-key`` only). Each
  outcome is said in a STATUSTEXT that never holds the key.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np

from autopilot import mode_map
from autopilot.commands import (
    CommandContext,
    CommandResponse,
    SendMessage,
    dispatch,
    dispatch_int,
)
from autopilot.ekf import Ekf
from autopilot.offboard import SetpointEnvelope
from autopilot.params import ParamError
from autopilot.state_machine import Action, Do, GoTo, SetMissionCurrent, StatusText
from autopilot.telemetry import Telemetry, autopilot_intervals
from autopilot.vehicle import AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.mavlink import VISION_COV_INDEX, MavCodec
from protocols.param_wire import ParamValueT, decode_param_id, encode_param_id
from protocols.signing import KEY_BYTES, Signing, is_signed

PARAM_BURST = 8
COMPONENT_ID = 1
REPORT_INTERVAL_US = 1_000_000
"""At most one STATUSTEXT of each kind (setpoint refused, handler error, command refused) per
second of the autopilot's clock."""
SEV_WARNING = int(mav.MAV_SEVERITY_WARNING)
SEV_ERROR = int(mav.MAV_SEVERITY_ERROR)
SEV_INFO = int(mav.MAV_SEVERITY_INFO)
MISSION_CURRENT_INTERVAL_US = 1_000_000
"""MISSION_CURRENT goes out at least this often while a mission is stored (and at once on a
change)."""
MISSION_MESSAGES = frozenset({
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_ACK"})

Addr = Hashable
Out = list[tuple[Addr | None, bytes]]


class GcsLink:
    """MAVLink services of the autopilot for its ground-station links (GCS and API)."""

    def __init__(self, core: AutopilotCore, codec: MavCodec | None = None, *,
                 signing: Signing | None = None,
                 save_key: Callable[[bytes], str] | None = None) -> None:
        """``signing``: check what comes in and sign what goes out (module docstring);
        ``save_key(key)``: store a key set by SETUP_SIGNING, "" when saved, else why not
        (None: the new key lasts until the process ends)."""
        self.core = core
        self.signing = signing
        self.save_key = save_key
        self.key_changes = 0  # keys set by SETUP_SIGNING
        self.sys_id = int(core.params.get("MAV_SYS_ID"))
        self.codec = codec if codec is not None else MavCodec(self.sys_id, COMPONENT_ID)
        self.rx = MavCodec(self.sys_id, COMPONENT_ID)  # parser state separate from the encoder
        self.intervals = autopilot_intervals()
        self.ctx = CommandContext(core.supervisor, self.intervals)
        self.ctx.mission_count = lambda: core.mission.count
        self.ctx.home_alt_m = core.home_alt_m
        self.telemetry = Telemetry(core, self.codec, self.intervals)
        self.params_dirty = False
        self._param_lists: list[tuple[Addr, int]] = []  # (requester, next index)
        self._restarts = core.restarts
        self.errors = 0  # exceptions caught in handlers
        self.last_error = ""
        self.ignored = 0
        self.vision_refused = 0  # VISION_POSITION_ESTIMATEs refused as non-finite or absurd
        self.vision_ignored = 0  # ... received while the estimator is not the EKF
        self.valid = 0  # MAVLink messages in the latest datagram
        self.hold_param_replies = False
        self._held: list[str] = []  # accepted PARAM_SETs not yet saved, in order
        self._unsaved: dict[str, ParamValueT] = {}  # their values before the first of them
        self._reported: dict[str, int] = {}  # report kind -> core time (us) of the last one
        self._envelope_version = -1
        self._mission_current_us = -MISSION_CURRENT_INTERVAL_US  # last MISSION_CURRENT sent
        self.link_clock_s: Callable[[], float] | None = None
        """The clock of the ground stations' side (the loop sets ``time.monotonic``): mission
        transfer retries and timeouts run on it, because a ground station answers in wall
        time while a lockstep simulator's clock may run many times faster. None: the core's
        clock (in-process flights and tests)."""

    # --- input ------------------------------------------------------------------------------
    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sys_id) and tc in (0, COMPONENT_ID)

    def handle(self, data: bytes, src: Addr) -> Out:
        """One datagram from ``src``. Never raises on its content."""
        out: Out = []
        self.valid = 0
        try:
            msgs = self.rx.parse(data)
        except Exception as e:  # noqa: BLE001 - the parser promises not to, but never trust it
            self._handler_error("parser", e)
            return out
        sig = self.signing
        for msg in msgs:
            try:
                if msg.get_type() != "BAD_DATA":
                    if sig is not None:
                        buf = msg.get_msgbuf()
                        why = sig.check(buf, msg.get_msgId())
                        if why:
                            self._signing_refused(why)
                            continue
                        if not is_signed(buf):  # (RADIO_STATUS: let through, not a peer)
                            self._handle_one(msg, src, out)
                            continue
                    self.valid += 1
                self._handle_one(msg, src, out)
            except Exception as e:  # noqa: BLE001 - a bad field must not take the autopilot down
                self._handler_error(str(msg.get_type()), e)
        return out if sig is None else sig.sign_pairs(out)

    def _signing_refused(self, why: str) -> None:
        sig = self.signing
        assert sig is not None
        total = sig.refused_total
        self.telemetry.signing_refusals = total
        self._report("signing", f"Signing: {total} refused ({why})", SEV_WARNING)

    def _setup_signing(self, msg: Any) -> None:
        """SETUP_SIGNING that passed the check (module docstring)."""
        sig = self.signing
        if sig is None:
            self._report("setup_signing", "SETUP_SIGNING ignored: signing is off", SEV_WARNING)
            return
        key = bytes(msg.secret_key)
        if len(key) != KEY_BYTES or not any(key):
            self._report("setup_signing", "SETUP_SIGNING refused: cannot disable signing",
                         SEV_WARNING)
            return
        error = self.save_key(key) if self.save_key is not None else ""
        if error:
            text = f"Signing key not saved, kept old: {error}"
            self.core.status_texts.append(StatusText(text[:50], SEV_ERROR))
            return
        sig.change_key(key)
        sig.raise_timestamp(int(msg.initial_timestamp))
        self.key_changes += 1
        where = "saved" if self.save_key is not None else "until restart"
        self.core.status_texts.append(StatusText(f"Signing key changed ({where})", SEV_INFO))

    def signing_stats(self) -> dict[str, Any] | None:
        """Counters of the signing checks (None with signing off); never the key."""
        sig = self.signing
        if sig is None:
            return None
        return {"refused": dict(sig.refused), "refused_total": sig.refused_total,
                "accepted_signed": sig.accepted, "accepted_unsigned": sig.unsigned_accepted,
                "streams": len(sig.streams), "key_changes": self.key_changes}

    def _handler_error(self, where: str, e: Exception) -> None:
        self.errors += 1
        self.last_error = f"{where}: {type(e).__name__}: {e}"
        self._report("error", f"Link: {where} error ({self.errors})", SEV_ERROR)

    def _report(self, kind: str, text: str, severity: int) -> None:
        """Queue a STATUSTEXT unless one of this kind went out within REPORT_INTERVAL_US."""
        t = max(0, self.core.t_us)
        last = self._reported.get(kind)
        if last is not None and 0 <= t - last < REPORT_INTERVAL_US:  # (a restarted clock: send)
            return
        self._reported[kind] = t
        self.core.status_texts.append(StatusText(text[:50], severity))

    def _vision(self, msg: Any) -> None:
        """A VISION_POSITION_ESTIMATE (a mocap or VIO bridge): handed to the EKF stamped with
        the autopilot's clock at reception (there is no time synchronisation with the sender;
        EKF2_EV_DELAY is the bridge's latency). Refused (non-finite, absurd; counted) with a
        STATUSTEXT; ignored (counted) without the EKF."""
        est = self.core.estimator
        if not isinstance(est, Ekf):
            self.vision_ignored += 1
            return
        cov = list(msg.covariance)
        unknown = len(cov) < 21 or math.isnan(cov[0])
        var = [math.nan if unknown else float(cov[i]) for i in VISION_COV_INDEX]
        if not est.put_vision(max(0, self.core.t_us) * 1e-6, np.array([msg.x, msg.y, msg.z]),
                              float(msg.yaw), np.array(var[0:3]), var[3]):
            self.vision_refused += 1
            self._report("vision", f"Vision: {self.vision_refused} refused (non-finite or "
                         "absurd)", SEV_WARNING)

    def _setpoint_refused(self) -> None:
        q = self.core.queue
        self._report("setpoint", f"SP refused ({q.rejected}): {q.last_refusal}", SEV_WARNING)

    def _refresh_envelope(self) -> None:
        params = self.core.params
        if params.version != self._envelope_version:
            self._envelope_version = params.version
            self.core.queue.envelope = SetpointEnvelope.from_params(params.get)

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
            self._refresh_envelope()
            if not core.queue.submit_local_ned(
                    max(0, core.t_us), self._stamp_ms(msg.time_boot_ms), msg.coordinate_frame,
                    msg.type_mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), msg.yaw,
                    msg.yaw_rate, (msg.afx, msg.afy, msg.afz)):
                self._setpoint_refused()
        elif t == "MANUAL_CONTROL":
            if msg.target in (0, self.sys_id) and not core.manual_control(msg.x, msg.y, msg.z,
                                                                          msg.r):
                self._report("manual", f"MANUAL_CONTROL refused ({core.manual_refused}): "
                             "axis out of range", SEV_WARNING)
        elif t == "SET_ATTITUDE_TARGET":
            self._refresh_envelope()
            if not core.queue.submit_attitude(max(0, core.t_us),
                                              self._stamp_ms(msg.time_boot_ms), msg.type_mask,
                                              tuple(msg.q), msg.thrust):
                self._setpoint_refused()
        elif t == "PARAM_REQUEST_LIST":
            self._param_lists = [(a, i) for a, i in self._param_lists if a != src]
            self._param_lists.append((src, 0))
        elif t == "PARAM_REQUEST_READ":
            pv = core.params.request_read(msg.param_id, msg.param_index)
            if pv is not None:
                out.append((src, self._param_value(pv)))
        elif t == "PARAM_SET":
            name = decode_param_id(msg.param_id)
            old = core.params.values.get(name)
            res = core.handle_param_set(msg.param_id, msg.param_value, msg.param_type)
            if res.accepted:
                self.params_dirty = True
                if self.hold_param_replies and old is not None:
                    self._unsaved.setdefault(name, old)
                    self._held.append(name)
                    return
            elif res.error:
                core.status_texts.append(StatusText(f"Param: {res.error}"[:50], SEV_WARNING))
            if res.reply is not None:
                out.append((None, self._param_value(res.reply)))
        elif t in MISSION_MESSAGES:
            self._mission_message(msg, src, out)
        elif t == "SETUP_SIGNING":
            self._setup_signing(msg)
        elif t == "VISION_POSITION_ESTIMATE":
            self._vision(msg)
        elif t == "SET_MODE":
            mode = mode_map.decode_set_mode_message(msg.base_mode, msg.custom_mode)
            if mode is not None:
                outcome = core.supervisor.set_mode(mode, core.t_s, core.facts())
                core.apply_actions(outcome.actions)

    def commit_params(self, save_error: str = "") -> Out:
        """The held PARAM_SET replies, once the loop saved the parameters (``save_error``: why
        the save failed, "" when it did not): the saved values; or, after a failure, every
        unsaved value set back, the old values and a STATUSTEXT."""
        self.params_dirty = False
        held, unsaved = self._held, self._unsaved
        self._held, self._unsaved = [], {}
        params = self.core.params
        out: Out = []
        if save_error:
            for name, old in unsaved.items():
                try:
                    params.set(name, old)
                except ParamError as e:  # (the old value was valid: not expected)
                    self._handler_error("param revert", e)
            text = f"Params not saved, kept old: {save_error}"
            self.core.status_texts.append(StatusText(text[:50], SEV_ERROR))
        for name in held:
            out.append((None, self._param_value(params.value_message(name))))
        return out if self.signing is None else self.signing.sign_pairs(out)

    @property
    def params_unsaved(self) -> bool:
        """Accepted PARAM_SETs wait for ``commit_params``."""
        return bool(self._held)

    # --- missions (``autopilot.mission``) ---------------------------------------------------
    def _mission_message(self, msg: Any, src: Addr, out: Out) -> None:
        """A mission-protocol message: its replies to the sender; a refused
        MISSION_SET_CURRENT says why in a STATUSTEXT; the upload's peer address noted for the
        resends ``_mission_poll`` makes."""
        mp = self.core.mission
        self.core.mission_active = True
        version = mp.version
        replies = mp.handle(msg, self._link_us())
        if mp.upload is not None:
            mp.upload_peer_addr = src
        if msg.get_type() == "MISSION_SET_CURRENT" and not replies:
            self._report("mission", f"Mission: no item {msg.seq}", SEV_WARNING)
        for m in replies:
            out.append((src, self.codec.encode(m)))
        if mp.version != version:
            self.core.mission_changed()

    def _mission_poll(self) -> Out:
        """An upload's resends (to its peer), the MISSION_CURRENT / MISSION_ITEM_REACHED the
        core queued (broadcast), MISSION_CURRENT at ``MISSION_CURRENT_INTERVAL_US`` while a
        mission is stored."""
        core = self.core
        mp = core.mission
        out: Out = []
        for m in mp.poll(self._link_us()):
            out.append((mp.upload_peer_addr, self.codec.encode(m)))
        t = max(0, core.t_us)
        sent_current = False
        for m in core.drain_mission_out():
            sent_current |= m.get_type() == "MISSION_CURRENT"
            out.append((None, self.codec.encode(m)))
        if mp.count and (sent_current or not 0 <= t - self._mission_current_us
                         < MISSION_CURRENT_INTERVAL_US):
            if not sent_current:
                out.append((None, self.codec.encode(mp.current_message())))
            self._mission_current_us = t
        return out

    def _link_us(self) -> int:
        clock = self.link_clock_s
        return max(0, self.core.t_us) if clock is None else round(clock() * 1e6)

    @property
    def mission_transfer_pending(self) -> bool:
        """An upload is running: ``poll`` must be called for its resends even without
        frames."""
        return self.core.mission.upload is not None

    def _mission_due(self) -> bool:
        core = self.core
        mp = core.mission
        return bool(core.mission_out or mp.upload is not None or (
            mp.count and not 0 <= core.t_us - self._mission_current_us
            < MISSION_CURRENT_INTERVAL_US))

    def _mission_quiet_us(self) -> float:
        """The core time (us) before which the mission has nothing to send."""
        core = self.core
        mp = core.mission
        if core.mission_out or mp.upload is not None:
            return -math.inf
        if mp.count:
            return self._mission_current_us + MISSION_CURRENT_INTERVAL_US - 0.5
        return math.inf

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
        if resp.reason:
            self._report(f"command {msg.command}", f"Cmd {msg.command}: {resp.reason}",
                         SEV_WARNING)
        actions: list[Action] = []
        for e in resp.effects:
            if isinstance(e, SendMessage):
                b = self.telemetry.message(e.msg_id, e.args)
                if b is not None:
                    out.append((src, b))
            elif isinstance(e, Do | StatusText | GoTo | SetMissionCurrent):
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
        if core.mission_active:
            return min(self.intervals.earliest_us - 0.5, self._mission_quiet_us())
        return self.intervals.earliest_us - 0.5

    def poll(self) -> Out:
        """Telemetry due at the core's time, queued STATUSTEXTs, paced parameter lists."""
        if self.signing is None:
            return self._poll()
        out = self._poll()
        return self.signing.sign_pairs(out) if out else out

    def _poll(self) -> Out:
        core = self.core
        if (not core.status_texts and not self._param_lists and core.restarts == self._restarts
                and not (core.mission_active and self._mission_due())):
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
        if core.mission_active:
            out.extend(self._mission_poll())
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
        hb = self.telemetry.heartbeat()
        return hb if self.signing is None else self.signing.sign(hb)


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)
