"""System test: pymavlink's ``mavwp`` (the loader MAVProxy's ``wp load`` uses) against the real
simulator and autopilot processes on loopback: a QGC WPL 110 mission file loaded, uploaded by
the MAVLink mission protocol (MISSION_COUNT, the autopilot's requests answered item by item,
MISSION_ACK), downloaded back (MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item) and compared
field by field; then cleared."""

from __future__ import annotations

import os
import random
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from procs import start, stop, wait_autopilot
from pymavlink import mavutil, mavwp  # noqa: E402  (MAVLINK20 must be set before the import)

from protocols import ports  # noqa: E402
from protocols.units import ned_to_geodetic  # noqa: E402

pytestmark = pytest.mark.system
M = mavutil.mavlink
WAIT_S = 60.0  # per reply: only bounds a dead process


def _mission_file(path: Path) -> None:
    """Six items as QGroundControl's WPL 110 text: takeoff, waypoints, speed, loiter, RTL."""
    rows = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 3.0)]
    for n, e, hold in ((5.0, 0.0, 0.0), (5.0, 5.0, 1.0)):
        lat, lon, _ = ned_to_geodetic(n, e, 0.0)
        rows.append((M.MAV_CMD_NAV_WAYPOINT, hold, 0.5, lat, lon, 3.0))
    rows.append((M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 1.5, 0.0, 0.0, 0.0))
    lat, lon, _ = ned_to_geodetic(0.0, 5.0, 0.0)
    rows.append((M.MAV_CMD_NAV_LOITER_TIME, 2.0, 0.0, lat, lon, 4.0))
    rows.append((M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0, 0.0, 0.0))
    lines = ["QGC WPL 110"]
    for i, (cmd, p1, p2, lat, lon, alt) in enumerate(rows):
        frame = (M.MAV_FRAME_MISSION if cmd in (M.MAV_CMD_DO_CHANGE_SPEED,
                                                M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
                 else M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        lines.append(f"{i}\t0\t{frame}\t{cmd}\t{p1}\t{p2}\t0\t0\t{lat:.7f}\t{lon:.7f}\t{alt}\t1")
    path.write_text("\n".join(lines) + "\n")


def _recv(conn: Any, kinds: list[str]) -> Any:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kinds, blocking=True, timeout=0.1)
        if m is not None and m.get_srcSystem() == 1:
            return m
    raise AssertionError(f"no {kinds} within {WAIT_S} s")


def _upload(conn: Any, wp: mavwp.MAVWPLoader) -> int:
    """MAVProxy's way: MISSION_COUNT, each request answered with the loader's item; the ACK."""
    conn.mav.mission_count_send(1, 1, wp.count(), M.MAV_MISSION_TYPE_MISSION)
    while True:
        m = _recv(conn, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
        if m.get_type() == "MISSION_ACK":
            return int(m.type)
        item = wp.wp(m.seq)
        item.target_system, item.target_component = 1, 1
        conn.mav.send(item)


def _download(conn: Any) -> list[Any]:
    conn.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    count = _recv(conn, ["MISSION_COUNT"]).count
    items = []
    for seq in range(count):
        while True:  # (a request lost on a busy loopback: ask again)
            conn.mav.mission_request_int_send(1, 1, seq, M.MAV_MISSION_TYPE_MISSION)
            try:
                m = _recv(conn, ["MISSION_ITEM_INT"])
            except AssertionError:
                continue
            if m.seq == seq:
                items.append(m)
                break
    conn.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
    return items


def test_mavwp_upload_download_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "mission.txt"
    _mission_file(path)
    wp = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert wp.load(str(path)) == 6
    n = ports.find_free_instance(random.randint(481, 520))
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                      source_system=255, source_component=190)
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
    try:
        # the loop's HEARTBEAT (the boot announcer's come while a cold cache compiles)
        assert wait_autopilot(conn) is not None
        assert _upload(conn, wp) == M.MAV_MISSION_ACCEPTED
        got = _download(conn)
        assert len(got) == 6
        for seq, m in enumerate(got):
            sent = wp.wp(seq)
            assert (m.seq, m.frame, m.command) == (seq, sent.frame, sent.command)
            assert (m.param1, m.param2, m.z) == pytest.approx((sent.param1, sent.param2, sent.z))
            if sent.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT:  # float32 deg -> degE7
                assert m.x == round(float(np.float32(sent.x)) * 1e7)
                assert m.y == round(float(np.float32(sent.y)) * 1e7)
        cur = _recv(conn, ["MISSION_CURRENT"])
        assert cur.seq == 0 and cur.total == 6
        conn.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        assert _recv(conn, ["MISSION_ACK"]).type == M.MAV_MISSION_ACCEPTED
        conn.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        assert _recv(conn, ["MISSION_COUNT"]).count == 0
    finally:
        rc_ap = stop(ap)
        rc_sim = stop(sim)
        conn.close()
    assert rc_ap == 0 and rc_sim == 0
