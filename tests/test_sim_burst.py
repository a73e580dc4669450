"""simulator.sim_io.receive_step_burst: plain lockstep frames in a row in one kernel call, their
truth pair (HIL_STATE_QUATERNION re-framed + ODOMETRY) sent from the kernel, the bookkeeping
once per burst. The frames to the autopilot, the truth link's datagrams (bytes and order) and
the final state are those of one frame at a time (the Python path), through every reason a
burst stops: a stale reply, a sensor refill, the 1 Hz wind, a flow-control report waiting on
the truth socket, another sender, the deadline, the frame limit, the end of the run. The
loop-level comparisons are in tests/test_sim_io.py (bursts on and off) and below (flow-control
holds)."""

from __future__ import annotations

import math
import random
import select
import socket
import struct
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from procs import AnsweringAutopilot

from protocols import udp_io
from protocols.dialect import eulerfl as dialect
from protocols.mavlink import HilActuatorControls, HilSensor, MavCodec
from protocols.ports import find_free_instance, simulator_port, truth_port
from protocols.vehicle import load_vehicle
from simulator import loop as sim_loop
from simulator import sim_io
from simulator.core import R_STALE, TX_BYTES, SimulatorCore
from simulator.loop import LoopOptions, SimulatorLoop
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig

pytestmark = pytest.mark.skipif(not udp_io.AVAILABLE, reason="Linux only")

PAPER = load_vehicle("paper")
HOVER = (math.sqrt(PAPER.hover_thrust_n / 4.0 / PAPER.rotor.thrust_coefficient)
         / PAPER.rotor.max_speed)
ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED
N_FRAMES = 300  # 1.2 s at 250 Hz: the wind at 1 s, four sensor refills


def _core() -> SimulatorCore:
    return SimulatorCore(PAPER, PlantConfig(ground=True), SensorConfig(),
                         rng=np.random.default_rng(5))


def _reply(codec: MavCodec, k: int, t_usec: int) -> bytes:
    cmd = [HOVER * (1.2 + 0.2 * math.sin(0.05 * k + i)) for i in range(4)]
    return codec.hil_actuator_controls(t_usec, cmd, ARMED, 1)


def _state(core: SimulatorCore) -> list[Any]:
    u8, *arrays, _ = core.kernel_arrays()
    return [u8[:TX_BYTES].tobytes(), *[a.tobytes() for a in arrays], core.frame_index,
            core.codec.mav.seq, core.codec.stats.packets, core.stale_replies, core.bad_controls,
            core.plant.t_s, core.plant.on_ground, core.truth_codec.mav.seq,
            core._truth_lo, core._truth_hi, core._wind_lo, core._wind_hi, list(core._events)]


class _Autopilot(threading.Thread):
    """Answers each new frame once (a stale reply first every 37th), from ``socks[0]``, or
    from ``socks[1]`` for frame ``STRANGER_K``; records every datagram."""

    STRANGER_K = 140

    def __init__(self, socks: list[socket.socket], sim_addr: tuple[str, int],
                 dt_usec: int) -> None:
        super().__init__(daemon=True)
        self.socks, self.sim_addr, self.dt_usec = socks, sim_addr, dt_usec
        self.received: list[bytes] = []
        self.done = threading.Event()

    def run(self) -> None:
        codec = MavCodec(1, 1)
        last = -1
        while not self.done.is_set():
            if not select.select([self.socks[0]], [], [], 0.02)[0]:
                continue
            data = self.socks[0].recv(65535)
            self.received.append(data)
            t = next(m.time_usec for m in codec.parse_si(data) if type(m) is HilSensor)
            k = t // self.dt_usec
            if k <= last:
                continue
            last = k
            out = self.socks[1 if k == self.STRANGER_K else 0]
            if k % 37 == 11:
                out.sendto(_reply(codec, k, t - self.dt_usec), self.sim_addr)
            out.sendto(_reply(codec, k, t), self.sim_addr)


