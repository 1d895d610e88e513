"""How close the solvers' final points are to KKT points (what jaxlift.sensitivity needs).

    python experiments/kkt_check.py --out experiments/results/kkt_check.json

For the paper's task in the small configuration (6 control points, 5 time points), with
``robot_weight`` 0 and 0.01: the batched solver (default settings) and IPOPT (``TIGHT_IPOPT``);
for each, the objective, the unscaled dual residual ‖∇f + J_cᵀν + J_Gᵀz‖∞ at the solver's own
multipliers, the mean |z| (the batched solver divides its dual residual by max(1, mean|z|/100)),
the constraints with the largest z and the norms of their gradients.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path


def constraint_names(problem) -> list[str]:
    """Names of the rows of ``G = [g, lo − x, x − hi]``: the NLP's inequality labels
    (:meth:`~jaxlift.problem.LiftProblem.constraint_labels`), then the bounds."""
    names = problem.constraint_labels()[1]
    n = problem.n_variables
    return names + [f"x[{i}] >= lo" for i in range(n)] + [f"x[{i}] <= hi" for i in range(n)]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxlift import sensitivity as sens
    from jaxlift.lift import solve_tasks
    from jaxlift.problem import LiftProblem, ProblemConfig, make_params
    from jaxlift.runtime import CACHE_DIR, enable_compilation_cache
    from jaxlift.task import paper_task

    enable_compilation_cache(CACHE_DIR)
    task = paper_task()
    record: dict = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores",
        "load_average_start": os.getloadavg(),
        "runs": [],
    }
    for robot_weight in (0.0, 0.01):
        config = ProblemConfig(n_ctrl=6, n_time=5, robot_weight=robot_weight)
        problem, params = LiftProblem(config), make_params(task)
        names = constraint_names(problem)
        linearize = jax.jit(problem.linearize)
        for solver, result in (
            ("alm", solve_tasks([task], config)[0]),
            ("ipopt", sens.solve(task, config)),
        ):
            point = jax.jit(lambda state, p=problem, q=params: sens.kkt_point(p, state, q))(
                result.state._replace(state=None)
            )
            dual = jax.jit(lambda x, nu, z, p=problem, q=params: sens.dual_residual(p, x, nu, z, q))(
                *point[:3]
            )
            _, _, _, _, Jc, Jg = (np.asarray(a) for a in linearize(jnp.asarray(result.x), params))
            z = np.asarray(point.z)
            n = problem.n_variables
            grad_norm = np.concatenate([np.linalg.norm(Jg, axis=1), np.ones(2 * n)])
            top = np.argsort(-z)[:6]
            record["runs"].append(
                {
                    "robot_weight": robot_weight,
                    "solver": solver,
                    "status": result.status,
                    "iterations": result.iterations,
                    "objective": result.objective,
                    "max_violation": result.max_violation,
                    "dual_residual_inf": float(np.abs(np.asarray(dual)).max()),
                    "mean_z": float(z.mean()),
                    "largest_z": [
                        {"constraint": names[i], "z": float(z[i]), "gradient_norm": float(grad_norm[i])}
                        for i in top
                    ],
                }
            )
            print(json.dumps(record["runs"][-1]), flush=True)
    record["load_average_end"] = os.getloadavg()
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
