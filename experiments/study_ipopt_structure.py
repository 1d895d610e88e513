"""IPOPT given the nonzero pattern of the Jacobian and Hessian vs every entry
(the throughput comparison's baseline).

``jaxlift.solvers.ipopt.solve_ipopt`` gives IPOPT the pattern by default (``structure="sparse"``);
before, it handed over every entry (``"dense"``).  This solves the paper's task and the first
``N - 1`` of bench_solve's seeded tasks both ways, the two alternating task by task (which goes
first alternates too), in one process whose thread pools have one thread (as the command line),
and records per task: iterations, solve time, objective, status; and the pattern's density.

    python experiments/study_ipopt_structure.py 16 --out experiments/results/ipopt_structure.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
from datetime import date
from pathlib import Path

from jaxlift.runtime import start_cpu_backend

start_cpu_backend()  # thread pools of one thread, as the CLI

import jax  # noqa: E402
from bench_solve import varied_tasks  # noqa: E402

from jaxlift.lift import _inputs, _nlp  # noqa: E402
from jaxlift.problem import ProblemConfig  # noqa: E402
from jaxlift.solvers.ipopt import _compiled, _sparsity, solve_ipopt, status_label  # noqa: E402
from jaxlift.task import paper_task  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", type=int, help="the paper's task and this many minus one seeded tasks")
    parser.add_argument("--n-ctrl", type=int, default=8)
    parser.add_argument("--n-time", type=int, default=11)
    parser.add_argument("--out", default="experiments/results/ipopt_structure.json")
    args = parser.parse_args()
    config = ProblemConfig(n_ctrl=args.n_ctrl, n_time=args.n_time)
    problem, _, params, _, starts, bounds = _inputs([paper_task()] + varied_tasks(args.tasks - 1), config)
    nlp = _nlp(config, problem)
    n, m = problem.n_variables, problem.n_eq + problem.n_ineq
    fns, _ = _compiled(nlp, True, n, problem.n_eq)
    jac_rows, _, hess_index = _sparsity(fns, params[0], starts[0], m, True)
    record = {
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}",
        "jax": jax.__version__,
        "config": {"n_ctrl": args.n_ctrl, "n_time": args.n_time},
        "jacobian_nonzeros": [int(jac_rows.size), n * m],
        "hessian_nonzeros": [int(hess_index.size), n * (n + 1) // 2],
        "tasks": [],
    }
    solve_ipopt(nlp, params[0], starts[0], *bounds[0], max_iter=2)  # compile the derivatives
    for k, (p, x0, b) in enumerate(zip(params, starts, bounds, strict=True)):
        row = {}
        for structure in ("dense", "sparse") if k % 2 == 0 else ("sparse", "dense"):
            r = solve_ipopt(nlp, p, x0, *b, structure=structure)
            iterations = int(r.iterations)
            row[structure] = {
                "status": status_label(r),
                "iterations": iterations,
                "solve_s": r.state.solve_time_s,
                "objective": float(r.objective),
                "ms_per_iteration": 1e3 * r.state.solve_time_s / max(iterations, 1),
            }
        record["tasks"].append(row)
        print(k, row, flush=True)
    summary = {}
    for structure in ("dense", "sparse"):
        rows = [t[structure] for t in record["tasks"]]
        summary[structure] = {
            "converged": sum(r["status"] == "converged" for r in rows),
            "solve_s_total": sum(r["solve_s"] for r in rows),
            "iterations_median": statistics.median(r["iterations"] for r in rows),
            "ms_per_iteration_median": statistics.median(r["ms_per_iteration"] for r in rows),
        }
    runs = record["tasks"]
    per_iteration = [t["dense"]["ms_per_iteration"] / t["sparse"]["ms_per_iteration"] for t in runs]
    summary["dense_over_sparse"] = {
        "solve_s_total": summary["dense"]["solve_s_total"] / summary["sparse"]["solve_s_total"],
        "ms_per_iteration_median": statistics.median(per_iteration),
        "same_iterations": sum(t["dense"]["iterations"] == t["sparse"]["iterations"] for t in runs),
        "objective_ratio_sparse_over_dense": [
            r["sparse"]["objective"] / r["dense"]["objective"] for r in runs
        ],
    }
    record["summary"] = summary
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=1))
    print(json.dumps({k: v for k, v in summary.items()}, indent=1))


if __name__ == "__main__":
    main()
