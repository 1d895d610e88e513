"""Continuation builds against cold ones, polish, and warm starts of held-out tasks, side by side.

    python experiments/bench_continuation.py --out experiments/results/continuation.json

For each grid (the built-in default grid, 12 lifts, and the large one: ``--large-shape`` masses
6-14 kg × goal heights 0.62-0.78 m, default 17 × 13 = 221 lifts, both in the default
configuration) it builds the database five ways, one after another in this process, the solver
compiled beforehand: the batched solver cold under its default multi-start (``--cold``), cold
from one start per lift (``--cold --single-start``), in waves from solved neighbours (the
default), that database polished (``--polish``), and IPOPT cold and warm-started in the same
waves (``--solver ipopt``; on the large grid only with ``--ipopt-large``, nowhere with
``--no-ipopt``).  Per build: lifts/s, iterations per lift, objectives against each cold build's
(min / median / max of the ratio).  Then ``--held-out`` tasks drawn uniformly inside the large
grid's span are solved cold (the default multi-start and one start), from the nearest stored
lift, from the prediction, from both (the lower kept: what ``jaxlift solve --warm-start``
does) and from the prediction and the 4 nearest lifts, against the polished continuation
database (``--held-out-db PATH``: against that database of the large grid, nothing built):
iterations and objective / each cold.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def large_grid(masses: int, heights: int) -> dict:
    """The large grid's definition: ``masses`` box masses 6-14 kg × ``heights`` goal heights
    0.62-0.78 m (the default task otherwise)."""
    return {
        "axes": {
            "box_mass": np.linspace(6.0, 14.0, masses).tolist(),
            "box_goal_z": np.linspace(0.62, 0.78, heights).tolist(),
        }
    }


def objectives(db) -> np.ndarray:
    """The stored objectives in grid order."""
    return db.statistics["objective"][np.argsort(db.grid_index)]


def ratios(a, b) -> dict:
    r = np.asarray(a) / np.asarray(b)
    return {
        "min": float(r.min()),
        "median": float(np.median(r)),
        "max": float(r.max()),
        "above_1.001": int((r > 1.001).sum()),
    }


def build(grid, out, **kwargs) -> dict:
    from jaxlift.build import build_database
    from jaxlift.database import LiftDB

    report = build_database(grid, out, progress=False, **kwargs)
    db = LiftDB(out)
    return {
        "elapsed_s": report.elapsed_s,
        "lifts_per_s": report.n_solved / report.elapsed_s,
        "iterations_per_lift": report.iterations / report.n_solved,
        "n_warm": report.n_warm,
        "n_fallback": report.n_fallback,
        "converged": int(db.converged.sum()),
        "solver_converged": int(db.solver_converged.sum()),
        "n": len(db),
        "objectives": objectives(db).tolist(),
    }


def held_out(grid, count: int, seed: int):
    rng = np.random.default_rng(seed)
    (_, masses), (_, heights) = grid.axes
    base = grid.tasks()[0]
    return [
        base.replace(
            box_mass=float(rng.uniform(min(masses), max(masses))),
            box_goal=(*base.box_goal[:2], float(rng.uniform(min(heights), max(heights)))),
        )
        for _ in range(count)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="experiments/results/continuation.json")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--held-out", type=int, default=16)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-large", action="store_true", help="the default grid only")
    parser.add_argument(
        "--held-out-db",
        metavar="PATH",
        help="no builds: the held-out tasks against this database of the large grid (e.g. "
        "study_continuation_plan.py's polished build)",
    )
    parser.add_argument("--large-shape", type=int, nargs=2, default=(17, 13), metavar=("MASSES", "HEIGHTS"))
    parser.add_argument("--no-ipopt", action="store_true", help="no IPOPT builds")
    parser.add_argument(
        "--ipopt-large",
        action="store_true",
        help="IPOPT on the large grid too (warm and cold: ~1 h on 2 cores)",
    )
    args = parser.parse_args()

    import jax

    from jaxlift.build import polish_database
    from jaxlift.database import LiftDB
    from jaxlift.grid import grid_from_dict, load_grid
    from jaxlift.lift import SINGLE_START, compile_tasks, solve_tasks
    from jaxlift.prediction import solve_from_database
    from jaxlift.runtime import ensure

    ensure()
    record = {
        "command": "python experiments/bench_continuation.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {jax.local_device_count()} CPU devices",
        "batch": args.batch,
        "grids": {},
    }
    grids = {"default": load_grid()}
    if not args.no_large:
        grids["large"] = grid_from_dict(large_grid(*args.large_shape), "large grid")
    compile_tasks(grids["default"].tasks()[: args.batch], grids["default"].config)
    work = Path(tempfile.mkdtemp(prefix="bench_continuation_"))
    if args.held_out_db:
        grids = {"large": grid_from_dict(large_grid(*args.large_shape), "large grid")}
    for name, grid in grids.items() if not args.held_out_db else ():
        row = {"n_lifts": len(grid)}
        row["alm_cold"] = build(grid, work / f"{name}_cold.h5", batch=args.batch, continuation=False)
        row["alm_cold_single"] = build(
            grid, work / f"{name}_cold1.h5", batch=args.batch, continuation=False, multi_start=SINGLE_START
        )
        row["alm_continuation"] = build(grid, work / f"{name}_cont.h5", batch=args.batch)
        t0 = time.perf_counter()
        polished = polish_database(grid, work / f"{name}_cont.h5", batch=args.batch, progress=False)
        db = LiftDB(work / f"{name}_cont.h5")
        row["alm_continuation_polished"] = {
            "polish_s": time.perf_counter() - t0,
            "lifts_per_s_with_build": len(grid) / (row["alm_continuation"]["elapsed_s"] + polished.elapsed_s),
            "n_improved": polished.n_improved,
            "improvements": polished.improvements.tolist(),
            "polish_iterations": polished.iterations,
            "objectives": objectives(db).tolist(),
        }
        if (name == "default" or args.ipopt_large) and not args.no_ipopt:
            row["ipopt_continuation"] = build(
                grid, work / f"{name}_ipopt_cont.h5", batch=args.batch, solver="ipopt"
            )
            row["ipopt_cold"] = build(
                grid, work / f"{name}_ipopt_cold.h5", batch=args.batch, solver="ipopt", continuation=False
            )
        cold, single = row["alm_cold"]["objectives"], row["alm_cold_single"]["objectives"]
        for key in ("alm_cold_single", "alm_continuation", "alm_continuation_polished", "ipopt_continuation",
                    "ipopt_cold"):
            if key in row:
                row[key]["objective_over_alm_cold"] = ratios(row[key]["objectives"], cold)
                row[key]["objective_over_alm_cold_single"] = ratios(row[key]["objectives"], single)
        row["speedup_cold_single_over_cold"] = (
            row["alm_cold_single"]["lifts_per_s"] / row["alm_cold"]["lifts_per_s"]
        )
        row["speedup_continuation_over_cold"] = (
            row["alm_continuation"]["lifts_per_s"] / row["alm_cold"]["lifts_per_s"]
        )
        row["speedup_polished_over_cold"] = (
            row["alm_continuation_polished"]["lifts_per_s_with_build"] / row["alm_cold"]["lifts_per_s"]
        )
        if "ipopt_cold" in row:
            row["alm_continuation_polished"]["objective_over_ipopt_cold"] = ratios(
                row["alm_continuation_polished"]["objectives"], row["ipopt_cold"]["objectives"]
            )
            row["alm_cold"]["objective_over_ipopt_cold"] = ratios(cold, row["ipopt_cold"]["objectives"])
        record["grids"][name] = row
        Path(args.out).write_text(json.dumps(record, indent=1))
        print(
            json.dumps({name: {k: v for k, v in row.items() if not isinstance(v, dict)}}, indent=1),
            flush=True,
        )
        for key, value in row.items():
            if isinstance(value, dict):
                shown = {k: v for k, v in value.items() if k not in ("objectives", "improvements")}
                print(f"  {key}: {shown}", flush=True)

    name = "large" if "large" in grids else "default"
    grid = grids[name]
    db = LiftDB(args.held_out_db or work / f"{name}_cont.h5")
    tasks = held_out(grid, args.held_out, args.seed)
    t0 = time.perf_counter()
    cold = solve_tasks(tasks, grid.config)
    runs = {"cold": (cold, time.perf_counter() - t0)}
    t0 = time.perf_counter()
    single = solve_tasks(tasks, grid.config, multi_start=SINGLE_START)
    runs["cold_single"] = (single, time.perf_counter() - t0)
    for label, starts, nearest in (
        ("nearest", ("nearest",), 1),
        ("prediction", ("prediction",), 1),
        ("both", ("prediction", "nearest"), 1),
        ("prediction_and_4_nearest", ("prediction", "nearest"), 4),
    ):
        t0 = time.perf_counter()
        found = solve_from_database(db, tasks, starts=starts, nearest=nearest)
        runs[label] = (found, time.perf_counter() - t0)
    held = {}
    for label, (results, seconds) in runs.items():
        its = np.array([r.iterations for r in results])
        held[label] = {
            "seconds": seconds,
            "converged": int(sum(r.solver_converged for r in results)),
            "iterations_median": float(np.median(its)),
            "iterations": its.tolist(),
            "objective_over_cold": ratios([r.objective for r in results], [r.objective for r in cold]),
            "objective_over_cold_single": ratios(
                [r.objective for r in results], [r.objective for r in single]
            ),
            "starts_kept": [r.start for r in results],
        }
        shown = {k: v for k, v in held[label].items() if k not in ("iterations", "starts_kept")}
        print(f"held-out {label}: {shown}", flush=True)
    record["held_out"] = {
        "database": args.held_out_db or f"{name} grid, continuation, polished",
        "n": len(tasks),
        "runs": held,
    }
    Path(args.out).write_text(json.dumps(record, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
