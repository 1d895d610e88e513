"""Build lift databases on a Dask cluster (``dask.distributed``): ``jaxlift build-db --scheduler``
/ ``--workers``.

The grid's missing lifts are cut into chunks of ``batch`` (:func:`jaxlift.build.run_build`, the
loop the in-process build uses too); each chunk is one Dask task, :func:`_solve_chunk_task`,
which runs :func:`jaxlift.build.solve_chunk` — one call of the batched solver, compiled once per
worker process (the persistent compilation cache, set up by :class:`WorkerSetup`, makes a new
worker's compile a cache load) — and sends the chunk's :class:`~jaxlift.lift.LiftResult` back.
The driver (this process) is the database's only writer: it appends each chunk as it arrives,
crash-safe and resumable exactly as in process.  A worker lost mid-chunk is handled by Dask (the
scheduler runs the chunk again on another worker); the driver also drops any lift whose grid index
it has already written, so a chunk solved twice never makes a duplicate.

Importing this module needs ``distributed`` (``pip install 'jaxlift[dask]'``); without it the
import raises a one-line :class:`~jaxlift.errors.JaxliftError`.  Nothing else in jaxlift imports it.
"""

from __future__ import annotations

import os
import sys
import time
import uuid
from pathlib import Path

from jaxlift.errors import JaxliftError

try:
    import distributed
    from distributed import WorkerPlugin
except ImportError:
    raise JaxliftError(
        "building on a Dask cluster needs the 'distributed' package: pip install 'jaxlift[dask]'"
    ) from None

from jaxlift import __version__
from jaxlift.build import BuildReport, ChunkTiming, SolvedChunk, run_build, solve_chunk
from jaxlift.grid import TaskGrid
from jaxlift.solvers import alm

CONNECT_TIMEOUT_S = 10.0
"""How long ``--scheduler`` waits for the scheduler to answer, s."""


class WorkerSetup(WorkerPlugin):
    """Prepares each worker process (also the ones that join or restart later) as the CLI does,
    with :func:`jaxlift.runtime.ensure`: float64 JAX, XLA's CPU flags, thread pools of one
    thread and the persistent compilation cache in ``cache_dir`` (``None``: the worker's own
    default, ``$JAXLIFT_CACHE_DIR`` or ``~/.cache/jaxlift/jax``).  ``pin``: run worker ``k`` (its Dask name,
    0, 1, ... in a ``LocalCluster``) on core ``k`` mod the cores it may use, every thread of it —
    for workers that share one machine (:func:`local_cluster`); each solve then has a core to itself
    instead of two busy threads per solve crowding each other on the same cores."""

    name = "jaxlift-setup"

    def __init__(self, cache_dir: str | None = None, pin: bool = False):
        self.cache_dir = None if cache_dir is None else str(cache_dir)
        self.pin = pin

    def setup(self, worker) -> None:
        from jaxlift.runtime import CACHE_DIR, ensure

        if self.pin and isinstance(worker.name, int):
            pin_to_core(worker.name)  # first: the pools are sized by the cores the worker may use
        ensure(cache_dir=CACHE_DIR if self.cache_dir is None else Path(self.cache_dir))


def pin_to_core(k: int) -> int:
    """Run every thread of this process (and the threads it starts later) on core ``k`` mod the
    number of cores it may use, the ``k``-th of them in order; returns that core."""
    from jaxlift.runtime import run_all_threads_on

    cores = sorted(os.sched_getaffinity(0))
    core = cores[k % len(cores)]
    run_all_threads_on({core})
    return core


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _solve_chunk_task(
    key, indices, tasks, config, batch, solver, settings, version, starts=None, multi_start=None
) -> SolvedChunk:
    """One chunk on a worker: the lifts of ``tasks`` (grid ``indices``), timed by the worker's clock."""
    import jax

    import jaxlift

    if jaxlift.__version__ != version:
        raise JaxliftError(f"worker has jaxlift {jaxlift.__version__}, the driver {version}")
    if not jax.config.jax_enable_x64:
        raise JaxliftError("worker's JAX is not in float64 mode")
    started = time.time()
    options = {"settings": settings, "starts": starts, "multi_start": multi_start}
    results = solve_chunk(tasks, config, batch=batch, solver=solver, **options)
    finished = time.time()
    try:
        worker = distributed.get_worker().address
    except ValueError:
        worker = f"pid {os.getpid()}"
    timing = ChunkTiming(
        key=key,
        indices=tuple(int(i) for i in indices),
        worker=worker,
        submitted=float("nan"),
        started=started,
        finished=finished,
    )
    return SolvedChunk(indices, results, timing)


