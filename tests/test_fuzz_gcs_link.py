"""Fuzzing the autopilot's ground-link dispatch (``GcsLink.handle``, the entry point the
socket loop calls with every datagram, ``autopilot.loop.Loop._drain``).

Every message id the link handles, with arbitrary field values (NaN, infinities, float32
extremes, every integer range, arbitrary bytes in char fields; targets and command ids drawn
mostly from those that reach a handler), a few in a row, from a vehicle on the ground, armed,
or flying offboard; and random bytes / CRC-valid frames of those ids with arbitrary payloads.
Properties:

- nothing raises, and no handler fails inside (``GcsLink.errors`` stays 0: a caught exception
  is a defect too);
- a refused input changes no state: a setpoint the queue refused leaves its record and rows
  as they were; a command answered with anything but ACCEPTED leaves the supervisor, the
  parameters, the message intervals and the frame record as they were; a refused PARAM_SET
  leaves every value;
- what is accepted stays in the documented envelope: a queued or active setpoint is finite and
  within EFL_SP_MAX_* (and yaw within YAW_LIMIT_RAD), every parameter within its declared
  range, every interval -1 or positive;
- afterwards the telemetry of the following frames encodes and parses back.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from fuzzing import f32s, field_values, frame_v2, fuzz, ints_of, tried
from hypothesis import event, example, given
from hypothesis import strategies as st
from procs import Gcs
from test_gcs_link import feed

from autopilot.commands import HANDLERS
from autopilot.gcs_link import GcsLink
from autopilot.offboard import (
    _R_P,
    _R_THRUST,
    _R_V,
    _R_YAW,
    _R_YAW_RATE,
    KIND_POSITION,
    YAW_LIMIT_RAD,
    SetpointEnvelope,
)
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.param_wire import INT32, REAL32, encode_param_id, wire_float
from protocols.vehicle import load_vehicle

SRC = (1, ("127.0.0.1", 14550))  # (GCS_LINK, address), as the loop passes it
VEHICLE = load_vehicle("paper")
HANDLED = ["HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED",
           "SET_ATTITUDE_TARGET", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
           "MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL", "SET_MODE"]
CLASSES = {name: mav.mavlink_map[getattr(mav, f"MAVLINK_MSG_ID_{name}")] for name in HANDLED}
PARAM_SPECS = list(AutopilotCore(AutopilotConfig(VEHICLE)).params.specs)
PARAM_NAMES = [s.name for s in PARAM_SPECS]
POS_MASKS = [0b0000_1100_0000, 0b0000_1001_1111_1000, 0b0000_1101_1100_0111, 0, 0xFFFF]


def _targets(name: str) -> dict[str, st.SearchStrategy[Any]]:
    """Fields that decide whether a handler runs: drawn mostly from the values that reach it."""
    o: dict[str, st.SearchStrategy[Any]] = {
        "target_system": st.one_of(st.just(1), st.just(0), ints_of("uint8_t")),
        "target_component": st.one_of(st.just(1), st.just(0), ints_of("uint8_t")),
        "target": st.one_of(st.just(1), ints_of("uint8_t")),
    }
    if name in ("COMMAND_LONG", "COMMAND_INT"):
        o["command"] = st.one_of(st.sampled_from(sorted(HANDLERS)), ints_of("uint16_t"))
        o["frame"] = st.one_of(st.sampled_from([0, 1, 3, 5, 6, 10, 11]), ints_of("uint8_t"))
        o["confirmation"] = st.one_of(st.just(0), ints_of("uint8_t"))
        o["param1"] = st.one_of(st.sampled_from([0.0, 1.0, 21196.0, 29.0, 33.0, 245.0]),
                                f32s())
        o["param2"] = st.one_of(st.sampled_from([0.0, 1.0, 6.0, 4.0, 1e6, -1.0]),
                                f32s())
    if name == "SET_POSITION_TARGET_LOCAL_NED":
        o["coordinate_frame"] = st.one_of(st.just(1), ints_of("uint8_t"))
        o["type_mask"] = st.one_of(st.sampled_from(POS_MASKS), ints_of("uint16_t"))
        o["time_boot_ms"] = st.one_of(st.just(0), st.integers(0, 20_000), ints_of("uint32_t"))
    if name == "SET_ATTITUDE_TARGET":
        o["type_mask"] = st.one_of(st.just(0b0000_0111), ints_of("uint8_t"))
        o["time_boot_ms"] = st.one_of(st.just(0), ints_of("uint32_t"))
        o["thrust"] = st.one_of(st.floats(0.0, 1.0, width=32), f32s())
    if name in ("PARAM_SET", "PARAM_REQUEST_READ"):
        o["param_id"] = st.one_of(st.sampled_from([encode_param_id(n) for n in PARAM_NAMES]),
                                  st.binary(max_size=16))
        o["param_type"] = st.one_of(st.sampled_from([REAL32, INT32]), ints_of("uint8_t"))
        o["param_index"] = st.one_of(st.just(-1), ints_of("int16_t"))
    if name == "SET_MODE":
        o["base_mode"] = st.one_of(st.just(int(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)),
                                   ints_of("uint8_t"))
        o["custom_mode"] = st.one_of(st.sampled_from([6 << 16, 4 << 16 | 6 << 24, 0]),
                                     ints_of("uint32_t"))
    return o


PLAUSIBLE_PARAMS = [0.0, 1.0, 2.0, 4.0, 6.0, 30.0, 33.0, 148.0, 245.0, 100_000.0, -1.0,
                    math.nan]


@st.composite
def messages(draw: st.DrawFn) -> Any:
    """A handled message: every field hostile (any value), plausible (what a ground station
    sends, so that handlers accept and change state) or plausible but for one hostile field."""
    name = draw(st.sampled_from(HANDLED))
    cls = CLASSES[name]
    over = {k: v for k, v in _targets(name).items() if k in cls.fieldnames}
    style = draw(st.sampled_from(["hostile", "plausible", "one hostile"]))
    if style != "hostile":
        small = st.floats(-5.0, 5.0, width=32)
        for fname, ctype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
            if ctype == "float" and fname not in ("param1", "param2", "thrust"):
                n = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))[fname]
                over[fname] = st.lists(small, min_size=n, max_size=n) if n else small
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            for k in ("param1", "param2", "param3", "param4"):
                over[k] = st.sampled_from(PLAUSIBLE_PARAMS)
            over["command"] = st.sampled_from(sorted(HANDLERS))
        if name == "PARAM_SET":
            spec = draw(st.sampled_from(PARAM_SPECS))
            over["param_id"] = st.just(encode_param_id(spec.name))
            over["param_type"] = st.just(spec.param_type)
            v = (draw(st.integers(int(spec.min), int(spec.max))) if spec.param_type == INT32
                 else draw(st.floats(spec.min, spec.max)))
            over["param_value"] = st.just(wire_float(v, spec.param_type))
        if name == "SET_POSITION_TARGET_LOCAL_NED":
            over["coordinate_frame"] = st.just(1)
            over["type_mask"] = st.sampled_from(POS_MASKS[:3])
        if name == "SET_ATTITUDE_TARGET":
            over["type_mask"] = st.just(0b0000_0111)
            over["q"] = st.sampled_from([[1.0, 0.0, 0.0, 0.0], [0.99, 0.1, 0.0, 0.0],
                                         [0.0, 0.0, 0.0, 1.0]])
        for k in ("target_system", "target_component", "target"):
            if k in cls.fieldnames:
                over[k] = st.just(1)
    values = draw(field_values(cls, over))
    if style == "one hostile":
        floats = [i for i, t in enumerate(cls.fieldtypes) if t == "float"]
        if floats:
            i = draw(st.sampled_from(floats))
            bad = draw(f32s())
            values[i] = [bad, *values[i][1:]] if isinstance(values[i], list) else bad
    return cls(*values)


def _make(prelude: str) -> tuple[AutopilotCore, GcsLink, Gcs]:
    core = AutopilotCore(AutopilotConfig(VEHICLE, estimator="truth"))
    link, g = GcsLink(core), Gcs()
    feed(core, link, 3)
    if prelude in ("armed", "offboard"):
        arm = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                               1, 0, 0, 0, 0, 0, 0)
        link.handle(g.enc(arm), SRC)
    if prelude == "offboard":
        sp = mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0b0000_1100_0000, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0)
        link.handle(g.enc(sp), SRC)
        mode = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0,
                                                float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                                6, 0, 0, 0, 0, 0)
        link.handle(g.enc(mode), SRC)
        feed(core, link, 2, t0_us=12_000)
    return core, link, g


def _vehicle(core: AutopilotCore, link: GcsLink) -> dict[str, Any]:
    """Everything a refused command must leave as it was (the frame record by field)."""
    r = core._r
    fields = {f"record.{name}": r[name].tobytes() for name in r.dtype.names or ()}
    return {"state": core.supervisor.state, "armed": core.armed,
            "params": dict(core.params.values), "intervals": dict(link.intervals.intervals_us),
            "sched": link.intervals.sched.tobytes(), **fields}


def _changed(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    return [k for k in a if a[k] != b[k]]


def _queue(core: AutopilotCore) -> tuple[bytes, ...]:
    q = core.queue
    return q.state.tobytes(), q.stamps.tobytes(), q.rows.tobytes()


def _in_envelope(core: AutopilotCore) -> None:
    """Every queued setpoint and the active one are finite and within the envelope."""
    q = core.queue
    env = SetpointEnvelope.from_params(core.params.get)
    s = q.state[0]
    rows = [q.rows[i] for i in range(int(s["head"]), int(s["tail"]))]
    for r in rows:
        assert np.isfinite(r).all(), r
        if int(r[12]) == KIND_POSITION:
            p, v = r[_R_P:_R_P + 3], r[_R_V:_R_V + 3]
            assert math.hypot(p[0], p[1]) <= env.max_horizontal_m * (1 + 1e-9)
            assert -p[2] <= env.max_up_m and p[2] <= env.max_down_m
            assert np.linalg.norm(v) <= env.max_speed_m_s * (1 + 1e-9)
            assert abs(r[_R_YAW]) <= YAW_LIMIT_RAD
            assert abs(r[_R_YAW_RATE]) <= env.max_yaw_rate_rad_s
        else:
            assert 0.0 <= r[_R_THRUST] <= 1.0
    for f in ("act_p", "act_v", "act_yaw", "act_yaw_rate", "act_att", "act_thrust"):
        assert np.isfinite(s[f]).all(), f
    assert 0.0 <= float(s["act_thrust"]) <= 1.0


def _params_in_range(core: AutopilotCore) -> None:
    for spec in core.params.specs:
        v = core.params.values[spec.name]
        assert math.isfinite(v) and (float(np.float32(spec.min)) <= v
                                       <= float(np.float32(spec.max))), (spec.name, v)


def _check_one(core: AutopilotCore, link: GcsLink, g: Gcs, msg: Any) -> None:
    data = g.enc(msg)
    core.facts()  # (refreshes the record's cached facts, as a command's dispatch does: a
    # setpoint accepted just before is fresh now, a change the command did not make)
    before_v, before_q = _vehicle(core, link), _queue(core)
    rejected, accepted = core.queue.rejected, core.queue.accepted
    out = link.handle(data, SRC)
    replies = g.parse(out)
    assert link.errors == 0, (link.last_error, msg.to_dict())
    t = msg.get_type()
    if t in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
        if core.queue.rejected > rejected or core.queue.accepted == accepted:
            assert _queue(core) == before_q  # refused (or not for us): nothing changed
        event(f"{t}: {'accepted' if core.queue.accepted > accepted else 'refused/ignored'}")
        assert core.queue.rejected + core.queue.accepted <= rejected + accepted + 1
    elif t in ("COMMAND_LONG", "COMMAND_INT"):
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        if not acks or acks[0].result != mav.MAV_RESULT_ACCEPTED:
            assert not _changed(before_v, _vehicle(core, link)), (
                _changed(before_v, _vehicle(core, link)), msg)
        event(f"{t}: {'no ACK' if not acks else 'ACK ' + str(acks[0].result)}")
        assert _queue(core) == before_q
    elif t == "PARAM_SET":
        changed = {k for k, v in core.params.values.items() if before_v["params"][k] != v}
        pv = [m for m in replies if m.get_type() == "PARAM_VALUE"]
        event(f"PARAM_SET: {'changed' if changed else 'unchanged'}")
        if not changed and pv:  # refused: the reply carries the value kept
            assert pv[0].param_id in core.params.values
    _params_in_range(core)
    _in_envelope(core)
    assert all(iv == -1 or iv > 0 for iv in link.intervals.intervals_us.values())


def _telemetry_ok(core: AutopilotCore, link: GcsLink, t0_us: int) -> None:
    rx = MavCodec(255, 190)
    out = feed(core, link, 3, t0_us=t0_us)
    for b in out:
        rx.parse(b)
    assert rx.stats.bytes_dropped == 0
    assert link.errors == 0, link.last_error


@fuzz(150)
@given(st.sampled_from(["ground", "armed", "offboard"]), st.lists(messages(), min_size=1,
                                                                      max_size=4))
@example("offboard", [mav.MAVLink_set_position_target_local_ned_message(
    0, 1, 1, 1, 0b0000_1001_1111_1000, 3e38, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)])
@example("armed", [mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_LAND, 0,
                                                    *([math.nan] * 7))])
@example("ground", [mav.MAVLink_command_long_message(  # MESSAGE_INTERVAL cannot carry the id:
    1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 70_000.0, *([0.0] * 6))])  # struct.error
def test_every_handled_message_with_any_values(prelude: str, msgs: list[Any]) -> None:
    tried()
    core, link, g = _make(prelude)
    for msg in msgs:
        _check_one(core, link, g, msg)
    _telemetry_ok(core, link, 100_000)


@st.composite
def raw_frames(draw: st.DrawFn) -> bytes:
    """CRC-valid frames of the handled ids with arbitrary payloads (what pymavlink's decoder
    then makes of them: any float, any bytes in a char field), amid garbage."""
    parts = []
    for _ in range(draw(st.integers(1, 3))):
        cls = CLASSES[draw(st.sampled_from(HANDLED))]
        payload = draw(st.one_of(st.binary(min_size=cls.unpacker.size,
                                           max_size=cls.unpacker.size),
                                 st.binary(max_size=255)))
        parts.append(draw(st.binary(max_size=8)))
        parts.append(frame_v2(cls.id, cls.crc_extra, payload, signed=draw(st.booleans())))
    return b"".join(parts)


@fuzz(120)
@given(st.sampled_from(["ground", "offboard"]), st.one_of(raw_frames(), st.binary(max_size=300)))
@example("ground", b"\xfd")
@example("ground", bytes(2000))
def test_random_bytes_and_frames_with_any_payload(prelude: str, data: bytes) -> None:
    tried()
    core, link, g = _make(prelude)
    before_v, before_q = _vehicle(core, link), _queue(core)
    link.handle(data, SRC)
    assert link.errors == 0, link.last_error
    if link.valid == 0:
        assert not _changed(before_v, _vehicle(core, link)) and _queue(core) == before_q
    _params_in_range(core)
    _in_envelope(core)
    _telemetry_ok(core, link, 100_000)
