"""System test: a lockstep flight while a sender throws thousands of hostile datagrams at every
UDP port of the simulator and the autopilot (the sim link 4560+N and the simulator's truth
socket, the autopilot's GCS and API links and its sim-link socket, found in /proc) and at the
ground station's truth port 24560+N, compared with the same seeded flight without them.

The flood is a fixed number of datagrams (``N_BATCHES`` x ``BATCH``), interleaved with the
flight's progress, not with the wall clock: the sender joins the autopilot's GCS link (one
valid HEARTBEAT) to read its clock, and sends batch ``i`` once that clock has passed
``i * BATCH_EVERY_S`` after the vehicle entered offboard. Kinds, in turn: random bytes,
truncated frames, MAVLink 1 frames, oversized datagrams (60 kB of garbage, and 400 frames in
one), and valid MAVLink 2 that is not for this vehicle or not from its peer: commands,
setpoints and parameter sets for other systems, HIL_ACTUATOR_CONTROLS and SIM_CLOCK_CONSUMED
from a stranger, HIL_SENSOR to the autopilot's ground ports.

Tolerance: none. A lockstep flight is deterministic (every frame answered in order; the wall
clock only decides when frames go out) and, with ideal sensors and the truth estimator, does
not depend on when t0 falls (the vehicle rests exactly until then; with realistic sensors the
noise drawn per frame makes the flight depend on t0's sim time, which follows wall-clock
latency: two quiet flights agree only when their t0 does). Every flood datagram is refused or
ignored, so the flooded flight's summary (tracking errors, observer, rows) must be bit for
bit the quiet one's.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzzing import frame_v1
from procs import ROOT, start, stop
from pymavlink.dialects.v20 import common as mav

from protocols import ports
from protocols.dialect import eulerfl as dialect
from protocols.mavlink import MavCodec

pytestmark = [pytest.mark.system,
              pytest.mark.skipif(not Path("/proc/self/net/udp").exists(),
                                 reason="finds the processes' ports in /proc (Linux)")]
N_BATCHES = 50
BATCH = 80  # 4000 datagrams
BATCH_EVERY_S = 0.08  # of the autopilot's clock: the flood spans 4 s of the flight
DURATION_S = 6.0
BLOCKS = ("errors", "observer", "observer_vs_truth", "rows")
OFFBOARD = 6  # PX4 main mode


def udp_ports(pid: int) -> list[int]:
    """The local UDP ports of process ``pid`` (its socket inodes in /proc/net/udp)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            out.append(int(f[1].split(":")[1], 16))
    return sorted(out)


