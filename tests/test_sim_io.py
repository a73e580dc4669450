"""simulator.sim_io: the lockstep turnaround in one kernel call (wait for the reply, step, send the
next frame) gives the bytes and the state of the Python path (``SimulatorCore.lockstep_reply``
and the loop's ``recvfrom_into``/``sendto``), and leaves every unusual datagram to it."""

from __future__ import annotations

import math
import random
import select
import socket
import struct
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from protocols import udp_io
from protocols.dialect import eulerfl as dialect
from protocols.mavlink import HilActuatorControls, HilSensor, MavCodec
from protocols.ports import find_free_instance, simulator_port, truth_port
from protocols.vehicle import load_vehicle
from simulator import sim_io
from simulator.core import (
    R_ADVANCED,
    R_GROUND_CHANGED,
    R_NOT_FAST,
    R_PRODUCED,
    R_RELEASED,
    R_STALE,
    TX_BYTES,
    SimulatorCore,
)
from simulator.loop import LoopOptions, SimulatorLoop
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

pytestmark = pytest.mark.skipif(not udp_io.AVAILABLE, reason="Linux only")

PAPER = load_vehicle("paper")
HOVER = (math.sqrt(PAPER.hover_thrust_n / 4.0 / PAPER.rotor.thrust_coefficient)
         / PAPER.rotor.max_speed)
ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED


def _core(ground: bool) -> SimulatorCore:
    """Realistic sensors (their block of normals is refilled every ~64 frames), seeded."""
    return SimulatorCore(PAPER, PlantConfig(ground=ground), SensorConfig(),
                         rng=np.random.default_rng(11))


def _controls(k: int) -> list[float]:
    """Changing rotor commands; non-finite once (the plant takes them as 0, counted)."""
    if k == 200:
        return [math.nan, 0.5, math.inf, 0.5]
    return [HOVER * (1.1 + 0.3 * math.sin(0.07 * k + i)) for i in range(4)]


def _reply(codec: MavCodec, k: int, t_usec: int) -> bytes:
    return codec.hil_actuator_controls(t_usec, _controls(k), ARMED if k >= 30 else 0, 1)


def _state(core: SimulatorCore, truth: bool = False) -> list[Any]:
    """Everything of the core's the frames depend on. Of the kernel's byte buffer the frame
    (the rest receives datagrams); not the float32 scratch. ``truth``: and what the truth link
    sends now (its events and the state: that takes them)."""
    u8, *arrays, _ = core.kernel_arrays()
    raw = [u8[:TX_BYTES].tobytes()] + [a.tobytes() for a in arrays]
    return [*raw, core.frame_index, core.codec.mav.seq, core.codec.stats.packets,
            core.stale_replies, core.bad_controls, core.release_time_usec, core.held,
            core.plant.t_s, core.plant.on_ground,
            core.truth_messages(core.time_usec) if truth else None]


@pytest.fixture
def link() -> Iterator[tuple[socket.socket, socket.socket, socket.socket]]:
    """The simulator's socket (blocking, SO_RCVTIMEO 0.2 s), the autopilot's, a stranger's."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    socks[0].setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", 0, 200_000))
    socks[1].settimeout(1.0)
    yield socks[0], socks[1], socks[2]
    for s in socks:
        s.close()


class _Kernel:
    """``receive_step_send`` on the simulator's socket for ``core``, the peer the autopilot."""

    def __init__(self, sim: socket.socket, ap: socket.socket, core: SimulatorCore) -> None:
        self.fd, self.core = sim.fileno(), core
        self.times, self.ts, self.io, self.sa, self.sa_len, self.peer = sim_io.new_io()
        self.peer_len = udp_io.sockaddr_in(ap.getsockname(), self.peer)
        assert self.peer_len == 16

    def __call__(self, send: bool = True, end_usec: int = sim_io.NO_END) -> tuple[int, int]:
        n = sim_io.receive_step_send(
            self.fd, udp_io.MSG_DONTWAIT, 1e-4, udp_io.CLOCK_ID, self.times, self.ts, self.io,
            self.sa, self.sa_len, self.peer, self.peer_len, self.core.codec.mav.seq, send,
            end_usec, *self.core.kernel_arrays())
        return n, int(self.io[sim_io.IO_CODE])

    @property
    def sent(self) -> int:
        return int(self.io[sim_io.IO_SENT])


def _nothing_queued(s: socket.socket) -> bool:
    return not select.select([s], [], [], 0.0)[0]


