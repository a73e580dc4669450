"""The real-time warm-up flies its throwaway core through what the real loop will meet."""

from __future__ import annotations

import pytest

from autopilot.loop import warm_up
from autopilot.state_machine import State
from autopilot.vehicle import AutopilotConfig
from protocols.vehicle import load_vehicle


@pytest.mark.parametrize("estimator", ["onboard", "truth"])
def test_warm_up_arms_flies_offboard_and_lands_through_the_gcs_link(estimator: str) -> None:
    core = warm_up(AutopilotConfig(load_vehicle("paper"), rate_hz=500, estimator=estimator))
    # arm + offboard (position, then attitude setpoints) + land went through the commands:
    # the controller ran on every tick from offboard on (40 offboard + 20 landing)
    assert core.state is State.LANDING and core.armed
    assert core.ctrl_ticks == 60
    assert core.queue.active is not None and core.queue.active.attitude_ypr is not None


@pytest.mark.parametrize("estimator", ["onboard", "truth"])
def test_lockstep_warm_up_flies_through_a_sim_link_and_leaves_the_loop_as_new(
        estimator: str) -> None:
    """The lockstep warm-up flies the same flight through a throwaway sim link (its socket
    pair and IO kernel); the loop's own core, link and counters are untouched."""
    from autopilot.loop import Loop, build_parser, linked_frames
    from autopilot.vehicle import AutopilotCore
    from protocols.ports import find_free_instance

    config = AutopilotConfig(load_vehicle("paper"), rate_hz=500, estimator=estimator)
    flown = warm_up(config, linked_frames)
    assert flown.state is State.LANDING and flown.ctrl_ticks == 60
    args = build_parser().parse_args(["--instance", str(find_free_instance()),
                                      "--estimator", estimator])
    lp = Loop(args, AutopilotCore(config))
    try:
        lp._warm_up_lockstep()
        st = lp.stats()
        assert (st["frames"], st["control_ticks"], st["bursts"], lp.sim.last_reply) == (
            0, 0, 0, b"")
        assert lp.core.t_us == -1 and lp.core.state is State.DISARMED
    finally:
        lp._on_exit()
