"""System test: MAVProxy driven by a script, as a user drives PX4 SITL with it: ``mavproxy.py
--master udp:127.0.0.1:PORT`` on the autopilot's ground-station port, its console fed line by
line: ``wp load FILE``, ``arm throttle``, ``long DO_SET_MODE 1 4 4`` (AUTO.MISSION), ``long
NAV_RETURN_TO_LAUNCH``. What it did is checked through the autopilot's own state, read by
pymavlink on the offboard-API port: the mission file downloaded back item by item, the
heartbeat's armed flag and PX4 mode, the MISSION_ITEM_REACHED of the takeoff item (the vehicle
is in the air: RTL is taken), then the heartbeat's AUTO.RTL.

MAVProxy 1.8.75's ``mode NAME`` cannot switch a PX4 vehicle (with pymavlink 2.4.50 it hands
pymavlink's ``px4_map`` tuple to ``set_mode``: "required argument is not a float"), hence the
mode command as PX4 decodes it, through MAVProxy's ``long``. Its ``--cmd`` option is no way to
drive it either: it runs those commands before MAVProxy has heard a heartbeat, so from a
listening UDP port they go nowhere. Each line is sent once the effect of the one before is
seen on the vehicle (a mission start sent while ``wp load`` still uploads would be refused for
want of a mission). Waits are generous, for processes to start and for the sim to reach a
state; no verdict depends on how fast that happens."""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from procs import start, stop, wait_autopilot
from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

from protocols import ports, px4_modes  # noqa: E402
from protocols.units import ned_to_geodetic  # noqa: E402

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or \
    shutil.which("mavproxy.py")
pytestmark = [pytest.mark.system,
              pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed (dev extra)")]
M = mavutil.mavlink
WAIT_S = 60.0  # generous: MAVProxy's start-up (~3 s), a reply, a state reached on a busy core
TAKEOFF_ALT_M = 2.0


def _mission_file(path: Path) -> list[tuple[int, float, float, float]]:
    """QGroundControl's WPL 110 text: takeoff, two waypoints, loiter time; the rows
    (command, lat deg, lon deg, alt m) as written."""
    rows = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, TAKEOFF_ALT_M)]
    for n, e in ((3.0, 0.0), (3.0, 3.0), (0.0, 3.0)):
        lat, lon, _ = ned_to_geodetic(n, e, 0.0)
        rows.append((M.MAV_CMD_NAV_WAYPOINT if n else M.MAV_CMD_NAV_LOITER_TIME, lat, lon,
                     TAKEOFF_ALT_M))
    lines = ["QGC WPL 110"]
    for i, (cmd, lat, lon, alt) in enumerate(rows):
        p1 = 30.0 if cmd == M.MAV_CMD_NAV_LOITER_TIME else 0.0
        lines.append(f"{i}\t0\t{M.MAV_FRAME_GLOBAL_RELATIVE_ALT}\t{cmd}\t{p1}\t0.5\t0\t0\t"
                     f"{lat:.7f}\t{lon:.7f}\t{alt}\t1")
    path.write_text("\n".join(lines) + "\n")
    return rows


class _Vehicle:
    """The autopilot's state as pymavlink reads it on the offboard-API port."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.hb: Any = None
        self.reached: set[int] = set()
        self.texts: list[str] = []
        self.said: list[str] = []  # what MAVProxy printed (shown when a wait fails)

    def poll(self) -> None:
        m = self.conn.recv_match(blocking=True, timeout=0.1)
        if m is None or m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
            return
        if m.get_type() == "HEARTBEAT":
            self.hb = m
        elif m.get_type() == "MISSION_ITEM_REACHED":
            self.reached.add(int(m.seq))
        elif m.get_type() in ("STATUSTEXT", "COMMAND_ACK"):
            self.texts.append(str(m))

    def until(self, cond: Callable[[], bool], what: str) -> None:
        """Poll until ``cond()``; else fail naming ``what``, the last heartbeat, the
        autopilot's texts and what MAVProxy printed (``said``)."""
        deadline = time.monotonic() + WAIT_S
        while not cond():
            if time.monotonic() > deadline:
                mode = None if self.hb is None else (
                    px4_modes.decode_custom_mode(self.hb.custom_mode), self.hb.base_mode)
                raise AssertionError(
                    f"not seen within {WAIT_S:g} s: {what}; heartbeat mode {mode}; "
                    f"autopilot said {self.texts[-8:]}; MAVProxy said:\n"
                    + "\n".join(self.said[-30:]))
            self.poll()

    @property
    def armed(self) -> bool:
        return self.hb is not None and bool(self.hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def mode_is(self, sub: px4_modes.AutoSubMode) -> bool:
        return self.hb is not None and px4_modes.decode_custom_mode(self.hb.custom_mode) == (
            px4_modes.MainMode.AUTO, sub)

    def download(self) -> list[Any]:
        """The stored mission (MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item)."""
        conn = self.conn
        count = None
        while count is None:
            conn.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
            m = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=1.0)
            count = None if m is None else int(m.count)
        items = []
        for seq in range(count):
            while True:  # (a request lost on a busy loopback: ask again)
                conn.mav.mission_request_int_send(1, 1, seq, M.MAV_MISSION_TYPE_MISSION)
                m = conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=1.0)
                if m is not None and m.seq == seq:
                    items.append(m)
                    break
        conn.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
        return items


