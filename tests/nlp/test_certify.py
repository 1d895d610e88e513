"""Certificates of lifts between their time points: checked against an independent evaluation
(SciPy's B-splines and the chains' forward kinematics), and a lift that drifts only between its
time points is caught."""

import jax
import numpy as np
import pytest
from scipy.interpolate import BSpline

from jaxlift import certify
from jaxlift.kinematics import forward_kinematics_compiled
from jaxlift.lift import _result
from jaxlift.problem import LiftProblem, ProblemConfig, make_params
from jaxlift.task import grasp_points, paper_task

# 10 control points against 5 time points: the agents' profiles have more parameters than time
# points, so a profile can change between the points and not at them
CONFIG = ProblemConfig(n_ctrl=10, n_time=5)


def lift_at(problem, params, task, x):
    """The LiftResult of ``x`` (as if a solver had stopped there), its certificate included."""
    ev = jax.tree_util.tree_map(np.asarray, jax.jit(problem.evaluate)(x, params))
    return _result(
        problem, ev, task, x, solver="alm", status="converged", objective=ev.objective, violation=0.0,
        iterations=0, solve_s=0.0, compile_s=0.0,
    )


@pytest.fixture(scope="module")
def setup():
    problem, task = LiftProblem(CONFIG), paper_task()
    params = make_params(task)
    x = np.asarray(jax.jit(problem.initial_guess)(params))
    x = x + 0.002 * np.random.default_rng(0).normal(size=x.shape)
    return problem, params, task, x


def test_the_certificate_agrees_with_an_independent_evaluation(setup):
    problem, params, task, x = setup
    lift = lift_at(problem, params, task, x)
    cert = lift.certificate
    times = certify.dense_times(task.duration, CONFIG.n_time)
    assert cert.samples == times.size >= 10 * CONFIG.n_time
    knots = problem.knots(task.duration)
    human, robot, box = (BSpline(knots, P.T, 3) for P in problem.control_points(x, params))
    hand = np.array([forward_kinematics_compiled(params.human, q)[-1, :3, 3] for q in human(times)])
    flange = np.array([forward_kinematics_compiled(params.robot, q)[-1, :3, 3] for q in robot(times)])
    local = np.stack(grasp_points(np.asarray(task.box_size)))  # (2, 3) in the box's own axes
    box_frames = [np.asarray(forward_kinematics_compiled(params.box, q))[-1] for q in box(times)]
    # the box's orientation is the last frame's, less its turn at zero rotation
    turn = np.asarray(forward_kinematics_compiled(params.box, np.zeros(6)))[-1, :3, :3]
    points = np.array([F[:3, 3, None] + F[:3, :3] @ turn.T @ local.T for F in box_frames])
    hand_drift = np.linalg.norm(hand - points[:, :, 0], axis=1)
    flange_drift = np.linalg.norm(flange - points[:, :, 1], axis=1)
    assert cert.hand_drift_m == pytest.approx(hand_drift.max(), rel=1e-9, abs=1e-12)
    assert cert.flange_drift_m == pytest.approx(flange_drift.max(), rel=1e-9, abs=1e-12)
    # at the time points the dense evaluation is the NLP's own
    at_points = np.linspace(0, times.size - 1, CONFIG.n_time).astype(int)
    assert np.allclose(hand_drift[at_points], np.linalg.norm(lift.hand_error, axis=1), atol=1e-12)
    # speeds: SciPy's derivative of the same splines
    limits = np.asarray(params.robot.qd_max)[3:]
    speed = np.abs(robot.derivative()(times)[:, 3:]) / limits
    assert cert.robot_speed_ratio == pytest.approx(speed.max(), rel=1e-9)
    # the robot's wrench balances the box at every instant: the residual by the box chain's
    # recursive dynamics (a second implementation of its equations) is rounding, at the time
    # points and between them
    assert np.abs(lift.box_residual).max() < 1e-9
    assert cert.box_force_residual_n < 1e-9 * cert.box_weight_n
    assert cert.box_moment_residual_nm < 1e-9 * cert.box_weight_n * cert.box_size_m


def test_a_lift_that_drifts_between_its_time_points_is_not_certified(setup):
    problem, params, task, x = setup
    lift = lift_at(problem, params, task, x)
    # move the human's elbow (x's human block, DOF 7 of the 11 it moves) along a profile that is
    # zero at every time point: the NLP sees the same lift, the hand leaves the box between points
    B0 = np.asarray(problem.agent_basis[0])  # (n_time, n_free)
    null = np.linalg.svd(B0)[2][-1]
    assert np.abs(B0 @ null).max() < 1e-12
    drifting = x.copy()
    elbow = slice(7 * problem.n_free, 8 * problem.n_free)
    drifting[elbow] += 0.5 * null / np.abs(null).max()
    moved = lift_at(problem, params, task, drifting)
    assert np.allclose(moved.hand_error, lift.hand_error, atol=1e-12)  # identical at the time points
    assert np.allclose(moved.human_q, lift.human_q, atol=1e-12)
    assert moved.certificate.hand_drift_m > lift.certificate.hand_drift_m + 0.01
    failures = certify.failures(moved.certificate)
    assert any(f.startswith("hand ") for f in failures)
    assert moved.status == certify.UNCERTIFIED
    assert certify.certified_status("iteration_limit", moved.certificate) == "iteration_limit"


def test_tolerances_decide_the_status(setup):
    problem, params, task, x = setup
    cert = lift_at(problem, params, task, x).certificate
    loose = certify.Tolerances(
        grasp_m=1.0, joint=1.0, speed_ratio=1e3, torque_ratio=1e3, box_force=1e3, box_moment=1e3
    )
    assert certify.failures(cert, loose) == []
    assert certify.certified_status("converged", cert, loose) == "converged"
    tight = loose._replace(grasp_m=0.5 * max(cert.hand_drift_m, cert.flange_drift_m))
    assert len(certify.failures(cert, tight)) >= 1


def test_grasp_wrenches_between_time_points(setup):
    """The human's wrench is linear between the time points; the robot's balances the box: at the
    time points they are the lift's own, and at every instant the grasp forces sum to m (a − g)."""
    problem, params, task, x = setup
    lift = lift_at(problem, params, task, x)
    times = np.sort(np.concatenate([lift.time, np.random.default_rng(5).uniform(0, task.duration, 40)]))
    human, robot = certify.grasp_wrenches_at(lift, times)
    at_points = np.searchsorted(times, lift.time)
    assert np.allclose(human[at_points], lift.human_wrench, rtol=0, atol=1e-9)
    assert np.allclose(robot[at_points], lift.robot_wrench, rtol=0, atol=1e-9)
    k = int(np.argmax((times > lift.time[1]) & (times < lift.time[2])))
    share = (times[k] - lift.time[1]) / (lift.time[2] - lift.time[1])
    assert np.allclose(human[k], (1 - share) * lift.human_wrench[1] + share * lift.human_wrench[2], atol=1e-9)
    _, _, (_, _, acceleration) = problem.sample(x, params, times)
    carried = task.box_mass * (acceleration[:, :3] - np.array([0.0, 0.0, -9.81]))
    assert np.abs(human[:, :3] + robot[:, :3] - carried).max() < 1e-9 * task.box_mass
