"""Lockstep flow control, the ground station's side: ``GcsClient(flow_lead_s=...)`` tells the
simulator (on the truth link, where the simulator's truth stream comes from) how far it has
taken in the autopilot's streams: SIM_CLOCK_CONSUMED(time_usec, lead_usec)."""

from __future__ import annotations

import socket
import time
from dataclasses import replace
from typing import Any

import pytest

import gcs.client
from gcs.client import FLOW_BUFFER_SHARE, FLOW_CREDIT_WALL_S, FLOW_REPORT_S, GcsClient
from gcs.lab import flight
from gcs.lab.scenarios import FlightSpec
from protocols import ports
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec
from protocols.ports import find_free_instance


def _recv_all(sock: socket.socket) -> list[object]:
    codec = MavCodec(1, 25)
    out: list[object] = []
    while True:
        try:
            data = sock.recv(65535)
        except (BlockingIOError, TimeoutError):
            return out
        out += codec.parse(data)


class _Clock:
    """``gcs.client``'s ``time`` with a wall clock that moves only when told (``now``): the
    flow control's rate limit is checked on this clock, not on how fast the test runs."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.sleep = time.sleep
        self.time = time.time

    def monotonic(self) -> float:
        return self.now


@pytest.mark.parametrize("lead_s", [0.5, 0.0])
def test_client_reports_what_it_took_in_to_the_truth_link_peer(
        lead_s: float, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr(gcs.client, "time", clock)
    n = find_free_instance()
    sim_truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the simulator's truth link
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the autopilot's API link
    ap.bind((ports.LOCALHOST, ports.api_local_port(n)))
    sim_truth.bind((ports.LOCALHOST, 0))
    sim_truth.settimeout(0.2)
    tcodec, acodec = MavCodec(1, 25), MavCodec(1, 1)
    with GcsClient(n, flow_lead_s=lead_s) as client:
        gcs_api = (ports.LOCALHOST, ports.api_remote_port(n))
        truth_port = (ports.LOCALHOST, ports.truth_port(n))
        # the autopilot's own streams are at 2.5 s; the truth stream runs ahead (4.0 s) and
        # comes second (the truth link's peer, where reports go, is known from it on)
        ap.sendto(acodec.pack(mav.MAVLink_attitude_message, 2500, 0.0, 0.0, 0.0, 0.0,
                              0.0, 0.0), gcs_api)
        sim_truth.sendto(tcodec.hil_state_quaternion(4_000_000, [1.0, 0.0, 0.0, 0.0],
                                                     [0.0] * 3, [0.0] * 3, [0.0] * 3,
                                                     [0.0, 0.0, -9.81]), truth_port)
        deadline = time.monotonic() + 30.0  # (a bound on a failure only)
        while ((client.state.vehicle_time_s != 4.0 or client.state.autopilot_time_s != 2.5)
               and time.monotonic() < deadline):
            client.poll(0.01)
        assert client.state.vehicle_time_s == pytest.approx(4.0)
        assert client.state.autopilot_time_s == pytest.approx(2.5)
        for _ in range(20):  # the clocks stand, the wall clock too: nothing new to say
            client.poll(0.0)
        got = _consumed(sim_truth)
        if lead_s == 0.0:
            assert got == []  # off: nothing sent
            return
        # once, when the clock moved on: not at every poll
        assert [(m.time_usec, m.lead_usec) for m in got] == [(2_500_000, 500_000)]
        # the autopilot's clock, not the truth's: what was taken in of what is recorded; again
        # once FLOW_REPORT_S of wall time passed, and only then
        clock.now += 0.999 * FLOW_REPORT_S
        client.poll(0.0)
        assert _consumed(sim_truth) == []
        clock.now += 0.002 * FLOW_REPORT_S
        for _ in range(5):
            client.poll(0.0)
        assert [(m.time_usec, m.lead_usec) for m in _consumed(sim_truth)] == [
            (2_500_000, 500_000)]
        client.end_flow_control()
        end = _consumed(sim_truth)
        assert end and end[-1].lead_usec == 0
        assert client.flow_lead_s == 0.0
    ap.close()
    sim_truth.close()


def test_reports_come_per_quarter_lead_taken_in_or_when_the_simulator_nears_its_limit() -> None:
    """The autopilot's clock steps 10 ms a poll (a lead of 1 s: a report per 250 ms taken in,
    or per FLOW_REPORT_S of wall time), until the truth says the simulator is half way to the
    limit it was given: then the next step is reported at once."""
    n = find_free_instance()
    sim_truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind((ports.LOCALHOST, ports.api_local_port(n)))
    sim_truth.bind((ports.LOCALHOST, 0))
    sim_truth.settimeout(0.2)
    tcodec, acodec = MavCodec(1, 25), MavCodec(1, 1)

    def truth(t_us: int) -> None:
        sim_truth.sendto(tcodec.hil_state_quaternion(t_us, [1.0, 0.0, 0.0, 0.0], [0.0] * 3,
                                                     [0.0] * 3, [0.0] * 3, [0.0, 0.0, -9.81]),
                         (ports.LOCALHOST, ports.truth_port(n)))

    def reports() -> list[Any]:
        return [m for m in _recv_all(sim_truth)
                if m.get_msgId() == mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED]  # type: ignore[attr-defined]

    with GcsClient(n, flow_lead_s=1.0, gather_s=0.0) as client:
        gcs_api = (ports.LOCALHOST, ports.api_remote_port(n))
        truth(1_000_000)
        t = time.monotonic()
        for k in range(30):  # 1.01 ... 1.30 s taken in
            ap.sendto(acodec.pack(mav.MAVLink_attitude_message, 1010 + 10 * k, 0.0, 0.0, 0.0,
                                  0.0, 0.0, 0.0), gcs_api)
            client.wait_until(lambda k=k: client.state.autopilot_time_s >= 1.0099 + 0.01 * k,
                              5.0)
        polled_s = time.monotonic() - t
        got = reports()
        assert got and got[0].time_usec == 1_010_000  # the first one at once
        # per 250 ms taken in (0.29 s: one more), or per FLOW_REPORT_S: not one a poll (30)
        assert len(got) <= 2 + polled_s / FLOW_REPORT_S
        # a step of 10 ms (less than a quarter lead), within FLOW_REPORT_S: reported only
        # once the simulator's clock is more than half a lead past the last report
        st = client.state
        now = time.monotonic()
        client._flow_sent_wall = now
        base = client._flow_sent_us
        st.autopilot_time_s = (base + 10_000) * 1e-6
        st.truth_time_s = (base + 400_000) * 1e-6
        client._report_consumed(now)
        assert reports() == []
        st.truth_time_s = (base + 600_000) * 1e-6
        client._report_consumed(now)
        assert [m.time_usec for m in reports()] == [base + 10_000]
    ap.close()
    sim_truth.close()


@pytest.mark.parametrize(("speed", "gather_s", "want_s"), [
    (0.0, 0.001, 0.001),  # no clock seen yet: gather_s
    (200.0, 0.001, 0.001),  # fast: 1 ms holds 0.2 s of sim time
    (50.0, 0.001, 0.004),  # slower: GATHER_SIM_S (0.2 s) of sim time
    (1.0, 0.001, 0.01),  # real time: at most GATHER_MAX_S
    (5.0, 0.0, 0.0),  # 0: every datagram at once
])
def test_the_gather_holds_enough_sim_time(speed: float, gather_s: float, want_s: float) -> None:
    with GcsClient(find_free_instance(), truth=False, gather_s=gather_s) as client:
        client.clock_speed = speed
        assert client.gather_wall_s() == pytest.approx(want_s)


def test_clock_speed_is_measured_over_a_wall_window() -> None:
    with GcsClient(find_free_instance(), truth=False) as client:
        st = client.state
        st.vehicle_time_s, st.vehicle_time_wall_s = 10.0, 100.0
        client._measure_speed()
        assert client.clock_speed == 0.0  # the window's start
        st.vehicle_time_s, st.vehicle_time_wall_s = 10.5, 100.01
        client._measure_speed()
        assert client.clock_speed == 0.0  # shorter than SPEED_WINDOW_S: not yet
        st.vehicle_time_s, st.vehicle_time_wall_s = 12.0, 100.1
        client._measure_speed()
        assert client.clock_speed == pytest.approx(20.0)


@pytest.mark.parametrize(("speed", "load", "buffer", "want_s"), [
    (0.0, 250e3, 8 << 20, 0.5),  # no speed measured yet: the lead asked for
    (100.0, 0.0, 8 << 20, 0.5),  # nothing received yet
    (1.0, 250e3, 8 << 20, 0.5),  # slow: FLOW_CREDIT_WALL_S of it is less than the lead
    (100.0, 250e3, 1 << 30, 100.0 * FLOW_CREDIT_WALL_S),  # fast: the credit (25 s)
    (100.0, 250e3, 8 << 20, FLOW_BUFFER_SHARE * (8 << 20) / 250e3),  # what the buffer holds
    (100.0, 250e3, 212992, 0.5),  # a small buffer: never less than the lead asked for
])
def test_the_lead_grows_with_the_clock_speed_as_far_as_the_buffers_hold_it(
        speed: float, load: float, buffer: int, want_s: float) -> None:
    with GcsClient(find_free_instance(), truth=False, flow_lead_s=0.5) as client:
        assert client.rx_buffer_bytes > 0  # (the kernel's SO_RCVBUF)
        client.clock_speed, client.rx_load, client.rx_buffer_bytes = speed, load, buffer
        assert client.flow_lead_now_s() == pytest.approx(want_s)
        client.flow_lead_s = 0.0
        assert client.flow_lead_now_s() == 0.0  # off: no credit either


def test_the_receive_load_is_measured_per_sim_second(monkeypatch: pytest.MonkeyPatch) -> None:
    """Receive-buffer bytes per sim s over the speed window: twice the bytes plus
    FLOW_DATAGRAM_COST a datagram (what the kernel counts a datagram as), per sim s."""
    clock = _Clock()
    monkeypatch.setattr(gcs.client, "time", clock)
    n = find_free_instance()
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    acodec = MavCodec(1, 1)
    with GcsClient(n, truth=False, gather_s=0.0) as client:
        gcs_api = (ports.LOCALHOST, ports.api_remote_port(n))
        sizes = []
        for k in range(2):  # 1.0 s and 1.5 s of the vehicle's clock, one wall s apart
            frame = acodec.pack(mav.MAVLink_attitude_message, 1000 + 500 * k, 0.0, 0.0, 0.0,
                                0.0, 0.0, 0.0)
            sizes.append(len(frame))
            ap.sendto(frame, gcs_api)
            for _ in range(500):  # (a bound on a failure only)
                if client.state.autopilot_time_s >= 0.999 + 0.5 * k:
                    break
                client.poll(0.01)
            clock.now += 1.0
        assert client.clock_speed == pytest.approx(0.5)
        assert client.rx_load == pytest.approx(
            (2 * sizes[1] + gcs.client.FLOW_DATAGRAM_COST) / 0.5)
    ap.close()


def test_a_run_is_reported_before_its_listeners_take_it() -> None:
    """The report goes out once a run's clocks are known, before the listeners (the
    recording) take the run: a listener that takes long holds no frame back."""
    n = find_free_instance()
    sim_truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind((ports.LOCALHOST, ports.api_local_port(n)))
    sim_truth.bind((ports.LOCALHOST, 0))
    sim_truth.settimeout(0.2)
    tcodec, acodec = MavCodec(1, 25), MavCodec(1, 1)
    seen: list[list[tuple[int, int]]] = []
    with GcsClient(n, flow_lead_s=0.5) as client:
        client.batch_listeners.append(lambda streams: seen.append(
            [(m.time_usec, m.lead_usec) for m in _consumed(sim_truth)]))
        sim_truth.sendto(tcodec.hil_state_quaternion(2_000_000, [1.0, 0.0, 0.0, 0.0],
                                                     [0.0] * 3, [0.0] * 3, [0.0] * 3,
                                                     [0.0, 0.0, -9.81]),
                         (ports.LOCALHOST, ports.truth_port(n)))
        client.wait_until(lambda: client.truth_peer is not None, 5.0)
        seen.clear()  # (the truth's own run and its report)
        _consumed(sim_truth)
        ap.sendto(acodec.pack(mav.MAVLink_attitude_message, 2500, 0.0, 0.0, 0.0, 0.0, 0.0,
                              0.0), (ports.LOCALHOST, ports.api_remote_port(n)))
        client.wait_until(lambda: bool(seen), 5.0)
    assert seen == [[(2_500_000, 500_000)]]
    ap.close()
    sim_truth.close()


def _consumed(sock: socket.socket) -> list[Any]:
    return [m for m in _recv_all(sock)
            if m.get_msgId() == mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED]  # type: ignore[attr-defined]


def _stamps(frames: list[bytes]) -> list[int]:
    codec = MavCodec(255, 190)
    return [m.time_boot_ms for f in frames for m in codec.parse(f)]  # type: ignore[attr-defined]


def test_the_limit_granted_is_never_past_the_newest_setpoint_sent(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A short flight set up on a held clock (the speed meter's peak still 1x: a setpoint lead
    of 3 s) in a pair that runs 25x (a credit of 0.25 s of wall: 6.25 s): a run taken in at
    5.616 s while this view was at 4.412 s granted the simulator 11.87 s with setpoints sent
    up to 7.4 s, and the autopilot lost offboard at 8.2 s while the recording took its time.
    The lead kept ahead covers twice the credit, and the limit is cut at the newest stamp
    sent (``flow_cover_s``); a cut report is renewed as soon as the stream moves on."""
    clock = _Clock()
    monkeypatch.setattr(gcs.client, "time", clock)
    n = find_free_instance()
    sim_truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim_truth.bind((ports.LOCALHOST, 0))
    sim_truth.settimeout(0.2)
    sent: list[bytes] = []
    with GcsClient(n, flow_lead_s=0.5) as client:
        sim_truth.sendto(MavCodec(1, 25).hil_state_quaternion(
            500_000, [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0, 0.0, -9.81]),
            (ports.LOCALHOST, ports.truth_port(n)))
        assert client.wait_until(lambda: client.truth_peer is not None, 5.0)
        client.send_frames = sent.extend  # type: ignore[method-assign]
        f = flight._Flight(client, replace(FlightSpec(), duration_s=3.0, trajectory="hover"),
                           flight.FlyOptions(flow_lead_s=0.5))
        st = client.state
        f.setpoints.start_hold((0.0, 0.0, -1.0), 0.0)  # held at 0.5 s: the whole trajectory
        f.setpoints.start_trajectory(1500)
        f.setpoints.pump_flight()
        client.clock_speed, client.rx_load, client.rx_buffer_bytes = 25.0, 250e3, 8 << 20
        assert client.flow_lead_now_s() == pytest.approx(6.25)
        st.vehicle_time_s = st.autopilot_time_s = st.truth_time_s = 4.412
        f.setpoints.pump_flight()
        _consumed(sim_truth)
        now = clock.monotonic()
        client._report_consumed(now, 5.616, 5.6)  # a run taken in, before its listeners
        (m,) = _consumed(sim_truth)
        assert m.time_usec == 5_616_000
        assert m.time_usec + m.lead_usec <= max(_stamps(sent)) * 1000
        assert client.flow_cover_s == max(_stamps(sent)) * 1e-3
        # a run far ahead of the stream: the limit is the newest stamp sent, exactly
        cover_us = round(client.flow_cover_s * 1e6)
        client._report_consumed(now, cover_us * 1e-6 - 1.0, cover_us * 1e-6 - 1.0)
        (m,) = _consumed(sim_truth)
        assert (m.time_usec, m.lead_usec) == (cover_us - 1_000_000, 1_000_000)
        client.end_flow_control()  # the end's limit: the latest report's (cut) one
        assert client._flow_end_us == cover_us
        assert [e.lead_usec for e in _consumed(sim_truth)] == [0]
        client.flow_lead_s = 0.5
        # past the cover (a stream that fell behind): held where it is, never lead 0 (off)
        client._report_consumed(now, cover_us * 1e-6 + 0.1, cover_us * 1e-6 + 0.1)
        (m,) = _consumed(sim_truth)
        assert (m.time_usec, m.lead_usec) == (cover_us + 100_000, 1)
        # the stream moves on: the larger limit goes out at once, not a FLOW_REPORT_S later
        st.vehicle_time_s = st.autopilot_time_s = st.truth_time_s = cover_us * 1e-6 + 0.1
        f.setpoints.pump_flight()
        client._report_consumed(now)
        (m,) = _consumed(sim_truth)
        assert m.lead_usec == pytest.approx(6.25e6)
        assert m.time_usec + m.lead_usec <= max(_stamps(sent)) * 1000
    sim_truth.close()
