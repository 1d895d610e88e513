"""Sensitivities of optimal lifts (jaxlift.sensitivity): the task parameters as a traceable input
of the NLP, implicit derivatives against central finite differences of tight IPOPT re-solves, the
differentiable x*(θ), first-order prediction and warm start, and `jaxlift sensitivity`.

The configuration is the small one with a robot torque weight of 0.01: with the paper's objective
(robot_weight = 0) the robot's redundant joints are undetermined and x*(θ) has no derivative
(the module docstring).  It has neither speed rows nor a torque margin: on 6 / 5 with them the
paper's lift has weakly active constraints (n_ambiguous 2-3) and one more negative eigenvalue
than active constraints, so x*(θ) is not differentiable there and finite differences of
re-solves cross active-set changes.  Compiles: IPOPT's functions, the sensitivity program, the quantity
evaluation and the differentiable x*(θ) (forward through IPOPT, and reverse)."""

import contextlib
import io
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlift import JaxliftError
from jaxlift import sensitivity as sens
from jaxlift.problem import LiftProblem, ProblemConfig, make_params
from jaxlift.task import paper_task

pytestmark = pytest.mark.slow  # solves lifts or compiles the solver: not in the quick run

SMALL = ProblemConfig(
    n_ctrl=6, n_time=5, normalize_torques=False, robot_weight=0.01, speed_limits=False, torque_margin=0.0
)
SMALL_TOML = """[problem]
n_ctrl = 6
n_time = 5
normalize_torques = false
robot_weight = 0.01
speed_limits = false
torque_margin = 0.0
"""
STEPS = {"box_mass": 0.05, "box_goal_z": 0.002, "box_start_x": 0.002, "duration": 0.005}
"""Central-difference steps (kg, m, m, s): small enough for the O(h²) error to stay below 1e-3,
large enough that the 1e-10 solves do not show."""
NEW_TASK = paper_task().replace(box_mass=10.5, box_goal=(0.425, -0.23, 0.705))
"""A task 0.5 kg heavier with a goal 5 mm higher, to predict."""


@pytest.fixture(scope="module")
def base():
    pytest.importorskip("cyipopt")
    result = sens.solve(paper_task(), SMALL)
    assert result.solver_converged, (result.status, result.iterations)
    return result, sens.sensitivities(result)


@pytest.fixture(scope="module")
def resolved(base):
    """IPOPT re-solves at θ ± h for each parameter of STEPS, and of the new task, all from the
    base lift's x (the same local solution)."""
    result, _ = base
    tasks = []
    for name, h in STEPS.items():
        value = sens.task_values(result.task, [name])[0]
        tasks += [sens.task_with(result.task, [name], [value + sign * h]) for sign in (1, -1)]
    results = sens.solve([*tasks, NEW_TASK], SMALL, x0=result.x)
    assert all(r.solver_converged for r in results), [r.status for r in results]
    return {name: (results[2 * k], results[2 * k + 1]) for k, name in enumerate(STEPS)}, results[-1]


def test_task_parameters_and_bad_names():
    assert len(sens.ALL_PARAMETERS) == 20 and "human_sex" not in sens.ALL_PARAMETERS
    task = paper_task()
    assert sens.task_with(task, sens.ALL_PARAMETERS, sens.task_values(task)) == task
    moved = sens.task_with(task, ["box_goal_z", "box_mass"], [0.65, 12.0])
    assert moved.box_goal == (0.425, -0.23, 0.65) and moved.box_mass == 12.0
    for bad, message in (
        ("box_mas", "unknown task parameters"),
        ("box_mass,box_mass", "repeated"),
        ("", "no task"),
    ):
        with pytest.raises(JaxliftError, match=message):
            sens.parameter_names(bad)
    with pytest.raises(JaxliftError, match="box_mass must be positive"):
        sens.task_with(task, ["box_mass"], [-1.0])


def test_params_are_a_traceable_function_of_the_task_parameters():
    """params_of runs make_params itself on tracers: its Jacobian equals central differences of
    the NumPy make_params, and at θ₀ it gives the NumPy values."""
    task = paper_task()
    names = (
        "box_mass",
        "box_size_y",
        "box_start_x",
        "duration",
        "human_height",
        "human_mass",
        "robot_base_height",
    )
    theta0 = sens.task_values(task, names)
    J = jax.jacfwd(lambda th: sens.params_of(th, task, names))(jnp.asarray(theta0))
    same = jax.tree_util.tree_map(np.asarray, sens.params_of(jnp.asarray(theta0), task, names))
    for a, b in zip(
        jax.tree_util.tree_leaves(same), jax.tree_util.tree_leaves(make_params(task)), strict=True
    ):
        assert np.array_equal(np.nan_to_num(a), np.nan_to_num(np.asarray(b)))
    for k, name in enumerate(names):
        h = 1e-6 * max(1.0, abs(theta0[k]))
        up, down = (make_params(sens.task_with(task, [name], [theta0[k] + s * h])) for s in (1, -1))
        with np.errstate(invalid="ignore"):  # inf − inf of the unlimited joints
            fd = jax.tree_util.tree_map(lambda a, b, h=h: (np.asarray(a) - np.asarray(b)) / (2 * h), up, down)
        for jk, f in zip(jax.tree_util.tree_leaves(J), jax.tree_util.tree_leaves(fd), strict=True):
            finite = np.isfinite(f)
            assert np.allclose(np.asarray(jk)[..., k][finite], f[finite], rtol=1e-6, atol=1e-6), name
    # the mass moves the human's elbow strength and inertials, the height its lengths; nothing moves limits
    assert np.abs(np.asarray(J.human.tau_max)[:, names.index("human_mass")]).max() > 0.5
    assert np.abs(np.asarray(J.human.d)[:, names.index("human_height")]).max() > 0.1
    assert np.abs(np.asarray(J.human.q_lower)).max() == 0.0


