"""The autopilot's wire kernels and per-frame kernels against their plain forms: the lockstep
decoder against ``parse_si``, the reply encoder against the codec, the estimator's ``step``
against ``update``, the scheduler's early out."""

from __future__ import annotations

import numpy as np

from autopilot.commands import MessageIntervals, _t_us
from autopilot.estimator import STATUS_HEALTHY, STATUS_INITIALIZED, StateEstimator
from autopilot.gcs_link import GcsLink
from autopilot.state_machine import Event
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.dialect import eulerfl
from protocols.mavlink import HilSensor, HilStateQuaternion, MavCodec
from protocols.vehicle import load_vehicle


def _frames(core: AutopilotCore, link: GcsLink | None, n: int, t0: int = 0) -> list[bytes]:
    out: list[bytes] = []
    z = np.zeros(3)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(n):
        t = t0 + k * 4000
        core.on_truth(HilStateQuaternion(t, q, np.array([0.01, -0.02, 0.03]),
                                         np.array([0.0, 0.0, -0.01]), z, z))
        core.on_sensor(HilSensor(t, np.array([0.0, 0.0, -9.81]), z, z, 95000.0, 488.0, 15.0,
                                 0x1FFF))
        if link is not None:
            out.extend(b for _, b in link.poll())
    return out


def test_telemetry_frames_equal_pymavlinks_encoding_of_the_same_message() -> None:
    """Every streamed frame (MavCodec.pack) re-encoded by pymavlink from its decoded fields,
    with the same sequence number, gives the same bytes."""
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    core.params.set("COM_OF_LOSS_T", 60.0)
    link = GcsLink(core)
    _frames(core, link, 10)
    core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.1, 0.2, -1.0), (0.3, 0, 0), 0.2, 0.1)
    for ev in (Event.SET_MODE_OFFBOARD, Event.ARM):
        core.apply_actions(core.supervisor.handle(ev, core.t_s, core.facts()).actions)
    frames = _frames(core, link, 300, 40_000)
    rx = MavCodec(255, 190)
    seen = set()
    for b in frames:
        (m,) = rx.parse(b)
        seen.add(m.get_type())
        p = eulerfl.MAVLink(None, srcSystem=1, srcComponent=1)
        p.seq = b[4]
        assert m.pack(p) == b, m.get_type()
    assert {"ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "LOCAL_POSITION_NED",
            "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET", "SERVO_OUTPUT_RAW",
            "ACTUATOR_OUTPUT_STATUS", "WIND_MOMENT_ESTIMATE", "EULERFL_CONTROL", "HEARTBEAT",
            "SYS_STATUS", "EXTENDED_SYS_STATE", "STATUSTEXT"} <= seen


def test_estimator_step_equals_update_and_its_status_bits_equal_the_properties() -> None:
    rng = np.random.default_rng(7)
    a, b = StateEstimator(), StateEstimator()
    dt = 0.004
    for k in range(1200):
        t = k * dt
        gyro = rng.normal(0.0, 0.01, 3)
        acc = np.array([0.0, 0.0, -9.81]) + rng.normal(0.0, 0.05, 3)
        mag = np.array([0.21, 0.016, 0.43]) + rng.normal(0.0, 0.001, 3) if k % 2 else None
        baro = 488.0 + rng.normal(0.0, 0.1) if k % 5 == 0 else None
        if k == 600:
            gyro[1] = np.nan  # a rejected update counts the same way
        a.update(t, dt, gyro, acc, mag, baro)
        st = b.step(t, dt, gyro, acc, mag, baro)
        assert np.array_equal(a.state_vector(), b.state_vector(), equal_nan=True)
        assert bool(st & STATUS_INITIALIZED) == b.initialized
        assert bool(st & STATUS_HEALTHY) == b.healthy
    assert a.rejected_count == b.rejected_count == 1
    q, ypr, ypr_rate, omega = b.views()
    assert np.array_equal(q, a.q_wxyz) and np.array_equal(ypr, a.ypr)
    assert np.array_equal(ypr_rate, a.ypr_rate) and np.array_equal(omega, a.omega_frd)
    assert b.z_vz() == (a.z_ned_m, a.vz_ned_m_s)
    assert b.healthy  # settled by now: the comparison above covered both answers


