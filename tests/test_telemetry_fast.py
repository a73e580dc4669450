"""The telemetry encode kernels against pymavlink: each encoder byte for byte against
pymavlink's encoder, and what ``GcsLink`` sends (a tick's streams, a requested message)
decoded by pymavlink's parser, field by field against the autopilot's state, in MAVLink
units."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from autopilot.commands import SCHED_NEXT
from autopilot.gcs_link import GcsLink
from autopilot.state_machine import Event, StatusText, landed_state
from autopilot.telemetry import _KCODES, _tel_layout, telemetry_lite_kernel
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import mavlink as mv
from protocols.dialect import eulerfl as d
from protocols.kinematics import wrap_pi
from protocols.mavlink import HilSensor, HilStateQuaternion, MavCodec
from protocols.vehicle import load_vehicle

# --- one encoder kernel against pymavlink ---------------------------------------------------------

_NAN_NEG = -math.nan
_NAN_PAYLOAD = struct.unpack("<d", struct.pack("<Q", 0x7FF0_0000_0000_0001))[0]  # signalling
_SPECIAL = [0.0, -0.0, math.nan, _NAN_NEG, _NAN_PAYLOAD, math.inf, -math.inf, 1e-45, -1e-40,
            3.4028234e38, -3.4028235e38, 1.0, -1.0, math.pi, 1e-300]
_INT_MAX = {"int8_t": 0x7F, "uint8_t": 0xFF, "uint16_t": 0xFFFF, "uint32_t": 0xFFFFFFFF,
            "uint64_t": 2**63 - 1}


def _float(rng: np.random.Generator) -> float:
    if rng.random() < 0.3:
        return float(_SPECIAL[int(rng.integers(len(_SPECIAL)))])
    return float(rng.normal() * 10.0 ** rng.uniform(-3, 3))


def _values(cls: Any, rng: np.random.Generator) -> list[Any]:
    """Random field values (``fieldnames`` order), a random tail of them zero (truncation)."""
    vals: list[Any] = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # (wire order)
    for name, typ in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if typ == "float":
            v: Any = [_float(rng) for _ in range(n)] if n else _float(rng)
        else:
            hi = _INT_MAX[typ]
            v = int(rng.integers(0, hi, endpoint=True)) if rng.random() < 0.8 else 0
            if name in ("time_usec", "time_boot_ms") and rng.random() < 0.5:
                v = int(rng.integers(0, 10**9))
        vals.append(v)
    zero_from = int(rng.integers(len(vals) + 1)) if rng.random() < 0.5 else len(vals)
    ordered = [cls.fieldnames.index(f) for f in cls.ordered_fieldnames]  # wire order
    for i in ordered[zero_from:]:
        vals[i] = [0.0] * len(vals[i]) if isinstance(vals[i], list) else type(vals[i])(0)
    return vals


def _a(x: list[float]) -> np.ndarray:
    return np.array(x, dtype=np.float64)


# message class, kernel, kernel arguments (after b, o, seq, sysid, compid) from the values
CASES: list[tuple[Any, Callable[..., int], Callable[[list[Any]], tuple[Any, ...]]]] = [
    (d.MAVLink_attitude_message, mv.attitude_encode_kernel,
     lambda v: tuple(v)),
    (d.MAVLink_attitude_quaternion_message, mv.attitude_quaternion_encode_kernel,
     lambda v: (v[0], _a(v[1:5]), v[5], v[6], v[7], _a(v[8]))),
    (d.MAVLink_highres_imu_message, mv.highres_imu_encode_kernel,
     lambda v: (v[0], _a(v[1:4]), _a(v[4:7]), _a(v[7:10]), *v[10:16])),
    (d.MAVLink_local_position_ned_message, mv.local_position_ned_encode_kernel,
     lambda v: tuple(v)),
    (d.MAVLink_position_target_local_ned_message, mv.position_target_local_ned_encode_kernel,
     lambda v: (v[0], v[1], v[2], _a(v[3:12]), v[12], v[13])),
    (d.MAVLink_attitude_target_message, mv.attitude_target_encode_kernel,
     lambda v: (v[0], v[1], _a(v[2]), v[3], v[4], v[5], v[6])),
    (d.MAVLink_servo_output_raw_message, mv.servo_output_raw_encode_kernel,
     lambda v: (v[0], v[1], np.array(v[2:18], dtype=np.int64))),
    (d.MAVLink_actuator_output_status_message, mv.actuator_output_status_encode_kernel,
     lambda v: (v[0], v[1], _a(v[2]))),
    (d.MAVLink_wind_moment_estimate_message, mv.wind_moment_estimate_encode_kernel,
     lambda v: (v[0], _a(v[1]), _a(v[2]))),
    (d.MAVLink_eulerfl_control_message, mv.eulerfl_control_encode_kernel,
     lambda v: (v[0], _a(v[1]), v[2], _a(v[3]), _a(v[4]), _a(v[5]), _a(v[6]))),
    (d.MAVLink_odometry_message, mv.odometry_encode_kernel,
     lambda v: (v[0], v[1], v[2], _a(v[3:6]), _a(v[6]), _a(v[7:10]), _a(v[10:13]), _a(v[13]),
                _a(v[14]), v[15], v[16], v[17])),
    (d.MAVLink_estimator_status_message, mv.estimator_status_encode_kernel,
     lambda v: (v[0], _a(v[2:8]), v[8], v[9], v[1])),
    (d.MAVLink_extended_sys_state_message, mv.extended_sys_state_encode_kernel,
     lambda v: tuple(v)),
]  # fmt: skip
_IDS = [c[0].msgname for c in CASES]


def _ref(cls: Any, vals: list[Any], seq: int, sysid: int, compid: int) -> bytes:
    m = d.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m.seq = seq
    out: bytes = cls(*vals).pack(m)
    return out


def test_every_kernel_encoded_stream_has_a_case() -> None:
    # (GLOBAL_POSITION_INT's kernel takes NED metres: tests/test_mission_telemetry.py)
    assert {c[0].id for c in CASES} == set(_KCODES) - {d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}


@pytest.mark.parametrize(("cls", "kernel", "args"), CASES, ids=_IDS)
def test_encoder_kernel_bytes_equal_pymavlink(cls: Any, kernel: Any, args: Any) -> None:
    rng = np.random.default_rng(cls.id)
    buf = np.full(600, 0xAA, dtype=np.uint8)
    lengths = set()
    for _ in range(300):
        vals = _values(cls, rng)
        seq, sysid, compid = (int(x) for x in rng.integers(0, 256, 3))
        o = int(rng.integers(0, 300))
        n = kernel(buf, o, seq, sysid, compid, *args(vals))
        ref = _ref(cls, vals, seq, sysid, compid)
        assert n == len(ref), vals
        assert bytes(buf[o:o + n]) == ref, vals
        lengths.add(n)
    assert min(lengths) < 12 + cls.unpacker.size  # truncation was exercised
    # all zero: one payload byte kept
    zero = [[0.0] * len(v) if isinstance(v, list) else type(v)(0) for v in _values(cls, rng)]
    n = kernel(buf, 0, 0, 1, 1, *args(zero))
    assert n == 13 and bytes(buf[:n]) == _ref(cls, zero, 0, 1, 1)


def test_actuator_kernel_pads_short_arrays_with_zeros() -> None:
    buf = np.zeros(200, dtype=np.uint8)
    rotor = [0.25, 0.5, -0.0, math.nan]
    n = mv.actuator_output_status_encode_kernel(buf, 0, 9, 1, 1, 123, 0b1111, _a(rotor))
    ref = _ref(d.MAVLink_actuator_output_status_message, [123, 0b1111, rotor + [0.0] * 28], 9,
               1, 1)
    assert bytes(buf[:n]) == ref


@pytest.mark.parametrize(("cls", "kernel", "args"), CASES, ids=_IDS)
def test_encoder_kernel_saturates_what_struct_refuses(cls: Any, kernel: Any, args: Any) -> None:
    """A float beyond float32 is sent as +-inf, an integer outside its field saturated to it:
    the bytes of pymavlink's encoder of those values (where pymavlink itself would raise)."""
    rng = np.random.default_rng(1)
    buf = np.zeros(600, dtype=np.uint8)
    floats = [i for i, t in enumerate(cls.fieldtypes) if t == "float"]
    ints = [i for i, t in enumerate(cls.fieldtypes) if t != "float"]
    bad_values: list[tuple[int, Any, Any]] = [(i, -1, 0) for i in ints
                                              if cls.fieldtypes[i] != "int8_t"]
    bad_values += [(i, 2**32, _INT_MAX[cls.fieldtypes[i]]) for i in ints
                   if cls.fieldtypes[i] != "uint64_t"]
    bad_values += [(i, x, math.copysign(math.inf, x)) for i in floats[:1] + floats[-1:]
                   for x in (1e39, -4e38)]
    for bad_i, bad, sent in bad_values:
        vals = _values(cls, rng)
        v = vals[bad_i]
        vals[bad_i] = [bad] * len(v) if isinstance(v, list) else bad
        with pytest.raises((struct.error, OverflowError)):
            _ref(cls, vals, 0, 1, 1)
        n = kernel(buf, 0, 0, 1, 1, *args(vals))
        vals[bad_i] = [sent] * len(v) if isinstance(v, list) else sent
        assert bytes(buf[:n]) == _ref(cls, vals, 0, 1, 1), (bad_i, bad)
        m = MavCodec(255, 190).parse(bytes(buf[:n]))[0]
        got = getattr(m, cls.fieldnames[bad_i])
        assert (got[0] if isinstance(got, list) else got) == sent


