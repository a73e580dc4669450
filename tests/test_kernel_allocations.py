"""The per-vehicle kernels of a flight allocate nothing per tick: the batched flight's array
allocations do not grow with its length (the plant's step, the controller's tick with its
adaptive estimator, the mixer, the observer, the setpoint)."""

from __future__ import annotations

from dataclasses import replace

from numba.core.runtime import _nrt_python, rtsys

from gcs.campaign.batch import fly_batch
from gcs.lab.scenarios import SCENARIOS, FlightSpec


def _allocations(duration_s: float) -> int:
    _, moment, adaptive = SCENARIOS["wind"]
    spec = FlightSpec(scenario="wind", duration_s=duration_s, wind_moment_frd_nm=moment,
                      adaptive=adaptive, ground=False)
    specs = [spec, replace(spec, model_scales=(1.2, 0.8, 1.1, 0.9, 1.3))]
    fly_batch(specs, threads=1)  # compiled and loaded before counting
    _nrt_python.memsys_enable_stats()
    try:
        before = rtsys.get_allocation_stats().alloc
        fly_batch(specs, threads=1)
        return int(rtsys.get_allocation_stats().alloc - before)
    finally:
        _nrt_python.memsys_disable_stats()


def test_flight_allocations_do_not_grow_with_its_ticks() -> None:
    short, long = _allocations(0.02), _allocations(0.2)  # 10 and 100 ticks per vehicle
    assert long == short, f"{(long - short) / 180:.1f} allocations per vehicle-step"
