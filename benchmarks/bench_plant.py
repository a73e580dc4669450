"""Microseconds per ``Plant.step()`` at 500 Hz control with 1000 Hz physics (2 RK4 substeps).

Run: ``.venv/bin/python benchmarks/bench_plant.py [--steps N] [--repeats K]``. A script, not a
test: it prints timings after JIT warm-up for a hovering x500 (motor lag on) and the paper
vehicle, the raw kernel call without the Python wrapper, and the batched kernel per vehicle.
Each figure is the best of K repeats (the machine is shared; the best is the least disturbed).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from protocols.vehicle import VehicleParams, load_vehicle
from simulator.plant import (
    Plant,
    PlantConfig,
    initial_buffer,
    pack_params,
    step_batch,
    step_kernel,
)

CONTROL_DT_S = 1.0 / 500.0
CONFIG = PlantConfig(physics_rate_hz=1000.0)


def _hover(vehicle: VehicleParams) -> tuple[float, np.ndarray]:
    w_h = math.sqrt(vehicle.hover_thrust_n / 4.0 / vehicle.rotor.thrust_coefficient)
    return w_h, np.full(4, w_h / vehicle.rotor.max_speed)


def _best(fn: Callable[[], float], repeats: int) -> float:
    return min(fn() for _ in range(repeats))


def bench_step(vehicle: VehicleParams, steps: int) -> float:
    w_h, cmd = _hover(vehicle)
    plant = Plant(vehicle, CONFIG, p_ned=(0.0, 0.0, -10.0), rotor_speed_rad_s=[w_h] * 4)
    # A collective wobble (no torque) so the commands change every call, as under a controller.
    cmds = cmd[None, :] * (1.0 + 1e-3 * np.sin(np.arange(steps)[:, None] * 0.01))
    plant.step(cmds[0], CONTROL_DT_S)  # warm-up (JIT or cache load)
    t0 = time.perf_counter()
    for k in range(steps):
        plant.step(cmds[k], CONTROL_DT_S)
    elapsed = time.perf_counter() - t0
    assert not plant.crashed and not plant.on_ground, "benchmark flight left the air"
    return elapsed / steps * 1e6


def bench_kernel(vehicle: VehicleParams, steps: int) -> float:
    w_h, cmd = _hover(vehicle)
    buf = initial_buffer(vehicle, CONFIG, p_ned=(0.0, 0.0, -10.0), rotor_speed_rad_s=[w_h] * 4)
    prm = pack_params(vehicle, CONFIG)
    step_kernel(buf, cmd, CONTROL_DT_S, True, prm)
    t0 = time.perf_counter()
    for _ in range(steps):
        step_kernel(buf, cmd, CONTROL_DT_S, True, prm)
    return (time.perf_counter() - t0) / steps * 1e6


def bench_batch(vehicle: VehicleParams, n: int, steps: int) -> float:
    w_h, cmd = _hover(vehicle)
    buf = initial_buffer(vehicle, CONFIG, p_ned=(0.0, 0.0, -10.0), rotor_speed_rad_s=[w_h] * 4)
    Buf = np.tile(buf, (n, 1))
    P = np.tile(pack_params(vehicle, CONFIG), (n, 1))
    Cmd = np.tile(cmd, (n, 1))
    armed = np.ones(n)
    step_batch(Buf, Cmd, CONTROL_DT_S, armed, P)
    t0 = time.perf_counter()
    for _ in range(steps):
        step_batch(Buf, Cmd, CONTROL_DT_S, armed, P)
    return (time.perf_counter() - t0) / steps / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    n, k = args.steps, args.repeats
    print(f"control {1 / CONTROL_DT_S:g} Hz, physics {CONFIG.physics_rate_hz:g} Hz")
    for name in ("x500", "paper"):
        v = load_vehicle(name)
        us = _best(partial(bench_step, v, n), k)
        print(f"{name:6s} Plant.step          {us:7.2f} us/call")
        us = _best(partial(bench_kernel, v, n), k)
        print(f"{name:6s} step_kernel only    {us:7.2f} us/call")
    v = load_vehicle("x500")
    us = _best(partial(bench_batch, v, 1000, 100), k)
    print(f"x500   step_batch N=1000  {us:7.2f} us/vehicle/step")
    print(f"(real time at 500 Hz = {CONTROL_DT_S * 1e6:.0f} us per step)")


if __name__ == "__main__":
    main()
