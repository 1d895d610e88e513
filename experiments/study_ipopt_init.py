"""IPOPT's own initial multipliers as a basin selector: the paper's task and its 7 variants under
IPOPT's default start and three other documented choices of its initial multipliers.

    python experiments/study_ipopt_init.py --config experiments/grids/human_robot.toml \\
        --out experiments/results/ipopt_init_human_robot.json

Options per row (IPOPT's names): the defaults (bound multipliers 1, equality multipliers by
least squares); ``bound_mult_init_val = 10`` (the bound multipliers μ₀ / s₀ = 0.1 / 0.01 our
batched solver starts from); ``bound_mult_init_method = "mu-based"``; ``constr_mult_init_max
= 0`` (equality multipliers 0, as ours).  Prints each row's objectives and iterations and the
ratio to the defaults' row; writes ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from provenance import provenance

ROWS = (
    {},
    {"bound_mult_init_val": 10.0},
    {"bound_mult_init_method": "mu-based"},
    {"constr_mult_init_max": 0.0},
)


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--config", help="a config file ([problem]; default: the default configuration)")
    parser.add_argument("--out", default="experiments/results/ipopt_init_human_robot.json")
    args = parser.parse_args()

    from jaxlift.grid import load_grid
    from jaxlift.lift import solve_tasks
    from jaxlift.problem import ProblemConfig
    from jaxlift.runtime import ensure
    from jaxlift.task import paper_variants

    ensure()
    config = load_grid(args.config).config if args.config else ProblemConfig()
    tasks = paper_variants()
    rows = []
    for options in ROWS:
        t0 = time.perf_counter()
        results = solve_tasks(tasks, config, solver="ipopt", ipopt_options={"options": options})
        rows.append({
            "options": options,
            "objectives": [r.objective for r in results],
            "iterations": [int(r.iterations) for r in results],
            "statuses": [r.status for r in results],
            "wall_s": time.perf_counter() - t0,
        })
        ratio = np.array(rows[-1]["objectives"]) / rows[0]["objectives"]
        rows[-1]["over_defaults"] = ratio.tolist()
        print(options or "defaults", np.round(rows[-1]["objectives"], 5).tolist(), rows[-1]["iterations"],
              f"/ defaults {ratio.min():.3f} / {np.median(ratio):.3f} / {ratio.max():.3f}", flush=True)
    best = np.min([row["objectives"] for row in rows], axis=0)
    out = {
        **provenance(),
        "config": repr(config),
        "rows": rows,
        "best_of_rows": best.tolist(),
    }
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
