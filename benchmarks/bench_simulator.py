"""Microseconds per lockstep frame of ``simulator.core.SimulatorCore`` alone (no sockets).

Run: ``.venv/bin/python benchmarks/bench_simulator.py [--frames N] [--repeats K]
[--imu-rate HZ] [--sensors ideal|realistic] [--gps]``.

Drives the core as the process loop does, with a fixed hover reply: ``datagram()``,
``truth_messages(t)``, the reply copied into ``rx_buffer``, ``lockstep_reply`` (the frame:
``simulator.frame.run_frame``); then the frame's parts on their own (the plant step and the
sensor sample through their Python APIs, the reply's decode by ``parse_si``). Each figure is
the best of K repeats (the machine is shared; the best is the least disturbed).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np

from protocols.mavlink import MavCodec
from protocols.vehicle import load_vehicle
from simulator.core import SimulatorCore
from simulator.plant import PlantConfig
from simulator.sensors import SensorConfig


def _best_us(fn: Callable[[], None], n: int, repeats: int) -> float:
    best: float = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--imu-rate", type=float, default=250.0)
    ap.add_argument("--sensors", choices=("ideal", "realistic"), default="realistic")
    ap.add_argument("--gps", action="store_true")
    a = ap.parse_args()
    n = a.frames

    vehicle = load_vehicle("paper")
    sensors = SensorConfig.ideal() if a.sensors == "ideal" else SensorConfig()
    w_hover = math.sqrt(vehicle.hover_thrust_n / 4.0 / vehicle.rotor.thrust_coefficient)
    hover = np.zeros(16)
    hover[:4] = w_hover / vehicle.rotor.max_speed * 1.001  # a hair above: it lifts and flies
    ap_codec = MavCodec(1, 1)

    def make() -> SimulatorCore:
        return SimulatorCore(vehicle, PlantConfig(physics_rate_hz=1000.0), sensors,
                             imu_rate_hz=a.imu_rate, gps=a.gps, rng=np.random.default_rng(1))

    # Whole frame, as the lockstep loop drives it: the reply arrives as bytes (its encoding is
    # the autopilot's work, done here before the clock starts).
    dt_usec = round(1e6 / a.imu_rate)
    hover_l = hover.tolist()
    replies = [ap_codec.hil_actuator_controls(k * dt_usec, hover_l, 128 | 1, 1) for k in range(n)]

    def frames() -> None:
        core = make()
        rx = core.rx_buffer
        for reply in replies:
            core.datagram()
            core.truth_messages(core.time_usec)
            rx[: len(reply)] = reply
            if core.lockstep_reply(len(reply)) != 1:
                raise RuntimeError("reply did not match")

    make()  # JIT warm-up (cached kernels load here)
    frames()
    frames_us = _best_us(frames, n, a.repeats)

    # Parts, each on a core in the same state as the frame loop would see.
    core = make()
    pl = core.plant
    cmd = hover[:4].copy()

    def plant_steps() -> None:
        for _ in range(n):
            pl.step(cmd, core.dt_s, True)

    suite = core.sensors
    x = pl.state
    p, v, q, w = x[0:3], x[3:6], x[6:10], x[10:13]
    f = pl.specific_force_frd
    t_next = [core.t_s + 1.0]

    def sensor_samples() -> None:
        t0 = t_next[0]
        for i in range(n):
            suite.sample(t0 + i * core.dt_s, p, v, q, w, f)
        t_next[0] = t0 + n * core.dt_s + 1.0

    codec = core.codec
    reply = ap_codec.hil_actuator_controls(0, hover.tolist(), 128, 1)

    def decode_reply() -> None:
        for _ in range(n):
            codec.parse_si(reply)

    parts = {
        "plant step (Plant.step)": _best_us(plant_steps, n, a.repeats),
        "sensor sample (SensorSuite.sample)": _best_us(sensor_samples, n, a.repeats),
        "parse_si HIL_ACTUATOR_CONTROLS": _best_us(decode_reply, n, a.repeats),
    }
    print(f"SimulatorCore, paper vehicle, imu {a.imu_rate:g} Hz, physics 1000 Hz "
          f"({math.ceil(1000.0 / a.imu_rate - 1e-9)} RK4 substeps/frame), sensors {a.sensors}, "
          f"gps {'on' if a.gps else 'off'}")
    print(f"whole frame (datagram + truth_messages + lockstep_reply): {frames_us:6.2f} us/frame "
          f"= {1e6 / a.imu_rate / frames_us:,.0f}x real time (simulator side only, no sockets)")
    print("parts through their Python APIs (hot caches):")
    for name, us in parts.items():
        print(f"  {name:<40s} {us:6.2f} us")


if __name__ == "__main__":
    main()