def cluster_solver(client, config, *, batch: int, solver: str, settings: alm.Settings, multi_start=None):
    """The ``solve_chunks`` of :func:`jaxlift.build.run_build` that submits every chunk to the
    Dask ``client``'s cluster and yields them as they finish; a chunk that fails (its error, or a
    worker killed under it more often than Dask's ``allowed-failures``) raises
    :class:`JaxliftError` and cancels the rest."""

    def solve_chunks(tasks, chunks, starts=None):
        token = uuid.uuid4().hex[:8]
        submitted, remaining = {}, {}
        for indices in chunks:
            key = f"jaxlift-lifts-{indices[0]}-{token}"
            submitted[key] = time.time()
            remaining[key] = client.submit(
                _solve_chunk_task,
                key,
                indices,
                [tasks[i] for i in indices],
                config,
                batch,
                solver,
                settings,
                __version__,
                None if starts is None else [starts.get(int(i)) for i in indices],
                multi_start,
                key=key,
                pure=False,
            )
        try:
            for future in distributed.as_completed(list(remaining.values()), loop=client.loop):
                try:
                    chunk = future.result()
                except Exception as err:  # the task's own error, or KilledWorker, CancelledError
                    raise JaxliftError(
                        f"chunk {future.key} failed on the cluster: {type(err).__name__}: {_first_line(err)}"
                    ) from None
                chunk.timing.received = time.time()
                chunk.timing.submitted = submitted[future.key]
                del remaining[future.key]
                future.release()
                yield chunk
        finally:
            if remaining:
                client.cancel(list(remaining.values()))

    return solve_chunks


def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S):
    """A ``distributed.Client`` of the scheduler at ``scheduler`` (``tcp://HOST:PORT``), or a
    one-line :class:`JaxliftError` when it does not answer within ``timeout_s`` seconds."""
    try:
        return distributed.Client(scheduler, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as err:
        raise JaxliftError(f"cannot reach the Dask scheduler {scheduler!r}: {_first_line(err)}") from None


def local_cluster(workers: int):
    """A ``distributed.LocalCluster`` of ``workers`` worker processes on this machine, one thread
    each (a worker solves one chunk at a time), on loopback, without a dashboard.  Register
    ``WorkerSetup(pin=True)`` on it to give each worker a core of its own
    (:func:`build_database_on_cluster` does)."""
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise JaxliftError(f"--workers must be a positive integer, got {workers!r}")
    return distributed.LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    )


def build_database_on_cluster(
    grid: TaskGrid,
    out: str | Path,
    *,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    batch: int = 8,
    solver: str = "alm",
    settings: alm.Settings = alm.Settings(),
    progress: bool = True,
    cache_dir: str | Path | None = None,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    pin: bool | None = None,
    continuation: bool = True,
    seeds: int | None = None,
    multi_start=None,
) -> BuildReport:
    """Like :func:`jaxlift.build.build_database`, with the chunks solved on a Dask cluster.

    Exactly one of: client (a ``distributed.Client``), scheduler (``tcp://HOST:PORT`` of a running
    scheduler) or workers (start a local cluster of that many worker processes, closed at the
    end).  batch: lifts per chunk = per solver call on a worker.  cache_dir: the workers'
    persistent compilation cache (default: each worker's own, ``$JAXLIFT_CACHE_DIR`` or
    ``~/.cache/jaxlift/jax``).  pin: pin the workers to a core each (:class:`WorkerSetup`; default:
    when they are the local cluster started here).  continuation, seeds: as
    :func:`jaxlift.build.run_build`'s (each wave's chunks are submitted once the wave before it
    is stored); multi_start: as :func:`jaxlift.build.build_database`'s.  The database is
    written by this process only.
    Returns a :class:`~jaxlift.build.BuildReport` whose ``chunks`` say where and when each chunk
    was solved.
    """
    if sum(x is not None for x in (client, scheduler, workers)) != 1:
        raise JaxliftError("give exactly one of a client, a scheduler address or a number of workers")
    if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
        raise JaxliftError(f"batch must be a positive integer, got {batch!r}")
    cluster = None
    own_client = client is None
    if workers is not None:
        cluster = local_cluster(workers)
        client = distributed.Client(cluster, set_as_default=False)
    elif scheduler is not None:
        client = connect(scheduler, connect_timeout_s)
    try:
        client.register_plugin(
            WorkerSetup(
                None if cache_dir is None else str(cache_dir), pin=cluster is not None if pin is None else pin
            )
        )
        if not client.scheduler_info().get("workers"):
            print(
                f"jaxlift: no workers on the scheduler {client.scheduler.address} yet; waiting for some",
                file=sys.stderr,
                flush=True,
            )
        return run_build(
            grid,
            out,
            cluster_solver(
                client,
                grid.config,
                batch=batch,
                solver=solver,
                settings=settings,
                multi_start=multi_start,
            ),
            batch=batch,
            solver=solver,
            settings=settings,
            progress=progress,
            continuation=continuation,
            seeds=seeds,
        )
    finally:
        if own_client:
            client.close()
        if cluster is not None:
            cluster.close()
