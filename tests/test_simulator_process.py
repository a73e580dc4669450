"""The simulator process: its pure core without sockets, then the real process on loopback."""

from __future__ import annotations

import math
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from protocols import units
from protocols.dialect import eulerfl as dialect
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_BARO,
    HIL_SENSOR_UPDATED_IMU,
    HIL_SENSOR_UPDATED_MAG,
    HilActuatorControls,
    HilSensor,
    HilStateQuaternion,
    MavCodec,
    WindMomentEstimate,
)
from protocols.ports import find_free_instance, simulator_port, truth_port
from protocols.vehicle import load_vehicle
from simulator.core import COMPONENT_ID, SimulatorCore
from simulator.plant import Plant, PlantConfig
from simulator.sensors import SensorConfig

REPO = Path(__file__).resolve().parents[1]
PAPER = load_vehicle("paper")
HOVER_CMD = math.sqrt(PAPER.hover_thrust_n / 4.0 / PAPER.rotor.thrust_coefficient) / (
    PAPER.rotor.max_speed
)
ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED
AP = MavCodec(1, 1)  # the fake autopilot's codec


def _core(imu_rate_hz: float = 250.0, **kw: object) -> SimulatorCore:
    kw.setdefault("rng", np.random.default_rng(3))
    return SimulatorCore(PAPER, PlantConfig(), SensorConfig.ideal(), imu_rate_hz=imu_rate_hz,
                         **kw)  # type: ignore[arg-type]


def _reply(time_usec: int, cmd: float = 0.7, armed: bool = True) -> HilActuatorControls:
    controls = np.zeros(16)
    controls[:4] = cmd
    return HilActuatorControls(time_usec, controls, ARMED if armed else 0, 1)


def _decode(frames: list[bytes]) -> list[object]:
    gcs = MavCodec(255, 190)
    return [m for f in frames for m in gcs.parse_si(f)]


# --- the core, no sockets --------------------------------------------------------------------


def test_first_frame_is_t0_with_three_messages_in_order() -> None:
    core = _core(gps=True)
    frames = core.next_frame()
    assert len(frames) == 3  # the first call makes every sensor fresh, GPS included
    msgs = _decode(frames)
    assert [type(m).__name__ for m in msgs] == ["HilStateQuaternion", "HilGps", "HilSensor"]
    assert all(m.time_usec == 0 for m in msgs)  # type: ignore[attr-defined]
    assert MavCodec(255, 190).parse(frames[0])[0].get_srcComponent() == COMPONENT_ID
    assert core.next_frame() == frames  # unchanged until the frame advances (the resend)
    assert [type(m).__name__ for m in _decode(_core().next_frame())] == [
        "HilStateQuaternion", "HilSensor"]  # no HIL_GPS without gps=True


def test_matching_reply_advances_exactly_one_dt_and_stale_ones_do_not() -> None:
    core = _core()
    ref = Plant(PAPER, PlantConfig())
    core.next_frame()
    assert not core.apply_actuators(_reply(4000))  # early (future) reply
    assert core.apply_actuators(_reply(0))
    ref.step(np.full(4, 0.7), 0.004, True)
    assert core.time_usec == 4000 and core.frame_index == 1
    np.testing.assert_array_equal(core.plant.state, ref.state)
    before = core.plant.state
    assert not core.apply_actuators(_reply(0))  # duplicate of the consumed reply
    core.next_frame()
    assert not core.apply_actuators(_reply(0))  # old
    assert core.time_usec == 4000
    np.testing.assert_array_equal(core.plant.state, before)
    assert core.stale_replies == 3
    # integer grid: after 250 frames sim time is exactly 1 s
    for _ in range(249):
        core.next_frame()
        assert core.apply_actuators(_reply(core.time_usec))
    assert core.time_usec == 1_000_000


