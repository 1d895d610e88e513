"""The augmented-Lagrangian solver on small NLPs with known solutions."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxlift.solvers import alm
from jaxlift.solvers.batch import _EXECUTABLES, solve_batch
from jaxlift.solvers.nlp import NLP, Status


def hs071():
    """Hock-Schittkowski 71: f* = 17.0140173 at (1, 4.7429994, 3.8211503, 1.3794082)."""
    return NLP(
        objective=lambda x, p: x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
        eq=lambda x, p: jnp.array([(x @ x - 40.0) / 10.0]),
        ineq=lambda x, p: jnp.array([(25.0 - jnp.prod(x)) / 10.0]),
    )


def circle():
    """Nearest point to (2, p) on the unit circle with x <= 0.8: a least-squares objective."""
    return NLP(
        objective=lambda x, p: jnp.sum((x - jnp.array([2.0, p])) ** 2),
        eq=lambda x, p: jnp.array([x @ x - 1.0]),
        ineq=lambda x, p: jnp.array([x[0] - 0.8]),
        residuals=lambda x, p: x - jnp.array([2.0, p]),
    )


def test_hs071():
    settings = alm.Settings(tol_stationarity=1e-8)
    state = jax.jit(lambda x0: alm.solve(hs071(), x0, None, jnp.ones(4), 5 * jnp.ones(4), settings))(
        jnp.array([1.0, 5.0, 5.0, 1.0])
    )
    assert int(state.status) == Status.CONVERGED
    assert float(state.objective) == pytest.approx(17.0140173, rel=1e-6)
    assert np.asarray(state.x) == pytest.approx([1.0, 4.7429994, 3.8211503, 1.3794082], abs=1e-5)
    assert float(state.violation) <= 1e-6
    assert 0 < int(state.iterations) < 100


@pytest.mark.parametrize("growth", [2.0, 8.0])
def test_inertia_correction_grows_delta_by_the_set_factor(growth):
    """At x = 0.1 the double well x⁴ − x² curves by −1.88: the first Newton matrix needs
    δ > 1.88, and δ grows from 1e-8 by ``regularization_growth``, so it ends within that factor."""
    functions = NLP(
        objective=lambda x, p: x[0] ** 4 - x[0] ** 2,
        eq=lambda x, p: jnp.zeros(0),
        ineq=lambda x, p: jnp.array([x[0] - 10.0]),
    )
    settings = alm.Settings(max_iterations=1, regularization_growth=growth)
    state = alm.solve(functions, jnp.array([0.1]), None, jnp.array([-1e20]), jnp.array([1e20]), settings)
    needed = 2.0 - 12.0 * 0.1**2
    assert needed * 0.99 <= float(state.state.regularization) < growth * needed


def test_acceptable_level_stops_a_solve_that_cannot_reach_its_tolerance():
    """With a stationarity tolerance no iterate can meet (1e-30), HS071 stops as converged once
    its KKT error has stayed within tol_acceptable for acceptable_iterations in a row, near the
    solution; without the acceptable level it runs into the iteration limit."""
    x0, lo, hi = jnp.array([1.0, 5.0, 5.0, 1.0]), jnp.ones(4), 5 * jnp.ones(4)

    def run(**kwargs):
        settings = alm.Settings(tol_stationarity=1e-30, max_iterations=60, **kwargs)
        return jax.jit(lambda x: alm.solve(hs071(), x, None, lo, hi, settings))(x0)

    stopped = run(tol_acceptable=1e-6, acceptable_iterations=5)
    assert int(stopped.status) == Status.CONVERGED
    assert int(stopped.state.acceptable_count) == 5 and float(stopped.state.kkt_error) <= 1e-6
    assert float(stopped.objective) == pytest.approx(17.0140173, rel=1e-6)
    never = run(tol_acceptable=1e-6, acceptable_iterations=10**6)
    assert int(never.status) == Status.ITERATION_LIMIT and int(never.iterations) == 60
    assert int(stopped.iterations) < 60


@pytest.mark.slow
def test_warm_start_from_a_neighbours_duals_saves_iterations_and_finds_the_same_solution():
    # HS071 with the equality's radius² moved from 40 to 40.1: start from the solution of 40
    def problem(radius2):
        return NLP(
            objective=lambda x, p: x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
            eq=lambda x, p: jnp.array([(x @ x - p) / 10.0]),
            ineq=lambda x, p: jnp.array([(25.0 - jnp.prod(x)) / 10.0]),
        )

    functions = problem(None)
    settings = alm.Settings(tol_stationarity=1e-8)
    lo, hi = jnp.ones(4), 5 * jnp.ones(4)
    solve = jax.jit(lambda x0, p, duals: alm.solve(functions, x0, p, lo, hi, settings, duals))
    m_eq, m_G = alm.dual_sizes(functions, jnp.ones(4), 40.0)
    assert (m_eq, m_G) == (1, 1 + 8)
    cold = alm.Duals(*(jnp.asarray(a) for a in alm.cold_duals(m_eq, m_G)))
    start = jnp.array([1.0, 5.0, 5.0, 1.0])
    old = solve(start, 40.0, cold)
    assert int(old.status) == Status.CONVERGED
    new_cold = solve(start, 40.1, cold)
    x_only = solve(old.x, 40.1, cold)
    warm = solve(old.x, 40.1, alm.Duals(old.lam, old.z, old.penalty, jnp.asarray(1e-5)))
    for state in (new_cold, x_only, warm):
        assert int(state.status) == Status.CONVERGED
        assert np.asarray(state.x) == pytest.approx(np.asarray(new_cold.x), abs=1e-5)
    assert int(warm.iterations) < int(x_only.iterations)
    assert int(warm.iterations) < int(new_cold.iterations)
    # cold duals are no duals
    plain = jax.jit(lambda x0: alm.solve(functions, x0, 40.1, lo, hi, settings))(start)
    assert int(plain.iterations) == int(new_cold.iterations)
    assert np.asarray(plain.x) == pytest.approx(np.asarray(new_cold.x), abs=1e-12)


def test_batched_least_squares_with_a_bad_instance():
    p = jnp.array([1.0, 0.2, -0.5, 0.0])
    x0 = jnp.array([[1.0, 1.0], [0.5, -0.2], [np.nan, 0.0], [-0.3, 0.9]])
    lo, hi = jnp.full((4, 2), -1e20), jnp.full((4, 2), 1e20)
    states = jax.jit(jax.vmap(lambda x, q, a, b: alm.solve(circle(), x, q, a, b)))(x0, p, lo, hi)
    status = np.asarray(states.status)
    assert status[2] == Status.NON_FINITE
    for k in (0, 1, 3):
        assert status[k] == Status.CONVERGED
        x = np.asarray(states.x[k])
        target = np.array([2.0, float(p[k])])
        unconstrained = target / np.linalg.norm(target)
        # with x <= 0.8 active, both vertices (0.8, ±0.6) are local minima: the start's side
        side = np.sign(float(x0[k, 1]))
        expected = unconstrained if unconstrained[0] <= 0.8 else np.array([0.8, side * 0.6])
        assert x == pytest.approx(expected, abs=1e-5)


def test_batch_equals_each_instance_alone_and_compiles_once_for_any_batch_size():
    p = jnp.linspace(-1.0, 1.0, 5)
    x0 = jnp.tile(jnp.array([0.6, 0.1]), (5, 1))
    lo, hi = jnp.full((5, 2), -1e20), jnp.full((5, 2), 1e20)
    functions = circle()
    batch = solve_batch(functions, x0, p, lo, hi)
    assert (np.asarray(batch.status) == Status.CONVERGED).all()
    alone = jax.jit(lambda x, q, a, b: alm.solve(functions, x, q, a, b))
    for k in range(5):
        assert np.array_equal(np.asarray(batch.x[k]), np.asarray(alone(x0[k], p[k], lo[k], hi[k]).x))
    vmapped = jax.vmap(lambda x, q, a, b: alm.solve(functions, x, q, a, b))(x0, p, lo, hi)
    assert np.allclose(np.asarray(batch.x), np.asarray(vmapped.x), atol=1e-10)
    compiled = len(_EXECUTABLES)
    two = solve_batch(functions, x0[3:], p[3:], lo[3:], hi[3:])  # another batch size
    assert len(_EXECUTABLES) == compiled  # nothing compiled
    assert np.array_equal(np.asarray(two.x), np.asarray(batch.x[3:]))


def test_combined_evaluation_gives_the_same_solution_as_separate_functions():
    separate = circle()

    def combined(x, p):
        return separate.objective(x, p), separate.eq(x, p), separate.ineq(x, p), separate.residuals(x, p)

    together = separate._replace(combined=combined)
    lo, hi = jnp.full(2, -1e20), jnp.full(2, 1e20)
    a = alm.solve(separate, jnp.array([0.5, 0.1]), 0.3, lo, hi)
    b = alm.solve(together, jnp.array([0.5, 0.1]), 0.3, lo, hi)
    assert int(b.status) == Status.CONVERGED
    assert np.allclose(np.asarray(a.x), np.asarray(b.x), atol=1e-12)


# Run in a fresh interpreter: the device count must be set before JAX starts.  100 variables make
# the Newton matrices 100 × 100; batched (2 per device), jaxlib's LAPACK Cholesky splits them over
# the intra-op thread pool and blocks, and the sharded solve deadlocked on 2 devices (as the lifting
# NLP's did; see alm's module docstring).  With 60 variables it ran: the kernel stays inline.
SHARDED_SCRIPT = textwrap.dedent(
    """
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import jax
    import jax.numpy as jnp
    import numpy as np
    import jaxlift  # noqa: F401  (float64)
    from jaxlift.solvers import alm, batch
    from jaxlift.solvers.nlp import NLP, Status

    n = 100
    w = jnp.linspace(-1.0, 1.0, n) + 0.3
    sphere = NLP(
        objective=lambda x, p: jnp.sum((x - p * w) ** 2),
        eq=lambda x, p: jnp.array([x @ x - 1.0]),
        ineq=lambda x, p: jnp.array([x[-1] - 0.1]),
    )
    p = jnp.array([0.5, 1.0, 2.0, 4.0, 3.0])  # 5 on 2 devices, different trip counts
    x0 = jnp.full((5, n), 0.05)
    lo, hi = jnp.full((5, n), -0.2), jnp.full((5, n), 1e20)
    assert len(jax.devices()) == 2
    run = batch.compiled_batch_for(sphere, alm.Settings(), x0[:1], p[:1], lo[:1], hi[:1])  # one device
    assert run.compile_for(1) == 0 and run.compile_for(5) > 0 and run.compile_for(5) == 0
    two = batch.solve_batch(sphere, x0, p, lo, hi)
    one = batch.solve_batch(sphere, x0, p, lo, hi, devices=jax.devices()[:1])
    alone = jax.jit(lambda x, q, a, b: alm.solve(sphere, x, q, a, b))
    alone = [alone(x0[k], p[k], lo[k], hi[k]) for k in range(5)]
    assert (np.asarray(two.status) == Status.CONVERGED).all(), two.status
    assert all(isinstance(a, np.ndarray) for a in jax.tree_util.tree_leaves(two))
    for name in alm.State._fields:
        a, b = (np.asarray(getattr(s.state, name)) for s in (two, one))
        c = np.stack([np.asarray(getattr(s.state, name)) for s in alone])
        assert np.array_equal(a, b, equal_nan=True) and np.array_equal(a, c, equal_nan=True), name
    print("ok", np.asarray(two.iterations).tolist())
    """
)


def _fresh_interpreter_env() -> dict:
    """The environment of a fresh interpreter that sets its own XLA_FLAGS (the device count) and
    imports this tree's jaxlift."""
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
    env.pop("XLA_FLAGS", None)
    return env


