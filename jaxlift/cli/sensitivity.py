"""``jaxlift sensitivity``: derivatives of an optimal lift w.r.t. its task parameters, or a
first-order prediction of a new lift from the nearest stored one."""

from __future__ import annotations

import sys

import numpy as np

from jaxlift.cli.common import add_task_flags, task_from_args
from jaxlift.errors import JaxliftError


def add_sensitivity(sub) -> None:
    """Add ``jaxlift sensitivity`` and its flags to the subcommands ``sub``."""
    sens = sub.add_parser(
        "sensitivity",
        help="derivatives of an optimal lift w.r.t. its task parameters; first-order prediction",
        description="Solve a lift to tight tolerances (or re-solve a stored one) and print the derivatives "
        "of its objective, peak joint torques and peak grasp forces with respect to task parameters, by "
        "implicit differentiation of the KKT conditions; or (--predict) predict a new lift from the "
        "nearest stored one and its sensitivities.",
    )
    add_task_flags(sens)
    sens.add_argument(
        "--param",
        metavar="NAMES",
        help="comma-separated task parameters, or 'all' (default: box_mass, box_start_x, box_start_z, "
        "box_goal_x, box_goal_z, duration, human_height, human_mass, robot_position_x, robot_base_height)",
    )
    sens.add_argument("--quantities", metavar="NAMES", help="comma-separated table rows (default: all)")
    sens.add_argument("--db", metavar="DB", help="a lift database: with --lift I, differentiate its lift I")
    sens.add_argument("--lift", type=int, metavar="I", help="the stored lift to differentiate (default 0)")
    sens.add_argument(
        "--predict",
        action="store_true",
        help="predict the task of the flags from the nearest converged lift of --db and its sensitivities",
    )
    sens.add_argument(
        "--solve", action="store_true", help="with --predict: also solve the task (from the prediction, cold)"
    )
    sens.add_argument(
        "--solver",
        choices=["ipopt", "alm"],
        default="ipopt",
        help="the solver whose KKT point is differentiated (default ipopt: accurate multipliers)",
    )
    sens.add_argument(
        "--robot-weight",
        type=float,
        metavar="W",
        help="weight of the robot's torques in the objective (default: the configuration's, 1 in "
        "the default; with 0 the optimal lift is not unique and only the objective rows hold)",
    )
    sens.add_argument(
        "--config",
        metavar="FILE.toml",
        help="the configuration: a [problem] table, as for solve --config (--n-ctrl, --n-time and "
        "--robot-weight override its fields)",
    )
    sens.add_argument("--n-ctrl", type=int, metavar="N", help="control points per DOF (default 9)")
    sens.add_argument("--n-time", type=int, metavar="N", help="time points (default 13)")
    sens.add_argument("--json", action="store_true", help="print one JSON object")
    sens.set_defaults(func=cmd_sensitivity)


def cmd_sensitivity(args) -> int:
    """Derivatives of an optimal lift w.r.t. its task parameters (a table), or a first-order
    prediction of a new lift from the nearest stored one; exit 1 when a solve did not converge."""
    import dataclasses
    import json

    from jaxlift import sensitivity as sens
    from jaxlift.lift import SINGLE_START, solve_task
    from jaxlift.problem import ProblemConfig

    task_flags = args.task or any(getattr(args, f) is not None for f in ("mass", "duration", "start", "goal"))
    if args.db is None and (args.lift is not None or args.predict):
        raise JaxliftError("--lift and --predict need --db DB")
    if args.solve and not args.predict:
        raise JaxliftError("--solve goes with --predict")
    own_config = (args.n_ctrl, args.n_time, args.robot_weight)
    if args.db is not None and any(v is not None for v in own_config):
        raise JaxliftError("a database has its own configuration: drop --n-ctrl / --n-time / --robot-weight")
    if args.db is not None and not args.predict and task_flags:
        raise JaxliftError("with --db, the task flags go with --predict (--lift I picks a stored lift)")
    if args.predict and args.lift is not None:
        raise JaxliftError("--predict uses the nearest stored lift; drop --lift")
    if args.robot_weight is not None and not (np.isfinite(args.robot_weight) and args.robot_weight >= 0):
        raise JaxliftError(f"--robot-weight must be a non-negative number, got {args.robot_weight}")
    names = None if args.param is None else sens.parameter_names(args.param)
    if args.solver == "ipopt":
        sens.require_ipopt()
    if args.predict:
        return _sensitivity_predict(args, sens, names)
    names = names or sens.DEFAULT_PARAMETERS
    if args.db is not None:
        from jaxlift.database import LiftDB

        db = LiftDB(args.db)
        index = 0 if args.lift is None else args.lift
        stored = db.lift(index)
        if not stored.solver_converged:
            raise JaxliftError(f"{args.db}: lift {index} did not converge ({stored.status})")
        if args.solver == "ipopt":
            result = sens.solve_stored(stored)
        else:
            # one start: the stored optimum refined, not another one found
            result = solve_task(
                stored.task, stored.config, settings=sens.TIGHT, x0=stored.x, multi_start=SINGLE_START
            )
        source = f"lift {index} of {args.db}, re-solved from its x by {args.solver}"
    else:
        from jaxlift.grid import load_problem_config

        defaults = load_problem_config(args.config) if args.config else ProblemConfig()
        config = dataclasses.replace(
            defaults,
            n_ctrl=defaults.n_ctrl if args.n_ctrl is None else args.n_ctrl,
            n_time=defaults.n_time if args.n_time is None else args.n_time,
            robot_weight=defaults.robot_weight if args.robot_weight is None else args.robot_weight,
        )
        task = task_from_args(args)
        if args.solver == "ipopt":
            result = sens.solve(task, config)
        else:
            result = solve_task(task, config, settings=sens.TIGHT)
        source = f"solved by {args.solver}"
    if not result.solver_converged:
        print(
            f"jaxlift: the lift did not converge to tight tolerances ({result.status} after "
            f"{result.iterations} iterations)",
            file=sys.stderr,
        )
        return 1
    s = sens.sensitivities(result, names)
    quantities = None
    if args.quantities:
        quantities = [q.strip() for q in args.quantities.split(",") if q.strip()]
        unknown = [q for q in quantities if q not in s.quantities]
        if unknown or not quantities:
            raise JaxliftError(f"unknown quantities {unknown}; known: {', '.join(s.quantities)}")
    if args.json:
        solve = {
            "solver": args.solver,
            "status": result.status,
            "iterations": result.iterations,
            "max_violation": result.max_violation,
            "solve_time_s": result.solve_time_s,
        }
        print(json.dumps(s.to_dict() | {"source": source, "solve": solve, "well_posed": s.well_posed}))
        return 0
    task, c = result.task, result.config
    print(
        f"sensitivities of the lift of a {task.box_mass:g} kg box in {task.duration:g} s, "
        f"{task.box_start} -> {task.box_goal} m ({source}: {result.status} after {result.iterations} "
        f"iterations; n_ctrl={c.n_ctrl}, n_time={c.n_time}, robot_weight={c.robot_weight:g})"
    )
    d = s.diagnostics
    print(
        f"KKT system: dual residual {d['dual_residual']:.1e}, solve residual {d['kkt_residual']:.1e}, "
        f"consistency {d['consistency']:.1e}; {d['n_active_inequalities']} active inequalities, "
        f"{d['n_active_bounds']} active bounds, {d['n_ambiguous']} weakly active"
    )
    if not s.well_posed:
        print(
            "warning: dx is not reliable here (no accurate KKT point, or x* not unique: with "
            "robot_weight = 0 the robot's redundant joints are free); only the objective rows "
            "(envelope theorem) are",
            file=sys.stderr,
        )
    print("rows: quantity (unit); columns: d / d parameter (unit), in quantity unit per parameter unit")
    print(s.table(quantities))
    return 0


