"""The autopilot's compiled frame (autopilot.frame) as the loop meets it: the control deadline,
what a frame that is not the plain lockstep datagram does, and the IO kernel that flies frames
in a row (autopilot.sim_io.fly_frames) on a socket pair."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from autopilot import frame as fr
from autopilot import sim_io
from autopilot.state_machine import Event, State
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import udp_io
from protocols.mavlink import MavCodec
from protocols.vehicle import load_vehicle

Q = [1.0, 0.0, 0.0, 0.0]
Z3 = [0.0, 0.0, 0.0]


def _datagram(sim: MavCodec, t_us: int) -> bytes:
    return (sim.hil_state_quaternion(t_us, Q, Z3, [0.0, 0.0, -1.0], Z3, [0.0, 0.0, -9.81])
            + sim.hil_sensor(t_us, [0.0, 0.0, -9.81], Z3, [0.21, 0.016, 0.43], 95000.0, 488.0,
                             15.0, 0x1FFF))


def _flying(rate_hz: float = 250.0) -> AutopilotCore:
    """A truth-estimator core armed and offboard on a climb setpoint, after a few frames."""
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), rate_hz=rate_hz,
                                         estimator="truth"))
    core.params.set("COM_OF_LOSS_T", 60.0)
    sim = MavCodec(1, 25)
    for k in range(5):
        _take(core, _datagram(sim, k * 2000))
    core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.0, 0.0, -2.0), (0, 0, 0), 0, 0)
    for ev in (Event.ARM, Event.SET_MODE_OFFBOARD):
        core.apply_actions(core.supervisor.handle(ev, core.t_s, core.facts()).actions)
    assert core.state is State.FLYING
    return core


def _take(core: AutopilotCore, data: bytes) -> int:
    core.rx[:len(data)] = np.frombuffer(data, np.uint8)
    return core.lockstep_frame(core.rx, len(data))


def test_the_controller_runs_at_its_deadlines_and_the_reply_holds_between() -> None:
    """Frames at 500 Hz, control at 250 Hz: the controller runs on every other frame (the
    first frame at or after each deadline), and each frame is answered with the commands
    held since the last tick."""
    core = _flying(250.0)
    sim = MavCodec(1, 25)
    ticked, cmds = [], [core.rotor_cmd.copy()]
    for k in range(10, 30):
        ticks = core.ctrl_ticks
        assert _take(core, _datagram(sim, k * 2000)) > 0
        ticked.append(core.ctrl_ticks - ticks)
        cmds.append(core.rotor_cmd.copy())
    assert ticked in ([1, 0] * 10, [0, 1] * 10)
    for i, t in enumerate(ticked):
        assert np.array_equal(cmds[i + 1], cmds[i]) == (t == 0)


def test_a_frame_that_is_not_the_plain_datagram_changes_nothing() -> None:
    core = _flying()
    sim = MavCodec(1, 25)
    assert _take(core, _datagram(sim, 40_000)) > 0
    before = core.fs.copy()
    for data in (_datagram(sim, 40_000), _datagram(sim, 36_000),  # a duplicate, an older one
                 _datagram(sim, 44_000)[:-1],  # cut short
                 sim.hil_sensor(48_000, [0.0, 0.0, -9.81], Z3, Z3, 95000.0, 488.0, 15.0, 0)):
        assert _take(core, data) == 0
        assert core.fs.tobytes() == before.tobytes()


def test_replies_carry_the_frame_time_armed_flag_and_a_running_sequence() -> None:
    core = _flying()
    sim = MavCodec(1, 25)
    rx = MavCodec(1, 1)
    seqs = []
    for k in range(10, 15):
        n = _take(core, _datagram(sim, k * 4000))
        (msg,) = rx.parse(core.tx[:n].tobytes())
        assert msg.time_usec == k * 4000 and msg.mode & 128 and msg.flags == 1
        seqs.append(msg.get_seq())
    assert seqs == [(seqs[0] + i) & 0xFF for i in range(5)]


@pytest.mark.skipif(not udp_io.AVAILABLE, reason="needs the C socket calls (protocols.udp_io)")
def test_fly_frames_answers_each_frame_and_leaves_an_event_to_python() -> None:
    """Datagrams queued on a socket pair: the IO kernel answers each with its frame's reply
    until a frame needs Python (here: landing requested between frames makes the supervisor
    poll), which it leaves undone (its code in ``BK_CODE``) for ``AutopilotCore.resume``."""
    core = _flying()
    sim = MavCodec(1, 25)
    for k in range(5, 10):  # (the first frames offboard: the supervisor polls, the climb starts)
        assert _take(core, _datagram(sim, k * 4000)) > 0
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        a.settimeout(0.5)
        for k in range(10, 20):
            b.send(_datagram(sim, k * 4000))
        bk = np.zeros(sim_io.BK_N, np.int64)
        bk[sim_io.BK_MAX_FRAMES] = 6
        bk[sim_io.BK_STOP_US] = 1 << 62
        bk[sim_io.BK_FD_GCS] = bk[sim_io.BK_FD_API] = -1
        times, ts = udp_io.new_scratch(sim_io.T_N)
        times[sim_io.T_DEADLINE] = np.inf
        z3 = np.zeros(3)
        tel = (np.zeros(1, np.int64), np.zeros((1, 1), np.int64), (z3,) * 7, z3)
        ground = (z3, np.zeros((0, sim_io.PEER_N), np.int64),
                  np.zeros((0, udp_io.SOCKADDR_BYTES), np.uint8), np.zeros(0, np.uint8))
        hist = np.zeros(501, np.int64)

        def fly() -> int:
            n: int = sim_io.fly_frames(a.fileno(), udp_io.MSG_DONTWAIT, 0.0, udp_io.CLOCK_ID,
                                       times, ts, bk, hist, np.zeros(1, np.uint8), core.fs,
                                       core.rx, core.frame_args(), tel, ground)
            return n

        assert fly() > 0 and bk[sim_io.BK_WHY] == sim_io.WHY_MAX_FRAMES
        assert bk[sim_io.BK_FLOWN] == 6 and core.t_us == 15 * 4000
        replies = [MavCodec(1, 1).parse(b.recv(512))[0].time_usec for _ in range(6)]
        assert replies == [k * 4000 for k in range(10, 16)]
        core.apply_actions(core.supervisor.handle(Event.LAND, core.t_s, core.facts()).actions)
        assert core.state is State.LANDING
        n = fly()
        assert n > 0 and bk[sim_io.BK_WHY] == sim_io.WHY_FRAME
        code = int(bk[sim_io.BK_CODE])
        assert code & fr.AT_MASK == fr.AT_ESTIMATE and code & fr.EV_POLL
        assert bk[sim_io.BK_FLOWN] == 0  # (the first frame in landing: nothing sent for it)
        core.resume(code)
        assert MavCodec(1, 1).parse(core.tx[:int(core.fs[0]["n_tx"])].tobytes())[0].time_usec \
            == 16 * 4000
    finally:
        a.close()
        b.close()
