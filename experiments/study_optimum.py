"""How close to IPOPT's optimum does the batched solver settle?  The same NLP from the same start
(the inverse-kinematics guess): IPOPT once per task, then the batched solver with each settings
string (and ``--restarts``) side by side in one run; per variant the objective ratio to IPOPT's
(min / median / max over the tasks that both converged), iterations and solve time.

    python experiments/study_optimum.py --tasks variants --variants "" "barrier_init=1.0" \
        --out experiments/results/optimum.json

``--tasks variants``: the paper's task and its 7 variants (``jaxlift.task.paper_variants``);
``--tasks bench64``: the 64 lifts of ``grids/bench64.toml`` (``--first N`` of them); both at the
default configuration unless ``--config FILE.toml`` names another.  A variant string is keyword
arguments of ``jaxlift.solvers.alm.Settings`` ("" the defaults), optionally with ``restarts=N``,
``barrier_rules=('loqo',)``, ``perturbations=N`` and ``postures=N`` (``jaxlift.lift.solve_tasks``'
multi-start: ``parse_variant``);
``--ipopt-variants`` are IPOPT option strings (``"mu_strategy='monotone'"``), each run as a variant
against the reference IPOPT (jaxlift's options: the adaptive barrier).
"""

from __future__ import annotations

import argparse
import ast
import json
import platform
import statistics
import time
from datetime import date
from pathlib import Path

import numpy as np


def parse_variant(text: str) -> tuple[dict, dict]:
    """``(settings, solve_tasks options)`` of a variant string (keyword arguments, as in a call):
    ``restarts`` goes to solve_tasks; ``barrier_rules``, ``perturbations`` and ``postures`` make its
    ``multi_start`` (``jaxlift.lift.MultiStart``, each 0 / () where not given, so
    ``barrier_rules=('loqo',)`` is a two-start multi-start and ``barrier_rules=()`` one start; ""
    the default multi-start); the rest goes to Settings."""
    from jaxlift.lift import MultiStart

    call = ast.parse(f"variant({text})", mode="eval").body
    kwargs = {keyword.arg: ast.literal_eval(keyword.value) for keyword in call.keywords}
    options = {name: kwargs.pop(name) for name in ("restarts",) if name in kwargs}
    if {"barrier_rules", "perturbations", "postures"} & set(kwargs):
        options["multi_start"] = MultiStart(
            kwargs.pop("barrier_rules", ()), kwargs.pop("perturbations", 0), kwargs.pop("postures", 0)
        )
    return kwargs, options


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--tasks", choices=["variants", "bench64"], default="variants")
    parser.add_argument("--first", type=int, default=None, help="only the first N tasks")
    parser.add_argument("--skip", type=int, default=0, help="leave out the first N tasks (before --first)")
    parser.add_argument("--config", type=Path, default=None, help="a TOML [problem] (default: the default)")
    parser.add_argument("--variants", nargs="*", default=[""], help='e.g. "" "restarts=1" "barrier_init=1.0"')
    parser.add_argument(
        "--ipopt-variants", nargs="*", default=[],
        help='IPOPT option strings run beside the reference IPOPT, e.g. "mu_strategy=\'monotone\'"',
    )
    parser.add_argument(
        "--reference", type=Path, default=None,
        help="take the reference IPOPT row from an earlier --out of the same tasks (not solved again)",
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    from jaxlift.grid import load_grid, load_problem_config
    from jaxlift.lift import solve_tasks
    from jaxlift.problem import ProblemConfig
    from jaxlift.solvers.alm import Settings
    from jaxlift.task import paper_variants

    config = load_problem_config(args.config) if args.config else ProblemConfig()
    if args.tasks == "variants":
        tasks = paper_variants()
    else:
        tasks = load_grid(Path(__file__).parent / "grids" / "bench64.toml").tasks()
    tasks = tasks[args.skip :][: args.first]
    if args.reference:
        rows = [json.loads(args.reference.read_text())["rows"][0]]
        assert rows[0]["variant"] == "ipopt" and len(rows[0]["objectives"]) == len(tasks), args.reference
    else:
        t0 = time.perf_counter()
        ipopt = solve_tasks(tasks, config, solver="ipopt")
        rows = [
            {
                "variant": "ipopt",
                "statuses": [r.status for r in ipopt],
                "iterations": [int(r.iterations) for r in ipopt],
                "objectives": [float(r.objective) for r in ipopt],
                "solve_s": [r.solve_time_s for r in ipopt],
                "wall_s": time.perf_counter() - t0,
            }
        ]
    label = args.tasks if not args.skip else f"{args.tasks}, from task {args.skip}"
    write(args.out, config, label, rows)
    reference = np.array(rows[0]["objectives"])
    ok_ipopt = np.isin(rows[0]["statuses"], ["converged", "uncertified"])
    print(
        f"ipopt: {ok_ipopt.sum()} of {len(tasks)} converged, "
        f"median {statistics.median(rows[0]['iterations'])} it, "
        f"{sum(rows[0]['solve_s']):.1f} s solving",
        flush=True,
    )
    runs = [("alm", text) for text in args.variants] + [("ipopt", text) for text in args.ipopt_variants]
    for solver, text in runs:
        kwargs, options = parse_variant(text)
        t0 = time.perf_counter()
        if solver == "ipopt":
            results = solve_tasks(tasks, config, solver="ipopt", ipopt_options={"options": kwargs})
            text = f"ipopt {text}"
        else:
            results = solve_tasks(tasks, config, settings=Settings(**kwargs), **options)
        wall = time.perf_counter() - t0
        objective = np.array([r.objective for r in results])
        ok = np.array([r.status in ("converged", "uncertified") for r in results]) & ok_ipopt
        ratio = objective[ok] / reference[ok]
        row = {
            "variant": text or "defaults",
            "statuses": [r.status for r in results],
            "iterations": [int(r.iterations) for r in results],
            "objectives": objective.tolist(),
            "ratios": (objective / reference).tolist(),
            "solve_s": sum(r.solve_time_s for r in results),
            "compile_s": sum(r.compile_time_s for r in results),
            "wall_s": wall,
        }
        rows.append(row)
        spread = (
            f"objective / IPOPT min {ratio.min():.4f} median {np.median(ratio):.4f} max {ratio.max():.4f}; "
            f"{(ratio > 1.01).sum()} above 1.01"
            if ok.any()
            else "no objective to compare"
        )
        print(
            f"{row['variant']!r}: {ok.sum()} of {len(tasks)} converged with IPOPT "
            f"({row['statuses'].count('converged')} certified); {spread}; "
            f"median {statistics.median(row['iterations'])} it; "
            f"{row['solve_s']:.1f} s solving (+ {row['compile_s']:.1f} s compile)",
            flush=True,
        )
        write(args.out, config, label, rows)


def write(out: Path | None, config, tasks: str, rows: list[dict]) -> None:
    """The rows so far to ``out`` (after every variant: a long run's finished variants are kept)."""
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        meta = {"date": date.today().isoformat(), "machine": platform.machine(), "tasks": tasks,
                "config": str(config)}
        out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
