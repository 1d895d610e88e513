"""From the same starts, does IPOPT land lower than the batched solver?  IPOPT solved from each of
the default multi-start's starts (under ``human_robot``: the guess and eight robot postures) on
chosen bench64 tasks, beside our solver's lifts of the same starts recorded by
``study_starts.py`` (its per-kind rows, not solved again): per start the two objectives, and per
task the best of the nine each way against IPOPT's one start from the guess.

    python experiments/study_same_starts.py --config experiments/grids/human_robot.toml \\
        --tasks 8 11 20 23 27 41 47 49 59 \\
        --ours experiments/results/starts_human_robot_bench64.json \\
            experiments/results/starts_human_robot_bench64_more.json \\
        --out experiments/results/same_starts_human_robot.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from provenance import provenance
from study_starts import best_of, runs, starts

KINDS = ["monotone:guess"] + [f"monotone:turned {k}" for k in range(1, 9)]


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--config", type=Path, default=None, help="a TOML [problem] (default: the default)")
    parser.add_argument("--tasks", type=int, nargs="+", required=True, help="indices into bench64's tasks")
    parser.add_argument("--ours", type=Path, nargs="+", required=True, help="study_starts.py --out files")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    import jaxlift.runtime

    jaxlift.runtime.ensure()
    from jaxlift.grid import load_grid, load_problem_config
    from jaxlift.lift import SINGLE_START, _inputs, rank, solve_tasks
    from jaxlift.problem import ProblemConfig

    ours, ipopt = runs(args.ours)
    ipopt_guess = ipopt["objectives"]
    config = load_problem_config(args.config) if args.config else ProblemConfig()
    tasks = [load_grid(Path(__file__).parent / "grids" / "bench64.toml").tasks()[i] for i in args.tasks]
    problem, _, _, _, x0, bounds = _inputs(tasks, config)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    theirs = {}
    for kind in KINDS:
        _, x_start = starts(kind, x0, lo, hi, problem)
        results = solve_tasks(tasks, config, x0=x_start, solver="ipopt", multi_start=SINGLE_START)
        objectives = [float(r.objective) for r in results]
        theirs[kind] = {"rank": [rank(r) for r in results], "objective": objectives}
        converged = sum(r > 0 for r in theirs[kind]["rank"])
        print(f"ipopt {kind}: {converged} of {len(tasks)} converged", flush=True)
    rows = []
    for j, i in enumerate(args.tasks):
        mine = best_of([{k: ours[m][k][i] for k in ("rank", "objective")} for m in KINDS])
        best = best_of([{k: theirs[m][k][j] for k in ("rank", "objective")} for m in KINDS])
        per_start = [
            ours[m]["objective"][i] / theirs[m]["objective"][j]
            if ours[m]["rank"][i] > 0 and theirs[m]["rank"][j] > 0 else None
            for m in KINDS
        ]
        row = {
            "task": i,
            "ours_best_over_ipopt_guess": mine["objective"] / ipopt_guess[i],
            "ipopt_best_over_ipopt_guess": best["objective"] / ipopt_guess[i],
            "ours_best_over_ipopt_best": mine["objective"] / best["objective"],
            "per_start_ours_over_ipopt": per_start,
        }
        rows.append(row)
        shown = ", ".join("—" if r is None else f"{r:.3f}" for r in per_start)
        print(
            f"task {i}: best of nine / IPOPT's guess: ours {row['ours_best_over_ipopt_guess']:.4f}, IPOPT "
            f"{row['ipopt_best_over_ipopt_guess']:.4f}; "
            f"ours / IPOPT's best {row['ours_best_over_ipopt_best']:.4f}; "
            f"per start ours / IPOPT: {shown}",
            flush=True,
        )
    if args.out:
        args.out.write_text(json.dumps({**provenance(), "config": str(config), "kinds": KINDS,
                                        "ipopt": theirs, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
