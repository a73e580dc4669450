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
