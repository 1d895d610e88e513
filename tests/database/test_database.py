"""Grid files, the HDF5 database (write, append, read, nearest) and its crash safety — on made-up
lifts, no solving (tests/test_build.py builds real ones)."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest
from fake_lifts import CONFIG, fake_result

from jaxlift.cli import main
from jaxlift.database import LiftDB, append_lifts, temporary_files, write_lifts
from jaxlift.errors import JaxliftError
from jaxlift.grid import grid_from_dict, load_grid
from jaxlift.task import paper_task

GRID = {
    "problem": {"n_ctrl": 6, "n_time": 5},
    "axes": {
        "box_mass": [5.0, 10.0, 15.0],
        "box_goal_z": {"start": 0.6, "stop": 0.8, "num": 3},
        "duration": [1.0, 1.4],
    },
}


def test_grid_is_the_product_of_its_axes_in_order():
    grid = grid_from_dict(GRID)
    tasks = grid.tasks()
    assert len(grid) == len(tasks) == 18 and grid.shape == (3, 3, 2)
    assert grid.config == CONFIG
    assert [t.duration for t in tasks[:2]] == [1.0, 1.4]  # the last axis varies fastest
    assert tasks[2].box_goal == pytest.approx((0.425, -0.23, 0.7))  # a component axis
    assert tasks[17].box_mass == 15.0 and tasks[17].box_goal[2] == pytest.approx(0.8)
    assert tasks[0].box_start == paper_task().box_start  # the rest is the paper's task
    assert grid_from_dict(GRID).fingerprint == grid.fingerprint
    other = {**GRID, "problem": {"n_ctrl": 6, "n_time": 7}}
    assert grid_from_dict(other).fingerprint != grid.fingerprint
    # one task at any values of the axes: a grid point's, or one between them
    assert grid.task_at([15.0, 0.8, 1.4]) == tasks[17]
    between = grid.task_at([12.5, 0.65, 1.2])
    assert between.box_mass == 12.5 and between.box_goal == pytest.approx((0.425, -0.23, 0.65))
    assert between.duration == 1.2 and between.box_start == paper_task().box_start


def test_default_grid_loads():
    grid = load_grid()
    assert len(grid) >= 8 and len({t for t in grid.tasks()}) == len(grid)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"axes": {"box_weight": [1.0]}}, "unknown grid axis 'box_weight'"),
        ({"axes": {"box_mass": []}}, "must be a non-empty list"),
        ({"axes": {"box_mass": {"start": 1, "stop": 2}}}, "needs exactly start, stop and num"),
        ({"axes": {"box_mass": {"start": 1, "stop": 2, "num": 0}}}, "num must be a positive integer"),
        ({"axes": {"box_mass": [5.0, -1.0]}}, "grid point 1 (box_mass=-1.0): box_mass must be positive"),
        ({"axes": {"box_goal_x": [0.45, 3.0]}}, "box_goal (3.0, -0.23, 0.7) is out of the human's reach"),
        ({"problem": {"n_knots": 4}}, "unknown [problem] keys n_knots"),
        ({"problem": {"n_ctrl": 2}}, "n_ctrl must be at least 6"),
        ({"task": {"duration": 0.0}}, "duration T must be positive"),
        ({"solver": {}}, "unknown tables solver"),
    ],
)
def test_bad_grids_get_one_line_errors(data, message):
    with pytest.raises(JaxliftError) as err:
        grid_from_dict(data)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_bad_grid_files(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text("[axes\nbox_mass = [1")
    with pytest.raises(JaxliftError, match="is not valid TOML"):
        load_grid(path)
    with pytest.raises(JaxliftError, match="does not exist"):
        load_grid(tmp_path / "missing.toml")


@pytest.fixture
def tasks():
    return grid_from_dict(GRID).tasks()


def test_write_append_read(tmp_path, tasks):
    grid = grid_from_dict(GRID)
    path = tmp_path / "db.h5"
    first = [fake_result(tasks[i], seed=i) for i in (0, 1, 2)]
    write_lifts(path, first, grid=grid, grid_index=[0, 1, 2])
    more = [fake_result(tasks[i], seed=i) for i in (7, 5)]
    assert append_lifts(path, more, [7, 5]) == 5
    with pytest.raises(JaxliftError, match=r"grid points \[5\] are already stored"):
        append_lifts(path, [fake_result(tasks[5], seed=5)], [5])
    assert temporary_files(path) == []

    db = LiftDB(path)
    assert len(db) == 5 and db.grid_index.tolist() == [0, 1, 2, 7, 5]
    assert db.config == CONFIG and db.grid_fingerprint == grid.fingerprint
    assert db.task(3) == tasks[7] and db.task(4) == tasks[5]
    assert db.task_columns["box_mass"].tolist() == [t.box_mass for t in (tasks[i] for i in (0, 1, 2, 7, 5))]
    assert db.task_columns["box_goal"].shape == (5, 3)
    assert db.status.tolist() == ["iteration_limit", "converged", "converged", "converged", "iteration_limit"]
    stored, original = db.lift(3), more[0]
    assert stored.task == original.task and stored.status == original.status
    assert stored.iterations == original.iterations and stored.objective == original.objective
    for name in ("x", "time", "human_tau", "robot_q", "box_qdd", "human_wrench", "flange_error"):
        assert np.array_equal(getattr(stored, name), getattr(original, name)), name
    model = db.model(3)
    assert model["box"]["mass"].sum() == pytest.approx(tasks[7].box_mass)
    assert model["human"]["mass"].shape == (13,) and model["robot"]["base"].shape == (4, 4)
    with h5py.File(path) as f:  # what MATLAB / h5dump users see
        assert f.attrs["n_lifts"] == 5 and f.attrs["schema_version"] == 5
        assert f["splines/robot_control_points"].shape == (5, 10, CONFIG.n_ctrl)
        assert f["splines/knots"].shape == (5, CONFIG.n_ctrl + 4) and f.attrs["spline_degree"] == 3
        assert f["trajectories/human_tau"].shape == (5, CONFIG.n_time, 13)
        assert np.isnan(f["duals/penalty"][:]).all()  # made-up results carry no multipliers
        assert f["trajectories/human_tau"].is_virtual  # over the segment files, which compress
        # the 3 rows written, then the 2 appended (3 > 2: not rewritten together)
        first, second = f["trajectories/human_tau"].virtual_sources()
        assert first.file_name.startswith("db.h5.segments/")  # relative: the database moves
    for source, rows in ((first, [0, 1, 2]), (second, [7, 5])):
        with h5py.File(path.parent / source.file_name) as f:
            assert f["trajectories/human_tau"].compression == "gzip"
            assert f["grid_index"][:].tolist() == rows
    with h5py.File(path) as f:
        assert f["model/human/inertia"].shape == (5, 13, 3, 3)
    with pytest.raises(JaxliftError, match="there is no lift 9"):
        db.lift(9)


def test_multipliers_round_trip_and_a_schema_2_file_reads_but_takes_no_rows(tmp_path, tasks):
    from jaxlift.lift import WARM_BARRIER, warm_start
    from jaxlift.problem import LiftProblem

    problem = LiftProblem(CONFIG)
    m_G = problem.n_ineq + 2 * problem.n_variables
    rng = np.random.default_rng(3)
    with_duals = fake_result(tasks[0], seed=1)
    with_duals.eq_multipliers = rng.normal(size=problem.n_eq)
    with_duals.ineq_multipliers = rng.uniform(size=m_G)
    with_duals.penalty = 1e3
    path = tmp_path / "db.h5"
    write_lifts(path, [with_duals, fake_result(tasks[1], seed=2)], grid_index=[0, 1])
    db = LiftDB(path)
    first, second = db.lift(0), db.lift(1)
    assert np.array_equal(first.eq_multipliers, with_duals.eq_multipliers)
    assert np.array_equal(first.ineq_multipliers, with_duals.ineq_multipliers) and first.penalty == 1e3
    assert second.eq_multipliers is None and np.isnan(second.penalty)
    x0, duals = warm_start([first, second], barrier=1e-5, penalty_max=1e4)
    assert np.array_equal(x0[1], second.x) and duals.lam.shape == (2, problem.n_eq)
    assert duals.barrier.tolist() == [1e-5, 0.0] and duals.penalty.tolist() == [1e3, 0.0]  # second: cold
    _, capped = warm_start([first, second])  # the default cap (10) applies to the stored 1e3
    assert capped.penalty.tolist() == [10.0, 0.0] and capped.barrier.tolist() == [WARM_BARRIER, 0.0]
    assert np.array_equal(duals.z[0], with_duals.ineq_multipliers) and not duals.z[1].any()
    # a file of schema 2 (before duals/ and splines/): read, but a build must not append
    # schema-4 rows to it
    with h5py.File(path, "a") as f:
        del f["duals"], f["splines"]
        f.attrs["schema_version"] = 2
    old = LiftDB(path)
    assert len(old) == 2 and old.lift(0).eq_multipliers is None
    with pytest.raises(JaxliftError, match="schema version 2; this jaxlift appends to versions 4 and 5 only"):
        append_lifts(path, [fake_result(tasks[2], seed=3)], [2])
    assert len(LiftDB(path)) == 2


def test_splines_are_the_lifts_control_points_and_a_schema_3_file_still_reads(tmp_path):
    """splines/* holds LiftProblem.control_points and knots of each row; a file of schema 3 (no
    splines/) opens and LiftDB.splines computes them from x; a build adds no lift to it (refused
    before solving anything) but has nothing to refuse when it is complete."""
    from jaxlift.build import plan_build
    from jaxlift.problem import LiftProblem, make_params
    from jaxlift.solvers.alm import Settings

    grid = grid_from_dict({"problem": GRID["problem"], "axes": {"box_mass": [5.0, 10.0]}})
    results = [fake_result(task, seed=i) for i, task in enumerate(grid.tasks())]
    built = {"grid": grid, "solver_settings": Settings()._asdict()}  # as build-db writes them
    path = write_lifts(tmp_path / "db.h5", results, grid_index=[0, 1], **built)
    problem = LiftProblem(CONFIG)
    db = LiftDB(path)
    for row, result in enumerate(results):
        points = problem.control_points(result.x, make_params(result.task))
        splines = db.splines(row)
        for chain, expected in zip(("human", "robot", "box"), points, strict=True):
            assert np.array_equal(splines[f"{chain}_control_points"], expected)
        assert np.array_equal(splines["knots"], problem.knots(result.task.duration))
        assert splines["knots"][-1] == result.task.duration
    stored = [db.splines(row) for row in range(2)]
    with pytest.raises(JaxliftError, match="there is no lift 2"):
        db.splines(2)
    part = write_lifts(tmp_path / "part.h5", results[:1], grid_index=[0], **built)
    for file in (path, part):
        with h5py.File(file, "a") as f:
            del f["splines"], f["certificate"]
            f.attrs["schema_version"] = 3
            config = json.loads(f.attrs["problem_config"])  # as written before these two keys
            del config["speed_limits"], config["torque_margin"]
            f.attrs["problem_config"] = json.dumps(config)
    old = LiftDB(path)
    assert old.schema_version == 3 and len(old) == 2
    assert old.certificates is None and old.certificate(1) is None and old.lift(1).certificate is None
    assert not old.config.speed_limits and old.config.torque_margin == 0.0  # its lifts had neither
    assert np.array_equal(old.lift(1).x, results[1].x)
    for row in range(2):
        computed = old.splines(row)
        assert computed.keys() == stored[row].keys()
        assert all(np.array_equal(computed[key], stored[row][key]) for key in computed)
    assert plan_build(grid, path)[1].size == 0
    with pytest.raises(JaxliftError, match="schema version 3; this jaxlift appends to versions 4 and 5 only"):
        plan_build(grid, part)


def test_nearest_finds_itself_and_the_right_neighbour(tmp_path, tasks):
    path = tmp_path / "db.h5"
    results = [fake_result(t, seed=i + 1) for i, t in enumerate(tasks)]  # seed 5, 10, 15 fail
    write_lifts(path, results, grid=grid_from_dict(GRID), grid_index=range(len(tasks)))
    db = LiftDB(path)
    converged = np.flatnonzero(db.converged)
    for i in converged:
        index, distance = db.nearest(db.task(i))
        assert index.tolist() == [i] and distance[0] == pytest.approx(0.0, abs=1e-12)
    # 10.4 kg, goal 0.61 m, T 1.05 s: nearest is (10 kg, 0.6 m, 1.0 s) = grid point 6
    probe = tasks[6].replace(box_mass=10.4, box_goal=(0.425, -0.23, 0.61), duration=1.05)
    index, distance = db.nearest(probe, k=3)
    assert index[0] == 6 and 0 < distance[0] < distance[1] <= distance[2]
    # a failed lift is skipped unless asked for
    failed = int(np.flatnonzero(~db.converged)[0])
    assert db.nearest(db.task(failed), converged_only=False)[0][0] == failed
    assert db.nearest(db.task(failed))[0][0] != failed
    # standardised distance: one standard deviation of box mass away counts 1
    std = db.task_columns["box_mass"].std()
    probe = db.task(int(converged[0]))
    _, distance = db.nearest(probe.replace(box_mass=probe.box_mass + 0.25 * std))
    assert distance[0] == pytest.approx(0.25)
    # a parameter all rows share counts in its own units
    _, distance = db.nearest(probe.replace(human_mass=probe.human_mass + 2.0))
    assert distance[0] == pytest.approx(2.0)
    # many tasks at once
    indices, distances = db.nearest([db.task(i) for i in converged[:4]], k=2)
    assert indices.shape == distances.shape == (4, 2) and indices[:, 0].tolist() == converged[:4].tolist()


def test_nearest_in_a_one_lift_database(tmp_path, tasks):
    """Every parameter is shared: the distance is in the parameters' own units (no KD-tree
    column varies; this used to raise IndexError)."""
    path = write_lifts(tmp_path / "one.h5", [fake_result(tasks[1], seed=2)])
    db = LiftDB(path)
    index, distance = db.nearest(tasks[1].replace(box_mass=tasks[1].box_mass + 2.0))
    assert index.tolist() == [0] and distance[0] == pytest.approx(2.0)
    assert db.nearest([tasks[1]], k=1)[1].tolist() == [[0.0]]


@pytest.mark.parametrize("content", [b"", b"not an hdf5 file at all", None])
def test_bad_databases_get_one_line_errors(tmp_path, content, capsys):
    path = tmp_path / "bad.h5"
    if content is None:
        with h5py.File(path, "w") as f:
            f["x"] = np.zeros(3)
    else:
        path.write_bytes(content)
    with pytest.raises(JaxliftError) as err:
        LiftDB(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("jaxlift: error:")


def test_truncated_database_is_refused(tmp_path, tasks):
    path = tmp_path / "db.h5"
    write_lifts(path, [fake_result(t, seed=i) for i, t in enumerate(tasks[:4])], grid_index=range(4))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(JaxliftError, match="is not a readable jaxlift database"):
        LiftDB(path)


WRITER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    from fake_lifts import fake_result
    from jaxlift.database import append_lifts, write_lifts
    from jaxlift.grid import grid_from_dict
    grid = grid_from_dict({grid!r})
    tasks = grid.tasks()
    write_lifts({path!r}, [fake_result(tasks[0], seed=0)], grid=grid, grid_index=[0])
    print("ready", flush=True)
    for i in range(1, len(tasks)):
        append_lifts({path!r}, [fake_result(tasks[i], seed=i)], [i])
    """
)


@pytest.mark.slow
def test_a_writer_killed_at_any_moment_leaves_a_complete_file(tmp_path, tasks):
    """SIGKILL a process appending lifts one at a time, at several moments: the file always
    opens, and every lift it holds is complete and exactly what was written."""
    rng = np.random.default_rng(0)
    tests = os.path.dirname(os.path.dirname(__file__))
    for attempt in range(3):
        path = tmp_path / f"db{attempt}.h5"
        script = WRITER.format(tests=tests, grid=GRID, path=str(path))
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + rng.uniform(0.05, 1.0)
        seen = 0
        while time.monotonic() < deadline:  # a reader while the writer writes
            reading = LiftDB(path)
            assert len(reading) >= seen and reading.grid_index.tolist() == list(range(len(reading)))
            seen = len(reading)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        db = LiftDB(path)
        n = len(db)
        assert 1 <= n <= len(tasks)
        assert db.grid_index.tolist() == list(range(n))  # complete rows, in order, no duplicate
        with h5py.File(path) as f:
            for key in ("x", "trajectories/robot_tau", "model/human/mass", "task/box_goal", "status"):
                assert f[key].shape[0] == n, key
        for i in range(n):
            expected = fake_result(tasks[i], seed=i)
            stored = db.lift(i)
            assert np.array_equal(stored.robot_tau, expected.robot_tau) and stored.task == tasks[i]


def test_axis_order_is_part_of_the_grid():
    swapped = {**GRID, "axes": dict(reversed(list(GRID["axes"].items())))}
    assert grid_from_dict(swapped).tasks()[1].box_mass == 10.0  # now box_mass varies fastest
    assert grid_from_dict(swapped).fingerprint != grid_from_dict(GRID).fingerprint
