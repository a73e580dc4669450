"""System tests: hostile input to a real ``python -m autopilot`` (with its simulator) on loopback.

Regressions for issue 10: a setpoint with x = 3e38 killed the autopilot (defect 1); 1000
source ports made it stop serving ground stations (defect 3); with ``--params`` where nothing
can be written, PARAM_SET was answered with the new value and lost at the next start (defect
5). Every verdict is on what was answered; the waits are generous and only bound a failure.
"""

from __future__ import annotations

import os
import random
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from procs import start, stop, wait_autopilot
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

from protocols import ports  # noqa: E402

pytestmark = pytest.mark.system
M = mavutil.mavlink
POS = 0b0000_1001_1111_1000  # position only (velocity, acceleration, yaw rate ignored)


class Pair:
    def __init__(self, tmp: Path) -> None:
        mavutil.set_dialect("common")  # (a test that ran before may have left another one)
        self.n = n = ports.find_free_instance(random.randint(100, 400))
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                               source_system=255, source_component=190)
        self.sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
        self.ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth",
                         "--params", str(tmp / "no-such-dir" / "params.json")])
        self.seen: list[Any] = []  # every message received since ``mark``

    def close(self) -> None:
        stop(self.ap)
        stop(self.sim)
        self.conn.close()

    def mark(self) -> None:
        self.seen = []

    def wait(self, pred: Any, timeout_s: float = 120.0, resend: Any = None) -> Any:
        """The first message ``pred`` accepts (since ``mark``, or arriving within
        ``timeout_s``), resending ``resend()`` every second."""
        for m in self.seen:
            if pred(m):
                return m
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < deadline:
            if resend is not None and time.monotonic() >= next_send:
                resend()
                next_send = time.monotonic() + 1.0
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            self.seen.append(m)
            if pred(m):
                return m
        return None

    def command(self, cmd: int, *p: float) -> int | None:
        self.mark()
        p7 = [*p, *([0.0] * (7 - len(p)))]
        m = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                      resend=lambda: self.conn.mav.command_long_send(1, 1, cmd, 0, *p7))
        return None if m is None else int(m.result)

    def setpoint(self, x: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS,
                                                         x, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pair]:
    p = Pair(tmp_path_factory.mktemp("hostile"))
    try:
        assert wait_autopilot(p.conn, ready=True) is not None, "no HEARTBEAT"
        yield p
    finally:
        p.close()


def test_unwritable_params_set_answers_the_old_value_and_says_why(pair: Pair) -> None:
    pair.mark()
    pv = pair.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "EFL_KV",
                   resend=lambda: pair.conn.mav.param_set_send(1, 1, b"EFL_KV", 4.5,
                                                               M.MAV_PARAM_TYPE_REAL32))
    assert pv is not None and pv.param_value == 8.0  # (was: 4.5, and 8.0 after a restart)
    st = pair.wait(lambda m: m.get_type() == "STATUSTEXT" and "not saved" in m.text)
    assert st is not None


def test_setpoint_x_3e38_is_refused_and_the_autopilot_keeps_answering(pair: Pair) -> None:
    assert pair.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    for _ in range(5):
        pair.setpoint(0.0)
    assert pair.command(M.MAV_CMD_DO_SET_MODE, float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                        6.0) == M.MAV_RESULT_ACCEPTED
    for _ in range(3):
        pair.setpoint(3e38)
    # 20 s of the autopilot's clock later (20 HEARTBEATs) still alive and answering (it was
    # not: OverflowError in its telemetry), and it said why; a good setpoint with every beat
    # keeps offboard (COM_OF_LOSS_T), however fast the pair runs
    pair.mark()
    beats = 0
    while beats < 20 and pair.wait(lambda m: m.get_type() == "HEARTBEAT") is not None:
        beats += 1
        pair.seen = [m for m in pair.seen if m.get_type() != "HEARTBEAT"]
        pair.setpoint(0.0)
    err = "" if pair.ap.poll() is None or pair.ap.stderr is None else pair.ap.stderr.read()
    assert beats == 20, err[-2000:]
    r = pair.command(M.MAV_CMD_REQUEST_MESSAGE, float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert r == M.MAV_RESULT_ACCEPTED and pair.ap.poll() is None
    st = pair.wait(lambda m: m.get_type() == "STATUSTEXT" and "SP refused" in m.text,
                   resend=lambda: pair.setpoint(3e38))
    assert st is not None and "EFL_SP_MAX_HOR" in st.text
    # still in offboard on the last good setpoint
    pair.mark()
    lp = pair.wait(lambda m: m.get_type() == "POSITION_TARGET_LOCAL_NED",
                   resend=lambda: pair.setpoint(0.0))
    assert lp is not None and abs(lp.x) < 1.0
    assert pair.ap.poll() is None


def test_1000_source_ports_then_ground_stations_are_still_served(pair: Pair) -> None:
    dest = ("127.0.0.1", ports.gcs_local_port(pair.n))
    g = M.MAVLink(None, srcSystem=200, srcComponent=190)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                     M.MAV_STATE_ACTIVE, 3).pack(g)
    garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    garbage.bind(("127.0.0.1", 0))
    for k in range(1000):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.sendto(hb, dest)  # a valid message from each of 1000 ports, which then close
        s.close()
        garbage.sendto(b"\xfd\x09not mavlink at all", dest)
        if k % 50 == 49:  # the autopilot's socket buffer holds a few hundred: an ACK after
            # each hundred datagrams says it took them in (one socket, in order)
            assert pair.command(M.MAV_CMD_REQUEST_MESSAGE,
                                float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)) is not None
    # the ground station on the default port: commands and parameters answered
    assert pair.command(M.MAV_CMD_REQUEST_MESSAGE,
                        float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)) == M.MAV_RESULT_ACCEPTED
    pair.mark()
    pv = pair.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT",
                   resend=lambda: pair.conn.mav.param_request_read_send(
                       1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert pv is not None
    # a new ground station on a port of its own joins and gets telemetry
    new = mavutil.mavlink_connection(f"udpout:{dest[0]}:{dest[1]}", source_system=201,
                                     source_component=190)
    try:
        deadline = time.monotonic() + 30.0
        got = None
        while time.monotonic() < deadline and got is None:
            new.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                   M.MAV_STATE_ACTIVE)
            got = new.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
        assert got is not None, "a new ground station got no telemetry"
        # the sender of garbage never joined: it speaks again; the new ground station's
        # command after it is answered (the garbage was taken in), then three more ATTITUDEs
        # come, from later passes of the autopilot's loop: a peer would have been sent
        # those too, so its socket holds nothing (an order of events, not a wait)
        garbage.sendto(b"\xfd\x09not mavlink at all", dest)
        ack = None
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and ack is None:
            new.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                      float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0, 0, 0, 0,
                                      0, 0)
            ack = new.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        assert ack is not None, "the new ground station's command was not answered"
        attitudes = 0
        while time.monotonic() < deadline and attitudes < 3:
            if new.recv_match(type="ATTITUDE", blocking=True, timeout=0.5) is not None:
                attitudes += 1
        assert attitudes == 3
    finally:
        new.close()
    garbage.setblocking(False)
    with pytest.raises(BlockingIOError):
        garbage.recv(65535)
    garbage.close()
    assert pair.ap.poll() is None
