"""Wire ring: our codec against pymavlink's own encoder/decoder, SI round trips, garbage."""

from __future__ import annotations

import importlib.util
import math
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import dialect as dialect_pkg
from protocols import mavlink as mv
from protocols import units as u
from protocols.dialect import eulerfl as d

FAST = settings(max_examples=40, deadline=None)
f32 = st.floats(-1.0e3, 1.0e3, allow_nan=False, width=32)
vec3 = st.tuples(f32, f32, f32)
time_us = st.integers(0, 2**63)


def ref_mav(sysid: int = 1, compid: int = 1, seq: int = 0) -> d.MAVLink:
    mav = d.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    mav.seq = seq
    return mav


def ref_parse(frame: bytes) -> list:
    return ref_mav().parse_buffer(frame) or []


# --- dialect: committed module == regenerated module; id free; CRC extras ----------------------


def _load(path: Path):
    spec = importlib.util.spec_from_file_location("eulerfl_regenerated", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory) -> Path:
    return dialect_pkg.generate(tmp_path_factory.mktemp("dialect") / "eulerfl.py")


def test_regenerated_dialect_has_same_messages_and_crc_extras(regenerated):
    new = _load(regenerated)
    key = {i: (c.msgname, c.crc_extra, c.unpacker.format) for i, c in d.mavlink_map.items()}
    assert key == {
        i: (c.msgname, c.crc_extra, c.unpacker.format) for i, c in new.mavlink_map.items()
    }


@pytest.mark.skipif(
    version("pymavlink") != dialect_pkg.GENERATED_WITH_PYMAVLINK,
    reason="byte-for-byte only with the pymavlink that generated the committed module",
)
def test_regenerated_dialect_is_byte_identical(regenerated):
    assert regenerated.read_bytes() == dialect_pkg.GENERATED_PATH.read_bytes()


def test_wind_moment_estimate_id_is_free_in_pymavlinks_dialects():
    from pymavlink.dialects.v20 import all as all_dialects

    assert dialect_pkg.WIND_MOMENT_ESTIMATE_ID == mv.MSG_ID_WIND_MOMENT_ESTIMATE == 42500
    assert 42500 not in all_dialects.mavlink_map
    assert d.mavlink_map[42500].msgname == "WIND_MOMENT_ESTIMATE"


def test_common_crc_extras_and_constants():
    # CRC_EXTRA of the hot messages as published for common.xml
    extras = {0: 50, 93: 47, 107: 108, 113: 124, 115: 4}
    assert {i: d.mavlink_map[i].crc_extra for i in extras} == extras
    assert mv.MAV_MODE_FLAG_SAFETY_ARMED == 128
    assert mv.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP == 1
    assert mv.HIL_SENSOR_UPDATED_ACCEL == d.HIL_SENSOR_UPDATED_XACC | d.HIL_SENSOR_UPDATED_YACC | 4
    assert mv.HIL_SENSOR_UPDATED_GYRO == 8 | 16 | 32
    assert mv.HIL_SENSOR_UPDATED_MAG == d.HIL_SENSOR_UPDATED_XMAG | 128 | 256
    baro = d.HIL_SENSOR_UPDATED_ABS_PRESSURE | d.HIL_SENSOR_UPDATED_PRESSURE_ALT
    assert baro | d.HIL_SENSOR_UPDATED_TEMPERATURE == mv.HIL_SENSOR_UPDATED_BARO


# --- encoder: byte for byte against pymavlink ---------------------------------------------------


@FAST
@given(time_us, vec3, vec3, vec3, st.floats(1e4, 1.1e5), f32, f32, st.integers(0, 2**32 - 1),
       st.integers(0, 255))  # fmt: skip
