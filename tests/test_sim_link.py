"""Who may drive the simulator (docs/PROTOCOL.md, "Simulator <-> autopilot" rule 1 and "Ground
station -> simulator"): once locked onto its autopilot, the simulator answers nobody else and
takes no reply from anybody else (counted); the lock moves only after the autopilot has been
silent for ``autopilot_silence_s``. Flow control is taken from the truth port's ground station
only, and every socket is bound to ``--bind``. Each verdict is an order of events, not a time:
the forged datagrams are queued at the simulator before the real reply they race."""

from __future__ import annotations

import random
import socket
import threading

import numpy as np
import pytest

from protocols.dialect import eulerfl as dialect
from protocols.mavlink import MavCodec
from protocols.ports import find_free_instance, simulator_port
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.loop import LoopOptions, SimulatorLoop
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig
from tests.procs import AnsweringAutopilot

N_FRAMES = 300
FORGE_AT = 100  # the frame whose reply the forger races
ARMED_FULL = ([1.0] * 4 + [0.0] * 12, 129)


def _loop(kernel_io: bool, **opt: object) -> SimulatorLoop:
    inst = find_free_instance(start=40 + random.randrange(400))
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig.ideal(),
                         rng=np.random.default_rng(1))
    lp = SimulatorLoop(core, LoopOptions(instance=inst, duration_s=N_FRAMES * core.dt_s,
                                         **opt))  # type: ignore[arg-type]
    lp.kernel_io = kernel_io and lp.kernel_io
    return lp


