"""A catalogue of toy NLPs with known solutions, run through every solver by the one NLP interface
(:class:`jaxlift.solvers.nlp.NLP`), each returning the common Solution / Status: the batched
solver (alm), IPOPT and a trivial SLSQP wrapper (tests/slsqp_solver.py: what adding a solver
costs)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from slsqp_solver import solve_slsqp

from jaxlift.solvers import alm
from jaxlift.solvers.nlp import NLP, Solution, Status

FREE = 1e20  # no bound


class Case(NamedTuple):
    """A toy NLP from ``x0`` within ``lo``, ``hi`` and its known solution: x, f and the KKT
    multipliers ``nu`` of c (``∇f + J_cᵀ ν + J_Gᵀ z = 0``) and ``z`` of ``G = [g, lo − x, x − hi]``
    (None: not checked)."""

    nlp: NLP
    x0: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    x: np.ndarray | None
    f: float | None
    nu: np.ndarray | None
    z: np.ndarray | None


def _none(x, p):
    return jnp.zeros(0)


CASES = {
    # min Σ (x − t)² in a box: x* = clip(t); ∇f = 2(x − t) = (−2, 4, 0) held by the upper bound of
    # x₀ (z = 2) and the lower bound of x₁ (z = 4)
    "bound_quadratic": Case(
        NLP(objective=lambda x, p: jnp.sum((x - jnp.array([2.0, -3.0, 0.5])) ** 2), eq=_none, ineq=_none),
        np.zeros(3),
        -np.ones(3),
        np.ones(3),
        np.array([1.0, -1.0, 0.5]),
        5.0,
        np.zeros(0),
        np.array([0.0, 4.0, 0.0, 2.0, 0.0, 0.0]),
    ),
    # min x² + y² on x + y = 1: (½, ½), ν = −1
    "equality": Case(
        NLP(objective=lambda x, p: x @ x, eq=lambda x, p: jnp.array([x[0] + x[1] - 1.0]), ineq=_none),
        np.array([2.0, -1.0]),
        np.full(2, -FREE),
        np.full(2, FREE),
        np.array([0.5, 0.5]),
        0.5,
        np.array([-1.0]),
        np.zeros(4),
    ),
    # min (x − 2)² + (y − 1)² on x + y ≤ 1 (active, z = 2) and x ≤ 5 (inactive): (1, 0)
    "inequality_active": Case(
        NLP(
            objective=lambda x, p: (x[0] - 2.0) ** 2 + (x[1] - 1.0) ** 2,
            eq=_none,
            ineq=lambda x, p: jnp.array([x[0] + x[1] - 1.0, x[0] - 5.0]),
        ),
        np.zeros(2),
        np.full(2, -FREE),
        np.full(2, FREE),
        np.array([1.0, 0.0]),
        2.0,
        np.zeros(0),
        np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
    ),
    # Hock-Schittkowski 71 (scaled by 1/10): all three kinds; its published multipliers (IPOPT's
    # 0.16146857 of x·x = 40, 0.55229366 of Π x ≥ 25, 1.08787121 of x₀ ≥ 1) times 10
    "hs071": Case(
        NLP(
            objective=lambda x, p: x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
            eq=lambda x, p: jnp.array([(x @ x - 40.0) / 10.0]),
            ineq=lambda x, p: jnp.array([(25.0 - jnp.prod(x)) / 10.0]),
        ),
        np.array([1.0, 5.0, 5.0, 1.0]),
        np.ones(4),
        5 * np.ones(4),
        np.array([1.0, 4.7429994, 3.8211503, 1.3794082]),
        17.0140173,
        np.array([1.6146857]),
        np.array([5.5229366, 1.08787121, 0, 0, 0, 0, 0, 0, 0]),
    ),
    # x + y = 1 and x + y ≤ −1: no solver may report success, every point violates by ≥ 1
    "infeasible": Case(
        NLP(
            objective=lambda x, p: x @ x,
            eq=lambda x, p: jnp.array([x[0] + x[1] - 1.0]),
            ineq=lambda x, p: jnp.array([x[0] + x[1] + 1.0]),
        ),
        np.array([0.3, 0.1]),
        np.full(2, -FREE),
        np.full(2, FREE),
        None,
        None,
        None,
        None,
    ),
}


def _alm(nlp, x0, lo, hi, barrier_rule="monotone") -> Solution:
    settings = alm.Settings(max_iterations=300, barrier_rule=barrier_rule)
    return jax.jit(lambda x0: alm.solve(nlp, x0, None, lo, hi, settings))(jnp.asarray(x0))


def _ipopt(nlp, x0, lo, hi) -> Solution:
    pytest.importorskip("cyipopt")
    from jaxlift.solvers.ipopt import solve_ipopt

    return solve_ipopt(nlp, None, x0, lo, hi, max_iter=300)


SOLVERS = {
    "alm": _alm,
    "alm-loqo": lambda nlp, x0, lo, hi: _alm(nlp, x0, lo, hi, "loqo"),  # the adaptive barriers
    "alm-quality": lambda nlp, x0, lo, hi: _alm(nlp, x0, lo, hi, "quality"),
    "ipopt": _ipopt,
    "slsqp": lambda nlp, x0, lo, hi: solve_slsqp(nlp, x0, None, lo, hi),
}
DETECT_INFEASIBILITY = {"alm", "alm-loqo", "alm-quality", "ipopt"}  # SLSQP runs to its iteration limit


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solver_finds_the_known_solution(solver, case):
    c = CASES[case]
    result = SOLVERS[solver](c.nlp, c.x0, c.lo, c.hi)
    assert isinstance(result, Solution)
    status = Status(int(result.status))
    if c.x is None:  # infeasible
        assert status not in (Status.CONVERGED, Status.ACCEPTABLE), status
        assert status == Status.INFEASIBLE or solver not in DETECT_INFEASIBILITY, status
        assert float(result.violation) >= 0.99
        return
    assert status == Status.CONVERGED, status.label
    assert float(result.violation) <= 1e-6
    assert np.asarray(result.x) == pytest.approx(c.x, abs=1e-5)
    assert float(result.objective) == pytest.approx(c.f, rel=1e-6, abs=1e-9)
    nu = np.asarray(result.lam) + float(result.penalty) * np.asarray(c.nlp.eq(jnp.asarray(result.x), None))
    assert nu == pytest.approx(c.nu, abs=1e-4)
    assert np.asarray(result.z) == pytest.approx(c.z, abs=1e-4)
    assert np.asarray(result.s).shape == np.asarray(result.z).shape
    assert int(result.iterations) > 0


def test_status_labels_are_the_database_text():
    """The labels the database, the CLI and lift.LiftResult.status show."""
    assert [s.label for s in Status] == [
        "converged",
        "iteration_limit",
        "infeasible",
        "non_finite",
        "acceptable",
        "time_limit",
        "failed",
        "running",
    ]
    assert Status(1).label == "iteration_limit" and Status(-1) == Status.RUNNING
