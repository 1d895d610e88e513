"""What bounds the batched solver's throughput ratio to IPOPT (the goal: ≥ 10×).

IPOPT's callbacks are the same jitted JAX derivatives that the batched solver evaluates at every
iteration, so a cheaper derivative speeds up both.  On the paper's task (default configuration,
one CPU device, one process, the CLI's XLA flags) this measures, side by side:

* the batched solver's wall time per iteration (medians of ``--rounds`` solves after the
  compile) with every evaluation of the problem's functions (values, linearisation, Newton
  matrix) run once, twice and three times — the same iterates, so the slope is ``D``, the time
  per iteration the shared derivatives and values take inside the solver's loop;
* IPOPT's wall time per iteration and its callbacks' share (``IpoptStats.callback_time_s``).

With ``f_ours = D / (our iteration)`` and ``f_ipopt = callbacks / (IPOPT's iteration)``, derivatives
k times cheaper (and nothing else changed: the same iterations, the same solver work) turn a
measured ratio R₁ into ``R(k) = R₁ · ((1 − f_ipopt) + f_ipopt / k) / ((1 − f_ours) + f_ours / k)``.
R₁ is taken from a bench_solve JSON (``--bench``: its 64-task rows, the batched solver on its
largest device count against IPOPT).

    python experiments/study_ratio_bound.py --bench experiments/results/solve_default_1ae0754.json
"""

from __future__ import annotations

import argparse
import json
import time

from jaxlift.runtime import start_cpu_backend, xla_cpu_flags

xla_cpu_flags()
start_cpu_backend()

import jax  # noqa: E402
import numpy as np  # noqa: E402
from paper_ipopt import ipopt_breakdown  # noqa: E402

from jaxlift.problem import LiftProblem, ProblemConfig, make_params  # noqa: E402
from jaxlift.solvers import alm  # noqa: E402
from jaxlift.solvers.nlp import NLP  # noqa: E402
from jaxlift.task import paper_task  # noqa: E402


def repeated(functions: NLP, times: int, zero) -> NLP:
    """``functions`` whose every evaluation runs ``times`` times (at ``x + zero``, ``zero`` a
    runtime 0 that XLA cannot fold away) and returns the first's values unchanged (``+ 0 ·``
    the others'): the same iterates and iterations, ``times`` × the derivative work."""
    if times == 1:
        return functions

    def again(fn):
        def run(x, *rest):
            out = fn(x, *rest)
            for _ in range(times - 1):
                other = fn(x + zero, *rest)
                out = jax.tree_util.tree_map(lambda a, b: a + 0.0 * b, out, other)
            return out

        return run

    return functions._replace(**{k: again(v) for k, v in functions._asdict().items() if v is not None})


def ours(config, rounds: int, repeats=(1, 2, 3)) -> dict:
    """The batched solver on the paper's task with every evaluation of its problem functions run
    1, 2 and 3 times (the same iterates up to the last bits): the wall time per iteration of
    each, the medians of ``rounds`` solves taken in turn (1, 2, 3, 1, 2, 3, ...), and the
    least-squares slope, D = the derivative work per iteration *in the loop*; S = the 1× time − D
    is the solver's own."""
    problem = LiftProblem(config)
    params = make_params(paper_task())
    x0 = jax.jit(problem.initial_guess)(params)
    lo, hi = problem.bounds(params)
    zero = 0.0 * params.box.mass[-1]  # a runtime zero
    runs, iterations, objectives = {}, {}, {}
    for times in repeats:
        functions = repeated(problem.solver_functions(), times, zero)
        runs[times] = jax.jit(lambda x0, params, lo, hi, f=functions: alm.solve(f, x0, params, lo, hi))
        state = jax.block_until_ready(runs[times](x0, params, lo, hi))
        iterations[times], objectives[times] = int(state.iterations), float(state.objective)
    # XLA compiles each program a little differently: the last bits, and so a few iterations, may move
    assert max(iterations.values()) <= 1.05 * min(iterations.values()), iterations
    assert np.ptp(list(objectives.values())) <= 1e-9 * abs(objectives[1]), objectives
    samples = {times: [] for times in repeats}
    for _ in range(rounds):
        for times in repeats:
            start = time.perf_counter()
            jax.block_until_ready(runs[times](x0, params, lo, hi))
            samples[times].append(time.perf_counter() - start)
    per = {times: 1e3 * float(np.median(samples[times])) / iterations[times] for times in repeats}
    slope, intercept = np.polyfit(np.asarray(repeats, float), [per[t] for t in repeats], 1)
    return {
        "iterations": iterations[repeats[0]],
        "iterations_by_repeats": {str(t): iterations[t] for t in repeats},
        "objective": objectives[repeats[0]],
        "solve_s": {str(t): [round(v, 3) for v in samples[t]] for t in repeats},
        "ms_per_iteration_by_repeats": {str(t): per[t] for t in repeats},
        "ms_per_iteration": per[repeats[0]],
        "derivatives_ms": float(slope),
        "derivatives_ms_first_copy": per[repeats[1]] - per[repeats[0]],
        "solver_own_ms": float(per[repeats[0]] - slope),
    }


