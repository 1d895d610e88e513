"""Continuation builds against cold ones, polish, and warm starts of held-out tasks, side by side.

    python experiments/bench_continuation.py --large-shape 17 13 --cold-sample 16 --polish-passes 4 \\
        --out experiments/results/continuation_221.json

For each grid (the built-in default grid, 12 lifts, and the large one: ``--large-shape`` masses
6-14 kg × goal heights 0.62-0.78 m, default 17 × 13 = 221 lifts, both in the default
configuration; ``--no-large``, ``--no-default``: one of them) it builds the database five ways,
one after another in this process, the solver compiled beforehand: the batched solver cold under
its default multi-start (``--cold``), cold from one start per lift (``--cold --single-start``),
in waves from solved neighbours (the default), that database polished (``--polish``), and IPOPT
cold and warm-started in the same waves (``--solver ipopt``; on the large grid only with
``--ipopt-large``, nowhere with ``--no-ipopt``). ``--cold-sample K``: on the large grid the cold
builds (the batched solver's and IPOPT's) and IPOPT's warm-started one solve only K grid points
drawn at random (IPOPT warm from each point's parent in the batched solver's continuation build,
as that build started it), and the ratios are taken there. ``--polish-passes``: the polish's
passes at most. Per build: lifts/s, iterations per lift, objectives against each cold build's
(min / median / max of the ratio). Then ``--held-out`` tasks drawn uniformly inside the large
grid's span are solved cold (the default multi-start and one start), from the nearest stored
lift, from the prediction, from both (the lower kept: what ``jaxlift solve --warm-start`` does)
and from the prediction and the 4 nearest lifts, against the polished continuation database
(``--held-out-db PATH``: against that database of the large grid, nothing built; with
``--no-large`` of the default grid): iterations and objective / each cold.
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
        "parents": None if report.plan is None else report.plan.parent.tolist(),
    }


def polish_by_pass(grid, path, **kwargs):
    """:func:`jaxlift.build.polish_database` of ``path``, and the objectives in grid order after
    each pass (what fewer passes would have stored)."""
    from jaxlift.build import polish_database
    from jaxlift.database import LiftDB

    in_grid_order = np.argsort(LiftDB(path).grid_index)
    after_pass = []

    def record(lifts):
        after_pass.append(np.array([lift.objective for lift in lifts])[in_grid_order])

    return polish_database(grid, path, after_pass=record, **kwargs), after_pass


def per_pass(report, after_pass, cold, build_s: float, at=None) -> list[dict]:
    """Each polish pass's solves, the build's and the polish's seconds up to it, and the
    objectives then over ``cold``'s (at the grid indices ``at`` where given)."""
    rows, at = [], slice(None) if at is None else at
    seconds = build_s + np.cumsum(report.pass_seconds)
    for k, (solves, total_s) in enumerate(zip(report.passes, seconds, strict=True)):
        objective = np.asarray(after_pass[k])
        rows.append(
            {"pass": k + 1, "solves": solves, "build_and_polish_s": float(total_s),
             "over_cold": ratios(objective[at], cold)}
        )
    return rows


