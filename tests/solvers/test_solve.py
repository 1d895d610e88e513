"""Solving lifts end to end on a small configuration: the batched solver, IPOPT, the physics of
the solutions, the one-row HDF5 file and the `jaxlift solve` command line."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import CACHE

from jaxlift import certify
from jaxlift.lift import compile_tasks, solve_tasks
from jaxlift.objectives import objective
from jaxlift.problem import ProblemConfig
from jaxlift.task import paper_variants

pytestmark = pytest.mark.slow  # solves lifts or compiles the solver: not in the quick run

SMALL = objective("paper").applied_to(ProblemConfig(n_ctrl=6, n_time=5))
"""The small configuration under the paper's objective, where these tests' figures were measured
(its default multi-start :data:`~jaxlift.lift.MULTI_START`; under the default ``human_robot`` the
posture starts of :data:`~jaxlift.lift.ROBOT_MULTI_START`: the posture test below)."""


@pytest.fixture(scope="module")
def solved():
    tasks = paper_variants()
    return tasks, solve_tasks(tasks, SMALL)


def test_batched_solver_converges_and_the_physics_holds(solved):
    tasks, results = solved
    for task, r in zip(tasks, results, strict=True):
        assert r.solver_converged, r.status
        # so coarse a configuration (6 / 5) is not certified where the grasp drifts between points
        assert (r.status == "uncertified") == bool(certify.failures(r.certificate))
        assert r.max_violation <= 1e-6
        assert np.abs(r.box_residual).max() <= 1e-6  # box Newton-Euler
        assert np.abs(r.hand_error).max() <= 1e-6 and np.abs(r.flange_error).max() <= 1e-6
        vertical = r.human_wrench[:, 2] + r.robot_wrench[:, 2]
        weight = task.box_mass * 9.81
        assert vertical[[0, -1]] == pytest.approx([weight, weight], rel=1e-3)  # static start and end


def test_ipopt_on_the_same_nlp_agrees_with_the_batched_solver(solved):
    """On the paper's task and 7 varied ones the batched solver's objective is at most 1 % above
    IPOPT's (from the same start on the same NLP; it may stop at a lower local solution: with the
    speed limits it does on 3 of the 8, by up to 1.5 %)."""
    pytest.importorskip("cyipopt")
    tasks, results = solved
    reference = solve_tasks(tasks, SMALL, solver="ipopt")
    assert all(r.solver_converged for r in reference)
    ratio = np.array([r.objective for r in results]) / [r.objective for r in reference]
    assert ratio.max() <= 1.01, ratio


def test_ipopt_sparse_pattern_holds_every_nonzero_and_changes_nothing():
    """IPOPT's sparsity pattern (found at the start and two random points near it) holds every
    nonzero of the Jacobian and of the Hessian at other, farther random points (outside it only
    rounding: entries that are zero by structure but sums of cancelling terms); with it IPOPT
    takes the same steps as with every entry given (the same iterations and objective)."""
    pytest.importorskip("cyipopt")
    from jaxlift.lift import _inputs, _nlp
    from jaxlift.solvers.ipopt import _compiled, _sparsity, solve_ipopt, status_label

    problem, _, (params,), _, (x0,), (bounds,) = _inputs(paper_variants()[:1], SMALL)
    nlp = _nlp(SMALL, problem)
    fns, _ = _compiled(nlp, True, problem.n_variables, problem.n_eq)
    m = problem.n_eq + problem.n_ineq
    jac_rows, jac_cols, hess_index = _sparsity(fns, params, x0, m, True)
    hess_rows, hess_cols = fns["hess_rows"][hess_index], fns["hess_cols"][hess_index]
    assert jac_rows.size < 0.5 * m * x0.size  # the lifting NLP's Jacobian is mostly zeros
    rng = np.random.default_rng(1)
    for _ in range(2):  # outside the pattern: nothing but rounding (structural zeros summed)
        x = x0 + 0.3 * (1.0 + np.abs(x0)) * rng.standard_normal(x0.size)
        J = np.asarray(fns["jac"](x, params))
        outside = J.copy()
        outside[jac_rows, jac_cols] = 0.0
        assert np.abs(outside).max() <= 1e-12 * np.abs(J).max()
        H = np.zeros((x0.size, x0.size))
        H[fns["hess_rows"], fns["hess_cols"]] = fns["hess"](x, rng.standard_normal(m), 1.0, params)
        outside = H.copy()
        outside[hess_rows, hess_cols] = 0.0
        assert np.abs(outside).max() <= 1e-12 * np.abs(H).max()
    dense = solve_ipopt(nlp, params, x0, *bounds, structure="dense")
    sparse = solve_ipopt(nlp, params, x0, *bounds)
    assert status_label(dense) == status_label(sparse) == "converged"
    assert sparse.iterations == dense.iterations
    assert sparse.objective == pytest.approx(dense.objective, rel=1e-9)


def test_compile_tasks_compiles_what_solve_tasks_runs(solved):
    """compile_tasks (a benchmark's warm-up) and solve_tasks share one compiled program: after
    the fixture's solve nothing is left to compile for its tasks, and a solve after compile_tasks
    reports no compile time."""
    tasks, results = solved
    assert compile_tasks(tasks, SMALL) == 0.0
    assert compile_tasks(tasks[:3], SMALL) == 0.0  # the program does not depend on the batch size
    again = solve_tasks(tasks[:1] * len(tasks), SMALL)
    assert again[0].compile_time_s == 0.0 and again[0].iterations == results[0].iterations


def test_per_instance_functions_compile_once_for_any_batch_size():
    """lift's initial guesses and evaluations of a batch: one program of one instance, applied to
    each in turn — a batch of another size traces (and compiles) nothing new."""
    from jaxlift.lift import _per_instance

    traced = []

    def scaled(x, p):
        traced.append(np.shape(x))
        return {"y": x * p["a"], "total": x.sum() * p["a"]}

    batched = _per_instance(scaled)
    x, a = np.arange(10.0).reshape(5, 2), np.arange(5.0) + 1.0
    three, five = batched(x[:3], {"a": a[:3]}), batched(x, {"a": a})
    assert traced == [(2,)]  # traced once, for one instance
    assert np.array_equal(five["y"], x * a[:, None]) and np.array_equal(five["total"], x.sum(1) * a)
    assert np.array_equal(three["y"], five["y"][:3])


def test_a_lift_knows_whether_it_started_warm():
    """What a continuation build counts as warm (``BuildReport.n_warm``): a warm start, failed
    over to the guess or not — not the multi-start's perturbed cold starts."""
    from types import SimpleNamespace

    from jaxlift.lift import LiftResult

    def warm(start):
        return LiftResult.warm_started.fget(SimpleNamespace(start=start))

    assert warm("warm") and warm("guess after warm") and warm("perturbed guess 1 after warm")
    assert not any(warm(s) for s in ("guess", "given", "perturbed guess 1", "perturbed given 2"))


def test_restarts_keep_the_better_result(solved):
    tasks, results = solved
    again = solve_tasks(tasks, SMALL, restarts=1)  # its first round is the fixture's solve
    for before, after in zip(results, again, strict=True):
        assert after.solver_converged and after.max_violation <= 1e-6
        assert after.objective <= before.objective  # a restart keeps the better result
        assert after.iterations > before.iterations  # and counts its iterations
    assert any(a.objective < b.objective for a, b in zip(again, results, strict=True))


# the solved fixture's 8 tasks on 2 devices, in a fresh interpreter (the device count must be set
# before JAX starts), then on one device in two batches of 4: one program of one instance, compiled
# once per device (the persistent cache holds device 0's).  Before the fix in
# jaxlift/solvers/alm.py the sharded solve hung (its module docstring)
SHARDED_SCRIPT = textwrap.dedent(
    """
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    from pathlib import Path
    from jaxlift.runtime import enable_compilation_cache, xla_cpu_flags, start_cpu_backend

    xla_cpu_flags()  # as the tests' own process (conftest)
    import jax
    import numpy as np
    from jaxlift.lift import compile_tasks, solve_tasks
    from jaxlift.problem import ProblemConfig
    from jaxlift.solvers import batch
    from jaxlift.task import paper_variants

    enable_compilation_cache(Path(sys.argv[1]), min_compile_time_s=0.2)  # as conftest
    assert start_cpu_backend()  # as conftest
    assert len(jax.devices()) == 2
    tasks = paper_variants()
    config = ProblemConfig(n_ctrl=6, n_time=5, normalize_torques=False, robot_weight=0.0)  # SMALL
    compile_tasks(tasks[:1], config, devices=jax.devices())  # compiled for one task: one device
    assert len({device for *_, device in batch._EXECUTABLES}) == 1
    two = solve_tasks(tasks, config, devices=jax.devices())  # the same run, now on both
    used = {device for *_, device in batch._EXECUTABLES}
    assert used == set(jax.devices()), used
    assert two[0].compile_time_s > 0  # the second device's compile, counted where it happened
    assert compile_tasks(tasks, config, devices=jax.devices()) == 0
    one = [r for half in (tasks[:4], tasks[4:]) for r in solve_tasks(half, config, devices=jax.devices()[:1])]
    for name, results in (("two", two), ("one", one)):
        np.save(f"{sys.argv[2]}_{name}.npy", np.stack([r.x for r in results]))
        print(name, "iterations", [r.iterations for r in results], "compile s", results[0].compile_time_s)
    """
)


def test_sharded_solve_on_two_devices_equals_the_one_device_solve(tmp_path, solved):
    _, results = solved
    here = Path(__file__).resolve().parents[1]
    path = [str(here.parent), str(here), os.environ.get("PYTHONPATH")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, path)))
    env.pop("XLA_FLAGS", None)
    out = tmp_path / "x"
    try:
        run = subprocess.run(
            [sys.executable, "-c", SHARDED_SCRIPT, str(CACHE), str(out)],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("the sharded solve on 2 devices hung (no result in 600 s)")
    assert run.returncode == 0, run.stderr[-3000:]
    # each instance is solved alone on either device count: the same floating-point operations (with
    # pools of as many threads: XLA's has at least one per device, and its size moves last bits)
    two, one = np.load(f"{out}_two.npy"), np.load(f"{out}_one.npy")
    assert np.array_equal(two, one), run.stdout
    # and the same as this process's, whose pools have as many threads (conftest)
    assert np.array_equal(two, np.stack([r.x for r in results])), run.stdout


def test_one_row_database(tmp_path, solved):
    from jaxlift.database import LiftDB, write_lifts

    tasks, results = solved
    path = write_lifts(tmp_path / "lifts.h5", results[:3])
    db = LiftDB(path)
    assert len(db) == 3 and db.config == SMALL and db.task(2) == tasks[2]
    assert np.array_equal(db.lift(1).human_tau, results[1].human_tau)
    stored = db.lift(1)  # the solver's final duals, for warm starts
    assert np.array_equal(stored.eq_multipliers, results[1].eq_multipliers)
    assert np.array_equal(stored.ineq_multipliers, results[1].ineq_multipliers)
    assert stored.penalty == results[1].penalty >= 10.0
    assert (stored.ineq_multipliers > 0).all()
    with h5py.File(path) as f:
        assert f.attrs["n_lifts"] == 3 and f.attrs["schema_version"] == 5
        assert f["task/box_mass"][:] == pytest.approx([10.0, 5.0, 15.0])
        assert [s.decode() for s in f["status"][:]] == [r.status for r in results[:3]]
        drift = [r.certificate.hand_drift_m for r in results[:3]]
        assert f["certificate/hand_drift_m"][:] == pytest.approx(drift)
        assert f["trajectories/human_tau"].shape == (3, SMALL.n_time, 13)
        assert np.allclose(f["x"][1], results[1].x)


def test_cli_rejects_bad_input_with_one_line():
    run = subprocess.run(
        [sys.executable, "-m", "jaxlift.cli", "solve", "--mass", "-3"], capture_output=True, text=True
    )
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "box_mass must be positive" in run.stderr
    run = subprocess.run(
        [sys.executable, "-m", "jaxlift.cli", "solve", "--paper", "--mass", "5"],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and "--paper" in run.stderr


def test_the_default_multi_start_keeps_the_best_of_its_four_starts(solved):
    """The default (:data:`MULTI_START`): each task solved under the monotone rule and under
    IPOPT's quality-function rule, from the initial guess and from its perturbed copy, all four in
    the quality rule's program (the monotone starts not adaptive); the lift kept is the best of
    the four solved apart (certified over uncertified over failed, then the lower objective), its
    iterations all four's, its ``start`` the winner's."""
    from jaxlift.lift import MULTI_START, SINGLE_START, _inputs, perturbed_guess, rank, solve_in_own_program
    from jaxlift.solvers.alm import Settings, cold_duals

    tasks, best_of = solved
    tasks, best_of = tasks[:3], best_of[:3]
    assert MULTI_START.barrier_rules == ("quality",) and MULTI_START.perturbations == 1
    quality = Settings(barrier_rule="quality")
    problem, _, _, _, x0, bounds = _inputs(tasks, SMALL)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    not_adaptive = cold_duals(problem.n_eq, problem.n_ineq + 2 * problem.n_variables, (3,), adaptive=False)
    starts = {}
    for k, x in enumerate((x0, perturbed_guess(x0, lo, hi, 1))):
        for rule, duals in (("monotone", not_adaptive), ("quality", None)):
            one = solve_tasks(tasks, SMALL, settings=quality, x0=x, duals=duals, multi_start=SINGLE_START)
            starts[rule, k] = one
    for i, b in enumerate(best_of):
        each = [starts[key][i] for key in starts]
        best = max(rank(r) for r in each)
        assert best > 0 and rank(b) == best
        assert b.objective == min(r.objective for r in each if rank(r) == best)
        assert b.iterations == sum(r.iterations for r in each)
        winner = [key for key in starts if starts[key][i].objective == b.objective][0]
        assert b.start == ("guess" if winner[1] == 0 else "perturbed guess 1")
    iterations = [[starts[key][i].iterations for key in starts] for i in range(3)]
    assert any(len(set(row)) > 1 for row in iterations)
    # the monotone rule's own program, which one start no longer compiles (it runs in the quality
    # one): the same iterates up to rounding, so the same optimum; the rounding can move the
    # endgame's stop by a few iterations (on one VM 88 against 85, the objectives 7e-12 apart)
    single = solve_in_own_program(tasks[:1], SMALL, Settings())
    monotone = starts["monotone", 0][0]
    assert abs(int(single.iterations[0]) - monotone.iterations) <= 0.1 * monotone.iterations
    assert float(single.objective[0]) == pytest.approx(monotone.objective, rel=1e-8)
    np.testing.assert_allclose(np.asarray(single.x[0]), monotone.x, atol=1e-5)


def test_a_robot_posture_start_is_solved_beside_the_guess_and_the_better_kept():
    """``MultiStart(postures=1)`` under the ``human_robot`` objective: the guess and the robot
    turned to its first posture (:func:`turned_robot`), both under the monotone rule in one batch;
    the lift kept is the better of the two solved apart, its iterations both, its ``start`` the
    winner's ("robot-turned guess 1" where the posture won)."""
    from jaxlift.lift import SINGLE_START, MultiStart, _inputs, rank, turned_robot

    config = objective("human_robot").applied_to(SMALL)
    tasks = paper_variants()[:2]
    problem, _, _, _, x0, bounds = _inputs(tasks, config)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    turned = turned_robot(problem, x0, lo, hi, 1)
    apart = [solve_tasks(tasks, config, x0=x, multi_start=SINGLE_START) for x in (x0, turned)]
    both = solve_tasks(tasks, config, multi_start=MultiStart((), 0, 1))
    for i, b in enumerate(both):
        guess, posture = apart[0][i], apart[1][i]
        assert b.iterations == guess.iterations + posture.iterations
        posture_better = rank(posture) > rank(guess) or (
            rank(posture) == rank(guess) > 0 and posture.objective < guess.objective
        )
        winner = posture if posture_better else guess
        assert b.objective == pytest.approx(winner.objective, rel=1e-12)
        assert b.start == ("robot-turned guess 1" if winner is posture else "guess")
    assert any(a.iterations != p.iterations for a, p in zip(*apart, strict=True))  # two starts, not one twice