def test_hil_sensor_bytes_equal_pymavlink(t, acc, gyr, mag, p_pa, alt, temp, fields, seq):
    ours = mv.MavCodec(1, 200)
    ours.mav.seq = seq
    frame = ours.hil_sensor(t, acc, gyr, mag, p_pa, alt, temp, fields, diff_pressure_pa=12.0)
    ref = ref_mav(1, 200, seq).hil_sensor_encode(
        t, *acc, *gyr, *mag, u.pa_to_hpa(p_pa), u.pa_to_hpa(12.0), alt, temp, fields
    )
    assert frame == ref.pack(ref_mav(1, 200, seq))
    assert ours.mav.seq == (seq + 1) % 256


in_range3 = st.tuples(*[st.floats(-300.0, 300.0)] * 3)  # inside int16 cm/s and mG


@FAST
@given(time_us, st.tuples(f32, f32, f32, f32), vec3, vec3, in_range3, in_range3)
def test_hil_state_quaternion_bytes_equal_pymavlink(t, q, w, p, v, a):
    frame = mv.MavCodec(1, 200).hil_state_quaternion(t, q, w, p, v, a)
    lat, lon, alt = u.ned_to_wire(*p)
    cm = [u.m_s_to_cm_s(x) for x in v]
    mg = [u.m_s2_to_mg(x) for x in a]
    ref = ref_mav(1, 200).hil_state_quaternion_encode(t, list(q), *w, lat, lon, alt, *cm, 0, 0, *mg)
    assert frame == ref.pack(ref_mav(1, 200))


@FAST
@given(
    time_us, st.lists(f32, min_size=16, max_size=16), st.integers(0, 255), st.integers(0, 2**64 - 1)
)
def test_hil_actuator_controls_bytes_equal_pymavlink(t, controls, mode, flags):
    frame = mv.MavCodec(1, 1).hil_actuator_controls(t, np.array(controls), mode, flags)
    ref = ref_mav().hil_actuator_controls_encode(t, controls, mode, flags)
    assert frame == ref.pack(ref_mav())


@FAST
@given(time_us, vec3, in_range3, st.one_of(st.none(), st.floats(-7.0, 7.0)))
def test_hil_gps_bytes_equal_pymavlink(t, p, v, yaw):
    frame = mv.MavCodec(1, 200).hil_gps(t, p, v, yaw_rad=yaw, gps_id=1)
    lat, lon, alt = u.ned_to_wire(*p)
    vn, ve, vd = (u.m_s_to_cm_s(x) for x in v)
    vel = u.m_s_to_cm_s(math.hypot(v[0], v[1]))
    cog = u.rad_to_cdeg(math.atan2(v[1], v[0])) % 36000
    yaw_cd = 0 if yaw is None else (u.rad_to_cdeg(yaw) % 36000 or 36000)
    ref = ref_mav(1, 200).hil_gps_encode(
        t, 3, lat, lon, alt, 100, 100, vel, vn, ve, vd, cog, 10, 1, yaw_cd
    )
    assert frame == ref.pack(ref_mav(1, 200))


@pytest.mark.parametrize("fix, sats, eph, epv", [(3, 12, 127, 212), (3, 0, 1, 2),
                                                 (0, 0, 65535, 65535), (1, 2, 65535, 65535)])
def test_hil_gps_fix_satellites_and_accuracy_round_trip(fix: int, sats: int, eph: int,
                                                        epv: int) -> None:
    """The fields the receiver model sets reach pymavlink's decoder as given; without a fix
    the position and velocity fields are 0 (the NaN given is not read)."""
    p, v = ([10.0, -20.0, -30.0], [1.0, 2.0, 3.0]) if fix >= 2 else ([math.nan] * 3,) * 2
    frame = mv.MavCodec(1, 25).hil_gps(7, p, v, fix_type=fix, satellites_visible=sats,
                                       eph_cm=eph, epv_cm=epv)
    m = ref_mav().decode(bytearray(frame))
    assert (m.fix_type, m.satellites_visible, m.eph, m.epv) == (fix, sats, eph, epv)
    if fix >= 2:
        assert (m.vn, m.ve, m.vd) == (100, 200, 300) and m.lat != 0
    else:
        assert (m.lat, m.lon, m.alt, m.vel, m.vn, m.ve, m.vd, m.cog) == (0,) * 8


