"""Position mode (PX4 POSCTL) driven by MANUAL_CONTROL: the stick decoding, the compiled
kernel that moves the hold point (values by hand), the supervisor's rows (stick stream needed,
lost -> HOLD), the PX4 mode on the wire, and a flight in process through the frame kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import frame as fr
from autopilot.gcs_link import GcsLink
from autopilot.manual import AXIS_UNUSED, sticks_from_manual_control
from autopilot.mode_map import decode_do_set_mode, heartbeat_mode, px4_mode
from autopilot.offboard import SetpointQueue
from autopilot.state_machine import (
    ACCEPTED,
    TEMPORARILY_REJECTED,
    Event,
    Facts,
    Mode,
    State,
    Supervisor,
    step,
)
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.dialect import eulerfl as mav
from protocols.px4_modes import F_MANUAL, MainMode, decode_custom_mode
from protocols.vehicle import load_vehicle

DT = 0.004  # s, the 250 Hz control tick
LIMITS = (5.0, 3.0, 1.0, math.radians(150.0))  # the parameters' defaults


# --- sticks ----------------------------------------------------------------------------------

@pytest.mark.parametrize(("xyzr", "sticks"), [
    ((0, 0, 500, 0), (0.0, 0.0, 0.0, 0.0)),
    ((500, -250, 1000, 1000), (0.5, -0.25, 1.0, 1.0)),
    ((-1000, 1000, 0, -500), (-1.0, 1.0, -1.0, -0.5)),
    ((0, 0, -1000, 0), (0.0, 0.0, -1.0, 0.0)),  # (z below 0: full descent, as 0)
    ((AXIS_UNUSED, 0, AXIS_UNUSED, AXIS_UNUSED), (0.0, 0.0, 0.0, 0.0)),
])
def test_manual_control_axes(xyzr: tuple[int, ...], sticks: tuple[float, ...]) -> None:
    assert sticks_from_manual_control(*xyzr) == sticks


@pytest.mark.parametrize("xyzr", [(1001, 0, 500, 0), (0, -1001, 500, 0), (0, 0, 1200, 0),
                                  (0, 0, 500, -32768), (math.nan, 0, 500, 0),
                                  (0, 0, math.inf, 0)])
def test_out_of_range_or_nan_sticks_are_refused(xyzr: tuple[float, ...]) -> None:
    assert sticks_from_manual_control(*xyzr) is None


# --- the kernel ------------------------------------------------------------------------------

def _posctl_record(sticks: tuple[float, ...], yaw: float = 0.0) -> np.ndarray:
    fs = fr.new_frame_state(4000)
    r = fs[0]
    r["state"] = fr.S_POSCTL
    r["dt_s"] = DT
    r["man_sticks"][:] = sticks
    r["man_limits"][:] = LIMITS
    r["hold_p"][:] = (10.0, -4.0, -5.0)
    r["hold_yaw"] = yaw
    r["home_z"] = 0.0
    return fs


def _ticks(fs: np.ndarray, n: int, follow: bool = True) -> None:
    """``n`` ticks of frame_select; the vehicle (``nav_p``) on the hold point when
    ``follow``, else still at its start."""
    q = SetpointQueue()
    nav = fs[0]["hold_p"].copy()
    for _ in range(n):
        if follow:
            nav[:] = fs[0]["hold_p"]
        fr.frame_select(fs, q.state, q.stamps, q.rows, nav)


def test_centred_sticks_hold_position() -> None:
    fs = _posctl_record((0.0, 0.0, 0.0, 0.0), yaw=0.7)
    _ticks(fs, 250)
    r = fs[0]
    assert tuple(r["sp_p"]) == (10.0, -4.0, -5.0) and tuple(r["sp_v"]) == (0.0, 0.0, 0.0)
    assert r["sp_yaw"] == 0.7 and r["sp_yaw_rate"] == 0.0


def test_half_forward_stick_for_one_second_moves_the_hold_point_2_5_m() -> None:
    """x = +500: 0.5 x MPC_VEL_MANUAL (5 m/s) = 2.5 m/s forward; 250 ticks of 4 ms = 1 s."""
    fs = _posctl_record((0.5, 0.0, 0.0, 0.0))
    _ticks(fs, 250)
    r = fs[0]
    assert r["sp_p"] == pytest.approx((12.5, -4.0, -5.0), abs=1e-9)
    assert r["sp_v"] == pytest.approx((2.5, 0.0, 0.0))


def test_forward_and_right_follow_the_heading() -> None:
    """Heading east (yaw 90 deg): forward is east, right is south."""
    fs = _posctl_record((0.5, 0.2, 0.0, 0.0), yaw=math.pi / 2)
    _ticks(fs, 250)
    assert fs[0]["sp_p"] == pytest.approx((10.0 - 1.0, -4.0 + 2.5, -5.0), abs=1e-9)


def test_up_and_yaw_sticks() -> None:
    """z = 750 (up 0.5): 1.5 m/s climb; r = +100: 15 deg/s."""
    fs = _posctl_record((0.0, 0.0, 0.5, 0.1))
    _ticks(fs, 250)
    r = fs[0]
    assert r["sp_p"][2] == pytest.approx(-6.5, abs=1e-9) and r["sp_v"][2] == -1.5
    assert r["sp_yaw"] == pytest.approx(math.radians(15.0), abs=1e-9)
    fs = _posctl_record((0.0, 0.0, -1.0, 0.0))  # full down: 1 m/s
    _ticks(fs, 250)
    assert fs[0]["sp_p"][2] == pytest.approx(-4.0, abs=1e-9)


def test_the_hold_point_stays_on_a_leash_and_above_home() -> None:
    fs = _posctl_record((1.0, 0.0, 0.0, 0.0))
    _ticks(fs, 250, follow=False)  # a vehicle that does not move: 5 m commanded, 2 m kept
    assert fs[0]["sp_p"] == pytest.approx((10.0 + fr.POSCTL_LEASH_M, -4.0, -5.0))
    fs = _posctl_record((0.0, 0.0, -1.0, 0.0))
    fs[0]["hold_p"][2] = -0.5
    _ticks(fs, 250)
    assert fs[0]["sp_p"][2] == 0.0 and fs[0]["sp_v"][2] == 0.0


# --- supervisor and modes --------------------------------------------------------------------

def test_posctl_needs_the_stick_stream_and_holds_when_it_stops() -> None:
    air = Facts(landed=False)
    out, _ = step(State.HOLD, Event.SET_MODE_POSCTL, air)
    assert out.result == TEMPORARILY_REJECTED and out.state is State.HOLD
    sticks = Facts(landed=False, manual_fresh=True)
    out, _ = step(State.HOLD, Event.SET_MODE_POSCTL, sticks)
    assert out.accepted and out.state is State.POSCTL
    sup = Supervisor(state=State.POSCTL)
    assert sup.poll(1.0, sticks) == []
    (lost,) = sup.poll(2.0, air)
    assert lost.state is State.HOLD and sup.state is State.HOLD
    out, gm = step(State.DISARMED, Event.SET_MODE_POSCTL, Facts(manual_fresh=True))
    assert out.result == ACCEPTED and out.state is State.DISARMED and gm is Mode.POSCTL


def test_posctl_on_the_wire() -> None:
    assert px4_mode(State.POSCTL) == (MainMode.POSCTL, 0)
    base, custom = heartbeat_mode(State.POSCTL)
    assert decode_custom_mode(custom) == (MainMode.POSCTL, 0) and base & F_MANUAL
    assert decode_do_set_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MainMode.POSCTL, 0) \
        is Mode.POSCTL
    assert decode_do_set_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MainMode.POSCTL, 1) is None


def test_manual_control_messages_counted_when_refused() -> None:
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator="truth"))
    link = GcsLink(core)
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs.robust_parsing = True
    link.handle(mav.MAVLink_manual_control_message(1, 0, 0, 1500, 0, 0).pack(gcs), "gcs")
    assert core.manual_refused == 1 and not core.facts().manual_fresh
    link.handle(mav.MAVLink_manual_control_message(1, 500, 0, 500, 0, 0).pack(gcs), "gcs")
    assert core.manual_refused == 1
    assert tuple(core.fs[0]["man_sticks"]) == (0.5, 0.0, 0.0, 0.0)
    link.handle(mav.MAVLink_manual_control_message(2, 0, 0, 500, 0, 0).pack(gcs), "gcs")
    assert tuple(core.fs[0]["man_sticks"]) == (0.5, 0.0, 0.0, 0.0)  # (another vehicle's)


# --- flown in process (the frame kernels and the paper's controller against the simulator) ---

def test_posctl_flight_in_process() -> None:
    """Arm, take off, POSCTL once climbing (refused before the sticks stream), 1 s of up stick
    then 2 s of x = +200 (1 m/s north: the hold point 2 m on), centred sticks: the hold point
    stays where it went and the vehicle flies to it; the sticks stop: HOLD."""
    from test_mission_flight import Flight

    f = Flight()
    f.run(0.5)
    assert f.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert f.command(mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    f.run(1.0)
    cf, posctl = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MainMode.POSCTL)
    assert f.command(mav.MAV_CMD_DO_SET_MODE, cf, posctl, 0) == mav.MAV_RESULT_TEMPORARILY_REJECTED

    def sticks(x: int, z: int, seconds: float) -> None:
        for _ in range(round(seconds / 0.1)):  # MANUAL_CONTROL at 10 Hz
            f.send(mav.MAVLink_manual_control_message, 1, x, 0, z, 0, 0, *[0] * 10)
            f.run(0.1)

    sticks(0, 500, 0.1)
    assert f.command(mav.MAV_CMD_DO_SET_MODE, cf, posctl, 0) == mav.MAV_RESULT_ACCEPTED
    assert f.core.state is State.POSCTL
    z0 = float(f.core.fs[0]["hold_p"][2])
    sticks(0, 750, 1.0)  # up 0.5: 1.5 m/s (the leash holds it within 2 m of the vehicle)
    assert z0 - float(f.core.fs[0]["hold_p"][2]) == pytest.approx(1.5, abs=0.01)
    p0 = f.core.fs[0]["hold_p"].copy()
    sticks(200, 500, 2.0)
    moved = f.core.fs[0]["hold_p"] - p0
    assert moved == pytest.approx((2.0, 0.0, 0.0), abs=0.01)
    north0 = float(f.sim.plant.p_ned[0])
    sticks(0, 500, 2.0)
    assert np.array_equal(f.core.fs[0]["hold_p"], p0 + moved)  # centred: held
    assert float(f.sim.plant.p_ned[0]) > north0 + 0.3  # flying to it
    f.run(1.0)  # no MANUAL_CONTROL for 1 s > COM_RC_LOSS_T (0.5 s)
    assert f.core.state is State.HOLD
