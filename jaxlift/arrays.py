"""One code path for concrete numbers and JAX tracers.

The model factories and :func:`jaxlift.problem.make_params` compute the chains of a task with
NumPy (exact, validated, cheap outside ``jit``).  To differentiate a lift with respect to its task
parameters (:mod:`jaxlift.sensitivity`) the same code must also run on traced values: where any
input holds a JAX tracer it computes with ``jax.numpy`` and skips the checks that need concrete
numbers (the task was validated at its concrete point).  With concrete inputs nothing changes: the
NumPy path gives the same bits as before, which matters because a database build compares the
stored chains with a fresh :func:`make_params` bit for bit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def is_traced(*values) -> bool:
    """Whether any of ``values`` (nested lists, tuples, dicts, pytrees) holds a JAX tracer."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(values))


def namespace(*values):
    """``jax.numpy`` where any of ``values`` is traced, else ``numpy``."""
    return jnp if is_traced(*values) else np


def as_float(value):
    """``float(value)`` for a concrete number; a traced one as it is."""
    return value if is_traced(value) else float(value)


def with_entry(array, index, value):
    """A copy of ``array`` with ``array[index] = value`` (NumPy in place on a copy; JAX ``.at``)."""
    if is_traced(array, value):
        return jnp.asarray(array).at[index].set(value)
    out = np.array(array, dtype=np.result_type(array, float))
    out[index] = value
    return out
