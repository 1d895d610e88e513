"""Predicted lifts (jaxlift.prediction) on a tiny synthetic database: exact where the stored lifts
are affine in the task parameters, the stored lift itself at a stored task, flagged outside."""

import numpy as np
import pytest
from fake_lifts import CONFIG, fake_result

from jaxlift.database import LiftDB, write_lifts
from jaxlift.grid import grid_from_dict
from jaxlift.problem import LiftProblem, make_params

GRID = {
    "problem": {"n_ctrl": 6, "n_time": 5},
    "axes": {"box_mass": [8.0, 10.0, 12.0], "box_goal_z": [0.6, 0.7, 0.8]},
}


def _affine(task, problem):
    """Made-up variables, multipliers and objective that are affine in (mass, goal z), inside
    the bounds."""
    lo, hi = problem.bounds(make_params(task))
    middle = np.where(np.isfinite(lo) & np.isfinite(hi) & (hi - lo < 1e6), (lo + hi) / 2, 0.0)
    u, v = task.box_mass - 10.0, task.box_goal[2] - 0.7
    ramp = np.linspace(-1, 1, len(middle))
    return middle + 1e-3 * (u * ramp + 5 * v * ramp[::-1]), 0.1 + 0.01 * u - 0.2 * v


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    grid = grid_from_dict(GRID)
    problem = LiftProblem(CONFIG)
    m_G = problem.n_ineq + 2 * problem.n_variables
    lifts = []
    for i, task in enumerate(grid.tasks()):
        lift = fake_result(task, seed=5 * i + 1)  # converged
        lift.x, lift.objective = _affine(task, problem)
        u = task.box_mass - 10.0
        lift.eq_multipliers = np.full(problem.n_eq, 1.0 + u)
        lift.ineq_multipliers = np.full(m_G, 0.5 - 0.1 * u)
        lift.penalty = 10.0 + i
        lifts.append(lift)
    path = tmp_path_factory.mktemp("prediction") / "db.h5"
    write_lifts(path, lifts, grid=grid, grid_index=list(range(len(lifts))))
    return LiftDB(path)


def test_an_affine_database_is_predicted_exactly_inside_its_span(db):
    problem = LiftProblem(CONFIG)
    base = db.task(0)
    task = base.replace(box_mass=9.1, box_goal=(*base.box_goal[:2], 0.74))
    p = db.predict(task)
    x, objective = _affine(task, problem)
    assert p.inside and len(p.neighbours) == 5  # 2 parameters vary: 2 · 2 + 1
    np.testing.assert_allclose(p.x, x, atol=1e-12)
    assert p.objective == pytest.approx(objective, abs=1e-12)
    assert p.misfit < 1e-12 and p.objective_misfit < 1e-12
    np.testing.assert_allclose(p.eq_multipliers, 1.0 + (9.1 - 10.0), atol=1e-12)
    assert p.penalty == min(db.lift(int(i)).penalty for i in p.neighbours)
    assert np.all(np.sort(p.distances) == p.distances) and p.distances[0] > 0


def test_a_stored_task_is_its_lift_and_a_far_one_is_outside(db):
    lift = db.lift(4)
    p = db.predict(lift.task)
    assert p.neighbours[0] == 4 and p.distances[0] == 0
    np.testing.assert_allclose(p.x, lift.x, atol=1e-9)
    far = lift.task.replace(box_mass=14.0)
    assert not db.predict(far).inside
    other = lift.task.replace(duration=lift.task.duration + 0.2)  # a parameter the lifts share
    assert not db.predict(other).inside
    several = db.predict([lift.task, far])
    assert [q.task for q in several] == [lift.task, far]


def test_nonlinear_neighbours_show_in_the_misfit(db, tmp_path):
    grid = grid_from_dict(GRID)
    lifts = [db.lift(i) for i in range(len(db))]
    lifts[4].x = lifts[4].x + 0.01  # the middle lift off the plane of the others
    path = tmp_path / "bent.h5"
    write_lifts(path, lifts, grid=grid, grid_index=list(range(len(lifts))))
    p = LiftDB(path).predict(lifts[4].task.replace(box_mass=10.4))
    assert 0.1 * 0.01 < p.misfit < 2 * 0.01  # of the order of the bump (the fit spreads it)


def test_the_cached_bounds_are_the_tasks_own():
    from jaxlift.prediction import _bounds, _chains
    from jaxlift.task import paper_task

    problem = LiftProblem(CONFIG)
    for task in (
        paper_task().replace(
            box_mass=13.0, box_size=(0.5, 0.3, 0.25), box_goal=(0.45, -0.2, 0.8), duration=1.6
        ),
        paper_task().replace(human_height=1.62, human_mass=58.0, human_sex="female"),
    ):
        for mine, theirs in zip(
            _bounds(CONFIG, _chains(task)), problem.bounds(make_params(task)), strict=True
        ):
            assert np.array_equal(mine, theirs)
