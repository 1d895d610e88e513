"""Which starts should the multi-start solve?  Every start kind solved on its own (one start, one
barrier rule), IPOPT from the initial guess in the same run; then, offline, any set of start kinds
as a multi-start (the better lift of its starts kept, as ``jaxlift.lift.better``: certified first,
then the lower objective) against IPOPT — the objective ratio (min / median / max), how many tasks
above 1.01, and the iterations the set costs.

    python experiments/study_starts.py --config experiments/grids/human_robot.toml --tasks variants \
        --out experiments/results/starts_human_robot_variants.json

A start kind is ``RULE:START``: RULE a barrier rule (``monotone``, ``quality``; ``Settings.
barrier_rule``), START ``guess`` (the initial guess), ``perturbed K`` (``lift.perturbed_guess``,
its K-th direction) or ``turned K`` (``lift.turned_robot``: the robot's arm turned to its K-th
posture; ``turned K size S``: with ``turned_robot``'s ``size`` S instead of its default).
``--sets`` names the multi-starts to report, each a ``+``-joined list of kinds;
``--reference FILE`` takes IPOPT's row from an earlier run, ``--again FILE ...`` reports sets over
the kinds of earlier runs joined.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
from provenance import provenance

KINDS = [
    "monotone:guess", "quality:guess", "monotone:perturbed 1", "quality:perturbed 1",
    "monotone:turned 1", "monotone:turned 2", "monotone:turned 3", "monotone:turned 4",
    "quality:turned 1", "quality:turned 2",
]
SETS = [
    "monotone:guess",
    "monotone:guess+quality:guess+monotone:perturbed 1+quality:perturbed 1",
    "monotone:guess+quality:guess+monotone:turned 1+quality:turned 1",
    "monotone:guess+monotone:turned 1+monotone:turned 2+monotone:turned 3",
    "monotone:guess+quality:guess+monotone:turned 1+monotone:turned 2",
    "monotone:guess+quality:guess+monotone:turned 1+quality:turned 1+monotone:turned 2+quality:turned 2",
    "monotone:guess+quality:guess+monotone:perturbed 1+quality:perturbed 1"
    "+monotone:turned 1+quality:turned 1",
    "+".join(KINDS),
]


def starts(kind: str, x0, lo, hi, problem) -> tuple[str, np.ndarray]:
    """``(barrier rule, starting points)`` of a start kind (the module docstring)."""
    from jaxlift.lift import perturbed_guess, turned_robot

    rule, start = kind.split(":")
    if start == "guess":
        return rule, x0
    name, k, *size = start.split()
    if name == "perturbed":
        return rule, perturbed_guess(x0, lo, hi, int(k))
    assert name == "turned" and (not size or size[0] == "size"), kind
    return rule, turned_robot(problem, x0, lo, hi, int(k), *(float(v) for v in size[1:]))


def runs(paths: list[Path]) -> tuple[dict, dict]:
    """``(kinds, ipopt)`` of earlier ``--out`` files of the same tasks: their kinds joined, and
    the IPOPT row they share."""
    records = [json.loads(path.read_text()) for path in paths]
    kinds = {name: kind for record in records for name, kind in record["kinds"].items()}
    assert all(r["ipopt"]["objectives"] == records[0]["ipopt"]["objectives"] for r in records), paths
    return kinds, records[0]["ipopt"]


def best_of(records: list[dict]) -> dict:
    """The record of a multi-start's kept lift among one task's starts (``lift.preference``, the
    order ``lift.better`` keeps; the first of equals, as the multi-start keeps the held lift)."""
    from jaxlift.lift import preference

    return max(records, key=lambda r: preference(r["rank"], r["objective"]))


def report(kinds: dict, ipopt: dict, sets: list[str]) -> list[dict]:
    """Per set: the kept lifts' ratios to IPOPT (tasks where both converged), the sum of the set's
    iterations per task, and how many converged."""
    rows = []
    n = len(ipopt["objectives"])
    for text in sets:
        members = text.split("+")
        kept = [
            best_of([{k: kinds[m][k][i] for k in ("rank", "objective")} for m in members]) for i in range(n)
        ]
        ok = np.array([r["rank"] > 0 for r in kept]) & np.array(ipopt["converged"])
        ratio = np.array([r["objective"] for r in kept])[ok] / np.array(ipopt["objectives"])[ok]
        iterations = [sum(kinds[m]["iterations"][i] for m in members) for i in range(n)]
        row = {
            "set": text, "starts": len(members), "converged": int(ok.sum()),
            "certified": sum(r["rank"] == 2 for r in kept),
            "ratio_min": float(ratio.min()), "ratio_median": float(np.median(ratio)),
            "ratio_max": float(ratio.max()), "above_1.01": int((ratio > 1.01).sum()),
            "above_1.05": int((ratio > 1.05).sum()),
            "median_iterations": statistics.median(iterations),
            "solve_s": sum(kinds[m]["solve_s"] for m in members),
            "ratios": (np.array([r["objective"] for r in kept]) / np.array(ipopt["objectives"])).tolist(),
        }
        rows.append(row)
        print(
            f"{row['starts']} starts, {text}: {row['converged']} of {n} converged "
            f"({row['certified']} certified); "
            f"objective / IPOPT {row['ratio_min']:.3f} / {row['ratio_median']:.3f} / {row['ratio_max']:.3f}, "
            f"{row['above_1.01']} above 1.01 ({row['above_1.05']} above 1.05); "
            f"median {row['median_iterations']} it; {row['solve_s']:.1f} s solving",
            flush=True,
        )
    return rows


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--tasks", choices=["variants", "bench64"], default="variants")
    parser.add_argument("--config", type=Path, default=None, help="a TOML [problem] (default: the default)")
    parser.add_argument("--kinds", nargs="*", default=KINDS)
    parser.add_argument("--sets", nargs="*", default=SETS)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--again", type=Path, nargs="*", default=None,
        help="report the sets of earlier --out files of the same tasks (their kinds joined)",
    )
    parser.add_argument(
        "--reference", type=Path, default=None,
        help="take IPOPT's row from an earlier --out of the same tasks (not solved again)",
    )
    args = parser.parse_args()

    if args.again:
        report(*runs(args.again), args.sets)
        return

    import jaxlift.runtime

    jaxlift.runtime.ensure()
    from jaxlift.grid import load_grid, load_problem_config
    from jaxlift.lift import SINGLE_START, _inputs, rank, solve_tasks
    from jaxlift.problem import ProblemConfig
    from jaxlift.solvers.alm import Settings
    from jaxlift.task import paper_variants

    config = load_problem_config(args.config) if args.config else ProblemConfig()
    if args.tasks == "variants":
        tasks = paper_variants()
    else:
        tasks = load_grid(Path(__file__).parent / "grids" / "bench64.toml").tasks()
    problem, _, _, _, x0, bounds = _inputs(tasks, config)
    lo, hi = np.stack([b[0] for b in bounds]), np.stack([b[1] for b in bounds])

    record = {**provenance(), "config": str(config), "tasks": args.tasks, "kinds": {}}
    if args.reference:
        record["ipopt"] = json.loads(args.reference.read_text())["ipopt"]
        record["reference"] = str(args.reference)
        assert len(record["ipopt"]["objectives"]) == len(tasks), args.reference
    else:
        t0 = time.perf_counter()
        ipopt = solve_tasks(tasks, config, solver="ipopt")
        record["ipopt"] = {
            "objectives": [float(r.objective) for r in ipopt],
            "converged": [r.solver_converged for r in ipopt],
            "iterations": [int(r.iterations) for r in ipopt],
            "solve_s": time.perf_counter() - t0,
        }
    print(f"ipopt: {sum(record['ipopt']['converged'])} of {len(tasks)} converged, "
          f"median {statistics.median(record['ipopt']['iterations'])} it", flush=True)
    for kind in args.kinds:
        rule, x_start = starts(kind, x0, lo, hi, problem)
        t0 = time.perf_counter()
        results = solve_tasks(
            tasks, config, x0=x_start, settings=Settings(barrier_rule=rule), multi_start=SINGLE_START
        )
        record["kinds"][kind] = {
            "rank": [rank(r) for r in results],
            "objective": [float(r.objective) for r in results],
            "iterations": [int(r.iterations) for r in results],
            "solve_s": time.perf_counter() - t0,
        }
        print(f"{kind}: {sum(np.array(record['kinds'][kind]['rank']) > 0)} converged, "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
        if args.out:
            args.out.write_text(json.dumps(record, indent=1))
    record["sets"] = report(record["kinds"], record["ipopt"], [s for s in args.sets
                                                                if set(s.split("+")) <= set(record["kinds"])])
    if args.out:
        args.out.write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
