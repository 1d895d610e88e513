"""Which objective gives a lift a biomechanist believes?  The paper's task at the default
configuration under each named objective (``jaxlift.objectives``) and, with ``--robot-weights``,
the ``human_robot`` objective at other weights of the robot's effort: the paper's §5 claims and
the biomechanics checks (``jaxlift.report``) of each solve, one line per check.

    python experiments/study_objectives.py --robot-weights 0.1 10 --out experiments/results/objectives.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from jaxlift.lift import solve_task
from jaxlift.objectives import OBJECTIVES
from jaxlift.problem import ProblemConfig
from jaxlift.report import biomechanics, paper_claims
from jaxlift.task import paper_task


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot-weights", type=float, nargs="*", default=[], help="more human_robot weights")
    parser.add_argument("--solver", default="alm", choices=["alm", "ipopt"])
    parser.add_argument("--out", type=Path, default=None, help="JSON of every figure printed")
    args = parser.parse_args()
    configs = {name: o.applied_to(ProblemConfig()) for name, o in OBJECTIVES.items()}
    for w in args.robot_weights:
        configs[f"human_robot w={w:g}"] = dataclasses.replace(configs["human_robot"], robot_weight=w)
    rows = []
    for name, config in configs.items():
        t0 = time.perf_counter()
        lift = solve_task(paper_task(), config, solver=args.solver)
        bio = biomechanics(lift)
        claims = paper_claims(lift)
        row = {
            "objective": name,
            "status": lift.status,
            "iterations": lift.iterations,
            "wall_s": round(time.perf_counter() - t0, 1),
            "objective_value": lift.objective,
            "human_share_min_max": [float(bio.human_share.min()), float(bio.human_share.max())],
            "human_share_start_end": [float(bio.human_share[0]), float(bio.human_share[-1])],
            "human_strength_top": sorted(bio.human_strength.items(), key=lambda kv: -kv[1])[:3],
            "at_torque_limit": bio.at_torque_limit,
            "at_speed_limit": bio.at_speed_limit,
            "plausible": bio.plausible,
            "claims_holding": f"{sum(c.holds for c in claims)} of {len(claims)}",
            "claims": [{"claim": c.claim, "holds": c.holds, "ours": c.ours} for c in claims],
        }
        rows.append(row)
        head = f"{lift.status}, {lift.iterations} it, objective {lift.objective:.6g}, {row['wall_s']} s"
        print(f"\n== {name}: {head}")
        print(
            f"   human share of the weight {np.round(bio.human_share, 2).tolist()} "
            f"(pushes down: {bio.pushes_down}); strongest efforts "
            + ", ".join(f"{n} {v:.0%}" for n, v in row["human_strength_top"])
        )
        print(f"   at torque limit: {bio.at_torque_limit or 'none'}; speed: {bio.at_speed_limit or 'none'}")
        print(f"   plausible: {bio.plausible}; §5 claims holding: {row['claims_holding']}")
        for c in claims:
            print(f"   [{'yes' if c.holds else 'no '}] {c.claim}: {c.ours}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1, default=str))


if __name__ == "__main__":
    main()