def _python_path(core: SimulatorCore, data: bytes) -> int:
    """The loop's Python path on one datagram from the autopilot (lockstep_reply, else
    parse and apply_actuators)."""
    core.rx_buffer[:len(data)] = data
    r = core.lockstep_reply(len(data))
    if r >= 0:
        return r
    advanced = False
    for m in core.codec.parse_si(data):
        if type(m) is HilActuatorControls:
            advanced = core.apply_actuators(m) or advanced
    return int(advanced)


def test_kernel_turnaround_is_the_python_path_byte_for_byte(
        link: tuple[socket.socket, socket.socket, socket.socket]) -> None:
    """400 frames with changing controls, the stand's release, a non-finite command, stale
    replies, replies the fast path does not take and replies from another address: every frame
    the kernel sends is the reference core's next datagram, and both cores end in the same
    state (plant, sensors and their normals, frame counter, sequence numbers, counters,
    events)."""
    sim, ap, stranger = link
    ref, fused = _core(ground=False), _core(ground=False)  # no ground: on a stand until armed
    turn = _Kernel(sim, ap, fused)
    codec = MavCodec(1, 1)
    hb = codec.heartbeat()
    assert bytes(ref.datagram()) == bytes(fused.datagram())
    seen = {"sent": 0, "stale": 0, "not fast": 0, "stranger": 0}
    bits = 0
    for k in range(400):
        t = ref.time_usec
        assert fused.time_usec == t
        if k % 37 == 11:  # a stale reply first: nothing changes, nothing is sent
            stale = _reply(codec, k, t - ref.dt_usec)
            assert _python_path(ref, stale) == 0
            ap.sendto(stale, sim.getsockname())
            n, code = turn()
            assert n == len(stale) and code & R_STALE and turn.sent == 0
            assert fused.lockstep_replied(code) == 0
            assert _nothing_queued(ap)
            seen["stale"] += 1
        data = _reply(codec, k, t)
        if k % 53 == 17:  # two messages: not the fast path's; the Python path takes it
            data = hb + data
        src = stranger if k % 61 == 23 else ap
        r_ref = _python_path(ref, data)
        assert r_ref == 1
        expected = bytes(ref.datagram())
        src.sendto(data, sim.getsockname())
        before = _state(fused)[:6]
        n, code = turn()
        assert n == len(data)
        if src is stranger:  # another sender: the frame kernel did not run
            assert code == sim_io.NOT_RUN and turn.sent == 0
            assert _state(fused)[:6] == before
            assert sim_io.address_of(turn.sa, int(turn.sa_len[0])) == stranger.getsockname()
            assert fused.lockstep_reply(n) == 1  # what the loop then does
            seen["stranger"] += 1
        elif code & R_NOT_FAST:
            assert turn.sent == 0 and _state(fused)[:6] == before
            assert fused.lockstep_replied(code) == -1
            assert _python_path(fused, data) == 1
            seen["not fast"] += 1
        else:
            assert code & (R_ADVANCED | R_PRODUCED) == R_ADVANCED | R_PRODUCED
            bits |= code
            assert turn.sent == len(expected)
            assert ap.recv(65535) == expected  # out before the Python bookkeeping
            assert fused.lockstep_replied(code) == 1
            seen["sent"] += 1
            assert turn.times[sim_io.T_WAIT] <= turn.times[sim_io.T_RX] \
                <= turn.times[sim_io.T_SENT]
        assert bytes(fused.datagram()) == expected
        assert _nothing_queued(ap) and _nothing_queued(stranger)
    assert seen["sent"] > 350 and seen["stale"] and seen["not fast"] and seen["stranger"]
    assert bits & R_RELEASED and not bits & R_GROUND_CHANGED
    assert ref.release_time_usec == 30 * ref.dt_usec and ref.bad_controls == 1
    assert _state(fused, truth=True) == _state(ref, truth=True)


