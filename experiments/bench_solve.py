"""Benchmark of the batched lift solver against IPOPT.

Measures, in one run on this machine: the compile time of the batched solver; the solve time of
the paper's task after compiling; batch throughput (lifts per second) for the given batch sizes
on 1 and on all CPU devices; and IPOPT solving the same tasks one by one (same NLP, same start,
same chain-rule derivatives, given their nonzero pattern unless ``--ipopt-structure dense``);
with ``--workers N``, each batch also on a local Dask cluster of N
worker processes pinned to a core each (what ``build-db --workers N`` starts), one chunk per
worker or (``--chunk K``) chunks of K handed out as the workers become free (build-db's way).  The process's
thread pools have one thread (``jaxlift.runtime.start_cpu_backend``, as the CLI).  Iterations,
objectives and violations are recorded beside the times.  Prints a Markdown table and writes JSON.

    python experiments/bench_solve.py --n-ctrl 6 --n-time 5 --batches 1 8 --out experiments/results/solve.json

Run it on an otherwise idle machine; docs/benchmarks.md, "Throughput against IPOPT", has the current
figures with date and machine.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import statistics
import time
from datetime import date
from pathlib import Path


def _device_count() -> int:
    """The largest ``--devices`` asked for (default: one per core), read before JAX starts.  XLA
    gives its thread pool a thread per device, so the 1-device rows are the CLI's only when the
    process has one device (``--devices 1``)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--devices", type=int, nargs="+", default=None)
    known, _ = pre.parse_known_args()
    return max(known.devices) if known.devices else (os.cpu_count() or 1)


# XLA's CPU flags as the CLI's (jaxlift.runtime.xla_cpu_flags; IPOPT's JAX derivatives run with them
# too).  (The sharded solve's former hang was not Eigen's: batched LAPACK kernels blocking the
# intra-op pool, see jaxlift/solvers/alm.py's module docstring.)
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={_device_count()}"
).strip()

from jaxlift.runtime import start_cpu_backend, xla_cpu_flags  # noqa: E402

xla_cpu_flags()
start_cpu_backend()  # thread pools of one thread, as the CLI

import jax  # noqa: E402
import numpy as np  # noqa: E402
from paper_ipopt import ipopt_breakdown  # noqa: E402

from jaxlift.lift import compile_tasks, solve_tasks  # noqa: E402
from jaxlift.problem import ProblemConfig  # noqa: E402
from jaxlift.task import paper_task  # noqa: E402


def varied_tasks(n: int, seed: int = 0):
    """``n`` tasks around the paper's: box mass 5-15 kg, goal moved by up to ±5 cm in x and z."""
    rng = np.random.default_rng(seed)
    base = paper_task()
    tasks = []
    for _ in range(n):
        goal = np.asarray(base.box_goal) + np.array([rng.uniform(-0.05, 0.05), 0.0, rng.uniform(-0.05, 0.05)])
        tasks.append(
            base.replace(box_mass=float(rng.uniform(5.0, 15.0)), box_goal=tuple(float(v) for v in goal))
        )
    return tasks


def summary(results):
    return {
        "converged": sum(r.converged for r in results),
        "statuses": dict(collections.Counter(r.status for r in results)),
        "iterations_median": statistics.median(r.iterations for r in results),
        # per task: a batch costs the sum of its tasks' iterations over the devices
        "iterations": [r.iterations for r in results],
        "objective": [r.objective for r in results],
        "max_violation": max(r.max_violation for r in results),
        "compile_s": sum(r.compile_time_s for r in results),  # 0 where the warm-up compiled it
    }


