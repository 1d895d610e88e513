"""A batched augmented-Lagrangian solver in pure JAX (PHR multipliers, ALGENCAN-style penalties).

Solves ``min f(x)  s.t.  c_eq(x) = 0,  c_in(x) <= 0,  lo <= x <= hi`` for one instance inside
one ``lax.while_loop``; ``vmap`` it over instances (each keeps its own status and stops changing
once finished) and shard the batch over devices with :func:`solve_batch`.

Outer iteration ``k``: minimise the augmented Lagrangian

    L(x) = f + λᵀc + ½ Σ ρ_j c_j² + Σ (max(0, μ_j + ρ_j g_j)² − μ_j²) / (2 ρ_j)

(``g`` = inequalities and bounds) with L-BFGS (optax, zoom line search) from the previous ``x``;
then ``λ ← λ + ρ c``, ``μ ← max(0, μ + ρ g)``, and each constraint's penalty ``ρ_j`` is multiplied
by ``penalty_factor`` only where its violation did not fall below ``shrink`` times its previous
value.  Converged: max violation ≤ ``tol_violation`` and the inner gradient (the Lagrangian's
gradient at the updated multipliers) ≤ ``tol_stationarity`` in the ∞-norm, both on the scaled
problem.  Bounds are handled as inequality constraints (``±1e20`` = no bound).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

CONVERGED, ITERATION_LIMIT, INFEASIBLE, NON_FINITE, RUNNING = 0, 1, 2, 3, -1
STATUS_NAMES = {
    CONVERGED: "converged",
    ITERATION_LIMIT: "iteration_limit",
    INFEASIBLE: "infeasible",
    NON_FINITE: "non_finite",
    RUNNING: "running",
}
NO_BOUND = 1e19


class ALMSettings(NamedTuple):
    """Knobs of the solver, with their defaults (tolerances are on the scaled problem)."""

    tol_violation: float = 1e-6
    tol_stationarity: float = 1e-6
    max_outer: int = 30
    max_inner: int = 400
    penalty_init: float = 10.0
    penalty_factor: float = 10.0
    penalty_max: float = 1e9
    shrink: float = 0.25
    multiplier_max: float = 1e9
    memory: int = 20
    linesearch_steps: int = 30
    inner_solver: str = "lm"


class ALMState(NamedTuple):
    """Per-instance state; ``status`` uses the module's codes (``STATUS_NAMES``)."""

    x: jax.Array
    lam: jax.Array
    mu: jax.Array
    rho_eq: jax.Array
    rho_in: jax.Array
    violation: jax.Array
    grad_norm: jax.Array
    objective: jax.Array
    outer: jax.Array
    inner: jax.Array
    status: jax.Array


class Functions(NamedTuple):
    """The scaled problem of one instance: each maps ``(x, params)`` to a value.

    ``residuals`` (optional) returns ``r`` with ``objective = sum(r²)``; with it the inner solver
    may be Levenberg-Marquardt on the augmented Lagrangian written as a sum of squares.
    ``combined`` (optional) returns ``(objective, eq, ineq, residuals or None)`` from one
    evaluation; when given, the solver's hot loops call it instead of the separate functions.
    """

    objective: Callable
    eq: Callable
    ineq: Callable
    residuals: Callable | None = None
    combined: Callable | None = None


def _evaluate(functions: Functions, x, params):
    """``(objective, eq, ineq, residuals)`` at ``x``, from one evaluation where possible."""
    if functions.combined is not None:
        return functions.combined(x, params)
    r = functions.residuals(x, params) if functions.residuals is not None else None
    return functions.objective(x, params), functions.eq(x, params), functions.ineq(x, params), r


def _with_bounds(g, x, lo, hi):
    lower = jnp.where(lo > -NO_BOUND, lo - x, -1.0)
    upper = jnp.where(hi < NO_BOUND, x - hi, -1.0)
    return jnp.concatenate([g, lower, upper])


def _inequalities(functions, x, params, lo, hi):
    return _with_bounds(functions.ineq(x, params), x, lo, hi)


def _violation(c, g):
    return jnp.maximum(jnp.max(jnp.abs(c), initial=0.0), jnp.max(jnp.maximum(g, 0.0), initial=0.0))


