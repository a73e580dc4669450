"""System tests of campaigns: a Dask LocalCluster of two worker processes, one of which is killed
mid-campaign by the chunk it runs (the chunk runs again elsewhere and the result is one
machine's), and a run replayed through the simulator and autopilot processes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from gcs.campaign.distributions import Distribution, distribution_from_dict
from gcs.campaign.metrics import METRICS
from gcs.campaign.run import Chunk, ChunkResult, fly_chunk, local_cluster, run_campaign

pytestmark = pytest.mark.system

DIST = {"model_scale": {"m": [0.8, 1.2], "Iz": [0.8, 1.2]},
        "wind_moment_frd_nm": {"q": [0.0, 0.06]}, "adaptive": [False, True],
        "duration_s": 0.5}


def _killing_task(marker: Path, victim: int):  # noqa: ANN202 (a closure shipped to workers)
    def task(dist: Distribution, seed: int, chunk: Chunk, threads: int | None) -> ChunkResult:
        if chunk.index == victim and not marker.exists():
            marker.write_text(str(os.getpid()))
            os._exit(1)  # the worker process dies in the middle of its chunk
        return fly_chunk(dist, seed, chunk, threads)

    return task


def test_a_killed_worker_costs_its_chunk_and_the_result_is_one_machines(tmp_path: Path) -> None:
    from dask.distributed import Client

    dist = distribution_from_dict(DIST)
    # (flown here by the parallel kernel: this process has used GNU OpenMP, and numba
    # terminates a forked child of it that runs a parallel kernel: the workers are spawned)
    here = run_campaign(dist, 21, 6, workers=0, chunk_runs=2)
    marker = tmp_path / "killed"
    with local_cluster(2) as cluster, Client(cluster) as client:
        pids_before = set(client.run(os.getpid).values())
        there = run_campaign(dist, 21, 6, scheduler=cluster.scheduler_address, chunk_runs=2,
                             task=_killing_task(marker, victim=1))
        pids_after = set(client.run(os.getpid).values())
    assert marker.exists() and int(marker.read_text()) in pids_before
    # only the killed worker is gone: the other flew its chunks in its first process (its
    # restart may not have joined yet)
    assert pids_before - pids_after == {int(marker.read_text())}
    assert there.execution["chunk_cpu_time_s"] > 0.0
    assert there.execution["chunks"] == 3 and there.execution["duplicate_results_ignored"] == 0
    np.testing.assert_array_equal(there.seeds, here.seeds)
    for m in METRICS:
        np.testing.assert_array_equal(there.metrics[m], here.metrics[m], err_msg=m)
    for p, v in here.params.items():
        assert list(there.params[p]) == list(v)
    assert there.vehicle_steps == here.vehicle_steps == 6 * 250


def test_replay_through_the_two_processes_matches(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from gcs.cli import main

    out = tmp_path / "camp"
    assert main(["campaign", "--runs", "2", "--duration", "2", "--seed", "1", "--out", str(out),
                 "--workers", "0", "--set", "model_scale=0.9", "--set",
                 "wind_moment_frd_nm.r=0:0.04", "--set", "adaptive=on", "--set", "ground=true",
                 "--no-figures", "--no-rrd"]) == 0
    capsys.readouterr()
    assert main(["campaign", "replay", str(out), "1", "--sitl", "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "through the two processes" in text and ": the same" in text
