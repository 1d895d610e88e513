"""Restarts of the batched solver from its own best point vs IPOPT, on 8 tasks (small config).

    python experiments/study_restarts.py [--restarts 3] [--devices 2]

Solves the paper's task and 7 variants (box mass 5-15 kg, goal moved) with IPOPT one by one, then
with the batched solver in one batch, and re-solves ``--restarts`` times from each task's best
point so far (cold duals), as ``solve_tasks(..., restarts=N)`` does; prints each round's
objective / IPOPT's per task and the batch's iterations.  A final warm-started polish (x and duals,
μ₀ = 1e-2, ρ = 10) is printed too.  docs/benchmarks.md, "Solver studies", has the current figure.
"""

from __future__ import annotations

import argparse
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--restarts", type=int, default=3)
    parser.add_argument("--devices", type=int, default=2)
    args = parser.parse_args()
    import jax

    jax.config.update("jax_num_cpu_devices", args.devices)
    import numpy as np

    from jaxlift.lift import solve_tasks, warm_start
    from jaxlift.problem import ProblemConfig
    from jaxlift.runtime import enable_compilation_cache
    from jaxlift.task import paper_variants

    enable_compilation_cache()
    config = ProblemConfig(n_ctrl=6, n_time=5)
    tasks = paper_variants()
    t0 = time.time()
    ipopt = solve_tasks(tasks, config, solver="ipopt")
    print(f"ipopt: {time.time() - t0:.1f} s, statuses {[r.status for r in ipopt]}", flush=True)
    reference = np.array([r.objective for r in ipopt])

    def show(label, results):
        ratio = np.array([r.objective for r in results]) / reference
        iterations = sum(r.iterations for r in results)
        print(label, "objective / IPOPT", np.round(ratio, 3).tolist(), "iterations", iterations, flush=True)
        print("   statuses", [r.status for r in results], flush=True)

    best = solve_tasks(tasks, config)
    show("cold", best)
    for k in range(args.restarts):
        again = solve_tasks(tasks, config, x0=np.stack([r.x for r in best]))
        best = [
            r if (r.converged and r.objective < b.objective) else b for r, b in zip(again, best, strict=True)
        ]
        show(f"best after restart {k + 1} (this round: {sum(r.iterations for r in again)} iterations)", best)
    x0, duals = warm_start(best, barrier=1e-2, penalty_max=10.0)
    show("polish with duals (mu 1e-2, rho 10)", solve_tasks(tasks, config, x0=x0, duals=duals))


if __name__ == "__main__":
    main()
