"""Microseconds per simulator frame on the autopilot's side, without sockets.

Run: ``.venv/bin/python benchmarks/bench_autopilot.py [--rate 250] [--frames 5000]``.

Frames (HIL_STATE_QUATERNION + HIL_SENSOR in one datagram, as the simulator sends them) are
pre-encoded from a hovering vehicle; the timed loop is exactly the loop's per-frame path:
``parse_si`` -> ``AutopilotCore.on_truth`` / ``classify`` / ``on_sensor`` -> encode
HIL_ACTUATOR_CONTROLS -> ``GcsLink.poll`` (telemetry when due, default rates). Printed: us per
frame for each stage and the total, for the onboard and truth estimators, flying offboard.
"""

from __future__ import annotations

import argparse
import time

from autopilot.gcs_link import GcsLink
from autopilot.state_machine import Event
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_BARO,
    HIL_SENSOR_UPDATED_IMU,
    HIL_SENSOR_UPDATED_MAG,
    HilSensor,
    MavCodec,
)
from protocols.vehicle import load_vehicle


def frames(n: int, dt_us: int) -> list[bytes]:
    sim = MavCodec(1, 25)
    q = [1.0, 0.0, 0.0, 0.0]
    z3 = [0.0, 0.0, 0.0]
    p = [0.0, 0.0, -1.0]
    f = [0.0, 0.0, -9.81]
    mag = [0.21, 0.016, 0.43]
    out = []
    for k in range(n):
        t = k * dt_us
        fu = HIL_SENSOR_UPDATED_IMU | HIL_SENSOR_UPDATED_MAG
        if k % 5 == 0:
            fu |= HIL_SENSOR_UPDATED_BARO
        out.append(sim.hil_state_quaternion(t, q, z3, p, z3, f)
                   + sim.hil_sensor(t, f, z3, mag, 95000.0, 488.0 + 1.0, 15.0, fu))
    return out


def run(estimator: str, rate: float, n: int) -> dict[str, float]:
    dt_us = round(1e6 / rate)
    data = frames(n, dt_us)
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), rate_hz=rate,
                                         estimator=estimator))
    core.params.set("COM_OF_LOSS_T", 60.0)
    link = GcsLink(core)
    codec = MavCodec(1, 1)
    warm = min(n // 2, int(3.5 * rate))  # the onboard estimator settles in 3 s of sim time
    t_parse = t_core = t_enc = t_poll = 0.0
    clock = time.perf_counter
    for k, d in enumerate(data):
        if k == warm:  # estimator settled by now? (onboard settles in 3 s: use enough frames)
            core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.0, 0.0, -1.0), (0, 0, 0), 0, 0)
            for ev in (Event.SET_MODE_OFFBOARD, Event.ARM):
                out = core.supervisor.handle(ev, core.t_s, core.facts())
                core.apply_actions(out.actions)
            t_parse = t_core = t_enc = t_poll = 0.0
        t0 = clock()
        msgs = codec.parse_si(d)
        t1 = clock()
        truth, sensor = msgs
        core.on_truth(truth)
        assert isinstance(sensor, HilSensor) and core.classify(sensor.time_usec) == 0
        cmd, armed = core.on_sensor(sensor)
        t2 = clock()
        codec.hil_actuator_controls(core.t_us, cmd.tolist(), 128 if armed else 0, 1)
        t3 = clock()
        link.poll()
        t4 = clock()
        t_parse += t1 - t0
        t_core += t2 - t1
        t_enc += t3 - t2
        t_poll += t4 - t3
    m = n - warm
    assert core.armed or n < 1000, core.state
    return {"parse": t_parse / m * 1e6, "core": t_core / m * 1e6, "encode": t_enc / m * 1e6,
            "telemetry": t_poll / m * 1e6,
            "total": (t_parse + t_core + t_enc + t_poll) / m * 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rate", type=float, default=250.0, help="frame = control rate, Hz")
    ap.add_argument("--frames", type=int, default=5000)
    a = ap.parse_args()
    n = a.frames + int(3.5 * a.rate)  # onboard needs 3 s to settle before arming
    for est in ("truth", "onboard"):
        run(est, a.rate, 400)  # JIT / caches
        r = run(est, a.rate, n)
        print(f"{est:8s} {a.rate:.0f} Hz: " + ", ".join(f"{k} {v:.1f}" for k, v in r.items())
              + " us/frame")


if __name__ == "__main__":
    main()
