"""The autopilot's compiled frame (autopilot.frame) as the loop meets it: the control deadline,
what a frame that is not the plain lockstep datagram does, and the IO kernel that flies frames
in a row (autopilot.sim_io.fly_frames) on a socket pair."""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from autopilot import frame as fr
from autopilot import sim_io
from autopilot.gcs_link import GcsLink
from autopilot.loop import MAX_DATAGRAM
from autopilot.state_machine import Event, State
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols import mavlink as mv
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
                  np.zeros((0, udp_io.SOCKADDR_BYTES), np.uint8), np.zeros(0, np.uint8),
                  np.zeros(0, np.uint8))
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


def _kernel_run(core: AutopilotCore, link: GcsLink, sim_fd: int, peer: socket.socket,
                gcs: socket.socket, max_frames: int, cap: int = MAX_DATAGRAM) -> Any:
    """What ``SimLink._take_fused`` hands ``fly_frames`` with the kernel's own telemetry on:
    one heard peer (``peer``'s address, sent to from ``gcs``); returns a function that runs it
    once (``bk`` after it in its ``bk`` attribute)."""
    bk = np.zeros(sim_io.BK_N, np.int64)
    bk[sim_io.BK_FD_GCS] = bk[sim_io.BK_FD_API] = -1
    bk[sim_io.BK_TEL_ON] = 1
    times, ts = udp_io.new_scratch(sim_io.T_N)
    times[sim_io.T_DEADLINE] = np.inf
    peer_sa = np.zeros((1, udp_io.SOCKADDR_BYTES), np.uint8)
    peers = np.array([[gcs.fileno(), udp_io.sockaddr_in(peer.getsockname(), peer_sa[0]), 1]],
                     np.int64)
    silent, heard = np.zeros(cap, np.uint8), np.zeros(cap, np.uint8)
    hist = np.zeros(501, np.int64)

    def run() -> int:
        tel = link.telemetry.kernel_inputs()
        assert tel is not None
        bk[sim_io.BK_MAX_FRAMES] = max_frames
        bk[sim_io.BK_STOP_US] = -(1 << 62)
        bk[sim_io.BK_TEL_SEQ] = link.codec.mav.seq
        ground = (core.flight.observer.state_view, peers, peer_sa, silent, heard)
        n: int = sim_io.fly_frames(sim_fd, udp_io.MSG_DONTWAIT, 0.0, udp_io.CLOCK_ID, times,
                                   ts, bk, hist, np.zeros(1, np.uint8), core.fs, core.rx,
                                   core.frame_args(), tel, ground)
        link.codec.mav.seq = int(bk[sim_io.BK_TEL_SEQ])
        return n

    run.bk = bk  # type: ignore[attr-defined]
    return run


def _telemetry_link(core: AutopilotCore) -> GcsLink:
    """A ground link streaming the control telemetry on every tick, nothing a Python builder
    encodes (the kernel's run would stop for it)."""
    link = GcsLink(core)
    iv = link.intervals
    for mid in list(iv.intervals_us):
        iv.set_interval(mid, -1)
    for mid in (mv.MSG_ID_EULERFL_CONTROL, mv.MSG_ID_WIND_MOMENT_ESTIMATE,
                mv.MSG_ID_ACTUATOR_OUTPUT_STATUS, mv.MSG_ID_ATTITUDE):
        iv.set_interval(mid, 4000, core.t_s)
    return link


@contextlib.contextmanager
def _ground_rig(sim_wait_s: float | None) -> Iterator[tuple[AutopilotCore, GcsLink, MavCodec,
                                                            list[socket.socket]]]:
    """A flying core past its first offboard frames, its ground link (``_telemetry_link``),
    the simulator's codec, and sockets: the sim link's pair (its end ``a`` waits
    ``sim_wait_s`` in Python, which makes it non-blocking for the kernel: the kernel's
    receive then ends at once when nothing waits; None: blocking, for 30 s at most, as
    ``SimLink``'s), a ground station's UDP port and the port the autopilot sends from."""
    core = _flying()
    sim = MavCodec(1, 25)
    for k in range(5, 10):  # (the first frames offboard: the supervisor polls)
        assert _take(core, _datagram(sim, k * 4000)) > 0
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(10.0)
        gcs.bind(("127.0.0.1", 0))
        a.settimeout(sim_wait_s)
        if sim_wait_s is None:
            a.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 30, 0))
        yield core, _telemetry_link(core), sim, [a, b, peer, gcs]
    finally:
        for sk in (a, b, peer, gcs):
            sk.close()


