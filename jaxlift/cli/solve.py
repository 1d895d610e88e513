"""``jaxlift solve``: one lift, a summary or one JSON object."""

from __future__ import annotations

import numpy as np

from jaxlift.cli.common import add_restarts_flag, add_task_flags, check_solver, restarts, task_from_args
from jaxlift.errors import JaxliftError
from jaxlift.grid import describe_config
from jaxlift.objectives import DEFAULT_OBJECTIVE, OBJECTIVES, physical_formula


def add_solve(sub) -> None:
    """Add ``jaxlift solve`` and its flags to the subcommands ``sub``."""
    solve = sub.add_parser("solve", help="solve one lift (the paper's task by default)")
    solve.add_argument(
        "--paper", action="store_true", help="the seed paper's Table 4 task (the default task)"
    )
    add_task_flags(solve)
    solve.add_argument(
        "--solver", choices=["alm", "ipopt"], default="alm", help="default: alm (batched, JAX)"
    )
    solve.add_argument("--out", metavar="FILE.h5", help="write the lift as a one-row database")
    solve.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    solve.add_argument(
        "--config",
        metavar="FILE.toml",
        help="solve in this configuration: a TOML file with a [problem] table (ProblemConfig fields: "
        "n_ctrl, n_time, normalize_torques, robot_weight, ...; others keep their defaults), as in a "
        "grid file; a grid file is accepted too, and only its [problem] is used (default: "
        "jaxlift.problem.ProblemConfig's, n_ctrl=9, n_time=13, speed limits, a 10 %% torque margin)",
    )
    solve.add_argument(
        "--warm-start",
        metavar="DB",
        help="start from the nearest converged lift of a database and from a prediction interpolated "
        "from its neighbours, and keep the better (solved in the database's configuration; with "
        "--config, the two must agree)",
    )
    solve.add_argument(
        "--objective",
        choices=list(OBJECTIVES),
        help="minimise this objective (jaxlift.objectives; over --config's fields; default: the "
        f"configuration's, {DEFAULT_OBJECTIVE} by default; the paper's own: paper)",
    )
    add_restarts_flag(solve)
    solve.set_defaults(func=cmd_solve)


def solve_config(args, db):
    """The configuration ``jaxlift solve`` solves in: --config's, the --warm-start database's
    (they must agree when both are given), or the default."""
    from jaxlift.grid import load_problem_config
    from jaxlift.problem import ProblemConfig

    config = load_problem_config(args.config) if args.config else None
    if args.objective is not None:
        config = OBJECTIVES[args.objective].applied_to(config or ProblemConfig())
    if db is None:
        return config or ProblemConfig()
    if config is not None and config != db.config:
        flags = [f"--config {args.config}"] if args.config else []
        flags += [f"--objective {args.objective}"] if args.objective else []
        chosen = " with ".join(flags)
        raise JaxliftError(
            f"{chosen} ({describe_config(config)}) is not the configuration of "
            f"--warm-start {args.warm_start} ({describe_config(db.config)}); a warm start solves in "
            "its database's configuration: drop --config / --objective or make them agree"
        )
    return db.config