@pytest.mark.slow
def test_sharded_solve_on_two_devices_finishes_and_equals_one_device():
    env = _fresh_interpreter_env()
    try:
        run = subprocess.run(
            [sys.executable, "-c", SHARDED_SCRIPT], capture_output=True, text=True, env=env, timeout=240
        )
    except subprocess.TimeoutExpired:
        pytest.fail("the sharded solve on 2 devices hung (no result in 240 s)")
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.startswith("ok"), run.stdout


# A long batch of the circle problem on 2 devices, interrupted: the devices start no new instance,
# and the process stops within seconds instead of solving the rest of the batch.
INTERRUPTED_SCRIPT = textwrap.dedent(
    """
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import faulthandler, signal, time
    import jax
    import jax.numpy as jnp
    import jaxlift  # noqa: F401  (float64)
    from jaxlift.solvers import alm, batch
    from jaxlift.solvers.nlp import NLP, Status

    faulthandler.register(signal.SIGUSR1, all_threads=True)  # the test's stack dump, should it hang
    circle = NLP(
        objective=lambda x, p: jnp.sum((x - jnp.array([2.0, p])) ** 2),
        eq=lambda x, p: jnp.array([x @ x - 1.0]),
        ineq=lambda x, p: jnp.array([x[0] - 0.8]),
    )
    n = 200_000
    x0, p = jnp.tile(jnp.array([0.6, 0.1]), (n, 1)), jnp.linspace(-1.0, 1.0, n)
    lo, hi = jnp.full((n, 2), -1e20), jnp.full((n, 2), 1e20)
    batch.solve_batch(circle, x0[:2], p[:2], lo[:2], hi[:2])  # compiled for both devices
    t0 = time.perf_counter()
    batch.solve_batch(circle, x0[:200], p[:200], lo[:200], hi[:200])
    print("ready", (time.perf_counter() - t0) / 200 * n, flush=True)  # the whole batch's seconds
    batch.solve_batch(circle, x0, p, lo, hi)
    print("finished", flush=True)
    """
)


