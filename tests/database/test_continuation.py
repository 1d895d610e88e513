"""Continuation builds: the wave plan (pure), and a continuation build against a cold one."""

import re

import numpy as np
import pytest

from jaxlift.continuation import COLD, build_plan, plan, seed_budget, seed_coordinates, seed_stride

# the build tests' three masses: the small configuration under the paper's objective, where their
# figures were measured (under the default human_robot one cold start of 10 kg stops at the
# iteration limit, where the continuation converges)
PAPER_SMALL = {"n_ctrl": 6, "n_time": 5, "normalize_torques": False, "robot_weight": 0.0}


@pytest.mark.parametrize(
    "shape, seeds",
    [((5, 5), 8), ((3, 4), 8), ((12,), 3), ((2, 3, 4), 1), ((1,), 8), ((7, 5), 8), ((3, 2, 2), 3), ((3,), 1)],
)
def test_every_point_has_a_parent_one_wave_and_one_step_nearer_a_seed(shape, seeds):
    p = plan(shape, seeds)
    n_seeds = int((p.wave == 0).sum())
    assert 1 <= n_seeds <= seeds and p.stride == seed_stride(shape, seeds, p.corners)
    coords = np.stack(np.unravel_index(np.arange(len(p.wave)), shape), axis=1)
    last = np.asarray(shape) - 1

    def seed_count(stride):
        return np.prod([len(seed_coordinates(n, stride, p.corners)) for n in shape])

    assert p.stride == 1 or seed_count(p.stride - 1) > seeds  # the smallest stride
    # the corners are seeds wherever they fit (2 per axis longer than one point)
    assert p.corners == (np.prod([min(n, 2) for n in shape]) <= seeds)
    seed = (coords % p.stride == 0) | (p.corners & (coords == last))
    assert np.array_equal(p.wave == 0, seed.all(axis=1))
    assert np.all((p.parent == COLD) == (p.wave == 0))
    child = np.flatnonzero(p.wave > 0)
    assert np.array_equal(p.wave[p.parent[child]], p.wave[child] - 1)
    steps = np.abs(coords[child] - coords[p.parent[child]])
    assert steps.max(axis=1).tolist() == [1] * len(child)
    assert sorted(np.concatenate(p.waves()).tolist()) == list(range(len(p.wave)))
    todo = np.arange(len(p.wave))[1::2]
    assert sorted(np.concatenate([[], *p.waves(todo)]).tolist()) == todo.tolist()


def test_a_build_seeds_at_most_a_quarter_of_its_grid_by_default():
    """One batch of seeds, at most a quarter of the grid: the built-in default grid (3 × 2 × 2)
    keeps its two seeds, a 7 × 5 grid gets its corners among six."""
    assert seed_budget((3, 2, 2), 8) == 3 and seed_budget((7, 5), 8) == 8 and seed_budget((2,), 8) == 1
    assert seed_budget((7, 5), 8, seeds=20) == 20
    assert np.array_equal(build_plan((7, 5), 8).parent, plan((7, 5), 8).parent)
    assert np.array_equal(build_plan((7, 5), 8, seeds=2).wave, plan((7, 5), 2).wave)
    default, large = plan((3, 2, 2), seed_budget((3, 2, 2), 8)), plan((7, 5), seed_budget((7, 5), 8))
    assert not default.corners and np.flatnonzero(default.wave == 0).tolist() == [0, 8]
    corners = [np.ravel_multi_index(c, (7, 5)) for c in ((0, 0), (0, 4), (6, 0), (6, 4))]
    assert large.corners and set(corners) <= set(np.flatnonzero(large.wave == 0).tolist())


def test_a_continuation_build_is_as_good_as_a_cold_one_in_fewer_iterations(tmp_path):
    """Three masses 0.5 kg apart (the small configuration), one start per lift
    (:data:`~jaxlift.lift.SINGLE_START`): a seed solved cold, the next from it, the last from that — optima at
    least as low as solving each cold from the same one start, each warm one in fewer iterations,
    and the Python API's report counts them.  (Not the same optima: here the cold solves of 10
    and 10.5 kg settle 3.3 % and 2.7 % higher than the continuation — measured.  Under the default
    multi-start the cold solves of those two end 2.9 % and 2.4 % *below* the continuation's, which
    follows the seed's optimum: measured, docs/design.md, "Continuation".)"""
    from jaxlift.build import build_database
    from jaxlift.database import LiftDB
    from jaxlift.grid import grid_from_dict
    from jaxlift.lift import SINGLE_START

    grid = grid_from_dict({"problem": PAPER_SMALL, "axes": {"box_mass": [9.5, 10.0, 10.5]}})
    reports, dbs = {}, {}
    for continuation in (True, False):
        out = tmp_path / f"{continuation}.h5"
        reports[continuation] = build_database(
            grid, out, batch=3, seeds=1, continuation=continuation, progress=False, multi_start=SINGLE_START
        )
        dbs[continuation] = LiftDB(out)
    warm, cold = dbs[True], dbs[False]
    assert warm.solver_converged.all() and cold.solver_converged.all()  # 6 / 5: not certified
    assert reports[True].n_warm == 2 and reports[False].n_warm == 0 and reports[True].n_fallback == 0
    assert reports[True].plan.parent.tolist() == [COLD, 0, 1] and reports[False].plan is None
    order = np.argsort(warm.grid_index), np.argsort(cold.grid_index)
    objective = warm.statistics["objective"][order[0]], cold.statistics["objective"][order[1]]
    assert objective[0][0] == objective[1][0]
    assert np.all(objective[0] <= objective[1] * (1 + 1e-6))
    iterations = warm.statistics["iterations"][order[0]], cold.statistics["iterations"][order[1]]
    assert iterations[0][0] == iterations[1][0]  # the seed: the same cold solve
    assert np.all(iterations[0][1:] < iterations[1][1:])
    assert reports[True].iterations == iterations[0].sum() < reports[False].iterations


