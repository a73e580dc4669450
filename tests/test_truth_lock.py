"""The ground station's truth link locks onto its simulator (``gcs.client``, module doc): a
stranger's HIL_STATE_QUATERNION or STATUSTEXT on 24560+N is dropped and counted, never
recorded; the lock moves only after the simulator was silent for ``TRUTH_SILENCE_S``, and only
to a sender of valid MAVLink."""

from __future__ import annotations

import math
import socket
import threading
import time
from typing import Any

import numpy as np
from test_gcs_client import FakeAutopilot, _spec

from gcs.client import TRUTH_SILENCE_S, GcsClient
from gcs.lab.flight import FlyOptions, fly
from protocols import ports
from protocols.kinematics import quat_wxyz_from_ypr
from protocols.mavlink import MavCodec

FORGED_P_NED = np.array([100.0, -100.0, -50.0])


def _truth_frames(codec: MavCodec, t_us: int, p_ned: Any, text: bytes) -> bytes:
    hil = codec.hil_state_quaternion(t_us, quat_wxyz_from_ypr(np.zeros(3)), np.zeros(3), p_ned,
                                     np.zeros(3), np.zeros(3))
    return hil + codec.encode(codec.mav.statustext_encode(2, text))


def _wait(c: GcsClient, pred: Any) -> bool:
    return c.wait_until(pred, 10.0)


def test_lock_on_the_first_valid_sender_and_move_only_after_its_silence() -> None:
    n = ports.find_free_instance(650)
    codec = MavCodec(1, 25)
    sim, other = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    sim.bind((ports.LOCALHOST, 0))
    other.bind((ports.LOCALHOST, 0))
    truth = (ports.LOCALHOST, ports.truth_port(n))
    try:
        with GcsClient(n) as c:
            other.sendto(b"not mavlink", truth)  # garbage takes no lock
            assert _wait(c, lambda: c.truth_foreign == 1)
            assert c.truth_peer is None
            sim.sendto(_truth_frames(codec, 1_000_000, np.zeros(3), b"touchdown"), truth)
            assert _wait(c, lambda: c.truth_peer is not None)
            assert c.truth_peer == sim.getsockname() and c.state.truth_time_s == 1.0
            other.sendto(_truth_frames(codec, 1_010_000, FORGED_P_NED, b"crash: forged"), truth)
            assert _wait(c, lambda: c.truth_foreign == 2)
            assert c.state.truth_time_s == 1.0
            assert [s[2] for s in c.state.statustexts] == ["touchdown"]
            # the simulator silent for TRUTH_SILENCE_S (a restart): a valid sender takes it
            c._truth_heard -= TRUTH_SILENCE_S
            other.sendto(_truth_frames(codec, 1_020_000, np.zeros(3), b"simulator started"),
                         truth)
            assert _wait(c, lambda: c.truth_peer == other.getsockname())
            assert c.state.truth_time_s == 1.02 and c.truth_foreign == 2
            sim.sendto(_truth_frames(codec, 1_030_000, np.zeros(3), b"old"), truth)
            assert _wait(c, lambda: c.truth_foreign == 3)
    finally:
        sim.close()
        other.close()


def test_a_strangers_truth_during_a_flight_is_not_recorded() -> None:
    """A stranger sends, every 2 ms of wall time during a flight, a HIL_STATE_QUATERNION 100 m
    away stamped with the vehicle's current time and a STATUSTEXT "crash: forged" to the truth
    port: the flight is not a crash, no truth row holds the forged position, and the count is
    in the outcome and its warnings."""
    n = ports.find_free_instance(680)
    ap = FakeAutopilot(n)
    stop = threading.Event()
    codec = MavCodec(1, 25)
    sent = [0]

    def forge() -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while not stop.is_set():
                s.sendto(_truth_frames(codec, ap.t_us, FORGED_P_NED, b"crash: forged"),
                         (ports.LOCALHOST, ports.truth_port(n)))
                sent[0] += 1
                time.sleep(0.002)
        finally:
            s.close()

    ap.start()
    forger = threading.Thread(target=forge, daemon=True)
    try:
        with GcsClient(n) as c:
            c.wait_until(lambda: c.truth_peer is not None, 10.0)  # (the fake's truth first)
            forger.start()
            out = fly(c, _spec(1.0), FlyOptions(lead_s=0.5, min_margin_s=0.5,
                                                land_timeout_s=5.0))
            stop.set()
            forger.join(2.0)
        assert sent[0] > 0 and out.truth_foreign > 0
        assert not out.crashed and out.landed, out.crash_reason
        assert any("truth link ignored" in w for w in out.warnings), out.warnings
        log = out.collector.to_flightlog(out.t0_s, out.duration_s)
        d = np.linalg.norm(log["p_true_ned"] - FORGED_P_NED, axis=1)
        assert not math.isnan(float(d.min())) and d.min() > 50.0
    finally:
        stop.set()
        ap.stop()