def test_heartbeat_and_generic_encode_equal_pymavlink():
    c = mv.MavCodec(1, 1)
    hb = c.heartbeat(base_mode=mv.MAV_MODE_FLAG_SAFETY_ARMED)
    ref = ref_mav().heartbeat_encode(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_GENERIC, 128, 0, 3, 3)
    assert hb == ref.pack(ref_mav())
    assert c.mav.seq == 1


def test_zero_truncation():
    c = mv.MavCodec(1, 1)
    # all-zero tail (temperature, fields_updated, id): MAVLink 2 drops trailing zero bytes
    frame = c.hil_sensor(5, [1.0, 0, 0], [0, 0, 0], [0, 0, 0], 0.0, 0.0, 0.0, 0)
    assert frame[1] == 12  # time_usec (8) + xacc float32 1.0 = 00 00 80 3f
    assert len(frame) == 12 + frame[1]
    assert frame == ref_mav().hil_sensor_encode(5, 1.0, *[0.0] * 12, 0).pack(ref_mav())
    msg = mv.MavCodec(2, 1).parse(frame)[0]
    assert (msg.xacc, msg.zmag, msg.fields_updated, msg.id) == (1.0, 0.0, 0, 0)
    # an all-zero payload keeps one byte
    empty = c.hil_actuator_controls(0, [0.0] * 16, 0, 0)
    assert empty[1] == 1 and len(empty) == 13
    assert mv.MavCodec(2, 1).parse_si(empty)[0].controls.tolist() == [0.0] * 16


# --- decoder: ours equals pymavlink's, and pymavlink (stock common) reads ours ------------------


def _hot_frames(seq_start: int = 0) -> list[bytes]:
    c = mv.MavCodec(7, 200)
    c.mav.seq = seq_start
    rng = np.random.default_rng(1)
    return [
        c.hil_sensor(123, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), 95000.0,
                     488.0, 20.5, 0x1FFF, sensor_id=2),
        c.hil_state_quaternion(456, [0.5, 0.5, -0.5, 0.5], rng.normal(size=3), [10, -20, -30],
                               [1, 2, 3], [0.1, 0.2, -9.8], ind_airspeed_m_s=3.0),
        c.hil_gps(789, [10, -20, -30], [1, 2, 3], yaw_rad=0.5),
        c.hil_actuator_controls(1011, rng.uniform(size=16), 128, 1),
        c.wind_moment_estimate(1213, [0.02, 0.03, 0.04], [0.021, 0.031, 0.041]),
        c.heartbeat(),
    ]  # fmt: skip


def test_fast_decode_equals_pymavlink_decode_attribute_for_attribute():
    frames = _hot_frames(seq_start=250)
    ours = mv.MavCodec(255, 190).parse(b"".join(frames))
    ref = ref_parse(b"".join(frames))
    assert [m.get_type() for m in ours] == [m.get_type() for m in ref] == [
        "HIL_SENSOR", "HIL_STATE_QUATERNION", "HIL_GPS", "HIL_ACTUATOR_CONTROLS",
        "WIND_MOMENT_ESTIMATE", "HEARTBEAT",
    ]  # fmt: skip
    for a, b in zip(ours, ref, strict=True):
        assert type(a) is type(b)
        da, db = dict(vars(a)), dict(vars(b))
        ha, hb = da.pop("_header"), db.pop("_header")
        assert vars(ha) == vars(hb)
        # pymavlink's decode slices _payload with the MAVLink 1 header length (it starts 4
        # bytes early for MAVLink 2); ours is the payload as sent.
        pa, pb = da.pop("_payload"), db.pop("_payload")
        if mv._RX_TABLE[a.get_msgId()][1] is not None:  # our fast path (no char fields)
            assert pa == bytes(a.get_msgbuf()[10:-2]) and bytes(pb).endswith(pa)
        else:  # pymavlink's decode, so its payload
            assert pa == pb
        assert da == db, a.get_type()
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
            b.get_srcSystem(), b.get_srcComponent(), b.get_seq(),
        )  # fmt: skip
    assert [m.get_seq() for m in ours] == [250, 251, 252, 253, 254, 255]


