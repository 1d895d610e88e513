"""Lifts per second in process vs on a local Dask cluster, on the same grid, and what a chunk
costs on the cluster beyond its solve.

    python experiments/bench_cluster.py --grid experiments/grids/cluster16.toml --batch 2 \
        --workers 2 --out experiments/results/cluster16.json

1. builds the grid here (``jaxlift.build_database``, chunks of ``--batch``) into a fresh
   database;
2. starts a ``LocalCluster`` of ``--workers`` processes (one thread each) and builds the same grid
   into another fresh database (``jaxlift.cluster.build_database_on_cluster``), then checks that
   the two agree lift for lift (status, iterations, x);
3. from the cluster build's per-chunk timestamps (``BuildReport.chunks``; one machine, so the
   driver's and the workers' clocks agree): the worker's solve, the return of the results
   (received − finished), the driver's append (written − received), and the gap on a worker
   between the end of one chunk and the start of its next (started − previous finished);
4. ``--sequential`` chunks on the warm cluster one at a time (submit, wait for the result): the
   round trip minus the worker's solve is the scheduling + transfer overhead of a chunk with no
   queueing.

Both builds use the persistent compilation cache ``--cache`` (default the CLI's), so a worker's
first chunk pays the trace and a cache load, not a cold compile, once step 1 has compiled.
"Steady" rates leave out each worker's first chunk (trace + compile): per worker, lifts of its
later chunks / (its last finish − its first chunk's finish), summed over workers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def steady_rate(chunks) -> float:
    """Lifts/s after each worker's first chunk, summed over workers (see the module docstring)."""
    by_worker: dict[str, list] = {}
    for c in chunks:
        by_worker.setdefault(c.worker, []).append(c)
    rate = 0.0
    for own in by_worker.values():
        own.sort(key=lambda c: c.started)
        if len(own) > 1:
            rate += sum(len(c.indices) for c in own[1:]) / (own[-1].finished - own[0].finished)
    return rate


def gaps(chunks) -> list[float]:
    """Seconds each worker sat between finishing a chunk and starting its next one."""
    by_worker: dict[str, list] = {}
    for c in chunks:
        by_worker.setdefault(c.worker, []).append(c)
    out = []
    for own in by_worker.values():
        own.sort(key=lambda c: c.started)
        out += [b.started - a.finished for a, b in zip(own, own[1:], strict=False)]
    return out


def summary(values) -> dict:
    import numpy as np

    values = np.asarray(values, dtype=float)
    if not values.size:
        return {}
    return {"median": float(np.median(values)), "min": float(values.min()), "max": float(values.max())}


