"""Are the batched solver's lifts that end above IPOPT's local minima, or points where a descent
direction is left?  The second-order check at each converged lift, ours (the default
multi-start) and IPOPT's (one start), of the same tasks: the Lagrangian's Hessian (the solver's
own, at the lift's multipliers) reduced to the null space of the active constraints — the
equalities, the inequalities and bounds with z > ratio · s — has its smallest eigenvalue > 0 at
a strict local minimum (second-order sufficient condition, strict complementarity assumed);
a negative one is a direction of negative curvature the solver stopped in.  Two active sets:
``z > s`` (what ``jaxlift.sensitivity`` calls active) and ``z > 100 s`` (the strongly active
ones only: the larger null space, the stricter check where constraints are weakly active).

    python experiments/study_second_order.py --config experiments/grids/human_robot.toml \\
        --tasks 8 11 20 23 27 41 47 49 59 0 1 2 --out experiments/results/second_order_human_robot.json

``--tasks``: indices into ``experiments/grids/bench64.toml``'s tasks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from provenance import provenance


def reduced_hessian(problem, point, params, ratio: float) -> dict:
    """Eigenvalues of Zᵀ H Z at ``point`` (Z an orthonormal basis of the null space of the active
    constraints' Jacobian; constraints active where z > ``ratio`` · s)."""
    from jaxlift.sensitivity import active_set

    x, nu, z, _ = point
    n = x.shape[0]
    _, _, _, _, Jc, Jg = (np.asarray(a) for a in problem.linearize(x, params))
    H = np.asarray(problem.lagrangian_hessian(x, 1.0, nu, z[: problem.n_ineq], params))
    free, active = (np.asarray(mask) > 0.5 for mask in active_set(problem, point, params, ratio))
    A = np.concatenate([Jc, Jg[active], np.eye(n)[~free]])
    _, sv, vt = np.linalg.svd(A)
    rank = int((sv > 1e-9 * sv[0]).sum())
    Z = vt[rank:].T
    w, u = np.linalg.eigh(Z.T @ H @ Z) if Z.shape[1] else (np.zeros(0), np.zeros((0, 0)))
    scale = np.abs(w).max() if w.size else 1.0
    return {
        "direction": (Z @ u[:, 0]).tolist() if w.size else None,
        "active_rows": int(A.shape[0]),
        "rank": rank,
        "null_space": int(Z.shape[1]),
        "smallest": float(w.min()) if w.size else float("nan"),
        "smallest_over_largest": float(w.min() / scale) if w.size else float("nan"),
        "n_negative": int((w < -1e-8 * scale).sum()),
        "most_negative_5": [float(v) for v in w[:5]],
    }


def check(result, ratios=(1.0, 100.0)) -> dict:
    from jaxlift.problem import make_params
    from jaxlift.sensitivity import _problem_and_point, dual_residual

    problem, point = _problem_and_point(result)
    params = make_params(result.task)
    row = {
        "objective": float(result.objective),
        "status": result.status,
        "start": result.start,
        "dual_residual": float(np.abs(dual_residual(problem, *point[:3], params)).max()),
    }
    for ratio in ratios:
        hessian = reduced_hessian(problem, point, params, ratio)
        row[f"z_over_s_{ratio:g}"] = {k: v for k, v in hessian.items() if k != "direction"}
    return row


def most_negative_direction(result) -> np.ndarray:
    """The most negatively curved direction (n,) at a lift (z > s), scaled to max |·| = 1."""
    from jaxlift.problem import make_params
    from jaxlift.sensitivity import _problem_and_point

    problem, point = _problem_and_point(result)
    d = np.asarray(reduced_hessian(problem, point, make_params(result.task), 1.0)["direction"])
    return d / np.abs(d).max()


def escape(tasks, ids, config, lifts, sizes, warm: bool) -> list[dict]:
    """Each lift moved by ±T along its most negatively curved direction (z > s), then solved again
    from there in one batch (one start; the lift's multipliers where ``warm``, else cold duals):
    does a descent direction lead lower?"""
    from jaxlift.lift import SINGLE_START, _inputs, solve_tasks, warm_start

    _, _, _, _, _, bounds = _inputs(tasks, config)
    starts, labels = [], []
    for i, lift in enumerate(lifts):
        d = most_negative_direction(lift)
        for size in sizes:
            for sign in (1.0, -1.0):
                starts.append(np.clip(np.asarray(lift.x) + sign * size * d, *bounds[i]))
                labels.append((i, sign * size))
    duals = None
    if warm:  # the lift's multipliers, as a warm start from it (lift.warm_start), at the moved x
        _, duals = warm_start([lifts[i] for i, _ in labels])
    again = solve_tasks(
        [tasks[i] for i, _ in labels], config, x0=np.stack(starts), duals=duals, multi_start=SINGLE_START
    )
    rows = []
    for (i, step), result in zip(labels, again, strict=True):
        rows.append({
            "task": ids[i], "step": step, "status": result.status, "iterations": int(result.iterations),
            "objective_over_ours": float(result.objective / lifts[i].objective),
        })
        print(f"escape task {ids[i]} step {step:+g}: {result.status} after {result.iterations} it, "
              f"{result.objective / lifts[i].objective:.4f} x ours", flush=True)
    return rows


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--config", type=Path, default=None, help="a TOML [problem] (default: the default)")
    parser.add_argument("--tasks", type=int, nargs="+", required=True, help="indices into bench64's tasks")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--escape", type=float, nargs="*", default=None, metavar="T",
        help="also solve each task again (one start) from our lift moved by ±T (max |Δx|, "
        "scaled units) along its reduced Hessian's most negative eigenvector",
    )
    parser.add_argument("--escape-warm", action="store_true", help="the escapes start from the lift's duals")
    args = parser.parse_args()

    import jaxlift.runtime

    jaxlift.runtime.ensure()
    from jaxlift.grid import load_grid, load_problem_config
    from jaxlift.lift import solve_tasks
    from jaxlift.problem import ProblemConfig

    config = load_problem_config(args.config) if args.config else ProblemConfig()
    every = load_grid(Path(__file__).parent / "grids" / "bench64.toml").tasks()
    tasks = [every[i] for i in args.tasks]
    ours = solve_tasks(tasks, config)
    ipopt = solve_tasks(tasks, config, solver="ipopt")
    record = {**provenance(), "config": str(config), "tasks": args.tasks, "rows": []}
    if args.escape:
        record["escape"] = escape(tasks, args.tasks, config, ours, args.escape, args.escape_warm)
    for i, mine, theirs in zip(args.tasks, ours, ipopt, strict=True):
        row = {"task": i, "ours": check(mine), "ipopt": check(theirs)}
        row["ratio"] = row["ours"]["objective"] / row["ipopt"]["objective"]
        record["rows"].append(row)
        summary = {
            who: "{:.3g} ({}), {:.3g} ({})".format(
                row[who]["z_over_s_1"]["smallest"], row[who]["z_over_s_1"]["n_negative"],
                row[who]["z_over_s_100"]["smallest"], row[who]["z_over_s_100"]["n_negative"],
            )
            for who in ("ours", "ipopt")
        }
        print(
            f"task {i}: ours / IPOPT {row['ratio']:.4f}; smallest reduced eigenvalue (negative ones) "
            f"at z > s, z > 100 s: ours {summary['ours']}, IPOPT {summary['ipopt']}; dual residual "
            f"{row['ours']['dual_residual']:.1e} / {row['ipopt']['dual_residual']:.1e}",
            flush=True,
        )
        if args.out:
            args.out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