def test_kernel_sends_nothing_past_the_end_or_when_told_not_to_but_steps(
        link: tuple[socket.socket, socket.socket, socket.socket]) -> None:
    """The frame that reaches the run's end (``end_usec``), or any frame with ``send`` off
    (pacing, a stop asked for), is produced but left to the loop, as the Python path leaves it."""
    sim, ap, _ = link
    ref, fused = _core(ground=True), _core(ground=True)
    turn = _Kernel(sim, ap, fused)
    codec = MavCodec(1, 1)
    ref.datagram()
    fused.datagram()
    for k, (send, end_usec) in enumerate([(True, 2 * ref.dt_usec), (False, sim_io.NO_END),
                                          (True, 3 * ref.dt_usec)]):
        data = _reply(codec, 40 + k, ref.time_usec)
        assert _python_path(ref, data) == 1
        ap.sendto(data, sim.getsockname())
        n, code = turn(send=send, end_usec=end_usec)
        assert code & R_ADVANCED and code & R_PRODUCED
        if k == 0:  # frame 1 is before the end at frame 2: sent
            assert turn.sent > 0 and ap.recv(65535) == bytes(ref.datagram())
        else:  # pacing; frame 3 at the end
            assert turn.sent == 0 and _nothing_queued(ap)
        assert fused.lockstep_replied(code) == 1
        assert bytes(fused.datagram()) == bytes(ref.datagram())
    assert fused.time_usec == 3 * fused.dt_usec
    assert _state(fused, truth=True) == _state(ref, truth=True)


def test_kernel_without_a_datagram_returns_minus_one_and_changes_nothing(
        link: tuple[socket.socket, socket.socket, socket.socket]) -> None:
    sim, ap, _ = link
    fused = _core(ground=True)
    fused.datagram()
    before = _state(fused)
    turn = _Kernel(sim, ap, fused)
    n, code = turn()
    assert n == -1 and code == sim_io.NOT_RUN and turn.sent == 0
    assert 0.15 <= turn.times[sim_io.T_RX] - turn.times[sim_io.T_WAIT] < 2.0  # SO_RCVTIMEO
    assert _state(fused) == before


def test_sockaddr_round_trip_is_what_recvfrom_fills_in(
        link: tuple[socket.socket, socket.socket, socket.socket]) -> None:
    sim, ap, _ = link
    out = np.zeros(udp_io.SOCKADDR_BYTES, np.uint8)
    assert udp_io.sockaddr_in(ap.getsockname(), out) == 16
    assert sim_io.address_of(out, 16) == ap.getsockname()
    assert udp_io.sockaddr_in(("localhost", 5), out) == -1  # not numeric: never a sender's
    assert sim_io.address_of(out, 2) is None


def test_warm_up_runs_the_kernel_on_copies() -> None:
    core = _core(ground=False)
    core.datagram()
    before = _state(core)
    assert sim_io.warm_up(core)
    assert _state(core) == before


# --- the loop: fused against the Python path, over loopback --------------------------------------

N_FRAMES = 400
SKIP_ONCE = 60  # the fake autopilot ignores this frame's first copy: the loop resends it


class _FakeAutopilot(threading.Thread):
    """Answers each frame once, from the socket it came to (moving to its second socket at
    frame 150 and back at 250), with a stale reply first every 29th frame and a HEARTBEAT in
    the same datagram every 41st; records every datagram it receives."""

    def __init__(self, socks: list[socket.socket], sim_addr: tuple[str, int],
                 dt_usec: int) -> None:
        super().__init__(daemon=True)
        self.socks, self.sim_addr, self.dt_usec = socks, sim_addr, dt_usec
        self.received: list[tuple[int, bytes]] = []
        self.done = threading.Event()

    def run(self) -> None:
        codec = MavCodec(1, 1)
        hb = codec.heartbeat(autopilot=dialect.MAV_AUTOPILOT_PX4)
        answered: set[int] = set()
        skipped = False
        while not self.done.is_set():
            if not self.received:
                self.socks[0].sendto(hb, self.sim_addr)
            ready, _, _ = select.select(self.socks, [], [], 0.02)
            for s in ready:
                data = s.recv(65535)
                i = self.socks.index(s)
                self.received.append((i, data))
                t = next(m.time_usec for m in codec.parse_si(data) if type(m) is HilSensor)
                k = t // self.dt_usec
                if k in answered:
                    continue
                if k == SKIP_ONCE and not skipped:
                    skipped = True
                    continue
                answered.add(k)
                out = self.socks[{150: 1, 250: 0}.get(k, i)]
                if k % 29 == 5:
                    out.sendto(_reply(codec, k, t - self.dt_usec), self.sim_addr)
                reply = _reply(codec, k, t)
                out.sendto(hb + reply if k % 41 == 7 else reply, self.sim_addr)


