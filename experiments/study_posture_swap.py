"""Which part of the start decides the optimum?  IPOPT solves each task from the initial guess;
then the batched solver (one start) and IPOPT start from the guess with one agent's control points
replaced by IPOPT's optimum's — the robot's, the human's, or both — the rest (the other agent, the
box, the human's wrench) the guess's; objective / IPOPT's from the guess, per task.

    python experiments/study_posture_swap.py --config experiments/grids/human_robot.toml \
        --pick 25 0 27 8 --out experiments/results/posture_swap_human_robot.json

``--pick``: tasks of ``grids/bench64.toml`` (default: the four where the default multi-start was
farthest above IPOPT under ``human_robot``, ``experiments/results/optimum_human_robot_bench64.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from provenance import provenance

PARTS = {"robot": (1,), "human": (0,), "human and robot": (0, 1)}


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--config", type=Path, default=None, help="a TOML [problem] (default: the default)")
    parser.add_argument("--pick", type=int, nargs="*", default=[25, 0, 27, 8])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    import jaxlift.runtime

    jaxlift.runtime.ensure()
    from jaxlift.grid import load_grid, load_problem_config
    from jaxlift.lift import SINGLE_START, _inputs, solve_tasks
    from jaxlift.problem import ProblemConfig

    config = load_problem_config(args.config) if args.config else ProblemConfig()
    grid = load_grid(Path(__file__).parent / "grids" / "bench64.toml").tasks()
    tasks = [grid[i] for i in args.pick]
    problem, _, params, _, x0, _ = _inputs(tasks, config)
    ipopt = solve_tasks(tasks, config, solver="ipopt")
    reference = np.array([r.objective for r in ipopt])

    def swapped(k, parts):
        guess, optimum = list(problem.unpack(x0[k], params[k])), problem.unpack(ipopt[k].x, params[k])
        for part in parts:
            guess[part] = optimum[part]
        return np.asarray(problem.pack(*guess))

    def summary(results):
        return [{"status": r.status, "iterations": int(r.iterations), "ratio": float(r.objective / o)}
                for r, o in zip(results, reference, strict=True)]

    record = {**provenance(), "config": str(config), "tasks": args.pick,
              "ipopt": [{"status": r.status, "iterations": int(r.iterations), "objective": float(r.objective)}
                        for r in ipopt],
              "swaps": {}}
    for name, parts in PARTS.items():
        x_start = np.stack([swapped(k, parts) for k in range(len(tasks))])
        ours = summary(solve_tasks(tasks, config, x0=x_start, multi_start=SINGLE_START))
        theirs = summary(solve_tasks(tasks, config, x0=x_start, solver="ipopt"))
        record["swaps"][name] = {"alm": ours, "ipopt": theirs}
        for solver, rows in (("alm, one start", ours), ("ipopt", theirs)):
            cells = ", ".join(f"{r['ratio']:.3f} ({r['status']}, {r['iterations']} it)" for r in rows)
            print(f"IPOPT's {name}, the rest the guess's; {solver}: {cells}", flush=True)
    if args.out:
        args.out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