def test_kkt_system_at_the_tight_solution(base):
    result, s = base
    d = s.diagnostics
    assert d["dual_residual"] < 1e-9  # IPOPT's multipliers fit the solution
    assert d["kkt_residual"] < 1e-8  # the least-squares solve is consistent
    assert d["consistency"] < 1e-4 and s.well_posed  # the chain rule through dx gives the envelope's
    assert d["n_active_inequalities"] + d["n_active_bounds"] > 0
    # second-order condition: no more negative eigenvalues than active constraints
    assert d["n_negative_eigenvalues"] <= d["n_constraints_active"]
    assert s.dx.shape == (LiftProblem(SMALL).n_variables, len(sens.DEFAULT_PARAMETERS))
    assert s.quantities[2:4] == ("peak_torque.trunk_lateral_bending", "peak_torque.trunk_flexion")


@pytest.mark.parametrize(
    "quantity, parameter",
    [
        ("objective", "box_mass"),
        ("objective_physical", "box_goal_z"),
        ("peak_torque.shoulder_flexion", "box_goal_z"),
        ("peak_torque.elbow_flexion", "box_mass"),
        ("peak_grasp_force.human", "box_mass"),
        ("objective", "duration"),
    ],
)
def test_quantity_derivatives_match_finite_differences(base, resolved, quantity, parameter):
    result, s = base
    plus, minus = resolved[0][parameter]
    h = STEPS[parameter]
    i = s.quantities.index(quantity)
    q_plus, q_minus = (sens.evaluate_quantities(SMALL, r.task, r.x)[0][i] for r in (plus, minus))
    fd = (q_plus - q_minus) / (2 * h)
    implicit = s.derivative(quantity, parameter)
    assert abs(fd) > 1e-3 * abs(s.values[i]), "pick a quantity that moves"
    assert implicit == pytest.approx(fd, rel=0.01), (implicit, fd)


def test_control_point_derivatives_match_finite_differences(base, resolved):
    result, s = base
    plus, minus = resolved[0]["box_start_x"]
    fd = (plus.x - minus.x) / (2 * STEPS["box_start_x"])
    dx = s.dx[:, s.parameters.index("box_start_x")]
    # the control points (not wrenches) that move most with the start: within 1 % each
    n_profile = LiftProblem(SMALL).slices["wrench"].start
    top = np.argsort(-np.abs(fd[:n_profile]))[:5]
    assert np.abs(fd[top]).min() > 0.1  # rad (or m) per m
    assert dx[top] == pytest.approx(fd[top], rel=0.01)
    for name, h in STEPS.items():  # and all of x, every parameter
        plus, minus = resolved[0][name]
        fd = (plus.x - minus.x) / (2 * h)
        assert np.linalg.norm(s.dx[:, s.parameters.index(name)] - fd) <= 0.01 * np.linalg.norm(fd), name


def test_differentiable_optimal_x_forward_and_reverse(base, resolved):
    """optimal_x (its forward pass solves with IPOPT, vmapped over θ) under jax.jacfwd gives the
    table's dx at θ₀ and the re-solve's x at θ₀ + h; jax.grad of a quantity through optimal_x_at
    (reverse mode over the custom JVP) gives the table's row."""
    result, s = base
    names = ("box_mass", "box_goal_z")
    theta0 = jnp.asarray(sens.task_values(result.task, names))
    thetas = jnp.stack([theta0, theta0.at[0].add(STEPS["box_mass"])])
    x_of = sens.optimal_x(result.task, SMALL, names, x0=result.x)

    def x_and_x(theta):  # one forward solve per θ gives both: x rides along as jacfwd's auxiliary output
        x = x_of(theta)
        return x, x

    J, xs = jax.jit(jax.vmap(jax.jacfwd(x_and_x, has_aux=True)))(thetas)
    columns = [s.parameters.index(n) for n in names]
    # θ₀ + h: the same IPOPT run as the re-solve; θ₀: IPOPT again from its own solution
    assert np.array_equal(xs[1], resolved[0]["box_mass"][0].x)
    assert np.allclose(xs[0], result.x, atol=1e-5)
    dx = s.dx[:, columns]
    assert np.allclose(J[0], dx, rtol=1e-3, atol=1e-3 * np.abs(dx).max())

    problem = LiftProblem(SMALL)
    x_at = sens.optimal_x_at(result, s.parameters)
    i = s.quantities.index("peak_torque.shoulder_flexion")

    def peak(theta):
        return sens.lift_quantities(problem, x_at(theta), sens.params_of(theta, result.task, s.parameters))[i]

    grad = jax.jit(jax.grad(peak))(jnp.asarray(s.theta))
    assert np.allclose(grad, s.jacobian[i], rtol=1e-8, atol=1e-10)


