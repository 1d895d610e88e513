"""Sensitivities of optimal lifts to their task parameters, by implicit differentiation of the
KKT conditions; first-order prediction of new lifts from stored ones.

**Task parameters** θ are the continuous fields of :class:`~jaxlift.task.LiftTask`, one scalar
each (:data:`PARAMETERS`: ``box_mass`` kg, ``box_start_x`` m, ..., ``duration`` s,
``human_height`` m, ``robot_base_height`` m; a vector field's components carry the suffixes
``_x``, ``_y``, ``_z`` as in grid files — ``box_size_x`` is the box's *width*, along world y,
because ``box_size`` is (width, depth, height)).  ``human_sex`` is discrete and never a
parameter.  The NLP's numbers are a traceable function of θ (:func:`params_of`, through
:func:`jaxlift.problem.make_params` itself).

**The derivative.**  At a converged lift x* with equality multipliers ν (the solver's ``lam +
penalty · c``) and multipliers z ≥ 0 of ``G = [g, lo − x, x − hi] ≤ 0`` with slacks s (the
solver's :class:`~jaxlift.solvers.nlp.Solution`), a constraint counts as *active* where
``z_i > active_ratio · s_i`` (default 1: at convergence ``s z ≈ μ``, so an active constraint has
z ≫ s and an inactive one z ≪ s).  Differentiating ``∇ₓL = 0``, ``c = 0``, ``G_A = 0`` in θ gives
the symmetric KKT system (H the Lagrangian's Hessian, the solver's own)::

    [ H     J_cᵀ   J_Aᵀ ] [ dx  ]     [ ∂(∇ₓL)/∂θ ]
    [ J_c   0      0    ] [ dν  ] = − [ ∂c/∂θ     ]
    [ J_A   0      0    ] [ dz_A]     [ ∂G_A/∂θ   ]

Active bounds fix their variable (``dx_i = 0``: the bounds do not depend on θ; inactive rows are
kept as identity rows, so the system has one shape per problem and is ``jit``/``vmap``-able).
The grasp equalities are nearly degenerate, so the system is solved in the least-squares sense
(a pseudo-inverse from its eigen-decomposition, eigenvalues below ``rcond`` × the largest
dropped) and its relative residual is reported, with the inertia (the number of negative
eigenvalues should equal the rank of the active constraints: the second-order condition).

Units: x is the solver's scaled variable vector (:class:`~jaxlift.problem.LiftProblem`); dx/dθ is
per unit of each parameter (per kg, per m, per s).  Quantities (:func:`lift_quantities`) are in
physical units (objective_physical N²·m²·s under ``paper``, s under the normalised objectives;
torques N·m, forces N); their derivatives are in
those units per parameter unit.

**Where the KKT point comes from.**  The derivative is only as good as the multipliers.  IPOPT
(:func:`solve`, tolerances :data:`TIGHT_IPOPT`) gives KKT points whose Lagrangian gradient
vanishes to ~1e-12; the batched solver stops at a scaled KKT error of 1e-6 (its default
``tol_stationarity``), so its lifts give derivatives good to about that.  (The NLP has no
identically-zero row: one would drive its multiplier z without bound, and the stationarity test,
which divides by the mean |z|, would then pass points with ‖∇ₓL‖∞ ~ 0.1.)
``diagnostics["dual_residual"]`` shows how close a lift is.

**Well-posedness.**  With the paper's objective (human torques only, ``robot_weight = 0``) the
robot's redundant joints are not determined: any robot posture that reaches the grasp within its
limits is optimal, the reduced Hessian has (near-)zero eigenvalues in robot directions, several
robot constraints are weakly active, and x*(θ) is neither unique nor differentiable (forward and
backward differences of re-solves disagree by 10-80 %).  The optimal *value*'s derivative
still exists and is computed by the envelope theorem, ``d f*/dθ = ∂L/∂θ`` (the ``objective``
rows); ``diagnostics["consistency"]`` compares it with the chain rule through dx (small only
where dx is meaningful).  The robot's torques in the objective make the NLP well-posed: the
default ``human_robot`` weighs them 1; with the paper's, a small weight
(``ProblemConfig(normalize_torques=False, robot_weight=0.01)``: about 1 % of the objective) does,
and there the derivatives agree with re-solves to 4e-4 (``tests/solvers/test_sensitivity.py``).
``n_ambiguous`` counts constraints with z and s within a factor 100 of each other (weakly active:
the active set may change within a small step).  The NLP has many local solutions; a re-solve
from another start may land on another one.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.errors import JaxliftError
from jaxlift.objectives import physical_formula
from jaxlift.problem import LiftProblem, ProblemConfig, make_params
from jaxlift.runtime import ensure
from jaxlift.solvers import alm
from jaxlift.solvers.nlp import NO_BOUND, Solution, Status
from jaxlift.task import LiftTask


class Parameter(NamedTuple):
    """One continuous task parameter: the :class:`LiftTask` field, its component (None for a
    scalar field), unit and meaning."""

    field: str
    component: int | None
    unit: str
    description: str


def _vector(field: str, what: tuple[str, str, str]) -> dict[str, Parameter]:
    return {f"{field}_{c}": Parameter(field, k, "m", what[k]) for k, c in enumerate("xyz")}


PARAMETERS: dict[str, Parameter] = {
    "box_mass": Parameter("box_mass", None, "kg", "box mass"),
    **_vector("box_size", ("box width (along world y)", "box depth (along world x)", "box height")),
    **_vector("box_start", ("box centre at t = 0, x", "box centre at t = 0, y", "box centre at t = 0, z")),
    **_vector("box_goal", ("box centre at t = T, x", "box centre at t = T, y", "box centre at t = T, z")),
    "duration": Parameter("duration", None, "s", "lift duration T"),
    "human_height": Parameter("human_height", None, "m", "human stature"),
    "human_mass": Parameter("human_mass", None, "kg", "human body mass"),
    **_vector("human_position", ("human feet, x", "human feet, y", "human feet, z")),
    **_vector("robot_position", ("robot base, x", "robot base, y", "robot base, z")),
    "robot_base_height": Parameter("robot_base_height", None, "m", "robot arm base above the floor"),
}
"""All continuous task parameters, in the order of :class:`LiftTask`'s fields."""

