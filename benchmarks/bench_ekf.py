"""Speed of the EKF (``autopilot.ekf``): predictions/s, GPS fusions/s (with the re-propagation
of the delay), and the autopilot's lockstep frame (``AutopilotCore.lockstep_frame``, every
stage) with ``--estimator onboard`` and ``ekf`` on the same datagrams, in the same run.

Run: ``.venv/bin/python benchmarks/bench_ekf.py [--seconds S]``. A script, not a test: the
figures are the best of three (the machine is shared).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopilot.ekf import Ekf, EkfConfig, ekf_step_kernel
from autopilot.vehicle import AutopilotConfig, AutopilotCore
from protocols.mavlink import MavCodec
from protocols.vehicle import GRAVITY_M_S2, load_vehicle

MAG = np.array([0.21, 0.016, 0.43])
DT = 0.004


def _kernel_rate(n: int, gps_every: int) -> float:
    """Frames/s of ``ekf_step_kernel`` at rest (mag every 2nd frame, baro every 5th, a GPS
    sample every ``gps_every``-th, 0.15 s late)."""
    f = Ekf(EkfConfig())
    E, prm = f.kernel_arrays()
    z3 = np.zeros(3)
    acc = np.array([0.0, 0.0, -GRAVITY_M_S2])
    best = 0.0
    t = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        for _k in range(n):
            t += DT
            k = round(t / DT)
            ekf_step_kernel(E, prm, t, DT, z3, acc, MAG, k % 2 == 0, 488.0, k % 5 == 0, t, z3,
                            z3, 0.5, 0.75, gps_every > 0 and k % gps_every == 0)
        best = max(best, n / (time.perf_counter() - t0))
    return best


def _frames(n: int) -> list[np.ndarray]:
    sim = MavCodec(1, 25)
    z = [0.0, 0.0, 0.0]
    f = [0.0, 0.0, -GRAVITY_M_S2]
    out = []
    for k in range(1, n + 1):
        t = k * 4000
        d = sim.hil_state_quaternion(t, [1.0, 0, 0, 0], z, z, z, f)
        if k % 25 == 0:
            d += sim.hil_gps(t, z, z, eph_cm=50)
        d += sim.hil_sensor(t, f, z, MAG.tolist(), 95000.0, 488.0, 15.0, 0x1FFF)
        out.append(np.frombuffer(d, np.uint8))
    return out


def _core_rate(estimator: str, frames: list[np.ndarray]) -> float:
    best = 0.0
    for _ in range(3):
        core = AutopilotCore(AutopilotConfig(load_vehicle("paper"), estimator=estimator))
        rx = core.rx
        t0 = time.perf_counter()
        for b in frames:
            rx[:len(b)] = b
            core.lockstep_frame(rx, len(b))
        best = max(best, len(frames) / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    args = ap.parse_args()
    n = round(args.seconds / DT)
    _kernel_rate(100, 25)  # (compile)
    pred = _kernel_rate(n, 0)
    with_gps = _kernel_rate(n, 25)
    # frame cost with GPS = 1/pred + (1/25) * per-fusion cost
    per_fusion_s = max(0.0, (1.0 / with_gps - 1.0 / pred) * 25)
    print(f"EKF predictions/s (IMU, mag, baro; no GPS):   {pred:10.0f}")
    print(f"EKF frames/s with 10 Hz GPS, 0.15 s delay:    {with_gps:10.0f}")
    print(f"EKF GPS fusions/s (incl. 38-frame replay):    {1.0 / per_fusion_s:10.0f}")
    frames = _frames(n)
    _core_rate("ekf", frames[:50])
    _core_rate("onboard", frames[:50])
    on = _core_rate("onboard", frames)
    ek = _core_rate("ekf", frames)
    print(f"lockstep_frame/s, --estimator onboard:        {on:10.0f}  ({on * DT:6.1f}x real time)")
    print(f"lockstep_frame/s, --estimator ekf:            {ek:10.0f}  ({ek * DT:6.1f}x real time)")
    print(f"ekf / onboard:                                {ek / on:10.2f}")


if __name__ == "__main__":
    main()