def sample_of(grid, count: int, seed: int) -> np.ndarray:
    """``count`` grid indices drawn without replacement, sorted (a cold build's throughput and
    objectives estimated on them: cold lifts do not depend on one another)."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(len(grid), size=min(count, len(grid)), replace=False))


def solve_sample(tasks, config, batch: int, starts=None, **kwargs) -> dict:
    """:func:`build`'s figures for ``tasks`` solved in chunks of ``batch`` (from ``starts``'s
    lifts where given, else cold), nothing stored."""
    from jaxlift.lift import solve_from_lifts, solve_tasks

    results = []
    t0 = time.perf_counter()
    for first in range(0, len(tasks), batch):
        chunk = tasks[first : first + batch]
        if starts is None:
            results += solve_tasks(chunk, config, **kwargs)
        else:
            results += solve_from_lifts(chunk, config, starts[first : first + batch], **kwargs)
    elapsed = time.perf_counter() - t0
    return {
        "elapsed_s": elapsed,
        "lifts_per_s": len(tasks) / elapsed,
        "iterations_per_lift": sum(r.iterations for r in results) / len(tasks),
        "converged": sum(r.status == "converged" for r in results),
        "solver_converged": sum(r.solver_converged for r in results),
        "n": len(tasks),
        "objectives": [r.objective for r in results],
    }


def held_out(grid, count: int, seed: int):
    """``count`` tasks drawn uniformly inside the grid's span, every axis in turn per task."""
    rng = np.random.default_rng(seed)
    return [
        grid.task_at([float(rng.uniform(min(values), max(values))) for _, values in grid.axes])
        for _ in range(count)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="experiments/results/continuation_221.json")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--held-out", type=int, default=16)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-large", action="store_true", help="the default grid only")
    parser.add_argument(
        "--no-default", action="store_true", help="the large grid only (no builds of the default grid)"
    )
    parser.add_argument(
        "--held-out-db",
        metavar="PATH",
        help="no builds: the held-out tasks against this database of the large grid (e.g. "
        "study_continuation_plan.py's polished build; of the default grid with --no-large)",
    )
    parser.add_argument("--large-shape", type=int, nargs=2, default=(17, 13), metavar=("MASSES", "HEIGHTS"))
    parser.add_argument(
        "--cold-sample",
        type=int,
        metavar="K",
        help="on the large grid, the cold builds (and IPOPT's, cold and warm from the continuation "
        "build's parents) only at K grid points drawn at random: their throughput and objectives "
        "there (the 221-lift cold four-start build alone takes ~2 h on 2 cores)",
    )
    parser.add_argument(
        "--polish-passes", type=int, help="polish passes at most (default: the grid's diameter)"
    )
    parser.add_argument("--no-ipopt", action="store_true", help="no IPOPT builds")
    parser.add_argument(
        "--ipopt-large",
        action="store_true",
        help="IPOPT on the large grid too (warm and cold: ~1 h on 2 cores)",
    )
    args = parser.parse_args()

    import jax

    from jaxlift.continuation import COLD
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
    record["databases"] = str(work)
    if args.no_default and "large" in grids:
        del grids["default"]
    if args.held_out_db and not args.no_large:
        grids = {"large": grid_from_dict(large_grid(*args.large_shape), "large grid")}
    for name, grid in grids.items() if not args.held_out_db else ():
        row = {"n_lifts": len(grid)}
        sampled = name == "large" and args.cold_sample
        sample = sample_of(grid, args.cold_sample, args.seed) if sampled else None
        with_ipopt = (name == "default" or args.ipopt_large or sample is not None) and not args.no_ipopt
        if sample is None:
            row["alm_cold"] = build(grid, work / f"{name}_cold.h5", batch=args.batch, continuation=False)
            row["alm_cold_single"] = build(
                grid, work / f"{name}_cold1.h5", batch=args.batch, continuation=False,
                multi_start=SINGLE_START,
            )
        else:
            row["cold_sample"] = sample.tolist()
            sample_tasks = [grid.tasks()[i] for i in sample]
            row["alm_cold"] = solve_sample(sample_tasks, grid.config, args.batch)
            row["alm_cold_single"] = solve_sample(
                sample_tasks, grid.config, args.batch, multi_start=SINGLE_START
            )
        row["alm_continuation"] = build(grid, work / f"{name}_cont.h5", batch=args.batch)
        if with_ipopt and sample is not None:  # IPOPT warm from the parents the batched solver had
            parent = row["alm_continuation"]["parents"]
            built = LiftDB(work / f"{name}_cont.h5")
            row_of = {int(g): r for r, g in enumerate(built.grid_index)}
            parents = [
                None if parent[i] == COLD else built.lift(row_of[parent[i]]) for i in sample
            ]
            row["ipopt_continuation"] = solve_sample(
                sample_tasks, grid.config, args.batch, starts=parents, solver="ipopt"
            )
            row["ipopt_cold"] = solve_sample(sample_tasks, grid.config, args.batch, solver="ipopt")
        elif with_ipopt:
            row["ipopt_continuation"] = build(
                grid, work / f"{name}_ipopt_cont.h5", batch=args.batch, solver="ipopt"
            )
            row["ipopt_cold"] = build(
                grid, work / f"{name}_ipopt_cold.h5", batch=args.batch, solver="ipopt", continuation=False
            )
        t0 = time.perf_counter()
        polished, after_pass = polish_by_pass(
            grid, work / f"{name}_cont.h5", batch=args.batch, progress=False, passes=args.polish_passes
        )
        db = LiftDB(work / f"{name}_cont.h5")
        row["alm_continuation_polished"] = {
            "polish_s": time.perf_counter() - t0,
            "lifts_per_s_with_build": len(grid) / (row["alm_continuation"]["elapsed_s"] + polished.elapsed_s),
            "n_improved": polished.n_improved,
            "improvements": polished.improvements.tolist(),
            "polish_iterations": polished.iterations,
            "passes": list(polished.passes),
            "pass_seconds": list(polished.pass_seconds),
            "objectives": objectives(db).tolist(),
        }
        cold, single = row["alm_cold"]["objectives"], row["alm_cold_single"]["objectives"]
        row["alm_continuation_polished"]["per_pass"] = per_pass(
            polished, after_pass, cold, row["alm_continuation"]["elapsed_s"], at=sample
        )
        for key in ("alm_cold_single", "alm_continuation", "alm_continuation_polished", "ipopt_continuation",
                    "ipopt_cold"):
            if key in row:
                mine = np.asarray(row[key]["objectives"])
                if sample is not None and len(mine) == len(grid):  # a whole build: at the sample
                    mine = mine[sample]
                row[key]["objective_over_alm_cold"] = ratios(mine, cold)
                row[key]["objective_over_alm_cold_single"] = ratios(mine, single)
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
            polished_objectives = np.asarray(row["alm_continuation_polished"]["objectives"])
            row["alm_continuation_polished"]["objective_over_ipopt_cold"] = ratios(
                polished_objectives if sample is None else polished_objectives[sample],
                row["ipopt_cold"]["objectives"],
            )
            row["alm_cold"]["objective_over_ipopt_cold"] = ratios(cold, row["ipopt_cold"]["objectives"])
            row["speedup_continuation_over_ipopt_continuation"] = (
                row["alm_continuation"]["lifts_per_s"] / row["ipopt_continuation"]["lifts_per_s"]
            )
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
