"""The simulator's fused fast path equals the Python path exactly (bytes, state, counters), and
both equal streams recorded from the code before the fast path existed (sha256 below)."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from protocols import mavlink as wire
from protocols.kinematics import quat_wxyz_from_ypr
from protocols.mavlink import MavCodec
from protocols.units import DEFAULT_HOME as HOME
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig, SensorSuite

VEHICLE = load_vehicle("paper")
W_HOVER = (math.sqrt(VEHICLE.hover_thrust_n / 4.0 / VEHICLE.rotor.thrust_coefficient)
           / VEHICLE.rotor.max_speed)

# Recorded with the per-call SensorSuite.sample and the Python encoders (commit a454eb9).
SENSOR_STREAM_SHA256 = "d67d5b2ee739f6f2e37bdb3efca904e1bd10be8856435680342b683f42f14d84"
CORE_STREAM_SHA256 = {
    # re-recorded with the truth frames' sequence byte and checksum masked, from the tree just
    # before ODOMETRY joined the truth link (the commit that matched the original recording)
    (250.0, "realistic"): "abf095431807f6f8f2ebe2a545a72c0d38b78f3864ed9224fc9e4f283b181a11",
    (500.0, "ideal"): "eb6456fceecbf82dafcf4eaa1f84ceace043f31c7f9ef645df643229ece91e0a",
}


def _sensor_stream(seed: int = 5, n: int = 700) -> str:
    suite = SensorSuite(SensorConfig(), np.random.default_rng(seed))
    h = hashlib.sha256()
    for k in range(1, n + 1):
        p = np.array([0.1 * k, -0.05 * k, -0.02 * k])
        v = np.array([1.0, -0.5, -0.2])
        q = quat_wxyz_from_ypr(np.array([0.01 * k, 0.2 * math.sin(0.01 * k), -0.1]))
        w = np.array([0.1, -0.2, 0.3 * math.cos(0.02 * k)])
        f = np.array([0.3, -0.1, -9.7])
        s = suite.sample(k * 0.004, p, v, q, w, f)
        h.update(np.concatenate([s.accel_frd_m_s2, s.gyro_frd_rad_s, s.mag_frd_gauss,
                                 [s.abs_pressure_pa, s.pressure_alt_m, s.temperature_degc],
                                 s.gps_p_ned_m, s.gps_v_ned_m_s, [s.t_s, s.fresh]]).tobytes())
        if k == 350:
            suite.reset()  # draws from the same stream, as before
    return h.hexdigest()


def test_sensor_stream_equals_the_recorded_per_call_draws() -> None:
    assert _sensor_stream() == SENSOR_STREAM_SHA256


def test_block_draws_are_the_per_call_stream() -> None:
    rng = np.random.default_rng(9)
    ref = np.random.default_rng(9)
    suite = SensorSuite(SensorConfig(), rng)
    sigma = SensorConfig().gyro_turn_on_bias_sigma
    np.testing.assert_array_equal(suite.gyro_bias_frd_rad_s, sigma * ref.standard_normal(10)[:3])
    for _ in range(200):  # crosses several block refills
        z = suite._normals(27).copy()
        np.testing.assert_array_equal(z, ref.standard_normal(27))


def _msgid(frame: bytes) -> int:
    """Message id of one MAVLink 2 frame (bytes 7..9 of the header)."""
    return frame[7] | frame[8] << 8 | frame[9] << 16


def _make(rate: float, sensors: str, fast: bool) -> SimulatorCore:
    cfg = SensorConfig.ideal() if sensors == "ideal" else SensorConfig()
    return SimulatorCore(VEHICLE, PlantConfig(), cfg, imu_rate_hz=rate,
                         rng=np.random.default_rng(3), fast=fast)


def _controls(k: int) -> list[float]:
    return [W_HOVER * (1.02 if k < 700 else 0.97) * (1 + 0.01 * ((k + i) % 3 - 1))
            for i in range(4)] + [0.0] * 12


@pytest.mark.parametrize("rate,sensors", sorted(CORE_STREAM_SHA256))
def test_core_stream_equals_the_recorded_python_path(rate: float, sensors: str) -> None:
    core = _make(rate, sensors, fast=True)
    apc = MavCodec(1, 1)
    h = hashlib.sha256()
    for k in range(1500):
        h.update(bytes(core.datagram()))
        # recorded before the truth link carried ODOMETRY (id 331): leave it out, and the truth
        # frames' sequence byte and checksum, which the extra frames shift
        h.update(b"".join(f[:4] + f[5:-2] for f in core.truth_messages(core.time_usec)
                          if _msgid(f) != 331))
        reply = apc.hil_actuator_controls(core.time_usec, _controls(k), 129, 1)
        core.rx_buffer[: len(reply)] = reply
        assert core.lockstep_reply(len(reply)) == 1
    h.update(repr(core.plant.state.tolist()).encode())
    assert h.hexdigest() == CORE_STREAM_SHA256[(rate, sensors)]


def _reply_stream(apc: MavCodec, k: int, t_usec: int) -> list[bytes]:
    """What an autopilot might send for frame k: mostly the reply, sometimes odd things."""
    ctl = _controls(k)
    if k % 97 == 5:
        ctl[2] = math.nan  # a bad command: motor off, counted
    mode = 0 if 300 <= k < 340 else 129  # disarmed for a while: it lands (touchdown event)
    out = []
    if k % 50 == 3:
        out.append(apc.hil_actuator_controls(t_usec + 1, ctl, mode, 1))  # not this frame
    if k % 61 == 7:
        out.append(apc.heartbeat())  # not a reply: the general path
    if k % 73 == 11:  # reply and heartbeat in one datagram: the general path advances
        out.append(apc.hil_actuator_controls(t_usec, ctl, mode, 1) + apc.heartbeat())
        return out
    out.append(apc.hil_actuator_controls(t_usec, ctl, mode, 1))
    return out


@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_fast_and_python_paths_agree_frame_by_frame(rate: float) -> None:
    fast, slow = _make(rate, "realistic", True), _make(rate, "realistic", False)
    apc_f, apc_s = MavCodec(1, 1), MavCodec(1, 1)
    for core in (fast, slow):
        core.post_event("x" * 120)  # chunked STATUSTEXT on the truth link
    for k in range(900):
        dg = bytes(fast.datagram())
        assert dg == b"".join(slow.next_frame()) == bytes(fast.datagram())
        assert fast.next_frame() == slow.next_frame()
        assert fast.truth_messages(fast.time_usec) == slow.truth_messages(slow.time_usec)
        for df, ds in zip(_reply_stream(apc_f, k, fast.time_usec),
                          _reply_stream(apc_s, k, slow.time_usec), strict=True):
            fast.rx_buffer[: len(df)] = df
            r = fast.lockstep_reply(len(df))
            if r < 0:
                for m in fast.codec.parse_si(df):
                    if type(m) is wire.HilActuatorControls:
                        fast.apply_actuators(m)
            for m in slow.codec.parse_si(ds):
                if type(m) is wire.HilActuatorControls:
                    slow.apply_actuators(m)
        assert fast.time_usec == slow.time_usec
    np.testing.assert_array_equal(fast.plant.state, slow.plant.state)
    assert fast.plant.t_s == slow.plant.t_s
    assert (fast.stale_replies, fast.bad_controls) == (slow.stale_replies, slow.bad_controls)
    assert fast.stale_replies > 0 and fast.bad_controls > 0
    assert fast.codec.stats == slow.codec.stats
    assert fast.controls[1] == slow.controls[1]
    np.testing.assert_array_equal(fast.controls[0], slow.controls[0])


def test_lockstep_reply_rejects_what_it_does_not_know() -> None:
    core = _make(250.0, "ideal", True)
    apc = MavCodec(1, 1)
    core.datagram()
    good = apc.hil_actuator_controls(0, _controls(0), 129, 1)
    for bad in (good[:-1], good[:20] + bytes([good[20] ^ 1]) + good[21:], apc.heartbeat(),
                good + good):
        core.rx_buffer[: len(bad)] = bad
        assert core.lockstep_reply(len(bad)) == -1
    assert core.frame_index == 0 and core.stale_replies == 0
    early = apc.hil_actuator_controls(4000, _controls(0), 129, 1)
    core.rx_buffer[: len(early)] = early
    assert core.lockstep_reply(len(early)) == 0 and core.stale_replies == 1
    core.rx_buffer[: len(good)] = good
    assert core.lockstep_reply(len(good)) == 1 and core.frame_index == 1
    assert core.lockstep_reply(len(good)) == 0  # the duplicate is stale now


def test_wire_kernels_equal_the_python_encoders() -> None:
    rng = np.random.default_rng(0)
    codec = MavCodec(1, 25)
    b = np.zeros(512, np.uint8)
    f32 = np.zeros(1, np.float32)
    home = np.array([HOME.lat_deg, HOME.lon_deg, HOME.alt_m, HOME.m_per_rad_lon])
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
                                         x[0:3].tolist(), x[3:6].tolist(), f.tolist(), HOME)
        n = wire.hil_state_quaternion_kernel(b, 3, seq, 1, 25, t, x, f, home, f32)
        assert bytes(b[3 : 3 + n]) == ref
        v = rng.normal(size=9) if it % 5 else np.zeros(9)
        args = (float(rng.uniform(9e4, 1e5)), float(rng.normal() * 100),
                float(rng.normal() * 10), int(rng.integers(0, 2**13)))
        codec.mav.seq = seq
        ref = codec.hil_sensor(t, v[0:3].tolist(), v[3:6].tolist(), v[6:9].tolist(), *args)
        n = wire.hil_sensor_kernel(b, 0, seq, 1, 25, t, v, *args[:3], args[3], f32)
        assert bytes(b[:n]) == ref
        ctl = rng.normal(size=16)
        if it % 3 == 0:
            ctl[4:] = 0.0
        fr = codec.hil_actuator_controls(t, ctl.tolist(), int(rng.integers(0, 256)) * (it % 2),
                                         int(rng.integers(0, 4)))
        (m,) = codec.parse_si(fr)
        out = np.zeros(16)
        ok, tt, mode, flags = wire.hil_actuator_controls_kernel(np.frombuffer(fr, np.uint8),
                                                             len(fr), out, f32)
        assert ok and (tt, mode, flags) == (m.time_usec, m.mode, m.flags)
        np.testing.assert_array_equal(out, m.controls)
    x = np.zeros(17)
    x[3] = math.nan
    assert wire.hil_state_quaternion_kernel(b, 0, 0, 1, 25, 0, x, np.zeros(3), home, f32) < 0
    assert wire.hil_sensor_kernel(b, 0, 0, 1, 25, 0, np.full(9, 1e39), 0.0, 0.0, 0.0, 0, f32) < 0


def test_reframe_equals_encoding_again() -> None:
    a, b = MavCodec(1, 25), MavCodec(1, 25)
    b.mav.seq = 200
    q, w, p, v, f = [1.0, 0.0, 0.0, 0.0], [0.1, 0.2, 0.3], [1.0, 2.0, -3.0], [0.0] * 3, [0.0] * 3
    frame = a.hil_state_quaternion(123, q, w, p, v, f)
    again = MavCodec(1, 25)
    again.mav.seq = 200
    assert b.reframe(frame) == again.hil_state_quaternion(123, q, w, p, v, f)
    assert b.mav.seq == 201
