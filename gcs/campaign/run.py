"""A campaign's runs in chunks, flown here, on local worker processes or on a Dask cluster.

A chunk is a range of run indices; ``fly_chunk`` flies it (``fly_batch`` on the chunk's
specs) and is a pure function of (distribution, campaign seed, chunk): a chunk flown twice, on
any worker, gives the same numbers. The campaign's table is filled chunk by chunk as results
come back (``as_completed``), each chunk's rows once (``Collector``).

Where the chunks run:
- ``workers=0``: in this process, one after the other;
- default: a ``dask.distributed.LocalCluster`` of ``workers`` spawned worker processes (one
  thread each) on this machine;
- ``scheduler=ADDRESS``: an existing Dask cluster.

A lost worker costs only its chunk: the scheduler runs the chunks that were on it again on
another worker (up to ``distributed.scheduler.allowed-failures`` times, then it gives up with
``KilledWorker``), and a chunk that raised is retried ``retries`` times. Each chunk is one task
with its own key, whose result the scheduler hands back once; the collector also keeps only the
first result it sees per chunk index, so no chunk's rows are counted twice.
"""

from __future__ import annotations

import math
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gcs.campaign.batch import fly_batch
from gcs.campaign.distributions import PARAMETERS, Distribution, campaign_run
from gcs.campaign.metrics import METRICS

SCHEDULER_CONNECT_TIMEOUT_S = 30.0
"""How long ``--dask-scheduler`` waits for the scheduler to answer (a generous wait: a cluster
may be starting)."""


@dataclass(frozen=True)
class Chunk:
    """Runs ``start`` to ``stop - 1`` of a campaign; the ``index``-th chunk."""

    index: int
    start: int
    stop: int


def chunks(runs: int, chunk_runs: int) -> list[Chunk]:
    """``runs`` in consecutive chunks of ``chunk_runs`` (the last one shorter)."""
    return [Chunk(k, s, min(s + chunk_runs, runs))
            for k, s in enumerate(range(0, runs, chunk_runs))]


def default_chunk_runs(runs: int, workers: int) -> int:
    """About four chunks per worker (a lost or slow one costs a quarter of its share), at most
    2000 runs each (a chunk's result stays a few hundred kB)."""
    return max(1, min(2000, math.ceil(runs / (4 * max(1, workers)))))


@dataclass
class ChunkResult:
    """What ``fly_chunk`` returns: the chunk's rows."""

    chunk: Chunk
    seeds: list[int]
    params: dict[str, list[Any]]
    metrics: dict[str, np.ndarray]
    vehicle_steps: int
    wall_time_s: float
    cpu_time_s: float = 0.0
    """The CPU time of the process while it flew the chunk (its threads, its worker's own)."""


def fly_chunk(dist: Distribution, campaign_seed: int, chunk: Chunk,
              threads: int | None = None) -> ChunkResult:
    """Fly the chunk's runs in one batch on ``threads`` threads (``fly_batch``'s); its
    numbers are a pure function of the first three arguments."""
    runs = [campaign_run(dist, campaign_seed, i) for i in range(chunk.start, chunk.stop)]
    cpu0 = time.process_time()
    result = fly_batch([r.spec for r in runs], threads=threads)
    cpu = time.process_time() - cpu0
    return ChunkResult(chunk=chunk, seeds=[r.seed for r in runs],
                       params={p: [r.params[p] for r in runs] for p in PARAMETERS},
                       metrics={m: np.asarray(result.metrics[m], dtype=np.float64)
                                for m in METRICS},
                       vehicle_steps=int(result.vehicle_steps),
                       wall_time_s=float(result.wall_time_s), cpu_time_s=cpu)


ChunkTask = Callable[[Distribution, int, Chunk, int | None], ChunkResult]
"""``fly_chunk``'s signature: (distribution, campaign seed, chunk, threads)."""


@dataclass
class CampaignResult:
    """Every run's seed, drawn parameters and metrics (run i at index i)."""

    distribution: Distribution
    campaign_seed: int
    runs: int
    seeds: np.ndarray
    params: dict[str, np.ndarray]
    metrics: dict[str, np.ndarray]
    vehicle_steps: int = 0
    wall_time_s: float = 0.0
    execution: dict[str, Any] = field(default_factory=dict)


class Collector:
    """The campaign's table, filled by chunk results in any order, each chunk once."""

    def __init__(self, dist: Distribution, campaign_seed: int, runs: int) -> None:
        self.result = CampaignResult(
            dist, campaign_seed, runs, seeds=np.zeros(runs, dtype=np.int64),
            params={p: (np.empty(runs, dtype=object) if p == "trajectory"
                        else np.full(runs, np.nan)) for p in PARAMETERS},
            metrics={m: np.full(runs, np.nan) for m in METRICS})
        self.done: set[int] = set()
        self.duplicates = 0
        self.chunk_wall_time_s = 0.0
        """The chunks' own flying time (``ChunkResult.wall_time_s``), summed."""
        self.chunk_cpu_time_s = 0.0
        """Their CPU time (``ChunkResult.cpu_time_s``), summed."""

    def add(self, r: ChunkResult) -> bool:
        """Put ``r``'s rows in the table; False (and nothing changed) for a chunk already in."""
        if r.chunk.index in self.done:
            self.duplicates += 1
            return False
        rows = slice(r.chunk.start, r.chunk.stop)
        self.result.seeds[rows] = r.seeds
        for p, values in r.params.items():
            self.result.params[p][rows] = values
        for m, arr in r.metrics.items():
            self.result.metrics[m][rows] = arr
        self.result.vehicle_steps += r.vehicle_steps
        self.chunk_wall_time_s += r.wall_time_s
        self.chunk_cpu_time_s += r.cpu_time_s
        self.done.add(r.chunk.index)
        return True