def solve(functions: Functions, x0, params, lo, hi, settings: ALMSettings = ALMSettings()) -> ALMState:
    """Solve one instance from ``x0`` (warm start: any point); returns the final :class:`ALMState`."""
    x0 = jnp.asarray(x0)
    c0 = functions.eq(x0, params)
    g0 = _inequalities(functions, x0, params, lo, hi)
    optimizer = optax.lbfgs(
        memory_size=settings.memory,
        linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=settings.linesearch_steps),
    )

    def augmented(x, lam, mu, rho_eq, rho_in):
        f, c, g, _ = _evaluate(functions, x, params)
        g = _with_bounds(g, x, lo, hi)
        shifted = jnp.maximum(0.0, mu + rho_in * g)
        return f + lam @ c + 0.5 * jnp.sum(rho_eq * c * c) + jnp.sum((shifted**2 - mu**2) / (2.0 * rho_in))

    def inner_solve(x, lam, mu, rho_eq, rho_in):
        def fun(y):
            return augmented(y, lam, mu, rho_eq, rho_in)

        value_and_grad = optax.value_and_grad_from_state(fun)
        opt_state = optimizer.init(x)
        value, grad = jax.value_and_grad(fun)(x)

        def cond(carry):
            _, _, k, gnorm, value = carry
            return (k < settings.max_inner) & (gnorm > settings.tol_stationarity) & jnp.isfinite(value)

        def body(carry):
            y, state, k, _, _ = carry
            value, grad = value_and_grad(y, state=state)
            updates, state = optimizer.update(grad, state, y, value=value, grad=grad, value_fn=fun)
            y = optax.apply_updates(y, updates)
            new_grad = optax.tree_utils.tree_get(state, "grad")
            new_value = optax.tree_utils.tree_get(state, "value")
            return y, state, k + 1, jnp.max(jnp.abs(new_grad)), new_value

        y, _, k, gnorm, value = jax.lax.while_loop(
            cond, body, (x, opt_state, jnp.asarray(0), jnp.max(jnp.abs(grad)), value)
        )
        return y, k, gnorm, value

    def lm_solve(x, lam, mu, rho_eq, rho_in):
        """Levenberg-Marquardt on L = ½‖R‖² + const, R = (√2 r, √ρ (c + λ/ρ), √ρ max(0, g + μ/ρ))."""
        sq_eq, sq_in = jnp.sqrt(rho_eq), jnp.sqrt(rho_in)

        def R(y):
            _, c, g, r = _evaluate(functions, y, params)
            g = _with_bounds(g, y, lo, hi)
            return jnp.concatenate(
                [jnp.sqrt(2.0) * r, sq_eq * (c + lam / rho_eq), sq_in * jnp.maximum(0.0, g + mu / rho_in)]
            )

        def cost(r):
            return 0.5 * r @ r

        def cond(carry):
            _, _, _, k, gnorm, _ = carry
            return (k < settings.max_inner) & (gnorm > settings.tol_stationarity)

        def body(carry):
            y, r, J, k, _, nu = carry
            JtJ = J.T @ J
            grad = J.T @ r
            scale = jnp.diag(JtJ) + 1e-12
            step = -jnp.linalg.solve(JtJ + nu * jnp.diag(scale), grad)
            y_new = y + step
            r_new = R(y_new)
            predicted = -(grad @ step + 0.5 * step @ (JtJ @ step))
            actual = cost(r) - cost(r_new)
            ratio = actual / jnp.maximum(predicted, 1e-300)
            accept = jnp.isfinite(actual) & (ratio > 1e-4)
            nu = jnp.where(accept, nu * jnp.maximum(1.0 / 3.0, 1 - (2 * ratio - 1) ** 3), nu * 4.0)
            nu = jnp.clip(nu, 1e-12, 1e12)
            y = jnp.where(accept, y_new, y)
            r = jnp.where(accept, r_new, r)
            J = jnp.where(accept, jax.jacfwd(R)(y), J)
            gnorm = jnp.where(nu >= 1e12, 0.0, jnp.max(jnp.abs(J.T @ r)))
            return y, r, J, k + 1, gnorm, nu

        r0 = R(x)
        J0 = jax.jacfwd(R)(x)
        y, r, J, k, gnorm, _ = jax.lax.while_loop(
            cond, body, (x, r0, J0, jnp.asarray(0), jnp.max(jnp.abs(J0.T @ r0)), jnp.asarray(1e-3))
        )
        return y, k, jnp.max(jnp.abs(J.T @ r)), cost(r)

    def outer_cond(state: ALMState):
        return state.status == RUNNING

    def outer_body(state: ALMState) -> ALMState:
        inner = (
            lm_solve if (settings.inner_solver == "lm" and functions.residuals is not None) else inner_solve
        )
        x, k_inner, gnorm, value = inner(state.x, state.lam, state.mu, state.rho_eq, state.rho_in)
        c = functions.eq(x, params)
        g = _inequalities(functions, x, params, lo, hi)
        lam = jnp.clip(state.lam + state.rho_eq * c, -settings.multiplier_max, settings.multiplier_max)
        mu = jnp.clip(jnp.maximum(0.0, state.mu + state.rho_in * g), 0.0, settings.multiplier_max)
        v_eq = jnp.abs(c)
        v_in = jnp.abs(jnp.maximum(g, -state.mu / state.rho_in))
        v_eq_old = jnp.abs(functions.eq(state.x, params))
        v_in_old = jnp.abs(
            jnp.maximum(_inequalities(functions, state.x, params, lo, hi), -state.mu / state.rho_in)
        )
        tol = settings.tol_violation
        raise_eq = (v_eq > settings.shrink * v_eq_old) & (v_eq > tol)
        raise_in = (v_in > settings.shrink * v_in_old) & (v_in > tol)
        rho_eq = jnp.where(
            raise_eq, jnp.minimum(state.rho_eq * settings.penalty_factor, settings.penalty_max), state.rho_eq
        )
        rho_in = jnp.where(
            raise_in, jnp.minimum(state.rho_in * settings.penalty_factor, settings.penalty_max), state.rho_in
        )
        violation = _violation(c, g)
        outer = state.outer + 1
        finite = jnp.isfinite(value) & jnp.all(jnp.isfinite(x))
        converged = (violation <= tol) & (gnorm <= settings.tol_stationarity)
        stuck = (jnp.min(jnp.concatenate([rho_eq, rho_in])) >= settings.penalty_max) & (violation > tol)
        at_max_penalty = jnp.all(
            jnp.where(
                jnp.concatenate([v_eq, v_in]) > tol,
                jnp.concatenate([rho_eq, rho_in]) >= settings.penalty_max,
                True,
            )
        )
        status = jnp.where(
            ~finite,
            NON_FINITE,
            jnp.where(
                converged,
                CONVERGED,
                jnp.where(
                    stuck | (at_max_penalty & (violation > tol)),
                    INFEASIBLE,
                    jnp.where(outer >= settings.max_outer, ITERATION_LIMIT, RUNNING),
                ),
            ),
        )
        return ALMState(
            x=x,
            lam=lam,
            mu=mu,
            rho_eq=rho_eq,
            rho_in=rho_in,
            violation=violation,
            grad_norm=gnorm,
            objective=functions.objective(x, params),
            outer=outer,
            inner=state.inner + k_inner,
            status=status,
        )

    initial = ALMState(
        x=x0,
        lam=jnp.zeros_like(c0),
        mu=jnp.zeros_like(g0),
        rho_eq=jnp.full_like(c0, settings.penalty_init),
        rho_in=jnp.full_like(g0, settings.penalty_init),
        violation=_violation(c0, g0),
        grad_norm=jnp.asarray(jnp.inf, x0.dtype),
        objective=functions.objective(x0, params),
        outer=jnp.asarray(0),
        inner=jnp.asarray(0),
        status=jnp.where(jnp.all(jnp.isfinite(x0)), RUNNING, NON_FINITE),
    )
    return jax.lax.while_loop(outer_cond, outer_body, initial)


