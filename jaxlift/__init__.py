"""jaxlift: optimal human-robot collaborative lifts, many at a time, in JAX.

Importing jaxlift turns on float64 in JAX (``jax_enable_x64``): the dynamics are checked to 1e-9.
The rest of the JAX / XLA set-up (compilation cache, XLA's CPU flags, thread pools) is applied
by the first solve, or by :func:`jaxlift.runtime.ensure` (:mod:`jaxlift.runtime`).
"""

from jaxlift import runtime as _runtime

_runtime.use_float64()

__version__ = "0.1.0"

from jaxlift.errors import JaxliftError  # noqa: E402

_EXPORTS = {
    "LiftTask": "jaxlift.task",
    "paper_task": "jaxlift.task",
    "ProblemConfig": "jaxlift.problem",
    "solve_tasks": "jaxlift.lift",
    "solve_task": "jaxlift.lift",
    "LiftResult": "jaxlift.lift",
    "load_grid": "jaxlift.grid",
    "build_database": "jaxlift.build",
    "LiftDB": "jaxlift.database",
}
__all__ = ["JaxliftError", "__version__", *_EXPORTS]


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'jaxlift' has no attribute {name!r}")