# --- GcsLink: what it sends, decoded by pymavlink, against the autopilot's state ----------------


def _link(estimator: str) -> tuple[AutopilotCore, GcsLink]:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator=estimator))
    core.params.set("COM_OF_LOSS_T", 60.0)
    return core, GcsLink(core)


def _sim_frames(n: int, dt_us: int, nan_at: frozenset[int] = frozenset()) -> list[bytes]:
    """A vehicle rocking and drifting (so that every field moves), as the simulator sends it."""
    sim = MavCodec(1, 25)
    out = []
    for k in range(n):
        t = k * dt_us
        s = t * 1e-6
        a = 0.05 * math.sin(3.0 * s)
        q = [math.cos(a), math.sin(a) * 0.6, math.sin(a) * 0.8, 0.0]
        w = [0.15 * math.cos(3.0 * s), -0.1 * math.sin(2.0 * s), 0.02]
        p = [0.3 * math.sin(s), 0.2 * math.cos(s), -1.0 - 0.1 * math.sin(0.5 * s)]
        v = [0.3 * math.cos(s), -0.2 * math.sin(s), -0.05 * math.cos(0.5 * s)]
        f = [0.2 * math.sin(s), -0.1, -9.81 + 0.3 * math.cos(s)]
        gyro = [math.nan, 0.0, 0.0] if k in nan_at else w
        fu = 0x1FF | (0x1A00 if k % 5 == 0 else 0)
        out.append(sim.hil_state_quaternion(t, q, w, p, v, f)
                   + sim.hil_sensor(t, f, gyro, [0.21, 0.016, 0.43], 95000.0 + 10 * math.sin(s),
                                    489.0 + 0.1 * math.cos(s), 15.0, fu))
    return out