@pytest.mark.slow
def test_an_interrupted_batch_stops_within_seconds():
    import signal
    import time

    env = _fresh_interpreter_env()
    command = [sys.executable, "-c", INTERRUPTED_SCRIPT]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        ready = proc.stdout.readline()
        assert ready.startswith("ready"), proc.communicate()[1][-3000:]
        whole_batch_s = float(ready.split()[1])
        assert whole_batch_s > 30  # so that stopping within 10 s means it stopped early
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)  # every thread's stack to stderr, then the end
            time.sleep(2.0)
            proc.kill()
            stacks = proc.communicate()[1]
            message = "the interrupted batch went on solving (no exit within 60 s of Ctrl-C)"
            pytest.fail(f"{message}:\n{stacks[-6000:]}")
        assert time.monotonic() - t0 < 10
    finally:
        proc.kill()
    assert proc.returncode != 0 and "finished" not in out
    assert "KeyboardInterrupt" in err, err[-3000:]


# Ctrl-C whose KeyboardInterrupt is lost — as one raised while the main thread runs a finalizer
# of a garbage collection is: the batch stops anyway, raises it, and gives the handler back
LOST_INTERRUPT_SCRIPT = textwrap.dedent(
    """
    import signal
    import jax
    import numpy as np
    import jaxlift  # noqa: F401
    from jaxlift.solvers import alm, batch
    from jaxlift.solvers.nlp import NLP, Status

    calls = []

    def executable(x):
        calls.append(1)
        if len(calls) == 5:
            try:
                signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
            except KeyboardInterrupt:
                pass
        return x * 2.0

    try:
        batch._run_instances([executable], jax.devices()[:1], (np.arange(1000.0),))
    except KeyboardInterrupt:
        print("interrupted", len(calls), signal.getsignal(signal.SIGINT) is signal.default_int_handler)
    else:
        print("ran", len(calls))
    """
)