def test_stock_pymavlink_common_reads_our_frames():
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None)
    msgs = mav.parse_buffer(b"".join(_hot_frames())) or []
    # the stock common dialect does not know WIND_MOMENT_ESTIMATE and reports it as unknown
    assert [m.get_type() for m in msgs] == [
        "HIL_SENSOR", "HIL_STATE_QUATERNION", "HIL_GPS", "HIL_ACTUATOR_CONTROLS", "UNKNOWN_42500",
        "HEARTBEAT",
    ]  # fmt: skip
    assert msgs[0].id == 2 and msgs[0].temperature == 20.5
    assert msgs[3].mode == 128 and msgs[3].flags == 1


def test_mavlink1_and_signed_frames_are_accepted():
    hb = ref_mav(3, 4).heartbeat_encode(2, 0, 0, 0, 3, 3)
    v1 = hb.pack(ref_mav(3, 4), force_mavlink1=True)
    assert v1[0] == 0xFE
    signer = ref_mav(3, 4)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = ref_mav(3, 4).hil_actuator_controls_encode(9, [0.25] * 16, 128, 1).pack(signer)
    assert signed[2] & 1
    c = mv.MavCodec(1, 1)
    out = c.parse(v1 + signed)
    assert [m.get_type() for m in out] == ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS"]
    assert out[1]._signed and out[1].controls == [0.25] * 16
    assert out[0].get_srcSystem() == 3
    si = mv.MavCodec(1, 1).parse_si(signed)[0]
    assert isinstance(si, mv.HilActuatorControls) and si.armed and si.lockstep


# --- SI -> wire -> SI within the wire's resolution ---------------------------------------------


@FAST
@given(time_us, st.tuples(f32, f32, f32, f32), vec3, vec3, in_range3, in_range3, st.floats(0, 600))
def test_hil_state_quaternion_si_round_trip(t, q, w, p, v, a, tas):
    home = u.Home(47.0, 8.0, 400.0)
    tx = mv.MavCodec(1, 200)
    rx = mv.MavCodec(1, 1, home=home)
    frame = tx.hil_state_quaternion(t, q, w, p, v, a, home, true_airspeed_m_s=tas)
    s = rx.parse_si(frame)[0]
    assert isinstance(s, mv.HilStateQuaternion) and s.time_usec == t
    np.testing.assert_array_equal(s.q_wxyz, np.float32(q))
    np.testing.assert_array_equal(s.omega_frd_rad_s, np.float32(w))
    lat_step = math.radians(1e-7) * u.EARTH_RADIUS_M
    lon_step = math.radians(1e-7) * home.m_per_rad_lon
    assert abs(s.p_ned_m[0] - p[0]) <= 0.5 * lat_step + 1e-9
    assert abs(s.p_ned_m[1] - p[1]) <= 0.5 * lon_step + 1e-9
    assert abs(s.p_ned_m[2] - p[2]) <= 0.5e-3 + 1e-9
    assert np.all(np.abs(s.v_ned_m_s - v) <= 0.005 + 1e-12)
    assert np.all(np.abs(s.accel_frd_m_s2 - a) <= 0.5e-3 * u.G0_M_S2 + 1e-12)
    assert abs(s.true_airspeed_m_s - tas) <= 0.005 + 1e-12
    # the pymavlink-object path gives the same dataclass
    s2 = mv.decode_hil_state_quaternion(rx.parse(frame)[0], home)
    for name in ("q_wxyz", "omega_frd_rad_s", "p_ned_m", "v_ned_m_s", "accel_frd_m_s2"):
        np.testing.assert_array_equal(getattr(s, name), getattr(s2, name))


