"""Parameter protocol core: registry, set refusals, wire encoding, atomic persistence."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.params import ParamError, ParamSpec, ParamStore, default_specs
from protocols.param_wire import (
    INT32,
    REAL32,
    SNAN_INT32_RANGES,
    ParamWireError,
    decode_param_id,
    encode_param_id,
    f32,
    value_from_wire,
    wire_bytes,
    wire_float,
)
from protocols.vehicle import load_vehicle


def test_registry_names_and_listing() -> None:
    ps = ParamStore()
    names = [s.name for s in ps.specs]
    for required in (
        "EFL_LAMBDA_V",
        "EFL_LAMBDA_P",
        "EFL_LAM",
        "EFL_KV",
        "EFL_GAMMA_P",
        "EFL_GAMMA_Q",
        "EFL_GAMMA_R",
        "EFL_ADAPTIVE",
        "EFL_MOM_BOUND",
        "MDL_MASS",
        "MDL_IXX",
        "MDL_IYY",
        "MDL_IZZ",
        "MDL_ARM",
        "COM_SENS_TO",
        "COM_OF_LOSS_T",
        "COM_OBL_HOLD_T",
        "MAV_SYS_ID",
    ):
        assert required in names
    msgs = ps.list_values()
    assert [m.param_index for m in msgs] == list(range(ps.count))
    assert {m.param_count for m in msgs} == {ps.count}
    assert ps.value_message("EFL_LAMBDA_P").value == 64.0
    assert ps.request_read("", 0).param_id == names[0]  # type: ignore[union-attr]
    assert ps.request_read("MDL_MASS", -1).value == 2.0  # type: ignore[union-attr]
    assert ps.request_read("NOPE", -1) is None and ps.request_read("", 999) is None


def test_model_defaults_from_preset() -> None:
    x500 = load_vehicle("x500")
    ps = ParamStore(default_specs(x500))
    assert ps.get("MDL_IZZ") == f32(x500.inertia[2]) and ps.get("MDL_ARM") == f32(0.2475)


def test_set_accepted_bumps_version_and_calls_back() -> None:
    ps = ParamStore()
    seen: list[tuple[str, float | int]] = []
    ps.on_change(lambda n, v: seen.append((n, v)))
    out = ps.handle_param_set(encode_param_id("EFL_KV"), 10.0, REAL32)
    assert out.accepted and out.reply is not None and out.reply.value == 10.0
    assert ps.version == 1 and seen == [("EFL_KV", 10.0)]
    assert ps.handle_param_set("EFL_KV", 10.0, REAL32).accepted and ps.version == 1  # same


@pytest.mark.parametrize(
    ("name", "value", "ptype"),
    [
        ("EFL_KV", math.nan, REAL32),
        ("EFL_KV", math.inf, REAL32),
        ("EFL_KV", -1.0, REAL32),  # below min
        ("EFL_KV", 1e6, REAL32),  # above max
        ("EFL_KV", 3.0, INT32),  # wrong type
        ("EFL_ADAPTIVE", wire_float(2, INT32), INT32),  # out of range 0..1
        ("EFL_ADAPTIVE", 1.0, REAL32),  # C-cast float to an INT32 param: wrong type
        ("MAV_SYS_ID", wire_float(7, INT32), INT32),  # read-only
    ],
)
def test_refused_set_changes_nothing_and_replies_current(
    name: str, value: float, ptype: int
) -> None:
    ps = ParamStore()
    before, version = ps.to_dict(), ps.version
    out = ps.handle_param_set(name, value, ptype)
    assert not out.accepted and out.error
    assert out.reply is not None and out.reply.value == before[name]
    assert ps.to_dict() == before and ps.version == version


def test_unknown_name_refused_without_reply() -> None:
    ps = ParamStore()
    before = ps.to_dict()
    out = ps.handle_param_set("NO_SUCH_PARAM", 1.0, REAL32)
    assert not out.accepted and out.reply is None and "unknown" in out.error
    assert ps.to_dict() == before


def test_param_id_bytes() -> None:
    assert encode_param_id("EFL_KV") == b"EFL_KV" + b"\0" * 10
    sixteen = "ABCDEFGHIJKLMNOP"
    assert encode_param_id(sixteen) == sixteen.encode()  # no NUL at 16 chars
    assert decode_param_id(sixteen.encode()) == sixteen
    assert decode_param_id(b"EFL_KV\0garbage\0\0") == "EFL_KV"
    with pytest.raises(ParamWireError):
        encode_param_id("X" * 17)
    with pytest.raises(ParamError):
        ParamSpec("lower_case", REAL32, 0.0, 0.0, 1.0, "", "")


def test_bytewise_int32_encoding() -> None:
    # PX4 bytewise: the int's bytes go in the float field unchanged (1 is a denormal, not 1.0).
    assert wire_bytes(1, INT32) == b"\x01\0\0\0"
    assert wire_float(1, INT32) == struct.unpack("<f", b"\x01\0\0\0")[0] != 1.0
    assert wire_bytes(1.5, REAL32) == struct.pack("<f", 1.5)
    for v in (0, 1, 7, 250, -1, 2**31 - 1, -(2**31), 123456789):
        assert value_from_wire(wire_float(v, INT32), INT32) == v
        assert value_from_wire(wire_bytes(v, INT32), INT32) == v
    assert value_from_wire(wire_float(0.1, REAL32), REAL32) == f32(0.1)


def test_int32_set_through_pymavlink_wire() -> None:
    """A PARAM_SET packed and parsed by pymavlink keeps the bytewise int intact."""
    ps = ParamStore()
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    buf = m.param_set_encode(1, 1, b"EFL_ADAPTIVE", wire_float(0, INT32), INT32).pack(m)
    msg = mav.MAVLink(None).parse_char(buf)
    out = ps.handle_param_set(msg.param_id, msg.param_value, msg.param_type)
    assert out.accepted and ps.get("EFL_ADAPTIVE") == 0
    reply = out.reply
    assert reply is not None
    back = m.param_value_encode(
        reply.param_id_bytes,
        reply.param_value,
        reply.param_type,
        reply.param_count,
        reply.param_index,
    ).pack(m)
    rx = mav.MAVLink(None).parse_char(back)
    assert rx.param_id == "EFL_ADAPTIVE" and value_from_wire(rx.param_value, INT32) == 0


def test_int32_ranges_avoid_signalling_nans() -> None:
    for s in default_specs():
        if s.param_type == INT32:
            assert all(s.max < lo or s.min > hi for lo, hi in SNAN_INT32_RANGES)
    with pytest.raises(ParamError):
        ParamSpec("BAD_RANGE", INT32, 0, -10_000_000, 0, "", "")


def test_save_load_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    a = ParamStore()
    a.set("EFL_KV", 12.5)
    a.set("EFL_ADAPTIVE", 0)
    a.save(path)
    b = ParamStore()
    rep = b.load(path)
    assert b.to_dict() == a.to_dict() and not rep.rejected and not rep.unknown
    assert list(tmp_path.iterdir()) == [path]  # no temp files left


def test_load_ignores_unknown_and_rejects_out_of_range(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    doc = {
        "format": "eulerfl-params",
        "version": 1,
        "params": {
            "EFL_KV": 9.0,
            "OLD_NAME": 1.0,
            "MDL_MASS": -3.0,
            "EFL_ADAPTIVE": 0.5,
            "MAV_SYS_ID": 9,
        },
    }
    path.write_text(json.dumps(doc))
    ps = ParamStore()
    rep = ps.load(path)
    assert rep.applied == ("EFL_KV",) and rep.unknown == ("OLD_NAME",)
    assert len(rep.rejected) == 3
    assert any("MDL_MASS" in r and "outside" in r for r in rep.rejected)
    assert ps.get("EFL_KV") == 9.0 and ps.get("MDL_MASS") == 2.0 and ps.get("MAV_SYS_ID") == 1
    path.write_text("{not json")
    with pytest.raises(ParamError):
        ps.load(path)


def test_crash_between_temp_write_and_replace_keeps_old_file(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    ps = ParamStore()
    ps.save(path)
    old = path.read_bytes()
    ps.set("EFL_KV", 20.0)

    def crash() -> None:
        raise KeyboardInterrupt("power lost")

    with pytest.raises(KeyboardInterrupt):
        ps.save(path, _before_replace=crash)
    assert path.read_bytes() == old
    assert list(tmp_path.iterdir()) == [path]
    fresh = ParamStore()
    fresh.load(path)
    assert fresh.get("EFL_KV") == 8.0


def test_a_real32_bound_itself_is_accepted() -> None:
    """EKF_GPS_P_NOISE's declared minimum 0.01 is a float32 0.00999999977 once stored: the
    bound is compared as stored, so the minimum itself is accepted and below it refused."""
    spec = next(s for s in default_specs() if s.name == "EKF_GPS_P_NOISE")
    assert spec.check(spec.min) == pytest.approx(0.01)
    with pytest.raises(ParamError):
        spec.check(0.0099)


@pytest.mark.parametrize("wire", [-0.0, wire_float(-2**31, INT32), wire_float(2, INT32),
                                  wire_float(-1, INT32)])
def test_an_out_of_range_xy_loop_is_refused_before_the_gains_are_built(wire: float) -> None:
    """EFL_XY_LOOP indexes the x/y loop's names: an INT32 value outside 0..1 on the wire
    (-0.0 is the bit pattern of -2^31, which a fuzzer sent) is refused with the parameter's
    range, the value unchanged, not an IndexError from building the gains."""
    from autopilot.tuning import check_param_set
    vehicle = load_vehicle("paper")
    params = ParamStore(default_specs(vehicle))
    before = params.values["EFL_XY_LOOP"]
    out = check_param_set(params, vehicle, "EFL_XY_LOOP", wire, INT32)
    assert out is not None and not out.accepted
    assert params.values["EFL_XY_LOOP"] == before
