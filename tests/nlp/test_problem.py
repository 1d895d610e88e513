"""The lifting NLP: layout, counts and the physics built into it."""

import jax
import numpy as np
import pytest

from jaxlift.objectives import objective
from jaxlift.problem import LiftProblem, ProblemConfig, make_params
from jaxlift.task import paper_task

CONFIG = objective("paper").applied_to(ProblemConfig(n_ctrl=8, n_time=6))


@pytest.fixture(scope="module")
def setup():
    problem = LiftProblem(CONFIG)
    params = make_params(paper_task())
    x0 = jax.jit(problem.initial_guess)(params)
    evaluation = jax.jit(problem.evaluate)(x0, params)
    return problem, params, x0, evaluation


def test_counts(setup):
    problem, *_ = setup
    counts = problem.counts()
    # agents: q̇ = 0 at the ends (8 − 2 free per DOF); box: q̇ = q̈ = 0 and fixed end poses
    assert counts["n_variables"] == 11 * 6 + 7 * 6 + 6 * 2 + 6 * 6
    # 42 inequalities per time point, less the box's progress at t = 0 and T (identically 0);
    # then ± the speed of the 18 agent DOFs at the derivative's 7 control points less the two
    # that static ends pin to 0
    assert counts["n_constraints"] == 6 * 6 + 42 * 6 - 2 + 2 * 18 * 5
    assert LiftProblem(ProblemConfig(n_ctrl=8, n_time=6, speed_limits=False)).counts()["n_constraints"] == (
        6 * 6 + 42 * 6 - 2
    )
    assert counts["paper_n_variables"] == 224 and counts["paper_n_constraints"] == 894


def test_pack_unpack_round_trip(setup):
    problem, params, x0, _ = setup
    x = np.random.default_rng(0).normal(size=problem.n_variables)
    assert np.allclose(problem.pack(*problem.unpack(x, params)), x)


def test_box_equations_of_motion_hold_by_construction(setup):
    problem, params, x0, ev = setup
    assert np.abs(np.asarray(ev.box_residual)).max() < 1e-9
    x = np.asarray(x0) + 0.05 * np.random.default_rng(1).normal(size=x0.shape)
    assert np.abs(np.asarray(jax.jit(problem.evaluate)(x, params).box_residual)).max() < 1e-9
    # the closed-form Newton-Euler against the chain's recursive dynamics, far from the lift's
    # states: 3 random (q_b, q̇_b, q̈_b, human wrench)
    states = np.random.default_rng(2).normal(size=(3, 4, 6))
    states[:, 0, 3:] *= 0.5  # rad: away from gimbal lock

    def residual_and_robot_wrench(qb, qbd, qbdd, w):
        points, w_r = problem._box(params, qb, qbd, qbdd, w)
        return problem._box_residual(params, qb, qbd, qbdd, points, w, w_r), w_r

    residual, w_r = jax.jit(jax.vmap(residual_and_robot_wrench))(*states.transpose(1, 0, 2))
    for r, wr in zip(np.asarray(residual), np.asarray(w_r), strict=True):
        assert np.abs(r).max() < 1e-9 * (1.0 + np.abs(wr).max())


def test_static_start_and_end_and_box_poses(setup):
    problem, params, _, ev = setup
    for _q, qd, _qdd in (ev.profiles.human, ev.profiles.robot, ev.profiles.box):
        assert np.abs(np.asarray(qd)[[0, -1]]).max() < 1e-9
    assert np.abs(np.asarray(ev.profiles.box[2])[[0, -1]]).max() < 1e-9
    qb = np.asarray(ev.profiles.box[0])
    assert np.allclose(qb[0, :3], params.box_start) and np.allclose(qb[-1, :3], params.box_goal)
    assert np.allclose(qb[[0, -1], 3:], 0.0)
    # at rest the grasps carry the box: vertical forces add up to its weight
    vertical = np.asarray(ev.human_wrench)[:, 2] + np.asarray(ev.robot_wrench)[:, 2]
    assert vertical[[0, -1]] == pytest.approx([10.0 * 9.81] * 2, rel=1e-9)


