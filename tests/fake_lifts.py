"""Lift results with the right shapes and made-up numbers, for storage tests that need no solve."""

import functools

import numpy as np

from jaxlift.lift import LiftResult
from jaxlift.problem import LiftProblem, ProblemConfig

CONFIG = ProblemConfig(n_ctrl=6, n_time=5)
SHAPES = {"human": 13, "robot": 10, "box": 6}


def fake_result(task, seed: int, config: ProblemConfig = CONFIG) -> LiftResult:
    """A :class:`LiftResult` for ``task`` whose arrays are a deterministic function of ``seed``
    (``x`` as many as ``config``'s problem has: a database stores its control points)."""
    rng = np.random.default_rng(seed)
    n_variables = _n_variables(config)
    nt = config.n_time
    arrays = {"time": np.linspace(0.0, task.duration, nt)}
    for part, n in SHAPES.items():
        for suffix in ("q", "qd", "qdd"):
            arrays[f"{part}_{suffix}"] = rng.normal(size=(nt, n))
    arrays |= {
        "human_tau": rng.normal(size=(nt, 13)),
        "robot_tau": rng.normal(size=(nt, 10)),
        "box_residual": rng.normal(size=(nt, 6)),
        "human_wrench": rng.normal(size=(nt, 6)),
        "robot_wrench": rng.normal(size=(nt, 6)),
        "hand_error": rng.normal(size=(nt, 3)),
        "flange_error": rng.normal(size=(nt, 3)),
    }
    return LiftResult(
        task=task,
        config=config,
        solver="alm",
        status="converged" if seed % 5 else "iteration_limit",
        objective=float(rng.uniform()),
        objective_physical=float(rng.uniform()),
        max_violation=float(rng.uniform()),
        iterations=int(rng.integers(1, 500)),
        solve_time_s=float(rng.uniform()),
        compile_time_s=0.0,
        x=rng.normal(size=n_variables),
        **arrays,
    )


@functools.cache
def _n_variables(config: ProblemConfig) -> int:
    return LiftProblem(config).n_variables


# --------------------------------------------------------------------------------------------
# Large synthetic databases (benchmarks, the storage's scale tests)
# --------------------------------------------------------------------------------------------

RANGES = {
    "box_mass": (5.0, 15.0),
    "duration": (0.8, 1.6),
    "human_height": (1.55, 1.90),
    "human_mass": (55.0, 95.0),
}
VECTOR_RANGES = {
    "box_start": ((0.45, -0.3, 0.15), (0.55, -0.15, 0.3)),
    "box_goal": ((0.4, -0.3, 0.55), (0.5, -0.15, 0.85)),
}


def random_task_columns(rng, n: int) -> dict[str, np.ndarray]:
    """Task parameters of ``n`` made-up lifts, uniform over a box of masses, start and goal
    positions, durations and human sizes (dataset path → (n, ...) array)."""
    columns = {f"task/{k}": rng.uniform(*r, size=n) for k, r in RANGES.items()}
    for k, (lo, hi) in VECTOR_RANGES.items():
        columns[f"task/{k}"] = rng.uniform(lo, hi, size=(n, 3))
    return columns


def synthetic_rows(n: int, rng, first: int = 0):
    """Rows of ``n`` made-up lifts with grid indices ``first``, ``first + 1``, ...: one lift's
    arrays (in :data:`CONFIG`'s shapes) repeated, as read-only views, and random task parameters
    (:func:`random_task_columns`); and the database attributes for them."""
    one, attrs = _one_lift()
    rows = {k: np.broadcast_to(v, (n, *v.shape[1:])) for k, v in one.items()}
    rows["grid_index"] = np.arange(first, first + n, dtype=np.int64)
    rows |= random_task_columns(rng, n)
    return rows, dict(attrs)


@functools.cache
def _one_lift():
    """The rows of one made-up lift and the database attributes for it (made once: its model
    rows take JAX a few seconds the first time)."""
    from jaxlift.database import _metadata, lift_rows
    from jaxlift.task import paper_task

    result = fake_result(paper_task(), seed=1)
    return lift_rows([result]), _metadata([result], config=result.config, solver="alm", settings={})


def synthetic_database(path, n: int, seed: int = 0):
    """Write a database of ``n`` made-up lifts (:func:`synthetic_rows`, grid indices 0 to n - 1)
    at ``path``, as :func:`jaxlift.database.write_rows` lays it out, but fast: each full segment
    after the first is a copy of the first with its own grid indices and task parameters."""
    import os
    import shutil
    from pathlib import Path

    import h5py

    from jaxlift import database

    rng = np.random.default_rng(seed)
    path = Path(path)
    if n <= database.SEGMENT_ROWS:
        return database.write_rows(path, *synthetic_rows(n, rng))
    directory = database.segment_directory(path)
    table, template = [], None
    for first in range(0, n, database.SEGMENT_ROWS):
        count = min(database.SEGMENT_ROWS, n - first)
        rows, attrs = synthetic_rows(count, rng, first)
        if template is None or count < database.SEGMENT_ROWS:
            table += database._write_segments(directory, [rows], database._layout(rows))
            template = directory / table[-1][0]
            continue
        name = database._next_segment_name(directory)
        shutil.copyfile(template, directory / f".{name}.tmp")
        with h5py.File(directory / f".{name}.tmp", "a") as f:
            for key in ("grid_index", *(k for k in rows if k.startswith("task/") and k != "task/human_sex")):
                f[key][...] = rows[key]
        os.replace(directory / f".{name}.tmp", directory / name)
        table.append((name, count))
    attrs["schema_version"] = database.SCHEMA_VERSION
    database._commit(path, attrs, table, database._layout(rows), directory)
    return path
