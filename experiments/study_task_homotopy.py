"""Does a cold solve of an easier task, continued step by step to the task, find a lower optimum
than the cold solve of the task itself?  The paper's task reached from other tasks.

    python experiments/study_task_homotopy.py --steps 4 --out experiments/results/task_homotopy.json

For each start task (default: the corners of bench_continuation.py's 35-lift grid: 6 / 14 kg to
0.62 / 0.78 m) the start is solved cold under the default multi-start, then the box mass and goal
height move to the paper's task's in ``--steps`` equal steps, each solved warm from the step
before (``lift.warm_start``).  Against the paper's task solved cold under the default
multi-start, in the same run.  Prints and writes objectives, iterations and statuses.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument(
        "--from", dest="starts", nargs="+", default=["6,0.78", "6,0.62", "14,0.78", "14,0.62"],
        metavar="MASS,GOAL_Z",
    )
    parser.add_argument("--out", default="experiments/results/task_homotopy.json")
    args = parser.parse_args()

    import jax

    from jaxlift.lift import solve_tasks, warm_start
    from jaxlift.problem import ProblemConfig
    from jaxlift.runtime import ensure
    from jaxlift.task import paper_task

    ensure()
    config, target = ProblemConfig(), paper_task()
    t0 = time.perf_counter()
    cold = solve_tasks([target], config)[0]
    record = {
        "command": "python experiments/study_task_homotopy.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {jax.local_device_count()} CPU devices",
        "cold": {"objective": cold.objective, "iterations": cold.iterations, "status": cold.status,
                 "s": time.perf_counter() - t0},
        "paths": [],
    }
    print(f"the paper's task cold: {cold.objective:.6f}, {cold.iterations} it, {cold.status}", flush=True)
    for text in args.starts:
        mass, goal_z = (float(v) for v in text.split(","))
        t0 = time.perf_counter()
        path = []
        for k in range(args.steps + 1):
            w = k / args.steps
            task = target.replace(
                box_mass=(1 - w) * mass + w * target.box_mass,
                box_goal=(*target.box_goal[:2], (1 - w) * goal_z + w * target.box_goal[2]),
            )
            if k == 0:
                result = solve_tasks([task], config)[0]
            else:
                x0, duals = warm_start([result])
                result = solve_tasks([task], config, x0=x0, duals=duals)[0]
            path.append({"box_mass": task.box_mass, "goal_z": task.box_goal[2], "objective": result.objective,
                         "iterations": result.iterations, "status": result.status})
        end = path[-1]
        record["paths"].append({"from": [mass, goal_z], "s": time.perf_counter() - t0, "steps": path})
        print(
            f"from {mass:g} kg, {goal_z:g} m (start {path[0]['objective']:.4f}, {path[0]['iterations']} it): "
            f"the paper's task {end['objective']:.6f} ({end['objective'] / cold.objective:.3f} × cold), "
            f"{sum(p['iterations'] for p in path[1:])} warm iterations, {end['status']}",
            flush=True,
        )
        Path(args.out).write_text(json.dumps(record, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