def test_initial_guess_puts_hand_and_flange_on_the_box_at_both_ends(setup):
    problem, params, x0, ev = setup
    eq = np.asarray(ev.eq).reshape(CONFIG.n_time, 2, 3)
    assert np.abs(eq[[0, -1]]).max() < 1e-6
    lo, hi = problem.bounds(params)
    assert np.all(np.asarray(x0) >= lo - 1e-12) and np.all(np.asarray(x0) <= hi + 1e-12)


def test_objective_is_the_trapezoidal_integral_of_squared_human_torques(setup):
    problem, params, _, ev = setup
    tau = np.asarray(ev.human_tau)[:, 3:13]
    t = np.asarray(ev.profiles.time)
    integral = np.trapezoid(np.sum(tau**2, axis=1), t)
    assert float(ev.objective_physical) == pytest.approx(integral, rel=1e-12)
    assert float(np.sum(np.asarray(ev.residuals) ** 2)) == pytest.approx(float(ev.objective), rel=1e-12)


@pytest.mark.slow
def test_solver_functions_agree_with_evaluate(setup):
    problem, params, x0, ev = setup
    functions = problem.solver_functions()
    f, eq, ineq, r = functions.combined(x0, params)
    assert float(f) == pytest.approx(float(ev.objective), rel=1e-12)
    assert np.allclose(eq, ev.eq) and np.allclose(ineq, ev.ineq) and np.allclose(r, ev.residuals)
    assert float(functions.objective(x0, params)) == pytest.approx(float(f), rel=1e-12)


@pytest.mark.slow
def test_chain_rule_jacobians_and_hessian_match_autodiff(setup):
    """linearize's Jacobians and lagrangian_hessian against JAX autodiff of evaluate, probed in 3
    random directions V: J V by forward mode, H V by forward-over-reverse (a wrong entry shows in a
    random probe with probability 1; the full autodiff matrices cost minutes to compile and run)."""
    problem, params, x0, _ = setup
    rng = np.random.default_rng(2)
    x = np.asarray(x0) + 0.01 * rng.normal(size=x0.shape)
    # what the solver calls (linearize is its first element); the Jacobians by the chain rule
    (r, c, g, Jr, Jc, Jg), points = jax.jit(problem.linearize_with_jacobians)(x, params)

    def stacked(y):
        ev = problem.evaluate(y, params)
        return ev.residuals, ev.eq, ev.ineq

    V = rng.normal(size=(problem.n_variables, 3))
    values, forward = jax.jit(jax.vmap(lambda v: jax.jvp(stacked, (x,), (v,)), in_axes=1, out_axes=1))(V)
    for value, reference in zip((r, c, g), values, strict=True):
        assert np.allclose(value, np.asarray(reference)[:, 0], atol=1e-12)
    for J, Jv in zip((Jr, Jc, Jg), forward, strict=True):
        assert np.allclose(np.asarray(J) @ V, Jv, atol=1e-9 * (1 + np.abs(Jv).max()))
    # no row is 0 with a zero gradient (as the box's progress at t = 0 and T would be): always
    # active, its multiplier grows without bound and skews the solver's scaled stationarity test
    always_zero = (np.abs(np.asarray(g)) < 1e-12) & (np.abs(np.asarray(Jg)).max(axis=1) < 1e-12)
    assert not always_zero.any(), np.flatnonzero(always_zero)
    lam_eq, lam_in = rng.normal(size=problem.n_eq), rng.normal(size=problem.n_ineq)
    H = jax.jit(problem.lagrangian_hessian)(x, 0.7, lam_eq, lam_in, params)  # IPOPT's

    def lagrangian(y):
        ev = problem.evaluate(y, params)
        return 0.7 * ev.objective + lam_eq @ ev.eq + lam_in @ ev.ineq

    hvp = jax.jit(jax.vmap(lambda v: jax.jvp(jax.grad(lagrangian), (x,), (v,))[1], in_axes=1, out_axes=1))(V)
    assert np.allclose(np.asarray(H) @ V, hvp, atol=1e-8 * (1 + np.abs(hvp).max()))
    assert np.allclose(H, np.asarray(H).T, atol=1e-12 * (1 + np.abs(H).max()))
    # the batched solver's interior-point Newton matrix: the Hessian from the linearization's
    # per-time-point Jacobians, the barrier's J_inᵀ diag(d) J_in added per time point
    d = rng.uniform(0.0, 100.0, size=problem.n_ineq)
    newton = jax.jit(problem.solver_functions().newton_matrix)
    W = newton(x, 0.7, lam_eq, lam_in, d, params, points)
    reference = H + (np.asarray(Jg).T * d) @ np.asarray(Jg)
    assert np.allclose(W, reference, rtol=0, atol=1e-12 * (1 + np.abs(reference).max()))


