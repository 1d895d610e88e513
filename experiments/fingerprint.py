"""The solver's numbers on fixed tasks, to show that a change of code left the arithmetic alone.

For each task: status, iterations, objective (all 17 digits), violation and a hash of the
solution's bytes, on the paper's task (default configuration, batched solver) and, with
``--bench64``, the 64 lifts of ``experiments/grids/bench64.toml`` (its own configuration), one
batch; ``--ipopt`` adds IPOPT on the paper's task.  Thread pools of one thread, as the CLI.
Compare two checkouts by running the script from each, in one shell line, and diffing the JSON:

    python experiments/fingerprint.py --bench64 --ipopt --out /tmp/after.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import statistics
import time
from datetime import date
from pathlib import Path

from jaxlift.runtime import enable_compilation_cache, start_cpu_backend, xla_cpu_flags

xla_cpu_flags()
start_cpu_backend()
enable_compilation_cache()

import numpy as np  # noqa: E402

from jaxlift.grid import load_grid  # noqa: E402
from jaxlift.lift import solve_tasks  # noqa: E402
from jaxlift.problem import ProblemConfig  # noqa: E402
from jaxlift.task import paper_task  # noqa: E402

BENCH64 = Path(__file__).parent / "grids" / "bench64.toml"


def _row(result) -> dict:
    return {
        "status": result.status,
        "iterations": int(result.iterations),
        "objective": repr(float(result.objective)),
        "violation": float(result.max_violation),
        "x_sha1": hashlib.sha1(np.ascontiguousarray(result.x, dtype=np.float64).tobytes()).hexdigest()[:12],
        "solve_s": round(float(result.solve_time_s), 3),
    }


def _run(name: str, tasks, config, solver: str = "alm") -> dict:
    start = time.perf_counter()
    results = solve_tasks(tasks, config, solver=solver)
    wall = time.perf_counter() - start
    rows = [_row(r) for r in results]
    return {
        "name": name,
        "solver": solver,
        "wall_s": round(wall, 2),
        "median_iterations": statistics.median(r["iterations"] for r in rows),
        "sum_objective": repr(float(sum(float(r["objective"]) for r in rows))),
        "lifts": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench64", action="store_true", help="also the 64-task benchmark grid")
    parser.add_argument("--ipopt", action="store_true", help="also IPOPT on the paper's task")
    parser.add_argument("--out", type=Path, help="write the JSON here")
    args = parser.parse_args()
    runs = [_run("paper", [paper_task()], ProblemConfig())]
    if args.ipopt:
        runs.append(_run("paper", [paper_task()], ProblemConfig(), solver="ipopt"))
    if args.bench64:
        grid = load_grid(BENCH64)
        runs.append(_run("bench64", grid.tasks(), grid.config))
    machine = platform.processor() or platform.machine()
    report = {"date": date.today().isoformat(), "machine": machine, "runs": runs}
    for run in runs:
        print(
            f"{run['name']:8s} {run['solver']:5s} {len(run['lifts']):3d} lifts  {run['wall_s']:7.2f} s  "
            f"median {run['median_iterations']} it  sum objective {run['sum_objective']}"
        )
    if args.out:
        args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
