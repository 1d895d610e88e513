"""The contract between a problem and the solvers: the NLP a solver consumes, and the
:class:`Solution` with its :class:`Status` every solver returns.

The NLP of one instance is ``min f(x)  s.t.  c(x) = 0,  g(x) <= 0,  lo <= x <= hi``: the
functions (:class:`NLP`) take ``(x, params)``, ``x`` (n,) and ``params`` any pytree of arrays
(one instance's data, or None); the bounds ``lo``, ``hi`` (n,) are data of the instance, handed
to a solver beside ``params`` (beyond ±:data:`NO_BOUND`: none).  :func:`values`,
:func:`first_order` and :func:`hessian` evaluate an NLP through its fastest given functions,
building what is missing with JAX autodiff, so a solver needs nothing else.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

NO_BOUND = 1e19
"""A bound beyond ±NO_BOUND is no bound."""


class NLP(NamedTuple):
    """The (scaled) NLP of one instance: each function maps ``(x, params)`` to a value, ``x`` (n,).

    Required: ``objective`` (), ``eq`` (m_eq,) — c(x) = 0, ``ineq`` (m_in,) — g(x) ≤ 0.
    Optional, for speed: ``combined`` returns ``(objective, eq, ineq, residuals or None)`` from one
    evaluation; ``residuals`` returns ``r`` with ``objective = Σ r²``; ``linearize`` returns
    ``(r, c, g, J_r, J_c, J_g)`` — the residual form's values and dense Jacobians (m_r, n),
    (m_eq, n), (m_in, n); ``lagrangian_hessian`` maps ``(x, sigma, lam_eq, lam_in, params)`` to
    ``∇²(σ f + λ_eqᵀ c + λ_inᵀ g)`` (n, n); ``linearize_with_parts`` returns ``(linearize(x,
    params), parts)``, ``parts`` (a pytree) what ``lagrangian_hessian`` can reuse at the same
    ``x``, which then takes it as a sixth argument; ``newton_matrix`` maps ``(x, sigma, lam_eq,
    lam_in, d, params, parts)`` to that Hessian plus ``J_inᵀ diag(d) J_in`` (d (m_in,); ``parts``
    None when there is no ``linearize_with_parts``).  Missing ones are built with JAX autodiff.

    Solvers cache compiled programs by the NLP object (a tuple of functions): build one per
    problem and keep it.
    """

    objective: Callable
    eq: Callable
    ineq: Callable
    residuals: Callable | None = None
    combined: Callable | None = None
    linearize: Callable | None = None
    lagrangian_hessian: Callable | None = None
    linearize_with_parts: Callable | None = None
    newton_matrix: Callable | None = None


def values(nlp: NLP, x, params):
    """``(f, c, g)`` at ``x``: (), (m_eq,), (m_in,), from one evaluation where possible."""
    if nlp.combined is not None:
        f, c, g, _ = nlp.combined(x, params)
        return f, c, g
    return nlp.objective(x, params), nlp.eq(x, params), nlp.ineq(x, params)


def first_order(nlp: NLP, x, params):
    """``(f, ∇f, c, g, J_c, J_g, parts)`` at ``x``: (), (n,), (m_eq,), (m_in,), (m_eq, n),
    (m_in, n); ``parts``: what the Hessian at ``x`` can reuse (:class:`NLP`
    ``linearize_with_parts``; else None)."""
    if nlp.linearize_with_parts is not None:
        (r, c, g, Jr, Jc, Jg), parts = nlp.linearize_with_parts(x, params)
        return r @ r, 2.0 * Jr.T @ r, c, g, Jc, Jg, parts
    if nlp.linearize is not None:
        r, c, g, Jr, Jc, Jg = nlp.linearize(x, params)
        return r @ r, 2.0 * Jr.T @ r, c, g, Jc, Jg, None
    f, grad = jax.value_and_grad(nlp.objective)(x, params)
    c, Jc = nlp.eq(x, params), jax.jacfwd(nlp.eq)(x, params)
    g, Jg = nlp.ineq(x, params), jax.jacfwd(nlp.ineq)(x, params)
    return f, grad, c, g, Jc, Jg, None


def hessian(nlp: NLP, x, lam_eq, lam_in, params, parts=None):
    """∇²(f + λ_eqᵀ c + λ_inᵀ g) (n, n) at ``x``, λ_eq (m_eq,), λ_in (m_in,); ``parts``:
    :func:`first_order`'s at ``x``."""
    if nlp.lagrangian_hessian is not None:
        if parts is not None:
            return nlp.lagrangian_hessian(x, 1.0, lam_eq, lam_in, params, parts)
        return nlp.lagrangian_hessian(x, 1.0, lam_eq, lam_in, params)

    def lagrangian(y):
        f, c, g = values(nlp, y, params)
        return f + lam_eq @ c + lam_in @ g

    return jax.hessian(lagrangian)(x)