def _sensitivity_predict(args, sens, names) -> int:
    """``jaxlift sensitivity --db DB --predict``: the nearest stored lift stepped along its
    sensitivities; with ``--solve`` also the full solves (the batched solver, default settings, as
    a database build) from that prediction and from the default guess."""
    import json

    from jaxlift.database import LiftDB
    from jaxlift.lift import SINGLE_START, solve_tasks

    db = LiftDB(args.db)
    task = task_from_args(args)
    p = sens.predict_from_database(db, task, names)
    units = p.base.quantity_units
    rows = {
        q: {"unit": u, "stored": float(a), "first_order": float(b), "at_predicted_x": float(c)}
        for q, u, a, b, c in zip(p.quantities, units, p.stored, p.first_order, p.evaluated, strict=True)
    }
    out = {
        "task": task.to_dict(),
        "nearest": {"lift": p.lift, "distance": p.distance, "task": db.task(p.lift).to_dict()},
        "step": {n: float(d) for n, d in zip(p.parameters, p.delta, strict=True)},
        "predicted_max_violation": p.max_violation,
        "quantities": rows,
    }
    status = 0
    if args.solve:
        # one start each: the prediction's start against the initial guess's
        warm = solve_tasks([task], db.config, x0=p.x[None], multi_start=SINGLE_START)[0]
        cold = solve_tasks([task], db.config, multi_start=SINGLE_START)[0]
        for name, r in (("from_prediction", warm), ("cold", cold)):
            out[f"solve_{name}"] = {"status": r.status, "iterations": r.iterations, "objective": r.objective}
        solved, _ = sens.evaluate_quantities(db.config, task, warm.x)
        for q, v in zip(p.quantities, solved, strict=True):
            rows[q]["solved"] = float(v)
        status = 0 if warm.solver_converged else 1  # as the derivative's own solve: a KKT point
    if args.json:
        print(json.dumps(out))
        return status
    step = ", ".join(
        f"{n} {d:+.4g} {sens.PARAMETERS[n].unit}" for n, d in zip(p.parameters, p.delta, strict=True)
    )
    print(
        f"prediction for a {task.box_mass:g} kg box in {task.duration:g} s, {task.box_start} -> "
        f"{task.box_goal} m from lift {p.lift} of {args.db} (distance {p.distance:.3g}); step {step}"
    )
    print(f"max constraint violation of the predicted lift: {p.max_violation:.2e} (scaled)")
    width = max(len(f"{q} ({row['unit']})") for q, row in rows.items())
    head = f"{'quantity (unit)':{width}s} {'stored':>11s} {'1st order':>11s} {'at pred. x':>11s}"
    print(head + (f" {'solved':>11s}" if args.solve else ""))  # solved: the batched solver
    for q, row in rows.items():
        line = f"{q + ' (' + row['unit'] + ')':{width}s} {row['stored']:>11.5g} {row['first_order']:>11.5g}"
        line += f" {row['at_predicted_x']:>11.5g}"
        print(line + (f" {row['solved']:>11.5g}" if args.solve else ""))
    if args.solve:
        w, c = out["solve_from_prediction"], out["solve_cold"]
        print(
            f"solve from the prediction: {w['status']} in {w['iterations']} iterations, objective "
            f"{w['objective']:.6g}; from the default guess: {c['status']} in {c['iterations']} iterations, "
            f"objective {c['objective']:.6g}"
        )
    return status
