"""Two solvers started from each other's optimum: is the gap between them the solver or the basin?

    jaxlift build-db --grid experiments/grids/human_robot15.toml --seeds 4 --polish --out /tmp/hr15.h5
    python experiments/study_cross_start.py --db /tmp/hr15.h5 --out experiments/results/cross_start.json

The paper's task in the configuration of ``--db`` (a grid that holds it, default the
``human_robot`` objective's 15-lift grid): IPOPT cold; the batched solver warm from IPOPT's
optimum (its x and multipliers, ρ = 10, μ = :data:`jaxlift.lift.WARM_BARRIER` — a point the
batched solver accepts at once is a KKT point of its NLP too); IPOPT from the database's lift of
the task (its x: IPOPT's duals start cold); the database's lift itself.  Prints and writes
``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from provenance import provenance


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--db", required=True, help="a database that holds the paper's task")
    parser.add_argument("--out", default="experiments/results/cross_start.json")
    args = parser.parse_args()

    from jaxlift.database import LiftDB
    from jaxlift.lift import WARM_BARRIER, solve_tasks, starting_points
    from jaxlift.runtime import ensure
    from jaxlift.solvers import alm
    from jaxlift.task import paper_task

    ensure()
    db, task = LiftDB(args.db), paper_task()
    rows, distance = db.nearest(task, k=1)
    if distance[0] > 1e-9:
        raise SystemExit(f"{args.db} does not hold the paper's task (nearest lift at {distance[0]:.3g})")
    stored = db.lift(int(rows[0]))
    runs = {}

    def record(name, lift, seconds=None):
        runs[name] = {"objective": lift.objective, "iterations": int(lift.iterations), "status": lift.status,
                      "seconds": seconds}
        print(f"{name}: {runs[name]}", flush=True)

    record("database", stored)
    t0 = time.perf_counter()
    ipopt = solve_tasks([task], db.config, solver="ipopt")[0]
    record("ipopt_cold", ipopt, time.perf_counter() - t0)
    x0, _ = starting_points([task], db.config, [ipopt])
    state = ipopt.state
    duals = alm.Duals(
        np.asarray(state.lam)[None].copy(), np.asarray(state.z)[None].copy(), np.array([10.0]),
        np.array([WARM_BARRIER]), np.zeros(1, bool),
    )
    t0 = time.perf_counter()
    record("alm_from_ipopt", solve_tasks([task], db.config, x0=x0, duals=duals)[0], time.perf_counter() - t0)
    x0, _ = starting_points([task], db.config, [stored])
    t0 = time.perf_counter()
    record("ipopt_from_database", solve_tasks([task], db.config, solver="ipopt", x0=x0)[0],
           time.perf_counter() - t0)
    out = {
        **provenance(),
        "config": repr(db.config),
        "runs": runs,
    }
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
