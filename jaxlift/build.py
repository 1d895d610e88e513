"""Build a lift database over a grid: solve in chunks, append each finished chunk, resume.

``build_database(grid, out)`` solves the grid's lifts that ``out`` does not hold yet, ``batch``
at a time with the batched solver, and appends each chunk as soon as it is solved
(:func:`jaxlift.database.append_lifts`: crash-safe).  Run again after a crash or a kill, it
finds the stored grid points and solves only the rest.  An existing file built from another
grid, configuration, solver or model is refused: a database is one grid.

:func:`run_build` is the loop every build shares — plan, then for each finished chunk append and
advance the progress bar — with the chunks solved by a ``solve_chunks`` callable: one after
another in this process (:func:`in_process_solver`) or on a Dask cluster
(:mod:`jaxlift.cluster`, which runs :func:`solve_chunk` on the workers).
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import sys
import time
from pathlib import Path

import numpy as np

from jaxlift.database import (
    APPENDABLE_SCHEMAS,
    CHAIN_FIELDS,
    CHAINS,
    SCHEMA_VERSION,
    LiftDB,
    append_lifts,
    temporary_files,
    write_lifts,
)
from jaxlift.errors import JaxliftError
from jaxlift.grid import TaskGrid
from jaxlift.problem import make_params
from jaxlift.runtime import ensure
from jaxlift.solvers import alm


@dataclasses.dataclass
class BuildReport:
    """What a build did: lifts in the grid, already stored, solved now, converged (and
    certified) in the file, and how long it took (s)."""

    path: Path
    n_grid: int
    n_stored_before: int
    n_solved: int
    n_converged: int
    n_lifts: int
    elapsed_s: float
    n_duplicates_dropped: int = 0
    """Lifts that came back for a grid index already written (a chunk solved twice), not stored."""
    chunks: list = dataclasses.field(default_factory=list)
    """A :class:`ChunkTiming` per chunk received, in the order they were written."""

    @property
    def lifts_per_second(self) -> float:
        return self.n_solved / self.elapsed_s if self.elapsed_s > 0 else float("nan")


class _Lock:
    """An exclusive advisory lock on ``<out>.lock``: one writer per database (released by the OS
    when the process dies, SIGKILL included)."""

    def __init__(self, path: Path):
        self.path = path.with_name(path.name + ".lock")

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file = open(self.path, "w")  # noqa: SIM115
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.close()
            raise JaxliftError(f"another build is writing {self.path.with_suffix('')}") from None
        return self

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)
        fcntl.flock(self.file, fcntl.LOCK_UN)
        self.file.close()


def _check_compatible(db: LiftDB, grid: TaskGrid, tasks, solver: str, settings: dict) -> None:
    """Refuse to add ``grid``'s lifts to a file built from anything else."""
    where = f"{db.path} was built"
    hint = "; write to another --out or remove the file"
    if db.grid_fingerprint is None:
        raise JaxliftError(f"{where} without a grid (by `jaxlift solve`?){hint}")
    if db.grid_fingerprint != grid.fingerprint:
        raise JaxliftError(f"{where} from a different grid or problem configuration{hint}")
    if db.solver != solver or json.loads(db.attrs["solver_settings"]) != settings:
        raise JaxliftError(f"{where} with solver {db.solver} and other settings{hint}")
    if len(db):
        i = int(db.grid_index[0])
        if db.task(0) != tasks[i]:
            raise JaxliftError(f"{where}: its lift {i} is not the grid's task {i}{hint}")
        stored, params = db.model(0), make_params(tasks[i])
        for chain in CHAINS:
            for field in CHAIN_FIELDS:
                expected = np.asarray(getattr(getattr(params, chain), field))
                if not np.array_equal(stored[chain][field], expected):
                    raise JaxliftError(f"{where} with another {chain} model ({field} differs){hint}")


def plan_build(
    grid: TaskGrid, out: str | Path, *, solver: str = "alm", settings: alm.Settings = alm.Settings()
):
    """What a build of ``grid`` into ``out`` has left to do: ``(tasks, todo)``, all the grid's
    tasks and the grid indices not stored yet.  Raises :class:`JaxliftError` when ``out`` exists
    and was built from anything else, or lacks lifts but has a schema older than 4 (rows of this
    schema are not appended to it)."""
    out = Path(out)
    tasks = grid.tasks()
    stored, schema = np.zeros(0, dtype=np.int64), SCHEMA_VERSION
    if out.exists():
        db = LiftDB(out)
        _check_compatible(db, grid, tasks, solver, _settings_dict(solver, settings))
        stored, schema = db.grid_index, db.schema_version
    todo = np.setdiff1d(np.arange(len(tasks)), stored)
    if todo.size and schema not in APPENDABLE_SCHEMAS:
        raise JaxliftError(
            f"{out} has schema version {schema}; this jaxlift appends to versions "
            f"{' and '.join(map(str, APPENDABLE_SCHEMAS))} only: build a new database (another --out)"
        )
    return tasks, todo