def test_polish_carries_the_lower_optima_to_the_cold_builds_lifts(tmp_path):
    """The cold build of the same three masses, one start per lift, polished: each lift re-solved
    from its grid neighbours' solutions, then the neighbours of those that came down re-solved
    from them — the two that the cold solves left in higher optima come down (to the
    continuation's, within the tolerances), none goes up, and the file is rewritten whole.  One
    pass (``passes=1``) carries the lower optimum only one step: the 10.5 kg lift stays higher."""
    import shutil

    from jaxlift.build import build_database, polish_database
    from jaxlift.database import LiftDB
    from jaxlift.grid import grid_from_dict
    from jaxlift.lift import SINGLE_START

    grid = grid_from_dict({"problem": PAPER_SMALL, "axes": {"box_mass": [9.5, 10.0, 10.5]}})
    out, once = tmp_path / "cold.h5", tmp_path / "once.h5"
    build_database(grid, out, batch=3, continuation=False, progress=False, multi_start=SINGLE_START)
    shutil.copy(out, once)
    before = LiftDB(out)
    after_pass = []
    def record(lifts):
        after_pass.append([lift.objective for lift in lifts])

    report = polish_database(grid, out, batch=3, progress=False, after_pass=record)
    one_pass = polish_database(grid, once, batch=3, progress=False, passes=1)
    after = LiftDB(out)
    assert report.n_lifts == 3 and report.passes[0] == 4 == one_pass.n_solves  # 0 ← 1, 1 ← 0 and 2, 2 ← 1
    assert len(report.passes) == 2 and report.n_solves == sum(report.passes)  # at most the diameter, 2
    assert report.passes[1] <= 3  # only from the lifts the first pass brought down
    assert len(report.pass_seconds) == 2 and 0 < sum(report.pass_seconds) <= report.elapsed_s
    assert report.n_improved >= 2 and np.all(report.improvements > 0)
    assert np.array_equal(after.grid_index, before.grid_index) and after.solver_converged.all()
    old, new = before.statistics["objective"], after.statistics["objective"]
    assert np.all(new <= old) and np.sum(new < old) == report.n_improved
    np.testing.assert_allclose(np.sort((1 - new / old)[new < old]), np.sort(report.improvements), rtol=1e-9)
    assert np.all(new <= LiftDB(once).statistics["objective"] * (1 + 1e-9))
    assert len(after_pass) == 2 and after_pass[0] == LiftDB(once).statistics["objective"].tolist()
    assert after_pass[1] == new.tolist()
    heaviest = int(np.argmax(before.grid_index))
    assert new[heaviest] < 0.99 * LiftDB(once).statistics["objective"][heaviest]


@pytest.mark.slow
def test_build_db_polish_reports_its_passes(tmp_path, capsys):
    """`jaxlift build-db --cold --single-start --polish` on the three masses: the polish line
    names the lifts it lowered and its solves per pass (4 then 2, as the Python API's polish of
    the same cold build above); exit status 1, the lifts of 6 / 5 being uncertified."""
    from jaxlift.cli import main
    from jaxlift.database import LiftDB

    grid = tmp_path / "three.toml"
    grid.write_text(
        "[problem]\nn_ctrl = 6\nn_time = 5\nnormalize_torques = false\nrobot_weight = 0.0\n\n"
        "[axes]\nbox_mass = [9.5, 10.0, 10.5]\n"
    )
    out = tmp_path / "db.h5"
    status = main(
        ["build-db", "--grid", str(grid), "--out", str(out), "--batch", "3", "--cold", "--single-start",
         "--polish", "--quiet"]
    )
    text = capsys.readouterr().out
    assert status == 1 and LiftDB(out).solver_converged.all()
    assert re.search(r"polish: [23] of 3 lifts improved from a neighbour's solution", text), text
    assert "; 6 solves in 2 pass(es), " in text, text
