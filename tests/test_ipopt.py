"""The IPOPT reference solver on a small NLP with a known solution."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

cyipopt = pytest.importorskip("cyipopt")
from jaxlift.solvers.ipopt import solve_ipopt  # noqa: E402


class _Evaluation(NamedTuple):
    objective: jnp.ndarray
    eq: jnp.ndarray
    ineq: jnp.ndarray


class HS071:
    """Hock-Schittkowski 71 in the problem interface: f* = 17.0140173."""

    config = "hs071"
    n_variables, n_eq, n_ineq = 4, 1, 1

    def evaluate(self, x, params):
        return _Evaluation(objective=x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
                           eq=jnp.array([(x @ x - 40.0) / 10.0]),
                           ineq=jnp.array([(25.0 - jnp.prod(x)) / 10.0]))

    def bounds(self, params):
        return np.ones(4), 5 * np.ones(4)


@pytest.mark.parametrize("hessian", ["exact", "limited-memory"])
def test_hs071(hessian):
    result = solve_ipopt(HS071(), None, np.array([1.0, 5.0, 5.0, 1.0]), hessian=hessian)
    assert result.status == "converged"
    assert result.objective == pytest.approx(17.0140173, rel=1e-7)
    assert result.x == pytest.approx([1.0, 4.7429994, 3.8211503, 1.3794082], abs=1e-6)
    assert result.max_violation <= 1e-6 and result.iterations > 0
    assert 0.0 < result.callback_time_s < result.solve_time_s  # the callbacks are part of the run
