"""Benchmark ``jaxlift.dynamics`` inverse dynamics against Pinocchio's RNEA.

For each chain (human arm, Sawyer, box), in one run and on the same states:

1. ``--states`` random states, fixed seed: ``q`` uniform within ``[q_lower, q_upper]`` (``±1``
   where a limit is infinite), ``qd`` and ``qdd`` standard normal;
2. two batched evaluations of the same states:

   - *plain*: ``jax.jit(jax.vmap(inverse_dynamics))``;
   - *chunked*: ``jax.jit(lambda q, qd, qdd: inverse_dynamics_batch(chain, q, qd, qdd,
     chunk_size=CS))`` (``lax.map(batch_size=CS)``; ``--chunk-size``, default 64);

   and for each, the compile time for that batch shape (``.lower(...).compile()`` of one fresh
   jitted function, and separately the wall time of the first call of another fresh one), plus
   the same for the single-state jitted function;
3. batched throughput: median over ``--repeats`` of each compiled batched call
   (``block_until_ready``), as µs per state and states per second.  The repeats are interleaved
   (plain, chunked, Pinocchio, plain, chunked, ...) so that slow phases of a noisy machine hit
   all three alike;
4. single-state: median µs per call of the jitted single-state function (calls in a loop, each
   blocked), i.e. mostly dispatch overhead;
5. Pinocchio: ``pin.rnea`` in a Python loop over the same states (median over repeats, µs per
   state; the states are split into per-state NumPy arrays beforehand, so the loop times the
   call and the loop only), and ``max |ours - pinocchio|`` over the whole batch for both batched
   versions.

Everything runs on ONE core: before JAX is imported the script sets
``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` (added to any ``XLA_FLAGS`` already set),
``OMP_NUM_THREADS=1`` and friends (Pinocchio and NumPy single-threaded), and pins the process,
hence every thread it later starts, to CPU 0 with ``os.sched_setaffinity(0, {0})`` where the
platform has it (``--cpu`` picks another core).  Pinocchio's RNEA is single-threaded anyway.

Usage::

    python experiments/bench_dynamics.py                       # 20000 states, 7 repeats, CS 64
    python experiments/bench_dynamics.py --states 100000 --chains sawyer --json out.json
"""

from __future__ import annotations

import argparse
import os
import sys

# --- one core, set before jax / numpy / pinocchio are imported ------------------------------------
_FLAGS = "--xla_cpu_multi_thread_eigen=false"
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
from jaxlift.dynamics import SCAN_UNROLL, inverse_dynamics, inverse_dynamics_batch  # noqa: E402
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
        "SCAN_UNROLL": SCAN_UNROLL,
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


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _median_time(fn, repeats: int) -> float:
    return statistics.median(_timed(fn) for _ in range(repeats))


def _compile_times(make, args) -> tuple[float, float, object]:
    """(lower + compile s, first call s, compiled) for two fresh jitted functions from ``make``."""
    t0 = time.perf_counter()
    compiled = make().lower(*args).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(make()(*args))
    first_call_s = time.perf_counter() - t0
    return compile_s, first_call_s, compiled


def bench_chain(name: str, n_states: int, repeats: int, single_calls: int, seed: int,
                chunk_size: int) -> dict:
    chain = CHAINS[name]()
    rng = np.random.default_rng(seed)
    q, qd, qdd = sample_states(chain, n_states, rng)
    qj, qdj, qddj = (jax.device_put(x) for x in (q, qd, qdd))
    batch_args = (qj, qdj, qddj)
    out = {"chain": name, "n": chain.n, "states": n_states, "chunk_size": chunk_size}

    def make_plain():
        return jax.jit(jax.vmap(lambda q, qd, qdd: inverse_dynamics(chain, q, qd, qdd)))

    def make_chunked():
        return jax.jit(lambda q, qd, qdd: inverse_dynamics_batch(chain, q, qd, qdd, chunk_size=chunk_size))

    def make_single():
        return jax.jit(lambda q, qd, qdd: inverse_dynamics(chain, q, qd, qdd))

    # compile: .lower().compile() of one fresh function, first call of another fresh one.
    out["compile_plain_s"], out["first_call_plain_s"], plain = _compile_times(make_plain, batch_args)
    out["compile_chunked_s"], out["first_call_chunked_s"], chunked = _compile_times(make_chunked, batch_args)
    s_args = (qj[0], qdj[0], qddj[0])
    out["compile_single_s"], out["first_call_single_s"], _ = _compile_times(make_single, s_args)
    single = make_single()
    single(*s_args).block_until_ready()

    cost = plain.cost_analysis()
    if isinstance(cost, list):
        cost = cost[0] if cost else {}
    if cost and "flops" in cost:
        out["hlo_flops_per_state"] = float(cost["flops"]) / n_states
        out["hlo_bytes_per_state"] = float(cost.get("bytes accessed", float("nan"))) / n_states

    # Pinocchio RNEA from Python, on the same states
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

    # batched throughput, interleaved repeats (after one warm-up call each)
    tau_plain = np.asarray(plain(*batch_args).block_until_ready())
    tau_chunked = np.asarray(chunked(*batch_args).block_until_ready())
    run_pin()
    runs = {
        "plain": lambda: plain(*batch_args).block_until_ready(),
        "chunked": lambda: chunked(*batch_args).block_until_ready(),
        "pinocchio": run_pin,
    }
    times = {key: [] for key in runs}
    for _ in range(repeats):
        for key, fn in runs.items():
            times[key].append(_timed(fn))
    for key in ("plain", "chunked"):
        t = statistics.median(times[key])
        out[f"{key}_s"] = t
        out[f"{key}_us_per_state"] = t / n_states * 1e6
        out[f"{key}_states_per_s"] = n_states / t
        out[f"{key}_us_per_state_min_max"] = [min(times[key]) / n_states * 1e6,
                                              max(times[key]) / n_states * 1e6]
    out["pinocchio_us_per_state"] = statistics.median(times["pinocchio"]) / n_states * 1e6
    out["pinocchio_us_per_state_min_max"] = [min(times["pinocchio"]) / n_states * 1e6,
                                             max(times["pinocchio"]) / n_states * 1e6]
    out["ratio_plain_over_pinocchio"] = out["plain_us_per_state"] / out["pinocchio_us_per_state"]
    out["ratio_chunked_over_pinocchio"] = out["chunked_us_per_state"] / out["pinocchio_us_per_state"]
    out["speedup_chunked_over_plain"] = out["plain_us_per_state"] / out["chunked_us_per_state"]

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

    theirs = np.stack([rnea(model, data, qi, vi, ai).copy() for qi, vi, ai in states])
    out["max_abs_dtau_plain"] = float(np.abs(tau_plain - theirs).max())
    out["max_abs_dtau_chunked"] = float(np.abs(tau_chunked - theirs).max())
    out["max_abs_chunked_minus_plain"] = float(np.abs(tau_chunked - tau_plain).max())
    out["max_abs_tau"] = float(np.abs(theirs).max())
    return out