def test_reply_armed_flag_and_controls_drive_the_plant() -> None:
    core = _core()
    core.next_frame()
    core.apply_actuators(_reply(0, cmd=0.9, armed=False))
    assert core.plant.rotor_speed_rad_s.tolist() == [0.0] * 4  # disarmed: motors off
    core.next_frame()
    core.apply_actuators(_reply(4000, cmd=0.9, armed=True))
    np.testing.assert_allclose(core.plant.rotor_speed_rad_s, 900.0)  # paper: no motor lag
    core.next_frame()
    core.apply_actuators(_reply(8000, cmd=math.nan))
    assert core.bad_controls == 1 and core.plant.rotor_speed_rad_s.tolist() == [0.0] * 4


def test_ideal_sensors_at_rest_on_the_wire() -> None:
    core = _core()
    (sensor,) = [m for m in _decode(core.next_frame()) if isinstance(m, HilSensor)]
    np.testing.assert_allclose(sensor.accel_frd_m_s2, [0.0, 0.0, -9.81], atol=1e-6)  # float32
    np.testing.assert_allclose(sensor.gyro_frd_rad_s, 0.0)
    np.testing.assert_allclose(sensor.mag_frd_gauss, SensorConfig().mag_field_ned_gauss,
                               atol=1e-7)
    assert sensor.abs_pressure_pa == pytest.approx(units.isa_pressure_pa(488.0), abs=0.01)
    assert sensor.pressure_alt_m == pytest.approx(488.0, abs=1e-4)
    assert sensor.fields_updated == (HIL_SENSOR_UPDATED_IMU | HIL_SENSOR_UPDATED_MAG
                                     | HIL_SENSOR_UPDATED_BARO)


def test_fields_updated_follow_the_sensor_rates() -> None:
    # 250 Hz frames: mag 100 Hz and baro 50 Hz on grids of sim time; GPS 10 Hz
    core = _core(gps=True)
    mag = baro = gps = 0
    n = 250
    for _ in range(n):
        msgs = _decode(core.next_frame())
        sensor = msgs[-1]
        assert isinstance(sensor, HilSensor)
        assert sensor.fields_updated & HIL_SENSOR_UPDATED_IMU == HIL_SENSOR_UPDATED_IMU
        assert sensor.fields_updated & ~(HIL_SENSOR_UPDATED_IMU | HIL_SENSOR_UPDATED_MAG
                                         | HIL_SENSOR_UPDATED_BARO) == 0
        mag += bool(sensor.fields_updated & HIL_SENSOR_UPDATED_MAG)
        baro += bool(sensor.fields_updated & HIL_SENSOR_UPDATED_BARO)
        gps += len(msgs) == 3
        if sensor.time_usec % 20_000 == 0:  # on the baro grid (every 5th frame)
            assert sensor.fields_updated & HIL_SENSOR_UPDATED_BARO
        core.apply_actuators(_reply(core.time_usec, cmd=0.0))
    assert (mag, baro, gps) == (100, 50, 10)  # one second of frames


