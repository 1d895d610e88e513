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
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from jaxlift.continuation import COLD, Plan, build_plan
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

if TYPE_CHECKING:
    from jaxlift.lift import LiftResult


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
    n_warm: int = 0
    """Lifts solved now that started from a solved neighbour (a continuation build)."""
    n_fallback: int = 0
    """Of those, lifts whose warm start kept less than its parent (:func:`solve_chunk`) and that
    a cold solve did better."""
    iterations: int = 0
    """Solver iterations of the lifts solved now, in all (a warm attempt solved again cold included)."""
    plan: Plan | None = None
    """The waves a continuation build followed (:func:`jaxlift.continuation.build_plan`); None
    for a cold one."""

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
    starts=None,
    multi_start=None,
) -> list:
    """Solve ``tasks`` (1 to ``batch`` :class:`~jaxlift.task.LiftTask`) in one batched solver call.

    The batched solver's program does not depend on the chunk's size (it compiles once per
    process and device).  starts: per task, the solved lift to warm-start it from, or None for
    the initial guess (default: every task from the guess); a warm start that keeps less than
    its start promised (a lower :func:`~jaxlift.lift.rank`: not converged, or not certified where
    its start was) is solved again cold under ``multi_start`` and the better lift kept
    (:func:`~jaxlift.lift.solve_again_cold`; ``LiftResult.start`` ``"... after warm"`` where the
    cold one won, its iterations both solves').  IPOPT starts from the lift's x.
    multi_start: the cold solves' starts (:class:`jaxlift.lift.MultiStart`; default None:
    :func:`jaxlift.lift.default_multi_start` of ``config``; :data:`~jaxlift.lift.SINGLE_START`
    one start).
    Returns ``len(tasks)`` :class:`~jaxlift.lift.LiftResult`.  This is what a Dask worker runs for
    each chunk (:mod:`jaxlift.cluster`), and what the in-process build runs.
    """
    from jaxlift.lift import rank, solve_again_cold, solve_from_lifts, solve_tasks

    tasks = list(tasks)
    if not 1 <= len(tasks) <= batch:
        raise JaxliftError(f"a chunk holds 1 to {batch} tasks, got {len(tasks)}")
    if starts is None or all(start is None for start in starts):
        return solve_tasks(
            tasks, config, solver=solver, settings=settings, devices=devices, multi_start=multi_start
        )
    options = {"solver": solver, "settings": settings, "devices": devices, "multi_start": multi_start}
    results = solve_from_lifts(tasks, config, list(starts), **options)
    promised = [None if start is None else rank(start) for start in starts]
    return solve_again_cold(tasks, config, results, promised, **options)


