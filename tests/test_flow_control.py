"""Lockstep flow control, the ground station's side: ``GcsClient(flow_lead_s=...)`` tells the
simulator (on the truth link, where the simulator's truth stream comes from) how far it has
taken in the autopilot's streams: SIM_CLOCK_CONSUMED(time_usec, lead_usec)."""

from __future__ import annotations

import socket
import time

import pytest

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


@pytest.mark.parametrize("lead_s", [0.5, 0.0])
def test_client_reports_what_it_took_in_to_the_truth_link_peer(lead_s: float) -> None:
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
        # the truth stream runs ahead (4.0 s); the autopilot's own streams are at 2.5 s
        sim_truth.sendto(tcodec.hil_state_quaternion(4_000_000, [1.0, 0.0, 0.0, 0.0],
                                                     [0.0] * 3, [0.0] * 3, [0.0] * 3,
                                                     [0.0, 0.0, -9.81]), truth_port)
        ap.sendto(acodec.pack(mav.MAVLink_attitude_message, 2500, 0.0, 0.0, 0.0, 0.0, 0.0,
                              0.0), gcs_api)
        t = time.monotonic()
        for _ in range(20):
            client.poll(0.01)
        polled_s = time.monotonic() - t
        assert client.state.vehicle_time_s == pytest.approx(4.0)
        assert client.state.autopilot_time_s == pytest.approx(2.5)
        got = [m for m in _recv_all(sim_truth)
               if m.get_msgId() == mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED]  # type: ignore[attr-defined]
        if lead_s == 0.0:
            assert got == []  # off: nothing sent
            return
        assert got, "no SIM_CLOCK_CONSUMED"
        # the autopilot's clock, not the truth's: what was taken in of what is recorded
        assert got[-1].time_usec == 2_500_000  # type: ignore[attr-defined]
        assert got[-1].lead_usec == 500_000  # type: ignore[attr-defined]
        # only when it moves on, or every FLOW_REPORT_S: not at every poll
        assert len(got) <= 2 + polled_s / FLOW_REPORT_S
        client.end_flow_control()
        end = [m for m in _recv_all(sim_truth)
               if m.get_msgId() == mav.MAVLINK_MSG_ID_SIM_CLOCK_CONSUMED]  # type: ignore[attr-defined]
        assert end and end[-1].lead_usec == 0  # type: ignore[attr-defined]
        assert client.flow_lead_s == 0.0
    ap.close()
    sim_truth.close()
