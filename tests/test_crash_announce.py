"""System test: a vehicle that crashed before a ground station started is reported crashed to
it (the simulator answers a state request from the truth port with its crash, at once, also
while lockstep waits for an autopilot that is gone), and ``gcs fly`` against it exits non-zero
saying so (issue 10: "the next gcs fly exits 0 with crashed=false")."""

from __future__ import annotations

import random
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from procs import ROOT, AnsweringAutopilot, start, stop

from protocols import ports
from protocols.dialect import eulerfl as mav
from protocols.mavlink import MavCodec

pytestmark = pytest.mark.system
CUT_US = 1_000_000  # full thrust until 1 s, then rotors off (armed): it falls and crashes
SILENT_US = 5_000_000  # the fake autopilot stops answering here (gone)


def _climb_then_cut(codec: MavCodec, t: int) -> bytes:
    thrust = 1.0 if t < CUT_US else 0.0
    return codec.hil_actuator_controls(t, [thrust] * 4, 129, 1)


def test_a_crash_before_the_ground_station_started_is_reported_to_it(tmp_path: Path) -> None:
    n = ports.find_free_instance(random.randint(400, 600))
    sim = start(["-m", "simulator", "--instance", str(n), "--sensors", "ideal"])
    ap = AnsweringAutopilot(("127.0.0.1", ports.simulator_port(n)), _climb_then_cut,
                            until_usec=SILENT_US)
    real_ap = None
    try:
        ap.start()
        assert ap.done.wait(300.0), "the fake autopilot's flight did not end"
        # a ground station starts now: the crash is long past, and no frame runs any more; it
        # asks the simulator for its state (from the truth port, to the HIL port)
        truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        truth.bind(("127.0.0.1", ports.truth_port(n)))
        texts: list[str] = []
        rx = MavCodec(255, 190)
        request = rx.encode(rx.mav.command_long_encode(
            1, 25, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_STATUSTEXT, 0, 0, 0, 0, 0,
            0))
        acked = False
        deadline = time.monotonic() + 60.0  # (bounds a failure: the answer is at once)
        next_ask = 0.0
        try:
            while time.monotonic() < deadline and not acked:
                if time.monotonic() >= next_ask:
                    truth.sendto(request, ("127.0.0.1", ports.simulator_port(n)))
                    next_ask = time.monotonic() + 0.5
                if select.select([truth], [], [], 0.1)[0]:
                    for m in rx.parse(truth.recv(65535)):
                        if m.get_type() == "STATUSTEXT":
                            texts.append(m.text)
                        elif m.get_type() == "COMMAND_ACK":
                            acked = m.command == mav.MAV_CMD_REQUEST_MESSAGE
        finally:
            truth.close()
        assert acked, texts
        said = [t for t in texts if "crash" in t]
        assert said and said[0].startswith("crashed at "), texts
        # the autopilot restarted: ``gcs fly`` against the crashed vehicle exits non-zero
        real_ap = start(["-m", "autopilot", "--instance", str(n), "--estimator", "truth"])
        fly = subprocess.run(
            [sys.executable, "-m", "gcs", "fly", "--instance", str(n), "--duration", "5",
             "--trajectory", "hover", "--no-figures", "--timeout", "300",
             "--out", str(tmp_path / "fly")],
            cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert fly.returncode != 0, fly.stdout[-2000:] + fly.stderr[-2000:]
        assert "crash" in (fly.stdout + fly.stderr), fly.stdout[-2000:] + fly.stderr[-2000:]
    finally:
        ap.done.set()
        ap.join(2.0)
        ap.sock.close()
        if real_ap is not None:
            stop(real_ap)
        stop(sim)
