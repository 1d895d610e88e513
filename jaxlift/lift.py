"""Solve lift tasks: task → problem → solver → :class:`LiftResult` (the row a database stores).

``solve_tasks`` solves a batch in one compiled call of the batched solver
(:mod:`jaxlift.solvers.alm`, the tasks shared among the JAX devices) or one by one with IPOPT
(:mod:`jaxlift.solvers.ipopt`); ``solve_task`` is the one-task case.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import numpy as np

from jaxlift.certify import UNCERTIFIED, Certificate, certified_status, certify
from jaxlift.errors import JaxliftError
from jaxlift.models import HUMAN_ARM, SAWYER
from jaxlift.problem import (
    LiftProblem,
    ProblemConfig,
    make_params,
    problem_for,
    stack_params,
)
from jaxlift.runtime import ensure
from jaxlift.solvers import alm
from jaxlift.solvers.batch import compiled_batch_for, instance_of
from jaxlift.solvers.nlp import Solution, Status
from jaxlift.task import LiftTask

SOLVERS = ("alm", "ipopt")


@dataclasses.dataclass
class LiftResult:
    """One solved (or failed) lift, in physical units; arrays over the ``n_time`` samples.

    status: ``"converged"`` (and certified), ``"uncertified"`` (converged, but the continuous
    motion fails its :class:`~jaxlift.certify.Certificate` between the time points) or the
    failure (``iteration_limit``, ``infeasible``, ``non_finite``, IPOPT's own).  objective: the
    scaled objective the solver minimised; objective_physical: the objective unscaled — under
    ``paper`` ``∫ Σ τ² dt`` over the human's physical joints, N²·m²·s; under ``strength`` /
    ``human_robot`` each τ over its limit, s (:func:`jaxlift.objectives.physical_formula`).
    max_violation: scaled.  time (s).
    human_q/qd/qdd (n_time, 13), robot_* (n_time, 10), box_* (n_time, 6): rad, m and their rates.
    human_tau (n_time, 13), robot_tau (n_time, 10): N·m (N for prismatic DOFs).  box_residual
    (n_time, 6): the box's Newton-Euler residual.  human_wrench, robot_wrench (n_time, 6): force
    (N) and couple (N·m) each agent applies on the box, world frame.  x: the solver's variables.
    eq_multipliers (m_eq,), ineq_multipliers (m_in + 2 n_variables,), penalty: the batched
    solver's final multiplier estimates and penalty ρ (:class:`jaxlift.solvers.alm.Duals`; None
    / NaN from IPOPT), for warm starts (:func:`warm_start`).
    state: the solver's :class:`~jaxlift.solvers.nlp.Solution` of this lift (NumPy leaves: x,
    the multipliers lam and z, the slacks s, penalty, barrier; from IPOPT penalty 0) — what
    :mod:`jaxlift.sensitivity` differentiates the KKT conditions with; None for lifts read from a
    database.
    certificate: the worst of each check between the time points (:func:`jaxlift.certify.certify`;
    None for a lift read from a file written before certificates).
    start: where the solve started — ``"guess"`` (:meth:`LiftProblem.initial_guess`), ``"given"``
    (a given x0, cold duals), ``"warm"`` (x0 and duals of a solved neighbour or a prediction:
    :func:`warm_start`), or ``"perturbed guess k"`` / ``"perturbed given k"`` (the
    multi-start's k-th perturbed start: :func:`perturbed_guess`); a lift of a warm start that
    kept less than its start promised and was solved again cold (:func:`solve_again_cold`) has
    its winning cold start's name and ``" after warm"`` (``"guess after warm"``, ...); not stored
    in databases.
    """

    task: LiftTask
    config: ProblemConfig
    solver: str
    status: str
    objective: float
    objective_physical: float
    max_violation: float
    iterations: int
    solve_time_s: float
    compile_time_s: float
    x: np.ndarray
    time: np.ndarray
    human_q: np.ndarray
    human_qd: np.ndarray
    human_qdd: np.ndarray
    robot_q: np.ndarray
    robot_qd: np.ndarray
    robot_qdd: np.ndarray
    box_q: np.ndarray
    box_qd: np.ndarray
    box_qdd: np.ndarray
    human_tau: np.ndarray
    robot_tau: np.ndarray
    box_residual: np.ndarray
    human_wrench: np.ndarray
    robot_wrench: np.ndarray
    hand_error: np.ndarray
    flange_error: np.ndarray
    eq_multipliers: np.ndarray | None = None
    ineq_multipliers: np.ndarray | None = None
    penalty: float = float("nan")
    state: Solution | None = dataclasses.field(default=None, repr=False, compare=False)
    certificate: Certificate | None = None
    start: str = "guess"

    @property
    def converged(self) -> bool:
        """The solver converged and the lift holds between its time points (its certificate; a
        lift read from a file written before certificates has none, and its solver's word)."""
        return self.status == "converged"

    @property
    def solver_converged(self) -> bool:
        """The solver met its tolerances (certified or not: ``"converged"`` or ``"uncertified"``)."""
        return self.status in ("converged", UNCERTIFIED)

    @property
    def warm_started(self) -> bool:
        """The solve started warm (``start`` ``"warm"``, or ``"... after warm"`` when that start
        was solved again cold); a cold start of the multi-start, perturbed or not, did not."""
        return self.start == "warm" or self.start.endswith(" after warm")

    def peak_torques(self, human_names, robot_names) -> dict[str, float]:
        """Peak |τ| (N·m) of the human's physical joints and the robot's arm joints by name."""
        peaks = {}
        for names, tau, part in (
            (human_names, self.human_tau, HUMAN_ARM.actuated),
            (robot_names, self.robot_tau, SAWYER.actuated),
        ):
            for name, column in zip(names[part], np.abs(tau[:, part]).T, strict=True):
                peaks[name] = float(column.max())
        return peaks


_JITTED: dict = {}


_problem = problem_for


def _per_instance(fn):
    """``fn`` of one instance, jitted, as a function of batched arguments (leading axis): applied
    to each instance in turn and the results stacked (NumPy).  One compile whatever the batch size
    (``jit(vmap(fn))`` compiled again, ~2-4 s on the default configuration, for each new one: the
    last chunk of a build, each batch of a benchmark); the instances cost a few ms each."""
    jitted = jax.jit(fn)

    def batched(*args):
        n = int(np.shape(jax.tree_util.tree_leaves(args)[0])[0])
        outs = [jax.tree_util.tree_map(np.asarray, jitted(*instance_of(args, i))) for i in range(n)]
        return jax.tree_util.tree_map(lambda *leaves: np.stack(leaves), *outs)

    return batched


def _jitted(config: ProblemConfig):
    """The problem of ``config`` with its initial guess and evaluation of batches (built once;
    :func:`_per_instance`)."""
    if config not in _JITTED:
        problem = _problem(config)
        _JITTED[config] = (problem, _per_instance(problem.initial_guess), _per_instance(problem.evaluate))
    return _JITTED[config]


def _result(
    problem: LiftProblem,
    ev,
    task,
    x,
    *,
    solver,
    status,
    objective,
    violation,
    iterations,
    solve_s,
    compile_s,
    duals=None,
    state=None,
):
    """The :class:`LiftResult` of one task from its (unbatched, NumPy) evaluation ``ev``."""
    eq = ev.eq.reshape(problem.config.n_time, 2, 3)
    (hq, hqd, hqdd), (rq, rqd, rqdd), (bq, bqd, bqdd) = ev.profiles.human, ev.profiles.robot, ev.profiles.box
    result = LiftResult(
        task=task,
        config=problem.config,
        solver=solver,
        status=status,
        objective=float(objective),
        objective_physical=float(ev.objective_physical),
        max_violation=float(violation),
        iterations=int(iterations),
        solve_time_s=float(solve_s),
        compile_time_s=float(compile_s),
        x=np.asarray(x),
        time=ev.profiles.time,
        human_q=hq,
        human_qd=hqd,
        human_qdd=hqdd,
        robot_q=rq,
        robot_qd=rqd,
        robot_qdd=rqdd,
        box_q=bq,
        box_qd=bqd,
        box_qdd=bqdd,
        human_tau=ev.human_tau,
        robot_tau=ev.robot_tau,
        box_residual=ev.box_residual,
        human_wrench=ev.human_wrench,
        robot_wrench=ev.robot_wrench,
        hand_error=eq[:, 0],
        flange_error=eq[:, 1],
        **(
            {}
            if duals is None
            else {"eq_multipliers": duals.lam, "ineq_multipliers": duals.z, "penalty": float(duals.penalty)}
        ),
        state=state,
    )
    result.certificate = certify(result)
    result.status = certified_status(result.status, result.certificate)
    return result


def evaluate_lifts(lifts) -> list[tuple[float, float]]:
    """``(max violation, objective)`` (both scaled, as a :class:`LiftResult`'s) of each of
    ``lifts``' x for its own task (anything with ``task``, ``config`` and ``x``: stored lifts,
    :class:`~jaxlift.prediction.PredictedLift`), all of one configuration."""
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    configs = {lift.config for lift in lifts}
    if len(configs) != 1:
        raise JaxliftError(f"evaluate_lifts takes lifts of one configuration, got {len(configs)}")
    _, _, evaluate = _jitted(configs.pop())
    batch = stack_params([make_params(lift.task) for lift in lifts])
    ev = evaluate(np.stack([np.asarray(lift.x, np.float64) for lift in lifts]), batch)
    violation = np.maximum(np.abs(ev.eq).max(axis=1), np.maximum(ev.ineq, 0.0).max(axis=1))
    return [(float(v), float(f)) for v, f in zip(violation, ev.objective, strict=True)]


WARM_BARRIER = 1e-8
WARM_PENALTY_MAX = alm.Settings().penalty_init  # the cold start's ρ (10)


def warm_start(
    lifts: list[LiftResult], barrier: float = WARM_BARRIER, penalty_max: float = WARM_PENALTY_MAX
) -> tuple[np.ndarray, alm.Duals]:
    """``(x0, duals)`` for :func:`solve_tasks` that start each task from the corresponding
    solved ``lifts`` (e.g. the nearest stored ones): their variables and, where they have them
    (batched solver), their multipliers and penalty ρ (at most ``penalty_max``), with the
    barrier μ starting at ``barrier``; a lift without multipliers starts its duals cold.

    The defaults: μ = 10⁻⁸ and ρ ≤ 10 (the cold start's ρ).  On 16 held-out tasks of a 35-lift
    grid of the default configuration (``experiments/study_warm_start.py --large-shape 7 5``)
    μ = 10⁻⁸ took 6.5 iterations (median) against 13 at 10⁻⁶ — from 10⁻⁶ the iterate converged to
    the tolerance but for the complementarity (s z ≈ μ), and the step to μ = 10⁻⁹ then left the
    neighbour's active set and took as many iterations again — the objectives within 0.03 %
    (median 0.001 %); on the 64-lift small-configuration grid 15.5 against 17 (the sum 3 %
    higher), the same objectives; on the built-in default grid's build, whose 5 kg steps make far
    starts, 8 % more iterations (``experiments/study_warm_barrier_build.py``).  A neighbour's
    larger ρ turns the new task's first steps into a penalty method, and a larger μ pushes the
    iterate off the neighbour's active set."""
    x0 = np.stack([np.asarray(lift.x, np.float64) for lift in lifts])
    problem = _problem(lifts[0].config)
    duals = _cold_duals(problem, len(lifts))
    for i, lift in enumerate(lifts):
        if lift.eq_multipliers is not None and np.isfinite(lift.penalty) and lift.penalty > 0:
            duals.lam[i] = lift.eq_multipliers
            duals.z[i] = lift.ineq_multipliers
            duals.penalty[i] = min(lift.penalty, penalty_max)
            duals.barrier[i] = barrier
    return x0, duals


def starting_points(
    tasks: list[LiftTask], config: ProblemConfig, lifts: list
) -> tuple[np.ndarray, alm.Duals]:
    """``(x0, duals)`` for :func:`solve_tasks`: each task warm from its entry of ``lifts``
    (:func:`warm_start`: a solved lift or a :class:`~jaxlift.prediction.PredictedLift` of
    ``config``), or from :meth:`LiftProblem.initial_guess` with cold duals where it is None."""
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    if len(lifts) != len(tasks):
        raise JaxliftError(f"{len(tasks)} tasks but {len(lifts)} starts")
    problem, _, _, _, x0, _ = _inputs(tasks, config)
    duals = _cold_duals(problem, len(tasks))
    warm = [i for i, lift in enumerate(lifts) if lift is not None]
    if warm:
        x_warm, duals_warm = warm_start([lifts[i] for i in warm])
        x0[warm] = x_warm
        for mine, theirs in zip(duals, duals_warm, strict=True):
            mine[warm] = theirs
    return x0, duals


def solve_from_lifts(
    tasks: list[LiftTask], config: ProblemConfig, lifts: list, **options
) -> list[LiftResult]:
    """:func:`solve_tasks` of ``tasks``, each started from its entry of ``lifts``
    (:func:`starting_points`; None: the initial guess): the batched solver from the lift's
    variables and multipliers, IPOPT from its variables alone (its duals start cold).  A result
    that started from a lift is labelled ``"warm"`` whichever the solver and whether the lift had
    multipliers (:func:`solve_tasks` can only tell a given x0, ``"given"``).  options:
    :func:`solve_tasks`'s."""
    x0, duals = starting_points(tasks, config, lifts)
    ipopt = options.get("solver", "alm") != "alm"
    results = solve_tasks(tasks, config, x0=x0, duals=None if ipopt else duals, **options)
    for lift, result in zip(lifts, results, strict=True):
        if lift is not None and result.start == "given":
            result.start = "warm"
    return results


def _cold_duals(problem: LiftProblem, n: int, adaptive: bool = True) -> alm.Duals:
    """:func:`jaxlift.solvers.alm.cold_duals` of ``n`` instances of ``problem``."""
    return alm.cold_duals(problem.n_eq, problem.n_ineq + 2 * problem.n_variables, (n,), adaptive=adaptive)


_COMPILED: dict = {}
_NLPS: dict = {}


def _nlp(config: ProblemConfig, problem: LiftProblem):
    """``problem.solver_functions()`` of ``config``, one object per configuration: the solvers
    cache their compiled programs by it."""
    if config not in _NLPS:
        _NLPS[config] = problem.solver_functions()
    return _NLPS[config]


def _inputs(tasks: list[LiftTask], config: ProblemConfig, x0=None):
    """``(problem, evaluate, params, batch, x0, bounds)`` for ``tasks``: the jitted problem
    functions, each task's parameters and their stack, the starting points (default
    :meth:`LiftProblem.initial_guess`) and each task's variable bounds ``(lo, hi)``."""
    problem, initial_guess, evaluate = _jitted(config)
    params = [make_params(t) for t in tasks]
    batch = stack_params(params)
    if x0 is None:
        x0 = np.asarray(initial_guess(batch))
    return problem, evaluate, params, batch, x0, [problem.bounds(p) for p in params]


def _batched_solve(config, settings, problem, x0, batch, lo, hi, devices):
    """``(run, compile_s)``: the batched solver's compiled program for batches of any size with
    tasks like these (a :class:`~jaxlift.solvers.batch.CompiledBatch`; cached per configuration,
    settings and devices),
    compiled for every device a batch of this size uses, and the seconds its compiles took (0
    when there was nothing to compile)."""
    key = (config, settings, None if devices is None else tuple(devices))
    compile_s = 0.0
    if key not in _COMPILED:
        t0 = time.perf_counter()
        _COMPILED[key] = compiled_batch_for(_nlp(config, problem), settings, x0, batch, lo, hi, devices)
        compile_s = time.perf_counter() - t0
    # a batch larger than the first may use more devices: compiled here, so that the time counts
    return _COMPILED[key], compile_s + _COMPILED[key].compile_for(int(np.shape(x0)[0]))


def compile_tasks(
    tasks: list[LiftTask],
    config: ProblemConfig = ProblemConfig(),
    *,
    settings: alm.Settings = alm.Settings(),
    multi_start: MultiStart | None = None,
    devices=None,
) -> float:
    """Compile, without solving, the batched solve :func:`solve_tasks` runs for this many tasks
    with this configuration, settings, ``multi_start`` (its first program; as there, None: the
    default) and devices; returns the compile time in s (0 when already compiled).
    (A benchmark's warm-up; :func:`solve_tasks` compiles on first use.)"""
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    problem, _, _, batch, x0, bounds = _inputs(tasks, config)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    program, _ = _program_settings(settings, _multi_start(multi_start, "alm", settings, config)[0])
    return _batched_solve(config, program, problem, x0, batch, lo, hi, devices)[1]


def solve_in_own_program(
    tasks: list[LiftTask], config: ProblemConfig = ProblemConfig(), settings: alm.Settings = alm.Settings()
):
    """The batched solver's final states (:class:`~jaxlift.solvers.alm.State`, leading axis:
    tasks) of one cold solve of ``tasks`` from the initial guess in ``settings``' own compiled
    program: no multi-start and no shared program (:func:`solve_tasks` runs the monotone rule in
    the quality rule's program) — for a check or a benchmark that both give the same iterates."""
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    problem, _, _, batch, x0, bounds = _inputs(tasks, config)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    run, _ = _batched_solve(config, settings, problem, x0, batch, lo, hi, None)
    return run(x0, batch, lo, hi, _cold_duals(problem, len(tasks)))


class MultiStart(NamedTuple):
    """How many starts the batched solver solves each cold task from, the better lift kept
    (:func:`better`).  barrier_rules: the rules (:data:`jaxlift.solvers.alm.BARRIER_RULES`) it is
    solved under beside ``Settings.barrier_rule``'s, from the same start.  perturbations: the
    perturbed copies of its start (:func:`perturbed_guess`) also solved, each under every rule.
    postures: the copies of its start with the robot's arm turned to another posture
    (:func:`turned_robot`) also solved, each under every rule.
    The defaults, :data:`MULTI_START`: IPOPT's adaptive rule (``"quality"``) beside the monotone
    one, and one perturbed start — 4 solves per task (docs/design.md, "Which optimum", says what
    each one buys); under an objective with the robot's torques :func:`default_multi_start` takes
    :data:`ROBOT_MULTI_START` instead."""

    barrier_rules: tuple[str, ...] = ("quality",)
    perturbations: int = 1
    postures: int = 0


MULTI_START = MultiStart()
"""The batched solver's default multi-start where the objective leaves the robot's torques out
(``ProblemConfig.robot_weight`` 0: the ``paper`` and ``strength`` objectives)."""
ROBOT_MULTI_START = MultiStart(barrier_rules=(), perturbations=0, postures=8)
"""The batched solver's default multi-start where the objective holds the robot's torques
(``robot_weight`` > 0: ``human_robot``): the monotone rule from the given start and from eight
robot postures (:func:`turned_robot`), 9 solves per task — there the optimum follows the robot's
posture (docs/design.md, "Under `human_robot` the optimum follows the robot's posture": the
cost and gain of each count)."""
SINGLE_START = MultiStart(barrier_rules=(), perturbations=0, postures=0)
"""One solve per task (``--single-start``): ``Settings.barrier_rule``'s, from the given start."""


def default_multi_start(config: ProblemConfig) -> MultiStart:
    """The batched solver's multi-start for ``config`` when none is named: :data:`ROBOT_MULTI_START`
    where its objective holds the robot's torques, else :data:`MULTI_START`."""
    return ROBOT_MULTI_START if config.robot_weight > 0 else MULTI_START


def solve_tasks(
    tasks: list[LiftTask],
    config: ProblemConfig = ProblemConfig(),
    *,
    solver: str = "alm",
    settings: alm.Settings = alm.Settings(),
    x0: np.ndarray | None = None,
    duals: alm.Duals | None = None,
    restarts: int = 0,
    multi_start: MultiStart | None = None,
    devices=None,
    ipopt_options: dict | None = None,
) -> list[LiftResult]:
    """Solve ``tasks`` (one batched call for ``solver="alm"``, the tasks shared among ``devices``
    as they free — default all JAX devices; one IPOPT run per task for ``"ipopt"``).

    x0: (len(tasks), n_variables) starting points; default :meth:`LiftProblem.initial_guess`.
    duals: the batched solver's starting multipliers (:class:`~jaxlift.solvers.alm.Duals`,
    leaves (len(tasks), ...)); default cold.  :func:`warm_start` makes both from solved lifts.
    restarts: after the solve, solve again this many times from each task's best point so far
    (cold duals: the barrier re-centres the iterate) and keep a result that converged to a lower
    objective (batched solver only; the same compiled program).  Each restart costs about one
    more solve and brings the objective nearer IPOPT's (the reset barrier lets the iterate leave
    the first solution's active set); ``iterations`` and ``solve_time_s`` count every round.
    multi_start: the starts each cold-started task is solved from (:class:`MultiStart`; default,
        None: :func:`default_multi_start` of ``config`` for the batched solver, one start for
        IPOPT): the given start under ``settings``' barrier rule and under each of
        ``multi_start.barrier_rules``, ``multi_start.perturbations`` perturbed copies of it
        (:func:`perturbed_guess`) and ``multi_start.postures`` copies with the robot turned
        (:func:`turned_robot`) under each rule, the :func:`better` lift of all kept (certified
        over uncertified over failed, then the lower objective); ``iterations``,
        ``solve_time_s`` and ``compile_time_s`` count every solve, ``start`` says which start
        won.  Which local optimum a solve ends in follows its barrier rule and its start
        (docs/design.md, "Which optimum").  With the monotone rule and ``("quality",)`` or no
        further rule every start runs in one compiled program (the quality rule's; its monotone
        starts not adaptive: ``Duals.adaptive``), all of them in one batch over the devices;
        other rules compile a program each.  Warm-started tasks (``duals.barrier > 0``) are
        solved once: they begin in the Newton phase, where the rules agree.
    ipopt_options: keyword arguments of :func:`jaxlift.solvers.ipopt.solve_ipopt` (``tol``,
    ``constr_viol_tol``, ``options``, ...) for ``solver="ipopt"``.
    The compile time is reported on the first result of a fresh shape (0 when cached).
    """
    ensure()  # jaxlift's JAX set-up on first need (jaxlift.runtime)
    if solver not in SOLVERS:
        raise JaxliftError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if int(restarts) != restarts or restarts < 0:
        raise JaxliftError(f"restarts must be a non-negative integer, got {restarts!r}")
    rules, perturbations, postures = _multi_start(multi_start, solver, settings, config)
    warm = np.zeros(len(tasks), bool) if duals is None else np.asarray(duals.barrier) > 0
    given = x0
    problem, evaluate, params, batch, x0, bounds = _inputs(tasks, config, x0)

    def evaluations(x, rows=None):
        rows = np.arange(len(tasks)) if rows is None else np.asarray(rows)
        params_of = jax.tree_util.tree_map(lambda a: np.asarray(a)[rows], batch)
        ev = jax.tree_util.tree_map(np.asarray, evaluate(np.asarray(x), params_of))
        return [jax.tree_util.tree_map(lambda a, i=i: a[i], ev) for i in range(len(rows))]

    if solver == "ipopt":
        from jaxlift.solvers.ipopt import solve_ipopt, status_label

        options = ipopt_options or {}
        nlp = _nlp(config, problem)
        starts = zip(params, x0, bounds, strict=True)
        runs = [solve_ipopt(nlp, p, x_start, *b, **options) for p, x_start, b in starts]
        evs = evaluations(np.stack([r.x for r in runs]))
        results = []
        for task, r, ev in zip(tasks, runs, evs, strict=True):
            results.append(
                _result(
                    problem,
                    ev,
                    task,
                    r.x,
                    solver=solver,
                    status=status_label(r),
                    objective=r.objective,
                    violation=r.violation,
                    iterations=r.iterations,
                    solve_s=r.state.solve_time_s,
                    compile_s=r.state.compile_time_s,
                    state=r,
                )
            )
            results[-1].start = "guess" if given is None else "given"
        return results

    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    program, one_program = _program_settings(settings, rules)
    run, compile_s = _batched_solve(config, program, problem, x0, batch, lo, hi, devices)
    # the first start: the monotone rule in the one program of a monotone + quality multi-start
    if duals is None:
        duals = _cold_duals(problem, len(tasks), adaptive=not one_program)
    elif one_program:
        duals = duals._replace(adaptive=np.zeros(len(tasks), bool))
    cold = np.flatnonzero(~warm)
    # the multi-start's further starts of the cold tasks: (barrier rule, guess) but the first solve's
    guesses, names = [x0[cold]], ["{}"]
    for k in range(1, perturbations + 1):
        guesses.append(perturbed_guess(x0[cold], lo[cold], hi[cold], k))
        names.append(f"perturbed {{}} {k}")
    for k in range(1, postures + 1):
        guesses.append(turned_robot(problem, x0[cold], lo[cold], hi[cold], k))
        names.append(f"robot-turned {{}} {k}")
    further = [
        (rule, k)
        for k in range(len(guesses))
        for rule in (settings.barrier_rule, *rules)
        if (rule, k) != (settings.barrier_rule, 0) and len(cold)
    ]

    def rows_of(tree, rows):
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[rows], tree)

    def joined(*trees):
        return jax.tree_util.tree_map(lambda *a: np.concatenate([np.asarray(b) for b in a]), *trees)

    def starts_of(starts, start_duals):
        """The batch of ``starts`` ((rule, guess) pairs) of every cold task, one after another."""
        return [(guesses[k], *rows_of((batch, lo, hi), cold), start_duals(rule)) for rule, k in starts]

    t0 = time.perf_counter()
    if one_program and further:  # every start in one batch: the devices share them
        # in the quality rule's program, the monotone rule's starts are those not adaptive
        adaptive = {r: _cold_duals(problem, len(cold), adaptive=r == "quality") for r, _ in further}
        parts = starts_of(further, adaptive.get)
        every = jax.tree_util.tree_map(np.asarray, run(*joined((x0, batch, lo, hi, duals), *parts)))
        states = rows_of(every, np.arange(len(tasks)))
        first = len(tasks) + len(cold) * np.arange(len(further))
        ends = [rows_of(every, j + np.arange(len(cold))) for j in first]
    else:
        states = jax.tree_util.tree_map(np.asarray, run(x0, batch, lo, hi, duals))
    cold_start = _cold_duals(problem, len(tasks), adaptive=not one_program)
    for _ in range(restarts):
        again = run(states.x, batch, lo, hi, cold_start)
        states = _lower_of(states, jax.tree_util.tree_map(np.asarray, again))
    start = np.where(warm, "warm", "guess" if given is None else "given").astype(object)
    solve_s = time.perf_counter() - t0

    def lifts_of(states, rows, solve_s, compile_s):
        results = []
        for i, (row, ev) in enumerate(zip(rows, evaluations(states.x, rows), strict=True)):
            results.append(
                _result(
                    problem,
                    ev,
                    tasks[row],
                    states.x[i],
                    solver=solver,
                    status=Status(int(states.status[i])).label,
                    objective=states.objective[i],
                    violation=states.violation[i],
                    iterations=states.iterations[i],
                    solve_s=solve_s / len(rows),
                    compile_s=compile_s if i == 0 else 0.0,
                    duals=alm.Duals(states.lam[i], states.z[i], states.penalty[i], states.barrier[i]),
                    state=jax.tree_util.tree_map(lambda a, i=i: a[i], states),
                )
            )
            results[-1].start = str(start[row])
        return results

    results = lifts_of(states, range(len(tasks)), solve_s, compile_s)
    if not further:
        return results
    if one_program:
        others = [(pair, end, 0.0, 0.0) for pair, end in zip(further, ends, strict=True)]
    else:  # a program per barrier rule, each solving its starts of the cold tasks in one batch
        others = []
        for rule in dict.fromkeys(rule for rule, _ in further):
            starts = [(r, k) for r, k in further if r == rule]
            other, compile_s = run, 0.0
            if rule != settings.barrier_rule:
                other, compile_s = _batched_solve(
                    config, settings._replace(barrier_rule=rule), problem, x0, batch, lo, hi, devices
                )
            t0 = time.perf_counter()
            every = other(*joined(*starts_of(starts, lambda rule: rows_of(duals, cold))))
            every = jax.tree_util.tree_map(np.asarray, every)
            seconds = (time.perf_counter() - t0) / len(starts)
            for j, pair in enumerate(starts):
                rows = j * len(cold) + np.arange(len(cold))
                others.append((pair, rows_of(every, rows), seconds, compile_s if j == 0 else 0.0))
    for (_, k), again, seconds, compile_s in others:
        for row, new in zip(cold, lifts_of(again, cold, seconds, compile_s), strict=True):
            new.start = names[k].format(new.start)
            results[row] = better_of(results[row], new)
    return results


def solve_again_cold(
    tasks: list[LiftTask], config: ProblemConfig, results: list[LiftResult], promised: list, **options
) -> list[LiftResult]:
    """``results`` (lifts of ``tasks``, warm-started) with each that ranks below what its start
    promised (``promised``: a :func:`rank` per task, None where nothing was promised) solved
    again cold by :func:`solve_tasks` (``options``: its keyword arguments, the multi-start
    included) and the :func:`better_of` the two kept; a cold lift that won is named
    ``"<its start> after warm"``.  What a build does with a warm start that kept less than its
    parent (:func:`jaxlift.build.solve_chunk`), and ``solve --warm-start`` with one that kept less
    than the stored lifts it started from (:func:`jaxlift.prediction.solve_from_database`)."""
    results = list(results)
    worse = [i for i, p in enumerate(promised) if p is not None and rank(results[i]) < p]
    if worse:
        for i, cold in zip(worse, solve_tasks([tasks[i] for i in worse], config, **options), strict=True):
            cold.start = f"{cold.start} after warm"
            results[i] = better_of(results[i], cold)
    return results


def perturbed_guess(x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, k: int, size: float = 0.05) -> np.ndarray:
    """The multi-start's ``k``-th perturbed start of each row of ``x0`` (tasks, n): x0 moved along
    one fixed pseudo-random direction (a standard normal vector drawn with seed ``k``, the same
    for every task, so that a lift does not depend on its batch), ``size`` × each variable's range
    at most 1 (scaled units: rad for joint control points, m for the box's position), then clipped
    to ``lo``, ``hi`` (tasks, n)."""
    direction = np.random.default_rng(k).standard_normal(x0.shape[-1])
    return np.clip(x0 + size * direction * np.minimum(hi - lo, 1.0), lo, hi)


def turned_robot(
    problem: LiftProblem, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, k: int, size: float = 0.1
) -> np.ndarray:
    """The multi-start's ``k``-th robot-posture start of each row of ``x0`` (tasks, n; variables
    of ``problem``): each of the robot's arm joints turned by one fixed pseudo-random angle over
    the whole lift (a standard normal number per joint drawn with seed ``1000 + k``, the same for
    every task, × ``size`` × the joint's range at most 2π; rad), clipped to ``lo``, ``hi``
    (tasks, n).  The flange leaves its grasp point; the human, the box and the wrench stay.
    Under an objective with the robot's torques the optimum the solver finds follows the robot's
    posture, which the grasp (a point) leaves free in four directions (docs/design.md, "Under
    `human_robot` the optimum follows the robot's posture")."""
    robot, (joints, points) = problem.slices["robot"], problem.variables["robot"]
    x = np.array(x0, np.float64)
    span = np.minimum(hi[..., robot] - lo[..., robot], 2 * np.pi)
    turn = np.random.default_rng(1000 + k).standard_normal(joints)
    x[..., robot] += size * np.repeat(turn, points) * span
    return np.clip(x, lo, hi)


def _multi_start(
    multi_start: MultiStart | None, solver: str, settings: alm.Settings, config: ProblemConfig
) -> tuple[tuple, int, int]:
    """``(further barrier rules, perturbations, postures)`` of :func:`solve_tasks`' ``multi_start``
    (None: :func:`default_multi_start` of ``config`` for the batched solver, :data:`SINGLE_START`
    for IPOPT), checked; ``settings``' own rule left out of the rules (its solve is the first
    start)."""
    if multi_start is None:
        multi_start = default_multi_start(config) if solver == "alm" else SINGLE_START
    rules = tuple(multi_start.barrier_rules)
    unknown = [rule for rule in rules if rule not in alm.BARRIER_RULES]
    if unknown:
        raise JaxliftError(f"barrier rules must be among {alm.BARRIER_RULES}, got {unknown[0]!r}")
    for name in ("perturbations", "postures"):
        count = getattr(multi_start, name)
        if isinstance(count, bool) or int(count) != count or count < 0:
            raise JaxliftError(f"{name} must be a non-negative integer, got {count!r}")
    if (rules or multi_start.perturbations or multi_start.postures) and solver != "alm":
        raise JaxliftError("a multi-start is for the batched solver (alm): IPOPT runs once")
    further_rules = tuple(rule for rule in rules if rule != settings.barrier_rule)
    return further_rules, int(multi_start.perturbations), int(multi_start.postures)


def _program_settings(settings: alm.Settings, rules: tuple[str, ...]) -> tuple[alm.Settings, bool]:
    """``(settings of the first compiled program, whether it is the only one)``: the monotone rule
    alone or beside the quality rule runs in one program, the quality rule's, whose
    ``Duals.adaptive`` False starts follow the monotone rule throughout (the same iterates up to
    rounding) — so one start and the default multi-start share one compiled program per shape."""
    if settings.barrier_rule == "monotone" and tuple(rules) in ((), ("quality",)):
        return settings._replace(barrier_rule="quality"), True
    return settings, False


def rank(lift: LiftResult) -> int:
    """How much a lift promises: 2 converged and certified, 1 converged but uncertified, 0 not
    converged (the order in which a multi-start or a database polish prefers lifts, before the
    lower objective)."""
    return 2 if lift.converged else 1 if lift.solver_converged else 0


def preference(rank_of: int, objective: float) -> tuple:
    """The order in which lifts of one task are preferred, as a key (the larger, the better): of
    higher :func:`rank`, then — between converged lifts — of lower objective; lifts that did not
    converge tie (what :func:`better` compares, from a lift's rank and objective alone)."""
    return (rank_of, -objective if rank_of > 0 else 0.0)


def better(candidate: LiftResult, held: LiftResult) -> bool:
    """Whether ``candidate`` is a better lift of the same task than ``held``: of higher
    :func:`rank`, or of the same (converged) rank and a lower objective (:func:`preference`)."""
    return preference(rank(candidate), candidate.objective) > preference(rank(held), held.objective)


def better_of(held: LiftResult, new: LiftResult) -> LiftResult:
    """The :func:`better` of two solves of one task, with both solves' iterations and times."""
    kept = new if better(new, held) else held
    kept.iterations = held.iterations + new.iterations
    kept.solve_time_s = held.solve_time_s + new.solve_time_s
    kept.compile_time_s = held.compile_time_s + new.compile_time_s
    return kept


def _lower_of(states, again):
    """The batched solver's final states (NumPy leaves, leading axis: tasks) of ``states`` where it
    converged at an objective no higher than ``again``'s (or ``again`` did not converge), else
    ``again``'s; the iterations of both counted."""
    done, redone = states.status == Status.CONVERGED, again.status == Status.CONVERGED
    keep = redone & (~done | (again.objective < states.objective))
    iterations = states.iterations + again.iterations
    states = jax.tree_util.tree_map(
        lambda old, new: np.where(keep.reshape(-1, *[1] * (old.ndim - 1)), new, old), states, again
    )
    return states._replace(iterations=iterations, state=states.state._replace(iterations=iterations))


def solve_task(task: LiftTask, config: ProblemConfig = ProblemConfig(), **kwargs) -> LiftResult:
    """Solve one task (see :func:`solve_tasks`; ``x0``, ``duals`` unbatched)."""
    x0, duals = kwargs.pop("x0", None), kwargs.pop("duals", None)
    if x0 is not None:
        x0 = np.asarray(x0)[None]
    if duals is not None:
        duals = alm.Duals(*(np.asarray(a)[None] for a in duals))
    return solve_tasks([task], config, x0=x0, duals=duals, **kwargs)[0]
