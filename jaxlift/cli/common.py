"""What the commands share: the task flags and their parsing, ``--restarts``, the solver check,
and the one-line messages on stderr."""

from __future__ import annotations

import argparse
import sys

from jaxlift.errors import JaxliftError

ERROR_STATUS = 2
"""The exit status of bad input (``jaxlift: error: …``), as argparse's own."""


def error(message: str) -> int:
    """Print ``jaxlift: error: message`` on stderr; returns :data:`ERROR_STATUS`."""
    print(f"jaxlift: error: {message}", file=sys.stderr)
    return ERROR_STATUS


def warning(message: str) -> None:
    """Print ``jaxlift: warning: message`` on stderr."""
    print(f"jaxlift: warning: {message}", file=sys.stderr)


def triple(text: str) -> tuple[float, float, float]:
    """``X,Y,Z`` (m) → (x, y, z); argparse's one-line error otherwise."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers X,Y,Z, got {text!r}")
    return values


def add_task_flags(parser) -> None:
    """``--task FILE.toml`` and the flags that override its fields (``--mass`` kg, ``--duration``
    s, ``--start`` / ``--goal`` m)."""
    parser.add_argument(
        "--task", metavar="FILE.toml", help="a task file (LiftTask fields); flags override it"
    )
    parser.add_argument("--mass", type=float, metavar="KG", help="box mass, kg (default 10)")
    parser.add_argument("--duration", type=float, metavar="S", help="lift duration T, s (default 1.2)")
    parser.add_argument(
        "--start", type=triple, metavar="X,Y,Z", help="box centre at t = 0, m (default 0.5,-0.23,0.2)"
    )
    parser.add_argument(
        "--goal", type=triple, metavar="X,Y,Z", help="box centre at t = T, m (default 0.425,-0.23,0.7)"
    )


def task_from_args(args):
    """The task of ``jaxlift solve``'s flags: the paper's task, a TOML file, and flag overrides."""
    from jaxlift.task import load_task, paper_task

    task = load_task(args.task) if args.task else paper_task()
    changes = {}
    for flag, field in (
        ("mass", "box_mass"),
        ("duration", "duration"),
        ("start", "box_start"),
        ("goal", "box_goal"),
    ):
        value = getattr(args, flag)
        if value is not None:
            changes[field] = value
    return task.replace(**changes) if changes else task


def add_restarts_flag(parser) -> None:
    """``--restarts N`` and ``--single-start`` (the batched solver's restarts and multi-start,
    :func:`jaxlift.lift.solve_tasks`)."""
    parser.add_argument(
        "--restarts",
        type=int,
        default=0,
        metavar="N",
        help="solve again this many times from the best point so far, keeping the lowest objective "
        "(batched solver; each about one more solve; default 0)",
    )
    parser.add_argument(
        "--single-start",
        action="store_true",
        help="solve each task once, from the initial guess under the monotone barrier rule, instead "
        "of the default multi-start (that rule and IPOPT's adaptive one, each from the guess and from a "
        "perturbed guess; under an objective with the robot's torques, human_robot, the monotone rule "
        "from the guess and from eight robot postures; the best lift kept; batched solver): a fifth to "
        "a ninth of the iterations, some objectives a few %% higher",
    )


def restarts(args) -> dict:
    """``restarts=`` and ``multi_start=`` for solve_task from ``--restarts`` and
    ``--single-start`` (batched solver only)."""
    if args.restarts < 0:
        raise JaxliftError(f"--restarts must be a non-negative integer, got {args.restarts}")
    if args.restarts and args.solver != "alm":
        raise JaxliftError("--restarts is for --solver alm (IPOPT runs once)")
    if args.solver != "alm":
        return {}
    from jaxlift.lift import SINGLE_START

    # None: the configuration's default multi-start (jaxlift.lift.default_multi_start)
    return {"restarts": args.restarts, "multi_start": SINGLE_START if args.single_start else None}


def check_solver(solver: str) -> None:
    """One line (JaxliftError) when ``solver`` is ``"ipopt"`` and cyipopt is not installed."""
    if solver == "ipopt":
        from jaxlift.solvers.ipopt import require_cyipopt

        require_cyipopt("--solver ipopt needs cyipopt: pip install 'jaxlift[ipopt]'")