def test_truth_messages_decode_to_the_plant_state() -> None:
    core = SimulatorCore(PAPER, PlantConfig(ground=False,
                                            disturbance_moment_frd_nm=(0.02, 0.03, 0.04)),
                         SensorConfig.ideal(), imu_rate_hz=250.0, rng=np.random.default_rng(0))
    gcs = MavCodec(255, 190)
    texts: list[str] = []
    states = winds = odometries = 0
    for _ in range(300):
        t = core.time_usec
        core.next_frame()
        for raw in core.truth_messages(t):
            for m in gcs.parse_si(raw):
                if isinstance(m, HilStateQuaternion):
                    states += 1
                    assert m.time_usec == t
                    x = core.plant.state
                    np.testing.assert_allclose(m.q_wxyz, x[6:10], atol=1e-7)
                    np.testing.assert_allclose(m.omega_frd_rad_s, x[10:13], atol=1e-7)
                    np.testing.assert_allclose(m.p_ned_m, x[0:3], atol=0.02)  # degE7 ~ 1.1 cm
                    np.testing.assert_allclose(m.v_ned_m_s, x[3:6], atol=0.005)  # cm/s
                elif isinstance(m, WindMomentEstimate):
                    winds += 1
                    assert np.isnan(m.estimate_frd_n_m).all()
                    np.testing.assert_allclose(m.truth_frd_n_m, [0.02, 0.03, 0.04], rtol=1e-6)
                elif m.get_type() == "ODOMETRY":  # the truth as float32, no degE7/mm steps
                    odometries += 1
                    assert m.time_usec == t
                    x = core.plant.state
                    np.testing.assert_allclose([m.x, m.y, m.z], x[0:3], atol=1e-6)
                    np.testing.assert_allclose([m.vx, m.vy, m.vz], x[3:6], atol=1e-6)
                    np.testing.assert_allclose(m.q, x[6:10], atol=1e-7)
                else:
                    texts.append(m.text)
        core.apply_actuators(_reply(t, cmd=0.8))  # climbs: states are not all zero
    assert core.plant.p_ned[2] < -0.1
    assert states == 120 and winds == 2  # 1.2 s: 100 Hz grid; 1 Hz at t = 0 and 1 s
    assert odometries == states
    assert texts[0].startswith("simulator started")


def test_takeoff_touchdown_and_crash_events() -> None:
    core = SimulatorCore(PAPER, PlantConfig(), SensorConfig.ideal(), imu_rate_hz=250.0)
    gcs = MavCodec(255, 190)

    def run(cmd: float, n: int) -> list[str]:
        out = []
        for _ in range(n):
            t = core.time_usec
            core.next_frame()
            out += [m.text for raw in core.truth_messages(t) for m in gcs.parse(raw)
                    if m.get_type() == "STATUSTEXT"]
            core.apply_actuators(_reply(t, cmd=cmd))
        return out

    assert run(0.8, 250)[1:] == ["takeoff"]
    events = run(0.0, 750)  # free fall from ~1.5 m: hits the ground faster than 2 m/s
    assert core.plant.crashed
    assert "".join(events).startswith("crash: hard landing")  # chunked (> 50 bytes)
    assert run(0.8, 10) == []  # frozen after the crash; frames keep coming
    assert core.time_usec == 1010 * 4000


# --- the real process on loopback ------------------------------------------------------------


def _start(instance: int, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "simulator", "--instance", str(instance), *args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )


