"""Grids of lift tasks from TOML files: what ``jaxlift build-db`` solves.

A grid file has up to three tables; every key is optional::

    [problem]                     # jaxlift.problem.ProblemConfig fields (default: its defaults)
    n_ctrl = 6
    n_time = 5

    [task]                        # LiftTask fields shared by every lift (default: the paper's task)
    box_size = [0.40, 0.25, 0.20]

    [axes]                        # the grid: the Cartesian product of these, in this order
    box_mass = [5.0, 10.0, 15.0]                      # a list of values
    box_goal_z = { start = 0.6, stop = 0.8, num = 3 } # or evenly spaced, both ends included
    duration = [1.0, 1.4]

An axis is a :class:`~jaxlift.task.LiftTask` field (``box_mass``, ``box_start``, ...; a vector
field takes a list of ``[x, y, z]`` triples) or one coordinate of a vector field, named with a
suffix ``_x``, ``_y`` or ``_z`` (``box_goal_z``).  Lifts are numbered in product order, the last
axis varying fastest; that number (``grid_index``) is how a resumed build knows what is stored.

``[problem]`` is read by :func:`problem_config_from_table`, and so is the config file of
``jaxlift solve --config`` (:func:`load_problem_config`: a ``[problem]`` table, or a grid file).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from jaxlift.errors import JaxliftError
from jaxlift.files import read_structured
from jaxlift.problem import ProblemConfig
from jaxlift.task import LiftTask, paper_task

VECTOR_FIELDS = ("box_size", "box_start", "box_goal", "human_position", "robot_position")
COMPONENTS = {"x": 0, "y": 1, "z": 2}
TABLES = ("problem", "task", "axes")
DEFAULT_GRID = "default.toml"
"""The built-in grid (``jaxlift/grids/default.toml``) that ``jaxlift build-db`` builds without ``--grid``."""


def _axis_values(name: str, spec: Any) -> list:
    """The values of one axis: a non-empty list, or ``{start, stop, num}`` (linspace)."""
    if isinstance(spec, dict):
        if set(spec) != {"start", "stop", "num"}:
            raise JaxliftError(
                f"grid axis {name!r}: a range needs exactly start, stop and num, got {sorted(spec)}"
            )
        start, stop, num = spec["start"], spec["stop"], spec["num"]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (start, stop)):
            raise JaxliftError(f"grid axis {name!r}: start and stop must be numbers")
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            raise JaxliftError(f"grid axis {name!r}: num must be a positive integer, got {num!r}")
        return [float(v) for v in np.linspace(start, stop, num)]
    if not isinstance(spec, list) or not spec:
        raise JaxliftError(f"grid axis {name!r} must be a non-empty list or a {{start, stop, num}} range")
    return list(spec)


@dataclasses.dataclass(frozen=True)
class TaskGrid:
    """A grid of tasks: ``base`` with ``axes`` (name → values) varied as a Cartesian product.

    config: the NLP configuration every lift of the grid is solved in.
    spec: the grid as read (its ``[task]`` and ``[axes]`` tables), stored in the database.
    """

    base: LiftTask
    axes: tuple[tuple[str, tuple], ...]
    config: ProblemConfig
    spec: str

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(values) for _, values in self.axes)

    def __len__(self) -> int:
        return int(np.prod(self.shape, dtype=int))

    def tasks(self) -> list[LiftTask]:
        """Every task of the grid in ``grid_index`` order (the last axis varying fastest)."""
        out = []
        for combo in itertools.product(*(values for _, values in self.axes)):
            changes = self._changes(combo)
            try:
                out.append(self.base.replace(**changes))
            except JaxliftError as err:
                raise JaxliftError(f"grid point {len(out)} ({_describe(changes)}): {err}") from None
        return out

    def task_at(self, values) -> LiftTask:
        """The task with each axis at its entry of ``values`` (one per axis, in the axes' order;
        any value, a grid point's or one between them, e.g. a held-out task)."""
        return self.base.replace(**self._changes(values))

    def _changes(self, values) -> dict[str, Any]:
        """The fields of ``base`` that ``values`` (one per axis) replace."""
        changes: dict[str, Any] = {}
        for (name, _), value in zip(self.axes, values, strict=True):
            field, component = _split_axis(name)
            if component is None:
                changes[field] = value
            else:
                vector = list(changes.get(field, getattr(self.base, field)))
                vector[component] = value
                changes[field] = tuple(vector)
        return changes

    @property
    def fingerprint(self) -> str:
        """A hash of what the grid solves (tasks and configuration), for resuming builds."""
        payload = json.dumps({"spec": json.loads(self.spec), "config": dataclasses.asdict(self.config)})
        return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _describe(changes: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in changes.items())


def _split_axis(name: str) -> tuple[str, int | None]:
    fields = {f.name for f in dataclasses.fields(LiftTask)}
    if name in fields:
        return name, None
    field, _, suffix = name.rpartition("_")
    if field in VECTOR_FIELDS and suffix in COMPONENTS:
        return field, COMPONENTS[suffix]
    known = sorted(fields) + [f"{v}_{c}" for v in VECTOR_FIELDS for c in COMPONENTS]
    raise JaxliftError(f"unknown grid axis {name!r}; known: {', '.join(known)}")


def _check_tables(data: dict, where: str) -> None:
    """Only the tables of a grid file, each of them a table."""
    unknown = set(data) - set(TABLES)
    if unknown:
        raise JaxliftError(
            f"{where}: unknown tables {', '.join(sorted(unknown))}; known: {', '.join(TABLES)}"
        )
    for table in TABLES:
        if not isinstance(data.get(table, {}), dict):
            raise JaxliftError(f"{where}: [{table}] must be a table")


def problem_config_from_table(table: Any, where: str = "grid") -> ProblemConfig:
    """The :class:`~jaxlift.problem.ProblemConfig` of a ``[problem]`` table (key → value).

    The keys are ProblemConfig's fields, whatever they are; a missing key takes its default.
    An unknown key, a value of the wrong type or out of range raise a one-line
    :class:`JaxliftError` that starts with ``where`` (the file).  What the grid loader and
    ``jaxlift solve --config`` both read a ``[problem]`` table with.
    """
    if not isinstance(table, dict):
        raise JaxliftError(f"{where}: [problem] must be a table")
    fields = {f.name for f in dataclasses.fields(ProblemConfig)}
    unknown = set(table) - fields
    if unknown:
        raise JaxliftError(
            f"{where}: unknown [problem] keys {', '.join(sorted(unknown))}; "
            f"known: {', '.join(sorted(fields))}"
        )
    try:
        return ProblemConfig(**table)
    except (JaxliftError, TypeError, ValueError) as err:
        raise JaxliftError(f"{where}: [problem]: {err}") from None


def load_problem_config(path: str | Path) -> ProblemConfig:
    """The configuration of a config file: a TOML file with a ``[problem]`` table.

    A grid file is a config file too: its ``[problem]`` is read (and its other tables checked
    to be the grid's, but not used).  A file without ``[problem]`` is refused, since it
    configures nothing (a common slip: the keys at the top level, above any table).
    """
    where = f"config file {path}"
    data = read_structured(path, "config file", "TOML")
    loose = sorted(k for k, v in data.items() if not isinstance(v, dict) and k not in TABLES)
    if loose:
        raise JaxliftError(
            f"{where}: keys {', '.join(loose)} are outside any table; put them under [problem]"
        )
    _check_tables(data, where)
    if "problem" not in data:
        raise JaxliftError(f"{where} has no [problem] table")
    return problem_config_from_table(data["problem"], where)


def grid_from_dict(data: dict, where: str = "grid") -> TaskGrid:
    """A :class:`TaskGrid` from the tables of a grid file (see the module docstring)."""
    _check_tables(data, where)
    config = problem_config_from_table(data.get("problem", {}), where)
    task_fields = {f.name for f in dataclasses.fields(LiftTask)}
    fixed = data.get("task", {})
    if set(fixed) - task_fields:
        raise JaxliftError(f"{where}: unknown [task] keys {', '.join(sorted(set(fixed) - task_fields))}")
    try:
        base = paper_task().replace(**fixed)
    except (JaxliftError, TypeError) as err:
        raise JaxliftError(f"{where}: [task]: {err}") from None
    axes = []
    for name, spec in data.get("axes", {}).items():
        _split_axis(name)
        axes.append((name, tuple(_axis_values(name, spec))))
    spec = json.dumps({"task": fixed, "axes": data.get("axes", {})})  # axis order is grid order
    grid = TaskGrid(base=base, axes=tuple(axes), config=config, spec=spec)
    try:
        grid.tasks()
    except JaxliftError as err:
        raise JaxliftError(f"{where}: {err}") from None
    return grid


def load_grid(path: str | Path | None = None) -> TaskGrid:
    """The grid of a TOML file (``None``: the built-in default grid)."""
    if path is None:
        text = resources.files("jaxlift.grids").joinpath(DEFAULT_GRID).read_text()
        import tomllib

        return grid_from_dict(tomllib.loads(text), "built-in default grid")
    return grid_from_dict(read_structured(path, "grid file", "TOML"), f"grid file {path}")


def describe_config(config: ProblemConfig) -> str:
    """``n_ctrl=…, n_time=…`` and every other setting of ``config`` that is not its default, as
    a config file's ``[problem]`` would name them (booleans ``true`` / ``false``)."""
    default = ProblemConfig()
    shown = [
        f.name
        for f in dataclasses.fields(config)
        if f.name in ("n_ctrl", "n_time") or getattr(config, f.name) != getattr(default, f.name)
    ]

    def value(v):
        return str(v).lower() if isinstance(v, bool) else f"{v:g}" if isinstance(v, float) else str(v)

    return ", ".join(f"{name}={value(getattr(config, name))}" for name in shown)
