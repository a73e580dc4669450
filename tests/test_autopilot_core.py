"""AutopilotCore without sockets: frames from simulator.plant.Plant (+ sensor models) stepped
here, in lockstep, exactly as the simulator process would produce them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control import make_controller
from autopilot.core import FlightCore
from autopilot.state_machine import Do, Event, State
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from gcs.lab.scenarios import PAPER_DRAG_COEFFICIENT
from gcs.lab.trajectories import paper_helix
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_BARO,
    HIL_SENSOR_UPDATED_IMU,
    HIL_SENSOR_UPDATED_MAG,
    HilSensor,
    HilStateQuaternion,
)
from protocols.vehicle import load_vehicle
from simulator.plant import Plant, PlantConfig
from simulator.sensors import Fresh, SensorConfig, SensorSuite

PAPER = load_vehicle("paper").with_rotor_drag(PAPER_DRAG_COEFFICIENT)  # the paper's model
RATE = 250.0
DT_US = 4000


class FakeSim:
    """Plant + sensors -> (HilStateQuaternion, HilSensor) per frame; steps with the reply."""

    def __init__(self, vehicle=PAPER, ground: bool = True, p0=(0.0, 0.0, 0.0),
                 sensors: SensorConfig | None = None, seed: int = 0) -> None:
        self.plant = Plant(vehicle, PlantConfig(physics_rate_hz=1000.0, ground=ground), p_ned=p0)
        self.sensors = SensorSuite(sensors or SensorConfig.ideal(), np.random.default_rng(seed))
        self.k = 0

    @property
    def t_us(self) -> int:
        return self.k * DT_US

    def frame(self) -> tuple[HilStateQuaternion, HilSensor]:
        pl = self.plant
        t_us = self.t_us
        truth = HilStateQuaternion(t_us, pl.q_wxyz, pl.omega_frd, pl.p_ned, pl.v_ned,
                                   pl.specific_force_frd)
        s = self.sensors.sample(t_us * 1e-6, pl.p_ned, pl.v_ned, pl.q_wxyz, pl.omega_frd,
                                pl.specific_force_frd)
        fu = HIL_SENSOR_UPDATED_IMU
        if s.fresh & Fresh.MAG:
            fu |= HIL_SENSOR_UPDATED_MAG
        if s.fresh & Fresh.BARO:
            fu |= HIL_SENSOR_UPDATED_BARO
        sensor = HilSensor(t_us, s.accel_frd_m_s2, s.gyro_frd_rad_s, s.mag_frd_gauss,
                           s.abs_pressure_pa, s.pressure_alt_m, s.temperature_degc, fu)
        return truth, sensor

    def step(self, cmd: np.ndarray, armed: bool) -> None:
        self.plant.step(cmd, DT_US * 1e-6, armed)
        self.k += 1


def fly(core: AutopilotCore, sim: FakeSim, seconds: float, each=None) -> None:
    for _ in range(round(seconds * 1e6 / DT_US)):
        truth, sensor = sim.frame()
        core.on_truth(truth)
        assert core.classify(sensor.time_usec) == 0
        cmd, armed = core.on_sensor(sensor)
        if each is not None:
            each(core, sim)
        sim.step(cmd, armed)


def make(estimator: str = "truth") -> AutopilotCore:
    return AutopilotCore(AutopilotConfig(PAPER, rate_hz=RATE, estimator=estimator))


def command(core: AutopilotCore, event: Event, force: bool = False):
    out = core.supervisor.handle(event, core.t_s, core.facts(), force=force)
    core.apply_actions(out.actions)
    return out


def test_gamma_defaults_are_what_the_controller_uses() -> None:
    core = make()
    gamma = core.flight.controller.gamma  # type: ignore[attr-defined]
    assert core.params.get("EFL_GAMMA_P") == pytest.approx(gamma[0], rel=1e-6)
    assert gamma[0] == pytest.approx((0.5 * 8.0 * 1.2416) ** 2)
    assert core.params.get("EFL_ADAPTIVE") == 0


def test_arming_refused_without_sensors_then_accepted() -> None:
    core = make("onboard")
    out = command(core, Event.ARM)
    assert out.result != 0 and core.state is State.DISARMED
    sim = FakeSim()
    fly(core, sim, 1.0)  # the onboard estimator settles in 3 s: still refused
    assert command(core, Event.ARM).result != 0
    fly(core, sim, 2.5)
    assert core.facts().sensors_fresh
    assert command(core, Event.ARM).result == 0 and core.armed
    cmd, armed = core.on_sensor(sim.frame()[1])
    assert armed and np.allclose(cmd, 0.1)


def test_disarmed_commands_zero() -> None:
    core = make()
    sim = FakeSim()
    fly(core, sim, 0.1)
    assert not core.armed and np.all(core.rotor_cmd == 0.0)


def test_offboard_flight_matches_inprocess_runner() -> None:
    """A trajectory stamped from t0 flies exactly like gcs.lab.reproduce's loop from t = 0."""
    n = 750  # 3 s at 250 Hz
    # in-process reference (gcs/lab/reproduce.py's loop, no ground, truth measurements)
    ref_plant = Plant(PAPER, PlantConfig(physics_rate_hz=1000.0, ground=False))
    ref = FlightCore(make_controller("euler-fl", PAPER), PAPER)
    ref.reset(0.0, ref_plant.ypr, ref_plant.p_ned)
    ref_p = []
    for k in range(n):
        t = k / RATE
        mix = ref.step(t, 1.0 / RATE, ref_plant.ypr, ref_plant.ypr_rate, ref_plant.omega_frd,
                       ref_plant.p_ned[2], ref_plant.v_ned[2], paper_helix(t))
        ref_plant.step(mix.rotor_cmd, 1.0 / RATE)
        ref_p.append(ref_plant.p_ned)

    core = make()
    core.params.set("COM_OF_LOSS_T", 60.0)
    sim = FakeSim(ground=False)
    t0_us = 0  # the SITL vehicle must be at rest where the reference starts: arm at frame 0
    for k in range(n + 10):
        sp = paper_helix(k / RATE)
        assert core.queue.submit_local_ned(0, (t0_us + k * DT_US) // 1000, 1, 0,
                                           tuple(sp.p_ned), tuple(sp.v_ned), sp.yaw, 0.0)
    # setpoint 0 is "now" (stamp 0); the others are queued; the ground mode selects offboard
    truth, sensor = sim.frame()
    core.on_truth(truth)
    core.on_sensor(sensor, control=False)
    assert command(core, Event.SET_MODE_OFFBOARD).result == 0
    assert command(core, Event.ARM).result == 0 and core.state is State.FLYING
    core.control_tick()
    cmd = core.rotor_cmd.copy()
    sim.step(cmd, True)
    got = [sim.plant.p_ned]
    for _ in range(n - 1):
        truth, sensor = sim.frame()
        core.on_truth(truth)
        cmd, armed = core.on_sensor(sensor)
        sim.step(cmd, armed)
        got.append(sim.plant.p_ned)
    # time_boot_ms has 1 ms resolution; 4 ms frames are exact multiples, so identical.
    np.testing.assert_allclose(np.array(got), np.array(ref_p), atol=1e-9)
    assert core.state is State.FLYING


