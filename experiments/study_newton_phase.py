"""The batched solver with and without its Newton phase on the equalities.

Solves the paper's task followed by the first ``--tasks`` − 1 of bench_solve's seeded tasks in one
batch on 2 CPU devices, once per variant of ``alm.Settings`` (``VARIANTS``: the default, the
Newton phase without its second-order correction, and the augmented Lagrangian alone with
``newton_barrier=None``), and prints per variant the iteration
sum and median, the statuses, and the objectives against IPOPT's from a bench_solve results file
(the paper's task first, then its 64 tasks).  Iterations do not depend on the machine's load.

    python experiments/study_newton_phase.py --tasks 65 \
        --reference experiments/results/solve_default_e11cf14.json --paper-reference 0.14703

Scratch runs of the same kind chose the phase's defaults (docs/design.md, "Solving lifts";
figures: docs/benchmarks.md, "Solver studies").
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from bench_solve import varied_tasks  # sets XLA's flags (one device per core) and thread pools

from jaxlift.lift import solve_tasks
from jaxlift.problem import ProblemConfig
from jaxlift.solvers import alm
from jaxlift.task import paper_task

VARIANTS = {
    "newton phase (default)": {},
    "newton phase without the second-order correction": {"second_order_correction": False},
    "augmented Lagrangian alone": {"newton_barrier": None},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=65, help="the paper's task + this many − 1 seeded ones")
    parser.add_argument("--n-ctrl", type=int, default=8)
    parser.add_argument("--n-time", type=int, default=11)
    parser.add_argument("--reference", type=Path, required=True, help="bench_solve JSON with an IPOPT row")
    parser.add_argument("--paper-reference", type=float, required=True, help="IPOPT's on the paper's task")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    reference = json.loads(args.reference.read_text())
    ipopt = next(r for r in reference["rows"] if r["solver"] == "ipopt")["objective"]
    references = [args.paper_reference, *ipopt][: args.tasks]
    tasks = ([paper_task(), *varied_tasks(64)])[: args.tasks]
    config = ProblemConfig(n_ctrl=args.n_ctrl, n_time=args.n_time)
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "tasks": args.tasks, "variants": {}}
    for name, overrides in VARIANTS.items():
        t0 = time.perf_counter()
        results = solve_tasks(tasks, config, settings=alm.Settings(**overrides))
        wall = time.perf_counter() - t0
        iterations = [int(r.iterations) for r in results]
        ratios = [float(r.objective) / ref for r, ref in zip(results, references, strict=True)]
        statuses = [r.status for r in results]
        row = {
            "settings": overrides,
            "iterations": iterations,
            "iterations_sum": sum(iterations),
            "iterations_median": statistics.median(iterations),
            "statuses": {s: statuses.count(s) for s in sorted(set(statuses))},
            "objective_over_ipopt": ratios,
            "wall_s_with_compile": wall,
            "compile_s": results[0].compile_time_s,
        }
        out["variants"][name] = row
        within = sum(abs(r - 1) < 0.01 for r in ratios)
        print(
            f"{name}: {row['iterations_sum']} iterations (median {row['iterations_median']}), "
            f"{row['statuses']}, objective / IPOPT's median {statistics.median(ratios):.4f} "
            f"({min(ratios):.3f}-{max(ratios):.3f}), {within} within 1 %; "
            f"{wall:.0f} s with a {row['compile_s']:.0f} s compile",
            flush=True,
        )
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
