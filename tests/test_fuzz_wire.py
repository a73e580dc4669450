"""Fuzzing the MAVLink decoders of protocols/mavlink.py (Hypothesis, tests/fuzzing.py).

Inputs: random bytes, and CRC-valid frames with arbitrary payloads (any length, signed or not,
MAVLink 1 and 2) spliced with garbage, truncated or with a byte changed: random bytes alone
would never pass a CRC, and the decoders behind it would go untried. Properties:

- ``MavCodec.parse`` / ``parse_si`` never raise; every byte of a datagram is either in a frame
  they returned or counted in ``stats.bytes_dropped``; every CRC-valid frame among garbage is
  found, in order; both give the same messages (``parse_si`` as SI, ``decode_*`` agree).
- ``lockstep_frame_kernel`` takes a datagram exactly when ``parse_si`` sees exactly
  HIL_STATE_QUATERNION + HIL_SENSOR (MAVLink 2, newer sensor time), with ``parse_si``'s values
  bit for bit; otherwise it writes nothing.
- ``next_hil_actuator_controls_kernel`` finds the first HIL_ACTUATOR_CONTROLS ``parse_si``
  finds in a datagram of MAVLink 2 frames, with its values; whatever it returns is a good frame.
"""

from __future__ import annotations

import numpy as np
from fuzzing import f32s, frame_v1, frame_v2, fuzz, tried
from hypothesis import example, given
from hypothesis import strategies as st

from protocols import mavlink as ml
from protocols.dialect import eulerfl as dialect
from protocols.units import DEFAULT_HOME

H = DEFAULT_HOME
HOME = np.array([H.lat_deg, H.lon_deg, H.alt_m, H.m_per_rad_lon])
HSQ, HS = ml.MSG_ID_HIL_STATE_QUATERNION, ml.MSG_ID_HIL_SENSOR
HAC, GPS = ml.MSG_ID_HIL_ACTUATOR_CONTROLS, ml.MSG_ID_HIL_GPS
MSG_IDS = sorted(dialect.mavlink_map)
HOT = [HSQ, HS, HAC, GPS, ml.MSG_ID_WIND_MOMENT_ESTIMATE]


def crc_extra(msgid: int) -> int:
    return int(dialect.mavlink_map[msgid].crc_extra)


@st.composite
def frames(draw: st.DrawFn, msgids: list[int] | None = None, v1: bool = True) -> bytes:
    """One CRC-valid frame of a dialect message with an arbitrary payload."""
    mid = draw(st.sampled_from(msgids or MSG_IDS) if msgids else
               st.one_of(st.sampled_from(HOT), st.sampled_from(MSG_IDS)))
    size = dialect.mavlink_map[mid].unpacker.size
    payload = draw(st.one_of(st.binary(min_size=size, max_size=size),
                             st.binary(max_size=255)))
    if v1 and mid < 256 and draw(st.integers(0, 5)) == 0:
        return frame_v1(mid, crc_extra(mid), payload[:255])
    return frame_v2(mid, crc_extra(mid), payload, seq=draw(st.integers(0, 255)),
                    signed=draw(st.booleans()), signature=draw(st.binary(min_size=13,
                                                                         max_size=13)))


fake_headers = st.tuples(st.integers(0, 255), st.integers(0, 1), st.binary(min_size=7,
                                                                          max_size=7)).map(
    lambda t: bytes((0xFD, t[0], t[1])) + t[2])
"""A MAVLink 2 header with no frame behind it (its claimed length covers what follows)."""
garbage = st.one_of(st.binary(max_size=40), fake_headers,
                    st.lists(st.sampled_from([0xFD, 0xFE, 0x00, 0xFF, 0x01, 0x40]),
                             max_size=20).map(bytes))


@st.composite
def datagrams(draw: st.DrawFn, v1: bool = True) -> bytes:
    """Frames and garbage in any order, possibly truncated or with one byte changed."""
    parts = draw(st.lists(st.one_of(frames(v1=v1), garbage), max_size=6))
    d = b"".join(parts)
    how = draw(st.integers(0, 4))
    if how == 1 and d:
        d = d[:draw(st.integers(0, len(d) - 1))]
    elif how == 2 and d:
        i = draw(st.integers(0, len(d) - 1))
        d = d[:i] + bytes([draw(st.integers(0, 255))]) + d[i + 1:]
    return d


def _buf(d: bytes) -> np.ndarray:
    return np.frombuffer(d, np.uint8) if d else np.zeros(0, np.uint8)


@fuzz(300)
@given(datagrams())
@example(b"\xfd\xff" + bytes(300))
@example(b"\xfe")
def test_parse_never_raises_and_every_byte_is_framed_or_dropped(d: bytes) -> None:
    tried()
    codec = ml.MavCodec(255, 190)
    msgs = codec.parse(d)
    framed = sum(len(m.get_msgbuf()) for m in msgs)
    assert framed + codec.stats.bytes_dropped == len(d)
    assert codec.stats.packets == len(msgs)
    si = ml.MavCodec(255, 190).parse_si(d)
    assert [type(m).__name__ for m in si] == [
        {HSQ: "HilStateQuaternion", HS: "HilSensor", HAC: "HilActuatorControls",
         GPS: "HilGps", ml.MSG_ID_WIND_MOMENT_ESTIMATE: "WindMomentEstimate"}.get(
            m.get_msgId(), type(m).__name__) for m in msgs]


