"""The commands that write pictures and files: ``models`` (the three models, described and
drawn), ``plot`` (the paper's figures of a stored lift), ``export`` (a stored lift as CSV) and
``paper`` (the paper's lift solved, its figures and a reproduction report)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxlift.cli.common import add_restarts_flag, check_solver, restarts, warning
from jaxlift.errors import JaxliftError
from jaxlift.objectives import DEFAULT_OBJECTIVE, OBJECTIVES


def add_models(sub) -> None:
    """Add ``jaxlift models`` and its flags to the subcommands ``sub``."""
    models = sub.add_parser("models", help="describe and draw the human, Sawyer and box models")
    models.add_argument("--out", default="figures", help="directory for the pictures (default: figures)")
    models.add_argument("--height", type=float, default=1.75, help="human stature, m (default 1.75)")
    models.add_argument("--mass", type=float, default=75.0, help="human body mass, kg (default 75)")
    models.add_argument("--sex", default="male", choices=["male", "female"], help="default: male")
    models.add_argument("--box-mass", type=float, default=10.0, help="box mass, kg (default 10)")
    models.set_defaults(func=cmd_models)


def add_plot(sub) -> None:
    """Add ``jaxlift plot`` and its flags to the subcommands ``sub``."""
    plot = sub.add_parser("plot", help="the paper's figures of a stored lift (PNG, PDF, GIF)")
    plot.add_argument("source", metavar="LIFT_OR_DB", help="a database or one-lift file (.h5)")
    plot.add_argument("--lift", type=int, metavar="I", help="which row (default 0)")
    plot.add_argument("--out", default="figures", metavar="DIR", help="default: figures")
    plot.add_argument(
        "--human-joints",
        metavar="NAMES",
        help="comma-separated human joints for Figs. 4-5, or 'all' "
        "(default: shoulder_flexion,shoulder_abduction,elbow_flexion)",
    )
    plot.add_argument("--no-gif", action="store_true", help="skip the animation")
    plot.set_defaults(func=cmd_plot)


def add_export(sub) -> None:
    """Add ``jaxlift export`` and its flags to the subcommands ``sub``."""
    export = sub.add_parser(
        "export", help="joint trajectories, box pose and grasp wrenches of a stored lift as CSV"
    )
    export.add_argument("source", metavar="LIFT_OR_DB", help="a database or one-lift file (.h5)")
    export.add_argument("--lift", type=int, metavar="I", help="which row (default 0)")
    export.add_argument(
        "--robot-csv", metavar="FILE", help="right_j0..right_j6 positions, velocities, accelerations"
    )
    export.add_argument("--human-csv", metavar="FILE", help="the human's joints likewise")
    export.add_argument(
        "--box-csv",
        metavar="FILE",
        help="the box's pose (x, y, z m; roll, pitch, yaw rad) and rates, and both grasp wrenches "
        "on it (N, N·m, world frame)",
    )
    export.add_argument(
        "--rate", type=float, default=100.0, metavar="HZ", help="samples per second (default 100)"
    )
    export.set_defaults(func=cmd_export)


def add_paper(sub) -> None:
    """Add ``jaxlift paper`` and its flags to the subcommands ``sub``."""
    paper = sub.add_parser("paper", help="solve the paper's lift; figures and a reproduction report")
    paper.add_argument("--out", default="paper", metavar="DIR", help="default: paper")
    paper.add_argument(
        "--solver",
        choices=["alm", "ipopt"],
        default="alm",
        help="default: alm (batched, JAX)",
    )
    paper.add_argument(
        "--objective",
        choices=["all", *OBJECTIVES],
        default="all",
        help="solve under this objective only (default all, side by side; the figures are the default "
        f"objective's, {DEFAULT_OBJECTIVE}; the paper's own: paper)",
    )
    add_restarts_flag(paper)
    paper.set_defaults(func=cmd_paper)


def cmd_models(args) -> int:
    """Describe the three default chains and draw them at zero and at a sample posture."""
    from jaxlift import models
    from jaxlift.plots import model_pictures

    human = models.human_arm(args.height, args.mass, args.sex)
    robot = models.sawyer()
    box = models.box(args.box_mass)
    for chain in (human, robot, box):
        print(f"{chain.name}: {chain.n} DOFs, {float(np.sum(chain.mass)):.2f} kg")
        for i, name in enumerate(chain.joint_names):
            unit = "m" if chain.joint_types[i] == "prismatic" else "deg"
            scale = 1.0 if unit == "m" else 180 / np.pi
            print(
                f"  {name:28s} [{chain.q_lower[i] * scale:8.1f}, {chain.q_upper[i] * scale:8.1f}] {unit:3s}"
                f"  tau [{chain.tau_min[i]:7.1f}, {chain.tau_max[i]:6.1f}]  link {chain.mass[i]:6.3f} kg"
            )
    files = model_pictures(args.out, human, robot, box)
    for f in files:
        print(f"wrote {f}")
    return 0


def cmd_plot(args) -> int:
    """The paper's figures (and an animation) of a stored lift."""
    from jaxlift.database import read_lift
    from jaxlift.figures import PAPER_HUMAN_JOINTS, lift_figures

    lift = read_lift(args.source, args.lift)
    joints = PAPER_HUMAN_JOINTS if args.human_joints is None else args.human_joints
    if joints != "all" and joints is not PAPER_HUMAN_JOINTS:
        joints = [j.strip() for j in joints.split(",") if j.strip()]
        from jaxlift import models

        known = models.human_arm().joint_names
        unknown = [j for j in joints if j not in known]
        if unknown or not joints:
            raise JaxliftError(f"unknown human joints {unknown}; known: {', '.join(known[3:])}, or 'all'")
    for f in lift_figures(lift, args.out, human_joints=joints, gif=not args.no_gif):
        print(f"wrote {f}")
    return 0