def _f32(x: Any) -> list[float]:
    """What a float32 field carries of ``x`` (a float or a sequence)."""
    return np.asarray(x, dtype=np.float64).astype(np.float32).astype(float).ravel().tolist()


def _same(got: Any, want: Any) -> bool:
    """A float32 field list ``got`` is ``want`` rounded to float32 (NaN for NaN)."""
    g = np.asarray(got, dtype=float).ravel()
    w = np.asarray(_f32(want))
    return g.shape == w.shape and bool(np.all((g == w) | (np.isnan(g) & np.isnan(w))))


def _quat_wxyz_of_ypr(y: float, p: float, r: float) -> list[float]:
    """The ZYX (yaw, pitch, roll) quaternion, scalar first (the textbook formula)."""
    cy, sy, cp, sp = math.cos(y / 2), math.sin(y / 2), math.cos(p / 2), math.sin(p / 2)
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def _check(m: Any, core: AutopilotCore) -> str:
    """Assert that the decoded message ``m`` carries the autopilot's state now, in MAVLink
    units (ms, hPa, PWM us, fractions); its type."""
    kind: str = m.get_type()
    t_us = max(0, core.t_us)
    tel = core.flight.controller.telemetry()
    obs = core.flight.observer
    if "time_boot_ms" in m.fieldnames:
        assert m.time_boot_ms == t_us // 1000, kind
    if kind == "ATTITUDE":
        y, p, r = core.ypr.tolist()
        assert _same([m.roll, m.pitch, m.yaw], [r, p, y])
        assert _same([m.rollspeed, m.pitchspeed, m.yawspeed], core.omega_frd)
    elif kind == "ATTITUDE_QUATERNION":
        assert _same([m.q1, m.q2, m.q3, m.q4], core.q_wxyz)
        assert _same([m.rollspeed, m.pitchspeed, m.yawspeed], core.omega_frd)
        assert m.repr_offset_q == [0.0] * 4
    elif kind == "HIGHRES_IMU":
        s = core.sensor
        assert s is not None and m.time_usec == t_us
        assert _same([m.xacc, m.yacc, m.zacc], s.accel_frd_m_s2)
        assert _same([m.xgyro, m.ygyro, m.zgyro], s.gyro_frd_rad_s)
        assert _same([m.xmag, m.ymag, m.zmag], s.mag_frd_gauss)
        assert _same(m.abs_pressure, s.abs_pressure_pa * 0.01)  # Pa -> hPa
        assert _same([m.pressure_alt, m.temperature], [s.pressure_alt_m, s.temperature_degc])
        assert m.fields_updated == s.fields_updated & 0xFFFF and m.diff_pressure == 0.0
    elif kind == "LOCAL_POSITION_NED":
        assert _same([m.x, m.y, m.z], [*obs.p_ned_xy, core.z])
        assert _same([m.vx, m.vy, m.vz], [*obs.v_ned_xy, core.vz])
    elif kind == "POSITION_TARGET_LOCAL_NED":
        assert m.coordinate_frame == d.MAV_FRAME_LOCAL_NED
        assert m.type_mask == d.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        assert _same([m.x, m.y, m.z], tel["ref_p_ned"])
        assert _same([m.vx, m.vy, m.vz], tel["ref_v_ned"])
        assert _same([m.afx, m.afy, m.afz], tel["ref_a_ned"])
        assert _same(m.yaw, tel["ref_yaw"]) and m.yaw_rate == 0.0
    elif kind == "ATTITUDE_TARGET":
        y, p, r = np.asarray(tel["ypr_desired"]).tolist()
        yd, pd, rd = np.asarray(tel["ypr_rate_desired"]).tolist()
        rates = [rd - math.sin(p) * yd,  # body rates of the Euler rates (ZYX)
                 math.cos(r) * pd + math.sin(r) * math.cos(p) * yd,
                 -math.sin(r) * pd + math.cos(r) * math.cos(p) * yd]
        assert np.allclose(m.q, _quat_wxyz_of_ypr(y, p, r), rtol=0, atol=1e-6)
        got = [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate]
        assert np.allclose(got, rates, rtol=1e-6, atol=1e-7)
        thrust = float(np.asarray(tel["u"])[0]) / (4.0 * core.model.rotor.max_thrust_n)
        assert _same(m.thrust, min(1.0, max(0.0, thrust))) and m.type_mask == 0
    elif kind == "SERVO_OUTPUT_RAW":
        assert m.time_usec == t_us & 0xFFFFFFFF and m.port == 0
        pwm = ([int(1000 + 1000 * min(1.0, max(0.0, x))) for x in core.rotor_cmd.tolist()]
               if core.armed else [900] * 4)
        servos = [getattr(m, f"servo{i}_raw") for i in range(1, 17)]
        assert servos == pwm + [0] * 12
    elif kind == "ACTUATOR_OUTPUT_STATUS":
        assert m.time_usec == t_us and m.active == 0b1111
        assert _same(m.actuator, [*core.rotor_cmd.tolist(), *[0.0] * 28])
    elif kind == "WIND_MOMENT_ESTIMATE":
        assert m.time_usec == t_us
        assert _same(m.estimate, tel["wind_moment_estimate_frd"])
        assert all(math.isnan(x) for x in m.truth)
    elif kind == "EULERFL_CONTROL":
        assert m.time_usec == t_us
        assert _same(m.ref_p_ned, tel["ref_p_ned"]) and _same(m.ref_yaw, tel["ref_yaw"])
        assert _same(m.ypr_desired, tel["ypr_desired"]) and _same(m.s, tel["s"])
        assert _same(m.u, tel["u"]) and _same(m.p_obs_ned, core.belief_p_ned())
    elif kind == "EXTENDED_SYS_STATE":
        assert m.vtol_state == d.MAV_VTOL_STATE_UNDEFINED
        assert m.landed_state == landed_state(core.state)
    return kind


