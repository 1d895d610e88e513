"""Predicted lifts: a new task's lift interpolated from the lifts a database stores around it.

:func:`predict` fits, for each task, an affine function of the task parameters to its ``k``
nearest converged stored lifts (weighted least squares in the database's standardised
parameters, :meth:`~jaxlift.database.LiftDB.neighbours`; weights ``1 / (r² + 10⁻⁶)`` for a
neighbour at standardised distance r, so a task that is stored returns that lift) — the
variables x, the multipliers and the objective alike — and evaluates the fit at the task.  An
affine fit through the neighbours of a task inside the grid's span is the first-order
prediction ``x*(θ₀) + dx*/dθ (θ − θ₀)`` with the derivative taken from the neighbours instead of
the KKT system: no solve, a few milliseconds.  Its error estimate is the fit's misfit at the
neighbours (where x* is affine in θ between them, 0) and, when asked, the predicted x's
constraint violation and objective for the task itself.

The prediction is a starting point (:func:`jaxlift.lift.warm_start` takes it as it takes a
stored lift): the solve from it is the lift.  Neighbours in different local optima (other
active sets) make a poor fit, and the misfit says so.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from jaxlift.errors import JaxliftError
from jaxlift.problem import ProblemConfig
from jaxlift.task import LiftTask

WEIGHT_FLOOR = 1e-6  # r² added to each neighbour's squared distance before 1 / r²


@dataclasses.dataclass
class PredictedLift:
    """A lift interpolated from stored neighbours (:func:`predict`).

    task, config: the new task and the database's problem configuration.  x (n,): the predicted
    variables, clipped to the task's bounds (scaled, as a stored lift's ``x``).
    eq_multipliers (m_eq,), ineq_multipliers (m_in + 2n,) (≥ 0), penalty: the multipliers and
    the smallest penalty ρ of the neighbours (None / NaN where a neighbour has none: an IPOPT
    build).  objective: the fit's scaled objective.  neighbours (k,): the database rows used;
    distances (k,): their standardised distances to the task.  inside: the task lies within the
    neighbours' range in every parameter that varies among them and shares the others.
    misfit: the error estimate, max |x_fit − x| over the neighbours (scaled variables);
    objective_misfit: the same of the objective.  max_violation, objective_at_x: the predicted
    x's largest constraint violation (scaled) and objective for the task (``evaluate=True``;
    NaN otherwise).  solver: ``"prediction"``.
    """

    task: LiftTask
    config: ProblemConfig
    x: np.ndarray
    eq_multipliers: np.ndarray | None
    ineq_multipliers: np.ndarray | None
    penalty: float
    objective: float
    neighbours: np.ndarray
    distances: np.ndarray
    inside: bool
    misfit: float
    objective_misfit: float
    max_violation: float = float("nan")
    objective_at_x: float = float("nan")
    solver: str = "prediction"


def default_neighbours(dimensions: int) -> int:
    """How many neighbours :func:`predict` fits by default to a database whose lifts vary in
    ``dimensions`` parameters: 2d + 1 (an affine fit has d + 1 coefficients; the others make the
    misfit an estimate)."""
    return 2 * max(dimensions, 1) + 1


@functools.lru_cache(maxsize=64)
def _bounds(config: ProblemConfig, chains: LiftTask) -> tuple[np.ndarray, np.ndarray]:
    """The variable bounds of tasks whose chains are ``chains``' (:func:`_chains`: joint limits do
    not depend on the box)."""
    from jaxlift.problem import make_params, problem_for

    return problem_for(config).bounds(make_params(chains))


CHAIN_FIELDS = (
    "human_height",
    "human_mass",
    "human_sex",
    "human_position",
    "robot_position",
    "robot_base_height",
)


def _chains(task: LiftTask) -> LiftTask:
    """The paper's task with ``task``'s chain fields: a key for :func:`_bounds`."""
    from jaxlift.task import paper_task

    return paper_task().replace(**{f: getattr(task, f) for f in CHAIN_FIELDS})


def _fit(offsets: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(value at 0, misfit)``: the weighted affine least-squares fit of ``values`` (k, m) at
    points ``offsets`` (k, d) from the task, evaluated at the task, and max |fit − value| per
    column (m,)."""
    design = np.concatenate([np.ones((len(offsets), 1)), offsets], axis=1)
    weights = np.sqrt(1.0 / (np.sum(offsets**2, axis=1) + WEIGHT_FLOOR))
    coefficients = np.linalg.lstsq(design * weights[:, None], values * weights[:, None], rcond=1e-10)[0]
    return coefficients[0], np.max(np.abs(design @ coefficients - values), axis=0)