def on_workers(n_workers: int, batches, config, chunk: int = 0) -> list[dict]:
    """Each batch on a local Dask cluster of ``n_workers`` pinned worker processes
    (``jaxlift.cluster``): split into one chunk per worker (``chunk`` 0), or into chunks of
    ``chunk`` tasks that the scheduler hands to the workers as they become free (what
    ``build-db --workers`` does, its ``--batch``); all submitted at once; warmed up first (each
    worker compiles the program its chunks run, without solving), then timed from submit to the
    last result."""
    from distributed import Client, wait

    from jaxlift.build import solve_chunk
    from jaxlift.cluster import WorkerSetup, local_cluster

    rows = []
    with local_cluster(n_workers) as cluster, Client(cluster) as client:
        client.register_plugin(WorkerSetup(pin=True))
        addresses = list(client.scheduler_info()["workers"])
        for batch in batches:
            size = chunk or batch // n_workers
            if (not chunk and batch % n_workers) or batch % size:  # (batch 1 on 2 workers: size 0)
                continue
            tasks = varied_tasks(batch)
            chunks = [tasks[k * size : (k + 1) * size] for k in range(batch // size)]
            # warm-up: each worker compiles the program a chunk runs (lift.compile_tasks, the
            # cache solve_chunk's solve_tasks uses), without solving
            warm = [
                client.submit(compile_tasks, chunks[k % len(chunks)], config, workers=[a], pure=False)
                for k, a in enumerate(addresses)
            ]
            wait(warm)
            t0 = time.perf_counter()
            # with chunks: anywhere, as workers become free; else chunk k on worker k
            where = [None if chunk else [addresses[k]] for k in range(len(chunks))]
            futures = [
                client.submit(solve_chunk, c, config, batch=size, workers=w, pure=False)
                for c, w in zip(chunks, where, strict=True)
            ]
            results = [r for f in futures for r in f.result()]
            wall = time.perf_counter() - t0
            row = {"solver": "alm", "tasks": batch, "devices": 1, "workers": n_workers, "chunk": size}
            rows.append(row | {"wall_s": wall, "lifts_per_s": batch / wall} | summary(results))
            print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-ctrl", type=int, default=8)
    parser.add_argument("--n-time", type=int, default=11)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--ipopt", type=int, default=8, help="tasks IPOPT solves one by one (0: skip)")
    parser.add_argument(
        "--ipopt-structure",
        choices=["sparse", "dense"],
        default="sparse",
        help="what IPOPT is given: the nonzero pattern of the Jacobian and Hessian (default) or every entry",
    )
    parser.add_argument(
        "--devices", type=int, nargs="+", default=None, help="device counts (default: 1 and all)"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=0,
        help="also solve each batch on a local Dask cluster of this many worker processes, pinned to "
        "a core each (build-db --workers), each worker one chunk of batch/workers tasks (0: skip)",
    )
    parser.add_argument(
        "--chunk",
        type=int,
        default=0,
        help="with --workers: chunks of this many tasks, handed to the workers as they become free "
        "(build-db's --batch; default 0: one chunk of batch/workers tasks per worker)",
    )
    parser.add_argument("--out", default="experiments/results/solve.json")
    args = parser.parse_args()
    config = ProblemConfig(n_ctrl=args.n_ctrl, n_time=args.n_time)
    devices = jax.devices()
    record = {
        "date": date.today().isoformat(),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.platform()}",
        "jax": jax.__version__,
        "config": {"n_ctrl": args.n_ctrl, "n_time": args.n_time},
        "devices": len(devices),
        "rows": [],
    }

    paper = solve_tasks([paper_task()], config, devices=devices[:1])[0]
    record["paper"] = {
        "status": paper.status,
        "compile_s": paper.compile_time_s,
        "solve_s": paper.solve_time_s,
        "iterations": paper.iterations,
        "objective": paper.objective,
        "max_violation": paper.max_violation,
    }
    # again, compiled: the solve time after compile
    again = solve_tasks([paper_task()], config, devices=devices[:1])[0]
    record["paper"]["solve_s_warm"] = again.solve_time_s

    for batch in args.batches:
        tasks = varied_tasks(batch)
        for n_dev in args.devices or sorted({1, len(devices)}):
            compile_tasks(tasks, config, devices=devices[:n_dev])
            t0 = time.perf_counter()
            results = solve_tasks(tasks, config, devices=devices[:n_dev])
            wall = time.perf_counter() - t0
            record["rows"].append(
                {
                    "solver": "alm",
                    "tasks": batch,
                    "devices": n_dev,
                    "wall_s": wall,
                    "lifts_per_s": batch / wall,
                }
                | summary(results)
            )
            print(record["rows"][-1], flush=True)
    if args.workers:
        record["rows"] += on_workers(args.workers, args.batches, config, args.chunk)
    if args.ipopt:
        tasks = varied_tasks(args.ipopt)
        options = {"structure": args.ipopt_structure}
        solve_tasks(tasks[:1], config, solver="ipopt", ipopt_options=options)  # compile its derivatives
        t0 = time.perf_counter()
        results = solve_tasks(tasks, config, solver="ipopt", ipopt_options=options)
        wall = time.perf_counter() - t0
        record["rows"].append(
            {
                "solver": "ipopt",
                "structure": args.ipopt_structure,
                "tasks": len(tasks),
                "devices": 1,
                "wall_s": wall,
                "lifts_per_s": len(tasks) / wall,
            }
            | summary(results)
        )
        print(record["rows"][-1], flush=True)
        record["ipopt_paper"] = ipopt_breakdown(config)
        print("IPOPT on the paper's task:", record["ipopt_paper"], flush=True)
        alm_rows = [r for r in record["rows"] if r["solver"] == "alm" and r["tasks"] == len(tasks)]
        if alm_rows:
            ours = np.asarray(alm_rows[-1]["objective"])
            theirs = np.asarray(record["rows"][-1]["objective"])
            record["objective_ratio_alm_over_ipopt"] = (ours / theirs).tolist()

    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=1))
    head = "solver | tasks | processes × devices | wall s | lifts/s | converged | iterations: median / sum"
    print(f"\n| {head} | ms per iteration per device | max violation |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in record["rows"]:
        where = f"{r.get('workers', 1)} × {r['devices']}"
        per_iteration = 1e3 * r["wall_s"] * r.get("workers", 1) * r["devices"] / sum(r["iterations"])
        print(
            f"| {r['solver']} | {r['tasks']} | {where} | {r['wall_s']:.1f} | {r['lifts_per_s']:.3f} | "
            f"{r['converged']}/{r['tasks']} | {r['iterations_median']} / {sum(r['iterations'])} | "
            f"{per_iteration:.1f} | {r['max_violation']:.1e} |"
        )
    print(f"\npaper task: {record['paper']}")
    if "objective_ratio_alm_over_ipopt" in record:
        print(
            f"objective ratio ours / IPOPT: {np.round(record['objective_ratio_alm_over_ipopt'], 3).tolist()}"
        )


if __name__ == "__main__":
    main()
