"""Microseconds per call of EulerFLController.update (both modes), Mixer.mix and XYObserver.update.

Usage: ``.venv/bin/python benchmarks/bench_controller.py [n_calls]``. Timings are after warm-up
(numba compilation and the cached FOH matrices), on a moving reference (the paper's trajectory).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from autopilot.control.base import Measurement, Setpoint
from autopilot.control.euler_fl import EulerFLController, EulerFLGains
from autopilot.mixer import Mixer
from autopilot.observer import XYObserver
from protocols.vehicle import load_vehicle


def _setpoints(n: int, dt: float) -> list[Setpoint]:
    out = []
    for k in range(n):
        t = k * dt
        out.append(Setpoint(
            p_ned=np.array([0.5 * math.cos(t / 2), 0.5 * math.sin(t / 2), -1.0 - t / 10]),
            yaw=math.pi / 3,
            v_ned=np.array([-0.25 * math.sin(t / 2), 0.25 * math.cos(t / 2), -0.1])))
    return out


def main(n: int = 100_000) -> None:
    vehicle = load_vehicle("paper")
    dt = 0.002
    sps = _setpoints(1000, dt)
    meas = Measurement(ypr=np.array([0.1, 0.01, -0.02]), ypr_rate=np.array([0.01, 0.0, 0.0]),
                       p_ned=np.array([0.0, 0.0, -1.0]))
    for label, gains in (("euler-fl (III.A)", EulerFLGains()),
                         ("euler-fl adaptive (III.B)", EulerFLGains(adaptive=True))):
        c = EulerFLController(vehicle, gains)
        c.reset(0.0, meas)
        for k in range(2000):
            c.update(k * dt, dt, meas, sps[k % 1000])
        t0 = time.perf_counter()
        for k in range(n):
            c.update(k * dt, dt, meas, sps[k % 1000])
        us = (time.perf_counter() - t0) / n * 1e6
        print(f"{label:28s} update(): {us:6.2f} us/call")
        t0 = time.perf_counter()
        for _ in range(n // 10):
            c.telemetry()
        us = (time.perf_counter() - t0) / (n // 10) * 1e6
        print(f"{label:28s} telemetry(): {us:6.2f} us/call")
    mixer = Mixer(vehicle)
    u = np.array([vehicle.hover_thrust_n, 0.1, -0.1, 0.01])
    u_sat = np.array([vehicle.hover_thrust_n, 40.0, 20.0, 0.1])
    for label, uu in (("mixer.mix (unsaturated)", u), ("mixer.mix (saturated)", u_sat)):
        mixer.mix(uu)
        t0 = time.perf_counter()
        for _ in range(n // 2):
            mixer.mix(uu)
        print(f"{label:28s}         {(time.perf_counter() - t0) / (n // 2) * 1e6:6.2f} us/call")
    obs = XYObserver(vehicle)
    ypr = np.array([0.1, 0.01, -0.02])
    obs.update(dt, ypr, 19.6)
    t0 = time.perf_counter()
    for _ in range(n):
        obs.update(dt, ypr, 19.6)
    print(f"{'observer.update':28s}         {(time.perf_counter() - t0) / n * 1e6:6.2f} us/call")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100_000)