def _fly(inst: int, socks: list[socket.socket], truth: socket.socket, fused: bool,
         speed_factor: float | None = None, bursts: bool = False,
         ) -> tuple[list[Any], SimulatorLoop, list[bytes]]:
    core = _core(ground=True)
    loop = SimulatorLoop(core, LoopOptions(instance=inst, duration_s=N_FRAMES * core.dt_s,
                                           resend_timeout_s=0.25, speed_factor=speed_factor))
    loop.fused_io = fused
    loop.bursts = bursts
    # (loaded before the fake autopilot starts: its HEARTBEATs until the first frame, which
    # the codec counts, do not depend on how long loading the kernels takes)
    loop.warm_up()
    ap = _FakeAutopilot(socks, ("127.0.0.1", simulator_port(inst)), core.dt_usec)
    ap.start()
    try:
        loop.run()
    finally:
        ap.done.set()
        ap.join(2.0)
        loop.close()
    seen: list[tuple[int, bytes]] = []
    for d in ap.received:  # a resend repeats its frame: count each once
        if not seen or seen[-1] != d:
            seen.append(d)
    truths = []
    while True:
        try:
            truths.append(truth.recv(65535, socket.MSG_DONTWAIT))
        except BlockingIOError:
            break
    return [seen, _state(core, truth=True)], loop, truths


def test_loop_fused_and_python_paths_send_the_same_frames_and_end_in_the_same_state() -> None:
    """The loop flown with the IO kernel one frame per call, with the Python path, with the IO
    kernel while pacing and with bursts (``receive_step_burst``), against the same fake
    autopilot: the same datagrams in the same order to the same sockets (a takeoff, stale
    replies, replies with a HEARTBEAT, two address changes, a resend after the timeout, the
    1 Hz wind at 1 s, the end of the run), the same truth link, the same final state."""
    inst = find_free_instance(start=40 + random.randrange(400))
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        truth.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        truth.bind(("127.0.0.1", truth_port(inst)))
        runs = [_fly(inst, socks, truth, fused) for fused in (True, False)]
        runs.append(_fly(inst, socks, truth, True, speed_factor=100.0))
        runs.append(_fly(inst, socks, truth, True, bursts=True))
    finally:
        for s in [*socks, truth]:
            s.close()
    (ref, ref_loop, ref_truth) = runs[1]
    frames, state = ref
    # frames 0..399 (400 is the end), each once, and frame 150 again: its stale reply came
    # from the autopilot's new address first, and the frame was resent there at once
    assert len(frames) == N_FRAMES + 1
    assert frames[151] == (1, frames[150][1]) and frames[150][0] == 0
    assert {i for i, _ in frames} == {0, 1}
    assert ref_loop.stats.resends >= 1 and ref_loop.stats.autopilot_changes == 2
    assert ref_loop.stats.fused_frames == 0
    assert ref_loop.core.stale_replies >= N_FRAMES // 29
    texts = b"".join(ref_truth)
    assert b"takeoff" in texts and b"autopilot at" in texts
    # sent by the loop itself: frame 0, the 10 frames after a reply with a HEARTBEAT, frame 251
    # (its reply from another address); the rest by the kernel, except while pacing
    for (result, loop, truths), fused_frames in zip(runs, (N_FRAMES - 12, 0, 0, N_FRAMES - 12),
                                                    strict=True):
        assert result[0] == frames
        assert result[1] == state
        assert truths == ref_truth
        assert loop.stats.frames == ref_loop.stats.frames == N_FRAMES
        assert loop.stats.resends >= 1
        assert loop.stats.autopilot_changes == 2
        assert loop.stats.fused_frames == fused_frames
        assert loop.stats.step_p50_us() is not None
        assert sum(loop.stats.step_hist) == loop.stats.frames - 1  # (frame 0: no reply before)
    burst_loop = runs[3][1]
    assert burst_loop.stats.burst_frames > N_FRAMES // 2 and burst_loop.stats.bursts > 5
    assert all(loop.stats.burst_frames == 0 for _, loop, _ in runs[:3])


def test_loop_warms_the_io_kernel_up_before_it_waits_for_the_autopilot(
        monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    real = sim_io.warm_up

    def warm(core: SimulatorCore) -> bool:
        calls.append("warm")
        return real(core)

    monkeypatch.setattr(sim_io, "warm_up", warm)
    inst = find_free_instance(start=40 + random.randrange(400))
    loop = SimulatorLoop(_core(ground=True), LoopOptions(instance=inst))

    def wait() -> bool:
        calls.append("wait")
        return False

    monkeypatch.setattr(loop, "_wait_for_autopilot", wait)
    try:
        loop.run()
        loop.fused_io = False
        loop.run()
    finally:
        loop.close()
    assert calls == ["warm", "wait", "wait"]