@pytest.mark.slow
def test_a_lost_keyboard_interrupt_still_stops_the_batch():
    run = subprocess.run(
        [sys.executable, "-c", LOST_INTERRUPT_SCRIPT],
        capture_output=True,
        text=True,
        env=_fresh_interpreter_env(),
        timeout=120,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.split() == ["interrupted", "5", "True"], run.stdout


def nearly_dependent(gap: float):
    """min ‖x − a‖² s.t. two equalities whose Jacobian rows differ by ``gap`` · (1, −1, 0)
    (σ_min/σ_max ≈ gap / 2.45, like the lifting NLP's flange rows); solution x = (1/3, 1/3, 1/3)."""
    a = jnp.array([1.0, 0.0, 0.5])
    return a, NLP(
        objective=lambda x, p: jnp.sum((x - a) ** 2),
        eq=lambda x, p: jnp.array([jnp.sum(x) - 1.0, jnp.sum(x) - 1.0 + gap * (x[0] - x[1])]),
        ineq=lambda x, p: jnp.zeros(0),
    )


def _solve_from(functions, settings, x0, duals=None):
    lo, hi = -10 * jnp.ones(3), 10 * jnp.ones(3)
    return jax.jit(lambda x0, duals: alm.solve(functions, x0, None, lo, hi, settings, duals))(x0, duals)


def _dual_residual(functions, a, state):
    multipliers = state.lam + state.penalty * functions.eq(state.x, None)
    dual = 2 * (state.x - a) + jax.jacfwd(functions.eq)(state.x, None).T @ multipliers
    return float(jnp.max(jnp.abs(dual)))


def maratos():
    """Powell's example of the Maratos effect: min 2(x₁² + x₂² − 1) − x₁ s.t. x₁² + x₂² = 1;
    solution (1, 0), multiplier −3/2.  From a point on the circle a full Newton step raises both
    the objective and the violation."""
    return NLP(
        objective=lambda x, p: 2.0 * (x[0] ** 2 + x[1] ** 2 - 1.0) - x[0],
        eq=lambda x, p: jnp.array([x[0] ** 2 + x[1] ** 2 - 1.0]),
        ineq=lambda x, p: jnp.zeros(0),
    )


def test_second_order_correction_keeps_the_newton_phases_whole_steps():
    """In the Newton phase (entered after the first iteration here) the whole step from (cos 1,
    sin 1) is rejected; without the second-order correction the line search halves it, with it
    the corrected step is taken whole and ends 5× closer to the circle; and the solve converges
    to the solution and its multiplier."""
    functions = maratos()
    lo, hi = -10 * jnp.ones(2), 10 * jnp.ones(2)
    start = {"newton_barrier": 1.0, "newton_violation": 1.0, "newton_start_regularization": 1e3}
    x0 = jnp.array([np.cos(1.0), np.sin(1.0)])

    def run(**settings):
        s = alm.Settings(barrier_init=1e-6, **start, **settings)
        return jax.jit(lambda x0: alm.solve(functions, x0, None, lo, hi, s))(x0)

    plain, corrected = run(max_iterations=2, second_order_correction=False), run(max_iterations=2)
    assert int(plain.state.phase) == int(corrected.state.phase) == 1
    assert int(plain.state.halvings) >= 1 and int(corrected.state.halvings) == 0
    assert float(corrected.violation) <= 0.2 * float(plain.violation)

    solved = run(max_iterations=100)
    assert int(solved.status) == Status.CONVERGED
    assert np.asarray(solved.x) == pytest.approx([1.0, 0.0], abs=1e-6)
    multiplier = solved.lam + solved.penalty * functions.eq(solved.x, None)
    assert np.asarray(multiplier) == pytest.approx([-1.5], abs=1e-6)


@pytest.mark.slow
def test_equality_scaling_solves_nearly_dependent_equalities():
    """Rows 1e-3 apart (σ_min/σ_max ≈ 4e-4): on ``c`` the penalty has to grow to 1e5 before they
    hold; on ``L⁻¹ c`` (``equality_scaling``, forced on) ρ stays at its start, the solution is the
    true one, and the returned ``lam + penalty · c`` are KKT multipliers of the original ``c``.
    Warm-started from that solution's duals (mapped into the scaled equalities by Lᵀ), the solve
    ends within three iterations at the same point."""
    a, functions = nearly_dependent(1e-3)
    # the augmented Lagrangian throughout (no Newton phase), whose penalty the scaling is for
    al = {"newton_barrier": None, "max_iterations": 300}
    plain = _solve_from(functions, alm.Settings(equality_scaling=None, **al), jnp.zeros(3))
    forced = alm.Settings(equality_scaling=1e-8, equality_scaling_below=1.0, **al)
    scaled = _solve_from(functions, forced, jnp.zeros(3))
    assert int(plain.status) == int(scaled.status) == Status.CONVERGED
    assert float(plain.penalty) >= 1e5 and float(scaled.penalty) == alm.Settings().penalty_init
    assert np.asarray(scaled.x) == pytest.approx([1 / 3, 1 / 3, 1 / 3], abs=1e-5)  # x0 = x1, Σx = 1
    assert _dual_residual(functions, a, scaled) <= 1e-8

    duals = alm.Duals(scaled.lam, scaled.z, scaled.penalty, jnp.asarray(1e-8))
    warm = _solve_from(functions, forced, scaled.x, duals)
    assert int(warm.status) == Status.CONVERGED and int(warm.iterations) <= 3
    assert np.asarray(warm.x) == pytest.approx([1 / 3, 1 / 3, 1 / 3], abs=1e-6)
    assert _dual_residual(functions, a, warm) <= 1e-8


def test_equality_scaling_is_decided_per_instance_by_the_conditioning_at_x0():
    """An instance whose J_c has σ_min/σ_max below ``equality_scaling_below`` (default 1e-4) at x0
    is preconditioned — ρ stays at its start where the plain solve's grows — and a
    well-conditioned one runs exactly as without the preconditioner (same iterates, bit for bit)."""
    settings = alm.Settings(equality_scaling=1e-12, max_iterations=300, newton_barrier=None)
    plain = alm.Settings(equality_scaling=None, max_iterations=300, newton_barrier=None)
    x0 = jnp.array([0.2, -0.3, 0.1])
    a, ill = nearly_dependent(1e-4)
    auto = _solve_from(ill, settings, x0)
    assert int(auto.status) == Status.CONVERGED and float(auto.penalty) == settings.penalty_init
    assert np.asarray(auto.x) == pytest.approx([1 / 3, 1 / 3, 1 / 3], abs=1e-5)
    assert _dual_residual(ill, a, auto) <= 1e-6
    assert float(_solve_from(ill, plain, x0).penalty) > settings.penalty_init

    well = nearly_dependent(0.1)[1]
    one, other = (_solve_from(well, s, x0) for s in (settings, plain))
    assert int(one.status) == Status.CONVERGED
    for name in ("x", "lam", "z", "objective", "iterations", "penalty"):
        np.testing.assert_array_equal(np.asarray(getattr(one, name)), np.asarray(getattr(other, name)))


@pytest.mark.slow
def test_newton_phase_solves_the_equalities_with_their_multipliers():
    """Once μ and the violation are small the equalities' multipliers join the Newton system
    (phase 1): on nearly dependent rows (σ_min/σ_max ≈ 4e-4, not preconditioned) that reaches
    the true solution in fewer iterations than the augmented Lagrangian alone, whose penalty
    has to grow to 1e6 and which stops 7e-4 away; the returned ``lam + penalty · c`` are KKT
    multipliers of ``c``.  With a fallback threshold no δ stays under and one try, the Newton
    phase falls back at once (phase 2: the augmented Lagrangian again, from its multipliers, for
    good) and the solve still converges there."""
    a, functions = nearly_dependent(1e-3)
    al = _solve_from(functions, alm.Settings(max_iterations=300, newton_barrier=None), jnp.zeros(3))
    newton = _solve_from(functions, alm.Settings(max_iterations=300), jnp.zeros(3))
    assert int(al.status) == int(newton.status) == Status.CONVERGED
    assert int(al.state.phase) == 0 and int(newton.state.phase) == 1
    assert int(newton.iterations) < int(al.iterations)
    assert np.asarray(newton.x) == pytest.approx([1 / 3, 1 / 3, 1 / 3], abs=1e-8)
    assert _dual_residual(functions, a, newton) <= 1e-9
    assert float(newton.penalty) < float(al.penalty)

    once = alm.Settings(max_iterations=300, newton_fallback=-1.0, newton_tries=1)
    back = _solve_from(functions, once, jnp.zeros(3))
    assert int(back.status) == Status.CONVERGED and int(back.state.phase) == 2
    assert np.asarray(back.x) == pytest.approx([1 / 3, 1 / 3, 1 / 3], abs=1e-5)
    assert _dual_residual(functions, a, back) <= 1e-6


@pytest.mark.parametrize("n, m", [(5, 3), (70, 11), (186, 66), (300, 1)])
def test_forward_substitution_solves_lower_triangular_systems(n, m):
    """alm's blocked forward substitution (the Newton phase's L⁻¹J̃ᵀ) equals SciPy's triangular
    solve, whole blocks or not (n = 70: 32 + 32 + 6 rows; 300: blocks of 38)."""
    import scipy.linalg

    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    L = np.linalg.cholesky(A @ A.T + n * np.eye(n))
    B = rng.normal(size=(n, m))
    ours = np.asarray(jax.jit(alm._forward_substitution)(jnp.asarray(L), jnp.asarray(B)))
    reference = scipy.linalg.solve_triangular(L, B, lower=True)
    assert np.allclose(ours, reference, rtol=0, atol=1e-13 * np.abs(reference).max())


def _barrier_state(mu, phase=0, free=False, refs=(np.inf,) * 4):
    """What :func:`alm._update_barrier` reads of a state."""
    return SimpleNamespace(
        barrier=jnp.asarray(mu),
        phase=jnp.asarray(phase),
        barrier_free=jnp.asarray(free),
        progress_refs=jnp.asarray(refs),
    )


def test_loqo_barrier_follows_centrality_and_the_monotone_rule_otherwise():
    """``barrier_rule="loqo"``: before the first Newton phase μ = σ · mean(s z) over the real
    rows, σ = 0.1 · min(0.05 (1 − ξ) / ξ, 2)³, ξ = min / mean; a perfectly centred point (ξ = 1)
    drops μ to its floor, a badly centred one keeps σ = 0.8, capped at ``barrier_init``; rows of
    missing bounds do not count; elsewhere, and with the default rule, μ falls by Fiacco-McCormick
    only once the barrier problem is solved."""
    loqo = alm.Settings(barrier_rule="loqo")
    real = jnp.array([True, True, True, False])
    s, z = jnp.array([1e-2, 2e-2, 4e-2, 1.0]), jnp.array([1e-3, 5e-4, 2.5e-4, 7.0])  # s z = 1e-5 each
    done, mu, _, _ = alm._update_barrier(loqo, _barrier_state(0.1), 5.0, 1.0, s, z, real)
    assert not done and mu == loqo.barrier_min
    z = jnp.array([1e-3, 5e-4, 2.5e-6, 7.0])  # s z = 1e-5, 1e-5, 1e-7: ξ ≈ 0.015
    _, mu, _, _ = alm._update_barrier(loqo, _barrier_state(0.1), 5.0, 1.0, s, z, real)
    mean = (2e-5 + 1e-7) / 3
    np.testing.assert_allclose(mu, 0.8 * mean, rtol=1e-12)
    _, mu, _, _ = alm._update_barrier(loqo, _barrier_state(0.1), 5.0, 1.0, 1e6 * s, z, real)
    assert mu == loqo.barrier_init
    for settings, phase in [(loqo, 1), (alm.Settings(), 0)]:
        assert alm._update_barrier(settings, _barrier_state(0.1, phase), 5.0, 1.0, s, z, real)[1] == 0.1
        done, mu, _, _ = alm._update_barrier(settings, _barrier_state(0.1, phase), 0.5, 1.0, s, z, real)
        assert done and np.isclose(mu, min(0.2 * 0.1, 0.1**1.5))


@pytest.mark.parametrize(
    "quality, expected",
    [(lambda t: (t - 0.3) ** 2, 0.3), (lambda t: (t - 2.0) ** 2, 1.0), (lambda t: (t + 1.0) ** 2, 0.0)],
)
def test_golden_section_finds_the_minimum_inside_or_at_an_end(quality, expected):
    """IPOPT's golden-section search on [0, 1]: 8 sections leave a bracket of 0.618⁸ ≈ 2 % of it;
    a minimum beyond an end returns that end exactly (the end the search never moved)."""
    sigma = float(jax.jit(lambda: alm._golden_section(quality, jnp.asarray(0.0), jnp.asarray(1.0)))())
    if 0.0 < expected < 1.0:
        assert abs(sigma - expected) <= 0.618**8
    else:
        assert sigma == expected


@pytest.mark.parametrize("phase", [0, 1])
def test_quality_barrier_steps_as_the_monotone_rule_would_at_the_chosen_barrier(phase):
    """``barrier_rule="quality"`` builds the step as the step of μ = 0 plus μ times that of a unit
    barrier: at the μ its oracle chooses (free mode, phase 0: floored at ``newton_barrier``) or
    the state's (phase 1, the Newton phase on the equality: the monotone rule), the step equals the
    default rule's solved directly at that μ (its fraction to the boundary apart in free mode)."""
    nlp, lo, hi = hs071(), jnp.ones(4), 5 * jnp.ones(4)
    x0 = jnp.array([1.0, 5.0, 5.0, 1.0])
    directions = {}
    for rule in ("quality", "monotone"):
        settings = alm.Settings(barrier_rule=rule)
        inst, raw0, L0 = alm._instance(nlp, x0, None, lo, hi, settings)
        carry = alm._init(inst, x0, raw0, L0, None)
        state = carry.state._replace(phase=jnp.asarray(phase))
        if rule == "monotone":
            state = state._replace(barrier=directions["quality"].mu)
        newton = jnp.asarray(phase % 2 == 1)
        directions[rule] = alm._newton_direction(inst, state, carry.first, carry.L_eq, newton)
    quality, monotone = directions["quality"], directions["monotone"]
    defaults = alm.Settings()
    names = ["dx", "dlam", "ds", "dz", "dx_free", "r_s"]
    if phase == 0:
        assert float(quality.mu) != defaults.barrier_init  # the oracle chose its own μ
        assert float(quality.mu) >= defaults.newton_barrier
        # free mode's fraction to the boundary: max(0.99, 1 − KKT error), the error not known yet
        assert float(quality.tau) == 0.99
    else:
        assert float(quality.mu) == defaults.barrier_init
        names += ["tau", "alpha_p", "alpha_d"]
    for name in names:
        a, b = np.asarray(getattr(quality, name)), np.asarray(getattr(monotone, name))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(b).max()), err_msg=name)


