"""B-spline profiles and lift tasks."""

import numpy as np
import pytest

from jaxlift import JaxliftError
from jaxlift.bspline import basis, clamped_knots, static_map
from jaxlift.task import LiftTask, load_task, paper_task, task_grid


def test_basis_is_a_partition_of_unity_and_clamped():
    b = basis(8, 21)
    assert np.allclose(b.B0.sum(1), 1.0) and np.allclose(b.B1.sum(1), 0.0, atol=1e-12)
    assert b.B0[0, 0] == 1.0 and b.B0[-1, -1] == 1.0
    assert b.weights.sum() == pytest.approx(1.0)
    assert clamped_knots(8) == pytest.approx([0, 0, 0, 0, 0.2, 0.4, 0.6, 0.8, 1, 1, 1, 1], abs=1e-15)


def test_derivative_matrices_match_finite_differences():
    fine = basis(8, 4001)
    P = np.random.default_rng(0).normal(size=8)
    q, v, a = fine.B0 @ P, fine.B1 @ P, fine.B2 @ P
    assert np.abs(np.gradient(q, fine.s) - v)[5:-5].max() < 1e-5 * np.abs(v).max()
    assert np.abs(np.gradient(v, fine.s) - a)[5:-5].max() < 2e-3 * np.abs(a).max()


@pytest.mark.parametrize("zero_acceleration, n_free", [(True, 4), (False, 6)])
def test_static_map_gives_rest_at_both_ends(zero_acceleration, n_free):
    S = static_map(8, zero_acceleration=zero_acceleration)
    assert S.shape == (8, n_free)
    b = basis(8, 11)
    z = np.random.default_rng(1).normal(size=n_free)
    q, v, a = b.B0 @ S @ z, b.B1 @ S @ z, b.B2 @ S @ z
    assert q[0] == pytest.approx(z[0]) and q[-1] == pytest.approx(z[-1])
    assert abs(v[0]) < 1e-12 and abs(v[-1]) < 1e-12
    if zero_acceleration:
        assert abs(a[0]) < 1e-9 and abs(a[-1]) < 1e-9
    else:
        assert abs(a[0]) > 1e-6


def test_paper_task_mapping():
    task = paper_task()
    assert task.box_mass == 10.0 and task.duration == 1.2
    hand = np.array(task.box_start) + task.human_grasp
    flange = np.array(task.box_start) + task.robot_grasp
    assert hand[0] == pytest.approx(0.375) and hand[2] == pytest.approx(0.1)
    assert task.robot_position[0] - flange[0] == pytest.approx(0.675)
    goal_hand = np.array(task.box_goal) + task.human_grasp
    assert goal_hand[0] == pytest.approx(0.3) and goal_hand[2] == pytest.approx(0.6)
    assert task.robot_position[0] - task.human_position[0] == pytest.approx(1.3)


@pytest.mark.parametrize("changes, message", [
    (dict(box_mass=-1.0), "box_mass"),
    (dict(box_mass=float("nan")), "box_mass"),
    (dict(duration=0.0), "duration"),
    (dict(box_goal=(3.0, 0.0, 0.7)), "reach"),
    (dict(box_start=(0.5, -0.23, 0.05)), "floor"),
    (dict(box_start=(0.5, -0.23)), "three"),
    (dict(human_sex="other"), "human_sex"),
    (dict(box_goal=(0.1, -0.23, 0.7)), "toes"),
])
def test_bad_tasks_are_refused(changes, message):
    with pytest.raises(JaxliftError, match=message):
        paper_task().replace(**changes)


def test_grid_is_the_cartesian_product():
    grid = task_grid(box_mass=[5, 10], duration=[1.0, 1.2, 1.5])
    assert len(grid) == 6 and {t.box_mass for t in grid} == {5.0, 10.0}
    with pytest.raises(JaxliftError, match="unknown task parameter"):
        task_grid(box_weight=[1])
    with pytest.raises(JaxliftError, match="non-empty"):
        task_grid(box_mass=[])


def test_task_file(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text("box_mass = 7.5\nbox_goal = [0.45, -0.23, 0.8]\n")
    task = load_task(path)
    assert task.box_mass == 7.5 and task.box_goal == (0.45, -0.23, 0.8)
    assert task == paper_task().replace(box_mass=7.5, box_goal=(0.45, -0.23, 0.8))
    path.write_text("box_mas = 3\n")
    with pytest.raises(JaxliftError, match="unknown keys"):
        load_task(path)
    path.write_text("box_mass = \n")
    with pytest.raises(JaxliftError, match="TOML"):
        load_task(path)
    assert isinstance(paper_task(), LiftTask)