def _fly(estimator: str, data: list[bytes]) -> tuple[list[Any], GcsLink, set[str]]:
    """Fly ``data`` through a ``GcsLink``; every frame it sends is decoded and checked against
    the state it was sent from. Returns (the frames, the link, the message types seen)."""
    core, link = _link(estimator)
    rx = MavCodec(1, 1)
    dec = MavCodec(255, 190)
    gcs = d.MAVLink(None, srcSystem=255, srcComponent=190)
    out: list[Any] = []
    kinds: set[str] = set()
    n = len(data)

    def sent(pairs: list[Any]) -> None:
        for _, b in pairs:
            msgs = dec.parse(b)
            assert len(msgs) == 1, b  # one frame each, its CRC good
            kinds.add(_check(msgs[0], core))
        out.extend(pairs)

    def cmd(command: int, *p: float) -> None:
        p7 = list(p) + [0.0] * (7 - len(p))
        msg = d.MAVLink_command_long_message(1, 1, command, 0, *p7).pack(gcs)
        gcs.seq = (gcs.seq + 1) % 256
        sent(link.handle(msg, "gcs"))

    for k, frame in enumerate(data):
        truth, sensor = rx.parse_si(frame)
        core.on_truth(truth)
        if core.classify(sensor.time_usec) == 0:
            core.on_sensor(sensor)
        if k == n // 4:
            core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.2, -0.1, -2.0), (0, 0, 0), 0.3, 0)
            for ev in (Event.SET_MODE_OFFBOARD, Event.ARM):
                core.apply_actions(core.supervisor.handle(ev, core.t_s, core.facts()).actions)
        if k == n // 3:  # a stream faster, one off, a request: sequence numbers interleave
            cmd(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_HIGHRES_IMU, 8000)
            cmd(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, -1)
            for c in CASES:
                cmd(d.MAV_CMD_REQUEST_MESSAGE, c[0].id)
        if k == n // 2:
            cmd(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 0)
            cmd(d.MAV_CMD_SET_MESSAGE_INTERVAL, d.MAVLINK_MSG_ID_HEARTBEAT, 40_000)
            core.status_texts.append(StatusText("telemetry test", 6))
        if k % 97 == 0 and k % 2:
            core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.2, -0.1, -2.0), (0, 0, 0), 0.3, 0)
        sent(link.poll())
    return out, link, kinds


