"""The campaign's speed-up from one to two local Dask workers (``gcs.campaign.run``).

Run: ``.venv/bin/python benchmarks/bench_campaign.py [--runs 400] [--duration 20]
[--workers 1,2] [--chunk-runs N]``. A script, not a test. It flies the same campaign (the
paper's helix, model scales in [0.7, 1.3] per parameter, wind moments up to twice the paper's,
the adaptive estimator on or off) once per worker count, each on a fresh ``LocalCluster``, and
prints per count: the campaign's vehicle-steps per second (its ``wall_time_s``: first chunk
submitted to last result), the whole call's time (with the cluster's start and stop), the
chunks' own flying time summed over the workers (``busy``: ``fly_chunk``'s wall time) as a
fraction of workers x wall (``efficiency``: below 1 is time a worker waited for work, for its
start, or for the scheduler), the fraction of that time the workers were on a CPU (``on CPU``:
below 1 is the machine's other load taking the cores), the vehicle-steps per CPU-second (what
one core does, whatever else runs), the load of the machine, and the speed-up of each count
over the first. Every count's metrics are checked to be
the same numbers.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from gcs.campaign.distributions import apply_settings, distribution_from_dict
from gcs.campaign.metrics import METRICS
from gcs.campaign.run import CampaignResult, run_campaign

SETTINGS = ["model_scale=0.7:1.3", "wind_moment_frd_nm.p=0:0.04", "wind_moment_frd_nm.q=0:0.06",
            "wind_moment_frd_nm.r=0:0.08", "adaptive=both"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--chunk-runs", type=int, default=None)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    dist = distribution_from_dict(apply_settings({"duration_s": a.duration}, SETTINGS))
    counts = [int(w) for w in a.workers.split(",")]
    print(f"{a.runs} runs of {a.duration:g} s, {os.cpu_count()} CPUs")
    first: tuple[float, CampaignResult] | None = None
    for w in counts:
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        res = run_campaign(dist, a.seed, a.runs, workers=w, chunk_runs=a.chunk_runs)
        call = time.perf_counter() - t0
        rate = res.vehicle_steps / res.wall_time_s
        busy = float(res.execution["chunk_wall_time_s"])
        cpu = float(res.execution["chunk_cpu_time_s"])
        print(f"workers {w}: {rate:10,.0f} vehicle-steps/s  wall {res.wall_time_s:6.2f} s  "
              f"call {call:6.2f} s  chunks {res.execution['chunks']} x "
              f"{res.execution['chunk_runs']} runs  busy {busy:6.2f} s  efficiency "
              f"{busy / (w * res.wall_time_s):.2f}  on CPU {cpu / busy:.2f}  "
              f"{res.vehicle_steps / cpu:10,.0f} per CPU-s  load {load0:.2f} -> "
              f"{os.getloadavg()[0]:.2f}")
        if first is None:
            first = (rate, res)
        else:
            for m in METRICS:
                np.testing.assert_array_equal(res.metrics[m], first[1].metrics[m], err_msg=m)
            print(f"  speed-up {w} over {counts[0]} worker(s): {rate / first[0]:.2f}x "
                  "(the same numbers)")


if __name__ == "__main__":
    main()