def predict(db, tasks, *, k: int | None = None, evaluate: bool = False):
    """:class:`PredictedLift` of ``tasks`` (a :class:`LiftTask` or a list) from the database
    ``db`` (a :class:`~jaxlift.database.LiftDB`): each from its ``k`` nearest converged lifts
    (default :func:`default_neighbours` of the parameters that vary in ``db``).  evaluate: also
    the predicted x's violation and objective for the task (a jitted evaluation of the problem,
    compiled once per configuration)."""
    single = isinstance(tasks, LiftTask)
    tasks = [tasks] if single else list(tasks)
    if not tasks:
        return []
    dimensions = np.shape(db.neighbours(tasks[:1], 1)[1])[-1]
    k = default_neighbours(dimensions) if k is None else int(k)
    if k < 1:
        raise JaxliftError(f"k must be at least 1, got {k}")
    indices, offsets, outside = db.neighbours(tasks, k)
    stored = db.solutions(indices.ravel())
    stored = {key: value.reshape(*indices.shape, *value.shape[1:]) for key, value in stored.items()}
    objectives = db.statistics["objective"][indices]
    out = []
    for j, (task, rows, offset, away) in enumerate(zip(tasks, indices, offsets, outside, strict=True)):
        penalty = stored["penalty"][j]
        with_duals = "eq_multipliers" in stored and bool(np.all(np.isfinite(penalty)))
        columns = [stored["x"][j], objectives[j][:, None]]
        if with_duals:
            columns += [stored["eq_multipliers"][j], stored["ineq_multipliers"][j]]
        widths = np.cumsum([c.shape[1] for c in columns])[:-1]
        value, misfit = _fit(offset, np.concatenate(columns, axis=1))
        parts, misfits = np.split(value, widths), np.split(misfit, widths)
        lo, hi = _bounds(db.config, _chains(task))
        span_lo, span_hi = offset.min(axis=0), offset.max(axis=0)
        out.append(
            PredictedLift(
                task=task,
                config=db.config,
                x=np.clip(parts[0], lo, hi),
                eq_multipliers=parts[2] if with_duals else None,
                ineq_multipliers=np.maximum(parts[3], 0.0) if with_duals else None,
                penalty=float(penalty.min()) if with_duals else float("nan"),
                objective=float(parts[1][0]),
                neighbours=np.asarray(rows),
                distances=np.sqrt(np.sum(offset**2, axis=1) + away**2),
                inside=bool(away == 0 and np.all(span_lo <= 1e-12) and np.all(span_hi >= -1e-12)),
                misfit=float(misfits[0].max()),
                objective_misfit=float(misfits[1][0]),
            )
        )
    if evaluate:
        _evaluate(out)
    return out[0] if single else out


def _evaluate(predictions: list[PredictedLift]) -> None:
    """Fill in each prediction's ``max_violation`` and ``objective_at_x`` (one configuration)."""
    from jaxlift.lift import evaluate_lifts

    for p, (violation, objective) in zip(predictions, evaluate_lifts(predictions), strict=True):
        p.max_violation, p.objective_at_x = violation, objective


STARTS = ("prediction", "nearest")


