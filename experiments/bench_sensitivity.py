"""Sensitivities: their cost beside a solve, and first-order prediction from a small database.

    python experiments/bench_sensitivity.py --grid jaxlift/grids/default.toml --held-out 12 \
        --out experiments/results/sensitivity.json

1. **Cost** (the paper's task in the grid's configuration, one task per call, everything compiled
   first): a solve to tight tolerances (``jaxlift.sensitivity.TIGHT``), ``sensitivities`` of that
   lift for the 10 default parameters and for all 20, and a solve with the default settings (what
   a database build does), ``--repeats`` rounds interleaved; medians.
2. **Prediction**: builds the grid into a fresh database (default settings; ``--db`` reuses one),
   re-solves every stored lift tightly from its own x (``solve_stored``: the database keeps no
   multipliers) and differentiates it w.r.t. the parameters the grid varies; draws ``--held-out``
   tasks uniformly within the grid's ranges (seed 0), predicts each from its nearest stored lift
   (``LiftDB.nearest``) to first order, and solves each three ways, one batch each (default
   settings): from the default guess (cold), from the nearest lift's x, from the predicted x.
   Records the predicted quantities against the solves, x errors, violations and iterations.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

KEY_QUANTITIES = (
    "objective_physical",
    "peak_torque.shoulder_flexion",
    "peak_torque.elbow_flexion",
    "peak_grasp_force.human",
)


def _median(values):
    return float(statistics.median(values))


def cost(config, repeats: int) -> dict:
    """Compiled wall times (s) of a tight solve, sensitivities (10 and 20 parameters) and a
    default solve of the paper's task, ``repeats`` interleaved rounds."""
    from jaxlift import sensitivity as sens
    from jaxlift.lift import solve_tasks
    from jaxlift.task import paper_task

    task = paper_task()
    out: dict = {"compile_s": {}}
    t0 = time.perf_counter()
    tight = solve_tasks([task], config, settings=sens.TIGHT)[0]
    out["compile_s"]["tight_solve_incl_first_run"] = time.perf_counter() - t0
    if not tight.converged:
        raise SystemExit(f"the tight solve of the paper's task did not converge: {tight.status}")
    for label, names in (("sensitivities_10", sens.DEFAULT_PARAMETERS), ("sensitivities_20", "all")):
        t0 = time.perf_counter()
        sens.sensitivities(tight, names)
        out["compile_s"][f"{label}_incl_first_run"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    solve_tasks([task], config)
    out["compile_s"]["default_solve_incl_first_run"] = time.perf_counter() - t0
    times: dict = {k: [] for k in ("tight_solve", "sensitivities_10", "sensitivities_20", "default_solve")}
    iterations: dict = {"tight_solve": [], "default_solve": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = solve_tasks([task], config, settings=sens.TIGHT)[0]
        times["tight_solve"].append(time.perf_counter() - t0)
        iterations["tight_solve"].append(r.iterations)
        for label, names in (("sensitivities_10", sens.DEFAULT_PARAMETERS), ("sensitivities_20", "all")):
            t0 = time.perf_counter()
            s = sens.sensitivities(r, names)
            times[label].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        r = solve_tasks([task], config)[0]
        times["default_solve"].append(time.perf_counter() - t0)
        iterations["default_solve"].append(r.iterations)
    out["wall_s"] = times
    out["median_s"] = {k: _median(v) for k, v in times.items()}
    out["iterations"] = iterations
    out["sensitivities_over_tight_solve"] = (
        out["median_s"]["sensitivities_10"] / out["median_s"]["tight_solve"]
    )
    out["sensitivities_over_default_solve"] = (
        out["median_s"]["sensitivities_10"] / out["median_s"]["default_solve"]
    )
    out["diagnostics"] = s.diagnostics
    return out


def prediction(grid, db_path: Path | None, held_out: int, tmp: Path) -> dict:
    import numpy as np

    from jaxlift import sensitivity as sens
    from jaxlift.build import build_database
    from jaxlift.database import LiftDB
    from jaxlift.lift import solve_tasks

    out: dict = {}
    if db_path is None:
        db_path = tmp / "lifts.h5"
        t0 = time.perf_counter()
        report = build_database(grid, db_path, batch=held_out, progress=False)
        out["build_s"] = time.perf_counter() - t0
        out["built"] = {"lifts": report.n_lifts, "converged": report.n_converged}
    db = LiftDB(db_path)
    rows = np.flatnonzero(db.converged)
    stored = [db.lift(int(i)) for i in rows]
    tasks = [s.task for s in stored]
    values = np.stack([sens.task_values(t) for t in tasks])
    names = tuple(n for n, col in zip(sens.ALL_PARAMETERS, values.T, strict=True) if np.ptp(col) > 0)
    out["parameters"] = names
    t0 = time.perf_counter()
    polished = solve_tasks(tasks, db.config, settings=sens.TIGHT, x0=np.stack([s.x for s in stored]))
    out["polish_s"] = time.perf_counter() - t0
    out["polish_iterations"] = [p.iterations for p in polished]
    out["polish_status"] = [p.status for p in polished]
    out["polish_x_change"] = [float(np.abs(p.x - s.x).max()) for p, s in zip(polished, stored, strict=True)]
    ok = [k for k, p in enumerate(polished) if p.converged]
    t0 = time.perf_counter()
    base = dict(
        zip((int(rows[k]) for k in ok), sens.sensitivities([polished[k] for k in ok], names), strict=True)
    )
    out["sensitivities_s"] = time.perf_counter() - t0
    out["diagnostics"] = {str(r): s.diagnostics for r, s in base.items()}

    rng = np.random.default_rng(0)
    lo, hi = values.min(0), values.max(0)
    vary = [sens.ALL_PARAMETERS.index(n) for n in names]
    new = [sens.task_with(tasks[0], names, rng.uniform(lo[vary], hi[vary])) for _ in range(held_out)]
    nearest, distance = db.nearest(new, k=1, converged_only=True)
    nearest, distance = nearest[:, 0], distance[:, 0]
    missing = [int(r) for r in nearest if int(r) not in base]
    if missing:
        raise SystemExit(f"nearest lifts {missing} did not re-converge tightly")
    preds = sens.predict(new, [base[int(r)] for r in nearest], nearest, distance)
    runs = {}
    for label, x0 in (
        ("cold", None),
        ("from_nearest", np.stack([db.lift(int(r)).x for r in nearest])),
        ("from_prediction", np.stack([p.x for p in preds])),
    ):
        t0 = time.perf_counter()
        results = solve_tasks(new, db.config, x0=x0)
        runs[label] = {
            "wall_s": time.perf_counter() - t0,
            "status": [r.status for r in results],
            "iterations": [r.iterations for r in results],
            "objective": [r.objective for r in results],
            "results": results,
        }
    qnames = preds[0].quantities
    per_task = []
    for k, p in enumerate(preds):
        near_x = db.lift(int(nearest[k])).x
        _, near_violation = sens.evaluate_quantities(db.config, new[k], near_x)
        row = {
            "task": {n: float(v) for n, v in zip(names, sens.task_values(new[k], names), strict=True)},
            "nearest": int(nearest[k]),
            "distance": float(distance[k]),
            "step": {n: float(d) for n, d in zip(p.parameters, p.delta, strict=True)},
            "violation_nearest_x": near_violation,
            "violation_predicted_x": p.max_violation,
            "iterations": {label: runs[label]["iterations"][k] for label in runs},
            "status": {label: runs[label]["status"][k] for label in runs},
            "quantities": {},
        }
        for label in ("from_prediction", "cold"):
            r = runs[label]["results"][k]
            solved, _ = sens.evaluate_quantities(db.config, new[k], r.x)
            row[f"x_error_ratio_vs_{label}"] = float(np.linalg.norm(p.x - r.x) / np.linalg.norm(near_x - r.x))
            for q in KEY_QUANTITIES:
                i = qnames.index(q)
                entry = row["quantities"].setdefault(
                    q,
                    {
                        "stored": float(p.stored[i]),
                        "first_order": float(p.first_order[i]),
                        "at_predicted_x": float(p.evaluated[i]),
                    },
                )
                entry[f"solved_{label}"] = float(solved[i])
        per_task.append(row)
    out["held_out"] = per_task
    out["solves"] = {label: {k: v for k, v in run.items() if k != "results"} for label, run in runs.items()}
    return out


def summarise(pred: dict) -> dict:
    """Median relative errors of the stored (zeroth-order) and first-order quantities against the
    solve from the prediction, by distance to the nearest lift (two halves)."""
    import numpy as np

    rows = sorted(pred["held_out"], key=lambda r: r["distance"])
    halves = {"nearer half": rows[: len(rows) // 2], "farther half": rows[len(rows) // 2 :], "all": rows}
    out = {}
    for label, group in halves.items():
        entry = {"distance": [min(r["distance"] for r in group), max(r["distance"] for r in group)]}
        for q in KEY_QUANTITIES:
            for kind in ("stored", "first_order", "at_predicted_x"):
                errors = [
                    abs(r["quantities"][q][kind] - r["quantities"][q]["solved_from_prediction"])
                    / abs(r["quantities"][q]["solved_from_prediction"])
                    for r in group
                ]
                entry[f"{q} {kind}"] = float(np.median(errors))
        entry["x_error_ratio"] = float(np.median([r["x_error_ratio_vs_from_prediction"] for r in group]))
        entry["violation nearest / predicted"] = [
            float(np.median([r["violation_nearest_x"] for r in group])),
            float(np.median([r["violation_predicted_x"] for r in group])),
        ]
        entry["iterations cold / nearest / predicted"] = [
            float(np.median([r["iterations"][k] for r in group]))
            for k in ("cold", "from_nearest", "from_prediction")
        ]
        out[label] = entry
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--grid", default="jaxlift/grids/default.toml")
    parser.add_argument(
        "--db", type=Path, help="reuse this database (built from --grid) instead of building one"
    )
    parser.add_argument("--held-out", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-cost", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    import jax

    import jaxlift  # noqa: F401
    from jaxlift.cli import CACHE_DIR, enable_compilation_cache
    from jaxlift.grid import load_grid

    enable_compilation_cache(CACHE_DIR)
    grid = load_grid(args.grid)
    record: dict = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores",
        "load_average_start": os.getloadavg(),
        "command": " ".join(sys.argv),
        "jax": jax.__version__,
        "devices": len(jax.devices()),
        "grid": args.grid,
        "config": {"n_ctrl": grid.config.n_ctrl, "n_time": grid.config.n_time},
    }
    if not args.skip_cost:
        record["cost"] = cost(grid.config, args.repeats)
        print(json.dumps(record["cost"]["median_s"], indent=1), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        record["prediction"] = prediction(grid, args.db, args.held_out, Path(tmp))
    record["summary"] = summarise(record["prediction"])
    record["load_average_end"] = os.getloadavg()
    print(json.dumps(record["summary"], indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
