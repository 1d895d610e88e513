"""Warm-start settings (``jaxlift.lift.warm_start``'s barrier μ and penalty cap) on held-out tasks
of a built database: iterations, statuses and objective / cold, one line per setting.

    jaxlift build-db --grid experiments/grids/bench64.toml --out /tmp/build64.h5   # builds it
    python experiments/study_warm_start.py --db /tmp/build64.h5 --seed 1 "1e-6,10" "1e-8,10"
    python experiments/study_warm_start.py --large-shape 7 5 --db LARGE.h5 --no-cold "1e-6,10" "1e-8,10"

The held-out tasks are drawn as bench_build.py draws them (``--seed 1`` gives its 16), or with
``--large-shape`` as bench_continuation.py draws them inside its large grid (LARGE.h5: that
grid's database, e.g. bench_continuation.py's polished continuation build); each is solved cold
(under the default multi-start; ``--no-cold``: objectives over the first setting's instead) and
from its nearest stored lift's variables and duals (certified where the database has any), all in
batches of 16 over 2 CPU devices.  Iterations do not depend on the machine's load.
docs/benchmarks.md, "A build and warm starts", has the current figure.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def held_out_tasks(grid, count: int, seed: int):
    """``count`` tasks drawn uniformly inside the grid's ranges of mass, duration, start and goal."""
    import numpy as np

    rng = np.random.default_rng(seed)
    tasks = grid.tasks()
    lo = {name: min(getattr(t, name) for t in tasks) for name in ("box_mass", "duration")}
    hi = {name: max(getattr(t, name) for t in tasks) for name in ("box_mass", "duration")}
    start = np.array([t.box_start for t in tasks])
    goal = np.array([t.box_goal for t in tasks])
    return [
        tasks[0].replace(
            box_mass=float(rng.uniform(lo["box_mass"], hi["box_mass"])),
            duration=float(rng.uniform(lo["duration"], hi["duration"])),
            box_start=tuple(rng.uniform(start.min(0), start.max(0))),
            box_goal=tuple(rng.uniform(goal.min(0), goal.max(0))),
        )
        for _ in range(count)
    ]


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("settings", nargs="+", help='"BARRIER,PENALTY_MAX", e.g. "1e-6,10"')
    parser.add_argument("--db", required=True)
    parser.add_argument("--grid", default="experiments/grids/bench64.toml")
    parser.add_argument("--large-shape", type=int, nargs=2, metavar=("MASSES", "HEIGHTS"))
    parser.add_argument("--no-cold", action="store_true", help="objectives over the first setting's")
    parser.add_argument("--held-out", type=int, default=16)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--devices", type=int, default=2)
    args = parser.parse_args()
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
    )
    import numpy as np

    from jaxlift.database import LiftDB
    from jaxlift.grid import grid_from_dict, load_grid
    from jaxlift.lift import solve_tasks, warm_start
    from jaxlift.runtime import enable_compilation_cache

    enable_compilation_cache()
    if args.large_shape:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_continuation import held_out, large_grid

        grid = grid_from_dict(large_grid(*args.large_shape), "large grid")
        tasks = held_out(grid, args.held_out, args.seed)
    else:
        grid = load_grid(args.grid)
        tasks = held_out_tasks(grid, args.held_out, args.seed)
    db = LiftDB(args.db)
    # the nearest the solver converged on (a configuration whose lifts are never certified, as 6 / 5)
    indices, _ = db.nearest(tasks, converged_only=bool(db.converged.any()))
    lifts = [db.lift(int(i)) for i in indices[:, 0]]
    reference, against = None, "first" if args.no_cold else "cold"
    if not args.no_cold:
        cold = solve_tasks(tasks, grid.config)
        reference = np.array([r.objective for r in cold])
        certified = sum(r.converged for r in cold)
        print("cold: iterations", sum(r.iterations for r in cold), "certified", certified)
    for text in args.settings:
        barrier, penalty_max = (float(v) for v in text.split(","))
        x0, duals = warm_start(lifts, barrier=barrier, penalty_max=penalty_max)
        results = solve_tasks(tasks, grid.config, x0=x0, duals=duals)
        iterations = [r.iterations for r in results]
        objective = np.array([r.objective for r in results])
        reference = objective if reference is None else reference
        ratio = objective / reference
        print(
            f"barrier {barrier:g}, penalty_max {penalty_max:g}: iterations {sum(iterations)} "
            f"(median {np.median(iterations)}, max {max(iterations)}), "
            f"certified {sum(r.converged for r in results)}, "
            f"objective / {against} median {np.median(ratio):.5f} range {ratio.min():.5f}-{ratio.max():.5f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