@FAST
@given(time_us, vec3, vec3, vec3, st.floats(1e4, 1.1e5), f32, f32, st.integers(0, 2**32 - 1))
def test_hil_sensor_si_round_trip(t, acc, gyr, mag, p_pa, alt, temp, fields):
    frame = mv.MavCodec(1, 200).hil_sensor(t, acc, gyr, mag, p_pa, alt, temp, fields)
    s = mv.MavCodec(1, 1).parse_si(frame)[0]
    assert isinstance(s, mv.HilSensor)
    assert (s.time_usec, s.fields_updated, s.sensor_id) == (t, fields, 0)
    np.testing.assert_array_equal(s.accel_frd_m_s2, np.float32(acc))
    np.testing.assert_array_equal(s.gyro_frd_rad_s, np.float32(gyr))
    np.testing.assert_array_equal(s.mag_frd_gauss, np.float32(mag))
    assert s.abs_pressure_pa == pytest.approx(p_pa, rel=1e-7)  # float32 hPa on the wire
    assert s.pressure_alt_m == np.float32(alt) and s.temperature_degc == np.float32(temp)
    s2 = mv.decode_hil_sensor(mv.MavCodec(1, 1).parse(frame)[0])
    assert s2.abs_pressure_pa == s.abs_pressure_pa
    np.testing.assert_array_equal(s2.mag_frd_gauss, s.mag_frd_gauss)


def test_hil_gps_and_actuator_and_wind_si_round_trip():
    c = mv.MavCodec(1, 200)
    g = mv.MavCodec(1, 1).parse_si(c.hil_gps(5, [100.0, -50.0, -20.0], [3.0, -4.0, 0.5]))[0]
    assert isinstance(g, mv.HilGps) and g.yaw_rad is None and g.fix_type == 3
    np.testing.assert_allclose(g.p_ned_m, [100.0, -50.0, -20.0], atol=0.006)
    np.testing.assert_allclose(g.v_ned_m_s, [3.0, -4.0, 0.5], atol=1e-12)
    g_msg = mv.MavCodec(1, 1).parse(c.hil_gps(5, [0, 0, 0], [3.0, -4.0, 0.5], yaw_rad=0.0))[0]
    assert g_msg.vel == 500 and g_msg.cog == 30687 and g_msg.yaw == 36000  # north is 36000
    assert mv.decode_hil_gps(g_msg).yaw_rad == 0.0

    ctl = np.linspace(-1, 1, 16)
    a = mv.MavCodec(1, 1).parse_si(c.hil_actuator_controls(7, ctl, 0, 0))[0]
    np.testing.assert_array_equal(a.controls, ctl.astype(np.float32))
    assert not a.armed and not a.lockstep
    short = mv.MavCodec(1, 1).parse_si(c.hil_actuator_controls(7, [0.5] * 4, 128, 1))[0]
    assert short.controls.tolist() == [0.5] * 4 + [0.0] * 12 and short.armed and short.lockstep

    w = mv.MavCodec(1, 1).parse_si(c.wind_moment_estimate(9, [0.02, 0.03, 0.04]))[0]
    assert isinstance(w, mv.WindMomentEstimate) and np.all(np.isnan(w.truth_frd_n_m))
    np.testing.assert_allclose(w.estimate_frd_n_m, [0.02, 0.03, 0.04], rtol=1e-7)
    w2 = mv.decode_wind_moment_estimate(
        mv.MavCodec(1, 1).parse(c.wind_moment_estimate(9, [1, 2, 3], [4, 5, 6]))[0]
    )
    assert w2.truth_frd_n_m.tolist() == [4.0, 5.0, 6.0]