@pytest.mark.skipif(not udp_io.AVAILABLE, reason="needs the C socket calls (protocols.udp_io)")
def test_fly_frames_packs_telemetry_over_ticks_for_a_heard_peer() -> None:
    """Twenty ticks queued at once: their telemetry reaches the ground station in datagrams of
    up to ``MAX_DATAGRAM`` bytes holding several ticks each (not one a tick), every frame
    whole, in order and with running sequence numbers; with no packing buffer, one datagram
    a frame."""
    for cap in (MAX_DATAGRAM, 0):
        with _ground_rig(0.5) as (core, link, sim, (a, b, peer, gcs)):
            for k in range(10, 30):
                b.send(_datagram(sim, k * 4000))
            run = _kernel_run(core, link, a.fileno(), peer, gcs, 20, cap)
            assert run() > 0 and run.bk[sim_io.BK_WHY] == sim_io.WHY_MAX_FRAMES
            assert run.bk[sim_io.BK_TEL_TICKS] == 20
            frames = int(run.bk[sim_io.BK_TEL_FRAMES])
            got: list[bytes] = []
            msgs: list[Any] = []
            dec = MavCodec(255, 190)
            while len(msgs) < frames:
                got.append(peer.recv(65536))
                msgs += dec.parse(got[-1])
            assert len(msgs) == frames == 20 * 4
            assert [m.get_seq() for m in msgs] == [(msgs[0].get_seq() + i) & 0xFF
                                                   for i in range(frames)]
            stamps = [m.time_usec for m in msgs if m.get_type() == "EULERFL_CONTROL"]
            assert stamps == [k * 4000 for k in range(10, 30)]
            if cap:
                assert all(len(d) <= cap for d in got) and len(got) < 20 / 3
            else:
                assert len(got) == frames


@pytest.mark.skipif(not udp_io.AVAILABLE, reason="needs the C socket calls (protocols.udp_io)")
def test_fly_frames_sends_the_kept_telemetry_before_it_blocks() -> None:
    """The kernel (in a thread: it releases the GIL) flies the three frames queued, then waits
    for the next: by then the ground station has the three ticks' telemetry (a held clock
    sees the held frame's), though no datagram was full; the fourth frame ends the run."""
    result: list[int] = []
    with _ground_rig(None) as (core, link, sim, (a, b, peer, gcs)):
        dec = MavCodec(255, 190)
        b.send(_datagram(sim, 10 * 4000))  # one frame first, here (a cold cache compiles)
        assert _kernel_run(core, link, a.fileno(), peer, gcs, 1)() > 0
        msgs: list[Any] = []
        while len(msgs) < 4:
            msgs += dec.parse(peer.recv(65536))
        for k in range(11, 14):
            b.send(_datagram(sim, k * 4000))
        run = _kernel_run(core, link, a.fileno(), peer, gcs, 4)
        th = threading.Thread(target=lambda: result.append(run()))
        th.start()
        try:
            msgs = []
            while len(msgs) < 3 * 4:
                msgs += dec.parse(peer.recv(65536))  # (times out if nothing was sent)
            assert [m.time_usec for m in msgs if m.get_type() == "EULERFL_CONTROL"] == [
                44_000, 48_000, 52_000]
            assert th.is_alive() and not result  # (still waiting for the fourth frame)
            b.send(_datagram(sim, 14 * 4000))
            th.join(30.0)
            assert result and result[0] > 0 and run.bk[sim_io.BK_FLOWN] == 4
            msgs = dec.parse(peer.recv(65536))  # the fourth tick's: sent as the run ended
            assert [m.time_usec for m in msgs if m.get_type() == "EULERFL_CONTROL"] == [56_000]
        finally:
            if th.is_alive():
                b.send(_datagram(sim, 15 * 4000))  # (a thread still waiting ends)
                th.join(30.0)
