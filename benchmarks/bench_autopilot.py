"""Microseconds per simulator frame on the autopilot's side, without sockets.

Run: ``.venv/bin/python benchmarks/bench_autopilot.py [--rate 250] [--frames 5000]``.

Frames (HIL_STATE_QUATERNION + HIL_SENSOR in one datagram, as the simulator sends them) are
pre-encoded from a hovering vehicle; the timed loop is the lockstep loop's per-frame path:
``AutopilotCore.lockstep_frame`` (decode, estimate, supervisor facts, setpoint, control, mix,
observe, encode HIL_ACTUATOR_CONTROLS) -> ``GcsLink.poll`` (telemetry when due, default
rates). Printed: us per frame for each stage and the total, for the onboard and truth
estimators, flying offboard.

``--clock cpu`` (default) times the stages with the thread's CPU clock, less its own cost per
reading, so time the machine gives to other processes does not count (the machine is shared);
``--clock wall`` uses ``perf_counter``. Sockets are not included (see the loop's own costs:
one ``recv`` and one ``send`` per frame, one ``sendto`` per peer when telemetry is due).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np

from autopilot.gcs_link import GcsLink
from autopilot.state_machine import Event
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.mavlink import (
    HIL_SENSOR_UPDATED_BARO,
    HIL_SENSOR_UPDATED_IMU,
    HIL_SENSOR_UPDATED_MAG,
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


def _clock_overhead(clock: Callable[[], float]) -> float:
    """The cost of one reading of ``clock`` (s): the smallest difference of two readings."""
    best = math.inf
    for _ in range(2000):
        t0 = clock()
        best = min(best, clock() - t0)
    return best


def run(estimator: str, rate: float, n: int,
        clock: Callable[[], float] = time.thread_time) -> dict[str, float]:
    dt_us = round(1e6 / rate)
    data = frames(n, dt_us)
    core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), rate_hz=rate,
                                         estimator=estimator))
    core.params.set("COM_OF_LOSS_T", 60.0)
    link = GcsLink(core)
    warm = min(n // 2, int(3.5 * rate))  # the onboard estimator settles in 3 s of sim time
    t_frame = t_poll = 0.0
    rx = core.rx
    for k, d in enumerate(data):
        if k == warm:  # estimator settled by now? (onboard settles in 3 s: use enough frames)
            # 1 m above the frames' hovering vehicle: a climb, so the controller runs (offboard on
            # the ground idles until a setpoint asks to climb)
            core.queue.submit_local_ned(core.t_us, 0, 1, 0, (0.0, 0.0, -2.0), (0, 0, 0), 0, 0)
            for ev in (Event.SET_MODE_OFFBOARD, Event.ARM):
                out = core.supervisor.handle(ev, core.t_s, core.facts())
                core.apply_actions(out.actions)
            t_frame = t_poll = 0.0
        rx[:len(d)] = np.frombuffer(d, np.uint8)
        t0 = clock()
        assert core.lockstep_frame(rx, len(d)) > 0
        t1 = clock()
        link.poll()
        t2 = clock()
        t_frame += t1 - t0
        t_poll += t2 - t1
    m = n - warm
    assert core.armed or n < 1000, core.state
    c = _clock_overhead(clock)
    r = {"frame": t_frame / m - c, "telemetry": t_poll / m - c}
    r = {k: max(0.0, v) * 1e6 for k, v in r.items()}
    r["total"] = sum(r.values())
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rate", type=float, default=250.0, help="frame = control rate, Hz")
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                    help="thread CPU time (default; robust on a shared machine) or wall time")
    ap.add_argument("--repeat", type=int, default=1, help="runs per estimator; the best is shown")
    a = ap.parse_args()
    clock = time.thread_time if a.clock == "cpu" else time.perf_counter
    n = a.frames + int(3.5 * a.rate)  # onboard needs 3 s to settle before arming
    for est in ("truth", "onboard"):
        run(est, a.rate, 400, clock)  # JIT / caches
        runs = [run(est, a.rate, n, clock) for _ in range(max(1, a.repeat))]
        r = min(runs, key=lambda x: x["total"])
        print(f"{est:8s} {a.rate:.0f} Hz: " + ", ".join(f"{k} {v:.1f}" for k, v in r.items())
              + " us/frame")


if __name__ == "__main__":
    main()