def test_integer_fields_saturate_instead_of_raising():
    c = mv.MavCodec(1, 200)
    big = [1e6, -1e6, 1e6]
    m = mv.MavCodec(1, 1).parse(c.hil_state_quaternion(1, [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], big,
                                                      big, true_airspeed_m_s=-5.0))[0]  # fmt: skip
    assert (m.vx, m.vy, m.vz, m.xacc, m.yacc, m.true_airspeed) == (32767, -32768, 32767, 32767,
                                                                   -32768, 0)  # fmt: skip


# --- garbage, truncation, corruption, streams ---------------------------------------------------


def test_truncated_then_good_in_one_datagram():
    good = _hot_frames()
    c = mv.MavCodec(1, 1)
    out = c.parse(good[0][:30] + good[1])
    assert [m.get_type() for m in out] == ["HIL_STATE_QUATERNION"]
    assert c.stats.packets == 1 and c.stats.bad_crc >= 1
    out = c.parse(good[3][:-1])  # truncated at the end of a datagram: dropped, counted
    assert out == [] and c.stats.truncated >= 1
    assert [m.get_type() for m in c.parse(good[3])] == ["HIL_ACTUATOR_CONTROLS"]


def test_corrupted_byte_rejected_and_next_frame_parses():
    f0, f1 = _hot_frames()[:2]
    for k in range(1, len(f0)):
        bad = bytearray(f0)
        bad[k] ^= 0x40
        c = mv.MavCodec(1, 1)
        out = c.parse(bytes(bad) + f1)
        assert [m.get_type() for m in out][-1:] == ["HIL_STATE_QUATERNION"], k
        assert c.stats.packets == len(out)
        assert c.stats.bad_crc + c.stats.bad_header + c.stats.unknown_msgid >= 1 or len(out) == 1


def test_unknown_message_id_is_counted_and_skipped():
    unknown = bytearray(_hot_frames()[3])
    unknown[7] = 0x77  # msgid 0x77 | ... -> not in the dialect
    unknown[8] = 0x77
    c = mv.MavCodec(1, 1)
    out = c.parse(bytes(unknown) + _hot_frames()[0])
    assert [m.get_type() for m in out] == ["HIL_SENSOR"] and c.stats.unknown_msgid >= 1


def test_stream_mode_keeps_the_tail():
    frames = _hot_frames()
    blob = b"".join(frames)
    c = mv.MavCodec(1, 1, stream=True)
    got = []
    for k in range(0, len(blob), 7):  # 7-byte chunks split every frame
        got += c.parse(blob[k : k + 7])
    assert [m.get_type() for m in got] == [m.get_type() for m in ref_parse(blob)]
    assert c.stats.bytes_dropped == 0


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300), st.binary(max_size=40), st.sampled_from(range(6)))
def test_garbage_never_raises_and_next_good_frame_parses(prefix, suffix, which):
    good = _hot_frames()[which]
    c = mv.MavCodec(1, 1)
    c.parse(prefix)  # garbage alone: no exception
    out = c.parse(prefix + good + suffix)
    assert any(m.get_msgbuf() == bytearray(good) for m in out)
    out_si = mv.MavCodec(1, 1).parse_si(prefix + good)
    assert len(out_si) >= 1


@settings(max_examples=150, deadline=None)
@given(st.binary(min_size=0, max_size=120), st.integers(0, 2**32))
def test_random_frames_from_valid_headers_never_raise(body, seed):
    rng = np.random.default_rng(seed)
    c = mv.MavCodec(1, 1)
    frame = bytes([0xFD, len(body) % 256, int(rng.integers(0, 2)), 0, 0, 1, 1, 93, 0, 0]) + body
    c.parse(frame)
    c.parse_si(frame)
    s = c.stats
    assert s.packets + s.bytes_dropped >= 0  # counters exist and stayed ints
    assert isinstance(s.bytes_dropped, int)