ALL_PARAMETERS = tuple(PARAMETERS)
DEFAULT_PARAMETERS = (
    "box_mass",
    "box_start_x",
    "box_start_z",
    "box_goal_x",
    "box_goal_z",
    "duration",
    "human_height",
    "human_mass",
    "robot_position_x",
    "robot_base_height",
)
"""The parameters a sensitivity table shows by default (``"all"``: :data:`ALL_PARAMETERS`)."""

TIGHT = alm.Settings(tol_violation=1e-9, tol_stationarity=1e-9, barrier_min=1e-12, max_iterations=1000)
"""Batched-solver settings for lifts to differentiate (KKT conditions to 1e-9; the batched solver
rarely meets them on the lifting NLP: see the module docstring)."""

TIGHT_IPOPT = {"tol": 1e-10, "constr_viol_tol": 1e-10}
"""IPOPT options (:func:`jaxlift.solvers.ipopt.solve_ipopt`) of :func:`solve`."""

RCOND = 1e-10
"""Eigenvalues of the KKT matrix below this fraction of the largest are dropped (pseudo-inverse)."""

_FIELDS = tuple(dict.fromkeys(p.field for p in PARAMETERS.values()))


def parameter_names(names: str | Sequence[str] | None = None) -> tuple[str, ...]:
    """Validated parameter names: None → :data:`DEFAULT_PARAMETERS`, ``"all"`` →
    :data:`ALL_PARAMETERS`, or a comma-separated string / sequence of :data:`PARAMETERS` keys."""
    if names is None:
        return DEFAULT_PARAMETERS
    if isinstance(names, str):
        if names.strip() == "all":
            return ALL_PARAMETERS
        names = [n.strip() for n in names.split(",") if n.strip()]
    names = tuple(names)
    unknown = [n for n in names if n not in PARAMETERS]
    if unknown or not names:
        raise JaxliftError(
            f"unknown task parameters {unknown}; known: {', '.join(ALL_PARAMETERS)}, or 'all'"
            if unknown
            else "no task parameters given"
        )
    if len(set(names)) != len(names):
        raise JaxliftError(f"task parameters repeated: {', '.join(names)}")
    return names


def _indices(names: Sequence[str]) -> np.ndarray:
    return np.array([ALL_PARAMETERS.index(n) for n in names])


def task_values(task: LiftTask, names: Sequence[str] = ALL_PARAMETERS) -> np.ndarray:
    """The values (len(names),) of the parameters ``names`` of ``task``, in their units."""
    out = []
    for name in names:
        p = PARAMETERS[name]
        value = getattr(task, p.field)
        out.append(float(value if p.component is None else value[p.component]))
    return np.asarray(out)


def task_with(task: LiftTask, names: Sequence[str], values) -> LiftTask:
    """``task`` with the parameters ``names`` set to ``values`` (validated: a bad value raises
    :class:`JaxliftError`)."""
    all_values = task_values(task)
    all_values[_indices(names)] = np.asarray(values, dtype=float)
    changes = {}
    for field in _FIELDS:
        ks = [k for k, p in enumerate(PARAMETERS.values()) if p.field == field]
        changes[field] = float(all_values[ks[0]]) if len(ks) == 1 else tuple(float(all_values[k]) for k in ks)
    return task.replace(**changes)


def _params(values, human_sex: str):
    """:func:`make_params` of the task whose continuous fields are ``values`` (all of
    :data:`ALL_PARAMETERS`, (20,); numbers or tracers)."""
    xp = jnp if isinstance(values, jax.Array) else np
    overrides = {}
    for field in _FIELDS:
        ks = [k for k, p in enumerate(PARAMETERS.values()) if p.field == field]
        overrides[field] = values[ks[0]] if len(ks) == 1 else xp.stack([values[k] for k in ks])
    return make_params(LiftTask(human_sex=human_sex), overrides)


def params_of(theta, task: LiftTask, parameters: Sequence[str] | None = None):
    """The NLP's :class:`~jaxlift.problem.LiftParams` of ``task`` with ``parameters`` set to
    ``theta`` (k,): a JAX-traceable function of ``theta`` (differentiate, ``jit``, ``vmap`` it)."""
    names = parameter_names(parameters)
    values = jnp.asarray(task_values(task)).at[_indices(names)].set(theta)
    return _params(values, task.human_sex)


# --------------------------------------------------------------------------------------------
# Quantities derived from a lift
# --------------------------------------------------------------------------------------------


