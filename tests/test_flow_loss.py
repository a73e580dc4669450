"""The lockstep waits on a lossy or stalled link (RELIABILITY.md, "Lockstep waits and lost
datagrams").

- A report the ground station sent once and that is lost must not leave the simulator waiting
  on its silence rule (``simulator.loop.FLOW_SILENCE_S``, 2 s of wall time): the release of a
  clock hold (SIM_CLOCK_HOLD, hold 0) and the end of flow control (SIM_CLOCK_CONSUMED, lead 0)
  repeat every ``FLOW_REPORT_S`` until the vehicle's clock is seen past where they left the
  simulator, as the hold and the reports themselves do. Each test drops the first copy (the
  fake simulator never acts on it) and moves the client's wall clock by hand.
- A stalled pair says what it waits for: ``gcs fly``'s stall error carries the simulator's
  answer to a state request and whether the autopilot answers a command; the simulator's
  summary names its longest wait for a reply and the frame.

No verdict depends on the machine's speed: the waits only bound a failure, and the stall and
the silent autopilot are the tests' own (a clock that never moves, an autopilot that stops)."""

from __future__ import annotations

import random
import socket
import threading
import time
from typing import Any

import numpy as np
import pytest
from procs import AnsweringAutopilot
from test_flow_control import _Clock  # (the wall clock that moves only when told)

import gcs.client
from gcs.client import FLOW_REPORT_S, GcsClient
from gcs.lab import flight
from gcs.lab.scenarios import FlightSpec
from protocols import ports
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.ports import find_free_instance
from protocols.vehicle import load_vehicle
from simulator import loop as sim_loop
from simulator.core import SimulatorCore
from simulator.loop import LoopOptions, SimulatorLoop
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig


def _received(sock: socket.socket, msg_id: int, expect: int = 0) -> list[Any]:
    """The messages of type ``msg_id`` that reached ``sock`` (the fake simulator's truth link):
    waiting for ``expect`` of them (a bound on a failure only), then those already queued."""
    codec = MavCodec(1, 25)
    out: list[Any] = []
    deadline = time.monotonic() + 10.0
    while True:
        waiting = len(out) < expect and time.monotonic() < deadline
        try:
            data = sock.recv(65535) if waiting else sock.recv(65535, socket.MSG_DONTWAIT)
        except (BlockingIOError, TimeoutError):
            if waiting:
                continue
            return out
        out += [m for m in codec.parse(data) if m.get_msgId() == msg_id]


def _truth_at(sim: socket.socket, client: GcsClient, n: int, t_usec: int) -> None:
    """The fake simulator's truth stream at ``t_usec``, taken in by ``client``."""
    sim.sendto(MavCodec(1, 25).hil_state_quaternion(t_usec, [1.0, 0.0, 0.0, 0.0], [0.0] * 3,
                                                    [0.0] * 3, [0.0] * 3, [0.0, 0.0, -9.81]),
               (ports.LOCALHOST, ports.truth_port(n)))
    deadline = time.monotonic() + 30.0  # (a bound on a failure only)
    while client.state.vehicle_time_s != t_usec * 1e-6 and time.monotonic() < deadline:
        client.poll(0.01)
    assert client.state.vehicle_time_s == pytest.approx(t_usec * 1e-6)


@pytest.fixture
def sim() -> Any:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the simulator's truth socket
    s.bind((ports.LOCALHOST, 0))
    s.settimeout(0.1)
    yield s
    s.close()


def test_a_lost_clock_release_is_repeated_until_the_clock_moves_past_the_hold(
        sim: socket.socket, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr(gcs.client, "time", clock)
    n = find_free_instance()
    with GcsClient(n) as client:
        _truth_at(sim, client, n, 1_000_000)
        client.hold_clock(1.0)
        client.hold_clock(None)
        sent = [(m.time_usec, m.hold)
                for m in _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD, 2)]
        assert sent == [(1_000_000, 1), (0, 0)]  # the release: lost on the way
        for _ in range(3):
            client.poll(0.0)
        assert _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD) == []  # (once a period)
        clock.now += 1.5 * FLOW_REPORT_S
        client.poll(0.0)
        again = _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD, 1)
        assert [(m.time_usec, m.hold) for m in again] == [(0, 0)]
        # the clock past the hold: the release took, nothing more to say
        _truth_at(sim, client, n, 1_004_000)
        _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD)
        clock.now += 10 * FLOW_REPORT_S
        for _ in range(3):
            client.poll(0.0)
            clock.now += 1.5 * FLOW_REPORT_S
        assert _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD) == []


def test_a_lost_end_of_flow_control_is_repeated_until_the_clock_passes_the_last_limit(
        sim: socket.socket, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr(gcs.client, "time", clock)
    n = find_free_instance()
    with GcsClient(n, flow_lead_s=0.5) as client:
        _truth_at(sim, client, n, 200_000)
        reports = _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED, 1)
        assert [(m.time_usec, m.lead_usec) for m in reports] == [(0, 500_000)]  # limit 0.5 s
        client.end_flow_control()
        ends = _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED, 1)
        assert [m.lead_usec for m in ends] == [0]  # lost on the way
        clock.now += 1.5 * FLOW_REPORT_S
        client.poll(0.0)
        assert [m.lead_usec for m in _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED, 1)] \
            == [0]
        # the clock past the last limit (0.5 s): the end took
        _truth_at(sim, client, n, 600_000)
        _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED)
        for _ in range(3):
            clock.now += 1.5 * FLOW_REPORT_S
            client.poll(0.0)
        assert _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED) == []