def in_process_solver(
    config, *, batch: int, solver: str, settings: alm.Settings, devices=None, multi_start=None
):
    """The ``solve_chunks`` of :func:`run_build` that solves the chunks one after another here
    (:func:`solve_chunk`'s arguments)."""

    def solve_chunks(tasks, chunks, starts=None):
        for indices in chunks:
            t0 = time.time()
            results = solve_chunk(
                [tasks[i] for i in indices],
                config,
                batch=batch,
                solver=solver,
                settings=settings,
                devices=devices,
                starts=None if starts is None else [starts.get(int(i)) for i in indices],
                multi_start=multi_start,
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
    continuation: bool = False,
    seeds: int | None = None,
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

    continuation: solve the grid in waves (:mod:`jaxlift.continuation`, at most ``seeds`` seeds
    solved cold, default :func:`jaxlift.continuation.seed_budget`): each wave once the one before
    it is stored, each lift of it warm-started from its parent's stored lift
    (``solve_chunks(tasks, chunks, starts)``, ``starts``: grid index → that lift; none where the
    parent did not converge); else every lift from the initial guess, the chunks in grid order.
    """
    if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
        raise JaxliftError(f"batch must be a positive integer, got {batch!r}")
    if seeds is not None and (not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1):
        raise JaxliftError(f"seeds must be a positive integer, got {seeds!r}")
    out = Path(out)
    settings_dict = _settings_dict(solver, settings)
    t_start = time.perf_counter()
    timings: list[ChunkTiming] = []
    n_solved = n_dropped = n_warm = n_fallback = iterations = 0
    with _Lock(out):
        for stale in temporary_files(out):
            stale.unlink(missing_ok=True)
        tasks, todo = plan_build(grid, out, solver=solver, settings=settings)
        n_before = len(tasks) - len(todo)
        written = set(range(len(tasks))) - {int(i) for i in todo}
        n_converged = int(LiftDB(out).converged.sum()) if out.exists() else 0
        bar = _progress(len(tasks), n_before, progress)
        bar.set_postfix_str(f"converged {n_converged}/{n_before}")
        waves = build_plan(grid.shape, batch, seeds) if continuation else None
        chunks = iter(_solved_chunks(out, tasks, todo, solve_chunks, batch, waves))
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
                    n_warm += sum(r.warm_started for r in results)
                    n_fallback += sum(r.start.endswith(" after warm") for r in results)
                    iterations += sum(int(r.iterations) for r in results)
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
        n_warm=n_warm,
        n_fallback=n_fallback,
        iterations=iterations,
        plan=waves,
    )


def _solved_chunks(out: Path, tasks, todo, solve_chunks, batch: int, waves: Plan | None):
    """The :class:`SolvedChunk` of a build: ``solve_chunks`` over ``todo`` in chunks, or wave
    by wave (``waves``), each wave's starts read from ``out`` once the waves before it are
    written (the caller appends every chunk before it asks for the next)."""
    if waves is None:
        yield from solve_chunks(tasks, chunk_indices(todo, batch))
        return
    for wave in waves.waves(todo):
        starts = _parent_lifts(out, waves, wave)
        if starts:
            yield from solve_chunks(tasks, chunk_indices(wave, batch), starts)
        else:
            yield from solve_chunks(tasks, chunk_indices(wave, batch))


def _parent_lifts(out: Path, waves: Plan, wave: np.ndarray) -> dict:
    """Grid index → its parent's stored lift, for the lifts of ``wave`` whose parent ``out``
    holds, converged (certified or not)."""
    parents = {int(i): int(waves.parent[i]) for i in wave if waves.parent[i] != COLD}
    if not parents or not out.exists():
        return {}
    db = LiftDB(out)
    row_of = {int(g): r for r, g in enumerate(db.grid_index)}
    starts = {}
    for i, p in parents.items():
        row = row_of.get(p)
        if row is not None and db.solver_converged[row]:
            starts[i] = db.lift(row)
    return starts


def build_database(
    grid: TaskGrid,
    out: str | Path,
    *,
    batch: int = 8,
    devices=None,
    solver: str = "alm",
    settings: alm.Settings = alm.Settings(),
    progress: bool = True,
    continuation: bool = True,
    seeds: int | None = None,
    multi_start=None,
) -> BuildReport:
    """Solve every lift of ``grid`` that ``out`` does not hold, here, and append them to ``out``.

    batch: lifts per solver call (the last one may hold fewer; the solver compiles once whatever
    the size).  devices: JAX devices to share each batch's lifts among (default: all).  solver:
    ``"alm"`` (batched) or ``"ipopt"`` (one by one).  Lifts that do not converge are stored with
    their status.  continuation, seeds: solve in waves from solved neighbours (default; False:
    every lift cold, from the initial guess — :func:`run_build`).  multi_start: the cold
    solves' starts (:func:`solve_chunk`).  Returns a
    :class:`BuildReport`.  On a Dask cluster: :func:`jaxlift.cluster.build_database_on_cluster`.
    """
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    return run_build(
        grid,
        out,
        in_process_solver(
            grid.config,
            batch=batch,
            solver=solver,
            settings=settings,
            devices=devices,
            multi_start=multi_start,
        ),
        batch=batch,
        solver=solver,
        settings=settings,
        progress=progress,
        continuation=continuation,
        seeds=seeds,
    )


@dataclasses.dataclass
class PolishReport:
    """What a polish did (:func:`polish_database`).

    n_lifts: lifts in the database.  n_solves: warm solves run (one per lift and stored grid
    neighbour in the first pass, fewer after).  passes (p,): the warm solves of each pass;
    pass_seconds (p,): the seconds each pass took, its solves and its rewrite of the file.
    n_improved: lifts replaced by a lower optimum or a better status.  improvements
    (n_improved,): each replaced lift's relative objective decrease, 1 − new / old (NaN where the
    old one had not converged).  iterations: solver iterations in all.  elapsed_s: seconds.
    """

    path: Path
    n_lifts: int
    n_solves: int
    n_improved: int
    improvements: np.ndarray
    iterations: int
    elapsed_s: float
    passes: tuple[int, ...] = ()
    pass_seconds: tuple[float, ...] = ()


POLISH_GAIN = 1e-3
"""A lift that a polish pass lowers by more than this fraction of its objective (or gives a better
status) is tried at its grid neighbours in the next pass (:func:`polish_database`)."""


def grid_neighbours(shape: tuple[int, ...], index: int) -> list[int]:
    """The grid indices one step from ``index`` along each axis of a grid of ``shape``."""
    coords = np.unravel_index(int(index), shape)
    out = []
    for axis, n in enumerate(shape):
        for step in (-1, 1):
            c = list(coords)
            c[axis] += step
            if 0 <= c[axis] < n:
                out.append(int(np.ravel_multi_index(c, shape)))
    return out


def polish_database(
    grid: TaskGrid,
    out: str | Path,
    *,
    batch: int = 8,
    devices=None,
    settings: alm.Settings = alm.Settings(),
    progress: bool = True,
    passes: int | None = None,
    after_pass: Callable[[list[LiftResult]], None] | None = None,
) -> PolishReport:
    """Re-solve the lifts of the database ``out`` (built from ``grid`` by the batched solver)
    from their stored, converged grid neighbours' solutions, and keep the lowest converged
    objective: a multi-start that carries a better local optimum found at one grid point to the
    rest of the grid, pass by pass.  The first pass re-solves every lift from each neighbour; each
    further pass re-solves only the neighbours of the lifts that the pass before replaced by a
    better status or lowered by more than :data:`POLISH_GAIN`, from those lifts' new solutions;
    the polish stops after a pass that carried nothing on, or after ``passes`` passes (default:
    the grid's diameter, Σ (n − 1) over its axes — enough for an optimum to reach every point).
    Every pass starts from the lifts as the pass before left them, so its solves do not depend on
    their order or the batch.  A lift is replaced by one of a better status (certified over
    uncertified over not converged), or of the same converged status and a lower objective.  The
    file is rewritten atomically (:func:`jaxlift.database.write_lifts`) after each pass that
    replaced a lift, under the build's lock: an interrupted polish keeps the passes it finished.
    after_pass: called after each pass with the lifts as it left them (in the database's row
    order) — what a polish of fewer passes would have stored.  Returns a :class:`PolishReport`."""
    from jaxlift.lift import better, solve_from_lifts

    if passes is not None and (not isinstance(passes, int) or isinstance(passes, bool) or passes < 1):
        raise JaxliftError(f"passes must be a positive integer, got {passes!r}")
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    out = Path(out)
    t0 = time.perf_counter()
    max_passes = max(1, sum(n - 1 for n in grid.shape)) if passes is None else passes
    with _Lock(out):
        tasks, _ = plan_build(grid, out, solver="alm", settings=settings)
        if not out.exists():
            raise JaxliftError(f"database {out} does not exist: build it first")
        db = LiftDB(out)
        row_of = {int(g): r for r, g in enumerate(db.grid_index)}
        neighbours = [
            [row_of[nb] for nb in grid_neighbours(grid.shape, int(g)) if nb in row_of] for g in db.grid_index
        ]
        lifts = [db.lift(r) for r in range(len(db))]
        best = list(lifts)
        carried = set(range(len(db)))  # the lifts tried at their neighbours in the next pass
        solves: list[int] = []
        seconds: list[float] = []
        bar = _progress(0, 0, progress)
        iterations = 0
        try:
            while carried and len(solves) < max_passes:
                pass_t0 = time.perf_counter()
                start = list(best)
                pairs = [
                    (row, nb)
                    for row in range(len(db))
                    for nb in neighbours[row]
                    if nb in carried and start[nb].solver_converged
                ]
                bar.total += len(pairs)
                bar.refresh()
                for first in range(0, len(pairs), batch):
                    chunk = pairs[first : first + batch]
                    chunk_tasks = [tasks[int(db.grid_index[row])] for row, _ in chunk]
                    froms = [start[nb] for _, nb in chunk]
                    options = {"settings": settings, "devices": devices}
                    results = solve_from_lifts(chunk_tasks, db.config, froms, **options)
                    for (row, _), result in zip(chunk, results, strict=True):
                        iterations += int(result.iterations)
                        if better(result, best[row]):
                            best[row] = result
                    bar.update(len(chunk))
                solves.append(len(pairs))
                carried = {row for row in range(len(db)) if _carried_on(best[row], start[row])}
                if any(best[row] is not start[row] for row in range(len(db))):
                    write_lifts(
                        out,
                        best,
                        grid=grid,
                        grid_index=db.grid_index,
                        solver_settings=json.loads(db.attrs["solver_settings"]),
                    )
                seconds.append(time.perf_counter() - pass_t0)
                if after_pass is not None:
                    after_pass(list(best))
        finally:
            bar.close()
        improved = [row for row in range(len(db)) if best[row] is not lifts[row]]
        gains = np.array(
            [
                1 - best[r].objective / lifts[r].objective if lifts[r].solver_converged else np.nan
                for r in improved
            ]
        )
    return PolishReport(
        path=out,
        n_lifts=len(lifts),
        n_solves=sum(solves),
        n_improved=len(improved),
        improvements=gains,
        iterations=iterations,
        elapsed_s=time.perf_counter() - t0,
        passes=tuple(solves),
        pass_seconds=tuple(seconds),
    )


def _carried_on(new, old) -> bool:
    """Whether a polish pass's replacement ``new`` of lift ``old`` is tried at its neighbours in
    the next pass: a better status, or an objective lower by more than :data:`POLISH_GAIN`."""
    from jaxlift.lift import rank

    if new is old:
        return False
    return rank(new) != rank(old) or new.objective < (1.0 - POLISH_GAIN) * old.objective
