"""Benchmark ``jaxlift.dynamics.inverse_dynamics`` against Pinocchio's RNEA (issue 2).

For each chain (human arm, Sawyer, box), in one run:

1. ``--states`` random states, fixed seed: ``q`` uniform within ``[q_lower, q_upper]`` (``±1``
   where a limit is infinite), ``qd`` and ``qdd`` standard normal;
2. compile time of ``jax.jit(jax.vmap(inverse_dynamics))`` for that batch shape (``.lower(...)
   .compile()``, and separately the wall time of the first call of a fresh jitted function), and
   the same for the single-state jitted function;
3. batched throughput: median over ``--repeats`` of the compiled batched call
   (``block_until_ready``), as µs per state and states per second;
4. single-state: median µs per call of the jitted single-state function (calls in a loop, each
   blocked), i.e. mostly dispatch overhead;
5. Pinocchio: ``pin.rnea`` in a Python loop over the same states (median over repeats, µs per
   state; the states are split into per-state NumPy arrays beforehand, so the loop times the
   call and the loop only), and ``max |ours - pinocchio|`` over the whole batch.

Everything runs on ONE core: before JAX is imported the script sets
``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`` (added to any
``XLA_FLAGS`` already set), ``OMP_NUM_THREADS=1`` and friends (Pinocchio and NumPy single-threaded),
and pins the process, hence every thread it later starts, to CPU 0 with
``os.sched_setaffinity(0, {0})`` where the platform has it (``--cpu`` picks another core).
Pinocchio's RNEA is single-threaded anyway.

Usage::

    python experiments/bench_dynamics.py                       # 20000 states, 7 repeats
    python experiments/bench_dynamics.py --states 100000 --chains sawyer --json out.json
"""

from __future__ import annotations

import argparse
import os
import sys

# --- one core, set before jax / numpy / pinocchio are imported ------------------------------------
_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAGS).strip()
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"


def _pin_to_core(argv) -> str:
    cpu = 0
    if "--cpu" in argv:
        cpu = int(argv[argv.index("--cpu") + 1])
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {sorted(os.sched_getaffinity(0))}"
    return "not pinned (no os.sched_setaffinity)"


_AFFINITY = _pin_to_core(sys.argv)

import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

import jaxlift  # noqa: E402  (enables float64)
from jaxlift import models  # noqa: E402
from jaxlift.dynamics import inverse_dynamics  # noqa: E402
from jaxlift.models.pinocchio import to_pinocchio  # noqa: E402

CHAINS = {"human_arm": models.human_arm, "sawyer": models.sawyer, "box": models.box}


