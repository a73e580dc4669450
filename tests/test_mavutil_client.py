"""System test: one simulator + autopilot pair driven by pymavlink's ``mavutil`` as a ground
station would drive PX4 SITL: heartbeat, parameter protocol, commands and their ACKs, message
intervals, AUTOPILOT_VERSION, the empty mission, an offboard hop to 1 m, landing, clean exit."""

from __future__ import annotations

import math
import os
import random
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from procs import start, stop, wait_autopilot
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

from protocols import ports  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.system
M = mavutil.mavlink
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
# position only: ignore velocity, acceleration, yaw, yaw rate
POS_ONLY = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


WAIT_S = 60.0  # what a live pair answers within moments of its clock (bounds a dead process)


def _wait(conn: Any, kind: str, pred: Callable[[Any], bool] = lambda m: True,
          timeout: float = WAIT_S, each: Callable[[], None] | None = None) -> Any:
    """First message of type ``kind`` satisfying ``pred`` within ``timeout`` wall seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if each is not None:
            each()
        m = conn.recv_match(type=kind, blocking=True, timeout=0.05)
        if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1 and pred(m):
            return m
    return None


RETRIES: list[int] = []  # commands that needed a resend (UDP drops under lockstep load)


def _cmd(conn: Any, command: int, *p: float, confirmation: int = 0,
         timeout: float = WAIT_S) -> int:
    """COMMAND_LONG and its ACK; like MAVLink senders, resend with confirmation + 1 when no ACK
    came within a second (the autopilot ACKs a retry with the first result), for up to
    ``timeout`` wall seconds."""
    params = [*p, *([0.0] * (7 - len(p)))]
    deadline = time.monotonic() + timeout
    k = 0
    while time.monotonic() < deadline:
        conn.mav.command_long_send(1, 1, command, min(255, confirmation + k), *params)
        ack = _wait(conn, "COMMAND_ACK", lambda m: m.command == command,
                    min(1.0, deadline - time.monotonic()))
        if ack is not None:
            return int(ack.result)
        RETRIES.append(command)
        k += 1
    raise AssertionError(f"no COMMAND_ACK for {command} after {k} sends")


def _index_is(i: int) -> Callable[[Any], bool]:
    return lambda m: bool(m.param_index == i)


def _param(conn: Any, name: str, timeout: float = WAIT_S) -> float | None:
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    pv = _wait(conn, "PARAM_VALUE", lambda m: m.param_id == name, timeout)
    return None if pv is None else float(pv.param_value)


def _set(conn: Any, name: str, value: float) -> Any:
    conn.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    return _wait(conn, "PARAM_VALUE", lambda m: m.param_id == name)


def _rate(conn: Any, kind: str, span_ms: int) -> float:
    """Received rate of ``kind`` per second of the autopilot's clock (time_boot_ms), over
    ``span_ms`` of it; the first messages (possibly sent before a change) are skipped."""
    stamps: list[int] = []
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.1)
        if m is not None:
            stamps.append(int(m.time_boot_ms))
            if len(stamps) > 3 and stamps[-1] - stamps[3] >= span_ms:
                break
    s = stamps[3:]
    assert len(s) >= 10, stamps
    return (len(s) - 1) / ((s[-1] - s[0]) / 1000.0)


def _setpoint(conn: Any, z: float) -> None:
    conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_ONLY,
                                                0.0, 0.0, z, 0, 0, 0, 0, 0, 0, 0, 0)


def _run(conn: Any, rec: dict[str, float]) -> None:  # noqa: PLR0915  (one scripted session)
    t = time.monotonic()
    # generous: the processes load (or, on a fresh clone, compile) their kernels before they
    # talk, minutes on one loaded core
    hb = wait_autopilot(conn, ready=True)  # MAV_STATE_BOOT until it can arm
    assert hb is not None, "no HEARTBEAT from the autopilot"
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    rec["heartbeat_s"] = time.monotonic() - t

    # ---- parameter protocol: the whole list, each index exactly once
    conn.mav.param_request_list_send(1, 1)
    seen: dict[int, str] = {}
    counts: set[int] = set()
    while True:
        pv = _wait(conn, "PARAM_VALUE", timeout=2.0)
        if pv is None:
            break
        assert pv.param_index not in seen, f"index {pv.param_index} sent twice"
        seen[pv.param_index] = pv.param_id
        counts.add(pv.param_count)
        if len(seen) == pv.param_count:
            break
    assert len(counts) == 1
    (count,) = counts
    # like QGroundControl: indices the burst lost (UDP under lockstep load) are read by index
    missing = sorted(set(range(count)) - set(seen))
    rec["params_missing_from_list"] = len(missing)
    for i in missing:
        conn.mav.param_request_read_send(1, 1, b"", i)
        pv = _wait(conn, "PARAM_VALUE", _index_is(i))
        assert pv is not None and pv.param_count == count, i
        seen[i] = pv.param_id
    assert count >= 10 and sorted(seen) == list(range(count))
    assert len(set(seen.values())) == count
    assert {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MAV_SYS_ID"} <= set(seen.values())

    # ---- PARAM_SET: valid echoed; NaN, out of range, unknown refused, nothing changes
    pv = _set(conn, "MIS_TAKEOFF_ALT", 3.0)
    assert pv is not None and pv.param_value == 3.0 and pv.param_count == count
    for bad in (math.nan, 1000.0, -1.0):
        pv = _set(conn, "MIS_TAKEOFF_ALT", bad)
        assert pv is not None and pv.param_value == 3.0, bad
    conn.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert _wait(conn, "PARAM_VALUE", lambda m: m.param_id == "NO_SUCH_PARAM", 0.5) is None
    assert _param(conn, "MIS_TAKEOFF_ALT") == 3.0
    assert _param(conn, "NO_SUCH_PARAM", 0.5) is None
    # setpoints stay fresh for a whole minute of sim time (lockstep runs far faster than wall)
    assert _set(conn, "COM_OF_LOSS_T", 60.0).param_value == 60.0

    # ---- commands
    assert _cmd(conn, 42999) == M.MAV_RESULT_UNSUPPORTED
    assert _cmd(conn, ARM, math.nan) == M.MAV_RESULT_DENIED
    assert _cmd(conn, ARM, 2.0) == M.MAV_RESULT_DENIED
    assert _cmd(conn, ARM, 1.0, math.inf) == M.MAV_RESULT_DENIED
    assert not conn.wait_heartbeat(timeout=WAIT_S).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

    # ---- AUTOPILOT_VERSION on request
    assert _cmd(conn, M.MAV_CMD_REQUEST_MESSAGE,
                float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)) == M.MAV_RESULT_ACCEPTED
    av = _wait(conn, "AUTOPILOT_VERSION")
    assert av is not None
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST

    # ---- empty mission
    conn.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    mc = _wait(conn, "MISSION_COUNT")
    assert mc is not None and mc.count == 0

    # ---- SET_MESSAGE_INTERVAL: ATTITUDE 50 Hz default -> 20 Hz, counted in sim time
    assert _rate(conn, "ATTITUDE", 1000) == pytest.approx(50.0, rel=0.05)
    assert _cmd(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, float(M.MAVLINK_MSG_ID_ATTITUDE),
                50_000.0) == M.MAV_RESULT_ACCEPTED
    rate_hz = _rate(conn, "ATTITUDE", 3000)
    assert rate_hz == pytest.approx(20.0, rel=0.05)
    rec["attitude_rate_hz"] = rate_hz

    # ---- arm, and a retry of the same command (confirmation 1) gets the same ACK
    assert _cmd(conn, ARM, 1.0) == M.MAV_RESULT_ACCEPTED
    assert _cmd(conn, ARM, 1.0, confirmation=1) == M.MAV_RESULT_ACCEPTED
    hb = _wait(conn, "HEARTBEAT")
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

    # ---- offboard: setpoints first, then DO_SET_MODE custom main mode 6
    for _ in range(5):
        _setpoint(conn, -1.0)
        time.sleep(0.01)
    assert _cmd(conn, M.MAV_CMD_DO_SET_MODE, float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                6.0) == M.MAV_RESULT_ACCEPTED
    t_off = time.monotonic()
    hb = _wait(conn, "HEARTBEAT", lambda m: mavutil.mode_string_v10(m) == "OFFBOARD",
               each=lambda: _setpoint(conn, -1.0))
    assert hb is not None and (hb.custom_mode >> 16) & 0xFF == 6
    assert conn.flightmode == "OFFBOARD"
    lp0 = _wait(conn, "LOCAL_POSITION_NED")
    assert lp0 is not None
    lp = _wait(conn, "LOCAL_POSITION_NED",
               lambda m: abs(m.z + 1.0) < 0.05 and abs(m.vz) < 0.1,
               each=lambda: _setpoint(conn, -1.0))
    assert lp is not None, "z did not approach -1 m"
    rec["climb_sim_s"] = (lp.time_boot_ms - lp0.time_boot_ms) / 1000.0
    assert rec["climb_sim_s"] < 20.0, rec  # the reference filter H_f is slow
    assert abs(lp.x) < 0.1 and abs(lp.y) < 0.1
    rec["offboard_wall_s"] = time.monotonic() - t_off

    # ---- land: ACCEPTED, then on the ground and disarmed
    assert _cmd(conn, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    es = _wait(conn, "EXTENDED_SYS_STATE",
               lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    assert es is not None, "never ON_GROUND after NAV_LAND"
    hb = _wait(conn, "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, "still armed after landing"


def test_mavutil_session_against_both_processes(tmp_path: Path) -> None:
    t0 = time.monotonic()
    n = ports.find_free_instance(random.randint(420, 480))
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                      source_system=255, source_component=190)
    assert ports.gcs_remote_port(n) == 14550 + n
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # lockstep: bursts
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
    rec: dict[str, float] = {}
    try:
        _run(conn, rec)
    finally:
        rc_ap = stop(ap)
        rc_sim = stop(sim)
        conn.close()
    err = (ap.stderr.read().decode() if ap.stderr else "")[-2000:]
    assert rc_ap == 0, err
    assert rc_sim == 0, (sim.stderr.read().decode() if sim.stderr else "")[-2000:]
    rec["total_s"] = time.monotonic() - t0
    rec["command_resends"] = len(RETRIES)
    print(rec)
