"""The multi-start's starting points, without solving: the perturbed guess and the robot's turned
postures (:mod:`jaxlift.lift`)."""

import numpy as np

from jaxlift.lift import _inputs, perturbed_guess, turned_robot
from jaxlift.problem import ProblemConfig
from jaxlift.task import paper_variants

SMALL = ProblemConfig(n_ctrl=6, n_time=5)


def test_a_turned_robot_moves_each_arm_joint_by_one_angle_and_nothing_else():
    """``turned_robot``: the robot's control points only, each arm joint by one angle over the
    whole lift (a joint's profile keeps its shape), the same angles for every task (a lift does
    not depend on its batch), within the bounds, another set of angles for another k."""
    tasks = paper_variants()[:3]
    problem, _, _, _, x0, bounds = _inputs(tasks, SMALL)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    robot = problem.slices["robot"]
    joints, points = problem.variables["robot"]
    x1 = turned_robot(problem, x0, lo, hi, 1)
    assert np.all(x1 >= lo) and np.all(x1 <= hi)
    others = np.ones(x0.shape[1], bool)
    others[robot] = False
    np.testing.assert_array_equal(x1[:, others], x0[:, others])
    turn = (x1 - x0)[:, robot].reshape(len(tasks), joints, points)
    clipped = (x1[:, robot] == lo[:, robot]) | (x1[:, robot] == hi[:, robot])
    assert not clipped.any()  # the paper's variants: no guess near a robot joint limit at size 0.1
    np.testing.assert_allclose(turn, turn[:, :, :1].repeat(points, axis=2), atol=1e-12)
    np.testing.assert_allclose(turn[:, :, 0], turn[:1, :, 0].repeat(len(tasks), axis=0), atol=1e-12)
    span = np.minimum(hi - lo, 2 * np.pi)[0, robot].reshape(joints, points)[:, 0]
    assert 0.02 < np.abs(turn[0, :, 0] / span).max() < 0.5  # 0.1 × a standard normal per joint
    x2 = turned_robot(problem, x0, lo, hi, 2)
    assert np.abs(x2 - x1).max() > 0.05
    np.testing.assert_array_equal(turned_robot(problem, x0, lo, hi, 1), x1)
    # the two kinds of start differ: the perturbed guess moves every variable
    moved = perturbed_guess(x0, lo, hi, 1) != x0
    assert moved[:, others].any() and moved[:, robot].any()