def test_quality_barrier_holds_the_free_mode_while_progress_is_made():
    """IPOPT's "kkt-error" globalisation of the adaptive barrier: the free mode holds while the
    progress measure is ≤ 0.9999 × one of the last 4 (always with fewer than 4), which it joins;
    where it is not, the fixed mode starts at μ = 0.8 · mean(s z) (real rows) and follows the
    monotone rule until progress is made again; free before the first Newton phase only, never
    from a warm start."""
    quality = alm.Settings(barrier_rule="quality")
    real = jnp.array([True, True, False])
    s, z = jnp.array([1e-2, 2e-2, 1.0]), jnp.array([1e-3, 1e-3, 5.0])  # mean over the real rows 1.5e-5
    ones = (1.0,) * 4

    def update(mu, error_mu, progress, **state):
        state = _barrier_state(mu, **state)
        done, mu, free, refs = alm._update_barrier(quality, state, error_mu, progress, s, z, real)
        return bool(done), float(mu), bool(free), np.asarray(refs)

    _, mu, free, refs = update(0.05, 5.0, 1.0, free=True)
    assert free and mu == 0.05 and refs.tolist() == [np.inf, np.inf, np.inf, 1.0]
    _, mu, free, refs = update(0.05, 5.0, 0.99, free=True, refs=ones)
    assert free and mu == 0.05 and refs.tolist() == [1.0, 1.0, 1.0, 0.99]
    _, mu, free, refs = update(0.05, 5.0, 1.0, free=True, refs=ones)  # not 0.9999 × 1: stalled
    assert not free and np.isclose(mu, 0.8 * 1.5e-5) and refs.tolist() == list(ones)
    assert update(0.05, 5.0, 1.0, refs=ones)[1:3] == (0.05, False)  # fixed, barrier problem unsolved
    done, mu, free, _ = update(0.05, 0.1, 1.0, refs=ones)  # fixed, solved: Fiacco-McCormick
    assert done and not free and np.isclose(mu, min(0.2 * 0.05, 0.05**1.5))
    _, mu, free, refs = update(0.05, 5.0, 0.5, refs=ones)  # fixed, progress again: free
    assert free and refs[-1] == 0.5
    assert not update(0.05, 5.0, 0.5, phase=1, free=True)[2]  # the Newton phase: monotone
    warm = (-np.inf,) * 4  # a warm start never becomes free
    assert not update(0.05, 5.0, 0.0, refs=warm)[2]
    x0, lo, hi = jnp.array([1.0, 5.0, 5.0, 1.0]), jnp.ones(4), 5 * jnp.ones(4)
    inst, raw0, L0 = alm._instance(hs071(), x0, None, lo, hi, quality)
    cold = alm._init(inst, x0, raw0, L0, None).state
    duals = alm.Duals(jnp.zeros(1), jnp.ones(9), jnp.asarray(10.0), jnp.asarray(1e-6))
    warm_state = alm._init(inst, x0, raw0, L0, duals).state
    assert bool(cold.barrier_free) and np.all(np.asarray(cold.progress_refs) == np.inf)
    assert not bool(warm_state.barrier_free) and np.all(np.asarray(warm_state.progress_refs) == -np.inf)
    monotone_start = duals._replace(barrier=jnp.asarray(0.0), adaptive=jnp.asarray(False))
    cold_monotone = alm._init(inst, x0, raw0, L0, monotone_start).state
    assert not bool(cold_monotone.barrier_free) and np.all(np.asarray(cold_monotone.progress_refs) == -np.inf)


