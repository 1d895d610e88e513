"""`jaxlift build-db` end to end on a tiny grid: a build killed by SIGKILL part-way resumes to the
full set with no duplicate and no recomputation; the database answers queries; `info`; grids and
databases that do not fit are refused.  The build is the session fixture `built` (conftest.py)."""

import json

import numpy as np
import pytest
from tiny_build import TINY, run

from jaxlift.database import LiftDB, temporary_files
from jaxlift.grid import load_grid

pytestmark = pytest.mark.slow  # solves lifts or compiles the solver: not in the quick run


def test_killed_build_resumes_to_the_full_set(built):
    grid, out, before, (code, stdout, stderr) = built
    assert code == 0, stderr
    assert "1 were stored already, 3 solved" in stdout
    # the resumed build started the other three from the stored seed (grid point 0)
    assert "3 lift(s) from a solved neighbour" in stdout
    db = LiftDB(out)
    assert len(db) == 4 and sorted(db.grid_index.tolist()) == [0, 1, 2, 3]
    assert db.converged.all()
    assert db.grid_index[0] == 0 and db.statistics["iterations"][1:].max() < db.statistics["iterations"][0]
    tasks = load_grid(grid).tasks()
    for row, i in enumerate(db.grid_index):
        assert db.task(row) == tasks[i]
    # the lift stored before the kill was kept, not solved again
    for name in ("solve_time_s", "objective", "iterations"):
        assert np.array_equal(db.statistics[name][:1], before.statistics[name])
    assert temporary_files(out) == [] and not out.with_name(out.name + ".lock").exists()
    # every stored lift is a real solution
    for row in range(len(db)):
        lift = db.lift(row)
        assert lift.max_violation <= 1e-6 and np.abs(lift.box_residual).max() <= 1e-6
    # run once more: nothing to do
    code, stdout, _ = run("build-db", "--grid", str(grid), "--out", str(out), "--quiet")
    assert code == 0 and "4 were stored already, 0 solved" in stdout and len(LiftDB(out)) == 4


def test_query_and_info(built):
    grid, out, _, _ = built
    db = LiftDB(out)
    task = db.task(3)
    code, stdout, stderr = run(
        "query",
        str(out),
        "--mass",
        str(task.box_mass),
        "--goal",
        ",".join(map(str, task.box_goal)),
        "-k",
        "2",
        "--json",
        "--predict",
    )
    assert code == 0, stderr
    answer = json.loads(stdout)
    assert answer["nearest"][0]["lift"] == 3 and answer["nearest"][0]["distance"] == pytest.approx(0.0)
    assert answer["nearest"][1]["distance"] > 0 and answer["nearest"][0]["status"] == "converged"
    # at a stored task the prediction is that lift (its weight dominates the fit): its objective,
    # and its x feasible for the task; all 4 lifts are its neighbours (2 parameters vary: 5 asked)
    predicted = answer["prediction"]
    assert predicted["neighbours"][0] == 3 and sorted(predicted["neighbours"]) == [0, 1, 2, 3]
    assert predicted["inside"] and predicted["max_violation"] < 1e-5
    assert predicted["objective_at_x"] == pytest.approx(db.statistics["objective"][3], rel=1e-5)
    code, stdout, _ = run("info", str(out), "--json")
    info = json.loads(stdout)
    assert code == 0 and info["n_lifts"] == 4 and info["grid_size"] == 4 and info["converged_fraction"] == 1.0
    assert info["problem_config"]["n_time"] == 13 and info["grid"]["axes"]["box_mass"] == [6.0, 12.0]
    assert info["certificate_worst"]["hand_drift_m"] <= 2e-3 and info["certificate_worst"]["samples"] == 241
    code, stdout, _ = run("info", str(out))
    assert code == 0 and "4 lifts" in stdout and "converged: 4/4" in stdout
    assert "worst of the solved lifts between time points (241 instants)" in stdout