@pytest.mark.slow
def test_flange_equalities_are_nearly_dependent_only_on_the_default_configuration():
    """σ_min/σ_max of the equality Jacobian at the initial guess, which decides whether the
    batched solver preconditions the equalities (``alm.Settings.equality_scaling_below``): the
    default configuration (9 / 13) and the paper's (8 / 11) are far below the threshold, the
    small one (6 / 5) far above, so it runs the plain solver's arithmetic."""
    from jaxlift.solvers import alm

    below = alm.Settings().equality_scaling_below
    params = make_params(paper_task())
    ratios = {}
    for config in (ProblemConfig(), ProblemConfig(n_ctrl=8, n_time=11), ProblemConfig(n_ctrl=6, n_time=5)):
        problem = LiftProblem(config)
        x0 = jax.jit(problem.initial_guess)(params)
        Jc = jax.jit(problem.linearize)(x0, params)[4]
        singular = np.linalg.svd(np.asarray(Jc), compute_uv=False)
        ratios[config.n_time] = singular[-1] / singular[0]
        assert bool(alm._ill_conditioned(Jc, below)) == (config.n_time != 5)
    assert ratios[13] < below / 10 and ratios[11] < below / 10 and ratios[5] > below * 10


def test_speed_rows_bound_the_continuous_speed(setup):
    """Where the speed rows hold, every agent joint's speed is within its limit at every instant
    (sampled densely by SciPy's B-spline, an independent evaluation); where one row is broken,
    the sampled speed passes the limit too (the bound is the convex hull of the derivative's
    control points, so it is tight near a single large control point)."""
    from scipy.interpolate import BSpline

    problem, params, x0, _ = setup
    T = float(params.duration)
    times = np.linspace(0.0, T, 2001)
    limits = np.concatenate([np.asarray(params.human.qd_max)[2:], np.asarray(params.robot.qd_max)[3:]])
    rng = np.random.default_rng(4)
    agents = slice(0, problem.sizes["human"] + problem.sizes["robot"])
    still = np.asarray(x0).copy()  # every agent joint held at its mean pose: no speed at all
    still[agents] = still[agents].reshape(18, -1).mean(axis=1).repeat(problem.n_free)
    for scale in (0.01, 2.0):
        x = still + scale * rng.normal(size=x0.shape)
        rows = np.asarray(problem.speed(x, params))
        human, robot, _ = problem.control_points(x, params)
        P = np.concatenate([human[2:], robot[3:]])
        velocity = BSpline(problem.knots(T), P.T, 3).derivative()  # in s⁻¹: T is in the knots
        speed = np.abs(velocity(times))  # (k, 18)
        # the rows are the derivative's control points over the limits, less the two end ones
        # that the static start and end pin to zero
        control = velocity.c[: P.shape[1] - 1].T  # (18, n_ctrl − 1)
        assert np.abs(control[:, [0, -1]]).max() < 1e-12
        finite = np.isfinite(limits)
        expected = control[:, 1:-1] / limits[:, None] - 1.0
        positive = rows[: rows.size // 2].reshape(18, -1)
        assert np.allclose(positive[finite], expected[finite], rtol=0, atol=1e-12)
        ratio = (speed / limits).max(axis=0)
        bound = np.maximum(rows[: rows.size // 2], rows[rows.size // 2 :]).reshape(18, -1).max(axis=1) + 1
        assert np.all(ratio[finite] <= bound[finite] + 1e-12)  # the rows bound the continuous speed
        assert np.all(bound[~finite] == 0)
        if scale == 2.0:
            assert (rows > 0).any() and (ratio[finite] > 1).any()
        else:
            assert (rows <= 0).all() and (ratio[finite] <= 1).all()
