"""Microseconds per lockstep frame of ``simulator.core.SimulatorCore`` alone (no sockets).

Run: ``.venv/bin/python benchmarks/bench_simulator.py [--frames N] [--repeats K]
[--imu-rate HZ] [--sensors ideal|realistic] [--gps]``.

Drives the core as the process loop does, with a fixed hover reply: the fused fast path
(``datagram()``, ``truth_messages(t)``, the reply copied into ``rx_buffer``, ``lockstep_reply``:
one kernel call per frame), then the API path on the Python core (``fast=False``: ``next_frame()``,
``parse_si`` of the reply, ``apply_actuators``), which is what every frame cost before the fast
path, split per call; then the parts on their own (plant step, sensor sample, each encoder,
reply decode). Each figure is the best of K repeats (the machine is shared; the best is the least
disturbed).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np

from protocols.mavlink import HilActuatorControls, MavCodec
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

    def make(fast: bool = False) -> SimulatorCore:
        return SimulatorCore(vehicle, PlantConfig(physics_rate_hz=1000.0), sensors,
                             imu_rate_hz=a.imu_rate, gps=a.gps, rng=np.random.default_rng(1),
                             fast=fast)

    # Whole frame, as the lockstep loop drives it: the reply arrives as bytes and is parsed
    # (its encoding is the autopilot's work, done here before the clock starts).
    dt_usec = round(1e6 / a.imu_rate)
    hover_l = hover.tolist()
    replies = [ap_codec.hil_actuator_controls(k * dt_usec, hover_l, 128 | 1, 1) for k in range(n)]

    def frames() -> None:
        core = make()
        parse = core.codec.parse_si
        for reply in replies:
            core.next_frame()
            core.truth_messages(core.time_usec)
            (msg,) = parse(reply)
            if not core.apply_actuators(msg):
                raise RuntimeError("reply did not match")

    def frames_fused() -> None:
        core = make(fast=True)
        rx = core.rx_buffer
        for reply in replies:
            core.datagram()
            core.truth_messages(core.time_usec)
            rx[: len(reply)] = reply
            if core.lockstep_reply(len(reply)) != 1:
                raise RuntimeError("reply did not match")

    # The same loop with a clock around each call (in context: caches as the real loop has them).
    split = np.zeros(4)

    def frames_split() -> None:
        core = make()
        parse = core.codec.parse_si
        ns = time.perf_counter_ns
        acc = [0, 0, 0, 0]
        for reply in replies:
            t0 = ns()
            core.next_frame()
            t1 = ns()
            core.truth_messages(core.time_usec)
            t2 = ns()
            (msg,) = parse(reply)
            t3 = ns()
            core.apply_actuators(msg)
            t4 = ns()
            acc[0] += t1 - t0
            acc[1] += t2 - t1
            acc[2] += t3 - t2
            acc[3] += t4 - t3
        cur = np.array(acc) / n / 1e3
        if split.sum() == 0.0 or cur.sum() < split.sum():
            split[:] = cur

    make()  # JIT warm-up (cached kernels load here)
    frames_fused()
    fused_us = _best_us(frames_fused, n, a.repeats)
    frames_us = _best_us(frames, n, a.repeats)
    for _ in range(a.repeats):
        frames_split()

    # Parts, each on a core in the same state as the frame loop would see.
    core = make()
    msg = HilActuatorControls(0, hover, 128, 1)
    pl = core.plant
    cmd = hover[:4].copy()

    def plant_steps() -> None:
        for _ in range(n):
            pl.step(cmd, core.dt_s, True)

    suite = core.sensors
    x = pl.state
    p, v, q, w = x[0:3], x[3:6], x[6:10], x[10:13]
    f = pl.specific_force_frd
    t_next = [1.0]

    def sensor_samples() -> None:
        t0 = t_next[0]
        for i in range(n):
            suite.sample(t0 + i * core.dt_s, p, v, q, w, f)
        t_next[0] = t0 + n * core.dt_s + 1.0

    s = suite.sample(t_next[0], p, v, q, w, f)
    t_next[0] += 1.0
    codec = core.codec
    pl_, vl, ql, wl, fl = p.tolist(), v.tolist(), q.tolist(), w.tolist(), f.tolist()
    acc, gyr, mag = s.accel_frd_m_s2.tolist(), s.gyro_frd_rad_s.tolist(), s.mag_frd_gauss.tolist()
    gps_p, gps_v = s.gps_p_ned_m.tolist(), s.gps_v_ned_m_s.tolist()

    def enc_state() -> None:
        for _ in range(n):
            codec.hil_state_quaternion(123456, ql, wl, pl_, vl, fl)

    def enc_sensor() -> None:
        for _ in range(n):
            codec.hil_sensor(123456, acc, gyr, mag, s.abs_pressure_pa, s.pressure_alt_m,
                             s.temperature_degc, 0x1FFF)

    def enc_gps() -> None:
        for _ in range(n):
            codec.hil_gps(123456, gps_p, gps_v)

    def state_copies() -> None:
        for _ in range(n):
            pl.state  # noqa: B018
            pl.specific_force_frd  # noqa: B018

    reply = ap_codec.hil_actuator_controls(0, hover.tolist(), 128, 1)

    def decode_reply() -> None:
        for _ in range(n):
            codec.parse_si(reply)

    def hold() -> None:
        for _ in range(n):
            core.hold_actuators(msg)

    parts = {
        "plant step (Plant.step)": _best_us(plant_steps, n, a.repeats),
        "sensor sample (SensorSuite.sample)": _best_us(sensor_samples, n, a.repeats),
        "encode HIL_STATE_QUATERNION": _best_us(enc_state, n, a.repeats),
        "encode HIL_SENSOR": _best_us(enc_sensor, n, a.repeats),
        "encode HIL_GPS (10 Hz if --gps)": _best_us(enc_gps, n, a.repeats),
        "plant state + specific force copies": _best_us(state_copies, n, a.repeats),
        "parse_si HIL_ACTUATOR_CONTROLS": _best_us(decode_reply, n, a.repeats),
        "hold_actuators": _best_us(hold, n, a.repeats),
    }
    print(f"SimulatorCore, paper vehicle, imu {a.imu_rate:g} Hz, physics 1000 Hz "
          f"({math.ceil(1000.0 / a.imu_rate - 1e-9)} RK4 substeps/frame), sensors {a.sensors}, "
          f"gps {'on' if a.gps else 'off'}")
    fast_note = " (with --gps the core takes the Python path)" if a.gps else ""
    print(f"whole frame, fused fast path (datagram + truth_messages + lockstep_reply): "
          f"{fused_us:6.2f} us/frame = {1e6 / a.imu_rate / fused_us:,.0f}x real time{fast_note}")
    print(f"whole frame, Python path (next_frame + truth_messages + parse_si reply + "
          f"apply_actuators): {frames_us:6.2f} us/frame = {1e6 / a.imu_rate / frames_us:,.0f}x "
          f"real time; fused/Python = {fused_us / frames_us:.2f} (simulator side only, no sockets)")
    print("Python path in the loop (per call, best repeat):")
    labels = ("next_frame (sample + encode)", "truth_messages", "parse_si of the reply",
              "apply_actuators (plant step)")
    for label, part_us in zip(labels, split.tolist(), strict=True):
        print(f"  {label:<40s} {part_us:6.2f} us  ({100.0 * part_us / split.sum():4.1f} %)")
    print("each part alone (hot caches, so smaller than in the loop):")
    for name, us in parts.items():
        print(f"  {name:<40s} {us:6.2f} us  ({100.0 * us / frames_us:4.1f} %)")
    print("  (the loop's rest: truth messages at 100 Hz of sim time, WIND_MOMENT_ESTIMATE at "
          "1 Hz, the core's bookkeeping, and cache misses between the parts)")


if __name__ == "__main__":
    main()
