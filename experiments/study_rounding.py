"""Which optimum a solve ends in, when its start moves by rounding-sized amounts: IPOPT and the
batched solver (one start) from the inverse-kinematics guess and from copies of it moved by
``size`` × each variable's range (at most 1) along a few fixed pseudo-random directions
(:func:`jaxlift.lift.perturbed_guess`, seeds 101, 102, ...).

    python experiments/study_rounding.py --sizes 1e-12 1e-9 1e-6 --draws 3 \\
        --out experiments/results/rounding_ipopt_variants.json

The paper's task and its 7 variants (``--tasks variants``) or tasks of bench64 (``--tasks
bench64 --pick 33 ...``), the default configuration unless ``--config`` names another.  Per
solver and task: each start's objective, iterations and whether it converged, and the spread
max / min of the converged starts' objectives.
A reference that moves by percent under a start moved by 1e-12 is one draw among the NLP's local
optima, not a bound.  ``--no-alm``: IPOPT only; ``--no-ipopt``: the batched solver only.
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
    parser.add_argument("--tasks", choices=["variants", "bench64"], default="variants")
    parser.add_argument("--pick", type=int, nargs="*", default=None, help="only these task indices")
    parser.add_argument("--config", help="a config file ([problem]; default: the default configuration)")
    parser.add_argument("--sizes", type=float, nargs="+", default=[1e-12, 1e-9, 1e-6])
    parser.add_argument("--draws", type=int, default=3, help="directions per size")
    parser.add_argument("--no-alm", action="store_true", help="IPOPT only")
    parser.add_argument("--no-ipopt", action="store_true", help="the batched solver only")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from jaxlift.grid import load_grid
    from jaxlift.lift import SINGLE_START, _inputs, perturbed_guess, solve_tasks
    from jaxlift.problem import ProblemConfig
    from jaxlift.runtime import ensure
    from jaxlift.task import paper_variants

    ensure()
    config = load_grid(args.config).config if args.config else ProblemConfig()
    if args.tasks == "variants":
        tasks = paper_variants()
    else:
        tasks = load_grid(Path(__file__).parent / "grids" / "bench64.toml").tasks()
    picked = list(range(len(tasks))) if args.pick is None else args.pick
    tasks = [tasks[i] for i in picked]
    _, _, _, _, x0, bounds = _inputs(tasks, config)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])
    starts = [("guess", 0.0, x0)] + [
        (f"{size:g} #{k}", size, perturbed_guess(x0, lo, hi, 100 + k, size=size))
        for size in args.sizes
        for k in range(1, args.draws + 1)
    ]
    record = {
        **provenance(),
        "config": str(config),
        "tasks": picked,
        "starts": [name for name, _, _ in starts],
        "solvers": {},
    }
    for solver in (() if args.no_ipopt else ("ipopt",)) + (() if args.no_alm else ("alm",)):
        options = {"solver": solver} if solver == "ipopt" else {"multi_start": SINGLE_START}
        objective = np.empty((len(starts), len(tasks)))
        iterations = np.empty((len(starts), len(tasks)), int)
        converged = np.empty((len(starts), len(tasks)), bool)
        t0 = time.perf_counter()
        for j, (name, _, x) in enumerate(starts):
            results = solve_tasks(tasks, config, x0=x, **options)
            objective[j] = [r.objective for r in results]
            iterations[j] = [int(r.iterations) for r in results]
            converged[j] = [r.solver_converged for r in results]
            print(f"{solver} {name}: " + " ".join(f"{o:.5f}" for o in objective[j]), flush=True)
        spread = _spread(objective, converged)
        smallest = [j for j, (_, size, _) in enumerate(starts) if size in (0.0, min(args.sizes))]
        near = _spread(objective[smallest], converged[smallest])
        record["solvers"][solver] = {
            "objectives": objective.tolist(),
            "iterations": iterations.tolist(),
            "converged": converged.tolist(),
            "spread": spread.tolist(),
            "spread_smallest": near.tolist(),
            "wall_s": time.perf_counter() - t0,
        }
        print(
            f"{solver}: {converged.sum()} of {converged.size} solves converged; max / min objective per "
            f"task over its converged starts of the {len(starts)} "
            + " ".join(f"{v:.4f}" for v in spread)
            + f"; over the guess and the {min(args.sizes):g} moves "
            + " ".join(f"{v:.4f}" for v in near),
            flush=True,
        )
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(record, indent=1))


def _spread(objective: np.ndarray, converged: np.ndarray) -> np.ndarray:
    """Per task (column), max / min of the objectives of the converged starts (rows); NaN where
    fewer than two converged."""
    high = np.where(converged, objective, -np.inf).max(axis=0)
    low = np.where(converged, objective, np.inf).min(axis=0)
    with np.errstate(invalid="ignore"):
        return np.where(converged.sum(axis=0) >= 2, high / low, np.nan)


if __name__ == "__main__":
    main()