def cmd_solve(args) -> int:
    """Solve one lift; print a summary (or one JSON object); exit 1 when it did not converge or
    is uncertified."""
    import dataclasses
    import json

    from jaxlift import certify, models
    from jaxlift.lift import solve_tasks
    from jaxlift.problem import LiftProblem

    if args.paper and (
        args.task or any(getattr(args, f) is not None for f in ("mass", "duration", "start", "goal"))
    ):
        raise JaxliftError(
            "--paper solves the paper's task as it is; drop --task / --mass / --duration / --start / --goal"
        )
    check_solver(args.solver)
    task = task_from_args(args)
    warm, db = None, None
    if args.warm_start:
        from jaxlift.database import LiftDB

        db = LiftDB(args.warm_start)
    config = solve_config(args, db)
    if db is not None:
        from jaxlift.prediction import database_starts, solve_from_starts

        starts = database_starts(db, task)
        prediction = starts.lifts["prediction"][0]
        warm = {
            "database": str(args.warm_start),
            "lift": int(starts.rows[0, 0]),
            "distance": float(starts.distances[0, 0]),
            "stored_iterations": starts.stored[0].iterations,
            "predicted_from": prediction.neighbours.tolist(),
            "prediction_misfit": prediction.misfit,
            "prediction_inside": prediction.inside,
        }
        result = solve_from_starts(db, starts, solver=args.solver, **restarts(args))[0]
        warm["kept"] = result.start
    else:
        result = solve_tasks([task], config, solver=args.solver, **restarts(args))[0]
    problem = LiftProblem(config)
    counts = problem.counts()
    human = models.human_arm(task.human_height, task.human_mass, task.human_sex)
    robot = models.sawyer()
    peaks = result.peak_torques(np.array(human.joint_names), np.array(robot.joint_names))
    if args.out:
        from jaxlift.database import write_lifts

        write_lifts(args.out, [result])
    summary = {
        "status": result.status,
        "objective": result.objective,
        "objective_physical": result.objective_physical,
        "max_violation": result.max_violation,
        "iterations": result.iterations,
        "solve_time_s": result.solve_time_s,
        "compile_time_s": result.compile_time_s,
        "n_variables": counts["n_variables"],
        "n_constraints": counts["n_constraints"],
        "peak_torques": peaks,
        "solver": args.solver,
        "config": dataclasses.asdict(config),
        "config_file": args.config,
    }
    if result.certificate is not None:
        summary["certificate"] = result.certificate._asdict()
        summary["certificate_failures"] = certify.failures(result.certificate)
    if warm:
        summary["warm_start"] = warm
    if args.json:
        print(json.dumps(summary))
    else:
        weight = task.box_mass * 9.81
        lift = result.human_wrench[:, 2] + result.robot_wrench[:, 2]
        path = f"{task.box_start} -> {task.box_goal} m"
        print(f"lift of a {task.box_mass:g} kg box in {task.duration:g} s, {path}")
        if warm:
            print(
                f"warm starts: the nearest lift {warm['lift']} of {args.warm_start} (distance "
                f"{warm['distance']:.3g}; stored after {warm['stored_iterations']} iterations) and a "
                f"prediction from lifts {warm['predicted_from']} (misfit {warm['prediction_misfit']:.2g}"
                f"{'' if warm['prediction_inside'] else ', outside their span'}); "
                + (
                    f"both ended worse off than the stored lift, so it was solved again cold ({result.start})"
                    if result.start.endswith(" after warm")
                    else f"kept the one from the {result.start}"
                )
            )
        source = f"from {args.config}" if args.config else "the database's" if warm else "the default"
        print(f"configuration ({source}): {describe_config(config)}")
        print(
            f"solver {args.solver}: {result.status} after {result.iterations} iterations, "
            f"{result.solve_time_s:.2f} s (+ {result.compile_time_s:.1f} s compile)"
        )
        formula, unit = physical_formula(config)
        print(
            f"objective {result.objective:.6g} (scaled), {formula} = {result.objective_physical:.6g} {unit}; "
            f"max violation {result.max_violation:.1e}"
        )
        print(
            f"{counts['n_variables']} variables, {counts['n_constraints']} constraints "
            f"(paper: {counts['paper_n_variables']}, {counts['paper_n_constraints']})"
        )
        print(
            f"vertical grasp forces at start / end: {lift[0]:.2f} / {lift[-1]:.2f} N (weight {weight:.2f} N)"
        )
        if result.certificate is not None:
            print(certify.summary_line(result.certificate))
            for failure in summary["certificate_failures"]:
                print(f"  not certified: {failure}")
        print("peak |torque|, N·m:")
        for name, value in peaks.items():
            print(f"  {name:28s} {value:8.2f}")
        if args.out:
            print(f"wrote {args.out}")
    return 0 if result.converged else 1