@fuzz(250)
@given(st.lists(st.tuples(garbage, frames()), min_size=1, max_size=5), garbage)
def test_every_good_frame_among_garbage_is_found_in_order(pieces: list[tuple[bytes, bytes]],
                                                          tail: bytes) -> None:
    tried()
    d = b"".join(g + f for g, f in pieces) + tail
    want = [f for _, f in pieces]
    got = [bytes(m.get_msgbuf()) for m in ml.MavCodec(255, 190).parse(d)]
    # every frame put in is found (garbage could form a frame of its own only by a CRC match,
    # which these bytes do not make)
    it = iter(got)
    assert all(any(g == w for g in it) for w in want), (want, got)


def _same(a: object, b: object) -> bool:
    fa = np.asarray(a, dtype=np.float64) if not isinstance(a, int | type(None)) else a
    fb = np.asarray(b, dtype=np.float64) if not isinstance(b, int | type(None)) else b
    if isinstance(fa, np.ndarray):
        return fa.tobytes() == np.asarray(fb, np.float64).tobytes()
    return fa == fb


@fuzz(300)
@given(frames(msgids=HOT))
def test_decode_functions_agree_with_parse_si(f: bytes) -> None:
    tried()
    msgs = ml.MavCodec(255, 190).parse(f)
    si = ml.MavCodec(255, 190).parse_si(f)
    assert len(msgs) == len(si) == 1
    m, s = msgs[0], si[0]
    dec = {HSQ: ml.decode_hil_state_quaternion, HS: ml.decode_hil_sensor,
           HAC: ml.decode_hil_actuator_controls, GPS: ml.decode_hil_gps,
           ml.MSG_ID_WIND_MOMENT_ESTIMATE: ml.decode_wind_moment_estimate}[m.get_msgId()]
    d = dec(m)
    for name in type(s).__slots__:
        assert _same(getattr(d, name), getattr(s, name)), name


@st.composite
def lockstep_datagrams(draw: st.DrawFn) -> bytes:
    """HIL_STATE_QUATERNION + HIL_SENSOR as the simulator sends them, with arbitrary payloads
    (the wire's own sizes mostly), sometimes another frame, garbage or a cut."""
    def hot(mid: int) -> bytes:
        size = dialect.mavlink_map[mid].unpacker.size
        payload = draw(st.one_of(st.binary(min_size=size, max_size=size),
                                 st.binary(max_size=255)))
        if mid == HS and draw(st.booleans()):  # a plausible time: newer or not than ``last``
            payload = draw(st.integers(0, 20_000)).to_bytes(8, "little") + payload[8:]
        return frame_v2(mid, crc_extra(mid), payload, signed=draw(st.integers(0, 7)) == 0)
    parts = [hot(HSQ), hot(HS)]
    extra = draw(st.integers(0, 6))
    if extra == 1:
        parts.insert(1, hot(GPS))
    elif extra == 2:
        parts.reverse()
    elif extra == 3:
        parts.append(draw(garbage))
    elif extra == 4:
        parts.insert(0, draw(garbage))
    d = b"".join(parts)
    if extra == 5 and d:
        d = d[:draw(st.integers(0, len(d) - 1))]
    elif extra == 6 and d:
        i = draw(st.integers(0, len(d) - 1))
        d = d[:i] + bytes([d[i] ^ (1 << draw(st.integers(0, 7)))]) + d[i + 1:]
    return d


@fuzz(300)
@given(st.one_of(lockstep_datagrams(), datagrams()), st.integers(-1, 20_000))
def test_lockstep_frame_kernel_takes_exactly_what_parse_si_sees(d: bytes, last: int) -> None:
    tried()
    out = np.full(ml.LOCKSTEP_RX_FLOATS, 7.0)
    r = ml.lockstep_frame_kernel(_buf(d), len(d), last, out, HOME)
    codec = ml.MavCodec(1, 1)
    si = codec.parse_si(d)
    # HIL_STATE_QUATERNION, [HIL_GPS], HIL_SENSOR: the simulator's frame
    gps = len(si) == 3 and isinstance(si[1], ml.HilGps)
    expect = (len(si) in (2, 3) and isinstance(si[0], ml.HilStateQuaternion)
              and isinstance(si[-1], ml.HilSensor) and (len(si) == 2 or gps)
              and codec.stats.bytes_dropped == 0
              and _v2_frames(d, len(si)) and si[-1].time_usec > last
              and si[0].time_usec < 2**63 and si[-1].time_usec < 2**63
              and (not gps or si[1].time_usec < 2**63))
    assert r[0] == expect
    if not r[0]:
        assert (out == 7.0).all()  # nothing written
        return
    tr, s = si[0], si[-1]
    ok, t1, t2, fu, sid, abs_p, diff_p, palt, temp, ias, tas = r
    assert (t1, t2, fu, sid) == (tr.time_usec, s.time_usec, s.fields_updated, s.sensor_id)
    assert _same(out[0:16], np.concatenate([tr.q_wxyz, tr.omega_frd_rad_s, tr.p_ned_m,
                                            tr.v_ned_m_s, tr.accel_frd_m_s2]))
    assert _same(out[16:25], np.concatenate([s.accel_frd_m_s2, s.gyro_frd_rad_s,
                                             s.mag_frd_gauss]))
    assert _same([abs_p, diff_p, palt, temp, ias, tas],
                 [s.abs_pressure_pa, s.diff_pressure_pa, s.pressure_alt_m, s.temperature_degc,
                  tr.ind_airspeed_m_s, tr.true_airspeed_m_s])