def cmd_export(args) -> int:
    """The robot's and the human's joint trajectories, and the box's pose with the grasp
    wrenches, of a stored lift as CSV."""
    from jaxlift.database import read_lift
    from jaxlift.export import write_box_csv, write_trajectory_csv

    if not (args.robot_csv or args.human_csv or args.box_csv):
        raise JaxliftError(
            "nothing to export: give --robot-csv FILE, --human-csv FILE and / or --box-csv FILE"
        )
    lift = read_lift(args.source, args.lift)
    for who, path in (("robot", args.robot_csv), ("human", args.human_csv)):
        if not path:
            continue
        problems = write_trajectory_csv(lift, path, who, args.rate)
        print(f"wrote {path} ({who}, {args.rate:g} Hz, {lift.task.duration:g} s)")
        for p in problems:
            warning(f"the {who} trajectory breaks a limit: {p}")
    if args.box_csv:
        write_box_csv(lift, args.box_csv, args.rate)
        print(f"wrote {args.box_csv} (box and grasp wrenches, {args.rate:g} Hz, {lift.task.duration:g} s)")
    return 0


def cmd_paper(args) -> int:
    """Solve the paper's task under each objective (or the one named), write the figures of the
    default objective's lift and a Markdown reproduction report that sets them side by side."""
    from jaxlift.database import write_lifts
    from jaxlift.figures import lift_figures
    from jaxlift.lift import solve_task
    from jaxlift.problem import ProblemConfig
    from jaxlift.report import biomechanics, lift_file, paper_claims, write_report
    from jaxlift.task import paper_task

    check_solver(args.solver)
    out = Path(args.out)
    names = list(OBJECTIVES) if args.objective == "all" else [args.objective]
    lifts = {}
    for name in names:
        config = OBJECTIVES[name].applied_to(ProblemConfig())
        lift = solve_task(paper_task(), config, solver=args.solver, **restarts(args))
        lifts[name] = lift
        bio = biomechanics(lift)
        claims = paper_claims(lift)
        print(
            f"the paper's lift, objective {name}: {lift.status} after {lift.iterations} iterations, "
            f"{lift.solve_time_s:.1f} s (+ {lift.compile_time_s:.1f} s compile); "
            f"objective {lift.objective:.6g}; "
            f"{sum(c.holds for c in claims)} of {len(claims)} claims hold; "
            f"{'plausible' if bio.plausible else 'not plausible'}"
        )
    for name, lift in lifts.items():
        write_lifts(lift_file(out, name), [lift])
    shown = DEFAULT_OBJECTIVE if DEFAULT_OBJECTIVE in lifts else names[0]
    figures = lift_figures(lifts[shown], out)
    report = write_report(lifts, out / "report.md", figures, default=shown)
    for c in paper_claims(lifts[shown]):
        print(f"  [{'holds' if c.holds else 'does not hold'}] {c.claim} ({shown}): {c.ours}")
    print(f"wrote {len(lifts)} lift file(s) paper_lift_*.h5, {len(figures)} figure files ({shown}), {report}")
    return 0 if all(lift.converged for lift in lifts.values()) else 1