def test_first_order_prediction_and_warm_start(base, resolved):
    """The first-order prediction of NEW_TASK against its IPOPT solve started from the prediction
    (the stored lift's branch): 10x closer in the objective than the stored lift, 2x in x, 10x
    closer to feasible; and the warm start saves iterations over starting from the stored x."""
    result, s = base
    _, from_stored = resolved
    p = sens.predict(NEW_TASK, s)
    assert p.parameters == s.parameters and p.delta[s.parameters.index("box_mass")] == pytest.approx(0.5)
    warm = sens.solve(NEW_TASK, SMALL, x0=p.x)
    assert warm.solver_converged
    i = s.quantities.index("objective_physical")
    solved = sens.evaluate_quantities(SMALL, NEW_TASK, warm.x)[0]
    assert abs(p.first_order[i] - solved[i]) < 0.1 * abs(s.values[i] - solved[i])
    assert np.linalg.norm(p.x - warm.x) < 0.5 * np.linalg.norm(result.x - warm.x)
    _, stored_violation = sens.evaluate_quantities(SMALL, NEW_TASK, result.x)
    assert p.max_violation < 0.1 * stored_violation
    assert warm.objective == pytest.approx(from_stored.objective, rel=1e-6)  # the same local solution
    assert warm.iterations < from_stored.iterations
    with pytest.raises(JaxliftError, match="box_size_x"):  # not among the parameters differentiated
        s.first_order(NEW_TASK.replace(box_size=(0.45, 0.25, 0.2)))


def test_cli_sensitivity_json_and_table(base, tmp_path):
    from jaxlift import cli

    result, s = base
    config = tmp_path / "small.toml"
    config.write_text(SMALL_TOML)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli.main(["sensitivity", "--config", str(config), "--json"]) == 0
    data = json.loads(out.getvalue())
    assert data["parameters"]["box_mass"]["unit"] == "kg"
    row = data["quantities"]["peak_torque.shoulder_flexion"]
    assert row["unit"] == "N·m"
    assert row["derivatives"]["box_mass"] == pytest.approx(
        s.derivative("peak_torque.shoulder_flexion", "box_mass")
    )
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        cli.main(
            ["sensitivity", "--config", str(config), "--n-ctrl", "6", "--quantities", "objective_physical"]
        )
    text = out.getvalue()
    assert "/box_mass (kg)" in text and "objective_physical (N²·m²·s)" in text


@pytest.mark.parametrize(
    "args, message",
    [
        (["--param", "nope"], "unknown task parameters"),
        (["--lift", "2"], "need --db"),
        (["--mass", "-2"], "box_mass must be positive"),
        (["--robot-weight", "-1"], "--robot-weight"),
    ],
)
def test_cli_sensitivity_bad_input_is_one_line(args, message):
    run = subprocess.run(
        [sys.executable, "-m", "jaxlift.cli", "sensitivity", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().count("\n") == 0 and message in run.stderr


def test_optimal_x_with_ipopt_refuses_a_pool_of_one_thread():
    """IPOPT in a host callback runs JAX inside the XLA program: with XLA's pool of one thread (the
    CLI's) that deadlocks, so optimal_x says so instead (the tests' own pools have 2 threads)."""
    script = (
        "from jaxlift.runtime import start_cpu_backend; assert start_cpu_backend(1)\n"
        "from jaxlift import sensitivity as sens; from jaxlift.task import paper_task\n"
        "from jaxlift.problem import ProblemConfig\n"
        "try:\n"
        "    sens.optimal_x(paper_task(), ProblemConfig(n_ctrl=6, n_time=5), ['box_mass'])\n"
        "except sens.JaxliftError as err:\n"
        "    print('refused:', err)\n"
        "sens.optimal_x(paper_task(), ProblemConfig(n_ctrl=6, n_time=5), ['box_mass'], solver='alm')\n"
        "print('alm: built')\n"
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    lines = run.stdout.splitlines()
    assert lines[0].startswith("refused: optimal_x with IPOPT runs JAX inside an XLA program"), lines
    assert "JAXLIFT_CPU_THREADS=2" in lines[0] and lines[1] == "alm: built"
