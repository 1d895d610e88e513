"""A trivial solver through the NLP interface: SciPy's SLSQP on a :class:`~jaxlift.solvers.nlp.NLP`,
returning the common :class:`~jaxlift.solvers.nlp.Solution` — what adding a solver costs."""

import jax
import numpy as np
from scipy.optimize import Bounds, minimize

from jaxlift.solvers.nlp import NLP, NO_BOUND, Solution, Status, bound_rows_np, first_order

STATUS = {0: Status.CONVERGED, 9: Status.ITERATION_LIMIT, 4: Status.INFEASIBLE}  # SciPy's exit modes


def solve_slsqp(nlp: NLP, x0, params, lo, hi, max_iterations: int = 200) -> Solution:
    """Solve one instance with SLSQP from ``x0`` (n,) within ``lo``, ``hi`` (n,); the multipliers
    are the least-squares ones of the constraints active at the solution (|G| ≤ 1e-7)."""
    first = jax.jit(lambda x: first_order(nlp, x, params)[:6])
    at = lambda x: [np.asarray(a) for a in first(x)]  # noqa: E731
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    constraints = [
        {"type": "eq", "fun": lambda x: at(x)[2], "jac": lambda x: at(x)[4]},
        {"type": "ineq", "fun": lambda x: -at(x)[3], "jac": lambda x: -at(x)[5]},  # SciPy's: ≥ 0
    ]
    bounds = Bounds(np.where(lo > -NO_BOUND, lo, -np.inf), np.where(hi < NO_BOUND, hi, np.inf))
    res = minimize(
        lambda x: float(at(x)[0]),
        np.asarray(x0, float),
        jac=lambda x: at(x)[1],
        method="SLSQP",
        bounds=bounds,
        constraints=[k for k in constraints if k["fun"](np.asarray(x0, float)).size],
        options={"maxiter": max_iterations, "ftol": 1e-12},
    )
    f, grad, c, g, Jc, Jg = at(res.x)
    n, m_eq = res.x.size, c.size
    G = np.concatenate([g, bound_rows_np(res.x, lo, hi)])
    JG = np.concatenate([Jg, -np.eye(n) * (lo > -NO_BOUND)[:, None], np.eye(n) * (hi < NO_BOUND)[:, None]])
    active = G >= -1e-7
    A = np.concatenate([Jc, JG[active]]).T  # ∇f + Aᵀ-weighted multipliers = 0
    y = np.linalg.lstsq(A, -grad, rcond=None)[0]
    z = np.zeros(G.size)
    z[active] = y[m_eq:]
    violation = max(np.max(np.abs(c), initial=0.0), np.max(G, initial=0.0), 0.0)
    status = STATUS.get(res.status, Status.FAILED)
    if not np.all(np.isfinite(res.x)):
        status = Status.NON_FINITE
    zero = np.asarray(0.0)
    return Solution(
        res.x,
        np.asarray(f),
        np.asarray(violation),
        np.asarray(res.nit),
        np.asarray(int(status)),
        y[:m_eq],
        z,
        np.maximum(-G, 0.0),
        zero,
        zero,
        state=res,
    )