def quantity_names(params, config: ProblemConfig) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Names and units of :func:`lift_quantities`' values for ``config``'s objective (human_sex
    does not change them; objective_physical's unit is
    :func:`jaxlift.objectives.physical_formula`'s)."""
    human = params.human.joint_names[params.human.actuated]
    robot = params.robot.joint_names[params.robot.actuated]
    names = (
        "objective",
        "objective_physical",
        *(f"peak_torque.{j}" for j in human),
        *(f"peak_torque.{j}" for j in robot),
        "peak_grasp_force.human",
        "peak_grasp_force.robot",
    )
    units = ("1", physical_formula(config)[1], *("N·m",) * (len(human) + len(robot)), "N", "N")
    return names, units


def lift_quantities(problem: LiftProblem, x, params):
    """Quantities of the lift ``x`` (n,) of ``params`` as one vector, in the order of
    :func:`quantity_names`: the scaled objective, the objective unscaled (under ``paper`` ∫ Σ τ²
    dt over the human's physical joints, N²·m²·s: :func:`jaxlift.objectives.physical_formula`),
    the peak |τ| over the time points of each of the human's 10 physical joints and of the
    robot's 7 arm joints (N·m), and the peak grasp force magnitude of the hand and of the flange
    on the box (N).  JAX-traceable in ``x`` and ``params``."""
    ev = problem.evaluate(x, params)
    return jnp.concatenate(
        [
            jnp.stack([ev.objective, ev.objective_physical]),
            jnp.max(jnp.abs(ev.human_tau[:, params.human.actuated]), axis=0),
            jnp.max(jnp.abs(ev.robot_tau[:, params.robot.actuated]), axis=0),
            jnp.stack(
                [
                    jnp.max(jnp.linalg.norm(ev.human_wrench[:, :3], axis=1)),
                    jnp.max(jnp.linalg.norm(ev.robot_wrench[:, :3], axis=1)),
                ]
            ),
        ]
    )


# --------------------------------------------------------------------------------------------
# The KKT point and the linear system
# --------------------------------------------------------------------------------------------


class KKTPoint(NamedTuple):
    """A converged lift and its multipliers (one instance; a leading axis for a batch).

    x: (n,) scaled variables.  nu: (m_eq,) equality multipliers.  z, s: (m_in + 2n,) multipliers
    and slacks of ``G = [g, lo − x, x − hi] ≤ 0`` (:mod:`jaxlift.solvers.alm`)."""

    x: jax.Array
    nu: jax.Array
    z: jax.Array
    s: jax.Array


def _bounds(problem: LiftProblem, params):
    lo, hi = problem.bounds(params)
    return lo, hi, lo > -NO_BOUND, hi < NO_BOUND


def dual_residual(problem: LiftProblem, x, nu, z, params):
    """∇f + J_cᵀ ν + J_Gᵀ z (n,) at ``x``."""
    n, m_in = x.shape[0], problem.n_ineq
    _, has_lo, has_hi = _bounds(problem, params)[1:]
    r, _, _, Jr, Jc, Jg = problem.linearize(x, params)
    zg, zl, zu = z[:m_in], z[m_in : m_in + n], z[m_in + n :]
    return 2.0 * Jr.T @ r + Jc.T @ nu + Jg.T @ zg - zl * has_lo + zu * has_hi


def kkt_point(problem: LiftProblem, state: Solution, params) -> KKTPoint:
    """The :class:`KKTPoint` of a solver's :class:`~jaxlift.solvers.nlp.Solution` (one instance).

    ν is the solver's ``lam + penalty · c(x)``, or ``lam`` itself where the last iteration already
    applied that update — whichever makes the Lagrangian's gradient smaller."""
    c = problem.evaluate(state.x, params).eq
    shifted = state.lam + state.penalty * c
    r_shifted = jnp.max(jnp.abs(dual_residual(problem, state.x, shifted, state.z, params)))
    r_plain = jnp.max(jnp.abs(dual_residual(problem, state.x, state.lam, state.z, params)))
    nu = jnp.where(r_plain < r_shifted, state.lam, shifted)
    return KKTPoint(state.x, nu, state.z, state.s)


class _System(NamedTuple):
    """The eigen-decomposition of the masked KKT matrix and its masks (one instance)."""

    K: jax.Array  # (N, N), N = n + m_eq + m_in
    w: jax.Array  # (N,) eigenvalues
    V: jax.Array  # (N, N) eigenvectors
    inverse: jax.Array  # (N,) 1 / w, 0 where dropped
    free: jax.Array  # (n,) 1.0 where no bound is active
    active: jax.Array  # (m_in,) 1.0 where the inequality is active
    ambiguous: jax.Array  # () constraints with z / s within [0.01, 100]


def active_set(problem: LiftProblem, point: KKTPoint, params, active_ratio: float):
    """``(free (n,), active (m_in,))`` at ``point``, as floats: 1.0 where no bound of the variable
    is active, and where the inequality is active (``z > active_ratio · s``, the module
    docstring)."""
    x, _, z, s = point
    n, m_in = x.shape[0], problem.n_ineq
    _, has_lo, has_hi = _bounds(problem, params)[1:]
    is_active = z > active_ratio * s
    bound = (is_active[m_in : m_in + n] & has_lo) | (is_active[m_in + n :] & has_hi)
    return 1.0 - bound.astype(x.dtype), is_active[:m_in].astype(x.dtype)


def _factor(problem: LiftProblem, point: KKTPoint, params, active_ratio: float, rcond: float) -> _System:
    x, nu, z, s = point
    m_in, m_eq = problem.n_ineq, problem.n_eq
    _, has_lo, has_hi = _bounds(problem, params)[1:]
    _, _, _, _, Jc, Jg = problem.linearize(x, params)
    H = problem.lagrangian_hessian(x, 1.0, nu, z[:m_in], params)
    free, active = active_set(problem, point, params, active_ratio)
    ratio = z / s
    real = jnp.concatenate([jnp.ones(m_in, bool), has_lo, has_hi])
    ambiguous = jnp.sum(real & (ratio > 1e-2) & (ratio < 1e2))
    Hm = H * free[:, None] * free[None, :] + jnp.diag(1.0 - free)
    Jc_m = Jc * free[None, :]
    Jg_m = Jg * free[None, :] * active[:, None]
    K = jnp.block(
        [
            [Hm, Jc_m.T, Jg_m.T],
            [Jc_m, jnp.zeros((m_eq, m_eq)), jnp.zeros((m_eq, m_in))],
            [Jg_m, jnp.zeros((m_in, m_eq)), jnp.diag(1.0 - active)],
        ]
    )
    w, V = jnp.linalg.eigh(K)
    keep = jnp.abs(w) > rcond * jnp.max(jnp.abs(w))
    inverse = jnp.where(keep, 1.0 / jnp.where(keep, w, 1.0), 0.0)
    return _System(K, w, V, inverse, free, active, ambiguous)


def _pieces(problem: LiftProblem, point: KKTPoint, human_sex: str, values, dvalues):
    """Derivatives along ``dvalues`` (20,) of all the continuous task values, at fixed (x, ν, z):
    ``(∂(∇ₓL)/∂θ, ∂c/∂θ, ∂g/∂θ, ∂L/∂θ) · dθ`` with ``L = f + νᵀc + z_gᵀg`` (the bounds do not
    depend on θ).  The last is the optimal value's derivative (envelope theorem)."""
    x, nu, z, _ = point
    zg = z[: problem.n_ineq]

    def pieces(v):
        params = _params(v, human_sex)

        def lagrangian(y):
            ev = problem.evaluate(y, params)
            return ev.objective + nu @ ev.eq + zg @ ev.ineq

        ev = problem.evaluate(x, params)
        value, gradient = jax.value_and_grad(lagrangian)(x)
        return gradient, ev.eq, ev.ineq, value

    return jax.jvp(pieces, (values,), (dvalues,))[1]


def _rhs(system: _System, pieces):
    """The right-hand side (N,) of the KKT system: −[∂(∇ₓL)/∂θ; ∂c/∂θ; ∂g_A/∂θ] · dθ (masked)."""
    d_grad, d_eq, d_ineq, _ = pieces
    return -jnp.concatenate([system.free * d_grad, d_eq, system.active * d_ineq])


def _solve(system: _System, rhs):
    """The pseudo-inverse solution of ``K d = rhs`` (rhs (N,) or (N, k))."""
    coefficients = system.V.T @ rhs
    scale = system.inverse if rhs.ndim == 1 else system.inverse[:, None]
    return system.V @ (scale * coefficients)


def _tangent(problem, point, human_sex, values, dvalues, system):
    """dx (n,) along ``dvalues``."""
    d = _solve(system, _rhs(system, _pieces(problem, point, human_sex, values, dvalues)))
    return d[: point.x.shape[0]] * system.free


# --------------------------------------------------------------------------------------------
# x*(θ) as a differentiable JAX function
# --------------------------------------------------------------------------------------------


def _differentiable(problem: LiftProblem, human_sex: str, forward, active_ratio: float, rcond: float):
    """``f(values, aux) = forward(values, aux).x`` with the KKT derivative in ``values`` (20,)
    (``aux``: arrays ``forward`` needs, not differentiated)."""

    @jax.custom_jvp
    def f(values, aux):
        return forward(values, aux).x

    @f.defjvp
    def f_jvp(primals, tangents):
        values, aux = primals
        dvalues, _ = tangents
        point = forward(values, aux)
        system = _factor(problem, point, _params(values, human_sex), active_ratio, rcond)
        return point.x, _tangent(problem, point, human_sex, values, dvalues, system)

    return f


def optimal_x(
    task: LiftTask,
    config: ProblemConfig = ProblemConfig(),
    parameters: Sequence[str] | None = None,
    *,
    solver: str = "ipopt",
    settings: alm.Settings = TIGHT,
    x0=None,
    active_ratio: float = 1.0,
    rcond: float = RCOND,
):
    """θ ↦ x*(θ): the optimal lift's variables (n,) as a JAX function of the task parameters
    ``parameters`` (k,) around ``task`` (the others stay ``task``'s).

    The forward pass solves the NLP from ``x0`` (default :meth:`LiftProblem.initial_guess`):
    ``solver="ipopt"`` (default) runs :func:`solve` on the host through ``jax.pure_callback``
    (under ``vmap`` one task after another); ``"alm"`` runs :func:`jaxlift.solvers.alm.solve`
    inside the program with ``settings`` (pure JAX, but its points are not accurate KKT points:
    module docstring).  Where the solve does not converge, x is NaN.  The derivative
    (``jax.jvp``, ``jax.jacobian``, ``jax.grad`` of a function of x) solves the KKT system at the
    solution.  ``jit`` and ``vmap`` it over θ.  With IPOPT it needs XLA's CPU pool to have 2 or
    more threads (:func:`jaxlift.runtime.start_cpu_backend`; a one-line error otherwise)."""
    ensure(min_threads=2 if solver == "ipopt" else 1)  # the set-up on first need: 2 threads for IPOPT
    names = parameter_names(parameters)
    if solver not in ("ipopt", "alm"):
        raise JaxliftError(f"solver must be 'ipopt' or 'alm', got {solver!r}")
    problem = LiftProblem(config)
    base, idx = jnp.asarray(task_values(task)), _indices(names)
    start = None if x0 is None else np.asarray(x0, dtype=float)
    if solver == "ipopt":
        from jaxlift.runtime import CPU_THREADS_VARIABLE, pool_threads

        if pool_threads() == 1:
            raise JaxliftError(
                "optimal_x with IPOPT runs JAX inside an XLA program, which deadlocks when XLA's CPU "
                "pool has one thread, as jaxlift.runtime.start_cpu_backend() made it in this process: "
                f"start it with threads=2 (or {CPU_THREADS_VARIABLE}=2), or use solver='alm'"
            )
        require_ipopt()
        forward = _ipopt_forward(problem, task, start)
    else:
        lo, hi = problem.bounds(make_params(task))
        functions = problem.solver_functions()

        def forward(values, aux):
            params = _params(values, task.human_sex)
            guess = problem.initial_guess(params) if start is None else jnp.asarray(start)
            state = alm.solve(functions, guess, params, lo, hi, settings)
            point = kkt_point(problem, state, params)
            return point._replace(x=jnp.where(state.status == Status.CONVERGED, point.x, jnp.nan))

    f = _differentiable(problem, task.human_sex, forward, active_ratio, rcond)
    return lambda theta: f(base.at[idx].set(theta), None)


def _ipopt_forward(problem: LiftProblem, task: LiftTask, start):
    """``forward(values, aux) -> KKTPoint`` solving with IPOPT on the host (pure_callback)."""
    n, m_eq, m_g = problem.n_variables, problem.n_eq, problem.n_ineq + 2 * problem.n_variables
    dtype = jnp.float64

    def host(values):
        result = solve(task_with(task, ALL_PARAMETERS, np.asarray(values)), problem.config, x0=start)
        ok = result.solver_converged
        st = result.state
        return (
            np.where(ok, st.x, np.nan).astype(np.float64),
            np.asarray(st.lam, np.float64),
            np.asarray(st.z, np.float64),
            np.asarray(st.s, np.float64),
        )

    shapes = tuple(jax.ShapeDtypeStruct(shape, dtype) for shape in ((n,), (m_eq,), (m_g,), (m_g,)))

    def forward(values, aux):
        return KKTPoint(*jax.pure_callback(host, shapes, values, vmap_method="sequential"))

    return forward


def optimal_x_at(
    result, parameters: Sequence[str] | None = None, *, active_ratio: float = 1.0, rcond: float = RCOND
):
    """θ ↦ x*(θ) from a solved lift (a :class:`~jaxlift.lift.LiftResult` of the batched solver,
    which carries its :class:`~jaxlift.solvers.nlp.Solution`), without solving again: the value is
    the stored x — correct at the lift's own task parameters θ₀ only, where its derivatives are
    those of :func:`optimal_x`.  Use it to differentiate functions of the lift at θ₀:
    ``jax.jacobian(lambda th: q(optimal_x_at(r)(th), params_of(th, r.task)))(theta0)``."""
    names = parameter_names(parameters)
    problem, point = _problem_and_point(result)
    base, idx = jnp.asarray(task_values(result.task)), _indices(names)
    f = _differentiable(problem, result.task.human_sex, lambda values, p: p, active_ratio, rcond)
    return lambda theta: f(base.at[idx].set(theta), point)


def _problem_and_point(result) -> tuple[LiftProblem, KKTPoint]:
    if result.state is None:
        raise JaxliftError(
            "this lift carries no solver state (multipliers): solve it with the batched solver "
            "(solve_tasks, solver='alm'), or re-solve a stored lift with solve_stored"
        )
    if not result.solver_converged:  # certified or not, a converged lift is a KKT point
        raise JaxliftError(
            f"the lift did not converge ({result.status}): it has no KKT point to differentiate"
        )
    problem = LiftProblem(result.config)
    point = _jit_kkt_point(result.config, result.task.human_sex)(
        result.state._replace(state=None), jnp.asarray(task_values(result.task))
    )
    return problem, point


_KKT_JIT: dict = {}


def _jit_kkt_point(config: ProblemConfig, human_sex: str):
    key = (config, human_sex)
    if key not in _KKT_JIT:
        problem = LiftProblem(config)
        _KKT_JIT[key] = jax.jit(lambda state, values: kkt_point(problem, state, _params(values, human_sex)))
    return _KKT_JIT[key]


# --------------------------------------------------------------------------------------------
# Sensitivity tables
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Sensitivities:
    """Derivatives of one optimal lift with respect to task parameters.

    task: the lift's task.  parameters (k,): names (:data:`PARAMETERS`), theta (k,) their values.
    quantities (m,), quantity_units (m,), values (m,): :func:`lift_quantities` at the lift.
    jacobian (m, k): d quantity / d parameter (quantity unit per parameter unit).  dx (n, k): d x /
    d parameter (x scaled, :class:`~jaxlift.problem.LiftProblem`'s layout).  x (n,): the lift.
    The ``objective`` and ``objective_physical`` rows come from the envelope theorem (exact even
    where dx is not unique), the others from the chain rule through dx.
    diagnostics: ``kkt_residual`` (relative residual of the least-squares KKT solve, worst
    column), ``dual_residual`` (‖∇ₓL‖∞ at the multipliers: ~1e-12 for an IPOPT point),
    ``consistency`` (the objective's derivatives through dx against the envelope's, relative:
    small where dx is meaningful), ``n_active_inequalities``, ``n_active_bounds``,
    ``n_ambiguous`` (z / s within [0.01, 100]), ``n_negative_eigenvalues`` and
    ``n_constraints_active`` (equalities + active inequalities: at a strict local minimum with
    independent active constraints the two are equal), ``n_dropped_eigenvalues`` (below
    :data:`RCOND`), ``smallest_eigenvalue_ratio`` (the smallest kept |eigenvalue| over the
    largest).
    """

    @property
    def well_posed(self) -> bool:
        """Whether dx (and the rows through it) can be trusted: a KKT point (dual residual below
        1e-7) where the chain rule reproduces the envelope derivative to 1e-3."""
        return self.diagnostics["dual_residual"] < 1e-7 and self.diagnostics["consistency"] < 1e-3

    task: LiftTask
    config: ProblemConfig
    parameters: tuple[str, ...]
    theta: np.ndarray
    quantities: tuple[str, ...]
    quantity_units: tuple[str, ...]
    values: np.ndarray
    jacobian: np.ndarray
    dx: np.ndarray
    x: np.ndarray
    diagnostics: dict

    @property
    def parameter_units(self) -> tuple[str, ...]:
        return tuple(PARAMETERS[p].unit for p in self.parameters)

    def derivative(self, quantity: str, parameter: str) -> float:
        """d quantity / d parameter (quantity unit per parameter unit)."""
        for name, known in (("quantity", self.quantities), ("parameter", self.parameters)):
            value = quantity if name == "quantity" else parameter
            if value not in known:
                raise JaxliftError(f"unknown {name} {value!r}; known: {', '.join(known)}")
        return float(self.jacobian[self.quantities.index(quantity), self.parameters.index(parameter)])

    def first_order(self, task: LiftTask) -> tuple[np.ndarray, np.ndarray]:
        """The first-order prediction for ``task``: (x (n,), quantities (m,)) =
        (x + dx Δθ, values + jacobian Δθ), Δθ its parameters minus this lift's.  Raises
        :class:`JaxliftError` when ``task`` differs in anything but these parameters."""
        delta = task_values(task, self.parameters) - self.theta
        if task_with(self.task, self.parameters, task_values(task, self.parameters)) != task:
            others = [
                n
                for n in ALL_PARAMETERS
                if n not in self.parameters and task_values(task, [n])[0] != task_values(self.task, [n])[0]
            ]
            raise JaxliftError(
                f"the task differs from the lift's in {', '.join(others) or 'human_sex'}, "
                "which these sensitivities do not cover"
            )
        return self.x + self.dx @ delta, self.values + self.jacobian @ delta

    def table(self, quantities: Sequence[str] | None = None) -> str:
        """A plain-text table: one row per quantity, one column per parameter."""
        rows = [self.quantities.index(q) for q in (quantities or self.quantities)]
        label = max(len(f"{self.quantities[i]} ({self.quantity_units[i]})") for i in rows)
        heads = [f"/{p} ({u})" for p, u in zip(self.parameters, self.parameter_units, strict=True)]
        width = max(11, *(len(h) for h in heads))
        lines = [
            f"{'d quantity':{label}s}  {'value':>11s}  " + "  ".join(f"{h:>{width}s}" for h in heads),
        ]
        for i in rows:
            name = f"{self.quantities[i]} ({self.quantity_units[i]})"
            cells = "  ".join(f"{v:>{width}.4g}" for v in self.jacobian[i])
            lines.append(f"{name:{label}s}  {self.values[i]:>11.5g}  {cells}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-ready: the task, parameters with units and values, and per quantity its unit,
        value and derivatives keyed by parameter."""
        return {
            "task": self.task.to_dict(),
            "config": dataclasses.asdict(self.config),
            "parameters": {
                p: {"value": float(v), "unit": PARAMETERS[p].unit, "description": PARAMETERS[p].description}
                for p, v in zip(self.parameters, self.theta, strict=True)
            },
            "quantities": {
                q: {
                    "unit": u,
                    "value": float(v),
                    "derivatives": {p: float(d) for p, d in zip(self.parameters, row, strict=True)},
                }
                for q, u, v, row in zip(
                    self.quantities, self.quantity_units, self.values, self.jacobian, strict=True
                )
            },
            "diagnostics": {
                k: (v if isinstance(v, (int, str)) else float(v)) for k, v in self.diagnostics.items()
            },
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


_SENS_JIT: dict = {}


def _sensitivity_function(config: ProblemConfig, human_sex: str, names: tuple[str, ...], active_ratio, rcond):
    """jit(vmap(...)) of (point, values) ↦ (dx (n, k), jacobian (m, k), quantities (m,),
    diagnostics) for one configuration, sex and parameter list."""
    key = (config, human_sex, names, float(active_ratio), float(rcond))
    if key in _SENS_JIT:
        return _SENS_JIT[key]
    problem = LiftProblem(config)
    idx = _indices(names)
    basis = np.eye(len(ALL_PARAMETERS))[idx]  # (k, 20) tangents of the chosen parameters

    def one(point: KKTPoint, values):
        params = _params(values, human_sex)
        system = _factor(problem, point, params, active_ratio, rcond)
        pieces = jax.vmap(lambda dv: _pieces(problem, point, human_sex, values, dv))(basis)
        rhs = jax.vmap(lambda p: _rhs(system, p))(pieces).T  # (N, k)
        d = _solve(system, rhs)
        dx = d[: point.x.shape[0]] * system.free[:, None]
        residual = jnp.linalg.norm(system.K @ d - rhs, axis=0) / jnp.maximum(
            jnp.linalg.norm(rhs, axis=0), 1e-300
        )

        def q_of(x, theta):
            return lift_quantities(problem, x, _params(values.at[idx].set(theta), human_sex))

        theta = values[idx]
        q = q_of(point.x, theta)
        q_theta = jax.jacfwd(q_of, argnums=1)(point.x, theta)  # (m, k) at fixed x
        chain = jax.jacrev(q_of, argnums=0)(point.x, theta) @ dx + q_theta
        # the objective by the envelope theorem, d f*/dθ = ∂L/∂θ; objective_physical = ref(θ) f with
        # ref = physical / scaled independent of x
        envelope = pieces[3]
        ref = q[1] / q[0]
        d_ref = (q_theta[1] - ref * q_theta[0]) / q[0]
        jacobian = chain.at[0].set(envelope).at[1].set(d_ref * q[0] + ref * envelope)
        kept = system.inverse != 0.0
        diagnostics = {
            "kkt_residual": jnp.max(residual),
            "dual_residual": jnp.max(jnp.abs(dual_residual(problem, point.x, point.nu, point.z, params))),
            "consistency": jnp.max(jnp.abs(chain[0] - envelope))
            / jnp.maximum(jnp.max(jnp.abs(envelope)), 1e-300),
            "n_active_inequalities": jnp.sum(system.active).astype(int),
            "n_active_bounds": jnp.sum(1.0 - system.free).astype(int),
            "n_ambiguous": system.ambiguous.astype(int),
            "n_negative_eigenvalues": jnp.sum(system.w < 0).astype(int),
            "n_constraints_active": (problem.n_eq + jnp.sum(system.active)).astype(int),
            "n_dropped_eigenvalues": jnp.sum(~kept).astype(int),
            "smallest_eigenvalue_ratio": jnp.min(jnp.where(kept, jnp.abs(system.w), jnp.inf))
            / jnp.max(jnp.abs(system.w)),
        }
        return dx, jacobian, q, diagnostics

    _SENS_JIT[key] = jax.jit(jax.vmap(one))
    return _SENS_JIT[key]


def sensitivities(
    results, parameters: str | Sequence[str] | None = None, *, active_ratio: float = 1.0, rcond: float = RCOND
):
    """The :class:`Sensitivities` of solved lifts (a :class:`~jaxlift.lift.LiftResult`, or a
    list of them: one compiled, vmapped call per configuration and sex).

    parameters: names (:func:`parameter_names`; default :data:`DEFAULT_PARAMETERS`).  The lifts
    must have converged and carry their solver state: solve them with :func:`solve` (IPOPT, tight:
    true KKT points), or :func:`jaxlift.lift.solve_tasks` (the batched solver's points are not
    KKT points to better than ~0.1: see the module docstring and ``diagnostics``); a stored lift
    with :func:`solve_stored`."""
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    single = not isinstance(results, (list, tuple))
    results = [results] if single else list(results)
    names = parameter_names(parameters)
    out: list = [None] * len(results)
    groups: dict = {}
    for i, r in enumerate(results):
        groups.setdefault((r.config, r.task.human_sex), []).append(i)
    for (config, sex), members in groups.items():
        points = [_problem_and_point(results[i])[1] for i in members]
        point = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *points)
        values = jnp.stack([jnp.asarray(task_values(results[i].task)) for i in members])
        fn = _sensitivity_function(config, sex, names, active_ratio, rcond)
        dx, jac, q, diag = jax.tree_util.tree_map(np.asarray, fn(point, values))
        qnames, qunits = quantity_names(make_params(results[members[0]].task), config)
        for j, i in enumerate(members):
            out[i] = Sensitivities(
                task=results[i].task,
                config=config,
                parameters=names,
                theta=task_values(results[i].task, names),
                quantities=qnames,
                quantity_units=qunits,
                values=q[j],
                jacobian=jac[j],
                dx=dx[j],
                x=np.asarray(results[i].x),
                diagnostics={k: (int(v[j]) if k.startswith("n_") else float(v[j])) for k, v in diag.items()},
            )
    return out[0] if single else out


def require_ipopt() -> None:
    from jaxlift.solvers.ipopt import require_cyipopt

    require_cyipopt("sensitivities need IPOPT's KKT points: pip install 'jaxlift[ipopt]' (cyipopt)")


def solve(tasks, config: ProblemConfig = ProblemConfig(), *, x0=None):
    """Solve ``tasks`` (a :class:`LiftTask` or a list) with IPOPT to :data:`TIGHT_IPOPT`, one by
    one: lifts that carry their KKT point (``result.state``) for :func:`sensitivities`.  x0: (n,)
    or (len(tasks), n) starts (default :meth:`LiftProblem.initial_guess`)."""
    from jaxlift.lift import solve_tasks

    require_ipopt()
    single = isinstance(tasks, LiftTask)
    tasks = [tasks] if single else list(tasks)
    if x0 is not None:
        x0 = np.asarray(x0, dtype=float)
        x0 = np.broadcast_to(x0, (len(tasks), x0.shape[-1])) if x0.ndim == 1 else x0
    results = solve_tasks(tasks, config, solver="ipopt", x0=x0, ipopt_options=TIGHT_IPOPT)
    return results[0] if single else results


def solve_stored(lifts):
    """Re-solve stored lifts (:class:`~jaxlift.lift.LiftResult` read from a database: x but no
    multipliers) with :func:`solve`, each from its own x, in its own configuration."""
    single = not isinstance(lifts, (list, tuple))
    lifts = [lifts] if single else list(lifts)
    out = [solve(lift.task, lift.config, x0=lift.x) for lift in lifts]
    return out[0] if single else out


# --------------------------------------------------------------------------------------------
# First-order prediction from a database
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Prediction:
    """A new lift predicted from the nearest stored one and its sensitivities.

    task: the new task.  lift, distance: the database row used and its distance
    (:meth:`~jaxlift.database.LiftDB.nearest`).  parameters, delta (k,): the parameters stepped
    along and the step, task minus stored lift, in their units.  x (n,): the predicted variables
    (x + dx Δθ, clipped to the bounds) — a warm start for :func:`~jaxlift.lift.solve_tasks`.
    first_order (m,): the quantities to first order (values + jacobian Δθ); evaluated (m,): the
    quantities evaluated at the predicted x; stored (m,): the stored lift's.  max_violation: the
    largest constraint violation of the predicted x (scaled).  base: the stored lift's
    :class:`Sensitivities`.
    """

    task: LiftTask
    lift: int
    distance: float
    parameters: tuple[str, ...]
    delta: np.ndarray
    x: np.ndarray
    first_order: np.ndarray
    evaluated: np.ndarray
    stored: np.ndarray
    max_violation: float
    base: Sensitivities

    @property
    def quantities(self) -> tuple[str, ...]:
        return self.base.quantities


_EVAL_JIT: dict = {}


def _evaluate_function(config: ProblemConfig, human_sex: str):
    """jit(vmap((x, values) ↦ (quantities, max violation)))."""
    key = (config, human_sex)
    if key not in _EVAL_JIT:
        problem = LiftProblem(config)

        def one(x, values):
            params = _params(values, human_sex)
            ev = problem.evaluate(x, params)
            violation = jnp.maximum(jnp.max(jnp.abs(ev.eq)), jnp.max(jnp.maximum(ev.ineq, 0.0)))
            return lift_quantities(problem, x, params), violation

        _EVAL_JIT[key] = jax.jit(jax.vmap(one))
    return _EVAL_JIT[key]


def evaluate_quantities(config: ProblemConfig, task: LiftTask, x) -> tuple[np.ndarray, float]:
    """:func:`lift_quantities` (m,) of the variables ``x`` (n,) for ``task`` in ``config``, and
    their largest constraint violation (scaled)."""
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    values = task_values(task)[None]
    q, violation = _evaluate_function(config, task.human_sex)(np.asarray(x, dtype=float)[None], values)
    return np.asarray(q)[0], float(violation[0])


def changed_parameters(task: LiftTask, reference: LiftTask) -> tuple[str, ...]:
    """The continuous parameters in which ``task`` differs from ``reference``; raises
    :class:`JaxliftError` if their ``human_sex`` differs (not a continuous parameter)."""
    if task.human_sex != reference.human_sex:
        raise JaxliftError("the task's human_sex differs from the stored lift's: no derivative spans that")
    a, b = task_values(task), task_values(reference)
    return tuple(n for n, u, v in zip(ALL_PARAMETERS, a, b, strict=True) if u != v)


def predict(tasks, base: Sensitivities | Sequence[Sensitivities], rows=None, distances=None):
    """First-order predictions (:class:`Prediction`) of ``tasks`` (one or a list) from the
    sensitivities ``base`` of stored lifts (one per task, or one for all); ``rows`` and
    ``distances`` label where each came from (e.g. :meth:`LiftDB.nearest`)."""
    single = isinstance(tasks, LiftTask)
    tasks = [tasks] if single else list(tasks)
    bases = [base] * len(tasks) if isinstance(base, Sensitivities) else list(base)
    rows = [-1] * len(tasks) if rows is None else list(rows)
    distances = [float("nan")] * len(tasks) if distances is None else list(distances)
    xs, firsts = [], []
    for task, b in zip(tasks, bases, strict=True):
        x, first = b.first_order(task)
        problem = LiftProblem(b.config)
        lo, hi = problem.bounds(make_params(task))
        xs.append(np.clip(x, lo, hi))
        firsts.append(first)
    out = [None] * len(tasks)
    groups: dict = {}
    for i, (task, b) in enumerate(zip(tasks, bases, strict=True)):
        groups.setdefault((b.config, task.human_sex), []).append(i)
    for (config, sex), members in groups.items():
        values = np.stack([task_values(tasks[i]) for i in members])
        q, violation = (
            np.asarray(a) for a in _evaluate_function(config, sex)(np.stack([xs[i] for i in members]), values)
        )
        for j, i in enumerate(members):
            b = bases[i]
            out[i] = Prediction(
                task=tasks[i],
                lift=int(rows[i]),
                distance=float(distances[i]),
                parameters=b.parameters,
                delta=task_values(tasks[i], b.parameters) - b.theta,
                x=xs[i],
                first_order=firsts[i],
                evaluated=q[j],
                stored=b.values,
                max_violation=float(violation[j]),
                base=b,
            )
    return out[0] if single else out


def predict_from_database(db, tasks, parameters: str | Sequence[str] | None = None):
    """Predict ``tasks`` (one or a list) from the nearest converged lifts of ``db`` (a
    :class:`~jaxlift.database.LiftDB`): each nearest lift is re-solved from its stored x
    (:func:`solve_stored`, for its multipliers), differentiated in ``parameters`` (default: the
    parameters in which the tasks differ from their lifts) and stepped along (:func:`predict`)."""
    single = isinstance(tasks, LiftTask)
    tasks = [tasks] if single else list(tasks)
    indices, distances = db.nearest(tasks, k=1)
    rows, distances = indices[:, 0], distances[:, 0]
    unique = sorted(set(int(r) for r in rows))
    stored = [db.lift(r) for r in unique]
    polished = solve_stored(stored)
    for r, p in zip(unique, polished, strict=True):
        if not p.solver_converged:
            raise JaxliftError(f"{db.path}: lift {r} did not re-converge ({p.status}) to tight tolerances")
    if parameters is None:
        names = set()
        for task, r in zip(tasks, rows, strict=True):
            names |= set(changed_parameters(task, stored[unique.index(int(r))].task))
        names = tuple(n for n in ALL_PARAMETERS if n in names) or DEFAULT_PARAMETERS
    else:
        names = parameter_names(parameters)
    base = dict(zip(unique, sensitivities(polished, names), strict=True))
    out = predict(tasks, [base[int(r)] for r in rows], rows, distances)
    return out[0] if single else out
