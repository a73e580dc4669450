"""Offboard entered on the ground: idle until a setpoint asks to climb, then the controller
starts at rest at that tick, so the flight after t0 does not depend on the wait before it."""

from __future__ import annotations

import numpy as np

from autopilot.state_machine import Event, State
from autopilot.vehicle import IDLE_CMD, TAKEOFF_TRIGGER_M, AutopilotConfig, AutopilotCore
from protocols.mavlink import HilSensor, HilStateQuaternion
from protocols.vehicle import load_vehicle

DT_US = 4000


# resting slightly tilted (an uneven ground): a controller running on the ground would
# integrate its moment estimate against the error
Q_TILTED = np.array([np.cos(0.005), np.sin(0.005), 0.0, 0.0])


def _frame(core: AutopilotCore, t_us: int) -> np.ndarray:
    z3 = np.zeros(3)
    core.on_truth(HilStateQuaternion(t_us, Q_TILTED.copy(), z3.copy(),
                                     z3.copy(), z3.copy(), np.array([0.0, 0.0, -9.81])))
    cmd, _ = core.on_sensor(HilSensor(t_us, np.array([0.0, 0.0, -9.81]), z3.copy(),
                                      np.array([0.21, 0.016, 0.43]), 95598.3, 488.0, 15.0,
                                      0x1FFF))
    return cmd.copy()


def _offboard_on_the_ground(wait_frames: int, rule: bool = True
                            ) -> tuple[AutopilotCore, int, list[np.ndarray]]:
    """Arm, enter offboard on a hold at the ground, wait, then a climb stamped at t0
    (``rule=False``: as if offboard had been entered in the air, the controller running)."""
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth",
                                         adaptive=True))
    core.params.set("COM_OF_LOSS_T", 60.0)
    t = DT_US
    for _ in range(50):
        _frame(core, t)
        t += DT_US
    core.queue.submit_local_ned(core.t_us, core.t_us // 1000, 1, 0, (0.0, 0.0, 0.0),
                                (0.0, 0.0, 0.0), 0.0, 0.0)
    for ev in (Event.ARM, Event.SET_MODE_OFFBOARD):
        core.apply_actions(core.supervisor.handle(ev, core.t_s, core.facts()).actions)
    assert core.state is State.FLYING
    core.ground_idle = core.ground_idle and rule
    idle = []
    for _ in range(wait_frames):
        idle.append(_frame(core, t))
        t += DT_US
    t0_ms = (t + 40_000) // 1000  # the trajectory starts 40 ms after the wait
    for k in range(100):
        core.queue.submit_local_ned(core.t_us, t0_ms + 20 * k, 1, 0,
                                    (0.01 * k, 0.0, -1.0 - 0.01 * k), (0.5, 0.0, -0.5), 0.2, 0.0)
    return core, t, idle


def test_idle_on_the_ground_until_a_climb_then_the_controller_runs() -> None:
    core, t, idle = _offboard_on_the_ground(100)
    assert all(np.array_equal(c, np.full(4, IDLE_CMD)) for c in idle)
    assert core.ctrl_ticks == 0  # nothing integrated against the ground
    cmds = []
    for _ in range(20):
        cmds.append(_frame(core, t))
        t += DT_US
    # 10 frames to t0 idle, then the climb: thrust well above idle
    assert all(np.array_equal(c, np.full(4, IDLE_CMD)) for c in cmds[:10])
    assert core.ctrl_ticks == 10 and np.all(cmds[-1] > 2 * IDLE_CMD)


def _after_t0(wait: int, rule: bool) -> np.ndarray:
    core, t, _ = _offboard_on_the_ground(wait, rule)
    cmds = []
    for _ in range(300):
        cmds.append(_frame(core, t))
        t += DT_US
    return np.array(cmds)


def test_the_flight_after_t0_does_not_depend_on_the_wait_before_it() -> None:
    np.testing.assert_array_equal(_after_t0(30, True), _after_t0(400, True))
    # the control experiment: a controller running through the wait makes it matter
    assert not np.array_equal(_after_t0(30, False), _after_t0(400, False))


def test_a_setpoint_near_the_ground_does_not_take_off() -> None:
    core, t, _ = _offboard_on_the_ground(10)
    core.queue.clear()
    core.queue.submit_local_ned(core.t_us, core.t_us // 1000 + 4, 1, 0,
                                (0.0, 0.0, -0.5 * TAKEOFF_TRIGGER_M), (0.0, 0.0, 0.0), 0.0, 0.0)
    for _ in range(50):
        cmd = _frame(core, t)
        t += DT_US
    assert np.array_equal(cmd, np.full(4, IDLE_CMD)) and core.ctrl_ticks == 0