def ipopt(config, rounds: int) -> dict:
    """IPOPT on the paper's task from the same initial guess (``paper_ipopt.ipopt_breakdown``,
    after one run that compiles): the median of ``rounds`` runs by solve time."""
    ipopt_breakdown(config)  # compiles
    runs = sorted((ipopt_breakdown(config) for _ in range(rounds)), key=lambda r: r["solve_s"])
    return {**runs[len(runs) // 2], "solve_s": [round(r["solve_s"], 3) for r in runs]}


def measured_ratio(bench_file: str) -> tuple[float, int]:
    """R₁ of a bench_solve JSON: 64 tasks, the batched solver on its most devices over IPOPT."""
    rows = json.load(open(bench_file))["rows"]
    ipopt_row = next(r for r in rows if r["solver"] == "ipopt")
    alm = max(
        (r for r in rows if r["solver"] == "alm" and r["tasks"] == ipopt_row["tasks"]),
        key=lambda r: r["devices"],
    )
    return alm["lifts_per_s"] / ipopt_row["lifts_per_s"], alm["devices"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", required=True, help="a bench_solve JSON with 64-task rows (R₁)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    config = ProblemConfig()
    mine = ours(config, args.rounds)
    theirs = ipopt(config, args.rounds)
    r1, devices = measured_ratio(args.bench)
    f_ours = mine["derivatives_ms"] / mine["ms_per_iteration"]
    f_ipopt = theirs["callback_ms_per_iteration"] / theirs["ms_per_iteration"]

    def ratio(k: float) -> float:
        return r1 * ((1 - f_ipopt) + f_ipopt / k) / ((1 - f_ours) + f_ours / k)

    by = ", ".join(f"{t}× {v:.2f}" for t, v in mine["ms_per_iteration_by_repeats"].items())
    print(
        f"batched solver: {mine['iterations']} iterations, ms each with the evaluations run {by}: "
        f"derivatives {mine['derivatives_ms']:.2f} ms, the solver's own {mine['solver_own_ms']:.2f} "
        f"(f_ours = {f_ours:.2f})"
    )
    print(
        f"IPOPT: {theirs['iterations']} iterations, {theirs['ms_per_iteration']:.2f} ms each, "
        f"callbacks {theirs['callback_ms_per_iteration']:.2f} ms (f_ipopt = {f_ipopt:.2f})"
    )
    print(f"R1 = {r1:.2f} ({args.bench}, {devices} devices)")
    f_first = mine["derivatives_ms_first_copy"] / mine["ms_per_iteration"]
    print(
        f"(the 2× − 1× difference alone: derivatives {mine['derivatives_ms_first_copy']:.2f} ms, "
        f"f_ours = {f_first:.2f}, free derivatives would give {r1 * (1 - f_ipopt) / (1 - f_first):.1f}×)"
    )
    print("| derivatives k× cheaper | ratio |\n|---|---|")
    ks = [1, 2, 4, 8, 16, float("inf")]
    for k in ks:
        print(f"| {k:g} | {ratio(k):.1f} |")
    # the k that gives 10× (ratio(k) is monotone in 1/k between R1 and ratio(inf))
    target = 10.0
    a, b = (1 - f_ipopt), f_ipopt
    c, d = (1 - f_ours), f_ours
    # r1 (a + b u) = target (c + d u), u = 1/k
    u = (target * c - r1 * a) / (r1 * b - target * d) if r1 * b != target * d else float("nan")
    needed = 1 / u if u > 0 else float("inf")
    print(f"10x needs derivatives {needed:.1f}x cheaper" if u > 0 else "10x is out of reach at these shares")
    if args.json:
        out = {
            "ours": mine,
            "ipopt": theirs,
            "r1": r1,
            "devices": devices,
            "f_ours": f_ours,
            "f_ipopt": f_ipopt,
            "ratio": {str(k): ratio(k) for k in ks},
            "k_for_10x": needed,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        }
        json.dump(out, open(args.json, "w"), indent=1)


if __name__ == "__main__":
    main()
