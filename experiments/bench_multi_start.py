"""What the default multi-start costs: the monotone rule's own program against the quality rule's
program running the same (not adaptive) start, and the multi-starts (every start in that one
program) against the single start, side by side in one process, on the paper's task and its 7
variants at the default configuration; then one task (``jaxlift solve``'s case), whose starts
share the CPU devices.

    python experiments/bench_multi_start.py --repeats 3 --out experiments/results/multi_start.json

Per case: the median wall time over ``--repeats`` runs (compiles before, not timed), the summed
iterations and seconds per iteration.  Both programs must be compiled once (a few minutes each on
2 cores; the persistent cache keeps them).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from datetime import date
from pathlib import Path
from types import SimpleNamespace


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from jaxlift.runtime import ensure

    ensure()  # the CLI's process set-up (thread pools, XLA flags) before anything starts JAX
    import jax
    import numpy as np

    from jaxlift.lift import (
        MULTI_START,
        SINGLE_START,
        MultiStart,
        solve_in_own_program,
        solve_tasks,
    )
    from jaxlift.problem import ProblemConfig
    from jaxlift.solvers.alm import Settings
    from jaxlift.task import paper_variants

    config = ProblemConfig()
    tasks = paper_variants()

    def monotone_program(ts):
        """One start in the monotone rule's own program (solve_tasks runs it in the quality one)."""
        states = solve_in_own_program(ts, config, Settings())
        pairs = zip(np.asarray(states.iterations), np.asarray(states.objective), strict=True)
        return [SimpleNamespace(iterations=i, objective=o) for i, o in pairs]

    cases = {
        "single start, the monotone rule's program": monotone_program,
        "single start, the quality rule's program (not adaptive: solve_tasks' one start)": (
            lambda ts: solve_tasks(ts, config, multi_start=SINGLE_START)
        ),
        "two starts (monotone + quality), one program": lambda ts: solve_tasks(
            ts, config, multi_start=MultiStart(("quality",), 0)
        ),
        "multi-start (default: 4 starts), one program": lambda ts: solve_tasks(
            ts, config, multi_start=MULTI_START
        ),
    }
    rows = []
    for group, ts in (("8 tasks", tasks), ("1 task", tasks[:1])):
        for name, run in cases.items():
            run(ts)  # compiles (or loads from the cache) and warms up
            walls, iterations = [], None
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                results = run(ts)
                walls.append(time.perf_counter() - t0)
                iterations = sum(int(r.iterations) for r in results)
            wall = statistics.median(walls)
            row = {"tasks": group, "case": name, "wall_s": wall, "walls_s": walls, "iterations": iterations,
                   "ms_per_iteration": 1e3 * wall / iterations,
                   "objectives": [float(r.objective) for r in results]}
            rows.append(row)
            print(f"{group}, {name}: {wall:.2f} s median wall, {iterations} iterations, "
                  f"{row['ms_per_iteration']:.1f} ms per iteration (wall / iterations)", flush=True)
    if args.out:
        meta = {"date": date.today().isoformat(), "machine": platform.machine(),
                "devices": len(jax.local_devices()), "repeats": args.repeats}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