def test_offboard_hold_before_first_queued_setpoint_then_fly() -> None:
    core = make()
    sim = FakeSim(ground=True)
    fly(core, sim, 0.1)
    assert command(core, Event.ARM).result == 0
    assert command(core, Event.TAKEOFF).result == 0
    core.params.set("MIS_TAKEOFF_ALT", 1.0)
    fly(core, sim, 0.1)
    # queue a hover 1 m north stamped 1 s ahead; the stream is fresh from its stamp
    t_sp_ms = core.time_boot_ms + 1000
    ign_vel = 8 | 16 | 32 | 2048
    assert core.queue.submit_local_ned(core.t_us, t_sp_ms, 1, ign_vel, (1.0, 0.0, -1.0),
                                       (0, 0, 0), 0.0, 0.0)
    assert core.queue.queued == 1
    assert command(core, Event.SET_MODE_OFFBOARD).result == 0
    x_before = sim.plant.p_ned[0]
    fly(core, sim, 0.9)
    assert abs(sim.plant.p_ned[0] - x_before) < 1e-3  # holding, nothing active yet
    assert core.queue.active is None
    fly(core, sim, 0.2)
    assert core.queue.active is not None
    core.params.set("COM_OF_LOSS_T", 60.0)
    fly(core, sim, 12.0)
    p = sim.plant.p_ned
    assert abs(p[0] - 1.0) < 0.05 and abs(p[2] + 1.0) < 0.05