def test_a_different_grid_is_refused_and_the_file_kept(built, tmp_path):
    _, out, _, _ = built
    other = tmp_path / "other.toml"
    other.write_text(TINY.replace("[6.0, 12.0]", "[6.0, 13.0]"))
    content = out.read_bytes()
    code, _, stderr = run("build-db", "--grid", str(other), "--out", str(out), "--quiet")
    assert code == 2 and stderr.count("\n") == 1 and "from a different grid" in stderr
    assert out.read_bytes() == content
    bad = tmp_path / "bad.toml"
    bad.write_text("[axes]\nbox_mass = [5.0, -2.0]\n")
    code, _, stderr = run("build-db", "--grid", str(bad), "--out", str(tmp_path / "new.h5"))
    assert code == 2 and "box_mass must be positive" in stderr and not (tmp_path / "new.h5").exists()


def test_figures_of_a_stored_lift(built, tmp_path):
    from jaxlift.figures import forces_figure, joint_figures, lift_figures, snapshots_figure

    _, out, _, _ = built
    lift = LiftDB(out).lift(1)
    assert len(snapshots_figure(lift).axes) == 4
    angles, torques = joint_figures(lift, "human")
    assert len(angles.axes) == len(torques.axes) == 3
    assert [a.get_title() for a in angles.axes] == ["shoulder flexion", "shoulder abduction", "elbow flexion"]
    assert all(a.get_ylabel() == "torque (N·m)" and a.get_xlabel() == "time (s)" for a in torques.axes)
    assert len(joint_figures(lift, "human", "all")[0].axes) == 10
    angles, torques = joint_figures(lift, "robot")
    assert len(angles.axes) == len(torques.axes) == 7
    # torque limits are drawn: right_j1's ±80 N·m dashed lines
    limits = {line.get_ydata()[0] for line in torques.axes[1].lines if line.get_linestyle() == "--"}
    assert limits == {-80.0, 80.0}
    forces = forces_figure(lift)
    assert len(forces.axes) == 3 and any(
        "box weight" in t.get_text() for t in forces.axes[2].get_legend().texts
    )
    code, stdout, stderr = run("plot", str(out), "--lift", "1", "--out", str(tmp_path / "figs"))
    assert code == 0, stderr
    names = {p.name for p in (tmp_path / "figs").iterdir()}
    for stem in (
        "fig3_snapshots",
        "fig4_human_angles",
        "fig5_human_torques",
        "fig6_robot_angles",
        "fig7_robot_torques",
        "fig8_grasp_forces",
    ):
        for suffix in (".png", ".pdf"):
            assert stem + suffix in names and (tmp_path / "figs" / (stem + suffix)).stat().st_size > 5000
    gif = tmp_path / "figs" / "lift.gif"
    assert gif.read_bytes()[:6] == b"GIF89a" and gif.stat().st_size > 20000
    files = lift_figures(lift, tmp_path / "more", human_joints=["wrist_flexion"], gif=False)
    assert len(files) == 12
    code, _, stderr = run("plot", str(out), "--human-joints", "knee", "--out", str(tmp_path / "x"))
    assert code == 2 and "unknown human joints ['knee']" in stderr