class _RunBar:
    """The campaign's progress bar on stderr (rich, as the flights' line: ``gcs.progress``),
    drawn only for a person at a terminal."""

    def __init__(self, total: int, show: bool) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._bar: Any = None
        if show and sys.stderr.isatty():
            self._bar = Progress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("runs"), TimeElapsedColumn(), TimeRemainingColumn(),
                                 console=Console(file=sys.stderr), transient=False)
            self._task = self._bar.add_task("runs", total=total)

    def __enter__(self) -> _RunBar:
        if self._bar is not None:
            self._bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()

    def update(self, n: int) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, n)


def _results_here(task: ChunkTask, dist: Distribution, seed: int,
                  todo: list[Chunk]) -> Iterator[ChunkResult]:
    for c in todo:
        yield task(dist, seed, c, None)  # (the batch on every core of this machine)


def _results_dask(client: Any, task: ChunkTask, dist: Distribution, seed: int,
                  todo: list[Chunk], retries: int) -> Iterator[ChunkResult]:
    from dask.distributed import as_completed
    from distributed.scheduler import KilledWorker

    token = uuid.uuid4().hex[:12]  # this campaign's task keys: apart from any other's
    # one thread per task: a worker's parallelism is its task slots (nthreads)
    futures = [client.submit(task, dist, seed, c, 1, key=f"campaign-{token}-chunk-{c.index}",
                             retries=retries, pure=False) for c in todo]
    try:
        for fut in as_completed(futures):
            try:
                r: ChunkResult = fut.result()
            except KilledWorker as exc:
                raise RuntimeError(f"campaign: a chunk's workers died too often ({exc})") \
                    from None
            fut.release()
            yield r
    finally:
        client.cancel(futures)


def local_cluster(n_workers: int) -> Any:
    """A ``dask.distributed.LocalCluster`` of ``n_workers`` worker processes, one thread each.

    The workers are spawned, fresh interpreters, never forked from this process: numba's
    OpenMP threading layer (GNU libgomp) is not fork-safe, and numba terminates a forked child
    of a process that has run a parallel kernel when the child runs one (``fly_fleet``), even on
    one thread. ``warm_workers`` then loads the kernels in each."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                            dashboard_address=None)


def warm_up(dist: Distribution, campaign_seed: int) -> None:
    """Fly run 0 for two control ticks here, on one thread: the batch's kernels loaded (from
    numba's cache, or compiled) before the first chunk."""
    spec = campaign_run(dist, campaign_seed, 0).spec
    fly_batch([replace(spec, duration_s=2.0 / spec.control_rate_hz)], threads=1)


def warm_workers(client: Any, dist: Distribution, campaign_seed: int) -> None:
    """``warm_up`` on every worker of ``client``'s cluster at once, before the campaign's clock
    starts: each worker's first chunk then flies instead of loading kernels (a worker that
    joins later loads them in its first chunk)."""
    client.run(warm_up, dist, campaign_seed)


def run_campaign(dist: Distribution, campaign_seed: int, runs: int, *,
                 workers: int | None = None, scheduler: str | None = None,
                 chunk_runs: int | None = None, retries: int = 2, progress: bool = False,
                 task: ChunkTask = fly_chunk) -> CampaignResult:
    """Fly ``runs`` runs of ``dist`` on ``campaign_seed`` (see the module docstring for
    ``workers`` and ``scheduler``; ``workers`` default: the machine's cores). ``task`` flies
    one chunk (``fly_chunk``)."""
    if runs < 1:
        raise ValueError(f"--runs must be at least 1, got {runs}")
    if workers is not None and workers < 0:
        raise ValueError(f"--workers must be 0 (this process) or more, got {workers}")
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    if chunk_runs is None:
        chunk_runs = default_chunk_runs(runs, n_workers)
    if chunk_runs < 1:
        raise ValueError(f"--chunk-runs must be at least 1, got {chunk_runs}")
    todo = chunks(runs, chunk_runs)
    collector = Collector(dist, campaign_seed, runs)
    client: Any = None
    cluster: Any = None
    where: dict[str, Any] = {"chunks": len(todo), "chunk_runs": chunk_runs}
    try:
        if scheduler is None and n_workers == 0:
            where["where"] = "this process"
        else:
            from dask.distributed import Client

            if scheduler is not None:
                try:
                    client = Client(scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT_S)
                except (OSError, TimeoutError) as exc:
                    raise RuntimeError(f"cannot reach the Dask scheduler {scheduler}: "
                                       f"{exc}") from None
                where["where"] = f"dask scheduler {scheduler}"
            else:
                cluster = local_cluster(n_workers)
                client = Client(cluster)
                where["where"] = f"local dask cluster of {n_workers} worker processes"
            warm_workers(client, dist, campaign_seed)
            where["workers"] = len(client.scheduler_info().get("workers", {}))
        wall0 = time.perf_counter()
        results = (_results_here(task, dist, campaign_seed, todo) if client is None
                   else _results_dask(client, task, dist, campaign_seed, todo, retries))
        with _RunBar(runs, progress) as bar:
            for r in results:
                if collector.add(r):
                    bar.update(r.chunk.stop - r.chunk.start)
        collector.result.wall_time_s = time.perf_counter() - wall0
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    missing = len(todo) - len(collector.done)
    if missing:
        raise RuntimeError(f"campaign: {missing} chunk(s) of {len(todo)} came back with no "
                           "result")
    where["duplicate_results_ignored"] = collector.duplicates
    where["chunk_wall_time_s"] = collector.chunk_wall_time_s
    where["chunk_cpu_time_s"] = collector.chunk_cpu_time_s
    collector.result.execution = where
    return collector.result
