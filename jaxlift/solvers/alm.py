"""A batched augmented-Lagrangian solver in pure JAX, with interior-point inner iterations.

Solves an :class:`~jaxlift.solvers.nlp.NLP`, ``min f(x)  s.t.  c(x) = 0,  g(x) <= 0,  lo <= x <=
hi``, for one instance inside one ``lax.while_loop`` (:func:`solve`, which returns the common
:class:`~jaxlift.solvers.nlp.Solution`); solve a batch of instances (each runs its own iterations
and keeps its own status) over one or more devices with
:func:`jaxlift.solvers.batch.solve_batch`.  The loop is pure functions over a :class:`State`:
:func:`_init`, then :func:`_step` while :func:`_running`, then :func:`_postprocess`; a step is
:func:`_newton_direction`, :func:`_line_search` (with :func:`_second_order_correction`),
:func:`_take_step`, :func:`_kkt_at`, :func:`_update_barrier`, :func:`_update_multipliers`,
:func:`_refactor_equalities`, :func:`_switch_phase` and :func:`_status`.

**Equalities: augmented Lagrangian.**  The inner problems minimise ``Φ = f + λᵀc + ½ρ‖c‖²``;
once an inner problem is solved to a tolerance that follows ``‖c‖`` (an inexact ALM) ``λ ← λ +
ρc``, and ``ρ`` grows by ``penalty_factor`` when ``‖c‖∞`` did not fall below ``shrink`` times its
value at the previous update (ALGENCAN's rule).  ``½ρ‖c‖²`` also regularises the nearly
degenerate grasp equalities of the lifting NLP.

**Equalities preconditioned where they are nearly dependent.**  The penalty curves Φ by
``ρ σ²`` along a singular direction of J_c with singular value σ; on the lifting NLP's default
configuration σ_min/σ_max ≈ 2e-6 at the initial guess (flange rows at the last time points,
nearly dependent), so a violation along it costs almost nothing and the plain AL loop stalls at
~1e-4 m.  An instance whose J_c has σ_min/σ_max below
``Settings.equality_scaling_below`` at ``x0`` is solved on ``c̃ = L⁻¹ c`` instead, ``L Lᵀ =
J_c J_cᵀ + ε · mean(diag(J_c J_cᵀ)) · I`` (ε = ``Settings.equality_scaling``; relative to the
mean diagonal it caps the amplification): the same feasible set, a penalty that sees every
direction of J_c alike.  L follows J_c: it is refactored at the current iterate with every
multiplier update, the multipliers of ``c`` kept (``λ̃ ← L_newᵀ L_old⁻ᵀ λ̃``).  (A fixed L of
``x0`` solved the default configuration but failed the small one: along the path J_c turns away
from J_c(x0) and ``L⁻¹ J_c`` becomes ill-conditioned the other way.)  ``State.lam`` is reported
for ``c`` itself (the KKT multipliers are ``lam + penalty · c``); warm-start multipliers are
mapped in by ``Lᵀ``.  Any other instance (L = I) runs exactly the plain solver's arithmetic.

**Inequalities and bounds: interior point.**  ``G = [g, lo − x, x − hi] ≤ 0`` gets slacks
``s > 0`` (``G + s = 0``) and duals ``z > 0``; each iteration is a Newton step on the inner
problem's KKT conditions perturbed by the barrier ``μ`` (``s z = μ``) with the exact Hessian of
the Lagrangian, made positive definite by ``δ I`` (Cholesky; δ = 0 first after a whole step, else
the last δ kept; raised ×8 until it factors: :func:`_regularized_cholesky`), cut
by the fraction-to-the-boundary rule and accepted by a backtracking line search with a one-entry
filter (reduce ``θ = ‖G + s‖₁`` or ``φ = Φ − μ Σ log s``; Armijo on φ near feasibility); μ
follows the Fiacco-McCormick rule ``μ ← max(μ_min, min(0.2 μ, μ^1.5))``.

**Endgame: Newton steps on the equalities.** The augmented Lagrangian moves λ only when an inner
problem is solved, and on the lifting NLP the inner problems near the solution crawl (the
violation sat at ~4e-4 for hundreds of iterations while the inner KKT error wandered).
So once μ ≤ ``Settings.newton_barrier`` and the violation ≤
``Settings.newton_violation`` (and δ ≤ ``newton_start_regularization``; phase 1) the multipliers
of c̃ join the Newton system, as in IPOPT: ``[H J̃ᵀ; J̃ 0] [dx; dλ] = [rhs; −c̃]`` with ``H = W
+ ρ' J̃ᵀJ̃ + δI`` (ρ' = max(ρ, ``newton_penalty``); adding ρ' J̃ᵀ × the second row to the first
changes no step, and makes H positive definite wherever the Hessian is on the null space of J̃
and ρ' is large enough), solved by the Schur complement ``J̃ H⁻¹ J̃ᵀ`` (m_eq × m_eq) with H's
Cholesky factor; λ ← λ + α dλ every iteration. The line search is then IPOPT's: θ = ‖c‖₁ + ‖G +
s‖₁, φ = f − μ Σ log s, Armijo on φ under its switching condition, and IPOPT's second-order
correction (where the whole step is rejected and raises θ, the step for the equalities'
right-hand side α c̃(x) + c̃(x + α dx) is tried once before halving; ``Settings.
second_order_correction``); δ starts from 0 after every step; a preconditioned instance
refactors L at every iteration. From far away the Newton
multipliers of nearly dependent rows run away (tried from the start on the default
configuration: y ~ 1e20, δ ~ 1e24 within 20 iterations); so the phase starts only near
feasibility, and where δ exceeds ``Settings.newton_fallback`` it ends (the augmented Lagrangian
again, from λ with λ + ρc̃ = the Newton multipliers) until the switch's conditions hold again (δ
≤ ``Settings.newton_start_regularization`` among them), for ``Settings.newton_tries`` phases at
most. On the lifting NLP the phase takes the paper's task from ~400 iterations to ~115.

**Warm starts** (:class:`Duals` from a solved neighbour) begin in the Newton phase
(``Settings.warm_newton``) with the neighbour's multipliers, and are always preconditioned.  The
preconditioner is otherwise decided at x0, and J_c is far better conditioned at a solution than at
the initial guess (σ_min/σ_max above ``equality_scaling_below`` at the paper's lift, ~2e-6 at its
guess): decided at a solved x0, a warm start ran on c itself, where ``W + ρ' J_cᵀJ_c`` is not
positive definite (δ ≈ 0.1-0.4 at every step, even restarted at the solution of the same task),
and crawled; from the augmented-Lagrangian phase with ρ ≤ 10 it also waited for multiplier updates
the neighbour's λ did not need (measured on a 9-lift database of the default configuration: 1000
iterations at the iteration limit before, 12 after).

**Barrier rules** (``Settings.barrier_rule``).  Which local optimum of the lifting NLP a solve
ends in follows how μ falls (docs/design.md, "Which optimum").  ``"monotone"``: the
Fiacco-McCormick rule above.  ``"quality"``: IPOPT's adaptive rule (``mu_strategy=adaptive``)
before the first Newton phase, the monotone rule after.  At every iteration in its free
mode μ = σ · mean(s z) with σ chosen by IPOPT's quality-function oracle (a golden-section search
on the KKT error linearised along the step of each σ; the step is affine in μ, so one
factorisation serves every σ: :func:`_quality_barrier`); its "kkt-error" globalisation falls back
to the monotone rule while the KKT error stalls (:func:`_update_barrier`).  In the
augmented-Lagrangian phase the oracle sees only the inner problem, whose equalities wait for the
multiplier updates: unfloored, its μ fell to ~1e-7 with the equalities violated by 1e-2, and the
Newton phase that followed crawled at a tiny μ (halved steps, a fallback, the iteration limit on
one of the paper's variants); so there the free μ stays ≥ ``newton_barrier`` (the switch's).
Free in the Newton phase too (IPOPT's way) it raised μ at the switch and 3 of 24 bench64 tasks fell
back to the augmented Lagrangian and diverged; the Newton phase keeps the monotone rule.

Why not the textbook PHR augmented Lagrangian on the inequalities too: on the lifting NLP its
inner problems are only C¹ across hundreds of active torque, couple and bound constraints, and
Levenberg-Marquardt / Newton / L-BFGS inner solves stalled at violations of ~1e-4 (measured);
the barrier keeps the Newton systems smooth.

Converged: ``‖c‖∞``, ``max(G, 0)`` ≤ ``tol_violation`` and the KKT error (the Lagrangian's
gradient with equality multipliers ``λ + ρc``, complementarity ``s z``; scaled as IPOPT does) ≤
``tol_stationarity``, on the scaled problem — or ≤ ``tol_acceptable`` for
``acceptable_iterations`` in a row.  The scaling divides by the mean |z| when it exceeds 100, so
a constraint that is always active with a zero gradient (its z grows without bound) would hide
the dual residual: the problem must not have one (:class:`jaxlift.problem.LiftProblem` has none).

**Batches: one instance after another on each device.**  :mod:`jaxlift.solvers.batch` compiles
:func:`solve` for *one* instance, once per problem shape and device, and hands a batch's
instances to the devices as they free (its module docstring).  :func:`solve` itself batches with
:func:`jax.custom_batching.sequential_vmap`: under a user's ``vmap`` the instances are solved one
after another (``lax.map``), each as it would be alone (up to the last bits: XLA compiles the
loop's body a little differently).

Why not ``vmap`` in lockstep sharded with ``shard_map``: (1) it hung.  jaxlib's CPU LAPACK kernels
(``potrf``, ``trsm``, ``getrf``, ...; jaxlib 0.10.2) split a batch of ≥ 2 matrices with ≳ 2·10⁵
flops in all into chunks on XLA's intra-op thread pool and block the calling thread until the
chunks are done.  That pool has one thread per core and also runs the device programs' ``while``
loops; with one device per core and the lifting NLP's ~100 × 100 Newton matrices batched (2 or
more per device), every pool thread ended up waiting inside ``lapack_dpotrf_ffi`` for chunks no
free thread could run.  One instance's Cholesky is a batch of one, which the kernel runs inline.
(2) XLA compiles a multi-device program (``shard_map``, ``pmap``) a little differently from the
single-device one (e.g. ``x / d`` left as a division where the single-device program multiplies
by a shared ``1 / d``): results differ in the last bit, and on the lifting NLP that led some
instances to other iterates and local solutions than on one device.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.solvers.nlp import NLP, NO_BOUND, Solution, Status, first_order, hessian, sizes, values

# plain ints inside the traced solver
_CONVERGED, _ITERATION_LIMIT, _INFEASIBLE = (
    int(Status.CONVERGED),
    int(Status.ITERATION_LIMIT),
    int(Status.INFEASIBLE),
)
_NON_FINITE, _RUNNING = int(Status.NON_FINITE), int(Status.RUNNING)


BARRIER_RULES = ("monotone", "loqo", "quality")


class Settings(NamedTuple):
    """Knobs of the solver, with their defaults (tolerances are on the scaled problem).

    tol_violation: max ``|c|`` and ``max(G, 0)`` at convergence.
    tol_stationarity: KKT error (scaled ∞-norm of the Lagrangian's gradient and of ``s z``) at
        convergence.
    max_iterations: Newton iterations before ``iteration_limit`` (default 1000: the lifting NLP's
        default configuration takes 105-540 on the paper's task and 64 varied ones).
    penalty_init, penalty_factor, penalty_max: start, growth and cap of the equality penalty ρ.
    shrink: ``‖c‖∞`` must fall below ``shrink`` × its value at the last update, else ρ grows.
    multiplier_max: safeguard on ``|λ|``.
    barrier_init, barrier_min: first and smallest barrier parameter μ.
    barrier_factor, barrier_power: μ ← max(barrier_min, min(factor·μ, μ^power)).
    barrier_kappa: the barrier problem counts as solved when its KKT error ≤ barrier_kappa · μ.
    boundary_fraction: the fraction-to-the-boundary parameter τ (at least; 1 − μ when larger).
    line_search_steps: backtracking halvings tried per iteration at most (one after another).
    tol_acceptable, acceptable_iterations: also converged when the violation is within
        ``tol_violation`` and the KKT error within ``tol_acceptable`` for this many iterations in
        a row (IPOPT's "acceptable level": near a degenerate solution — the robot's redundant
        joints — the last digits of the KKT error can take hundreds of iterations).
    equality_scaling: ε of the equality preconditioner (module docstring): an ill-conditioned
        instance is solved on ``L⁻¹ c`` with ``L Lᵀ = J_c J_cᵀ + ε · mean(diag(J_c J_cᵀ)) · I``
        (refactored with each multiplier update), so that nearly dependent equalities are
        penalised alike in every direction; None: never, on ``c`` itself.  The violation tests
        use ``c``.  Default 1e-3: on the lifting NLP's paper configuration (8 control points,
        11 time points, before the speed rows) 9 of 9 varied tasks converge (1e-4 and 1e-5 on
        the paper's task too; 1e-6 and below leave the weak directions too little weight and do
        not).
    regularization_growth: the factor δ grows by until ``W + δ I`` factors (default 8, as
        IPOPT; 2 took 17 % fewer iterations on 9 tasks of the lifting NLP's default configuration
        but left 2 of 64 at the iteration limit, :func:`_regularized_cholesky`).
    equality_scaling_below: precondition an instance whose J_c at ``x0`` has σ_min/σ_max below
        this (default 1e-4: the default configuration's ~2e-6 is below, the small
        configuration's (6 / 5) ~3e-3 is not and it runs as without the preconditioner).
    newton_barrier, newton_violation: the switch to Newton steps on the equalities (module
        docstring, "Endgame"): once μ ≤ ``newton_barrier``, the violation ≤ ``newton_violation``
        and δ ≤ ``newton_start_regularization`` after a step, the multipliers of ``c`` become
        variables of the Newton system (a primal-dual interior-point step, as IPOPT's) instead
        of waiting for the augmented-Lagrangian updates. None: never (the plain augmented
        Lagrangian).
    newton_fallback: back to the augmented Lagrangian when δ exceeds this in the Newton phase
        (the multipliers of nearly dependent equalities running away, or a region where the
        Hessian is far from convex on the equalities' null space).
    newton_tries: Newton phases at most; after a fallback the next starts when the switch's
        conditions hold again.
    newton_start_regularization: a Newton phase starts only where the last δ is at most this
        (default 1, a tenth of ``newton_fallback``: not in a region it would leave at once).
    second_order_correction: in the Newton phase, where the whole step is rejected and raises
        θ, try once the step corrected for the equalities' curvature (IPOPT's second-order
        correction) before halving.
    barrier_rule: how μ falls (:data:`BARRIER_RULES`). ``"monotone"`` (default): by the
        Fiacco-McCormick rule (``barrier_factor``, ``barrier_power``) once each barrier problem is
        solved; ``"loqo"``: before the first Newton phase, at every iteration by LOQO's centrality
        rule (:func:`_update_barrier`), the monotone rule after; ``"quality"``: IPOPT's adaptive
        rule (module docstring, "Barrier rules") before the first Newton phase, the monotone rule
        after; a warm start follows the monotone rule throughout.  Which local optimum a solve
        of the lifting NLP ends in follows its barrier rule, IPOPT's too (docs/design.md, "Which
        optimum"); LOQO converged on 8 of 8 of the paper's variants under ``human_robot`` where
        the monotone rule stopped one at the iteration limit, at as high objectives.
    warm_newton: a warm start (:class:`Duals`) begins in the Newton phase, its multipliers those
        of the solved neighbour (module docstring, "Warm starts"); False: in the augmented
        Lagrangian, as a cold start.
    newton_penalty: the Newton phase's matrix is ``W + ρ' J̃ᵀJ̃`` with ρ' = max(ρ, this): the
        step does not depend on ρ', but the larger it is, the fewer directions off the
        equalities' null space need δ for a positive definite matrix.
    """

    tol_violation: float = 1e-6
    tol_stationarity: float = 1e-6
    max_iterations: int = 1000
    penalty_init: float = 10.0
    penalty_factor: float = 10.0
    penalty_max: float = 1e8
    shrink: float = 0.75
    multiplier_max: float = 1e8
    barrier_init: float = 0.1
    barrier_min: float = 1e-9
    barrier_factor: float = 0.2
    barrier_power: float = 1.5
    barrier_kappa: float = 10.0
    boundary_fraction: float = 0.99
    line_search_steps: int = 10
    tol_acceptable: float = 1e-4
    acceptable_iterations: int = 15
    equality_scaling: float | None = 1e-3
    equality_scaling_below: float = 1e-4
    regularization_growth: float = 8.0
    newton_barrier: float | None = 1e-5
    newton_violation: float = 1e-3
    newton_fallback: float = 10.0
    newton_penalty: float = 1e4
    newton_tries: int = 3
    newton_start_regularization: float = 1.0
    second_order_correction: bool = True
    warm_newton: bool = True
    barrier_rule: str = "monotone"


class State(NamedTuple):
    """Per-instance state; ``status``: a :class:`~jaxlift.solvers.nlp.Status` code.

    x: (n,) iterate.  lam: (m_eq,) equality multiplier estimates (the KKT multipliers are
    ``lam + penalty · c``).  z: (m_in + 2n,) multipliers of ``G = [g, lo − x, x − hi]`` and s
    their slacks.  penalty, barrier: ρ and μ.  objective: ``f(x)``.  violation: max constraint
    violation.  kkt_error: the KKT error at μ = 0.  outer: multiplier updates.  iterations:
    Newton iterations.  eq_violation_last: ``‖c‖∞`` at the last update.  regularization: the last
    δ.  theta_init: the first slack infeasibility.  acceptable_count: iterations in a row at the
    acceptable level (``Settings.tol_acceptable``).  halvings: how often the line search halved
    the last step.  phase: even: augmented Lagrangian, odd: Newton steps on the equalities
    (0 before the first Newton phase, 2 after its fallback, 3 in the second, ...:
    ``Settings.newton_tries``).  barrier_free: () under ``Settings.barrier_rule = "quality"``,
    whether μ is chosen by the quality function at the next iteration (IPOPT's free mode) or
    follows the monotone rule (its fixed mode).  progress_refs: (4,) the progress measures of the
    last free-mode iterations (∞ where fewer; −∞ for a start that is never free — a warm one,
    or a cold one with ``Duals.adaptive`` False: :func:`_update_barrier`).
    """

    x: jax.Array
    lam: jax.Array
    z: jax.Array
    s: jax.Array
    penalty: jax.Array
    barrier: jax.Array
    objective: jax.Array
    violation: jax.Array
    kkt_error: jax.Array
    outer: jax.Array
    iterations: jax.Array
    status: jax.Array
    eq_violation_last: jax.Array
    regularization: jax.Array
    theta_init: jax.Array
    acceptable_count: jax.Array
    halvings: jax.Array
    phase: jax.Array | int = 0
    barrier_free: jax.Array | bool = False
    progress_refs: jax.Array | None = None


class Duals(NamedTuple):
    """Where the dual variables of one instance start: a warm start from a solved neighbour.

    lam: (m_eq,) equality multipliers (a solution's ``State.lam``).  z: (m_in + 2n,) multipliers
    of ``G`` (``State.z``).  penalty: () ρ.  barrier: () the barrier μ to begin with.  An
    instance whose ``barrier`` is not > 0 (0 or NaN: :func:`cold_duals`) starts cold — λ = 0,
    ρ = ``penalty_init``, μ = ``barrier_init``, ``s = max(−G, 10⁻²)``, ``z = μ / s``; a warm
    one starts from ``lam``, ``penalty`` and μ = ``barrier`` with ``s = max(−G, min(10⁻², μ /
    z))`` and ``z = max(z, μ / s)`` (so ``s z = μ`` on the constraints that were active, as in
    IPOPT's warm start).  The shapes are the same either way: cold and warm instances share one
    compiled program.  adaptive: () under ``Settings.barrier_rule = "quality"``, whether a cold
    start begins in the quality rule's free mode (True, the default) or follows the monotone rule
    throughout (False: the same iterates as ``barrier_rule = "monotone"`` up to rounding, so one
    program solves both starts of a multi-start); a warm start is never free.
    """

    lam: jax.Array
    z: jax.Array
    penalty: jax.Array
    barrier: jax.Array
    adaptive: jax.Array | bool = True


def cold_duals(
    m_eq: int, m_G: int, batch: tuple[int, ...] = (), dtype=np.float64, adaptive: bool = True
) -> Duals:
    """:class:`Duals` that start cold, with leading axes ``batch`` (NumPy); ``adaptive``: see
    :class:`Duals`."""
    return Duals(
        lam=np.zeros((*batch, m_eq), dtype),
        z=np.zeros((*batch, m_G), dtype),
        penalty=np.zeros(batch, dtype),
        barrier=np.zeros(batch, dtype),
        adaptive=np.full(batch, adaptive, bool),
    )


def _newton_matrix(nlp: NLP, x, lam_eq, lam_in, d, JG, params, parts=None):
    """∇²(f + λ_eqᵀ c + λ_inᵀ g) + J_Gᵀ diag(d) J_G (n, n) at ``x`` (d (m_in + 2n,), J_G an
    :class:`_InequalityJacobian`); ``parts``: :func:`jaxlift.solvers.nlp.first_order`'s at ``x``."""
    m = JG.Jg.shape[0]
    if nlp.newton_matrix is not None:
        H = nlp.newton_matrix(x, 1.0, lam_eq, lam_in, d[:m], params, parts)
        return H + jnp.diag(JG.bound_weights(d))
    return hessian(nlp, x, lam_eq, lam_in, params, parts) + JG.weighted_gram(d)


def _violation(c, G):
    """max ``|c|`` and ``max(G, 0)`` (0 where both are empty)."""
    return jnp.maximum(jnp.max(jnp.abs(c), initial=0.0), jnp.max(jnp.maximum(G, 0.0), initial=0.0))


def solution_of(state: State) -> Solution:
    """The :class:`~jaxlift.solvers.nlp.Solution` of a final :class:`State` (``state`` kept in
    it)."""
    return Solution(
        x=state.x,
        objective=state.objective,
        violation=state.violation,
        iterations=state.iterations,
        status=state.status,
        lam=state.lam,
        z=state.z,
        s=state.s,
        penalty=state.penalty,
        barrier=state.barrier,
        state=state,
    )


def solve(
    nlp: NLP, x0, params, lo, hi, settings: Settings = Settings(), duals: Duals | None = None
) -> Solution:
    """Solve one instance of ``nlp`` from ``x0`` (n,) (any point) within ``lo``, ``hi`` (n,)
    (beyond ±``NO_BOUND``: none); ``params`` (any pytree of arrays, or None) goes to ``nlp``'s
    functions; ``duals``: where the multipliers start (:class:`Duals`; default cold).  Returns the
    :class:`~jaxlift.solvers.nlp.Solution`, its ``state`` the final :class:`State`.

    Under ``vmap`` (leading axes: instances) the instances are solved one after another, each as
    it would be alone (module docstring)."""
    if settings.barrier_rule not in BARRIER_RULES:
        raise ValueError(f"barrier_rule must be one of {BARRIER_RULES}, got {settings.barrier_rule!r}")
    x0 = jnp.asarray(x0)
    lo = jnp.asarray(lo, x0.dtype)
    hi = jnp.asarray(hi, x0.dtype)
    if duals is None:
        one = jax.custom_batching.sequential_vmap(
            lambda x0, params, lo, hi: _solve(nlp, x0, params, lo, hi, settings, None)
        )
        return solution_of(one(x0, params, lo, hi))
    one = jax.custom_batching.sequential_vmap(
        lambda x0, params, lo, hi, duals: _solve(nlp, x0, params, lo, hi, settings, duals)
    )
    return solution_of(one(x0, params, lo, hi, duals))


def dual_sizes(nlp: NLP, x, params) -> tuple[int, int]:
    """``(m_eq, m_G)``: the lengths of :class:`Duals` ``lam`` and ``z`` for one instance with
    variables like ``x`` (n,) and ``params`` (unbatched); m_G = m_in + 2n."""
    m_eq, m_in = sizes(nlp, x, params)
    return m_eq, m_in + 2 * x.shape[0]


def _bound_rows(lo, hi):
    """``(bounds, sign)`` for bounds ``lo``, ``hi`` (n,): ``bounds(x)`` the rows ``[lo − x, x −
    hi]`` of G (−1 where a bound is missing, beyond ±``NO_BOUND``) and ``sign`` (2n,) the
    diagonals of their Jacobians ``[−I, I]`` (0 where a bound is missing)."""
    has_lo = lo > -NO_BOUND
    has_hi = hi < NO_BOUND

    def bounds(x):
        return jnp.concatenate([jnp.where(has_lo, lo - x, -1.0), jnp.where(has_hi, x - hi, -1.0)])

    sign = jnp.concatenate([-has_lo.astype(lo.dtype), has_hi.astype(lo.dtype)])
    return bounds, sign


class _InequalityJacobian(NamedTuple):
    """``J_G = [J_g; diag(sign[:n]); diag(sign[n:])]`` (m_in + 2n, n) of ``G = [g, lo − x, x −
    hi]`` without its two diagonal blocks written out: J_g (m_in, n), sign (2n,)."""

    Jg: jax.Array
    sign: jax.Array

    def times(self, v):
        """J_G v (m_in + 2n,) for v (n,)."""
        return jnp.concatenate([self.Jg @ v, self.sign * jnp.tile(v, 2)])

    def transpose_times(self, u):
        """J_Gᵀ u (n,) for u (m_in + 2n,)."""
        m, n = self.Jg.shape
        return self.Jg.T @ u[:m] + self.sign[:n] * u[m : m + n] + self.sign[n:] * u[m + n :]

    def bound_weights(self, d):
        """The diagonal (n,) the bound rows add to J_Gᵀ diag(d) J_G, for d (m_in + 2n,)."""
        m, n = self.Jg.shape
        return self.sign[:n] ** 2 * d[m : m + n] + self.sign[n:] ** 2 * d[m + n :]

    def weighted_gram(self, d):
        """J_Gᵀ diag(d) J_G (n, n) for d (m_in + 2n,)."""
        m = self.Jg.shape[0]
        return (self.Jg.T * d[:m]) @ self.Jg + jnp.diag(self.bound_weights(d))

    def dense(self):
        """J_G written out (m_in + 2n, n)."""
        n = self.Jg.shape[1]
        return jnp.concatenate([self.Jg, jnp.diag(self.sign[:n]), jnp.diag(self.sign[n:])])


def _with_bounds(nlp: NLP, params, lo, hi):
    """``(bounds, first_order)`` of one instance with bounds ``lo``, ``hi`` (n,): ``bounds`` as
    in :func:`_bound_rows` and ``first_order(x) = (f, ∇f, c, G, J_c, J_G, parts)`` with ``G =
    [g, bounds(x)]``, J_G an :class:`_InequalityJacobian` and ``parts``
    :func:`jaxlift.solvers.nlp.first_order`'s."""
    bounds, sign = _bound_rows(lo, hi)

    def first_order_with_bounds(x):
        f, grad, c, g, Jc, Jg, parts = first_order(nlp, x, params)
        return f, grad, c, jnp.concatenate([g, bounds(x)]), Jc, _InequalityJacobian(Jg, sign), parts

    return bounds, first_order_with_bounds


def _forward_substitution(L, B, block: int = 32):
    """``L⁻¹ B`` for a lower-triangular ``L`` (n, n) and many right-hand sides ``B`` (n, m), in
    XLA's own operations: blocks of ``block`` rows (at least n / 8), each a product with the rows
    solved before it and a row-by-row substitution (one loop).  Not LAPACK's ``trsm``: with many
    right-hand sides OpenBLAS may split it over its threads, or not, depending on what else runs,
    and the last bits then depend on the load (the former way, one ``trsv`` per column under
    ``lax.map``, was deterministic but ~4× slower: 0.88 vs 0.23 ms for the lifting NLP's 186 × 186
    and 66 columns, since blocks of columns become matrix products)."""
    n = L.shape[0]
    block = max(block, -(-n // 8))
    X = jnp.zeros_like(B)
    for start in range(0, n, block):
        rows = slice(start, min(start + block, n))
        R = B[rows] - L[rows, :start] @ X[:start]
        D = L[rows, rows]

        def substitute(i, Y, R=R, D=D):
            return Y.at[i].set((R[i] - D[i] @ Y) / D[i, i])

        X = X.at[rows].set(jax.lax.fori_loop(0, R.shape[0], substitute, jnp.zeros_like(R)))
    return X


def _regularized_cholesky(W, delta_last, model_good, growth: float = 8.0):
    """``(δ, L)``: the first δ that makes ``W + δ I`` positive definite, and the lower Cholesky
    factor (NaN if none did up to ~1e12: 24 tries at ×8).  Where the last Newton step was taken whole
    (``model_good``): 0, then ``max(1e-8, δ_last / 3)`` growing ×``growth`` (IPOPT's inertia
    correction, Wächter & Biegler 2006, §3.1, which grows ×8); where the line search had to cut
    it: ``max(1e-4, δ_last)`` growing ×``growth`` (the quadratic model was poor: keep the damping,
    as a Levenberg-Marquardt or trust-region rule would).  On the lifting NLP's default
    configuration the paper's task and 8 varied ones took 4004 iterations in all with this rule,
    4510 with the former one (δ_last / 4, 0 below 1e-8, then ×10), 3107 with IPOPT's alone, which
    stalled on a task of the small configuration; growing ×2 instead of ×8: 3343 on those 9 but
    2 of 64 at the iteration limit: too small a δ takes several refactorisations per iteration,
    too large a one shortens the steps."""
    eye = jnp.eye(W.shape[0], dtype=W.dtype)
    tries = 1 + int(np.ceil(20.0 / np.log10(growth)))  # 1e-8 · growth^(tries − 2) ≳ 1e12
    start = jnp.where(model_good, 0.0, jnp.maximum(1e-4, delta_last))
    second = jnp.where(model_good, jnp.maximum(1e-8, delta_last / 3.0), growth * start)

    def not_definite(carry):
        _, L, k = carry
        return ~jnp.all(jnp.isfinite(L)) & (k < tries)

    def grow(carry):
        delta, _, k = carry
        delta = jnp.where(k == 0, start, jnp.where(k == 1, second, growth * delta))
        return delta, jnp.linalg.cholesky(W + delta * eye), k + 1

    zero = jnp.zeros((), W.dtype)
    delta, L, _ = jax.lax.while_loop(not_definite, grow, (zero, jnp.full_like(W, jnp.nan), 0))
    return delta, L


class _Instance(NamedTuple):
    """What every step of one instance's solve shares, fixed for the solve (closed over, not
    carried by the loop).

    nlp, params, settings: the problem and the knobs.  n: the number of variables.  bounds: x ↦
    G's bound rows (2n,) (:func:`_bound_rows`).  first_order: x ↦ :func:`_with_bounds`' tuple of
    the equalities c themselves.  preconditioned: whether an equality preconditioner L is carried
    (``Settings.equality_scaling`` set; L = I where ``scaling_on`` is False).  newton_possible:
    whether a Newton phase can happen (``Settings.newton_barrier`` set and m_eq > 0).
    scaling_on: () whether this instance's equalities are preconditioned (decided at x0; None when
    not ``preconditioned``).  constraint_rows: (m_in + 2n,) which rows of G are constraints (False:
    a missing bound's row).
    """

    nlp: NLP
    params: object
    settings: Settings
    n: int
    bounds: Callable
    first_order: Callable
    preconditioned: bool
    newton_possible: bool
    scaling_on: jax.Array | None
    constraint_rows: jax.Array


class _Carry(NamedTuple):
    """The loop's carry.  state: the :class:`State`.  first: :func:`_with_bounds`' tuple at
    ``state.x`` with the equalities in L's terms (c̃, J̃c).  kkt_multipliers: (m_eq,) the KKT
    multipliers of c the last convergence test used.  L_eq: (m_eq, m_eq) the equality
    preconditioner L.  (The last two None where the instance carries no L.)"""

    state: State
    first: tuple
    kkt_multipliers: jax.Array | None = None
    L_eq: jax.Array | None = None


class _Direction(NamedTuple):
    """An iteration's Newton step (:func:`_newton_direction`) and what the line search reuses.

    rho: () the ρ of the matrix (ρ' in the Newton phase).  lam_shift: (m_eq,) λ + ρ c̃.  sigma,
    r_g, r_s: (m_G,) z / s, G + s and s z − μ.  delta: () δ.  L: (n, n) the Cholesky factor of
    ``W + ρ J̃ᵀJ̃ + δI``.  L_S: (m_eq, m_eq) that of the Schur complement (the identity outside
    the Newton phase; None where there is no Newton phase).  dx_free: (n,) the inner problem's
    step H⁻¹ rhs.  dx (n,), dlam (m_eq,), ds, dz (m_G,): the step.  tau: () the fraction to the
    boundary.  alpha_p, alpha_d: () the largest steps of s and of z it allows.  mu: () the barrier
    μ the step is for (the state's, or the quality function's: :func:`_quality_barrier`).
    """

    rho: jax.Array
    lam_shift: jax.Array
    sigma: jax.Array
    r_g: jax.Array
    r_s: jax.Array
    delta: jax.Array
    L: jax.Array
    L_S: jax.Array | None
    dx_free: jax.Array
    dx: jax.Array
    dlam: jax.Array
    ds: jax.Array
    dz: jax.Array
    tau: jax.Array
    alpha_p: jax.Array
    alpha_d: jax.Array
    mu: jax.Array


class _Merit(NamedTuple):
    """The line search's filter at the current iterate (:func:`_line_search`).

    newton: () in the Newton phase.  lam, rho, mu: () / (m_eq,) the λ, ρ and μ of the barrier
    function φ.  theta0, phi0: () θ and φ at the iterate.  slope: () φ's directional derivative
    along the step.  small: () θ is small enough for Armijo on φ.
    """

    newton: jax.Array
    lam: jax.Array
    rho: jax.Array
    mu: jax.Array
    theta0: jax.Array
    phi0: jax.Array
    slope: jax.Array
    small: jax.Array


class _Step(NamedTuple):
    """The step the line search took: dx (n,), dlam (m_eq,), ds, dz (m_G,) (second-order
    corrected or not), alpha: () its length (0 when not finite), alpha_d: () the duals' length,
    finite: () whether it was finite, tried: () the step lengths tried after the whole step."""

    dx: jax.Array
    dlam: jax.Array
    ds: jax.Array
    dz: jax.Array
    alpha: jax.Array
    alpha_d: jax.Array
    finite: jax.Array
    tried: jax.Array


def _scaled(inst: _Instance, c, L):
    """c̃ = L⁻¹ c (the identity without a preconditioner); c (m_eq,) or J_c (m_eq, n)."""
    return jax.scipy.linalg.solve_triangular(L, c, lower=True) if inst.preconditioned else c


def _unscaled(inst: _Instance, c_scaled, L):
    """c = L c̃."""
    return L @ c_scaled if inst.preconditioned else c_scaled


def _multiplier_of_c(inst: _Instance, lam_scaled, L):
    """The multiplier of ``c`` that one of ``c̃`` stands for: L⁻ᵀ λ̃."""
    if not inst.preconditioned:
        return lam_scaled
    return jax.scipy.linalg.solve_triangular(L, lam_scaled, lower=True, trans=1)


def _with_equalities(first, c, Jc):
    """``first`` (:func:`_with_bounds`'s tuple) with the equalities and their Jacobian replaced."""
    f, grad, _, G, _, JG, parts = first
    return f, grad, c, G, Jc, JG, parts


def _scaled_equalities(inst: _Instance, raw, L):
    """``(c̃, J̃c)``: the equalities of ``raw`` (:func:`_with_bounds`'s tuple) and their Jacobian
    in ``L``'s terms."""
    return _scaled(inst, raw[2], L), _scaled(inst, raw[4], L)


def _scale_first_order(inst: _Instance, raw, L):
    return _with_equalities(raw, *_scaled_equalities(inst, raw, L))


def _kkt_errors(grad, G, Jc, JG, nu, z, s, mus, eq_error):
    """The KKT errors at each barrier value in ``mus`` (dual and complementarity scaled as IPOPT
    does) with equality multipliers ``nu`` (of the c the solver works on) and ``eq_error`` (0, or
    ``‖c‖∞`` where the equalities are part of the Newton system); the dual residual is computed
    once."""
    dual = grad + Jc.T @ nu + JG.transpose_times(z)
    scale = jnp.maximum(100.0, jnp.mean(jnp.abs(z))) / 100.0
    base = jnp.maximum(jnp.max(jnp.abs(dual)) / scale, jnp.max(jnp.abs(G + s)))
    base = jnp.maximum(base, eq_error)
    return [jnp.maximum(base, jnp.max(jnp.abs(s * z - mu)) / scale) for mu in mus]


def _schur_factor(L, Jc):
    """The Cholesky factor of the Schur complement ``S = J̃ H⁻¹ J̃ᵀ`` (m_eq, m_eq), H = L Lᵀ (n, n),
    J̃ = ``Jc`` (m_eq, n) (ridged by 1e-8 of its mean diagonal where it does not factor)."""
    A = _forward_substitution(L, Jc.T)  # L⁻¹ J̃ᵀ
    S = A.T @ A
    L_S = jnp.linalg.cholesky(S)
    ridge = 1e-8 * jnp.trace(S) / S.shape[0] * jnp.eye(S.shape[0], dtype=S.dtype)
    return jnp.where(jnp.all(jnp.isfinite(L_S)), L_S, jnp.linalg.cholesky(S + ridge))


def _constrained(L, L_S, Jc, free, c_target):
    """``(dx, dλ)`` solving ``[H J̃ᵀ; J̃ 0] [dx; dλ] = [rhs; −c_target]`` from the factors of H
    (``L``) and of the Schur complement (``L_S``); ``free``: H⁻¹ rhs (n,)."""
    dlam = jax.scipy.linalg.cho_solve((L_S, True), Jc @ free + c_target)
    return free - jax.scipy.linalg.cho_solve((L, True), Jc.T @ dlam), dlam


def _dual_step(JG, sigma, z, s, r_g, r_s, dx):
    """``(ds, dz)`` (m_G,) of the primal step ``dx`` (n,), eliminated from the Newton system."""
    JG_dx = JG.times(dx)
    return -r_g - JG_dx, sigma * JG_dx + (z * r_g - r_s) / s


def _max_step(tau, v, dv):
    """The largest step in (0, 1] along ``dv`` that keeps ``v`` > 0 by the fraction ``tau``."""
    ratio = jnp.where(dv < 0.0, -tau * v / jnp.where(dv < 0.0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def _newton_direction(inst: _Instance, state: State, first, L_eq, newton) -> _Direction:
    """The Newton step of the barrier problem at ``state`` (``first`` its :func:`_with_bounds`'
    tuple in L's terms): of the inner problem in the augmented-Lagrangian phase, with the
    equalities' multipliers in the Newton phase (``newton``; module docstring).  Under
    ``Settings.barrier_rule = "quality"`` in free mode the step's μ is chosen here
    (:func:`_quality_barrier`): the step is affine in μ, the step of μ = 0 plus μ times that of a
    unit barrier, both from the one factorisation."""
    settings = inst.settings
    f, grad, c, G, Jc, JG, parts = first
    x, s, z, lam = state.x, state.s, state.z, state.lam
    rho, mu = state.penalty, state.barrier
    m_g = G.shape[0] - 2 * inst.n
    # Newton phase: lam are the multipliers themselves (of c̃), else the AL's estimates
    rho = jnp.where(newton, jnp.maximum(rho, settings.newton_penalty), rho)
    lam_shift = lam + rho * c
    sigma = z / s
    hessian_multipliers = _multiplier_of_c(inst, jnp.where(newton, lam, lam_shift), L_eq)
    W = _newton_matrix(inst.nlp, x, hessian_multipliers, z[:m_g], sigma, JG, inst.params, parts)
    W = W + rho * Jc.T @ Jc
    r_g = G + s
    quality = settings.barrier_rule == "quality"
    # the same right-hand side in both phases: in the Newton phase ρ J̃ᵀ (J̃ dx + c̃) = 0,
    # added to the first block row, augments the matrix by ρ J̃ᵀJ̃ without changing the step
    dual_residual = grad + Jc.T @ lam_shift + JG.transpose_times(z)
    r_s = s * z - (0.0 if quality else mu)
    rhs = -dual_residual - JG.transpose_times((z * r_g - r_s) / s)

    # in the Newton phase IPOPT's rule throughout (δ = 0 first): its cut steps come from the
    # curvature of c, not from a poor quadratic model
    delta, L = _regularized_cholesky(
        W, state.regularization, (state.halvings == 0) | newton, settings.regularization_growth
    )
    # the inner problem's steps H⁻¹ rhs (the AL's), then with the equalities in the Newton phase
    frees = [jax.scipy.linalg.cho_solve((L, True), rhs)]
    targets = [c]
    if quality:  # the step per unit μ: rhs gains −μ J_Gᵀ s⁻¹, the equalities' target none
        frees.append(jax.scipy.linalg.cho_solve((L, True), -JG.transpose_times(1.0 / s)))
        targets.append(jnp.zeros_like(c))

    def newton_branch():
        L_S = _schur_factor(L, Jc)
        pairs = zip(frees, targets, strict=True)
        return L_S, [_constrained(L, L_S, Jc, free, target) for free, target in pairs]

    if inst.newton_possible:
        al_branch = (jnp.eye(c.shape[0], dtype=x.dtype), [(free, jnp.zeros_like(c)) for free in frees])
        L_S, steps = jax.lax.cond(newton, newton_branch, lambda: al_branch)
    else:
        L_S, steps = None, [(free, jnp.zeros_like(c)) for free in frees]
    dx, dlam = steps[0]
    dx_free = frees[0]
    ds, dz = _dual_step(JG, sigma, z, s, r_g, r_s, dx)
    if quality:
        dx_unit, dlam_unit = steps[1]
        ds_unit = -JG.times(dx_unit)
        dz_unit = sigma * JG.times(dx_unit) + 1.0 / s
        free_mode = state.barrier_free & (state.phase == 0)  # the AL phase: the inner problem's KKT
        free_tau = jnp.maximum(settings.boundary_fraction, 1.0 - state.kkt_error)
        real = inst.constraint_rows
        primal_sq = jnp.sum(jnp.where(real, r_g, 0.0) ** 2)
        steps_of_mu = (ds, dz, ds_unit, dz_unit)
        dual_sq = dual_residual @ dual_residual / x.shape[0]
        mu_quality = _quality_barrier(settings, s, z, real, steps_of_mu, dual_sq, primal_sq, free_tau)
        if inst.newton_possible:  # no lower than the switch's (module docstring, "Barrier rules")
            mu_quality = jnp.maximum(mu_quality, settings.newton_barrier)
        mu = jnp.where(free_mode, mu_quality, mu)
        dx, dlam, ds, dz = dx + mu * dx_unit, dlam + mu * dlam_unit, ds + mu * ds_unit, dz + mu * dz_unit
        dx_free = dx_free + mu * frees[1]
        r_s = s * z - mu
    tau = jnp.maximum(settings.boundary_fraction, 1.0 - mu)
    if quality:
        tau = jnp.where(free_mode, free_tau, tau)
    alpha_p = _max_step(tau, s, ds)
    alpha_d = _max_step(tau, z, dz)
    return _Direction(
        rho, lam_shift, sigma, r_g, r_s, delta, L, L_S, dx_free, dx, dlam, ds, dz, tau, alpha_p, alpha_d, mu
    )


# IPOPT's quality-function oracle (its defaults): σ in [1e-6, 100], golden sections to a width of
# 1 % of the upper end, 8 at most; μ at most 1000 × the first mean complementarity
_SIGMA_MIN, _SIGMA_MAX = 1e-6, 100.0
_SECTION_TOL, _SECTION_STEPS = 1e-2, 8
_BARRIER_MAX_FACTOR = 1e3
_GOLDEN = (3.0 - 5.0**0.5) / 2.0
# IPOPT's "kkt-error" globalisation: the free mode holds while the progress measure falls below
# 0.9999 × one of the last 4; the fixed mode starts from 0.8 × the mean complementarity
_PROGRESS_FACTOR, _PROGRESS_REFS, _FIXED_FACTOR = 0.9999, 4, 0.8


def _barrier_max(settings: Settings) -> float:
    """The quality rule's largest μ: 1000 × the mean complementarity of a cold start (s z = μ₀)."""
    return _BARRIER_MAX_FACTOR * settings.barrier_init


def _mean_complementarity(s, z, real):
    """mean(s z) over the rows of G that are constraints (``real``; 1 where there are none)."""
    return jnp.where(jnp.any(real), jnp.sum(jnp.where(real, s * z, 0.0)) / jnp.maximum(jnp.sum(real), 1), 1.0)


def _golden_section(quality: Callable, lo, up):
    """The σ in [``lo``, ``up``] of the lowest ``quality(σ)`` that IPOPT's golden-section search
    finds: at most ``_SECTION_STEPS`` sections while the bracket is wider than ``_SECTION_TOL`` ×
    its upper end, then the better inner point, or an end the search never moved if lower."""
    g = _GOLDEN

    def wide(carry):
        lo, up, _, _, _, _, k = carry
        return (up - lo >= _SECTION_TOL * up) & (k < _SECTION_STEPS)

    def section(carry):
        lo, up, m1, m2, q1, q2, k = carry
        right = q1 > q2  # the minimum lies right of m1
        lo, up = jnp.where(right, m1, lo), jnp.where(right, up, m2)
        new = jnp.where(right, lo + (1.0 - g) * (up - lo), lo + g * (up - lo))
        q_new = quality(new)
        m1, m2, q1, q2 = (
            jnp.where(right, m2, new),
            jnp.where(right, new, m1),
            jnp.where(right, q2, q_new),
            jnp.where(right, q_new, q1),
        )
        return lo, up, m1, m2, q1, q2, k + 1

    m1, m2 = lo + g * (up - lo), lo + (1.0 - g) * (up - lo)
    lo_end, up_end, m1, m2, q1, q2, _ = jax.lax.while_loop(
        wide, section, (lo, up, m1, m2, quality(m1), quality(m2), jnp.asarray(0))
    )
    best, q_best = jnp.where(q1 < q2, m1, m2), jnp.minimum(q1, q2)
    end = jnp.where(up_end == up, up, lo)
    unmoved = (up_end == up) | (lo_end == lo)
    return jnp.where(unmoved & (quality(end) < q_best), end, best)


def _quality_barrier(settings: Settings, s, z, real, steps, dual_sq, primal_sq, tau):
    """IPOPT's quality-function oracle: μ = σ · mean(s z) with σ minimising the linearised KKT
    error after the step of that μ, ``q(σ) = (1 − α_d)² ‖∇L‖² / n + (1 − α_p)² ‖G + s‖² / m +
    ‖(s + α_p ds)(z + α_d dz)‖² / m`` (α_p, α_d the fractions to the boundary ``tau`` of the step,
    m the rows of G that are constraints, ``real`` (m_G,)), searched above 1 where q falls there,
    else below (:func:`_golden_section`), μ within [``barrier_min``, 1000 × ``barrier_init``] (the
    mean complementarity of a cold start, s z = μ₀).  steps: (ds, dz) of μ = 0 and per unit μ
    (m_G,); dual_sq: ‖∇L‖² / n (the inner problem's Lagrangian); primal_sq: ‖G + s‖² (real rows)."""
    ds0, dz0, ds1, dz1 = steps
    n_real = jnp.maximum(jnp.sum(real), 1)
    average = _mean_complementarity(s, z, real)
    mu_max = _barrier_max(settings)

    def quality(sigma):
        mu = sigma * average
        ds = jnp.where(real, ds0 + mu * ds1, 0.0)
        dz = jnp.where(real, dz0 + mu * dz1, 0.0)
        alpha_p, alpha_d = _max_step(tau, s, ds), _max_step(tau, z, dz)
        complementarity = jnp.where(real, (s + alpha_p * ds) * (z + alpha_d * dz), 0.0)
        return (
            (1.0 - alpha_d) ** 2 * dual_sq
            + (1.0 - alpha_p) ** 2 * primal_sq / n_real
            + complementarity @ complementarity / n_real
        )

    below = 1.0 - max(1e-4, _SECTION_TOL)
    upward = quality(below) > quality(1.0)
    lo_down = jnp.maximum(_SIGMA_MIN, settings.barrier_min / average)
    lo = jnp.where(upward, 1.0, lo_down)
    up_down = jnp.minimum(jnp.maximum(lo_down, below), mu_max / average)
    up = jnp.where(upward, jnp.minimum(_SIGMA_MAX, mu_max / average), up_down)
    sigma = jnp.where(lo >= up, jnp.where(upward, up, lo), _golden_section(quality, lo, up))
    return jnp.clip(sigma * average, settings.barrier_min, mu_max)


def _barrier_function(merit: _Merit, f, c, s):
    """φ: AL phase ``f + λᵀc̃ + ½ρ‖c̃‖² − μ Σ log s``, Newton phase ``f − μ Σ log s``."""
    penalty_terms = jnp.where(merit.newton, 0.0, merit.lam @ c + 0.5 * merit.rho * (c @ c))
    return f + penalty_terms - merit.mu * jnp.sum(jnp.log(s))


def _infeasibility(newton, c_raw, r_g):
    """θ: AL phase ``‖G + s‖₁``, Newton phase ``‖c‖₁ + ‖G + s‖₁``."""
    return jnp.sum(jnp.abs(r_g)) + jnp.where(newton, jnp.sum(jnp.abs(c_raw)), 0.0)


def _accepted(merit: _Merit, alpha, theta, phi):
    """Whether a trial point with θ ``theta`` and φ ``phi`` at step length ``alpha`` passes the
    filter holding only the current iterate (Armijo on φ near feasibility; in the Newton phase
    under IPOPT's switching condition)."""
    armijo = phi <= merit.phi0 + 1e-4 * alpha * merit.slope
    filter_ok = (theta <= (1.0 - 1e-5) * merit.theta0) | (phi <= merit.phi0 - 1e-5 * merit.theta0)
    switching = alpha * jnp.maximum(-merit.slope, 0.0) ** 2.3 > merit.theta0**1.1
    ok = jnp.where(merit.small & (merit.slope < 0.0) & (switching | ~merit.newton), armijo, filter_ok)
    theta_ok = theta <= jnp.maximum(1e4, 10.0 * merit.theta0)
    return ok & jnp.isfinite(theta) & jnp.isfinite(phi) & theta_ok


def _trial(inst: _Instance, state: State, L_eq, merit: _Merit, dx, ds, alpha):
    """``(θ, φ, c̃)`` at ``x + α dx``, ``s + α ds``."""
    xt = state.x + alpha * dx
    ft, ct, gt = values(inst.nlp, xt, inst.params)
    Gt = jnp.concatenate([gt, inst.bounds(xt)])
    st = state.s + alpha * ds
    ct_scaled = _scaled(inst, ct, L_eq)
    return _infeasibility(merit.newton, ct, Gt + st), _barrier_function(merit, ft, ct_scaled, st), ct_scaled


def _second_order_correction(inst: _Instance, state: State, first, L_eq, d: _Direction, merit, alpha0, c1):
    """IPOPT's second-order correction of a rejected whole step ``alpha0`` that raised θ (c̃ at it
    ``c1``): the same matrices, the equalities' right-hand side ``α c̃(x) + c̃(x + α dx)``, so that
    the step follows their curvature (the Maratos effect).  Returns ``(accepted, dx, dλ, ds, dz,
    α, φ)`` of the corrected step."""
    c, Jc, JG = first[2], first[4], first[5]
    # the first block row carries ρ' J̃ᵀ × the target (the augmentation): ρ' J̃ᵀ c_soc
    c_soc = alpha0 * c + c1
    free = d.dx_free - jax.scipy.linalg.cho_solve((d.L, True), d.rho * (Jc.T @ (c_soc - c)))
    dx_c, dlam_c = _constrained(d.L, d.L_S, Jc, free, c_soc)
    ds_c, dz_c = _dual_step(JG, d.sigma, state.z, state.s, d.r_g, d.r_s, dx_c)
    alpha_c = _max_step(d.tau, state.s, ds_c)
    theta_c, phi_c, _ = _trial(inst, state, L_eq, merit, dx_c, ds_c, alpha_c)
    ok = _accepted(merit, alpha0, theta_c, phi_c) & jnp.all(jnp.isfinite(dx_c))
    return ok, dx_c, dlam_c, ds_c, dz_c, alpha_c, phi_c


def _line_search(inst: _Instance, state: State, first, L_eq, newton, d: _Direction) -> _Step:
    """The step length: the whole step, in the Newton phase its second-order correction, then
    halvings one after another (the last if none is acceptable), each tested by :func:`_accepted`
    (θ and φ as :func:`_infeasibility` and :func:`_barrier_function`)."""
    settings = inst.settings
    f, grad, c, G, Jc, JG, parts = first
    s, lam, mu = state.s, state.lam, state.barrier
    theta0 = _infeasibility(newton, _unscaled(inst, c, L_eq), d.r_g)
    merit = _Merit(newton, lam, d.rho, mu, theta0, None, None, None)
    phi0 = _barrier_function(merit, f, c, s)
    slope = (grad + jnp.where(newton, 0.0, 1.0) * (Jc.T @ d.lam_shift)) @ d.dx - mu * jnp.sum(d.ds / s)
    alphas = d.alpha_p * 0.5 ** jnp.arange(settings.line_search_steps, dtype=state.x.dtype)
    scale_theta = jnp.maximum(1.0, state.theta_init)
    small = theta0 <= jnp.where(newton, 1e-4, 1e-6) * scale_theta
    merit = merit._replace(phi0=phi0, slope=slope, small=small)

    def search(carry):
        k, _, _ = carry
        theta, phi, _ = _trial(inst, state, L_eq, merit, d.dx, d.ds, alphas[k])
        return k + 1, _accepted(merit, alphas[k], theta, phi), phi

    theta1, phi1, c1 = _trial(inst, state, L_eq, merit, d.dx, d.ds, alphas[0])
    whole = _accepted(merit, alphas[0], theta1, phi1)
    corrected, alpha_c = jnp.asarray(False), alphas[0]
    with_correction = inst.newton_possible and settings.second_order_correction
    if with_correction:

        def no_correction():
            return jnp.asarray(False), d.dx, d.dlam, d.ds, d.dz, alphas[0], phi1

        soc = newton & ~whole & (theta1 >= theta0) & jnp.isfinite(theta1)
        corrected, dx_c, dlam_c, ds_c, dz_c, alpha_c, phi_c = jax.lax.cond(
            soc,
            lambda: _second_order_correction(inst, state, first, L_eq, d, merit, alphas[0], c1),
            no_correction,
        )
    tried, _, phi_step = jax.lax.while_loop(
        lambda carry: ~carry[1] & (carry[0] < settings.line_search_steps),
        search,
        (jnp.asarray(1), whole | corrected, phi1),
    )
    dx, dlam, ds, dz, alpha_d = d.dx, d.dlam, d.ds, d.dz, d.alpha_d
    if with_correction:
        dx, dlam, ds, dz = (
            jnp.where(corrected, a, b) for a, b in ((dx_c, dx), (dlam_c, dlam), (ds_c, ds), (dz_c, dz))
        )
        alpha_d = jnp.where(corrected, _max_step(d.tau, state.z, dz_c), alpha_d)
        phi_step = jnp.where(corrected, phi_c, phi_step)
    finite = jnp.all(jnp.isfinite(dx)) & jnp.isfinite(phi_step)
    alpha = jnp.where(finite, jnp.where(corrected, alpha_c, alphas[tried - 1]), 0.0)
    return _Step(dx, dlam, ds, dz, alpha, alpha_d, finite, tried)


def _take_step(inst: _Instance, state: State, L_eq, step: _Step):
    """``(x, s, z, λ_step, raw, first)`` after ``step``: ``raw`` the new point's
    :func:`_with_bounds` tuple, ``first`` that in L's terms; the slacks no smaller than the
    constraints allow, the duals within IPOPT's safeguard band."""
    x_new = state.x + step.alpha * step.dx
    s_new = state.s + step.alpha * step.ds
    z_new = state.z + jnp.where(step.finite, step.alpha_d, 0.0) * step.dz
    lam_step = state.lam + step.alpha * jnp.where(step.finite, step.dlam, 0.0)
    raw_new = inst.first_order(x_new)
    first_new = _scale_first_order(inst, raw_new, L_eq)
    G_n = first_new[3]
    mu = state.barrier
    s_new = jnp.maximum(s_new, jnp.maximum(-G_n, 1e-14))
    z_new = jnp.clip(z_new, mu / (1e10 * s_new), 1e10 * mu / s_new)
    return x_new, s_new, z_new, lam_step, raw_new, first_new


def _kkt_at(inst: _Instance, state: State, L_eq, newton, lam_step, raw_new, first_new, z_new, s_new):
    """``(error_μ, error_0, kkt_multipliers, violation)`` at the new point: the KKT errors at μ
    and of the original problem (μ = 0; its equality multipliers are λ + ρc in the AL phase, the
    Newton step's in the Newton phase), the multipliers of c that test used and the violation."""
    _, grad_n, c_n, G_n, Jc_n, JG_n, _ = first_new
    nu = jnp.where(newton, lam_step, state.lam + state.penalty * c_n)
    eq_error = jnp.where(newton, jnp.max(jnp.abs(raw_new[2]), initial=0.0), 0.0)
    error_mu, error_0 = _kkt_errors(grad_n, G_n, Jc_n, JG_n, nu, z_new, s_new, (state.barrier, 0.0), eq_error)
    kkt_multipliers = _multiplier_of_c(inst, nu, L_eq)
    return error_mu, error_0, kkt_multipliers, _violation(raw_new[2], G_n)


def _update_barrier(settings: Settings, state: State, error_mu, progress, s, z, real):
    """``(done, μ, barrier_free, progress_refs)``: whether the barrier problem is solved for μ
    (``state.barrier``, the step's), and the next μ: decreased by the Fiacco-McCormick rule where
    it is solved; or, before the first Newton phase, by ``Settings.barrier_rule``:

    * ``"loqo"``: LOQO's centrality rule at the new point ``s``, ``z`` (m_G,) (``real``: the rows
      that are constraints, not missing bounds): μ = σ · mean(s z), σ = 0.1 · min(0.05 (1 − ξ) / ξ,
      2)³, ξ = min(s z) / mean(s z), within [barrier_min, barrier_init];
    * ``"quality"`` (before the first Newton phase): IPOPT's adaptive rule with its "kkt-error"
      globalisation.  In free mode :func:`_quality_barrier` chooses the next step's μ; the mode
      holds while ``progress`` (the new point's max(KKT error, violation)) is ≤ 0.9999 × one of
      the last 4 free-mode values (``progress_refs``), else the fixed mode starts from μ = 0.8 ·
      mean(s z) and follows the monotone rule until the progress test passes again."""
    mu = state.barrier
    done = error_mu <= settings.barrier_kappa * mu
    mu_next = jnp.maximum(
        settings.barrier_min, jnp.minimum(settings.barrier_factor * mu, mu**settings.barrier_power)
    )
    mu_next = jnp.where(done, mu_next, mu)
    before_newton = state.phase == 0
    barrier_free, refs = state.barrier_free, state.progress_refs
    if settings.barrier_rule == "loqo":
        any_real = jnp.any(real)  # none: no inequality, no bound; μ plays no part
        mean = _mean_complementarity(s, z, real)
        xi = jnp.min(jnp.where(real, s * z, jnp.inf)) / mean
        sigma = 0.1 * jnp.minimum(0.05 * (1.0 - xi) / xi, 2.0) ** 3
        loqo = jnp.clip(sigma * mean, settings.barrier_min, settings.barrier_init)
        mu_next = jnp.where(before_newton & any_real, loqo, mu_next)
    if settings.barrier_rule == "quality":
        sufficient = progress <= _PROGRESS_FACTOR * jnp.max(refs)
        next_free = sufficient & before_newton & jnp.any(real)
        fixed = _FIXED_FACTOR * _mean_complementarity(s, z, real)
        fixed = jnp.clip(fixed, settings.barrier_min, _barrier_max(settings))
        leaving = barrier_free & ~next_free & before_newton
        mu_next = jnp.where(next_free, mu, jnp.where(leaving, fixed, mu_next))
        refs = jnp.where(next_free, jnp.append(refs[1:], progress), refs)
        barrier_free = next_free
    return done, mu_next, barrier_free, refs


def _update_multipliers(settings: Settings, state: State, newton, barrier_done, error_mu, lam_step, c_n):
    """``(λ, ρ, ‖c̃‖ at the update, updates, updated)``: where the augmented-Lagrangian
    subproblem is solved to a tolerance that follows ‖c̃‖ (``c_n`` at the new point), λ ← λ + ρc̃
    and, where ‖c̃‖ did not shrink enough, ρ grows; in the Newton phase λ is the step's."""
    rho = state.penalty
    c_norm = jnp.max(jnp.abs(c_n), initial=0.0)
    omega = jnp.maximum(settings.tol_stationarity, 0.1 * jnp.minimum(1.0, c_norm))
    updated = (barrier_done | (error_mu <= omega)) & ~newton
    lam_next = jnp.clip(state.lam + rho * c_n, -settings.multiplier_max, settings.multiplier_max)
    grow_rho = (c_norm > settings.shrink * state.eq_violation_last) & (c_norm > settings.tol_violation)
    rho_next = jnp.where(grow_rho, jnp.minimum(rho * settings.penalty_factor, settings.penalty_max), rho)
    lam = jnp.where(updated, lam_next, jnp.where(newton, lam_step, state.lam))
    rho = jnp.where(updated, rho_next, rho)
    eq_last = jnp.where(updated, c_norm, state.eq_violation_last)
    return lam, rho, eq_last, state.outer + updated, updated


def _refactor_equalities(inst: _Instance, raw_new, first_new, L_eq, lam, eq_last, refactor_now):
    """``(L, λ, first, ‖c̃‖)`` with the preconditioner refactored at the new point where
    ``refactor_now`` (the metric follows J_c; the multipliers of c kept, λ̃ ← L_newᵀ L⁻ᵀ λ̃, and
    ‖c̃‖ of the growth rule re-measured)."""

    # only what L changes passes through the cond: its outputs are copied
    def refactor():
        L_new = _equality_scaling(raw_new[4], inst.settings.equality_scaling)
        c_new, Jc_new = _scaled_equalities(inst, raw_new, L_new)
        lam_new = L_new.T @ _multiplier_of_c(inst, lam, L_eq)
        return L_new, lam_new, c_new, Jc_new, jnp.max(jnp.abs(c_new), initial=0.0)

    L_eq, lam, c_new, Jc_new, eq_last = jax.lax.cond(
        refactor_now, refactor, lambda: (L_eq, lam, first_new[2], first_new[4], eq_last)
    )
    return L_eq, lam, _with_equalities(first_new, c_new, Jc_new), eq_last


def _switch_phase(
    inst: _Instance, state: State, newton, lam, rho, mu, violation, delta, kkt_multipliers, L_eq, c
):
    """``(λ, phase)``: into the Newton phase with the KKT multipliers just tested (in the current
    L's terms) where the switch's conditions hold; out of it when δ runs away, with λ such that λ
    + ρc̃ (``c`` c̃ at the new point) are its multipliers."""
    settings, phase = inst.settings, state.phase
    if not inst.newton_possible:
        return lam, phase
    near = (mu <= settings.newton_barrier) & (violation <= settings.newton_violation)
    near = near & (delta <= settings.newton_start_regularization)
    to_newton = (phase % 2 == 0) & (phase < 2 * settings.newton_tries) & near
    back = newton & ((delta > settings.newton_fallback) | ~jnp.all(jnp.isfinite(lam)))
    lam_newton = L_eq.T @ kkt_multipliers if inst.preconditioned else kkt_multipliers
    lam_back = jnp.where(jnp.all(jnp.isfinite(lam)), lam - rho * c, 0.0)
    lam = jnp.where(to_newton, lam_newton, jnp.where(back, lam_back, lam))
    return lam, jnp.where(to_newton | back, phase + 1, phase)


def _status(settings: Settings, state: State, f, x, violation, error_0, rho, mu, iterations):
    """``(status, acceptable_count)`` after an iteration: non-finite, converged (or at the
    acceptable level for ``acceptable_iterations`` in a row), infeasible (ρ and μ at their limits,
    still violated), at the iteration limit, or running."""
    finite = jnp.isfinite(f) & jnp.all(jnp.isfinite(x)) & jnp.isfinite(violation)
    feasible = violation <= settings.tol_violation
    acceptable = jnp.where(feasible & (error_0 <= settings.tol_acceptable), state.acceptable_count + 1, 0)
    converged = feasible & (
        (error_0 <= settings.tol_stationarity) | (acceptable >= settings.acceptable_iterations)
    )
    stuck = (
        (rho >= settings.penalty_max) & (mu <= settings.barrier_min) & (violation > settings.tol_violation)
    )
    status = jnp.select(
        [~finite, converged, stuck, iterations >= settings.max_iterations],
        [_NON_FINITE, _CONVERGED, _INFEASIBLE, _ITERATION_LIMIT],
        _RUNNING,
    )
    return status, acceptable


def _step(inst: _Instance, carry: _Carry) -> _Carry:
    """One iteration: the Newton direction, the line search, the new point and its KKT errors,
    the barrier and multiplier updates, the preconditioner, the phase switch, the status."""
    state, first, _, L_eq = carry
    newton = state.phase % 2 == 1
    d = _newton_direction(inst, state, first, L_eq, newton)
    state = state._replace(barrier=d.mu)
    step = _line_search(inst, state, first, L_eq, newton, d)
    x_new, s_new, z_new, lam_step, raw_new, first_new = _take_step(inst, state, L_eq, step)
    error_mu, error_0, kkt_multipliers, violation = _kkt_at(
        inst, state, L_eq, newton, lam_step, raw_new, first_new, z_new, s_new
    )
    barrier_done, mu, barrier_free, progress_refs = _update_barrier(
        inst.settings, state, error_mu, jnp.maximum(error_0, violation), s_new, z_new, inst.constraint_rows
    )
    lam, rho, eq_last, outer, updated = _update_multipliers(
        inst.settings, state, newton, barrier_done, error_mu, lam_step, first_new[2]
    )
    if inst.preconditioned:
        refactor_now = (updated | newton) & inst.scaling_on
        L_eq, lam, first_new, eq_last = _refactor_equalities(
            inst, raw_new, first_new, L_eq, lam, eq_last, refactor_now
        )
    lam, phase = _switch_phase(
        inst, state, newton, lam, rho, mu, violation, d.delta, kkt_multipliers, L_eq, first_new[2]
    )
    iterations = state.iterations + 1
    status, acceptable = _status(
        inst.settings, state, first_new[0], x_new, violation, error_0, rho, mu, iterations
    )
    new_state = State(
        x=x_new,
        lam=lam,
        z=z_new,
        s=s_new,
        penalty=rho,
        barrier=mu,
        objective=first_new[0],
        violation=violation,
        kkt_error=error_0,
        outer=outer,
        iterations=iterations,
        status=status,
        eq_violation_last=eq_last,
        regularization=d.delta,
        theta_init=state.theta_init,
        acceptable_count=acceptable,
        halvings=step.tried - 1,
        phase=phase,
        barrier_free=barrier_free,
        progress_refs=progress_refs,
    )
    if inst.preconditioned:
        return _Carry(new_state, first_new, kkt_multipliers, L_eq)
    return _Carry(new_state, first_new)


def _instance(nlp: NLP, x0, params, lo, hi, settings: Settings, warm=False):
    """``(instance, raw0, L0)``: the :class:`_Instance` of one solve, the first-order tuple at
    ``x0`` and the preconditioner there (whether it is on is decided once, at x0, and always on
    for a ``warm`` start: module docstring, "Warm starts")."""
    bounds, raw_first_order = _with_bounds(nlp, params, lo, hi)
    raw0 = raw_first_order(x0)
    preconditioned = settings.equality_scaling is not None
    newton_possible = settings.newton_barrier is not None and raw0[2].shape[0] > 0
    scaling_on = None
    if preconditioned:
        scaling_on = _ill_conditioned(raw0[4], settings.equality_scaling_below) | jnp.asarray(warm)
    L0 = _equality_scaling(raw0[4], settings.equality_scaling, scaling_on)
    inst = _Instance(
        nlp,
        params,
        settings,
        x0.shape[0],
        bounds,
        raw_first_order,
        preconditioned,
        newton_possible,
        scaling_on,
        jnp.concatenate([jnp.ones(raw0[5].Jg.shape[0], bool), raw0[5].sign != 0]),
    )
    return inst, raw0, L0


def _init(inst: _Instance, x0, raw0, L0, duals: Duals | None) -> _Carry:
    """The carry at ``x0``: cold duals, or warm from ``duals`` (:class:`Duals`)."""
    settings = inst.settings
    f0, grad0, c0, G0, Jc0, JG0, _ = raw0
    first0 = _scale_first_order(inst, raw0, L0)
    if duals is None:
        zero = jnp.zeros((), x0.dtype)
        duals = Duals(jnp.zeros_like(c0), jnp.zeros_like(G0), zero, zero)
    warm = duals.barrier > 0.0
    free = jnp.asarray(settings.barrier_rule == "quality") & ~warm & jnp.asarray(duals.adaptive)
    mu0 = jnp.where(warm, duals.barrier, settings.barrier_init).astype(x0.dtype)
    z_warm = jnp.where(warm, duals.z, 0.0)
    s0 = jnp.maximum(-G0, jnp.where(warm, jnp.minimum(1e-2, mu0 / jnp.maximum(z_warm, mu0)), 1e-2))
    z0 = jnp.maximum(z_warm, mu0 / s0)
    finite0 = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(raw0[:6])]))
    finite0 = finite0 & jnp.all(jnp.isfinite(x0))
    initial = State(
        x=x0,
        lam=jnp.where(warm, L0.T @ duals.lam if inst.preconditioned else duals.lam, 0.0),
        z=z0,
        s=s0,
        penalty=jnp.where(warm, duals.penalty, settings.penalty_init).astype(x0.dtype),
        barrier=mu0,
        objective=f0,
        violation=_violation(c0, G0),
        kkt_error=jnp.asarray(jnp.inf, x0.dtype),
        outer=jnp.asarray(0),
        iterations=jnp.asarray(0),
        status=jnp.where(finite0, _RUNNING, _NON_FINITE),
        eq_violation_last=jnp.asarray(jnp.inf, x0.dtype),
        regularization=jnp.asarray(0.0, x0.dtype),
        theta_init=jnp.sum(jnp.abs(G0 + s0)),
        acceptable_count=jnp.asarray(0),
        halvings=jnp.asarray(0),
        phase=jnp.where(warm & inst.newton_possible & settings.warm_newton, 1, 0),
        barrier_free=free,
        progress_refs=jnp.full(_PROGRESS_REFS, jnp.where(free, jnp.inf, -jnp.inf), x0.dtype),
    )
    if inst.preconditioned:
        return _Carry(initial, first0, jnp.zeros_like(c0), L0)
    return _Carry(initial, first0)


def _running(carry: _Carry):
    return carry.state.status == _RUNNING


def _postprocess(inst: _Instance, carry: _Carry) -> State:
    """The final state, ``lam`` reported for ``c`` itself such that ``lam + penalty · c`` are the
    KKT multipliers of c the last convergence test used (an instance left unscaled returns what
    the plain solver would)."""
    state, last, nu, L_last = carry
    newton = state.phase % 2 == 1
    if not inst.preconditioned:
        return state._replace(lam=jnp.where(newton, state.lam - state.penalty * last[2], state.lam))
    lam = nu - state.penalty * _unscaled(inst, last[2], L_last)
    return state._replace(lam=jnp.where(inst.scaling_on | newton, lam, state.lam))


def _solve(nlp: NLP, x0, params, lo, hi, settings: Settings, duals: Duals | None) -> State:
    """:func:`solve` of one instance: x0, lo, hi (n,) arrays of one dtype."""
    warm = False if duals is None else duals.barrier > 0.0
    inst, raw0, L0 = _instance(nlp, x0, params, lo, hi, settings, warm)
    carry = _init(inst, x0, raw0, L0, duals)
    carry = jax.lax.while_loop(_running, functools.partial(_step, inst), carry)
    return _postprocess(inst, carry)


def _ill_conditioned(Jc, below: float):
    """Whether ``σ_min / σ_max`` of ``Jc`` (m_eq, n) is below ``below`` (False if not finite or
    there are no equalities)."""
    if Jc.shape[0] == 0:
        return jnp.asarray(False)
    eigenvalues = jnp.linalg.eigvalsh(Jc @ Jc.T)
    ratio = jnp.sqrt(jnp.maximum(eigenvalues[0], 0.0) / eigenvalues[-1])
    return ratio < below


def _equality_scaling(Jc, eps: float | None, on=True):
    """The lower Cholesky factor L (m_eq, m_eq) of ``J_c J_cᵀ + ε · mean(diag(J_c J_cᵀ)) · I``
    (``Jc`` (m_eq, n)); the identity when ``eps`` is None, ``on`` is False, there are no
    equalities or the factor is not finite."""
    m = Jc.shape[0]
    identity = jnp.eye(m, dtype=Jc.dtype)
    if eps is None or m == 0:
        return identity
    A = Jc @ Jc.T
    L = jnp.linalg.cholesky(A + eps * jnp.trace(A) / m * identity)
    return jnp.where(jnp.all(jnp.isfinite(L)) & on, L, identity)
