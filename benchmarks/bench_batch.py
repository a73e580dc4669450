"""Vehicle-steps per second of the batched flight (``gcs.campaign.batch.fly_batch``).

One vehicle-step: one control tick at 500 Hz (setpoint, the paper's controller with its
adaptive estimator, mixer, observer, the summary's running statistics) with its physics at
1 kHz (two RK4 substeps of the plant). The runs are the paper's wind scenario on its helix, each
with its own model error drawn in [0.7, 1.3] per parameter (a fixed seed).

Run: ``.venv/bin/python benchmarks/bench_batch.py [--sizes 1,100,1000,10000] [--threads 1,2]
[--duration 2] [--duration-10000 0.5] [--profile]``. A script, not a test. It prints, per N and
thread count, the kernel's vehicle-steps per second (``kernel``) and the whole call's, with the
Python set-up of the N vehicles (``call``), the kernel's vehicle-steps per CPU-second of its
threads (``per CPU-s``: what one core does, whatever else the machine runs) and the machine's
load (it is shared: the wall-clock figures are of that load). ``--profile`` prints the CPU time
of the parts of one vehicle-step (``profile``).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numba
import numpy as np
from numba import njit

from autopilot.core import euler_fl_core_tick
from autopilot.mixer import WS_ROTOR_CMD
from gcs.campaign.batch import build_fleet, fly_batch, new_tally, tel_index
from gcs.campaign.batch_kernels import TRACE_COLUMNS, Trace, fly_fleet
from gcs.lab.scenarios import SCENARIOS, FlightSpec
from gcs.lab.trajectories import named_setpoint
from protocols.borrowed import borrowed
from simulator.plant import OUT_YPR, OUT_YPR_RATE, step_kernel


def specs(n: int, duration_s: float, seed: int = 1) -> list[FlightSpec]:
    _, moment, adaptive = SCENARIOS["wind"]
    base = FlightSpec(scenario="wind", duration_s=duration_s, wind_moment_frd_nm=moment,
                      adaptive=adaptive, ground=False)
    rng = np.random.default_rng(seed)
    draws = rng.uniform(0.7, 1.3, size=(n, 5))
    return [replace(base, model_scales=(d[0], d[1], d[2], d[3], d[4])) for d in draws]


def bench(n: int, threads: int, duration_s: float) -> tuple[float, float, float, int]:
    """(kernel vehicle-steps/s, the kernel's per CPU-second of its threads, the whole call's
    vehicle-steps/s, steps) for ``n`` runs."""
    runs = specs(n, duration_s)
    t0 = time.perf_counter()
    fleet = build_fleet(runs)
    setup = time.perf_counter() - t0
    tally = new_tally(n)
    no_trace = Trace(np.zeros((0, TRACE_COLUMNS)), np.full(n, -1, dtype=np.int64),
                     np.ones(n, dtype=np.int64))
    numba.set_num_threads(threads)
    t0, c0 = time.perf_counter(), time.process_time()
    fly_fleet(fleet, tally, no_trace, tel_index())
    kernel, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = int(tally.ticks.sum())
    return steps / kernel, steps / cpu, steps / (kernel + setup), steps


@njit(cache=True)
def _plant_steps(buf: np.ndarray, prm: np.ndarray, cmd: np.ndarray, dt: float, n: int) -> None:
    buf, prm, cmd = borrowed(buf), borrowed(prm), borrowed(cmd)  # (as fly_one holds them)
    for _ in range(n):
        step_kernel(buf, cmd, dt, True, prm)


@njit(cache=True)
def _core_ticks(buf: np.ndarray, par: np.ndarray, st: np.ndarray, tel: np.ndarray,
                u: np.ndarray, foh: np.ndarray, ws: np.ndarray, obs_x: np.ndarray,
                meas: np.ndarray, sp: np.ndarray, inv_mass: float, dt: float, n: int) -> int:
    buf, par, st, tel, u, foh, ws, obs_x, meas, sp = (  # (as fly_one holds them)
        borrowed(buf), borrowed(par), borrowed(st), borrowed(tel), borrowed(u), borrowed(foh),
        borrowed(ws), borrowed(obs_x), borrowed(meas), borrowed(sp))
    p, v, omega = buf[0:3], buf[3:6], buf[10:13]
    ypr, ypr_rate = buf[OUT_YPR:OUT_YPR + 3], buf[OUT_YPR_RATE:OUT_YPR_RATE + 3]
    flags = 0
    for _ in range(n):
        flags += euler_fl_core_tick(meas, ypr, ypr_rate, omega, p[2], v[2], sp[0:3], 1.0,
                                    sp[3:6], 0.0, dt, foh, par, st, tel, u, ws, obs_x,
                                    inv_mass, p, v, 1)
    return flags


@njit(cache=True)
def _setpoints(sp: np.ndarray, dt: float, n: int) -> float:
    yaw = 0.0
    for k in range(n):
        yaw += named_setpoint(0, k * dt, sp[0:3], sp[3:6])
    return yaw


@njit(cache=True)
def _allocations(n: int) -> float:
    acc = 0.0
    for k in range(n):
        a = np.empty(3)
        a[0] = k
        acc += a[0]
    return acc


@njit(cache=True)
def _matvec(n: int) -> float:
    m = np.eye(3)
    x = np.ones(3)
    acc = 0.0
    for _ in range(n):
        acc += (m @ x)[0]
    return acc


def _per_call_ns(fn: object, n: int) -> float:
    call = fn  # type: ignore[assignment]
    call(1)  # type: ignore[operator]
    c0 = time.process_time()
    call(n)  # type: ignore[operator]
    return (time.process_time() - c0) / n * 1e9


def profile(n: int = 200_000) -> None:
    """CPU ns per call of the parts of one vehicle-step (one thread, one vehicle, hovering
    state of the wind scenario): the plant's control interval, the autopilot's core tick, the
    setpoint, and two costs inside the core tick: one small array allocation and one 3x3
    matrix-vector product (``@``, numba's BLAS call). The plant's and the core tick's loops
    hold their arrays as ``fly_one`` does (``protocols.borrowed``: no reference counts)."""
    numba.set_num_threads(1)
    f = build_fleet(specs(1, 1.0))
    dt = float(f.dt[0])
    buf, prm = f.plant_buf[0], f.plant_prm[0]
    cmd = f.mix_ws[0, WS_ROTOR_CMD:WS_ROTOR_CMD + 4].copy()
    cmd[:] = 0.4

    def plant(k: int) -> None:
        _plant_steps(buf.copy(), prm, cmd, dt, k)

    def core(k: int) -> None:
        _core_ticks(buf, f.par[0].copy(), f.st[0].copy(), f.tel[0], f.u[0], f.foh[0],
                    f.mix_ws[0], f.obs_x[0].copy(), f.meas[0], f.sp[0], float(f.inv_mass[0]),
                    dt, k)

    def setpoint(k: int) -> None:
        _setpoints(f.sp[0], dt, k)

    def whole(k: int) -> None:
        fleet = build_fleet(specs(1, k * dt))
        fly_fleet(fleet, new_tally(1), Trace(np.zeros((0, TRACE_COLUMNS)),
                                             np.full(1, -1), np.ones(1, dtype=np.int64)),
                  tel_index())

    rows = [("whole vehicle-step (fly_one)", whole),
            ("plant step_kernel (2 RK4 substeps)", plant),
            ("euler_fl_core_tick (controller, mixer, observer)", core),
            ("named_setpoint (helix)", setpoint),
            ("one np.empty(3) inside a kernel", _allocations),
            ("one 3x3 @ 3 inside a kernel", _matvec)]
    for name, fn in rows:
        print(f"  {name:52s} {_per_call_ns(fn, n):8.0f} ns")
    if not numba.config.NRT_STATS:  # type: ignore[attr-defined]
        print("  array allocations per vehicle-step: run with NUMBA_NRT_STATS=1 to count them")
        return
    from numba.core.runtime import rtsys

    before = rtsys.get_allocation_stats().alloc
    res = fly_batch(specs(1, 1.0), threads=1)
    allocs = rtsys.get_allocation_stats().alloc - before
    print(f"  array allocations per vehicle-step: {allocs / res.vehicle_steps:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,100,1000,10000")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--duration", type=float, default=2.0, help="sim s per run")
    ap.add_argument("--duration-10000", type=float, default=0.5,
                    help="sim s per run at N >= 10000 (keeps the run short)")
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    fly_batch(specs(2, 0.02), threads=1)  # compile or load the kernels
    print(f"load average before: {os.getloadavg()[0]:.2f} (cpus: {os.cpu_count()}, "
          f"threading layer: {numba.threading_layer()})")
    for n in (int(s) for s in args.sizes.split(",")):
        duration = args.duration_10000 if n >= 10000 else args.duration
        for threads in (int(s) for s in args.threads.split(",")):
            kernel, cpu, call, steps = bench(n, threads, duration)
            print(f"N={n:6d} threads={threads} duration={duration:g} s steps={steps:9d}: "
                  f"kernel {kernel:11,.0f} vehicle-steps/s ({cpu:11,.0f} per CPU-s), "
                  f"call {call:11,.0f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if args.profile:
        profile()


if __name__ == "__main__":
    main()
