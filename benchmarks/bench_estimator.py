"""Per-update cost of the onboard estimator (and of the sensor suite feeding it).

Run: ``.venv/bin/python benchmarks/bench_estimator.py`` (prints microseconds per update).
Target: < 20 us per estimator update.
"""

from __future__ import annotations

import time

import numpy as np

from autopilot.estimator import StateEstimator
from protocols.kinematics import R_ned_frd_from_quat_wxyz, quat_wxyz_from_ypr
from simulator.sensors import Fresh, SensorConfig, SensorSuite


def main(n: int = 50_000, dt: float = 0.002) -> None:
    suite = SensorSuite(SensorConfig(), np.random.default_rng(0))
    est = StateEstimator()
    q = quat_wxyz_from_ypr(np.array([0.3, 0.05, -0.02]))
    f = R_ned_frd_from_quat_wxyz(q).T @ np.array([0.0, 0.0, -9.81])
    z3 = np.zeros(3)
    samples = [suite.sample((k + 1) * dt, z3, z3, q, z3, f) for k in range(n)]
    t0 = time.perf_counter()
    for k in range(n):
        suite.sample((n + k + 1) * dt, z3, z3, q, z3, f)
    t_sensor = (time.perf_counter() - t0) / n
    for warm in (True, False):
        est.reset()
        t0 = time.perf_counter()
        for s in samples if not warm else samples[:1000]:
            est.update(
                s.t_s, dt, s.gyro_frd_rad_s, s.accel_frd_m_s2,
                s.mag_frd_gauss if s.fresh & Fresh.MAG else None,
                s.pressure_alt_m if s.fresh & Fresh.BARO else None,
            )
        t_est = (time.perf_counter() - t0) / n
    print(f"SensorSuite.sample:     {t_sensor * 1e6:6.2f} us/sample")
    print(f"StateEstimator.update:  {t_est * 1e6:6.2f} us/update  (target < 20)")
    print(f"healthy={est.healthy} rejected={est.rejected_count}")


if __name__ == "__main__":
    main()
