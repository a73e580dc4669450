"""The simulator's hold-until-armed test stand (``--no-ground``): the core, then one loopback run.

Without a ground plane the vehicle would free-fall from the first frame while the autopilot is
still disarmed; the stand holds it at its initial pose, at rest, until the first frame that is
integrated with the armed flag (lockstep: the frame whose reply first carries armed).
"""

from __future__ import annotations

import math
import random
import socket
import time

import numpy as np
import pytest
from procs import start, stop

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import HilActuatorControls, HilSensor, HilStateQuaternion, MavCodec
from protocols.ports import find_free_instance, simulator_port, truth_port
from protocols.vehicle import GRAVITY_M_S2, load_vehicle
from simulator.__main__ import build_parser
from simulator.core import SimulatorCore
from simulator.plant import Plant, PlantConfig
from simulator.sensors import SensorConfig

PAPER = load_vehicle("paper")
ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED
HOVER_CMD = math.sqrt(PAPER.hover_thrust_n / 4.0 / PAPER.rotor.thrust_coefficient) / (
    PAPER.rotor.max_speed
)
NO_GROUND = PlantConfig(ground=False)
DT_USEC = 4000  # 250 Hz


def _core(config: PlantConfig = NO_GROUND, **kw: object) -> SimulatorCore:
    kw.setdefault("rng", np.random.default_rng(7))
    return SimulatorCore(PAPER, config, SensorConfig.ideal(), imu_rate_hz=250.0,
                         **kw)  # type: ignore[arg-type]


def _reply(time_usec: int, cmd: float, armed: bool) -> HilActuatorControls:
    controls = np.zeros(16)
    controls[:4] = cmd
    return HilActuatorControls(time_usec, controls, ARMED if armed else 0, 1)


def _texts(core: SimulatorCore, gcs: MavCodec) -> list[str]:
    return [m.text for raw in core.truth_messages(core.time_usec) for m in gcs.parse(raw)
            if m.get_type() == "STATUSTEXT"]


def test_state_is_held_until_the_armed_reply_then_integrates_from_that_frame() -> None:
    core = _core()
    assert core.hold_until_armed and core.held
    x0 = core.plant.state
    gcs = MavCodec(255, 190)
    texts = _texts(core, gcs)
    assert texts[0].startswith("simulator started") and texts[1].startswith("on a stand")
    for k in range(25):  # disarmed, with a large command: nothing may move (it would climb)
        core.next_frame()
        assert core.apply_actuators(_reply(k * DT_USEC, 0.9, armed=False))
        np.testing.assert_array_equal(core.plant.state, x0)
        assert _texts(core, gcs) == []
    assert core.held and core.release_time_usec is None
    assert core.time_usec == 25 * DT_USEC and core.plant.t_s == pytest.approx(0.1)
    # the reply of frame 25 carries armed: that frame [0.1, 0.104) is integrated with it
    core.next_frame()
    assert core.apply_actuators(_reply(25 * DT_USEC, HOVER_CMD * 1.2, armed=True))
    assert not core.held and core.release_time_usec == 25 * DT_USEC
    ref = Plant(PAPER, NO_GROUND)
    ref.step(np.full(4, HOVER_CMD * 1.2), 0.004, True)
    np.testing.assert_array_equal(core.plant.state, ref.state)
    assert _texts(core, gcs) == ["stand released: armed at 0.100 s"]
    # released for good: a disarm later lets it fall (no ground, no stand)
    for _ in range(50):
        core.next_frame()
        assert core.apply_actuators(_reply(core.time_usec, 0.0, armed=False))
    assert not core.held and core.plant.v_ned[2] > 1.0
    assert _texts(core, gcs) == []


def test_held_frames_read_a_vehicle_at_rest_on_the_wire() -> None:
    core = _core()
    gcs = MavCodec(255, 190)
    for k in range(10):
        msgs = gcs.parse_si(bytes(core.datagram()))
        truth = [m for m in msgs if isinstance(m, HilStateQuaternion)][0]
        sensor = [m for m in msgs if isinstance(m, HilSensor)][0]
        assert truth.time_usec == sensor.time_usec == k * DT_USEC
        np.testing.assert_allclose(sensor.accel_frd_m_s2, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-5)
        np.testing.assert_allclose(truth.accel_frd_m_s2, [0.0, 0.0, -GRAVITY_M_S2], atol=1e-2)
        np.testing.assert_allclose(sensor.gyro_frd_rad_s, 0.0)
        np.testing.assert_allclose(truth.v_ned_m_s, 0.0)
        core.advance()  # real time: no reply at all, still held
    np.testing.assert_array_equal(core.plant.accel_ned, 0.0)