@pytest.fixture()
def sitl() -> Iterator[tuple[int, _Vehicle]]:
    n = ports.find_free_instance(random.randint(541, 580))
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.api_remote_port(n)}",
                                      source_system=254, source_component=190)
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    # Paced to the wall clock, as with PX4 SITL for a wall-clock tool: MAVProxy's mission
    # upload waits in wall time, the autopilot's mission-transfer timeout in the vehicle's.
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal",
                 "--speed-factor", "1"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
    try:
        assert wait_autopilot(conn, ready=True) is not None  # (a cold cache compiles first)
        yield n, _Vehicle(conn)
    finally:
        rc_ap, rc_sim = stop(ap), stop(sim)
        conn.close()
    assert rc_ap == 0 and rc_sim == 0


class _MavProxy:
    """``mavproxy.py --master udp:127.0.0.1:GCS_PORT`` (it listens where the autopilot sends,
    as with PX4 SITL's 14550), its state files in ``state_dir``, its console fed by ``send``;
    stopped (EOF, SIGINT, then killed) on leaving. Only the modules the test uses: with the
    default set, the fence, rally and parameter downloads run beside the upload (once, on a
    loaded machine, the upload stalled after MAVProxy's MISSION_COUNT)."""

    def __init__(self, instance: int, state_dir: Path) -> None:
        assert MAVPROXY is not None
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master=udp:127.0.0.1:{ports.gcs_remote_port(instance)}",
             f"--state-basedir={state_dir}", "--default-modules=wp,arm,mode,cmdlong"],
            cwd=state_dir, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def wait_for(self, text: str) -> None:
        """Until MAVProxy has printed a line containing ``text``."""
        deadline = time.monotonic() + WAIT_S
        while not any(text in line for line in self.lines):
            assert self.proc.poll() is None, "MAVProxy exited:\n" + "\n".join(self.lines)
            assert time.monotonic() < deadline, \
                f"MAVProxy did not say {text!r} within {WAIT_S:g} s:\n" + "\n".join(self.lines)
            time.sleep(0.05)

    def send(self, command: str) -> None:
        """One line typed at MAVProxy's console."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def __enter__(self) -> _MavProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(OSError):
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(5.0)


def test_mavproxy_loads_a_mission_arms_and_switches_modes(
        sitl: tuple[int, _Vehicle], tmp_path: Path) -> None:
    n, vehicle = sitl
    mission = tmp_path / "mission.txt"
    rows = _mission_file(mission)
    with _MavProxy(n, tmp_path) as mavproxy:
        vehicle.said = mavproxy.lines
        mavproxy.wait_for("online system 1")  # its heartbeat heard: modes mapped (PX4's)
        mavproxy.send(f"wp load {mission}")
        vehicle.until(lambda: len(vehicle.download()) == len(rows),
                      "the mission MAVProxy loaded, on the vehicle")
        got = vehicle.download()
        for seq, (m, (cmd, lat, lon, alt)) in enumerate(zip(got, rows, strict=True)):
            assert (m.seq, m.command, m.frame) == (seq, cmd, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
            assert m.z == pytest.approx(alt)
            # within float32 resolution of the file's degrees (pymavlink's loader holds them
            # in a float MISSION_ITEM)
            assert abs(m.x - lat * 1e7) <= 1e7 * float(np.spacing(np.float32(lat)))
            assert abs(m.y - lon * 1e7) <= 1e7 * float(np.spacing(np.float32(lon)))

        mavproxy.send("arm throttle")
        vehicle.until(lambda: vehicle.armed, "armed after MAVProxy's arm throttle")
        # PX4's AUTO.MISSION: MAV_CMD_DO_SET_MODE, custom mode enabled, main AUTO, sub MISSION
        mavproxy.send(f"long DO_SET_MODE 1 {px4_modes.MainMode.AUTO:d} "
                      f"{px4_modes.AutoSubMode.MISSION:d}")
        vehicle.until(lambda: vehicle.mode_is(px4_modes.AutoSubMode.MISSION),
                      "AUTO.MISSION after MAVProxy's long DO_SET_MODE")
        vehicle.until(lambda: 0 in vehicle.reached, "MISSION_ITEM_REACHED of the takeoff")

        mavproxy.send("long NAV_RETURN_TO_LAUNCH")  # (in the air: from the takeoff on)
        vehicle.until(lambda: vehicle.mode_is(px4_modes.AutoSubMode.RTL),
                      "AUTO.RTL (Return) after MAVProxy's long NAV_RETURN_TO_LAUNCH")
        assert vehicle.armed