def test_exported_robot_trajectory_matches_the_lift(built, tmp_path):
    from jaxlift.export import limit_violations
    from jaxlift.problem import LiftProblem, make_params

    _, out, _, _ = built
    db = LiftDB(out)
    lift = db.lift(2)
    csv = tmp_path / "robot.csv"
    code, _, stderr = run(
        "export",
        str(out),
        "--lift",
        "2",
        "--robot-csv",
        str(csv),
        "--human-csv",
        str(tmp_path / "human.csv"),
        "--rate",
        "100",
    )
    assert code == 0, stderr
    header = csv.read_text().splitlines()[0].split(",")
    assert header[0] == "time_s" and header[1] == "right_j0_position_rad"
    assert header[8] == "right_j0_velocity_rad_per_s" and header[-1] == "right_j6_acceleration_rad_per_s2"
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    t, q, qd, qdd = data[:, 0], data[:, 1:8], data[:, 8:15], data[:, 15:22]
    assert t[0] == 0 and t[-1] == pytest.approx(lift.task.duration) and np.allclose(np.diff(t), 0.01)
    # the samples at the NLP's time points are the stored ones (rows 0, 30, 60, ... at 100 Hz)
    rows = np.round(lift.time * 100).astype(int)
    assert np.allclose(q[rows], lift.robot_q[:, 3:], atol=1e-8)
    assert np.allclose(qd[rows], lift.robot_qd[:, 3:], atol=1e-8)
    # velocities are the derivative of the positions, accelerations of the velocities: between
    # the B-spline's knots q̇ is quadratic, so there its central difference is q̈ to rounding
    scale = np.abs(qd).max()
    assert np.abs(np.gradient(q, t, axis=0)[1:-1] - qd[1:-1]).max() <= 1e-2 * scale
    knots = LiftProblem(lift.config).knots(lift.task.duration)
    inside = np.abs(t[:, None] - knots[None, :]).min(axis=1) > 1e-9
    inside[[0, -1]] = False
    difference = np.gradient(qd, t, axis=0) - qdd
    assert np.abs(difference[inside]).max() <= 1e-6 * np.abs(qdd).max()
    # limits: the export warns exactly when the URDF's joint or speed limits are broken
    robot = make_params(lift.task).robot
    speeding = (np.abs(qd) > np.asarray(robot.qd_max)[3:]).any()
    outside = ((q < np.asarray(robot.q_lower)[3:]) | (q > np.asarray(robot.q_upper)[3:])).any()
    assert bool(limit_violations(robot, slice(3, 10), q, qd)) == bool(speeding or outside)
    assert ("breaks a limit" in stderr) == bool(speeding or outside)
    human = np.loadtxt(tmp_path / "human.csv", delimiter=",", skiprows=1)
    assert human.shape == (len(t), 1 + 3 * 13)
    code, _, stderr = run("export", str(out), "--rate", "0", "--robot-csv", str(tmp_path / "r.csv"))
    assert code == 2 and "positive number of Hz" in stderr and not (tmp_path / "r.csv").exists()


def test_exported_box_pose_and_wrenches_match_the_lift(built, tmp_path):
    """`export --box-csv`: the box's pose and both grasp wrenches on the robot file's time
    column; at the NLP's time points the stored box_q and wrenches; halfway between two of them
    the human's is the mean of its neighbours (linear in between), and at every sample the two
    grasp forces carry the box: F_h + F_r = m (a − g) with a the exported acceleration."""
    _, out, _, _ = built
    lift = LiftDB(out).lift(1)
    box, robot = tmp_path / "out" / "box.csv", tmp_path / "robot.csv"
    code, stdout, stderr = run(
        "export", str(out), "--lift", "1", "--box-csv", str(box), "--robot-csv", str(robot)
    )
    assert code == 0, stderr
    assert f"wrote {box}" in stdout
    header = box.read_text().splitlines()[0].split(",")
    pose = ["box_x_m", "box_y_m", "box_z_m", "box_roll_rad", "box_pitch_rad", "box_yaw_rad"]
    assert header[:7] == ["time_s", *pose]
    assert header[7] == "box_x_velocity_m_per_s" and header[12] == "box_yaw_velocity_rad_per_s"
    assert header[13] == "box_x_acceleration_m_per_s2" and header[18] == "box_yaw_acceleration_rad_per_s2"
    wrench = ["fx_N", "fy_N", "fz_N", "nx_Nm", "ny_Nm", "nz_Nm"]
    assert header[19:] == [f"human_{c}" for c in wrench] + [f"robot_{c}" for c in wrench]
    data = np.loadtxt(box, delimiter=",", skiprows=1)
    t, q, qd = data[:, 0], data[:, 1:7], data[:, 7:13]
    human, robot_wrench = data[:, 19:25], data[:, 25:31]
    assert np.array_equal(t, np.loadtxt(robot, delimiter=",", skiprows=1)[:, 0])
    # at the NLP's time points: the stored pose, rates and wrenches
    rows = np.round(lift.time * 100).astype(int)
    assert np.allclose(t[rows], lift.time, rtol=0, atol=1e-12)
    assert np.abs(q[rows] - lift.box_q).max() <= 1e-9
    assert np.abs(qd[rows] - lift.box_qd).max() <= 1e-8
    for exported, stored in ((human, lift.human_wrench), (robot_wrench, lift.robot_wrench)):
        assert np.abs(exported[rows] - stored).max() <= 1e-9 * np.abs(stored).max()
    for exported, stored in ((human, lift.human_wrench),):
        # halfway between two time points: the mean of its neighbours
        for j in range(len(rows) - 1):
            (mid,) = np.flatnonzero(np.isclose(t, (lift.time[j] + lift.time[j + 1]) / 2, rtol=0, atol=1e-9))
            expected = (stored[j] + stored[j + 1]) / 2
            assert np.abs(exported[mid] - expected).max() <= 1e-9 * np.abs(stored).max()
    acceleration = data[:, 13:16]
    weight = lift.task.box_mass * 9.81
    carried = lift.task.box_mass * (acceleration - np.array([0.0, 0.0, -9.81]))
    assert np.abs(human[:, :3] + robot_wrench[:, :3] - carried).max() <= 1e-7 * weight
    assert np.abs(np.gradient(q, t, axis=0)[1:-1] - qd[1:-1]).max() <= 1e-2 * np.abs(qd).max()
    # --box-csv alone is something to export; a bad rate writes nothing
    code, _, stderr = run("export", str(out))
    assert code == 2 and "--box-csv FILE" in stderr
    code, _, stderr = run("export", str(out), "--rate", "-1", "--box-csv", str(tmp_path / "b.csv"))
    assert code == 2 and "positive number of Hz" in stderr and not (tmp_path / "b.csv").exists()