def test_default_is_on_only_without_ground_and_free_fall_without_the_stand() -> None:
    assert not _core(PlantConfig()).hold_until_armed  # the ground holds it already
    assert _core(PlantConfig(), hold_until_armed=True).held  # explicit: allowed
    core = _core(hold_until_armed=False)  # the old behaviour: falls while disarmed
    assert not core.held
    gcs = MavCodec(255, 190)
    assert not any(t.startswith("on a stand") for t in _texts(core, gcs))
    for _ in range(25):
        core.next_frame()
        core.apply_actuators(_reply(core.time_usec, 0.0, armed=False))
    assert core.plant.v_ned[2] == pytest.approx(GRAVITY_M_S2 * 0.1, rel=1e-6)


def test_cli_holds_by_default_with_no_ground_only() -> None:
    p = build_parser()
    assert p.parse_args(["--no-ground"]).hold is None  # None: the core decides (no ground)
    assert p.parse_args(["--no-ground", "--no-hold-until-armed"]).hold is False
    assert p.parse_args(["--hold-until-armed"]).hold is True
    assert p.parse_args([]).ground is True and p.parse_args([]).hold is None


def test_release_frame_and_bytes_agree_on_every_path() -> None:
    """A reply received as bytes (lockstep_reply), a decoded one (apply_actuators), real time
    (hold_actuators + advance): same release frame, same datagrams, same state."""
    ap = MavCodec(1, 1)
    arm_k = 17

    def reply(k: int) -> HilActuatorControls:  # as parsed from the wire (float32 controls)
        m = _reply(k * DT_USEC, HOVER_CMD * 1.1, armed=k >= arm_k)
        raw = ap.hil_actuator_controls(m.time_usec, list(m.controls), m.mode, 1)
        msg: HilActuatorControls = MavCodec(1, 25).parse_si(raw)[0]
        return msg

    cores = [_core(), _core(), _core(), _core()]
    frames: list[list[bytes]] = [[] for _ in cores]
    for k in range(40):
        for i, core in enumerate(cores):
            frames[i].append(bytes(core.datagram()))
            m = reply(k)
            if i == 0:
                raw = ap.hil_actuator_controls(m.time_usec, list(m.controls), m.mode, 1)
                core.rx_buffer[: len(raw)] = raw
                assert core.lockstep_reply(len(raw)) == 1
            elif i in (1, 2):
                assert core.apply_actuators(m)
            else:
                core.hold_actuators(m)
                core.advance()
    for i, core in enumerate(cores):
        assert core.release_time_usec == arm_k * DT_USEC, i
        assert frames[i] == frames[0], i
        np.testing.assert_array_equal(core.plant.state, cores[0].plant.state)
        assert core.plant.t_s == pytest.approx(0.16)
    assert cores[0].plant.p_ned[2] < 0.0  # climbing since the release


@pytest.mark.system
def test_process_no_ground_holds_until_armed_on_loopback() -> None:
    """``python -m simulator --no-ground``: truth positions stay put over disarmed replies and
    change after the first armed one; the release is announced on the truth link."""
    inst = find_free_instance(start=450 + random.randrange(300))
    truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    truth.bind(("127.0.0.1", truth_port(inst)))
    truth.settimeout(0.2)
    sim = start(["-m", "simulator", "--instance", str(inst), "--no-ground",
                       "--imu-rate", "250", "--sensors", "ideal", "--duration", "0.4"])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    dest = ("127.0.0.1", simulator_port(inst))
    codec = MavCodec(1, 1)
    controls = [0.9] * 4 + [0.0] * 12
    arm_usec = 40 * DT_USEC
    vz_by_t: dict[int, float] = {}
    try:
        deadline = time.monotonic() + 300.0  # (ends when the run does: bounds a dead one)
        got_frame = False
        while time.monotonic() < deadline and sim.poll() is None:
            if not got_frame:
                sock.sendto(codec.heartbeat(autopilot=dialect.MAV_AUTOPILOT_PX4), dest)
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            for m in codec.parse_si(data):
                if isinstance(m, HilStateQuaternion):
                    vz_by_t[m.time_usec] = float(m.v_ned_m_s[2])
                if isinstance(m, HilSensor):
                    got_frame = True
                    mode = ARMED if m.time_usec >= arm_usec else 0
                    sock.sendto(codec.hil_actuator_controls(m.time_usec, controls, mode, 1),
                                dest)
        assert stop(sim) == 0
        texts = []
        gcs = MavCodec(255, 190)
        while True:
            try:
                raw = truth.recv(65535)
            except TimeoutError:
                break
            texts += [m.text for m in gcs.parse(raw) if m.get_type() == "STATUSTEXT"]
    finally:
        sock.close()
        truth.close()
        stop(sim)
    assert len(vz_by_t) == 100  # 0.4 s at 250 Hz
    assert all(v == 0.0 for t, v in vz_by_t.items() if t <= arm_usec)  # held through t_arm
    assert vz_by_t[arm_usec + DT_USEC] < 0.0  # climbing from the frame after the armed reply
    assert "stand released: armed at 0.160 s" in texts