def _reference_due(next_us: dict[int, int], intervals: dict[int, int], t: int) -> list[int]:
    """MessageIntervals.due without the early-out (the plain form): due at the first call,
    then at the first call at or after each multiple of the interval."""
    out = []
    for msg_id, iv in intervals.items():
        nxt = next_us.get(msg_id, t)
        if t >= nxt:
            out.append(msg_id)
            next_us[msg_id] = (t // iv + 1) * iv
    return out


def test_interval_scheduler_early_out_keeps_the_schedule() -> None:
    rng = np.random.default_rng(3)
    mi = MessageIntervals()
    ref_next: dict[int, int] = {}
    ids = list(mi.defaults_us)
    t = 0.0
    for k in range(5000):
        t += float(rng.choice([0.004, 0.002, 0.0, 0.3]))  # frames, a repeat, a stall
        if k % 397 == 0:  # change a stream now and then (disable, default, faster, now)
            mid = ids[int(rng.integers(len(ids)))]
            iv = int(rng.choice([-1, 0, 4000, 100_000]))
            at = t if k % 2 else None
            mi.set_interval(mid, iv, at)
            ref_next.pop(mid, None)
            if iv != -1 and at is not None:
                ref_next[mid] = _t_us(at)
        assert mi.due(t) == _reference_due(ref_next, mi.intervals_us, _t_us(t))


# --- the lockstep wire kernels (autopilot.frame.decode, encode_reply) -------------------------

def _sim_datagrams(n: int, seed: int) -> list[bytes]:
    """HIL_STATE_QUATERNION + HIL_SENSOR datagrams as the simulator sends them, random values."""
    rng = np.random.default_rng(seed)
    sim = MavCodec(1, 25)
    out = []
    for k in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=(6, 3)) * [[1.0], [300.0], [5.0], [9.0], [9.0], [1.0]]
        m = (rng.normal(size=3) * 0.5).tolist()
        out.append(sim.hil_state_quaternion(
            k * 4000 + 7, q.tolist(), v[0].tolist(), v[1].tolist(), v[2].tolist(), v[3].tolist())
            + sim.hil_sensor(k * 4000 + 7, v[4].tolist(), v[5].tolist(), m,
                             95000.0 + rng.normal() * 100.0,
                             488.0 + rng.normal(), 15.0 + rng.normal(),
                             int(rng.integers(0, 1 << 13))))
    # raw random payloads (any bits, truncated lengths, the sign bit of every integer)
    for _ in range(n):
        p1 = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
        p2 = rng.integers(0, 256, 65, dtype=np.uint8).tobytes()
        p1 = p1[:int(rng.integers(1, 65))]
        p2 = p2[:int(rng.integers(1, 66))]
        p1 = bytes(8) + p1[8:] if len(p1) >= 8 else bytes(len(p1))  # time_usec < 2**63: small
        p2 = bytes([1]) + bytes(7) + p2[8:] if len(p2) >= 8 else bytes([1]) + bytes(len(p2) - 1)
        out.append(sim._frame(115, eulerfl.MAVLink_hil_state_quaternion_message.crc_extra, p1)
                   + sim._frame(107, eulerfl.MAVLink_hil_sensor_message.crc_extra, p2))
    return out


def _bits(x: object) -> bytes:
    return np.asarray(x, np.float64).tobytes()


