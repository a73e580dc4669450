"""Lockstep flow control, the ground station's side: ``GcsClient(flow_lead_s=...)`` tells the
simulator (on the truth link, where the simulator's truth stream comes from) how far it has
taken in the autopilot's streams: SIM_CLOCK_CONSUMED(time_usec, lead_usec)."""

from __future__ import annotations

import socket
import time
from typing import Any

import pytest

import gcs.client
from gcs.client import FLOW_REPORT_S, GcsClient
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


def _consumed(sock: socket.socket) -> list[Any]:
    return [m for m in _recv_all(sock)
            if m.get_msgId() == mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED]  # type: ignore[attr-defined]