def _run(lp: SimulatorLoop, *aps: AnsweringAutopilot) -> None:
    """The loop until its duration, or stopped 120 s after its kernels are loaded (a test that
    failed: the flight takes a fraction of a second)."""
    lp.warm_up()  # (compiles with a cold numba cache: not inside the watchdog's time)
    watchdog = threading.Timer(120.0, lp.stop)
    watchdog.start()
    try:
        lp.run()
    finally:
        watchdog.cancel()
        for ap in aps:
            ap.done.set()
            ap.join(2.0)
            ap.sock.close()
        lp.close()


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
def test_a_forged_sender_never_takes_the_link(kernel_io: bool) -> None:
    lp = _loop(kernel_io, autopilot_silence_s=3600.0)
    sim_addr = ("127.0.0.1", simulator_port(lp.opt.instance))
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.1", 0))
    forger.setblocking(False)
    fcodec = MavCodec(1, 1)
    dt = lp.core.dt_usec

    def reply(codec: MavCodec, t: int) -> bytes:
        if t == FORGE_AT * dt:  # armed, full thrust, for this frame and the next 20
            forger.sendto(fcodec.heartbeat(autopilot=dialect.MAV_AUTOPILOT_PX4), sim_addr)
            for k in range(FORGE_AT, FORGE_AT + 20):
                forger.sendto(fcodec.hil_actuator_controls(k * dt, *ARMED_FULL, 1), sim_addr)
        return codec.hil_actuator_controls(t, [0.0] * 16, 0, 1)  # disarmed, rotors off

    ap = AnsweringAutopilot(sim_addr, reply)
    ap.start()
    try:
        _run(lp, ap)
        with pytest.raises(BlockingIOError):
            forger.recv(65535)  # not one frame went to the forger
    finally:
        forger.close()
    assert [t for _, t in ap.frames] == [k * dt for k in range(N_FRAMES)]
    assert lp.stats.autopilot_changes == 0
    assert lp.stats.foreign == 21
    assert "21 datagrams from other addresses ignored" in lp.stats.summary(lp.core, False)
    assert not lp.core.controls[1]  # never armed
    assert lp.core.plant.on_ground and lp.core.plant.p_ned[2] == 0.0


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
def test_the_lock_moves_to_a_new_autopilot_after_the_old_one_fell_silent(
        kernel_io: bool) -> None:
    lp = _loop(kernel_io, autopilot_silence_s=0.3)
    sim_addr = ("127.0.0.1", simulator_port(lp.opt.instance))
    dt = lp.core.dt_usec
    off = lambda codec, t: codec.hil_actuator_controls(t, [0.0] * 16, 0, 1)  # noqa: E731
    old = AnsweringAutopilot(sim_addr, off, until_usec=FORGE_AT * dt)
    new = AnsweringAutopilot(sim_addr, off)
    new_addr = new.sock.getsockname()
    old.start()  # silent from frame FORGE_AT on; then the new one calls from another port
    starter = threading.Thread(target=lambda: old.done.wait(60.0) and new.start(), daemon=True)
    starter.start()
    _run(lp, old, new)
    starter.join(2.0)
    assert [t for _, t in old.frames] == [k * dt for k in range(FORGE_AT)]
    assert [t for _, t in new.frames] == [k * dt for k in range(FORGE_AT, N_FRAMES)]
    assert lp.stats.autopilot_changes == 1
    assert lp.autopilot == new_addr


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
def test_flow_control_from_a_stranger_holds_nothing(kernel_io: bool) -> None:
    lp = _loop(kernel_io)
    assert lp.truth_sock.getsockname()[0] == "127.0.0.1"  # bound to --bind, before any send
    sim_addr = ("127.0.0.1", simulator_port(lp.opt.instance))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    scodec = MavCodec(255, 190)
    dt = lp.core.dt_usec

    def reply(codec: MavCodec, t: int) -> bytes:
        if t == 10 * dt:  # "consumed up to 0, lead 1 us": would hold every later frame
            for _ in range(3):
                stranger.sendto(scodec.pack(dialect.MAVLink_sim_clock_consumed_message, 0, 1),
                                lp.truth_sock.getsockname())
        return codec.hil_actuator_controls(t, [0.0] * 16, 0, 1)

    ap = AnsweringAutopilot(sim_addr, reply)
    ap.start()
    try:
        _run(lp, ap)
    finally:
        stranger.close()
    assert [t for _, t in ap.frames] == [k * dt for k in range(N_FRAMES)]
    assert lp.stats.flow_holds == 0


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
def test_the_loop_sends_what_the_core_computes_on_both_links(kernel_io: bool) -> None:
    """A take-off flight through the loop: every frame the autopilot got (resends aside) and
    every truth-link datagram (the ground station's port) are, byte for byte, what a core
    driven in memory with the same replies produces (events, the 1 Hz wind included)."""
    from protocols.ports import truth_port
    from protocols.vehicle import load_vehicle as load

    v = load("paper")
    w = (v.hover_thrust_n / 4.0 / v.rotor.thrust_coefficient) ** 0.5 / v.rotor.max_speed
    lp = _loop(kernel_io)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    listener.bind(("127.0.0.1", truth_port(lp.opt.instance)))
    listener.setblocking(False)

    def reply(codec: MavCodec, t: int) -> bytes:
        armed = t >= 20 * lp.core.dt_usec
        return codec.hil_actuator_controls(t, [w * 1.05 if armed else 0.0] * 4 + [0.0] * 12,
                                           129 if armed else 0, 1)

    ap = AnsweringAutopilot(("127.0.0.1", simulator_port(lp.opt.instance)), reply)
    ap.start()
    try:
        _run(lp, ap)
        truth = []
        while True:
            try:
                truth.append(listener.recv(65535))
            except BlockingIOError:
                break
    finally:
        listener.close()
    frames = [d for i, d in enumerate(ap.received) if i == 0 or d != ap.received[i - 1]]
    ref = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig.ideal(),
                        rng=np.random.default_rng(1))
    codec = MavCodec(1, 1)
    want_frames, want_truth = [], []
    for _ in range(N_FRAMES):
        want_frames.append(bytes(ref.datagram()))
        msgs = ref.truth_messages(ref.time_usec)
        if msgs:
            want_truth.append(b"".join(msgs))
        r = reply(codec, ref.time_usec)
        ref.rx_buffer[:len(r)] = r
        assert ref.lockstep_reply(len(r)) == 1
    assert frames == want_frames
    assert truth == want_truth
    assert ref.plant.p_ned[2] < -0.01 and lp.core.plant.p_ned[2] == ref.plant.p_ned[2]


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
def test_speed_factor_paces_every_frame(kernel_io: bool) -> None:
    """``--speed-factor 1``: frame k leaves no earlier than k dt of wall time after the first
    (a lower bound: a slow machine only adds to it)."""

    inst = find_free_instance(start=40 + random.randrange(400))
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig.ideal())
    lp = SimulatorLoop(core, LoopOptions(instance=inst, duration_s=100 * core.dt_s,
                                         speed_factor=1.0))
    lp.kernel_io = kernel_io and lp.kernel_io
    ap = AnsweringAutopilot(("127.0.0.1", simulator_port(inst)),
                            lambda codec, t: codec.hil_actuator_controls(t, [0.0] * 16, 0, 1))
    ap.start()
    _run(lp, ap)
    (w0, t0), (w1, t1) = ap.frames[0], ap.frames[-1]
    assert t1 - t0 == 99 * core.dt_usec
    assert w1 - w0 >= 0.98 * (t1 - t0) * 1e-6