def solve_batch(
    functions: Functions, x0, params, lo, hi, settings: ALMSettings = ALMSettings(), devices=None
) -> ALMState:
    """Solve a batch (leading axis of ``x0``, ``params``, ``lo``, ``hi``), sharded over ``devices``
    (default: all local devices) with ``shard_map``; the batch is padded to a multiple of the
    device count with copies of its first instance, and the padding dropped from the result."""
    from jax.sharding import Mesh, PartitionSpec

    devices = list(devices if devices is not None else jax.local_devices())
    batch = int(np.shape(x0)[0])
    n_dev = max(1, min(len(devices), batch))
    devices = devices[:n_dev]
    pad = (-batch) % n_dev

    def pad_leaf(a):
        a = jnp.asarray(a)
        return jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]) if pad else a

    args = jax.tree_util.tree_map(pad_leaf, (x0, params, lo, hi))
    mesh = Mesh(np.array(devices), ("tasks",))
    spec = PartitionSpec("tasks")
    run = _compiled_batch(functions, settings, mesh, spec)
    out = run(*args)
    return jax.tree_util.tree_map(lambda a: a[:batch], out)


_CACHE: dict = {}


def _compiled_batch(functions, settings, mesh, spec):
    key = (functions, settings, mesh)
    if key not in _CACHE:

        def one(x0, params, lo, hi):
            return solve(functions, x0, params, lo, hi, settings)

        sharded = jax.shard_map(
            jax.vmap(one), mesh=mesh, in_specs=(spec, spec, spec, spec), out_specs=spec, check_vma=False
        )
        _CACHE[key] = jax.jit(sharded)
    return _CACHE[key]
