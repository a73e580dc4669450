"""System test: a 6-waypoint mission flown with realistic sensors, the EKF and the closed x/y
loop (``--sensors realistic --gps --gps-receiver RX``, ``--estimator ekf --xy-loop closed``) through
the real processes on loopback, uploaded with pymavlink as MAVProxy's ``wp load`` does. At
each MISSION_ITEM_REACHED it takes the distance to the waypoint of the autopilot's estimate
(LOCAL_POSITION_NED, the EKF) and of the truth (the simulator's HIL_STATE_QUATERNION on the
truth link at that estimate's time).

The bounds: the autopilot reports an item reached once the position it flies on (the EKF's,
with the x/y loop closed) is within the acceptance radius, so the estimate's distance is the
radius plus what the vehicle moves in one LOCAL_POSITION_NED period (30 Hz) and the estimate
of the stream. The truth's distance is that plus the estimate's error, which with GPS fused is
the receiver's error: ``RX_ERROR_997_M``, the radius holding 99.7 % of a circular Gaussian of
the receiver's per-axis sigma (white and slow parts, ``simulator.sensors.GPS_RECEIVERS``):
3.41 sigma. ``python tests/test_mission_realistic_system.py`` prints the distances of both
receivers."""

from __future__ import annotations

import math
import os
import socket
import sys
import threading
import time
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from procs import start, stop, wait_autopilot
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

from protocols import ports  # noqa: E402
from protocols.mavlink import MavCodec  # noqa: E402
from protocols.units import geodetic_to_ned, ned_to_geodetic  # noqa: E402
from simulator.sensors import GPS_RECEIVERS  # noqa: E402

pytestmark = pytest.mark.system
M = mavutil.mavlink
WAIT_S = 60.0  # per reply: only bounds a dead process
ALT_M = 3.0  # waypoints' height above home
ACC_RAD_M = 0.5  # each waypoint's acceptance radius (MISSION_ITEM_INT param2)
WAYPOINTS_NE = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (0.0, 4.0), (-2.0, 2.0), (0.0, 0.0)]
LPN_PERIOD_S = 1.0 / 30.0  # LOCAL_POSITION_NED's stream period
CRUISE_M_S = 2.0  # MPC_XY_CRUISE default: the speed an item is passed at
FLIGHT_LIMIT_S = 150.0  # sim time: the mission takes about 60 s


def rx_error_997_m(receiver: str) -> float:
    """Radius that holds 99.7 % of the receiver's horizontal error (per-axis sigma of its white
    and slow parts; a circular Gaussian: sigma sqrt(-2 ln 0.003) = 3.41 sigma)."""
    g = GPS_RECEIVERS[receiver]
    sigma = math.hypot(g["gps_pos_sigma_ne_m"], g["gps_bias_sigma_ne_m"])
    return sigma * math.sqrt(-2.0 * math.log(0.003))


class TruthListener(threading.Thread):
    """The truth port of instance ``n``: every HIL_STATE_QUATERNION's (time s, north, east)."""

    def __init__(self, n: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", ports.truth_port(n)))
        self.sock.settimeout(0.05)
        self.codec = MavCodec(255, 190)
        self.samples: list[tuple[float, float, float]] = []
        self.lock = threading.Lock()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            try:
                data = self.sock.recv(65535)
            except (TimeoutError, OSError):
                continue
            for m in self.codec.parse(data):
                if m.get_type() == "HIL_STATE_QUATERNION":
                    n, e, _ = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
                    with self.lock:
                        self.samples.append((m.time_usec * 1e-6, n, e))

    def last_t_s(self) -> float:
        with self.lock:
            return max((t for t, _, _ in self.samples), default=-1.0)

    def at(self, t_s: float) -> tuple[float, float]:
        """The true (north, east) at ``t_s``, interpolated between the samples around it."""
        with self.lock:
            s = sorted(self.samples)
        for (t0, n0, e0), (t1, n1, e1) in zip(s, s[1:], strict=False):
            if t0 <= t_s <= t1:
                f = (t_s - t0) / (t1 - t0) if t1 > t0 else 0.0
                return n0 + f * (n1 - n0), e0 + f * (e1 - e0)
        raise AssertionError(f"no truth around t = {t_s} s")

    def close(self) -> None:
        self.done.set()
        self.join(2.0)
        self.sock.close()


def _recv(conn: Any, kinds: list[str]) -> Any:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kinds, blocking=True, timeout=0.1)
        if m is not None and m.get_srcSystem() == 1:
            return m
    raise AssertionError(f"no {kinds} within {WAIT_S} s")


