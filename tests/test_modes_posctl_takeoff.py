"""Position mode takes off with the throttle stick, PX4's way: armed on the ground in POSCTL,
the up stick above 65 % throttle (``TAKEOFF_STICK_UP``) takes off at the climb rate the stick
commands (MPC_Z_VEL_MAX_UP at full stick); at the centre the motors idle on the ground and, in
the air, the altitude holds. The supervisor's rows, then a flight in process through
MANUAL_CONTROL messages (the frame kernels and the paper's controller against the simulator)."""

from __future__ import annotations

import pytest

from autopilot.manual import TAKEOFF_STICK_UP, sticks_from_manual_control
from autopilot.state_machine import ACCEPTED, Do, Event, Facts, Mode, State, Supervisor, step
from protocols.dialect import eulerfl as mav
from protocols.px4_modes import MainMode

GROUND = Facts(manual_fresh=True)
CLIMB = Facts(manual_fresh=True, manual_climb=True)


def test_arming_keeps_position_mode_selected_on_the_ground() -> None:
    out, gm = step(State.DISARMED, Event.ARM, GROUND, ground_mode=Mode.POSCTL)
    assert out.state is State.ARMED_IDLE and out.accepted and gm is Mode.POSCTL
    out, gm = step(State.DISARMED, Event.ARM, GROUND, ground_mode=Mode.HOLD)
    assert out.state is State.ARMED_IDLE and gm is Mode.HOLD


def test_throttle_up_in_position_mode_takes_off() -> None:
    sup = Supervisor(state=State.ARMED_IDLE, ground_mode=Mode.POSCTL)
    assert sup.poll(1.0, GROUND) == []  # centred: idle on the ground
    (out,) = sup.poll(2.0, CLIMB)
    assert out.result == ACCEPTED and out.state is State.POSCTL
    assert Do.MANUAL_TAKEOFF in out.actions


@pytest.mark.parametrize(("state", "mode", "facts"), [
    (State.ARMED_IDLE, Mode.HOLD, CLIMB),  # another ground mode: the sticks do nothing
    (State.ARMED_IDLE, Mode.POSCTL, Facts(manual_climb=True)),  # sticks not fresh
    (State.ARMED_IDLE, Mode.POSCTL, Facts(sensors_fresh=False, manual_fresh=True,
                                          manual_climb=True)),
    (State.DISARMED, Mode.POSCTL, CLIMB),
])
def test_no_takeoff_without_all_of_its_conditions(state: State, mode: Mode,
                                                  facts: Facts) -> None:
    sup = Supervisor(state=state, ground_mode=mode)
    assert Event.MANUAL_TAKEOFF not in sup.pending_events(1.0, facts)


def test_the_takeoff_threshold_is_65_percent_throttle() -> None:
    up = [sticks_from_manual_control(0, 0, z, 0)[2] for z in (640, 660)]  # type: ignore[index]
    assert up[0] < TAKEOFF_STICK_UP < up[1]


def test_posctl_throttle_takeoff_in_process() -> None:
    """POSCTL selected on the ground (sticks streaming), armed: centred throttle idles on the
    ground; full throttle takes off, the hold point rising at MPC_Z_VEL_MAX_UP (3 m/s) until
    the leash holds it POSCTL_LEASH_M above the vehicle (the paper's controller follows through
    its reference filter); centred again, the hold point stays and the altitude holds. Then
    the other order: armed first, POSCTL selected, throttle up."""
    from test_mission_flight import Flight

    cf, posctl = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MainMode.POSCTL)

    def sticks(f: Flight, z: int, seconds: float) -> None:
        for _ in range(round(seconds / 0.1)):  # MANUAL_CONTROL at 10 Hz
            f.send(mav.MAVLink_manual_control_message, 1, 0, 0, z, 0, 0, *[0] * 10)
            f.run(0.1)

    f = Flight()
    f.run(0.5)
    r = f.core.fs[0]
    sticks(f, 500, 0.1)
    assert f.command(mav.MAV_CMD_DO_SET_MODE, cf, posctl, 0) == mav.MAV_RESULT_ACCEPTED
    assert f.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    sticks(f, 500, 0.5)
    assert f.core.state is State.ARMED_IDLE and f.core.supervisor.ground_mode is Mode.POSCTL
    sticks(f, 600, 0.5)  # above the centre but below 65 %: still on the ground
    assert f.core.state is State.ARMED_IDLE and f.sim.plant.p_ned[2] > -0.01
    sticks(f, 1000, 0.5)
    assert f.core.state is State.POSCTL
    assert float(r["hold_p"][2]) == pytest.approx(float(r["home_z"]) - 3.0 * 0.5, abs=0.02)
    sticks(f, 1000, 3.5)
    assert float(r["hold_p"][2]) < float(f.core.flight.meas.p_ned[2]) - 1.9  # (the leash)
    assert -float(f.sim.plant.p_ned[2]) > 0.3  # off the ground and climbing
    sticks(f, 500, 1.0)
    z_hold = float(r["hold_p"][2])
    z1 = float(f.sim.plant.p_ned[2])
    sticks(f, 500, 1.0)
    assert float(r["hold_p"][2]) == z_hold  # centred: the hold point stays
    assert abs(float(f.sim.plant.p_ned[2]) - z1) < 0.5  # the vehicle closing on it

    f = Flight()
    f.run(0.5)
    r = f.core.fs[0]
    sticks(f, 500, 0.1)
    assert f.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert f.core.supervisor.ground_mode is Mode.HOLD
    assert f.command(mav.MAV_CMD_DO_SET_MODE, cf, posctl, 0) == mav.MAV_RESULT_ACCEPTED
    sticks(f, 1000, 0.1)  # (the first message past 65 % takes off)
    assert f.core.state is State.POSCTL and float(r["hold_p"][2]) < float(r["home_z"])