class Flood(threading.Thread):
    """The hostile sender (see the module docstring)."""

    def __init__(self, n: int, pids: list[int], seed: int) -> None:
        super().__init__(daemon=True)
        self.n, self.pids = n, pids
        self.rng = np.random.default_rng(seed)
        self.watch = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.watch.bind(("127.0.0.1", 0))
        self.senders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(16)]
        for s in self.senders:
            s.bind(("127.0.0.1", 0))
        self.targets: list[tuple[str, int]] = []
        self.sent = 0
        self.clock_s = 0.0
        self.t_offboard_s: float | None = None
        self.first_s: float | None = None  # the autopilot's clock at the first and last batch
        self.last_s: float | None = None
        self.stop = threading.Event()
        self.mine = mav.MAVLink(None, srcSystem=42, srcComponent=7)  # a stranger
        self.rx = MavCodec(42, 7)
        self.many = b"".join(self._foreign(j) for j in range(400))[:60_000]
        self.datagrams = [self.datagram(k) for k in range(N_BATCHES * BATCH)]

    def _pack(self, m: Any) -> bytes:
        b: bytes = m.pack(self.mine)
        self.mine.seq = (self.mine.seq + 1) % 256
        return b

    def _foreign(self, k: int) -> bytes:
        t_us = int(self.clock_s * 1e6)
        msgs = [
            mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                          mav.MAV_STATE_ACTIVE, 3),
            mav.MAVLink_command_long_message(7, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0,
                                             21196, 0, 0, 0, 0, 0),
            mav.MAVLink_command_long_message(9, 0, mav.MAV_CMD_NAV_LAND, 0, *([0.0] * 7)),
            mav.MAVLink_set_position_target_local_ned_message(
                0, 3, 1, 1, 0b0000_1001_1111_1000, 5.0, 5.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0),
            mav.MAVLink_set_attitude_target_message(0, 8, 1, 7, [0.7, 0.7, 0, 0], 0, 0, 0, 1.0),
            mav.MAVLink_param_set_message(9, 1, b"EFL_KV", 99.0, mav.MAV_PARAM_TYPE_REAL32),
            mav.MAVLink_hil_actuator_controls_message(t_us, [1.0] * 4 + [0.0] * 12, 129, 1),
            mav.MAVLink_hil_sensor_message(t_us, 0, 0, 50.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                           0x3F),
            dialect.MAVLink_sim_clock_consumed_message(t_us, 1),
        ]
        return self._pack(msgs[k % len(msgs)])

    def datagram(self, k: int) -> bytes:
        kind = k % 6
        if kind == 0:
            return self.rng.bytes(int(self.rng.integers(1, 300)))
        if kind == 1:
            f = self._foreign(k // 6)
            return f[:int(self.rng.integers(1, len(f)))]
        if kind == 2:
            hb = bytes((6, 8, 0, 0, 0, 0, 4, 3, 3))  # HEARTBEAT payload, MAVLink 1
            return frame_v1(0, 50, hb, sysid=42)
        if kind == 3:
            if k % 60 == 3:
                return self.rng.bytes(60_000)
            if k % 60 == 9:
                return self.many
            return self.rng.bytes(1400)
        return self._foreign(k // 6)

    def _read_clock(self, timeout: float) -> None:
        if not select.select([self.watch], [], [], timeout)[0]:
            return
        for _ in range(200):
            try:
                data = self.watch.recv(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            for m in self.rx.parse(data):
                t = m.get_type()
                if t == "ATTITUDE":
                    self.clock_s = max(self.clock_s, m.time_boot_ms * 1e-3)
                elif t == "HEARTBEAT" and m.get_srcSystem() == 1 and \
                        (m.custom_mode >> 16) & 0xFF == OFFBOARD and self.t_offboard_s is None:
                    self.t_offboard_s = self.clock_s
            self.watch.setblocking(False)

    def run(self) -> None:
        gcs_port = ports.gcs_local_port(self.n)
        hb = self._pack(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS,
                                                      mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                      mav.MAV_STATE_ACTIVE, 3))
        next_hb = 0.0
        k = 0
        while not self.stop.is_set() and k < N_BATCHES * BATCH:
            if time.monotonic() >= next_hb:  # stay a heard peer: the clock comes to us
                next_hb = time.monotonic() + 0.5
                with contextlib.suppress(OSError):
                    self.watch.sendto(hb, ("127.0.0.1", gcs_port))
            self.watch.setblocking(True)
            self._read_clock(0.01)
            if self.t_offboard_s is None:
                continue
            if not self.targets:
                own = {p for pid in self.pids for p in udp_ports(pid)}
                self.targets = [("127.0.0.1", p) for p in sorted(own)]
                self.targets.append(("127.0.0.1", ports.truth_port(self.n)))
            batch = k // BATCH
            if self.clock_s < self.t_offboard_s + batch * BATCH_EVERY_S:
                continue
            if self.first_s is None:
                self.first_s = self.clock_s
            for _ in range(BATCH):
                d = self.datagrams[k]
                if k % 6 >= 4 and (k // 6) % 9 >= 6:  # (stamped with the vehicle's clock)
                    d = self._foreign(k // 6)
                s = self.senders[k % len(self.senders)]
                with contextlib.suppress(OSError):  # (ICMP of an earlier datagram; full buffer)
                    s.sendto(d, self.targets[k % len(self.targets)])
                self.sent += 1
                k += 1
            self.last_s = self.clock_s

    def close(self) -> None:
        self.stop.set()
        self.join(5.0)
        for s in [self.watch, *self.senders]:
            s.close()


def _fly(tmp: Path, name: str, flood: bool) -> dict[str, Any]:
    n = ports.find_free_instance(random.randint(600, 900))
    stats = tmp / f"{name}-stats.json"
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal",
                 "--seed", "7", "--speed-factor", "1"])
    ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth",
                "--stats-out", str(stats)])
    fl = Flood(n, [sim.pid, ap.pid], seed=11) if flood else None
    try:
        if fl is not None:
            fl.start()
        fly = subprocess.run(
            [sys.executable, "-m", "gcs", "fly", "--instance", str(n), "--duration",
             f"{DURATION_S:g}", "--trajectory", "circle", "--no-figures", "--timeout", "300",
             "--out", str(tmp / name)],
            cwd=ROOT, capture_output=True, text=True, timeout=900)
    finally:
        if fl is not None:
            fl.close()
        ap_rc, sim_rc = stop(ap), stop(sim)
    sim_out = sim.stdout.read().decode() if sim.stdout else ""
    sim_err = sim.stderr.read().decode() if sim.stderr else ""
    assert fly.returncode == 0, fly.stdout[-2000:] + fly.stderr[-2000:]
    assert (ap_rc, sim_rc) == (0, 0), sim_err[-2000:]
    return {"summary": json.loads((tmp / name / "summary.json").read_text()),
            "stats": json.loads(stats.read_text()), "sim": sim_out + sim_err, "flood": fl}


def test_a_flood_at_every_port_leaves_the_flight_bit_for_bit_unchanged(tmp_path: Path) -> None:
    quiet = _fly(tmp_path, "quiet", False)
    flooded = _fly(tmp_path, "flood", True)
    fl: Flood = flooded["flood"]
    s = flooded["summary"]
    assert fl.sent == N_BATCHES * BATCH
    assert len(fl.targets) >= 6  # sim link, truth socket, GCS, API, sim-link socket, truth port
    for b in BLOCKS:
        assert s[b] == quiet["summary"][b], (b, s["t0_s"], quiet["summary"]["t0_s"])
    # interleaved with the flight: from offboard on (before t0), paced by the vehicle's
    # clock (a sender slower than the flight falls behind it: the clock at its last batch is
    # in the message, not in the verdict)
    assert fl.first_s is not None and fl.last_s is not None
    assert fl.t_offboard_s is not None and fl.first_s < s["t0_s"], (fl.first_s, s["t0_s"])
    print(f"flood: {fl.sent} datagrams to {len(fl.targets)} ports, from t = "
          f"{fl.first_s - s['t0_s']:.2f} s to {fl.last_s - s['t0_s']:.2f} s of the "
          f"{DURATION_S:g} s flight")
    assert flooded["stats"]["gcs_errors"] == 0
    assert flooded["stats"]["setpoints"]["refused"] == 0  # (the foreign ones were not for us)
    assert "datagrams from other addresses ignored" in flooded["sim"]