@pytest.fixture
def socks() -> Iterator[list[socket.socket]]:
    """The simulator's socket (SO_RCVTIMEO 0.2 s), the autopilot's two, the truth link's
    sender (non-blocking, as the loop's) and its receiver (a ground station)."""
    out = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(5)]
    for s in out:
        s.bind(("127.0.0.1", 0))
    out[0].setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", 0, 200_000))
    out[3].setblocking(False)
    out[4].setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    yield out
    for s in out:
        s.close()


def _python_path(core: SimulatorCore, data: bytes) -> int:
    """One datagram from the autopilot, the loop's Python path."""
    core.rx_buffer[:len(data)] = data
    r = core.lockstep_reply(len(data))
    if r >= 0:
        return r
    advanced = False
    for m in core.codec.parse_si(data):
        if type(m) is HilActuatorControls:
            advanced = core.apply_actuators(m) or advanced
    return int(advanced)


def _drain(s: socket.socket) -> list[bytes]:
    out = []
    while select.select([s], [], [], 0.0)[0]:
        out.append(s.recv(65535))
    return out


def test_bursts_are_one_frame_at_a_time_byte_for_byte(socks: list[socket.socket]) -> None:
    """The kernel's frames and truth datagrams, and the core's state after its bookkeeping
    (``lockstep_burst_done``, ``set_truth_schedule``), against a reference core taking the
    same replies one at a time and sending ``truth_messages`` after each frame. Every stop
    reason is met; what stops a burst is taken here as the loop takes it."""
    sim, ap0, ap1, tx, gs = socks
    fused, ref = _core(), _core()
    codec = MavCodec(1, 1)
    ref_truth: list[bytes] = []
    ref_frames: list[bytes] = []  # frames 1.. (frame 0's reply is sent from here)
    fused.datagram()
    ref.datagram()
    first = b"".join(fused.truth_messages(0))  # t = 0 (events, the wind): the loop's Python
    assert first == b"".join(ref.truth_messages(0))
    ref_truth.append(first)
    tx.sendto(first, gs.getsockname())
    times, ts, io, sa, sa_len, peer, bk, hist, truth_sa, pk, tb = sim_io.new_burst_io(500)
    peer_len = udp_io.sockaddr_in(ap0.getsockname(), peer)
    bk[sim_io.BK_FD_TRUTH] = tx.fileno()
    bk[sim_io.BK_TRUTH_LEN] = udp_io.sockaddr_in(gs.getsockname(), truth_sa)
    bk[sim_io.BK_PEEK_FLAGS] = socket.MSG_PEEK | udp_io.MSG_DONTWAIT
    bk[sim_io.BK_FLOW_EVERY] = sim_loop.FLOW_READ_FRAMES
    flow_calls = 0
    end_usec = N_FRAMES * fused.dt_usec
    why_seen: set[int] = set()
    calls = 0
    ap = _Autopilot([ap0, ap1], sim.getsockname(), fused.dt_usec)
    ap.start()
    try:
        ap0.sendto(_reply(codec, 0, 0), sim.getsockname())
        while fused.time_usec < end_usec:
            calls += 1
            sched = fused.truth_schedule()
            assert sched is not None
            (bk[sim_io.BK_TRUTH_LO], bk[sim_io.BK_TRUTH_HI], bk[sim_io.BK_TRUTH_PERIOD],
             bk[sim_io.BK_WIND_LO], bk[sim_io.BK_WIND_HI], bk[sim_io.BK_TRUTH_SEQ]) = sched
            bk[sim_io.BK_FLOW_CALLS] = flow_calls
            bk[sim_io.BK_MAX_FRAMES] = 7 if calls % 5 == 0 else 4096
            times[sim_io.T_DEADLINE] = 0.0 if calls % 7 == 0 else time.monotonic() + 5.0
            if calls == 9:  # a flow report waits on the truth socket
                gs.sendto(b"report", tx.getsockname())
                time.sleep(0.01)
            # a wait counts as quick against T_QUICK (the budget's nominal spin), whatever
            # this call's spin: a budget at 0 must see quick waits to come back
            spin = 0.0 if calls % 3 == 0 else 1e-4
            times[sim_io.T_QUICK] = 10.0 if calls % 2 == 0 else -1.0
            n = sim_io.receive_step_burst(
                sim.fileno(), udp_io.MSG_DONTWAIT, spin, udp_io.CLOCK_ID, times, ts, io, sa,
                sa_len, peer, peer_len, fused.codec.mav.seq, end_usec, bk, hist, truth_sa, pk,
                tb, *fused.kernel_arrays())
            flown = int(bk[sim_io.BK_FLOWN])
            why = int(bk[sim_io.BK_WHY])
            why_seen.add(why)
            assert int(bk[sim_io.BK_WAITS]) == flown
            assert int(bk[sim_io.BK_QUICK]) == (flown if calls % 2 == 0 else 0)
            # the reference: those frames one at a time, each with its truth
            for _ in range(flown):
                assert _python_path(ref, _reply(codec, ref.frame_index, ref.time_usec)) == 1
                ref_frames.append(bytes(ref.datagram()))
                ref_truth.append(b"".join(ref.truth_messages(ref.time_usec)))
            fused.lockstep_burst_done(flown)
            fused.set_truth_schedule(int(bk[sim_io.BK_TRUTH_LO]), int(bk[sim_io.BK_TRUTH_HI]),
                                     int(bk[sim_io.BK_TRUTH_SEQ]))
            flow_calls += flown
            if n == sim_io.NOTHING:
                assert why in (sim_io.WHY_MAX_FRAMES, sim_io.WHY_DEADLINE)
                assert _state(fused) == _state(ref)
                continue
            assert n >= 0, "the fake autopilot answers every frame"
            # the frame that stopped the burst, as the loop takes it
            code = int(io[sim_io.IO_CODE])
            k = ref.frame_index
            if code == sim_io.NOT_RUN:  # another sender
                assert why == sim_io.WHY_NOT_PLAIN and k == _Autopilot.STRANGER_K
                assert sim_io.address_of(sa, int(sa_len[0])) == ap1.getsockname()
                r = fused.lockstep_reply(n)
            else:
                r = fused.lockstep_replied(code)
            if code != sim_io.NOT_RUN and code & R_STALE:
                assert r == 0
                assert _python_path(ref, _reply(codec, k, ref.time_usec - ref.dt_usec)) == 0
                continue
            assert r == 1
            assert _python_path(ref, _reply(codec, k, ref.time_usec)) == 1
            if fused.time_usec >= end_usec:
                assert int(io[sim_io.IO_SENT]) == 0  # the end: not sent
                break
            if not int(io[sim_io.IO_SENT]):
                sim.sendto(bytes(fused.datagram()), ap0.getsockname())
            ref_frames.append(bytes(ref.datagram()))
            ref_truth.append(b"".join(ref.truth_messages(ref.time_usec)))
            tx.sendto(b"".join(fused.truth_messages(fused.time_usec)) or b"-",
                      gs.getsockname())
            flow_calls += 1
            if flow_calls % sim_loop.FLOW_READ_FRAMES == 0:
                while select.select([tx], [], [], 0.0)[0]:
                    assert tx.recv(65535) == b"report"
            assert _state(fused) == _state(ref)
        time.sleep(0.05)
    finally:
        ap.done.set()
        ap.join(2.0)
    assert fused.time_usec == end_usec
    assert _state(fused) == _state(ref)
    got = [d for d in _drain(gs) if d != b"-"]
    assert got == [t for t in ref_truth if t]
    assert sum(1 for t in ref_truth if t) > 100  # 100 Hz of 250 Hz frames
    assert ap.received == ref_frames  # each once (no resends here), in order
    assert len(ref_frames) == N_FRAMES - 1
    assert int(hist.sum()) > N_FRAMES // 2
    assert why_seen == {sim_io.WHY_NOT_PLAIN, sim_io.WHY_WIND, sim_io.WHY_FLOW_READ,
                        sim_io.WHY_MAX_FRAMES, sim_io.WHY_DEADLINE}