def test_liftoff_stand_holds_armed_idle_and_lets_go_when_thrust_lifts() -> None:
    core = _core(stand_release="liftoff")
    gcs = MavCodec(255, 190)
    assert core.held and "on a stand: held at rest until lift-off" in _texts(core, gcs)
    x0 = core.plant.state
    for k in range(20):  # armed at idle (below hover): the stand keeps holding
        core.next_frame()
        core.apply_actuators(_reply(k * DT_USEC, 0.1, armed=True))
        np.testing.assert_array_equal(core.plant.state[:13], x0[:13])
    assert core.held and _texts(core, gcs) == []
    core.next_frame()
    core.apply_actuators(_reply(20 * DT_USEC, HOVER_CMD * 1.2, armed=True))
    assert not core.held and core.release_time_usec == 20 * DT_USEC
    assert core.plant.v_ned[2] < 0.0
    assert _texts(core, gcs) == ["stand released: lift-off at 0.080 s"]
    for _ in range(100):  # no ground below: idle now means falling through z = 0
        core.next_frame()
        core.apply_actuators(_reply(core.time_usec, 0.1, armed=True))
    assert core.plant.p_ned[2] > 0.1 and not core.plant.on_ground
    assert _texts(core, gcs) == []
    with pytest.raises(ValueError, match="stand_release"):
        _core(stand_release="later")


def test_realtime_loop_paces_frames_and_takes_the_newest_controls() -> None:
    """``SimulatorLoop`` in real time against a fake autopilot thread on loopback: 50 frames of
    4 ms in about 0.2 s of wall time, and the armed controls received release the stand."""
    import threading

    from simulator.loop import LoopOptions, SimulatorLoop

    inst = find_free_instance(start=450 + random.randrange(300))
    core = _core()
    loop = SimulatorLoop(core, LoopOptions(instance=inst, realtime=True, duration_s=0.2))
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(0.05)
    dest = ("127.0.0.1", simulator_port(inst))
    codec = MavCodec(1, 1)
    done = threading.Event()
    seen: list[int] = []

    def autopilot() -> None:
        ap.sendto(codec.heartbeat(autopilot=dialect.MAV_AUTOPILOT_PX4), dest)
        while not done.is_set():
            try:
                data = ap.recv(65535)
            except OSError:
                continue
            for m in codec.parse_si(data):
                if isinstance(m, HilSensor):
                    seen.append(m.time_usec)
                    ap.sendto(codec.hil_actuator_controls(
                        m.time_usec, [HOVER_CMD * 1.2] * 4 + [0.0] * 12, ARMED, 0), dest)

    th = threading.Thread(target=autopilot, daemon=True)
    th.start()
    try:
        stats = loop.run()
    finally:
        done.set()
        th.join(2.0)
        loop.close()
        ap.close()
    assert stats.frames == 50 and core.time_usec == 200_000
    assert seen[:3] == [0, DT_USEC, 2 * DT_USEC]
    assert stats.wall_s > 0.19  # paced: at least 49 periods after t0 (lockstep: ~5 ms)
    assert not core.held and core.release_time_usec is not None
    assert core.release_time_usec <= 5 * DT_USEC  # the first reply arrives within a frame
    assert core.plant.v_ned[2] < 0.0


def test_a_crash_is_timed_and_in_the_summary_line() -> None:
    """Dropped from 5 m with the rotors off: touchdown at sqrt(2 h / g) = 1.0096 s, 9.9 m/s,
    a crash (over 2 m/s); its frame's time and reason end the simulator's summary line."""
    from simulator.loop import LoopStats

    core = _core(PlantConfig(ground=True, ground_z_ned_m=5.0), hold_until_armed=False)
    gcs = MavCodec(255, 190)
    texts: list[str] = []
    assert core.crash_time_usec is None
    for _ in range(400):
        core.next_frame()
        assert core.apply_actuators(_reply(core.time_usec, 0.0, armed=False))
        texts += _texts(core, gcs)
        if core.crash_time_usec is not None:
            break
    t_hit = math.sqrt(2.0 * 5.0 / GRAVITY_M_S2)
    assert core.crash_time_usec is not None
    assert abs(core.crash_time_usec * 1e-6 - t_hit) <= 2 * DT_USEC * 1e-6
    assert any(t.startswith("crash: hard landing") for t in texts), texts
    line = LoopStats(frames=core.frame_index, sim_s=core.time_usec * 1e-6,
                     wall_s=1.0).summary(core, False)
    assert f"CRASHED at {core.crash_time_usec * 1e-6:.3f} s (hard landing" in line, line
    assert "CRASHED" not in LoopStats(sim_s=1.0, wall_s=1.0).summary(_core(), False)