COMPILE_COLUMNS = [
    ("chain", "chain", "{}"),
    ("n", "n", "{}"),
    ("states", "states", "{}"),
    ("plain: lower+compile (s)", "compile_plain_s", "{:.2f}"),
    ("plain: first call (s)", "first_call_plain_s", "{:.2f}"),
    ("chunked: lower+compile (s)", "compile_chunked_s", "{:.2f}"),
    ("chunked: first call (s)", "first_call_chunked_s", "{:.2f}"),
    ("single: lower+compile (s)", "compile_single_s", "{:.2f}"),
]

SPEED_COLUMNS = [
    ("chain", "chain", "{}"),
    ("states", "states", "{}"),
    ("plain µs/state", "plain_us_per_state", "{:.3f}"),
    ("chunked µs/state", "chunked_us_per_state", "{:.3f}"),
    ("chunked states/s", "chunked_states_per_s", "{:,.0f}"),
    ("pinocchio µs/state", "pinocchio_us_per_state", "{:.3f}"),
    ("plain/pin", "ratio_plain_over_pinocchio", "{:.2f}"),
    ("chunked/pin", "ratio_chunked_over_pinocchio", "{:.2f}"),
    ("single µs/call", "single_us_per_call", "{:.1f}"),
    ("max \\|Δτ\\| plain", "max_abs_dtau_plain", "{:.1e}"),
    ("max \\|Δτ\\| chunked", "max_abs_dtau_chunked", "{:.1e}"),
]


def markdown_table(rows, columns) -> str:
    lines = ["| " + " | ".join(c[0] for c in columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        lines.append("| " + " | ".join(fmt.format(row[key]) for _, key, fmt in columns) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--states", type=int, default=20000, help="random states per chain")
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats (median reported)")
    parser.add_argument("--chains", nargs="+", default=list(CHAINS), choices=list(CHAINS))
    parser.add_argument("--chunk-size", type=int, default=64, help="chunk_size of inverse_dynamics_batch")
    parser.add_argument("--single-calls", type=int, default=2000, help="single-state calls per repeat")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cpu", type=int, default=0, help="core to pin to (read before jax import)")
    parser.add_argument("--json", metavar="OUT", help="also write the results as JSON")
    args = parser.parse_args(argv)

    t_start = time.perf_counter()
    info = machine_info()
    for key, value in info.items():
        print(f"{key}: {value}")
    jax.numpy.zeros(1).block_until_ready()  # start the backend before any timing

    rows = []
    for name in args.chains:
        row = bench_chain(name, args.states, args.repeats, args.single_calls, args.seed, args.chunk_size)
        rows.append(row)
        print(
            f"{name}: done, max |Δτ| plain {row['max_abs_dtau_plain']:.2e}, chunked "
            f"{row['max_abs_dtau_chunked']:.2e}, chunked - plain {row['max_abs_chunked_minus_plain']:.1e} "
            f"(max |τ| = {row['max_abs_tau']:.1f})",
            flush=True,
        )
    print()
    print(f"chunk_size = {args.chunk_size}, repeats = {args.repeats}")
    print()
    print(markdown_table(rows, COMPILE_COLUMNS))
    print()
    print(markdown_table(rows, SPEED_COLUMNS))
    print()
    for r in rows:
        lo_p, hi_p = r["plain_us_per_state_min_max"]
        lo_c, hi_c = r["chunked_us_per_state_min_max"]
        lo_n, hi_n = r["pinocchio_us_per_state_min_max"]
        print(
            f"{r['chain']}: min..max over repeats, µs/state: plain {lo_p:.2f}..{hi_p:.2f}, "
            f"chunked {lo_c:.2f}..{hi_c:.2f}, pinocchio {lo_n:.2f}..{hi_n:.2f}"
        )
    for r in rows:
        if "hlo_flops_per_state" in r:
            print(
                f"{r['chain']}: HLO cost analysis (plain) {r['hlo_flops_per_state']:.0f} flops/state, "
                f"{r['hlo_bytes_per_state']:.0f} bytes accessed/state "
                "(XLA counts each lax.scan body once, not n times: a lower bound)"
            )
    total = time.perf_counter() - t_start
    print(f"total wall time: {total:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"info": info, "args": vars(args), "total_s": total, "results": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