# --- the loop: bursts against the Python path, with flow-control holds ---------------------------

LOOP_FRAMES = 400


class _GroundStation(threading.Thread):
    """Records every truth datagram; every 15 ms reports the newest HIL_STATE_QUATERNION time
    it has as consumed, with a lead of 60 ms of sim time (the simulator runs ahead of it by
    that much, then holds)."""

    def __init__(self, inst: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", truth_port(inst)))
        self.received: list[bytes] = []
        self.done = threading.Event()

    def run(self) -> None:
        codec = MavCodec(255, 190)
        parse = MavCodec(255, 190)
        peer = None
        consumed = 0
        next_report = 0.0
        while not self.done.is_set():
            if select.select([self.sock], [], [], 0.005)[0]:
                data, peer = self.sock.recvfrom(65535)
                self.received.append(data)
                for m in parse.parse(data):
                    if m.get_msgId() == dialect.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                        consumed = max(consumed, int(m.time_usec))
            now = time.monotonic()
            if peer is not None and now >= next_report:
                next_report = now + 0.015
                self.sock.sendto(codec.pack(dialect.MAVLink_sim_clock_consumed_message,
                                            consumed, 60_000), peer)


def _fly_held(inst: int, fused: bool) -> tuple[list[bytes], list[bytes], list[Any],
                                               SimulatorLoop]:
    core = _core()
    loop = SimulatorLoop(core, LoopOptions(instance=inst, duration_s=LOOP_FRAMES * core.dt_s,
                                           resend_timeout_s=0.25))
    loop.fused_io = fused
    loop.warm_up()
    gs = _GroundStation(inst)
    dt = core.dt_usec
    ap = AnsweringAutopilot(("127.0.0.1", simulator_port(inst)),
                            lambda codec, t: _reply(codec, t // dt, t))
    gs.start()
    ap.start()
    try:
        loop.run()
        time.sleep(0.05)
    finally:
        ap.done.set()
        gs.done.set()
        ap.join(2.0)
        gs.join(2.0)
        loop.close()
        ap.sock.close()
        gs.sock.close()
    frames: list[bytes] = []
    for d in ap.received:  # (a resend repeats its frame: each once)
        if not frames or frames[-1] != d:
            frames.append(d)
    return frames, gs.received, _state(core), loop


def test_loop_bursts_with_flow_control_holds_send_what_the_python_path_sends() -> None:
    """A ground station that keeps the simulator at most 60 ms of sim time ahead of the
    truth it has taken in: the loop with bursts (the default) holds frames as the Python path
    does and sends the same frames to the autopilot, the same truth datagrams in the same
    order, and ends in the same state."""
    inst = find_free_instance(start=40 + random.randrange(400))
    burst = _fly_held(inst, True)
    ref = _fly_held(inst, False)
    assert ref[3].stats.flow_holds > 3 and burst[3].stats.flow_holds > 3
    assert ref[3].stats.fused_frames == 0
    assert burst[3].stats.burst_frames > LOOP_FRAMES // 3
    assert len(ref[0]) == LOOP_FRAMES
    assert burst[0] == ref[0]
    assert len(ref[1]) > LOOP_FRAMES // 3
    assert burst[1] == ref[1]
    assert burst[2] == ref[2]


def test_warm_up_burst_runs_the_burst_kernel_on_copies() -> None:
    core = _core()
    core.datagram()
    core.truth_messages(0)
    before = _state(core)
    assert sim_io.warm_up_burst(core)
    assert _state(core) == before


def test_loop_warm_up_loads_the_burst_kernel_unless_bursts_are_off(
        monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    real = sim_io.warm_up_burst

    def warm(core: SimulatorCore) -> bool:
        calls.append("burst")
        return real(core)

    monkeypatch.setattr(sim_io, "warm_up_burst", warm)
    loop = SimulatorLoop(_core(), LoopOptions(instance=find_free_instance(
        start=40 + random.randrange(400))))
    try:
        loop.warm_up()
        loop.bursts = False
        loop.warm_up()
    finally:
        loop.close()
    assert calls == ["burst"]