def test_setpoint_loss_holds_then_lands() -> None:
    core = make()
    core.params.set("COM_OBL_HOLD_T", 0.5)
    sim = FakeSim(ground=False, p0=(0.0, 0.0, -2.0))
    fly(core, sim, 0.004)
    core.home_z = 0.0
    assert core.queue.submit_local_ned(core.t_us, 0, 1, 8 | 16 | 32 | 2048, (0.0, 0.0, -2.0),
                                       (0, 0, 0), 0.0, 0.0)
    core.supervisor.state = State.HOLD  # airborne already (the test starts in the air)
    assert command(core, Event.SET_MODE_OFFBOARD).result == 0
    fly(core, sim, 1.1)  # COM_OF_LOSS_T = 1 s
    assert core.state is State.OFFBOARD_LOST
    fly(core, sim, 0.6)
    assert core.state is State.LANDING


def test_failsafe_on_sensor_timeout_and_recovery_after_restart() -> None:
    core = make()
    sim = FakeSim(ground=False, p0=(0.0, 0.0, -2.0))
    fly(core, sim, 0.1)
    core.supervisor.state = State.HOLD
    core.apply_actions((Do.HOLD_POSITION,))
    fly(core, sim, 0.5)
    core.on_sensor_timeout()
    assert core.state is State.FAILSAFE
    assert any("Failsafe" in s.text for s in core.drain_status_texts())
    hover = PAPER.hover_thrust_n
    assert core.u[0] == pytest.approx(0.92 * hover)
    # simulator restarted: time_usec from 0 again, vehicle resting on the ground
    sim2 = FakeSim(ground=True)
    truth, sensor = sim2.frame()
    assert core.classify(sensor.time_usec) == 3
    core.restart()
    core.on_truth(truth)
    core.on_sensor(sensor)
    assert core.state is State.LANDING  # sensor data back: land (state machine rule 5)
    sim2.step(core.rotor_cmd, core.armed)
    fly(core, sim2, 5.0)
    assert core.state is State.DISARMED
    assert core.params.get("COM_SENS_TO") == 0.5  # parameters kept


def test_landing_disarms() -> None:
    core = make()
    sim = FakeSim(ground=True)
    fly(core, sim, 0.1)
    core.params.set("MIS_TAKEOFF_ALT", 1.0)
    assert command(core, Event.ARM).result == 0
    assert command(core, Event.TAKEOFF).result == 0
    fly(core, sim, 14.0)
    assert core.state is State.HOLD, core.state
    assert abs(sim.plant.p_ned[2] + 1.0) < 0.1
    assert command(core, Event.LAND).result == 0
    fly(core, sim, 10.0)
    assert core.state is State.DISARMED
    assert sim.plant.on_ground and not sim.plant.crashed
    assert np.all(core.rotor_cmd == 0.0)


def test_gain_param_retunes_between_ticks_and_bad_gain_refused() -> None:
    core = make()
    from protocols.param_wire import REAL32

    out = core.handle_param_set("EFL_LAMBDA_P", 0.0, REAL32)
    assert not out.accepted and out.reply is not None and out.reply.value == 64.0
    out = core.handle_param_set("EFL_LAMBDA_P", 49.0, REAL32)
    assert out.accepted
    sim = FakeSim()
    fly(core, sim, 0.01)
    assert core.flight.controller.gains.lambda_p == 49.0  # type: ignore[attr-defined]
    out = core.handle_param_set("MDL_IZZ", 5.0, REAL32)  # Ix + Iy < Iz: impossible body
    assert not out.accepted


def test_attitude_setpoint_goes_straight_to_the_angle_law() -> None:
    core = make()
    sim = FakeSim(ground=False, p0=(0.0, 0.0, -5.0))
    fly(core, sim, 0.01)
    core.supervisor.state = State.HOLD
    core.params.set("COM_OF_LOSS_T", 60.0)
    roll = math.radians(5.0)
    q = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    hover_frac = PAPER.hover_thrust_n / (4 * PAPER.rotor.max_thrust_n)
    assert core.queue.submit_attitude(core.t_us, 0, 0, q, hover_frac)
    assert command(core, Event.SET_MODE_OFFBOARD).result == 0
    fly(core, sim, 3.0)
    assert sim.plant.ypr[2] == pytest.approx(roll, abs=1e-3)
    assert core.u[0] == pytest.approx(PAPER.hover_thrust_n, rel=1e-6)