def test_stored_splines_reproduce_the_stored_trajectories(built):
    """splines/*: SciPy's BSpline of each chain's stored control points at the stored knots gives
    the stored q, q̇, q̈ of every lift at its time points (written in two appends and a resume)."""
    import h5py
    from scipy.interpolate import BSpline

    _, out, _, _ = built
    with h5py.File(out) as f:
        assert f.attrs["schema_version"] == 5 and f.attrs["spline_degree"] == 3
        n, degree = int(f.attrs["n_lifts"]), int(f.attrs["spline_degree"])
        knots, time = f["splines/knots"][:], f["trajectories/time"][:]
        n_ctrl = LiftDB(out).config.n_ctrl
        assert knots.shape == (n, n_ctrl + 4) and np.allclose(knots[:, -1], time[:, -1])
        for chain, n_dof in (("human", 13), ("robot", 10), ("box", 6)):
            points = f[f"splines/{chain}_control_points"][:]
            assert points.shape == (n, n_dof, n_ctrl)
            for i in range(n):
                spline = BSpline(knots[i], points[i].T, degree)
                for k, suffix in enumerate(("q", "qd", "qdd")):
                    stored = f[f"trajectories/{chain}_{suffix}"][i]
                    evaluated = spline.derivative(k)(time[i]) if k else spline(time[i])
                    scale = max(1.0, np.abs(stored).max())
                    assert np.abs(evaluated - stored).max() <= 1e-9 * scale, (chain, suffix, i)
    db = LiftDB(out)
    stored = db.splines(2)
    with h5py.File(out) as f:
        assert np.array_equal(stored["robot_control_points"], f["splines/robot_control_points"][2])


def test_paper_claims_are_decided_by_their_criteria(built):
    from jaxlift.report import _opposite_and_alike, paper_claims

    share, _ = _opposite_and_alike(np.array([-40.0, -30, 20]), np.array([38.0, 35, -25]))
    assert share == 1.0
    share, _ = _opposite_and_alike(np.array([-40.0, -30, 20]), np.array([-38.0, 10, -25]))
    assert share == pytest.approx(1 / 3)
    _, out, _, _ = built
    lift = LiftDB(out).lift(0)
    claims = paper_claims(lift)
    assert len(claims) == 8
    weight = next(c for c in claims if "weight" in c.claim)
    assert weight.holds  # the box is at rest at both ends: physics, not a choice
    robot = next(c for c in claims if "right_j1" in c.claim)
    peaks = np.abs(lift.robot_tau[:, 3:]).max(axis=0)
    assert robot.holds == (set(np.argsort(-peaks)[:2]) == {1, 3})


