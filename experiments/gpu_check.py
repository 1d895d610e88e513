"""The batched solver on an accelerator, unchanged, against the same solves on the CPU.

For a device session (``PYTHONPATH=. python experiments/gpu_check.py --out $OUT/gpu.json``): the
paper's task and its Table-4 variants (``paper_variants``) solved by ``jaxlift.lift.solve_tasks``
on the default backend's devices (a GPU where there is one), then on one CPU device in the same
process; per task the status, iterations and objective of each, the compile and solve times, and
the largest objective difference between the two.  Only JAX, NumPy and h5py are needed (no
cyipopt, no Pinocchio).  ``--config small`` (6 control points, 5 time points) compiles faster.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

from jaxlift.lift import solve_tasks  # noqa: E402
from jaxlift.problem import ProblemConfig  # noqa: E402
from jaxlift.task import paper_variants  # noqa: E402

CONFIGS = {"default": ProblemConfig(), "small": ProblemConfig(n_ctrl=6, n_time=5)}


def run(tasks, config, devices) -> dict:
    """Compile and solve ``tasks`` on ``devices``; then solve them again (compiled)."""
    start = time.perf_counter()
    first = solve_tasks(tasks, config, devices=devices)
    with_compile = time.perf_counter() - start
    start = time.perf_counter()
    again = solve_tasks(tasks, config, devices=devices)
    solve_s = time.perf_counter() - start
    return {
        "devices": [str(d) for d in devices],
        "wall_with_compile_s": with_compile,
        "compile_s": max(r.compile_time_s for r in first),
        "solve_s": solve_s,
        "statuses": [r.status for r in again],
        "iterations": [r.iterations for r in again],
        "objectives": [r.objective for r in again],
        "max_violation": max(r.max_violation for r in again),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", choices=sorted(CONFIGS), default="small")
    parser.add_argument("--tasks", type=int, default=8, help="the paper's task and its variants, at most 8")
    parser.add_argument("--out", help="write the figures to this JSON file")
    args = parser.parse_args()
    config = CONFIGS[args.config]
    tasks = paper_variants()[: args.tasks]
    accelerator = jax.devices()
    rows = {"accelerator": run(tasks, config, accelerator)}
    print(
        json.dumps({"backend": jax.default_backend(), **rows["accelerator"]}, default=str)[:2000], flush=True
    )
    rows["cpu"] = run(tasks, config, jax.devices("cpu")[:1])
    gap = max(
        abs(a - b) / abs(b)
        for a, b in zip(rows["accelerator"]["objectives"], rows["cpu"]["objectives"], strict=True)
    )
    out = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": platform.node(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "config": args.config,
        "rows": rows,
        "max_relative_objective_difference": gap,
    }
    for name, row in rows.items():
        print(
            f"{name}: {row['devices'][0]} × {len(row['devices'])}: compile {row['compile_s']:.1f} s, "
            f"{len(tasks)} lifts in {row['solve_s']:.2f} s, iterations {row['iterations']}, "
            f"converged {row['statuses'].count('converged')}/{len(tasks)}"
        )
    print(f"largest relative objective difference, accelerator vs CPU: {gap:.2e}")
    if args.out:
        json.dump(out, open(args.out, "w"), indent=1)


if __name__ == "__main__":
    main()
