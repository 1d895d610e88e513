"""Benchmark the NLP's derivative evaluations: the current ``LiftProblem`` against a baseline.

Times ``linearize(x, p)`` and ``lagrangian_hessian(x, 1, λ_eq, λ_in, p)`` (σ = 1, as the solver
calls it) of the current ``jaxlift/problem.py`` and of the same file at a baseline git revision
(default ``5ca4641``, before the block-wise chain rule), side by side in one process:

1. the baseline file is written out by ``git show REV:jaxlift/problem.py`` and imported as a module
   of its own (it uses the *current* ``jaxlift.dynamics`` / ``kinematics``, whose results did not
   change);
2. inputs: the paper's task, ``x`` = the default initial guess plus N(0, 0.01), multipliers
   N(0, 1) (seeded); the batch: ``--batch`` copies of the task with different ``x`` and multipliers
   (``jax.vmap`` over instances);
3. compile time of each function (``jax.jit(f).lower(...).compile()`` of a fresh function, no
   persistent cache) and the largest difference between the two implementations' results,
   relative to the largest entry;
4. run time: ``--repeats`` rounds, each calling every compiled function once (blocked) in turn,
   so that slow phases of a shared machine hit all alike; the medians of the wall time and of
   the process's CPU time (``time.process_time``, all threads: less sensitive to other load on
   the core) are reported.
5. ``--solver``: also the compile time of the batched solver (``batch.compiled_batch_for``, one
   device) built on each implementation's ``solver_functions()``, and the time of a solve of
   the paper's task capped at ``--solver-iterations`` Newton iterations.

Runs on ONE core (``--xla_cpu_multi_thread_eigen=false``, the process pinned to ``--cpu``).

    python experiments/bench_derivatives.py                       # default config, 8 instances
    python experiments/bench_derivatives.py --solver --json out.json
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
_CPU = int(sys.argv[sys.argv.index("--cpu") + 1]) if "--cpu" in sys.argv else 0
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {_CPU})

import datetime  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxlift  # noqa: E402, F401  (float64)
from jaxlift import problem as current  # noqa: E402
from jaxlift.task import paper_task  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def load_baseline(rev: str):
    """``jaxlift/problem.py`` at git revision ``rev`` as a module of its own."""
    source = subprocess.run(
        ["git", "show", f"{rev}:jaxlift/problem.py"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    path = Path(tempfile.mkdtemp()) / "baseline_problem.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("baseline_problem", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["baseline_problem"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def inputs(problem, module, batch: int, seed: int = 0):
    params = module.make_params(paper_task())
    x0 = np.asarray(jax.jit(problem.initial_guess)(params))
    rng = np.random.default_rng(seed)
    xs = x0 + 0.01 * rng.normal(size=(batch, x0.size))
    lam_eq = rng.normal(size=(batch, problem.n_eq))
    lam_in = rng.normal(size=(batch, problem.n_ineq))
    return params, module.stack_params([params] * batch), xs, lam_eq, lam_in


def calls(problem, params, stacked, xs, lam_eq, lam_in):
    """name -> (function, arguments) of the four measured calls."""
    hess_b = jax.vmap(problem.lagrangian_hessian, in_axes=(0, None, 0, 0, 0))
    return {
        "linearize": (problem.linearize, (xs[0], params)),
        "lagrangian_hessian": (problem.lagrangian_hessian, (xs[0], 1.0, lam_eq[0], lam_in[0], params)),
        "linearize_batch": (jax.vmap(problem.linearize), (xs, stacked)),
        "lagrangian_hessian_batch": (hess_b, (xs, 1.0, lam_eq, lam_in, stacked)),
    }


def max_rel_diff(a, b) -> float:
    worst = 0.0
    for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        u, v = np.asarray(u), np.asarray(v)
        worst = max(worst, float(np.abs(u - v).max() / max(np.abs(u).max(), 1e-300)))
    return worst


def solver_run(module, problem, max_iterations: int):
    from jaxlift.solvers import alm
    from jaxlift.solvers.batch import compiled_batch_for

    params = module.make_params(paper_task())
    batch = module.stack_params([params])
    x0 = np.asarray(jax.jit(problem.initial_guess)(params))[None]
    lo, hi = (b[None] for b in problem.bounds(params))
    settings = alm.Settings(max_iterations=max_iterations)
    t0 = time.perf_counter()
    run = compiled_batch_for(problem.solver_functions(), settings, x0, batch, lo, hi, jax.devices()[:1])
    compile_s = time.perf_counter() - t0
    times, state = [], None
    for _ in range(3):
        t0 = time.perf_counter()
        state = jax.block_until_ready(run(x0, batch, lo, hi))
        times.append(time.perf_counter() - t0)
    return {
        "compile_s": compile_s,
        "solve_s": statistics.median(times),
        "iterations": int(state.iterations[0]),
        "objective": float(state.objective[0]),
        "violation": float(state.violation[0]),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default="5ca4641", help="git revision of the baseline problem.py")
    ap.add_argument("--n-ctrl", type=int, default=8)
    ap.add_argument("--n-time", type=int, default=11)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--cpu", type=int, default=0, help="core to pin to")
    ap.add_argument("--solver", action="store_true", help="also compile and run the batched solver")
    ap.add_argument("--solver-iterations", type=int, default=50)
    ap.add_argument("--calls", nargs="+", help="measure only these (default: all four)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    baseline = load_baseline(args.baseline)
    implementations = {"baseline": baseline, "current": current}
    problems = {
        k: m.LiftProblem(m.ProblemConfig(n_ctrl=args.n_ctrl, n_time=args.n_time))
        for k, m in implementations.items()
    }
    data = inputs(problems["current"], current, args.batch)
    compiled, compile_s, results = {}, {}, {}
    names = args.calls or list(calls(problems["current"], *data))
    for impl, problem in problems.items():
        for name, (f, a) in calls(problem, *data).items():
            if name not in names:
                continue
            t0 = time.perf_counter()
            compiled[impl, name] = (jax.jit(f).lower(*a).compile(), a)
            compile_s[impl, name] = time.perf_counter() - t0
            results[impl, name] = compiled[impl, name][0](*a)
            print(f"compiled {impl:8s} {name:26s} {compile_s[impl, name]:6.1f} s", flush=True)

    times = {key: [] for key in compiled}
    cpu_times = {key: [] for key in compiled}
    for _ in range(args.repeats):
        for key, (c, a) in compiled.items():
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(c(*a))
            times[key].append(time.perf_counter() - t0)
            cpu_times[key].append(time.process_time() - c0)

    rows = []
    print(
        "\n| function | baseline ms | current ms | speed-up | baseline CPU ms | current CPU ms "
        "| speed-up (CPU) | baseline compile s | current compile s | max rel. diff |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        old, new = (statistics.median(times[impl, name]) * 1e3 for impl in implementations)
        old_cpu, new_cpu = (statistics.median(cpu_times[impl, name]) * 1e3 for impl in implementations)
        diff = max_rel_diff(results["baseline", name], results["current", name])
        row = {
            "function": name,
            "baseline_ms": old,
            "current_ms": new,
            "speedup": old / new,
            "baseline_cpu_ms": old_cpu,
            "current_cpu_ms": new_cpu,
            "speedup_cpu": old_cpu / new_cpu,
            "baseline_compile_s": compile_s["baseline", name],
            "current_compile_s": compile_s["current", name],
            "max_rel_diff": diff,
            "baseline_ms_all": [t * 1e3 for t in times["baseline", name]],
            "current_ms_all": [t * 1e3 for t in times["current", name]],
        }
        rows.append(row)
        print(
            f"| {name} | {old:.2f} | {new:.2f} | {old / new:.2f}x | {old_cpu:.2f} | {new_cpu:.2f} "
            f"| {old_cpu / new_cpu:.2f}x | {row['baseline_compile_s']:.1f} | {row['current_compile_s']:.1f} "
            f"| {diff:.1e} |"
        )

    solver = {}
    if args.solver:
        for impl, problem in problems.items():
            solver[impl] = solver_run(implementations[impl], problem, args.solver_iterations)
            print(f"solver {impl}: {solver[impl]}", flush=True)

    meta = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "baseline": args.baseline,
        "current": subprocess.run(
            ["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip(),
        "config": {
            "n_ctrl": args.n_ctrl, "n_time": args.n_time, "batch": args.batch, "repeats": args.repeats
        },
        "cpu": _CPU,
        "machine": platform.machine(),
        "nproc": os.cpu_count(),
        "loadavg_end": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "jax": jax.__version__,
    }
    print(f"\n{meta}")
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "rows": rows, "solver": solver}, indent=1))


if __name__ == "__main__":
    main()