def sizes(nlp: NLP, x, params) -> tuple[int, int]:
    """``(m_eq, m_in)`` of one instance with variables like ``x`` (n,) and ``params``
    (unbatched), found by tracing (nothing is evaluated)."""
    _, c, g = jax.eval_shape(lambda x, p: values(nlp, x, p), x, params)
    return c.shape[0], g.shape[0]


class Status(enum.IntEnum):
    """How a solve ended.  The codes are the batched solver's (RUNNING only inside it);
    :attr:`label` is the text the database and the command line show."""

    CONVERGED = 0
    ITERATION_LIMIT = 1
    INFEASIBLE = 2
    NON_FINITE = 3
    ACCEPTABLE = 4  # IPOPT: solved to its acceptable level
    TIME_LIMIT = 5  # IPOPT: its wall-time or CPU-time limit
    FAILED = 6  # IPOPT: any other exit (its message says which)
    RUNNING = -1

    @property
    def label(self) -> str:
        """``"converged"``, ``"iteration_limit"``, ...: the member's name in lower case."""
        return self.name.lower()


class Solution(NamedTuple):
    """What every solver returns for one instance (a batched solve: leaves with a leading batch
    axis), on the problem as the solver saw it (scaled).

    x: (n,) the last iterate.  objective: () f(x).  violation: () max of ``|c|``, ``max(g, 0)``
    and the bound violation at x.  iterations: () the solver's iterations.  status: ()
    :class:`Status` code.  lam: (m_eq,) equality multiplier estimates: the KKT multipliers (``∇f
    + J_cᵀ ν + J_Gᵀ z = 0``) are ``ν = lam + penalty · c(x)``.  z: (m_in + 2n,) multipliers of
    ``G = [g, lo − x, x − hi] ≤ 0`` (0 on a missing bound) and s (m_in + 2n,) their slacks
    (``max(−G, 0)`` for a solver without slacks).  penalty: () ρ of an augmented Lagrangian (0
    where ``lam`` are the KKT multipliers).  barrier: () the last barrier μ (0 where unknown).
    state: the solver's own final state or statistics (:class:`jaxlift.solvers.alm.State`,
    :class:`jaxlift.solvers.ipopt.IpoptStats`).
    """

    x: jax.Array
    objective: jax.Array
    violation: jax.Array
    iterations: jax.Array
    status: jax.Array
    lam: jax.Array
    z: jax.Array
    s: jax.Array
    penalty: jax.Array
    barrier: jax.Array
    state: object = None


def bound_rows_np(x, lo, hi):
    """``G``'s bound rows ``[lo − x, x − hi]`` (2n,) of NumPy arrays (n,), −1 where a bound is
    missing (as the batched solver's constant rows)."""
    has_lo, has_hi = lo > -NO_BOUND, hi < NO_BOUND
    return np.concatenate([np.where(has_lo, lo - x, -1.0), np.where(has_hi, x - hi, -1.0)])