def test_a_start_that_is_not_adaptive_follows_the_monotone_rule_in_the_quality_program():
    """``Duals.adaptive = False`` under ``barrier_rule="quality"``: the iterates of the monotone
    rule's own program (up to rounding: the quality program builds each step as the step of μ = 0
    plus μ times that of a unit barrier), so one program serves both starts of a multi-start;
    an adaptive start of the same program takes another path."""
    x0, lo, hi = jnp.array([1.0, 5.0, 5.0, 1.0]), jnp.ones(4), 5 * jnp.ones(4)
    m_eq, m_G = alm.dual_sizes(hs071(), x0, None)

    def solve(settings, adaptive):
        duals = alm.Duals(*(jnp.asarray(a) for a in alm.cold_duals(m_eq, m_G, adaptive=adaptive)))
        return jax.jit(lambda x0, d: alm.solve(hs071(), x0, None, lo, hi, settings, d))(x0, duals)

    monotone = solve(alm.Settings(), True)
    fixed = solve(alm.Settings(barrier_rule="quality"), False)
    free = solve(alm.Settings(barrier_rule="quality"), True)
    assert int(monotone.status) == int(fixed.status) == int(free.status) == Status.CONVERGED
    assert int(fixed.iterations) == int(monotone.iterations)
    np.testing.assert_allclose(np.asarray(fixed.x), np.asarray(monotone.x), rtol=1e-9)
    assert int(free.iterations) != int(monotone.iterations)