def test_solve_warm_started_from_the_database(built):
    """`jaxlift solve --warm-start DB`: the nearest stored lift and the prediction from the stored
    lifts start a nearby task (both, the better kept), in the database's configuration; it
    converges, in fewer iterations (both starts' together) than the cold solve of the same task
    and problem, in a local optimum near the cold solve's (here 0.13 % above it — measured: the
    warm start follows the stored lifts' optimum, not the one the cold solve happens to find)."""
    from jaxlift.lift import solve_task

    _, out, _, _ = built
    db = LiftDB(out)
    stored = db.task(0)
    task = stored.replace(
        box_mass=stored.box_mass + 0.5, box_goal=(*stored.box_goal[:2], stored.box_goal[2] + 0.01)
    )
    code, stdout, stderr = run(
        "solve",
        "--warm-start",
        str(out),
        "--mass",
        str(task.box_mass),
        "--goal",
        ",".join(map(str, task.box_goal)),
        "--json",
    )
    assert code == 0, stderr
    summary = json.loads(stdout)
    assert summary["warm_start"]["lift"] == 0 and summary["warm_start"]["distance"] > 0
    assert summary["warm_start"]["kept"] in ("prediction", "nearest")
    assert summary["status"] == "converged" and summary["max_violation"] <= 1e-6
    assert summary["n_variables"] == len(db.lift(0).x)  # the database's configuration
    cold = solve_task(task, db.config)
    assert cold.converged
    assert summary["iterations"] < cold.iterations
    assert summary["objective"] <= cold.objective * 1.01


def test_a_warm_start_from_several_neighbours_keeps_the_best_of_them(built):
    """``solve_from_database(..., nearest=3)``: a task started from each of its three nearest
    stored lifts in one batch, the best kept — the same lift as solving from each apart and
    taking the best (converged first, then the lowest objective), its iterations all three's, its
    ``start`` the winner's name.  (Under the default ``human_robot`` objective the start from the
    third, the 6 kg lift to the other goal height, stops at the iteration limit — in the Newton
    phase at μ = 1e-8, violation 4e-4 — within 2e-5 of the others' objectives: measured.)"""
    from jaxlift.errors import JaxliftError
    from jaxlift.lift import rank, solve_tasks, starting_points
    from jaxlift.prediction import solve_from_database

    _, out, _, _ = built
    db = LiftDB(out)
    task = db.task(0).replace(box_mass=db.task(0).box_mass + 0.7)
    kept = solve_from_database(db, task, starts=("nearest",), nearest=3)
    rows = db.nearest(task, k=3)[0]
    assert len(set(rows.tolist())) == 3
    x0, duals = starting_points([task] * 3, db.config, [db.lift(int(r)) for r in rows])
    apart = solve_tasks([task] * 3, db.config, x0=x0, duals=duals)
    assert sum(r.solver_converged for r in apart) >= 2
    best = max(range(3), key=lambda i: (rank(apart[i]), -apart[i].objective))
    assert kept.objective == pytest.approx(apart[best].objective, rel=1e-12)
    assert kept.start == ("nearest", "nearest 2", "nearest 3")[best]
    assert kept.iterations == sum(r.iterations for r in apart)
    with pytest.raises(JaxliftError, match="nearest must be a positive integer, got 0"):
        solve_from_database(db, task, nearest=0)


def test_a_chunk_of_the_wrong_size_is_a_jaxlift_error():
    from jaxlift.build import solve_chunk
    from jaxlift.errors import JaxliftError
    from jaxlift.problem import ProblemConfig
    from jaxlift.task import paper_task

    for tasks in ([], [paper_task()] * 3):
        with pytest.raises(JaxliftError, match=f"a chunk holds 1 to 2 tasks, got {len(tasks)}"):
            solve_chunk(tasks, ProblemConfig(n_ctrl=6, n_time=5), batch=2)