def _items() -> list[Any]:
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = []
    for seq, (n, e) in enumerate(WAYPOINTS_NE):
        lat, lon, _ = ned_to_geodetic(n, e, 0.0)
        items.append(M.MAVLink_mission_item_int_message(
            1, 1, seq, rel, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, ACC_RAD_M, 0.0, math.nan,
            round(lat * 1e7), round(lon * 1e7), ALT_M, M.MAV_MISSION_TYPE_MISSION))
    return items


def _upload(conn: Any, items: list[Any]) -> int:
    conn.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:
        m = _recv(conn, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
        if m.get_type() == "MISSION_ACK":
            return int(m.type)
        conn.mav.send(items[m.seq])


def _command(conn: Any, cmd: int, *p: float) -> int:
    p7 = [*p, *([0.0] * (7 - len(p)))]
    conn.mav.command_long_send(1, 1, cmd, 0, *p7)
    while True:
        m = _recv(conn, ["COMMAND_ACK"])
        if m.command == cmd:
            return int(m.result)


def fly(receiver: str) -> list[tuple[int, float, float]]:
    """The mission flown with ``receiver``; per item (seq, the estimate's and the truth's
    horizontal distance to its waypoint, m)."""
    n = ports.find_free_instance(541)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.gcs_remote_port(n)}",
                                      source_system=255, source_component=190)
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    truth = TruthListener(n)
    truth.start()
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "realistic", "--gps",
                 "--gps-receiver", receiver])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "ekf",
                "--xy-loop", "closed"])
    out: list[tuple[int, float, float]] = []
    reached: list[tuple[int, Any]] = []  # (seq, the LOCAL_POSITION_NED before its report)
    try:
        assert wait_autopilot(conn, ready=True) is not None  # (a cold cache compiles first)
        assert _upload(conn, _items()) == M.MAV_MISSION_ACCEPTED
        while _command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
            time.sleep(0.2)  # (refused until the EKF is GPS-aided)
        assert _command(conn, M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
        est = None
        while len(reached) < len(WAYPOINTS_NE):
            m = _recv(conn, ["LOCAL_POSITION_NED", "MISSION_ITEM_REACHED", "STATUSTEXT",
                             "MISSION_CURRENT"])
            if os.environ.get("REACH_DEBUG") and m.get_type() != "LOCAL_POSITION_NED":
                print(m, est)
            if m.get_type() == "LOCAL_POSITION_NED":
                est = m
                assert m.time_boot_ms * 1e-3 < FLIGHT_LIMIT_S, reached
                continue
            if m.get_type() != "MISSION_ITEM_REACHED":
                continue
            assert est is not None and m.seq == len(reached)
            reached.append((m.seq, est))
        t_last = reached[-1][1].time_boot_ms * 1e-3
        deadline = time.monotonic() + WAIT_S
        while truth.last_t_s() <= t_last and time.monotonic() < deadline:
            time.sleep(0.05)  # (the truth of that time may come after the autopilot's report)
        for seq, e in reached:
            wn, we = WAYPOINTS_NE[seq]
            tn, te = truth.at(e.time_boot_ms * 1e-3)
            out.append((seq, math.hypot(e.x - wn, e.y - we), math.hypot(tn - wn, te - we)))
    finally:
        rc_ap = stop(ap)
        rc_sim = stop(sim)
        truth.close()
        conn.close()
    assert rc_ap == 0 and rc_sim == 0
    return out


@pytest.mark.parametrize("receiver", ["rtk", "m9n"])
def test_waypoints_reached_within_their_radius_with_realistic_sensors(receiver: str) -> None:
    reached = fly(receiver)
    est_bound = ACC_RAD_M + CRUISE_M_S * LPN_PERIOD_S
    truth_bound = est_bound + rx_error_997_m(receiver)
    for seq, d_est, d_truth in reached:
        assert d_est <= est_bound, (seq, d_est, reached)
        assert d_truth <= truth_bound, (seq, d_truth, truth_bound, reached)


if __name__ == "__main__":
    for rx in sys.argv[1:] or ["m9n", "rtk"]:
        print(f"{rx}: 99.7 % receiver error {rx_error_997_m(rx):.3f} m")
        for seq, d_est, d_truth in fly(rx):
            print(f"  item {seq}: estimate {d_est:.3f} m, truth {d_truth:.3f} m")
