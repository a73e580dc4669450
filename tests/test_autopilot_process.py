"""System test: ``python -m simulator`` and ``python -m autopilot`` on a free instance, driven by
pymavlink's mavutil like a ground station: HEARTBEAT, arming, disarming, clean shutdown."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from procs import start, stop, wait_autopilot
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

from protocols import ports  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.system


def _ack(conn: mavutil.mavfile, command: int, deadline: float) -> int | None:
    while time.monotonic() < deadline:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if m is not None and m.command == command:
            return int(m.result)
    return None


def test_heartbeat_arm_disarm_and_clean_shutdown(tmp_path: Path) -> None:
    n = ports.find_free_instance(random.randint(100, 400))
    stats = tmp_path / "stats.json"
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                      source_system=255, source_component=190)
    sim = start(["-m", "simulator", "--instance", str(n)])
    ap = start(["-m", "autopilot", "--instance", str(n), "--stats-out", str(stats),
                 "--params", str(tmp_path / "params.json")])
    try:
        hb = wait_autopilot(conn)
        assert hb is not None, "no HEARTBEAT from the autopilot"
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        assert conn.flightmode == "LOITER"  # pymavlink decodes PX4 modes: AUTO / LOITER
        # BOOT until it can arm (the onboard estimator settles in 3 s of sim time), then the
        # first arm command is accepted: no retries
        hb = wait_autopilot(conn, ready=True)
        assert hb is not None and hb.system_status == mavutil.mavlink.MAV_STATE_STANDBY
        arm = mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        conn.mav.command_long_send(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
        assert _ack(conn, arm, time.monotonic() + 30.0) == mavutil.mavlink.MAV_RESULT_ACCEPTED
        # (every wait below ends at what it waits for; its bound only bounds a dead process)
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None and hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 3.0,
                                mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=30)
        assert pv is not None and pv.param_id == "MIS_TAKEOFF_ALT" and pv.param_value == 3.0
        conn.mav.command_long_send(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
        assert _ack(conn, arm, time.monotonic() + 30.0) == mavutil.mavlink.MAV_RESULT_ACCEPTED
    finally:
        rc_ap = stop(ap)
        rc_sim = stop(sim)
        conn.close()
    err = ap.stderr.read().decode() if ap.stderr else ""
    assert rc_ap == 0, err
    assert rc_sim == 0
    assert stats.exists() and '"frames"' in stats.read_text()
    assert "MIS_TAKEOFF_ALT" in (tmp_path / "params.json").read_text()


def test_bad_option_and_port_in_use_exit_2() -> None:
    r = subprocess.run([sys.executable, "-m", "autopilot", "--rate", "0"], cwd=ROOT,
                       capture_output=True, timeout=120)
    assert r.returncode == 2 and r.stderr.decode().count("\n") == 1
    n = ports.find_free_instance(random.randint(100, 400))
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", ports.gcs_local_port(n)))
    try:
        r = subprocess.run([sys.executable, "-m", "autopilot", "--instance", str(n)], cwd=ROOT,
                           capture_output=True, timeout=120)
    finally:
        s.close()
    assert r.returncode == 2 and "in use" in r.stderr.decode()
