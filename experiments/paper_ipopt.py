"""IPOPT on the paper's task, its time split into the callbacks (our JAX derivatives) and its own
work: shared by ``bench_solve.py`` and ``study_ratio_bound.py`` (import it after JAX's flags are
set: it sets none)."""

from __future__ import annotations

import jax
import numpy as np

from jaxlift.problem import LiftProblem, make_params
from jaxlift.solvers.ipopt import solve_ipopt, status_label
from jaxlift.task import paper_task


def ipopt_breakdown(config) -> dict:
    """IPOPT on the paper's task (compiled before): its solve time, iterations, and the share
    spent in its callbacks (our JAX derivatives, ``IpoptStats.callback_time_s``) — the part a
    faster derivative would speed up for IPOPT as much as for the batched solver."""
    problem = LiftProblem(config)
    params = make_params(paper_task())
    x0 = np.asarray(jax.jit(problem.initial_guess)(params))
    run = solve_ipopt(problem.solver_functions(), params, x0, *problem.bounds(params))
    stats, iterations = run.state, int(run.iterations)
    return {
        "status": status_label(run),
        "iterations": iterations,
        "solve_s": stats.solve_time_s,
        "callback_s": stats.callback_time_s,
        "ms_per_iteration": 1e3 * stats.solve_time_s / iterations,
        "callback_ms_per_iteration": 1e3 * stats.callback_time_s / iterations,
    }