def others_running() -> list[str]:
    """Other Python jobs on the machine at this moment (ps), to say whether it was shared."""
    ps = subprocess.run(["ps", "-eo", "pid,pcpu,args"], capture_output=True, text=True).stdout.splitlines()
    me = os.getpid()
    return [
        " ".join(line.split()[:2] + line.split()[2:5])
        for line in ps[1:]
        if "python" in line and int(line.split()[0]) != me and float(line.split()[1]) > 5.0
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--grid", default="experiments/grids/cluster16.toml")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--sequential", type=int, default=4, help="chunks timed one at a time (step 4)")
    parser.add_argument("--cache", type=Path, help="persistent compilation cache (default: the CLI's)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    import numpy as np
    from distributed import Client

    import jaxlift
    from jaxlift import runtime
    from jaxlift.build import build_database, chunk_indices
    from jaxlift.cluster import _solve_chunk_task, build_database_on_cluster, local_cluster
    from jaxlift.database import LiftDB
    from jaxlift.grid import load_grid
    from jaxlift.solvers import alm

    cache = args.cache or runtime.CACHE_DIR
    runtime.enable_compilation_cache(cache)
    grid = load_grid(args.grid)
    record: dict = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores",
        "command": " ".join(sys.argv),
        "grid": args.grid,
        "n_lifts": len(grid),
        "batch": args.batch,
        "workers": args.workers,
        "config": {"n_ctrl": grid.config.n_ctrl, "n_time": grid.config.n_time},
        "load_average_before": os.getloadavg(),
        "other_jobs_before": others_running(),
    }
    print(json.dumps(record, indent=2), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        here, there = Path(tmp) / "here.h5", Path(tmp) / "cluster.h5"
        report = build_database(grid, here, batch=args.batch, progress=True)
        compile_s = float(LiftDB(here).statistics["compile_time_s"].sum())
        record["in_process"] = {
            "elapsed_s": report.elapsed_s,
            "compile_s": compile_s,
            "lifts_per_s": report.n_solved / report.elapsed_s,
            "lifts_per_s_steady": steady_rate(report.chunks),
            "chunk_solve_s": summary([c.solve_s for c in report.chunks[1:]]),
            "append_s": summary([c.written - c.received for c in report.chunks]),
            "converged": report.n_converged,
        }
        print(json.dumps(record["in_process"], indent=2), flush=True)

        t0 = time.perf_counter()
        with local_cluster(args.workers) as cluster, Client(cluster) as client:
            start_s = time.perf_counter() - t0
            report = build_database_on_cluster(
                grid, there, client=client, batch=args.batch, progress=True, cache_dir=str(cache)
            )
            first = {}
            for c in sorted(report.chunks, key=lambda c: c.started):
                first.setdefault(c.worker, c)
            record["cluster"] = {
                "cluster_start_s": start_s,
                "elapsed_s": report.elapsed_s,
                "lifts_per_s": report.n_solved / report.elapsed_s,
                "lifts_per_s_steady": steady_rate(report.chunks),
                "workers_used": len({c.worker for c in report.chunks}),
                "first_chunk_s": summary([c.solve_s for c in first.values()]),
                "chunk_solve_s": summary(
                    [c.solve_s for c in report.chunks if all(c is not f for f in first.values())]
                ),
                "first_dispatch_s": summary([c.started - c.submitted for c in first.values()]),
                "gap_between_chunks_s": summary(gaps(report.chunks)),
                "result_return_s": summary([c.received - c.finished for c in report.chunks]),
                "append_s": summary([c.written - c.received for c in report.chunks]),
                "converged": report.n_converged,
                "duplicates_dropped": report.n_duplicates_dropped,
            }
            print(json.dumps(record["cluster"], indent=2), flush=True)

            a, b = LiftDB(here), LiftDB(there)
            ra, rb = np.argsort(a.grid_index), np.argsort(b.grid_index)
            record["agree"] = {
                "status": bool((a.status[ra] == b.status[rb]).all()),
                "iterations": bool((a.statistics["iterations"][ra] == b.statistics["iterations"][rb]).all()),
                "max_abs_dx": float(
                    max(np.abs(a.lift(i).x - b.lift(j).x).max() for i, j in zip(ra, rb, strict=True))
                ),
            }

            tasks = grid.tasks()
            rounds = []
            for indices in chunk_indices(np.arange(len(tasks)), args.batch)[: args.sequential]:
                key = f"bench-sequential-{indices[0]}"
                submitted = time.time()
                future = client.submit(
                    _solve_chunk_task,
                    key,
                    indices,
                    [tasks[i] for i in indices],
                    grid.config,
                    args.batch,
                    "alm",
                    alm.Settings(),
                    jaxlift.__version__,
                    key=key,
                    pure=False,
                )
                chunk = future.result()
                received = time.time()
                rounds.append(
                    {
                        "worker": chunk.timing.worker,
                        "round_trip_s": received - submitted,
                        "solve_s": chunk.timing.solve_s,
                        "overhead_s": received - submitted - chunk.timing.solve_s,
                        "dispatch_s": chunk.timing.started - submitted,
                        "return_s": received - chunk.timing.finished,
                    }
                )
                print(json.dumps(rounds[-1]), flush=True)
            record["sequential"] = {
                "rounds": rounds,
                "overhead_s": summary([r["overhead_s"] for r in rounds]),
                "dispatch_s": summary([r["dispatch_s"] for r in rounds]),
                "return_s": summary([r["return_s"] for r in rounds]),
            }
    record["load_average_after"] = os.getloadavg()
    record["other_jobs_after"] = others_running()
    print(json.dumps({k: record[k] for k in ("agree", "sequential")}, indent=2))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