@pytest.mark.parametrize(
    "name, values",
    [
        ("attitude", (1234, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03)),
        ("attitude_target", (99, 7, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.5)),
        ("eulerfl_control", (123456789, [1, 2, 3], 0.5, [0.1, 0.2, 0.3], [0, 0, 0],
                             [19.6, 0, 0, 0], [1, 2, 3])),
        ("statustext", (6, b"hello world", 0, 0)),
        ("heartbeat", (2, 12, 81, 0, 3, 3)),
        ("local_position_ned", (5, 1.0, 2.0, 3.0, 0.1, 0.2, 0.0)),
        ("servo_output_raw", (7, 0, 1500, 1500, 1500, 1500, 0, 0, 0, 0,
                              0, 0, 0, 0, 0, 0, 0, 0)),
    ],
)
def test_generic_pack_matches_pymavlink_byte_for_byte(name: str, values: tuple) -> None:
    cls = getattr(d, f"MAVLink_{name}_message")
    ours, theirs = mv.MavCodec(1, 1), mv.MavCodec(1, 1)
    for _ in range(2):  # sequence numbers advance alike
        assert ours.pack(cls, *values) == theirs.encode(cls(*values))


def test_crc_x25_kernel_equals_the_bitwise_form_and_pymavlinks() -> None:
    """The table CRC of every frame kernel against the bitwise X.25 and pymavlink's x25crc."""
    import numpy as np
    from pymavlink.mavutil import x25crc

    from protocols.mavlink import crc_x25_kernel

    def bitwise(data: bytes, crc: int) -> int:
        for byte in data:
            tmp = (byte ^ crc) & 0xFF
            tmp = (tmp ^ (tmp << 4)) & 0xFF
            crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
        return crc

    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 17, 255, 280):
        data = rng.integers(0, 256, n, dtype=np.uint8)
        want = bitwise(data.tobytes(), 0xFFFF)
        assert crc_x25_kernel(data, 0, n, 0xFFFF) == want == x25crc(data.tobytes()).crc
        assert crc_x25_kernel(data, 0, n, 0x1234) == bitwise(data.tobytes(), 0x1234)


# --- the simulator's frame kernels against the codec's encoders and parse_si ---------------------

_HOME_K = np.array([u.DEFAULT_HOME.lat_deg, u.DEFAULT_HOME.lon_deg, u.DEFAULT_HOME.alt_m,
                    u.DEFAULT_HOME.m_per_rad_lon])