def _v2_frames(d: bytes, k: int) -> bool:
    """``d`` starts with ``k`` MAVLink 2 frames back to back (``parse_si`` also reads
    MAVLink 1)."""
    o = 0
    for _ in range(k):
        if o + 12 > len(d) or d[o] != 0xFD:
            return False
        o += 12 + d[o + 1] + (13 if d[o + 2] & 1 else 0)
    return True


@st.composite
def controls_payloads(draw: st.DrawFn) -> bytes:
    t = draw(st.integers(0, 2**64 - 1))
    flags = draw(st.integers(0, 2**64 - 1))
    ctl = draw(st.lists(f32s(), min_size=16, max_size=16))
    mode = draw(st.integers(0, 255))
    p = ml._S_HIL_ACTUATOR_CONTROLS.pack(t, flags, *ctl, mode)
    return (p.rstrip(b"\x00") or b"\x00") if draw(st.booleans()) else p


@st.composite
def reply_datagrams(draw: st.DrawFn) -> bytes:
    """What an autopilot (or anyone) might send the simulator: MAVLink 2 frames (controls
    with arbitrary values among others) and garbage without a MAVLink 1 start byte."""
    def hac() -> bytes:
        return frame_v2(HAC, crc_extra(HAC), draw(controls_payloads()),
                        signed=draw(st.integers(0, 5)) == 0)
    no_v1 = st.one_of(st.binary(max_size=30), fake_headers).map(
        lambda b: b.replace(b"\xfe", b"\x00"))
    parts = draw(st.lists(st.one_of(st.builds(hac), frames(v1=False), no_v1), max_size=5))
    d = b"".join(p for p in parts if p[:1] != b"\xfe")
    if draw(st.integers(0, 3)) == 0 and d:
        d = d[:draw(st.integers(0, len(d) - 1))]
    return d


@fuzz(300)
@given(reply_datagrams())
@example(b"\xfd\x20\x00" + bytes(7) + ml.MavCodec(1, 1).hil_actuator_controls(
    8000, [0.5] * 4, 128, 1))  # a header-like prefix claiming the frame's bytes
def test_next_hil_actuator_controls_kernel_finds_what_parse_si_finds(d: bytes) -> None:
    tried()
    ctl = np.full(16, 7.0)
    j, t, mode, flags = ml.next_hil_actuator_controls_kernel(_buf(d), 0, len(d), ctl)
    first = next((m for m in ml.MavCodec(1, 1).parse_si(d)
                  if isinstance(m, ml.HilActuatorControls)), None)
    if first is None or first.time_usec >= 2**63 or first.flags >= 2**63:
        if j < 0:
            assert (ctl == 7.0).all()
            return
    else:
        assert j > 0, "a good HIL_ACTUATOR_CONTROLS was not found"
        assert (t, mode, flags) == (first.time_usec, first.mode, first.flags)
        assert _same(ctl, first.controls)
    if j > 0:  # whatever it took is a good frame ending at j (int64: times wrap at 2**63)
        found = [m for m in ml.MavCodec(1, 1).parse_si(d[:j])
                 if isinstance(m, ml.HilActuatorControls)]
        assert found and found[-1].time_usec == t % 2**64


@fuzz(200)
@given(st.lists(st.tuples(st.integers(0, 10**6), st.lists(f32s(), min_size=4, max_size=4),
                          st.integers(0, 255)), min_size=1, max_size=4))
def test_controls_the_simulator_reads_are_those_sent(replies: list[tuple[int, list[float],
                                                                         int]]) -> None:
    tried()
    codec = ml.MavCodec(1, 1)
    d = b"".join(codec.hil_actuator_controls(t, c, mode, 1) for t, c, mode in replies)
    b = _buf(d)
    i = 0
    for t, c, mode in replies:
        ctl = np.zeros(16)
        i, tt, mm, fl = ml.next_hil_actuator_controls_kernel(b, i, len(d), ctl)
        assert (tt, mm, fl) == (t, mode, 1)
        assert _same(ctl[:4], np.array(c, np.float32).astype(np.float64))
        assert not ctl[4:].any()
    assert ml.next_hil_actuator_controls_kernel(b, i, len(d), np.zeros(16))[0] == -1
