"""The batched solver's settings on the 8 tasks of study_restarts.py (small configuration):
iterations per task, statuses and objective / IPOPT's, one line per settings string.

    python experiments/study_settings.py "shrink=0.25" "shrink=0.75" "barrier_init=0.01"

Each argument is keyword arguments of ``jaxlift.solvers.alm.Settings``; IPOPT is solved once
first (its iterations are printed too).  Iterations do not depend on the machine's load.
docs/benchmarks.md, "Solver studies", has the current figure.
"""

from __future__ import annotations

import argparse
import ast


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("settings", nargs="+", help='e.g. "shrink=0.5, barrier_init=0.01"')
    args = parser.parse_args()
    import numpy as np

    from jaxlift.lift import solve_tasks
    from jaxlift.problem import ProblemConfig
    from jaxlift.runtime import enable_compilation_cache
    from jaxlift.solvers.alm import Settings
    from jaxlift.task import paper_variants

    enable_compilation_cache()
    config = ProblemConfig(n_ctrl=6, n_time=5)
    tasks = paper_variants()
    ipopt = solve_tasks(tasks, config, solver="ipopt")
    reference = np.array([r.objective for r in ipopt])
    print("ipopt iterations", [r.iterations for r in ipopt], "total", sum(r.iterations for r in ipopt))
    for text in args.settings:
        kwargs = {k.strip(): ast.literal_eval(v.strip()) for k, v in (i.split("=") for i in text.split(","))}
        results = solve_tasks(tasks, config, settings=Settings(**kwargs))
        ratio = np.array([r.objective for r in results]) / reference
        print(
            kwargs,
            [r.status for r in results],
            "iterations",
            [r.iterations for r in results],
            "total",
            sum(r.iterations for r in results),
            "objective / IPOPT",
            np.round(ratio, 4).tolist(),
            flush=True,
        )


if __name__ == "__main__":
    main()