def _settings_dict(solver: str, settings: alm.Settings) -> dict:
    return dict(settings._asdict()) if solver == "alm" else {}


def _progress(total: int, initial: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(
        total=total,
        initial=initial,
        unit="lift",
        desc="lifts",
        disable=not enabled,
        file=sys.stderr,
        dynamic_ncols=True,
        smoothing=0.3,
    )


@dataclasses.dataclass
class ChunkTiming:
    """When one chunk of lifts went through a build: UNIX times (``time.time()``), seconds.

    key: the chunk's name (its Dask key on a cluster).  indices: its grid indices.  worker: where
    it was solved (``"local"`` in process, else the Dask worker's address).  submitted: handed to
    the solver (in process) or to the scheduler (driver's clock).  started, finished: the solve on
    the worker (the worker's clock).  received: the results back in the driver.  written: the
    append to the database done.
    """

    key: str
    indices: tuple[int, ...]
    worker: str
    submitted: float
    started: float
    finished: float
    received: float = float("nan")
    written: float = float("nan")

    @property
    def solve_s(self) -> float:
        """Seconds the worker spent solving the chunk (solve, evaluation)."""
        return self.finished - self.started

    @property
    def latency_s(self) -> float:
        """Seconds from submission to results in the driver (includes waiting for a free worker)."""
        return self.received - self.submitted


@dataclasses.dataclass
class SolvedChunk:
    """One solved chunk: ``indices`` (n,) grid indices, ``results`` (n :class:`LiftResult`), timing."""

    indices: np.ndarray
    results: list
    timing: ChunkTiming


def chunk_indices(todo: np.ndarray, batch: int) -> list[np.ndarray]:
    """``todo`` (grid indices) cut into chunks of ``batch`` (the last one may be shorter)."""
    return [np.asarray(todo[first : first + batch], dtype=np.int64) for first in range(0, len(todo), batch)]


def solve_chunk(
    tasks,
    config,
    *,
    batch: int,
    solver: str = "alm",
    settings: alm.Settings = alm.Settings(),
    devices=None,
) -> list:
    """Solve ``tasks`` (1 to ``batch`` :class:`~jaxlift.task.LiftTask`) in one batched solver call.

    The batched solver's program does not depend on the chunk's size (it compiles once per
    process and device).  Returns ``len(tasks)`` :class:`~jaxlift.lift.LiftResult`.  This is what a Dask
    worker runs for each chunk (:mod:`jaxlift.cluster`), and what the in-process build runs.
    """
    from jaxlift.lift import solve_tasks

    tasks = list(tasks)
    if not 1 <= len(tasks) <= batch:
        raise JaxliftError(f"a chunk holds 1 to {batch} tasks, got {len(tasks)}")
    return solve_tasks(tasks, config, solver=solver, settings=settings, devices=devices)


def in_process_solver(config, *, batch: int, solver: str, settings: alm.Settings, devices=None):
    """The ``solve_chunks`` of :func:`run_build` that solves the chunks one after another here."""

    def solve_chunks(tasks, chunks):
        for indices in chunks:
            t0 = time.time()
            results = solve_chunk(
                [tasks[i] for i in indices],
                config,
                batch=batch,
                solver=solver,
                settings=settings,
                devices=devices,
            )
            t1 = time.time()
            timing = ChunkTiming(
                key=f"lifts-{indices[0]}",
                indices=tuple(int(i) for i in indices),
                worker="local",
                submitted=t0,
                started=t0,
                finished=t1,
                received=t1,
            )
            yield SolvedChunk(indices, results, timing)

    return solve_chunks


def run_build(
    grid: TaskGrid,
    out: str | Path,
    solve_chunks,
    *,
    batch: int,
    solver: str = "alm",
    settings: alm.Settings = alm.Settings(),
    progress: bool = True,
) -> BuildReport:
    """Plan a build, then for each finished chunk: append it to ``out`` and advance the progress.

    The one loop of every build, in process (:func:`build_database`) or on a Dask cluster
    (:func:`jaxlift.cluster.build_database_on_cluster`); this process is the database's only writer.
    Under the lock file it removes a killed writer's temporary files, checks that ``out`` (if it
    exists) was built from this grid, configuration, solver and model, and cuts the grid indices
    that ``out`` lacks into chunks of ``batch``.  ``solve_chunks(tasks, chunks)`` (``tasks``: all
    the grid's tasks; ``chunks``: a list of (n,) grid-index arrays) yields a :class:`SolvedChunk`
    per chunk, in any order; each is appended as it comes (crash-safe), lifts whose grid index is
    already written are dropped (counted in ``BuildReport.n_duplicates_dropped``), and a lift that
    never came back raises :class:`JaxliftError` at the end (the file keeps what was written; run
    again to finish).  Lifts that do not converge are stored with their status.
    """
    if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
        raise JaxliftError(f"batch must be a positive integer, got {batch!r}")
    out = Path(out)
    settings_dict = _settings_dict(solver, settings)
    t_start = time.perf_counter()
    timings: list[ChunkTiming] = []
    n_solved = n_dropped = 0
    with _Lock(out):
        for stale in temporary_files(out):
            stale.unlink(missing_ok=True)
        tasks, todo = plan_build(grid, out, solver=solver, settings=settings)
        n_before = len(tasks) - len(todo)
        written = set(range(len(tasks))) - {int(i) for i in todo}
        n_converged = int(LiftDB(out).converged.sum()) if out.exists() else 0
        bar = _progress(len(tasks), n_before, progress)
        bar.set_postfix_str(f"converged {n_converged}/{n_before}")
        chunks = iter(solve_chunks(tasks, chunk_indices(todo, batch)))
        try:
            for chunk in chunks:
                keep = []
                for k, i in enumerate(int(i) for i in chunk.indices):
                    if i in written:
                        n_dropped += 1
                        continue
                    if chunk.results[k].task != tasks[i]:
                        raise JaxliftError(f"chunk {chunk.timing.key}: lift {i} came back for another task")
                    written.add(i)
                    keep.append(k)
                if keep:
                    results = [chunk.results[k] for k in keep]
                    indices = np.asarray(chunk.indices, dtype=np.int64)[keep]
                    if out.exists():
                        # `written` holds every stored grid index: no need to read them again
                        append_lifts(out, results, indices, check_duplicates=False)
                    else:
                        write_lifts(
                            out, results, grid=grid, grid_index=indices, solver_settings=settings_dict
                        )
                    n_solved += len(results)
                    n_converged += sum(r.converged for r in results)
                    bar.update(len(results))
                    bar.set_postfix_str(f"converged {n_converged}/{n_before + n_solved}")
                chunk.timing.written = time.time()
                timings.append(chunk.timing)
        finally:
            close = getattr(chunks, "close", None)
            if close is not None:
                close()
            bar.close()
        missing = sorted(set(range(len(tasks))) - written)
        if missing:
            raise JaxliftError(
                f"{len(missing)} lifts never came back ({missing[:8]}{' ...' if len(missing) > 8 else ''}); "
                f"{out} holds the rest: run the build again to finish"
            )
    return BuildReport(
        path=out,
        n_grid=len(tasks),
        n_stored_before=n_before,
        n_solved=n_solved,
        n_converged=n_converged,
        n_lifts=len(LiftDB(out)) if out.exists() else 0,
        elapsed_s=time.perf_counter() - t_start,
        n_duplicates_dropped=n_dropped,
        chunks=timings,
    )


def build_database(
    grid: TaskGrid,
    out: str | Path,
    *,
    batch: int = 8,
    devices=None,
    solver: str = "alm",
    settings: alm.Settings = alm.Settings(),
    progress: bool = True,
) -> BuildReport:
    """Solve every lift of ``grid`` that ``out`` does not hold, here, and append them to ``out``.

    batch: lifts per solver call (the last one may hold fewer; the solver compiles once whatever
    the size).  devices: JAX devices to share each batch's lifts among (default: all).  solver:
    ``"alm"`` (batched) or ``"ipopt"`` (one by one).  Lifts that do not converge are stored with
    their status.  Returns a :class:`BuildReport`.  On a Dask
    cluster: :func:`jaxlift.cluster.build_database_on_cluster`.
    """
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    return run_build(
        grid,
        out,
        in_process_solver(grid.config, batch=batch, solver=solver, settings=settings, devices=devices),
        batch=batch,
        solver=solver,
        settings=settings,
        progress=progress,
    )