def test_lockstep_frame_kernel_gives_parse_si_values_bit_for_bit() -> None:
    from protocols.mavlink import LOCKSTEP_RX_FLOATS, lockstep_frame_kernel
    from protocols.units import DEFAULT_HOME

    h = DEFAULT_HOME
    home = np.array([h.lat_deg, h.lon_deg, h.alt_m, h.m_per_rad_lon])
    rx = MavCodec(1, 1)
    for d in _sim_datagrams(300, 3):
        tr, s = rx.parse_si(d)
        out = np.zeros(LOCKSTEP_RX_FLOATS)
        r = lockstep_frame_kernel(np.frombuffer(d, np.uint8), len(d), -1, out, home)
        ok, t1, t2, fu, sid, abs_p, diff_p, palt, temp, ias, tas = r
        assert ok
        assert (t1, t2, fu, sid) == (tr.time_usec, s.time_usec, s.fields_updated, s.sensor_id)
        assert _bits(out[0:4]) == _bits(tr.q_wxyz)
        assert _bits(out[4:7]) == _bits(tr.omega_frd_rad_s)
        assert _bits(out[7:10]) == _bits(tr.p_ned_m)
        assert _bits(out[10:13]) == _bits(tr.v_ned_m_s)
        assert _bits(out[13:16]) == _bits(tr.accel_frd_m_s2)
        assert _bits(out[16:19]) == _bits(s.accel_frd_m_s2)
        assert _bits(out[19:22]) == _bits(s.gyro_frd_rad_s)
        assert _bits(out[22:25]) == _bits(s.mag_frd_gauss)
        assert _bits([abs_p, diff_p, palt, temp, ias, tas]) == _bits(
            [s.abs_pressure_pa, s.diff_pressure_pa, s.pressure_alt_m, s.temperature_degc,
             tr.ind_airspeed_m_s, tr.true_airspeed_m_s])


def test_lockstep_frame_kernel_refuses_anything_else_and_writes_nothing() -> None:
    from protocols.mavlink import LOCKSTEP_RX_FLOATS, lockstep_frame_kernel
    from protocols.units import DEFAULT_HOME

    h = DEFAULT_HOME
    home = np.array([h.lat_deg, h.lon_deg, h.alt_m, h.m_per_rad_lon])
    sim = MavCodec(1, 25)
    z = [0.0, 0.0, 0.0]
    q = [1.0, 0.0, 0.0, 0.0]
    hsq = sim.hil_state_quaternion(8000, q, z, z, z, z)
    hs = sim.hil_sensor(8000, z, z, z, 95000.0, 488.0, 15.0, 0x3F)
    gps = sim.hil_gps(8000, z, z)
    bad_crc = hs[:-1] + bytes([hs[-1] ^ 1])
    cases = [hsq, hs, hsq + gps + gps + hs, hsq + hs + gps, hs + hsq, hsq + bad_crc,
             hsq + hs + b"\x00", hsq + hs[:-1], b"", hsq + hsq]
    for d in cases:
        out = np.full(LOCKSTEP_RX_FLOATS, 7.0)
        r = lockstep_frame_kernel(np.frombuffer(d, np.uint8), len(d), -1, out, home)
        assert not r[0]
        assert (out == 7.0).all()
    good = np.frombuffer(hsq + hs, np.uint8)
    out = np.full(LOCKSTEP_RX_FLOATS, 7.0)
    assert lockstep_frame_kernel(good, len(good), 7999, out, home)[0]
    for last in (8000, 8001):  # a duplicate, an older frame: the general path decides
        out = np.full(LOCKSTEP_RX_FLOATS, 7.0)
        assert not lockstep_frame_kernel(good, len(good), last, out, home)[0]
        assert (out == 7.0).all()


def test_hil_actuator_controls_encode_kernel_gives_the_codecs_bytes() -> None:
    from protocols.mavlink import WIRE_BAD, hil_actuator_controls_encode_kernel

    rng = np.random.default_rng(5)
    a, b = MavCodec(1, 1), MavCodec(1, 1)
    tx = np.zeros(128, np.uint8)
    for k in range(300):
        cmd = rng.uniform(-0.2, 1.2, 4)
        if k % 7 == 0:
            cmd[:] = 0.0  # all-zero payload tail: truncation
        mode, flags = (128, 1) if k % 2 else (0, 0)
        t = int(rng.integers(0, 1 << 62))
        want = a.hil_actuator_controls(t, [*cmd.tolist(), *([0.0] * 12)], mode, flags)
        n = hil_actuator_controls_encode_kernel(tx, b.mav.seq, 1, 1, t, cmd, mode, flags)
        b.mav.seq = (b.mav.seq + 1) & 0xFF
        assert tx[:n].tobytes() == want
    assert hil_actuator_controls_encode_kernel(tx, 0, 1, 1, 0, np.array([1e39, 0, 0, 0]), 0,
                                               0) == WIRE_BAD