@pytest.mark.parametrize("estimator", ["truth", "onboard"])
def test_poll_sends_the_autopilots_state(estimator: str) -> None:
    """Four seconds at 250 Hz (a rocking, drifting vehicle; offboard, armed; intervals changed
    and every kernel stream requested mid-flight; NaN gyro samples): every frame, from a tick
    or a request, decodes to the autopilot's state at the time it was sent, every stream is
    heard, and the sequence numbers run on without a gap."""
    data = _sim_frames(1000, 4000, nan_at=frozenset({700, 701, 850}))
    out, link, kinds = _fly(estimator, data)
    assert link.telemetry._tel_arr is not None  # the controller's live views were read
    assert len(out) > 1000
    ekf_only = {"ODOMETRY", "ESTIMATOR_STATUS"}  # (sent with --estimator ekf)
    assert {c[0].msgname for c in CASES} - ekf_only | {"HEARTBEAT", "SYS_STATUS", "STATUSTEXT",
                                                       "COMMAND_ACK"} <= kinds
    seqs = [b[4] for _, b in out if b[5] == 1]  # (our system id: every frame is ours)
    assert all((y - x) % 256 == 1 for x, y in zip(seqs, seqs[1:], strict=False))
    landed = {m.landed_state for _, b in out for m in MavCodec(255, 190).parse(b)
              if m.get_type() == "EXTENDED_SYS_STATE"}  # (the supervisor's, set in Python)
    assert d.MAV_LANDED_STATE_ON_GROUND in landed
    if estimator == "truth":  # (armed and flying offboard: with the onboard one it stays down)
        assert d.MAV_LANDED_STATE_IN_AIR in landed