def test_a_client_that_never_held_the_clock_sends_no_release(
        sim: socket.socket, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr(gcs.client, "time", clock)
    n = find_free_instance()
    with GcsClient(n) as client:
        _truth_at(sim, client, n, 1_000_000)
        client.end_flow_control()  # (flow control was never on: one report, as before)
        assert [m.lead_usec for m in _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED, 1)] \
            == [0]
        for _ in range(3):
            clock.now += 1.5 * FLOW_REPORT_S
            client.poll(0.0)
        assert _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_HOLD) == []
        assert _received(sim, mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED) == []


def test_a_stalled_flight_says_what_the_simulator_and_the_autopilot_answer(
        sim: socket.socket, monkeypatch: pytest.MonkeyPatch) -> None:
    """The clock stands (a fake simulator that answers state requests, no autopilot): the
    stall's error carries the simulator's answer and says the autopilot answered nothing."""
    monkeypatch.setattr(flight, "STALL_ASK_TRIES", 1)
    n = find_free_instance()
    hil = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the simulator's HIL port
    hil.bind((ports.LOCALHOST, 0))
    hil.settimeout(0.05)
    stop = threading.Event()
    tcodec = MavCodec(1, 25)

    def answer() -> None:  # as simulator.loop's _answer_state: a text, then the ACK
        while not stop.is_set():
            try:
                data = hil.recv(65535)
            except TimeoutError:
                continue
            for m in tcodec.parse(data):
                if m.get_msgId() == mav.MAVLINK_MSG_ID_COMMAND_LONG:
                    text = b"autopilot silent 9.0 s: clock held at 12.620 s"
                    sim.sendto(tcodec.encode(tcodec.mav.statustext_encode(
                        mav.MAV_SEVERITY_WARNING, text)) + tcodec.encode(
                            tcodec.mav.command_ack_encode(m.command, mav.MAV_RESULT_ACCEPTED,
                                                          0, 0, 255, 190)),
                        (ports.LOCALHOST, ports.truth_port(n)))

    t = threading.Thread(target=answer)
    t.start()
    try:
        with GcsClient(n, simulator_addr=hil.getsockname()) as client:
            _truth_at(sim, client, n, 12_612_000)
            f = flight._Flight(client, FlightSpec(duration_s=20.0),
                               flight.FlyOptions(stall_timeout_s=0.2))
            client.listeners.append(f.on_message)
            f.t0_s = 1.5
            with pytest.raises(flight.FlightError) as err:
                f.fly_to_end()
    finally:
        stop.set()
        t.join()
        hil.close()
    text = str(err.value)
    assert text.startswith("the autopilot's clock stopped at 12.612 s for 0.2 s")
    assert "autopilot silent 9.0 s: clock held at 12.620 s" in text
    assert "the autopilot did not answer a command (1 tries of 0.5 s)" in text


@pytest.mark.parametrize("kernel_io", [True, False], ids=["kernel", "python-sockets"])
def test_the_simulators_summary_says_how_long_it_waited_for_a_reply_and_at_which_frame(
        kernel_io: bool) -> None:
    """An autopilot that falls silent at frame ``T`` (no reply, no resend answered): the
    simulator's one-line summary (its log in ``gcs demo``) names the wait and the frame, so a
    stalled pair's log tells whose answer was missing."""
    inst = find_free_instance(start=40 + random.randrange(400))
    core = SimulatorCore(load_vehicle("paper"), PlantConfig(), SensorConfig(),
                         rng=np.random.default_rng(1))
    t_silent = 20 * core.dt_usec
    lp = SimulatorLoop(core, LoopOptions(instance=inst))
    lp.kernel_io = kernel_io and lp.kernel_io
    ap = AnsweringAutopilot(("127.0.0.1", ports.simulator_port(inst)),
                            lambda codec, t: codec.hil_actuator_controls(t, [0.0] * 4, 0, 1),
                            until_usec=t_silent)
    done = threading.Event()

    def stop_when_said() -> None:  # (the stop follows the simulator's own counter)
        # The longest wait at the silent frame: an answer starved late at an earlier frame
        # may be the longest for a while, the silent frame's wait grows past it. (60 s:
        # only a simulator that never counts the silent wait gets there.)
        deadline = time.monotonic() + 60.0
        while not done.wait(0.01):
            if (lp.stats.reply_wait_s >= sim_loop.REPLY_WAIT_SAID_S
                    and lp.stats.reply_wait_at_s == pytest.approx(t_silent * 1e-6)
                    or time.monotonic() > deadline):
                lp.stop()
                return

    watcher = threading.Thread(target=stop_when_said, daemon=True)
    ap.start()
    watcher.start()
    try:
        lp.run()
    finally:
        done.set()
        ap.done.set()
        ap.join(2.0)
        watcher.join(2.0)
        lp.close()
    assert lp.stats.reply_wait_at_s == pytest.approx(t_silent * 1e-6)
    assert f"for the reply at {t_silent * 1e-6:.3f} s" in lp.stats.summary(core, False)
