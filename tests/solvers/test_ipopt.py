"""The IPOPT reference solver on a small NLP with a known solution."""

import jax.numpy as jnp
import numpy as np
import pytest

cyipopt = pytest.importorskip("cyipopt")
from jaxlift.solvers.ipopt import solve_ipopt, status_label  # noqa: E402
from jaxlift.solvers.nlp import NLP, Status  # noqa: E402

HS071 = NLP(
    objective=lambda x, p: x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
    eq=lambda x, p: jnp.array([(x @ x - 40.0) / 10.0]),
    ineq=lambda x, p: jnp.array([(25.0 - jnp.prod(x)) / 10.0]),
)
"""Hock-Schittkowski 71: f* = 17.0140173."""


@pytest.mark.parametrize("hessian", ["exact", "limited-memory"])
def test_hs071(hessian):
    result = solve_ipopt(
        HS071, None, np.array([1.0, 5.0, 5.0, 1.0]), np.ones(4), 5 * np.ones(4), hessian=hessian
    )
    assert int(result.status) == Status.CONVERGED and status_label(result) == "converged"
    assert result.objective == pytest.approx(17.0140173, rel=1e-7)
    assert result.x == pytest.approx([1.0, 4.7429994, 3.8211503, 1.3794082], abs=1e-6)
    assert result.violation <= 1e-6 and result.iterations > 0
    assert 0.0 < result.state.callback_time_s < result.state.solve_time_s  # the callbacks are part of the run