def machine_info() -> dict:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        date = subprocess.run(["date", "-u"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        date = datetime.datetime.now(datetime.UTC).strftime("%a %b %d %H:%M:%S UTC %Y")
    return {
        "date": date,
        "machine": platform.machine(),
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "affinity": _AFFINITY,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": getattr(jax.lib, "__version__", None) or _jaxlib_version(),
        "pin": pin.__version__,
        "jaxlift": jaxlift.__version__,
        "XLA_FLAGS": os.environ["XLA_FLAGS"],
        "backend": jax.default_backend(),
    }


def _jaxlib_version() -> str:
    import jaxlib

    return jaxlib.__version__


def sample_states(chain, n_states: int, rng: np.random.Generator):
    lower = np.where(np.isfinite(chain.q_lower), chain.q_lower, -1.0)
    upper = np.where(np.isfinite(chain.q_upper), chain.q_upper, 1.0)
    q = rng.uniform(lower, upper, size=(n_states, chain.n))
    qd = rng.standard_normal((n_states, chain.n))
    qdd = rng.standard_normal((n_states, chain.n))
    return q, qd, qdd


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_chain(name: str, n_states: int, repeats: int, single_calls: int, seed: int) -> dict:
    chain = CHAINS[name]()
    rng = np.random.default_rng(seed)
    q, qd, qdd = sample_states(chain, n_states, rng)
    qj, qdj, qddj = (jax.device_put(x) for x in (q, qd, qdd))
    out = {"chain": name, "n": chain.n, "states": n_states}

    def make_batched():
        return jax.jit(jax.vmap(lambda q, qd, qdd: inverse_dynamics(chain, q, qd, qdd)))

    def make_single():
        return jax.jit(lambda q, qd, qdd: inverse_dynamics(chain, q, qd, qdd))

    # compile: .lower().compile() of one fresh function, first call of another fresh one.
    t0 = time.perf_counter()
    lowered = make_batched().lower(qj, qdj, qddj)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    out["lower_batched_s"], out["compile_batched_s"] = t1 - t0, t2 - t0
    t0 = time.perf_counter()
    make_batched()(qj, qdj, qddj).block_until_ready()
    out["first_call_batched_s"] = time.perf_counter() - t0

    s_args = (qj[0], qdj[0], qddj[0])
    t0 = time.perf_counter()
    make_single().lower(*s_args).compile()
    out["compile_single_s"] = time.perf_counter() - t0
    single = make_single()
    t0 = time.perf_counter()
    single(*s_args).block_until_ready()
    out["first_call_single_s"] = time.perf_counter() - t0

    cost = compiled.cost_analysis()
    if isinstance(cost, list):
        cost = cost[0] if cost else {}
    if cost and "flops" in cost:
        out["hlo_flops_per_state"] = float(cost["flops"]) / n_states
        out["hlo_bytes_per_state"] = float(cost.get("bytes accessed", float("nan"))) / n_states

    # batched throughput
    tau = compiled(qj, qdj, qddj).block_until_ready()  # warm-up
    t = _median_time(lambda: compiled(qj, qdj, qddj).block_until_ready(), repeats)
    out["batched_s"] = t
    out["batched_us_per_state"] = t / n_states * 1e6
    out["batched_states_per_s"] = n_states / t

    # single-state jitted calls (dispatch overhead)
    k = min(single_calls, n_states)
    singles = [(qj[i], qdj[i], qddj[i]) for i in range(k)]
    for args in singles[:10]:
        single(*args).block_until_ready()

    def run_single():
        for args in singles:
            single(*args).block_until_ready()

    out["single_calls"] = k
    out["single_us_per_call"] = _median_time(run_single, repeats) / k * 1e6

    # Pinocchio RNEA from Python
    model = to_pinocchio(chain)
    data = model.createData()
    states = [
        (np.ascontiguousarray(q[i]), np.ascontiguousarray(qd[i]), np.ascontiguousarray(qdd[i]))
        for i in range(n_states)
    ]
    rnea = pin.rnea

    def run_pin():
        for qi, vi, ai in states:
            rnea(model, data, qi, vi, ai)

    run_pin()  # warm-up
    t = _median_time(run_pin, repeats)
    out["pinocchio_us_per_state"] = t / n_states * 1e6
    out["ratio_batched_over_pinocchio"] = out["batched_us_per_state"] / out["pinocchio_us_per_state"]

    theirs = np.stack([rnea(model, data, qi, vi, ai).copy() for qi, vi, ai in states])
    diff = np.abs(np.asarray(tau) - theirs)
    out["max_abs_dtau"] = float(diff.max())
    out["max_abs_tau"] = float(np.abs(theirs).max())
    return out


COLUMNS = [
    ("chain", "chain", "{}"),
    ("n", "n", "{}"),
    ("states", "states", "{}"),
    ("compile batched (s)", "compile_batched_s", "{:.2f}"),
    ("first call batched (s)", "first_call_batched_s", "{:.2f}"),
    ("compile single (s)", "compile_single_s", "{:.2f}"),
    ("batched µs/state", "batched_us_per_state", "{:.3f}"),
    ("batched states/s", "batched_states_per_s", "{:,.0f}"),
    ("single µs/call", "single_us_per_call", "{:.1f}"),
    ("pinocchio µs/state", "pinocchio_us_per_state", "{:.3f}"),
    ("ratio ours/pinocchio (batched)", "ratio_batched_over_pinocchio", "{:.2f}"),
    ("max \\|Δτ\\|", "max_abs_dtau", "{:.1e}"),
]


def markdown_table(rows) -> str:
    lines = ["| " + " | ".join(c[0] for c in COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(fmt.format(row[key]) for _, key, fmt in COLUMNS) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=20000, help="random states per chain")
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats (median reported)")
    parser.add_argument("--chains", nargs="+", default=list(CHAINS), choices=list(CHAINS))
    parser.add_argument("--single-calls", type=int, default=2000, help="single-state calls per repeat")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cpu", type=int, default=0, help="core to pin to (read before jax import)")
    parser.add_argument("--json", metavar="OUT", help="also write the results as JSON")
    args = parser.parse_args(argv)

    info = machine_info()
    for key, value in info.items():
        print(f"{key}: {value}")
    jax.numpy.zeros(1).block_until_ready()  # start the backend before any timing

    rows = []
    for name in args.chains:
        row = bench_chain(name, args.states, args.repeats, args.single_calls, args.seed)
        rows.append(row)
        print(
            f"{name}: done, max |Δτ| = {row['max_abs_dtau']:.2e} (max |τ| = {row['max_abs_tau']:.1f})",
            flush=True,
        )
    print()
    print(markdown_table(rows))
    if any("hlo_flops_per_state" in r for r in rows):
        print()
        for r in rows:
            if "hlo_flops_per_state" in r:
                print(
                    f"{r['chain']}: HLO cost analysis {r['hlo_flops_per_state']:.0f} flops/state, "
                    f"{r['hlo_bytes_per_state']:.0f} bytes accessed/state"
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"info": info, "args": vars(args), "results": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