def test_frame_kernels_give_the_codecs_bytes() -> None:
    """HIL_STATE_QUATERNION, HIL_SENSOR, HIL_GPS, WIND_MOMENT_ESTIMATE kernels: byte for byte
    ``MavCodec``'s encoders over random values (zero-truncated tails, int16 saturation,
    sequence numbers), and WIRE_BAD for what the wire cannot carry."""
    rng = np.random.default_rng(0)
    codec = mv.MavCodec(1, 25)
    home = u.DEFAULT_HOME
    b = np.zeros(512, np.uint8)
    for it in range(400):
        x = rng.normal(size=17) * 10.0 ** rng.integers(-3, 4)
        if it % 7 == 0:
            x[3:6] = 0.0  # zero truncation of the tail
        if it % 11 == 0:
            x[3:6] *= 1000.0  # int16 saturation
        f = rng.normal(size=3) * 50.0
        t = int(rng.integers(0, 2**40))
        seq = int(rng.integers(0, 256))
        codec.mav.seq = seq
        ref = codec.hil_state_quaternion(t, x[6:10].tolist(), x[10:13].tolist(),
                                         x[0:3].tolist(), x[3:6].tolist(), f.tolist(), home)
        n = mv.hil_state_quaternion_kernel(b, 3, seq, 1, 25, t, x, f, _HOME_K)
        assert bytes(b[3:3 + n]) == ref
        v = rng.normal(size=9) if it % 5 else np.zeros(9)
        args = (float(rng.uniform(9e4, 1e5)), float(rng.normal() * 100),
                float(rng.normal() * 10), int(rng.integers(0, 2**13)))
        codec.mav.seq = seq
        ref = codec.hil_sensor(t, v[0:3].tolist(), v[3:6].tolist(), v[6:9].tolist(), *args)
        n = mv.hil_sensor_kernel(b, 0, seq, 1, 25, t, v, *args[:3], args[3])
        assert bytes(b[:n]) == ref
        fix, sats, eph, epv = [(3, 10, 100, 100), (3, 17, 130, 210), (0, 0, 65535, 65535),
                               (1, 3, 7000, 80000)][it % 4]
        codec.mav.seq = seq
        ref = codec.hil_gps(t, x[0:3].tolist(), x[3:6].tolist(), home, fix_type=fix,
                            satellites_visible=sats, eph_cm=eph, epv_cm=epv)
        n = mv.hil_gps_kernel(b, 0, seq, 1, 25, t, x[0:3], x[3:6], _HOME_K, fix, sats, eph, epv)
        assert bytes(b[:n]) == ref, it
        codec.mav.seq = seq
        ref = codec.wind_moment_estimate(t, [math.nan] * 3, f.tolist())
        n = mv.wind_moment_estimate_encode_kernel(b, 0, seq, 1, 25, t, np.full(3, math.nan), f)
        assert bytes(b[:n]) == ref
    x = np.zeros(17)
    x[3] = math.nan
    assert mv.hil_state_quaternion_kernel(b, 0, 0, 1, 25, 0, x, np.zeros(3), _HOME_K) < 0
    assert mv.hil_sensor_kernel(b, 0, 0, 1, 25, 0, np.full(9, 1e39), 0.0, 0.0, 0.0, 0) < 0
    assert mv.hil_gps_kernel(b, 0, 0, 1, 25, 0, np.array([1e12, 0, 0]), np.zeros(3),
                             _HOME_K, 3, 10, 100, 100) < 0
    nan3 = np.full(3, math.nan)  # without a fix the position is not read
    assert mv.hil_gps_kernel(b, 0, 0, 1, 25, 0, nan3, nan3, _HOME_K, 0, 0, 65535, 65535) > 0


def _replies_in(data: bytes) -> list[tuple[int, int, int, list[float]]]:
    """Every HIL_ACTUATOR_CONTROLS ``next_hil_actuator_controls_kernel`` reads in ``data``."""
    b = np.frombuffer(data, np.uint8)
    out, i, ctl = [], 0, np.zeros(16)
    while True:
        i, t, mode, flags = mv.next_hil_actuator_controls_kernel(b, i, len(b), ctl)
        if i < 0:
            return out
        out.append((t, mode, flags, ctl.tolist()))


def test_reply_reader_gives_parse_si_values_and_skips_the_rest() -> None:
    rng = np.random.default_rng(1)
    apc = mv.MavCodec(1, 1)
    for it in range(200):
        ctl = rng.normal(size=16)
        if it % 3 == 0:
            ctl[4:] = 0.0  # truncated payload
        frame = apc.hil_actuator_controls(int(rng.integers(0, 2**40)), ctl.tolist(),
                                          int(rng.integers(0, 256)), int(rng.integers(0, 4)))
        (m,) = mv.MavCodec(1, 25).parse_si(frame)
        want = (m.time_usec, m.mode, m.flags, m.controls.tolist())
        assert _replies_in(frame) == [want]
        # beside a HEARTBEAT, after garbage, twice: in order, the HEARTBEAT stepped over
        data = bytes([0xFD, 3, 0]) + apc.heartbeat() + frame + frame
        assert _replies_in(data) == [want, want]
    good = apc.hil_actuator_controls(5, [0.5] * 16, 129, 1)
    bad_crc = good[:-1] + bytes([good[-1] ^ 1])
    assert _replies_in(bad_crc) == [] and _replies_in(good[:-1]) == []
    assert _replies_in(apc.heartbeat()) == []