def test_poll_encodes_foreign_arrays_as_float64() -> None:
    """A truth message with float32 arrays (not what parse_si gives): copied to float64, sent
    with their values."""
    core, link = _link("truth")
    dec = MavCodec(255, 190)
    z = np.zeros(3, dtype=np.float32)
    kinds = set()
    for k in range(60):
        t = k * 4000
        q = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)
        w = np.array([0.01 * k, 0, 0], np.float32)
        core.on_truth(HilStateQuaternion(t, q, w, z, z, z))
        core.on_sensor(HilSensor(t, np.array([0.0, 0.0, -9.81]), np.zeros(3), np.zeros(3),
                                 95000.0, 488.0, 15.0, 0x1FFF))
        for _, b in link.poll():
            kinds.add(_check(dec.parse(b)[0], core))
    assert {"ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU"} <= kinds


def test_poll_value_beyond_float32_is_inf() -> None:
    """A value beyond float32 is sent as +-inf (telemetry never raises)."""
    data = _sim_frames(30, 4000)
    core, link = _link("truth")
    rx = MavCodec(1, 1)
    for frame in data:
        truth, sensor = rx.parse_si(frame)
        core.on_truth(truth)
        core.on_sensor(sensor)
        link.poll()
    core.flight.observer.state_view[0] = 1e39  # LOCAL_POSITION_NED x
    out = []
    for _ in range(40):
        core.fs[0]["t_us"] += 4000  # (the clock on, without a frame)
        out.extend(link.poll())
    lp = [m for _, b in out for m in MavCodec(255, 190).parse(b)
          if m.get_type() == "LOCAL_POSITION_NED"]
    assert lp and all(m.x == math.inf for m in lp)
    req = link.telemetry.message(d.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert req is not None and MavCodec(255, 190).parse(req)[0].x == math.inf


def test_tel_layout_needs_the_controllers_views() -> None:
    _, link, _ = _fly("truth", _sim_frames(400, 4000))  # flying: nothing is all zeros
    ctrl = link.core.flight.controller
    tel, lay = _tel_layout(ctrl) or (None, None)
    assert tel is not None and lay is not None
    tel_d = ctrl.telemetry()
    assert np.all(tel_d["u"] != 0.0) and tel_d["ref_p_ned"][0] != 0.0
    ref = [tel[lay[0] + lay[1] * k + j] for j in range(3) for k in range(3)]
    assert ref == [*tel_d["ref_p_ned"], *tel_d["ref_v_ned"], *tel_d["ref_a_ned"]]
    assert wrap_pi(tel[lay[0] + 3 * lay[1]]) == tel_d["ref_yaw"]
    for name, i in (("ypr_desired", 2), ("ypr_rate_desired", 3), ("s", 4),
                    ("wind_moment_estimate_frd", 5), ("u", 6)):
        n = len(tel_d[name])
        assert tel[lay[i]:lay[i] + n].tolist() == tel_d[name].tolist(), name
    assert _tel_layout(object()) is None


def test_lite_kernel_leaves_ticks_with_other_streams_to_the_full_kernel() -> None:
    """The LOCAL_POSITION_NED-only kernel changes nothing when anything else is due."""
    _, link, _ = _fly("truth", _sim_frames(50, 4000))
    tel, iv = link.telemetry, link.intervals
    t = int(iv.sched[SCHED_NEXT, iv.slot(d.MAVLINK_MSG_ID_ATTITUDE)])  # ATTITUDE due
    before = iv.sched.copy()
    obs = link.core.flight.observer.state_view
    r = telemetry_lite_kernel(tel._ws, iv.sched, t, 0, t, obs, 0.0, 0.0, np.zeros(1))
    assert r[1] == -1 and np.array_equal(iv.sched, before)
    lpn = iv.slot(d.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    iv.sched[SCHED_NEXT, :] = 10**15  # (a throwaway link) only LOCAL_POSITION_NED due at t
    iv.sched[SCHED_NEXT, lpn] = t
    total, n, nb, _, _, _ = telemetry_lite_kernel(tel._ws, iv.sched, t, 7, t, obs, -1.0, 0.5,
                                                  np.zeros(1))
    lpn_iv = iv.interval_us(d.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    # the stream's next time: the next multiple of its interval (its grid)
    assert (n, nb) == (1, 0) and iv.sched[SCHED_NEXT, lpn] == (t // lpn_iv + 1) * lpn_iv
    ref = _ref(d.MAVLink_local_position_ned_message,
               [t // 1000, obs[0], obs[1], -1.0, obs[2], obs[3], 0.5], 7, 1, 1)
    assert bytes(tel._buf[:total]) == ref
