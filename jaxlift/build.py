"""Build a lift database over a grid: solve in batches, append each finished batch, resume.

``build_database(grid, out)`` solves the grid's lifts that ``out`` does not hold yet, ``batch``
at a time with the batched solver, and appends each batch as soon as it is solved
(:func:`jaxlift.database.append_lifts`: crash-safe).  Run again after a crash or a kill, it
finds the stored grid points and solves only the rest.  An existing file built from another
grid, configuration, solver or model is refused: a database is one grid.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import sys
import time
from pathlib import Path

import numpy as np

from jaxlift.database import CHAIN_FIELDS, CHAINS, LiftDB, append_lifts, temporary_files, write_lifts
from jaxlift.errors import JaxliftError
from jaxlift.grid import TaskGrid
from jaxlift.problem import make_params
from jaxlift.solvers import alm


@dataclasses.dataclass
class BuildReport:
    """What a build did: lifts in the grid, already stored, solved now, converged in the file."""

    path: Path
    n_grid: int
    n_stored_before: int
    n_solved: int
    n_converged: int
    n_lifts: int
    elapsed_s: float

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
    and was built from anything else."""
    out = Path(out)
    tasks = grid.tasks()
    stored = np.zeros(0, dtype=np.int64)
    if out.exists():
        db = LiftDB(out)
        _check_compatible(db, grid, tasks, solver, _settings_dict(solver, settings))
        stored = db.grid_index
    return tasks, np.setdiff1d(np.arange(len(tasks)), stored)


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
    """Solve every lift of ``grid`` that ``out`` does not hold and append them to ``out``.

    batch: lifts per solver call (the last batch is padded with copies of its last task, so that
    every call has the same shape and compiles once).  devices: JAX devices to shard each batch
    over (default: all).  solver: ``"alm"`` (batched) or ``"ipopt"`` (one by one).  Lifts that do
    not converge are stored with their status.  Returns a :class:`BuildReport`.
    """
    from jaxlift.lift import solve_tasks

    if not isinstance(batch, int) or batch < 1:
        raise JaxliftError(f"batch must be a positive integer, got {batch!r}")
    out = Path(out)
    settings_dict = _settings_dict(solver, settings)
    t_start = time.perf_counter()
    with _Lock(out):
        for stale in temporary_files(out):
            stale.unlink(missing_ok=True)
        tasks, todo = plan_build(grid, out, solver=solver, settings=settings)
        n_converged = int(LiftDB(out).converged.sum()) if out.exists() else 0
        bar = _progress(len(tasks), len(tasks) - len(todo), progress)
        bar.set_postfix_str(f"converged {n_converged}/{len(tasks) - len(todo)}")
        n_solved = 0
        try:
            for first in range(0, len(todo), batch):
                indices = todo[first : first + batch]
                chunk = [tasks[i] for i in indices]
                padded = chunk + [chunk[-1]] * (batch - len(chunk)) if solver == "alm" else chunk
                results = solve_tasks(padded, grid.config, solver=solver, settings=settings, devices=devices)
                results = results[: len(chunk)]
                if out.exists():
                    append_lifts(out, results, indices)
                else:
                    write_lifts(out, results, grid=grid, grid_index=indices, solver_settings=settings_dict)
                n_solved += len(results)
                n_converged += sum(r.converged for r in results)
                bar.update(len(results))
                bar.set_postfix_str(f"converged {n_converged}/{len(tasks) - len(todo) + n_solved}")
        finally:
            bar.close()
    return BuildReport(
        path=out,
        n_grid=len(tasks),
        n_stored_before=len(tasks) - len(todo),
        n_solved=n_solved,
        n_converged=n_converged,
        n_lifts=len(LiftDB(out)) if out.exists() else 0,
        elapsed_s=time.perf_counter() - t_start,
    )