@dataclasses.dataclass
class DatabaseStarts:
    """Where :func:`solve_from_starts` starts each of ``tasks`` (n) from a database.

    rows, distances (n, k): the k nearest converged stored lifts
    (:meth:`~jaxlift.database.LiftDB.nearest`; standardised units).  stored (n): each task's
    nearest stored lift, the promise its solve keeps.  lifts: start name (``"prediction"``,
    ``"nearest"``, ``"nearest 2"``, ...) → each task's starting lift (a :class:`PredictedLift` or
    a stored :class:`~jaxlift.lift.LiftResult`), in the order they are solved."""

    tasks: list
    rows: np.ndarray
    distances: np.ndarray
    stored: list
    lifts: dict


def database_starts(db, tasks, *, starts: tuple[str, ...] = STARTS, nearest: int = 1) -> DatabaseStarts:
    """The starts of :func:`solve_from_database` (a :class:`DatabaseStarts`): each task's
    :func:`predict`\\ ion and/or its ``nearest`` nearest converged stored lifts (``starts``),
    the database queried once."""
    tasks = [tasks] if isinstance(tasks, LiftTask) else list(tasks)
    unknown = set(starts) - set(STARTS)
    if not starts or unknown:
        raise JaxliftError(f"starts must be some of {STARTS}, got {tuple(starts)}")
    if isinstance(nearest, bool) or int(nearest) != nearest or nearest < 1:
        raise JaxliftError(f"nearest must be a positive integer, got {nearest!r}")
    rows, distances = db.nearest(tasks, k=int(nearest) if "nearest" in starts else 1)
    stored = [db.lift(int(i)) for i in rows[:, 0]]
    lifts = {}
    for start in dict.fromkeys(starts):
        if start == "prediction":
            lifts["prediction"] = predict(db, tasks)
        else:
            lifts["nearest"] = stored
            for j in range(1, rows.shape[1]):
                lifts[f"nearest {j + 1}"] = [db.lift(int(i)) for i in rows[:, j]]
    return DatabaseStarts(tasks, rows, distances, stored, lifts)


def solve_from_starts(db, starts: DatabaseStarts, **solve_options) -> list:
    """Solve ``starts.tasks`` in ``db``'s configuration from each of their ``starts``
    (:func:`database_starts`), all in one batched call.  Per task the lift kept is the
    :func:`jaxlift.lift.better` one (certified over uncertified over failed, then the lower
    objective; the first of equals); where it ranks below the nearest stored lift (not converged,
    or uncertified from certified lifts) the task is solved again cold, under the multi-start, and
    the better kept (:func:`jaxlift.lift.solve_again_cold`).  Its ``start`` names where it came
    from (``"prediction"``, ``"nearest"``, ``"nearest 2"``, ... or ``"guess after warm"``,
    ``"perturbed guess 1 after warm"``) and its ``iterations`` and times count every solve's.
    solve_options: :func:`jaxlift.lift.solve_tasks`'s (``solver``, ``settings``, ``devices``)."""
    from jaxlift.lift import better_of, rank, solve_again_cold, solve_from_lifts

    tasks, names = starts.tasks, list(starts.lifts)
    all_tasks = [task for _ in names for task in tasks]
    froms = [lift for name in names for lift in starts.lifts[name]]
    results = solve_from_lifts(all_tasks, db.config, froms, **solve_options)
    out = []
    for i in range(len(tasks)):
        tried = [results[k * len(tasks) + i] for k in range(len(names))]
        for name, result in zip(names, tried, strict=True):
            if result.start == "warm":
                result.start = name
        out.append(functools.reduce(better_of, tried))
    # every start came from converged stored lifts: a lift of a lower rank than the nearest one's
    return solve_again_cold(tasks, db.config, out, [rank(lift) for lift in starts.stored], **solve_options)


def solve_from_database(db, tasks, *, starts: tuple[str, ...] = STARTS, nearest: int = 1, **solve_options):
    """Solve ``tasks`` (one or a list) in ``db``'s configuration, each warm-started from its
    :func:`predict`\\ ion and/or its ``nearest`` nearest converged stored lifts (``starts``):
    :func:`solve_from_starts` from :func:`database_starts`.  Returns a lift per task (one lift
    for one task)."""
    out = solve_from_starts(db, database_starts(db, tasks, starts=starts, nearest=nearest), **solve_options)
    return out[0] if isinstance(tasks, LiftTask) else out
