"""The autopilot's per-frame fast paths give the same numbers and bytes as the plain forms."""

from __future__ import annotations

import numpy as np

from autopilot.commands import MessageIntervals, _t_us
from autopilot.estimator import STATUS_HEALTHY, STATUS_INITIALIZED, StateEstimator
from autopilot.gcs_link import GcsLink
from autopilot.state_machine import Event, State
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
    """MessageIntervals.due without the early-out (the plain form)."""
    out = []
    for msg_id, iv in intervals.items():
        nxt = next_us.get(msg_id, t)
        if t >= nxt:
            out.append(msg_id)
            nxt += iv
            next_us[msg_id] = nxt if nxt > t else t + iv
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


def test_supervisor_poll_only_on_change_gives_the_same_flight() -> None:
    """Skipping polls whose state and facts did not change (the fast path) against polling on
    every frame: the same states at the same frames through setpoint loss, hold and landing."""

    def run(force_poll: bool) -> list[tuple[int, State, tuple[float, ...]]]:
        core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
        core.params.set("COM_OF_LOSS_T", 0.5)
        core.params.set("COM_OBL_HOLD_T", 1.0)
        log = []
        _frames(core, None, 10)
        core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.0, 0.0, -1.0), (0, 0, 0), 0, 0)
        for ev in (Event.SET_MODE_OFFBOARD, Event.ARM):
            core.apply_actions(core.supervisor.handle(ev, core.t_s, core.facts()).actions)
        for k in range(1500):
            if force_poll:
                core._polled = None
            _frames(core, None, 1, 40_000 + k * 4000)
            log.append((core.t_us, core.state, tuple(core.rotor_cmd.tolist())))
        return log

    fast, plain = run(False), run(True)
    assert fast == plain
    states = [s for _, s, _ in fast]
    assert State.OFFBOARD_LOST in states and State.LANDING in states
