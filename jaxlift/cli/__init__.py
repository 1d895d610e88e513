"""The ``jaxlift`` command line: it parses the flags and calls the library, a module per
command group (:mod:`~jaxlift.cli.solve`, :mod:`~jaxlift.cli.database`,
:mod:`~jaxlift.cli.outputs`, :mod:`~jaxlift.cli.sensitivity`; :mod:`~jaxlift.cli.common`:
what they share).

Bad input ends with a one-line ``jaxlift: error: …`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from jaxlift import __version__, runtime
from jaxlift.cli import database, outputs, sensitivity, solve
from jaxlift.cli.common import error
from jaxlift.errors import JaxliftError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command, in ``jaxlift --help``'s order."""
    parser = argparse.ArgumentParser(
        prog="jaxlift",
        description="Optimal human-robot collaborative lifts (seed: Arefeen & Xiang, IDETC 2021), in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"jaxlift {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (
        outputs.add_models,
        solve.add_solve,
        database.add_build_db,
        database.add_query,
        outputs.add_plot,
        outputs.add_export,
        outputs.add_paper,
        sensitivity.add_sensitivity,
        database.add_info,
    ):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``jaxlift`` with the arguments ``argv`` (default ``sys.argv[1:]``); returns the exit
    status: 0, 1 (a lift did not converge or is uncertified), 2 (bad input), 130 (interrupted)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        devices = getattr(args, "devices", None)
        if devices is not None and devices < 1:
            raise JaxliftError(f"--devices must be a positive integer, got {devices}")
        runtime.ensure(devices=devices)
        return args.func(args)
    except JaxliftError as err:
        return error(str(err))
    except KeyboardInterrupt:
        print("jaxlift: interrupted", file=sys.stderr)
        return 130
