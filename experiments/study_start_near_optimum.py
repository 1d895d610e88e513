"""Does a cold solve converge from a start near an optimum?  The batched solver (one start, cold
duals) from points on the segment between the inverse-kinematics guess and IPOPT's optimum of
the same task: x0 = guess + a · (IPOPT's x − guess) for each fraction a.

    python experiments/study_start_near_optimum.py --config experiments/grids/human_robot.toml \\
        --pick 0 4 --out experiments/results/start_near_optimum_human_robot.json

A solver whose cold start is robust converges from every a (at IPOPT's optimum, a = 1, in a few
iterations); the paper's variants by index (``--pick``), the default configuration unless
``--config`` names another.  Prints per fraction the objectives, statuses and iterations.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from provenance import provenance


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--config", help="a config file ([problem]; default: the default configuration)")
    parser.add_argument("--pick", type=int, nargs="+", default=[0, 4], help="paper variants by index")
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 0.9, 1.0])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from jaxlift.grid import load_grid
    from jaxlift.lift import SINGLE_START, _inputs, solve_tasks
    from jaxlift.problem import ProblemConfig
    from jaxlift.runtime import ensure
    from jaxlift.task import paper_variants

    ensure()
    config = load_grid(args.config).config if args.config else ProblemConfig()
    tasks = [paper_variants()[i] for i in args.pick]
    ipopt = solve_tasks(tasks, config, solver="ipopt")
    _, _, _, _, guess, _ = _inputs(tasks, config)
    optimum = np.stack([r.x for r in ipopt])
    record = {
        **provenance(),
        "config": str(config),
        "tasks": args.pick,
        "ipopt": {"objectives": [r.objective for r in ipopt], "statuses": [r.status for r in ipopt]},
        "rows": [],
    }
    print("ipopt:", " ".join(f"{r.objective:.5f} ({r.status})" for r in ipopt), flush=True)
    for a in args.fractions:
        results = solve_tasks(tasks, config, x0=(1 - a) * guess + a * optimum, multi_start=SINGLE_START)
        row = {
            "fraction": a,
            "objectives": [r.objective for r in results],
            "statuses": [r.status for r in results],
            "iterations": [int(r.iterations) for r in results],
        }
        record["rows"].append(row)
        each = zip(row["objectives"], row["statuses"], row["iterations"], strict=True)
        print(f"a = {a:g}: " + " ".join(f"{o:.5f} ({s}, {i})" for o, s, i in each), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