class _FakeAutopilot:
    """Heartbeat, then a hover HIL_ACTUATOR_CONTROLS for every HIL_SENSOR."""

    def __init__(self, instance: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.dest = ("127.0.0.1", simulator_port(instance))
        self.codec = MavCodec(1, 1)
        self.controls = [HOVER_CMD] * 4 + [0.0] * 12
        self.sensor_times: list[int] = []

    def serve(self, until: float, stop_after: int | None = None) -> None:
        hb = self.codec.heartbeat(autopilot=dialect.MAV_AUTOPILOT_PX4)
        last_hb = 0.0
        while time.monotonic() < until:
            if not self.sensor_times and time.monotonic() - last_hb > 0.2:
                self.sock.sendto(hb, self.dest)
                last_hb = time.monotonic()
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for m in self.codec.parse_si(data):
                if isinstance(m, HilSensor):
                    self.sensor_times.append(m.time_usec)
                    self.sock.sendto(self.codec.hil_actuator_controls(
                        m.time_usec, self.controls, ARMED, 1), self.dest)
            if stop_after is not None and len(self.sensor_times) >= stop_after:
                return


def _instance() -> int:
    return find_free_instance(start=40 + random.randrange(400))


@pytest.mark.system
def test_process_runs_250_frames_then_exits_0() -> None:
    inst = _instance()
    truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    truth.bind(("127.0.0.1", truth_port(inst)))
    truth.settimeout(0.5)
    proc = _start(inst, "--duration", "1", "--imu-rate", "250", "--sensors", "ideal")
    ap = _FakeAutopilot(inst)
    try:
        # (the bounds only bound a dead process: the simulator loads its kernels first)
        ap.serve(until=time.monotonic() + 300.0, stop_after=250)
        rc = proc.wait(timeout=120.0)
        out, err = proc.communicate()
        assert rc == 0, err.decode()
        # each frame once, in order; a frame the fake answered later than the resend timeout
        # (50 ms of wall: a starved test process) came again, the same
        times = ap.sensor_times
        assert all(a <= b for a, b in zip(times, times[1:], strict=False)), times
        assert sorted(set(times)) == [k * 4000 for k in range(250)]
        summary = out.decode().strip()
        assert "1.000 s sim, 250 frames" in summary and len(summary.splitlines()) == 1
        first = MavCodec(255, 190).parse(truth.recv(65535))
        assert first[0].get_type() == "STATUSTEXT"
        assert first[0].text.startswith("simulator started")
    finally:
        truth.close()
        ap.sock.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.system
def test_process_sigterm_mid_run_exits_cleanly() -> None:
    inst = _instance()
    proc = _start(inst, "--imu-rate", "250", "--sensors", "ideal")
    ap = _FakeAutopilot(inst)
    try:
        ap.serve(until=time.monotonic() + 300.0, stop_after=50)
        assert len(ap.sensor_times) >= 50
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=120.0)  # (a generous bound for a loaded machine)
        out, err = proc.communicate()
        assert rc == 0, err.decode()
        assert "frames" in out.decode()
        # the port is free again: restartable
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", simulator_port(inst)))
        s.close()
    finally:
        ap.sock.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.system
def test_bad_options_exit_2_with_one_line() -> None:
    for args in (["--vehicle", "no-such.toml"], ["--imu-rate", "nan"], ["--truth-rate", "-1"]):
        r = subprocess.run([sys.executable, "-m", "simulator", *args], cwd=REPO,
                           capture_output=True, timeout=120)  # (the interpreter and numba load)
        assert r.returncode == 2
        assert len(r.stderr.decode().strip().splitlines()) == 1, r.stderr


@pytest.mark.system
@pytest.mark.parametrize("option,value,valid", [
    ("--duration", "1e308", "(0, 1e+07] s"),
    ("--duration", "1e9", "(0, 1e+07] s"),
    ("--imu-rate", "1e-9", "[1, 1000] Hz"),
    ("--truth-rate", "1e308", "(0, 1e+06] Hz"),
    ("--physics-rate", "1e308", "[1, 100000] Hz"),
    ("--speed-factor", "1e308", "(0, 10000] x"),
    ("--resend-timeout", "1e308", "[0.0001, 60] s"),
])
def test_out_of_range_options_exit_2_naming_the_valid_range(option: str, value: str,
                                                              valid: str) -> None:
    """Refused before anything starts (a generous timeout: the interpreter and numba load)."""
    r = subprocess.run([sys.executable, "-m", "simulator", option, value], cwd=REPO,
                       capture_output=True, timeout=120)
    err = r.stderr.decode().strip()
    assert r.returncode == 2, err
    assert len(err.splitlines()) == 1 and option in err and valid in err, err


def test_a_long_flight_keeps_bounded_memory() -> None:
    """Frames 2000..6000 of a lockstep flight (truth link, events, sensor refills included)
    allocate nothing that stays: what the core holds does not grow with the frames flown."""
    import tracemalloc

    core = _core(gps=True)
    ap = MavCodec(1, 1)

    def fly(n: int) -> None:
        for _ in range(n):
            core.datagram()
            core.truth_messages(core.time_usec)
            reply = ap.hil_actuator_controls(core.time_usec, [0.0] * 16, 0, 1)
            core.rx_buffer[:len(reply)] = reply
            assert core.lockstep_reply(len(reply)) == 1

    fly(2000)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        fly(4000)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 64 * 1024, grown
