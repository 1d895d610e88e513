"""The database commands: ``build-db`` (solve a grid into a database), ``query`` (the stored
lifts nearest to a task) and ``info`` (describe a database)."""

from __future__ import annotations

from pathlib import Path

from jaxlift import runtime
from jaxlift.cli.common import add_task_flags, check_solver, task_from_args
from jaxlift.errors import JaxliftError


def add_build_db(sub) -> None:
    """Add ``jaxlift build-db`` and its flags to the subcommands ``sub``."""
    build = sub.add_parser("build-db", help="solve a grid of lifts into a database (resumes a partial one)")
    build.add_argument("--grid", metavar="GRID.toml", help="the grid (default: the built-in default grid)")
    build.add_argument("--out", default="db/lifts.h5", metavar="FILE.h5", help="default: db/lifts.h5")
    build.add_argument("--batch", type=int, default=8, help="lifts per batched solve (default 8)")
    build.add_argument(
        "--devices",
        type=int,
        metavar="N",
        help="CPU devices to share each batch among (default: one per core, or $JAXLIFT_DEVICES)",
    )
    build.add_argument("--solver", choices=["alm", "ipopt"], default="alm", help="default: alm (batched)")
    where = build.add_mutually_exclusive_group()
    where.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="solve the batches on this running Dask cluster (needs jaxlift[dask]; see the README)",
    )
    where.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="solve the batches on a local Dask cluster of N worker processes (needs jaxlift[dask])",
    )
    build.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for --scheduler to answer (default 10)",
    )
    build.add_argument(
        "--cold",
        action="store_true",
        help="solve every lift from the initial guess (default: in waves, each lift from a solved neighbour)",
    )
    build.add_argument(
        "--single-start",
        action="store_true",
        help="solve each cold lift once, from the initial guess under the monotone barrier rule, instead "
        "of the default multi-start (solve --help; batched solver)",
    )
    build.add_argument(
        "--seeds",
        type=int,
        metavar="N",
        help="at most N grid points solved cold to start the waves from, the grid's corners among them where "
        "they fit (default: --batch, at most a quarter of the grid)",
    )
    build.add_argument(
        "--polish",
        action="store_true",
        help="then re-solve every lift from each grid neighbour's solution, keeping the lowest, and again "
        "around each lift that came down, until none does or --polish-passes (alm only)",
    )
    build.add_argument(
        "--polish-passes",
        type=int,
        metavar="N",
        help="polish (implies --polish) in at most N passes; each carries a lower optimum one grid step "
        "further (default: the grid's diameter, the sum over its axes of points - 1)",
    )
    build.add_argument("--quiet", action="store_true", help="no progress bar")
    build.set_defaults(func=cmd_build_db)


def add_query(sub) -> None:
    """Add ``jaxlift query`` and its flags to the subcommands ``sub``."""
    query = sub.add_parser("query", help="the stored lifts nearest to a task")
    query.add_argument("database", metavar="DB", help="a database file (.h5)")
    add_task_flags(query)
    query.add_argument("-k", type=int, default=1, help="how many lifts (default 1)")
    query.add_argument("--all", action="store_true", help="include lifts that did not converge")
    query.add_argument("--json", action="store_true", help="print one JSON object")
    query.add_argument(
        "--predict",
        action="store_true",
        help="also predict the task's lift from its stored neighbours (interpolated, no solve), with "
        "an error estimate and the predicted lift's constraint violation",
    )
    query.set_defaults(func=cmd_query)


def add_info(sub) -> None:
    """Add ``jaxlift info`` and its flags to the subcommands ``sub``."""
    info = sub.add_parser("info", help="describe a database")
    info.add_argument("database", metavar="DB", help="a database file (.h5)")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=cmd_info)


def cmd_build_db(args) -> int:
    """Solve a grid of lifts into a database (resuming a partial one); exit 1 if any failed."""
    from jaxlift.build import build_database, plan_build
    from jaxlift.grid import load_grid

    check_solver(args.solver)
    on_cluster = args.scheduler is not None or args.workers is not None
    if on_cluster:
        if args.workers is not None and args.workers < 1:
            raise JaxliftError(f"--workers must be a positive integer, got {args.workers}")
        if args.devices is not None:
            raise JaxliftError(
                "--devices shares a batch among devices in this process; on a cluster each worker solves its "
                "chunks on one device: start more workers instead"
            )
        if args.connect_timeout <= 0:
            raise JaxliftError(f"--connect-timeout must be positive, got {args.connect_timeout:g}")
        from jaxlift import cluster  # one-line error when distributed is not installed
    grid = load_grid(args.grid)
    if args.batch < 1:
        raise JaxliftError(f"--batch must be a positive integer, got {args.batch}")
    if args.polish_passes is not None and args.polish_passes < 1:
        raise JaxliftError(f"--polish-passes must be a positive integer, got {args.polish_passes}")
    args.polish = args.polish or args.polish_passes is not None
    if args.polish and args.solver != "alm":
        raise JaxliftError("--polish re-solves with the batched solver's multipliers: it needs --solver alm")
    if args.seeds is not None and args.seeds < 1:
        raise JaxliftError(f"--seeds must be a positive integer, got {args.seeds}")
    if args.seeds is not None and args.cold:
        raise JaxliftError("--seeds plans the waves of a continuation build; drop it or --cold")
    tasks, todo = plan_build(grid, args.out, solver=args.solver)
    source = args.grid or "the built-in default grid"
    axes = " x ".join(f"{n} {name}" for (name, _), n in zip(grid.axes, grid.shape, strict=True))
    if args.scheduler is not None:
        where = f"the Dask cluster at {args.scheduler}"
    elif args.workers is not None:
        where = f"a local Dask cluster of {args.workers} worker process(es)"
    else:
        where = f"{device_count()} CPU device(s)"
    print(
        f"grid {source}: {len(grid)} lifts ({axes or 'one task'}), n_ctrl={grid.config.n_ctrl}, "
        f"n_time={grid.config.n_time}; {len(tasks) - len(todo)} stored in {args.out}, {len(todo)} to solve "
        f"in batches of {args.batch} on {where}",
        flush=True,
    )
    build_options = {"continuation": not args.cold, "seeds": args.seeds}
    if args.solver == "alm":
        from jaxlift.lift import SINGLE_START

        build_options["multi_start"] = SINGLE_START if args.single_start else None  # the config's default
    if not args.cold:
        from jaxlift.continuation import build_plan

        waves = build_plan(grid.shape, args.batch, args.seeds)
        print(
            f"continuation: {int((waves.wave == 0).sum())} lift(s) from the initial guess, the rest in "
            f"{int(waves.wave.max())} wave(s), each lift from a solved neighbour (--cold: all from it)",
            flush=True,
        )
    if on_cluster:
        report = cluster.build_database_on_cluster(
            grid,
            args.out,
            scheduler=args.scheduler,
            workers=args.workers,
            batch=args.batch,
            solver=args.solver,
            progress=not args.quiet,
            cache_dir=runtime.CACHE_DIR if args.workers is not None else None,
            connect_timeout_s=args.connect_timeout,
            **build_options,
        )
    else:
        report = build_database(
            grid, args.out, batch=args.batch, solver=args.solver, progress=not args.quiet, **build_options
        )
    failed = report.n_lifts - report.n_converged
    from jaxlift.database import LiftDB

    db = LiftDB(report.path) if report.n_lifts else None
    uncertified = int((db.solver_converged & ~db.converged).sum()) if db else 0
    print(
        f"{report.path}: {report.n_lifts} lifts ({report.n_converged} converged and certified, "
        f"{uncertified} uncertified, {failed - uncertified} not converged); "
        f"{report.n_stored_before} were stored already, {report.n_solved} solved in {report.elapsed_s:.1f} s"
        + (f" ({report.lifts_per_second:.3f} lifts/s incl. compile)" if report.n_solved else "")
    )
    if report.n_solved:
        print(
            f"  {report.iterations} solver iterations; {report.n_warm} lift(s) from a solved neighbour"
            + (f", {report.n_fallback} of them bettered by a cold solve" if report.n_fallback else "")
        )
    if args.polish and report.n_lifts:
        import numpy as np

        from jaxlift.build import polish_database

        polished = polish_database(
            grid, report.path, batch=args.batch, progress=not args.quiet, passes=args.polish_passes
        )
        gains = polished.improvements[np.isfinite(polished.improvements)]
        how = f" (objective {100 * np.median(gains):.2f} % lower, median, at most {100 * gains.max():.2f} %)"
        print(
            f"polish: {polished.n_improved} of {polished.n_lifts} lifts improved from a neighbour's solution"
            + (how if gains.size else "")
            + f"; {polished.n_solves} solves in {len(polished.passes)} pass(es), "
            + f"{polished.iterations} iterations, {polished.elapsed_s:.1f} s"
        )
        db = LiftDB(report.path)
        failed = len(db) - int(db.converged.sum())
    return 0 if failed == 0 else 1


def device_count() -> int:
    """The JAX devices of this process (``--devices``)."""
    import jax

    return jax.local_device_count()


def cmd_query(args) -> int:
    """Print the stored lifts nearest to a task."""
    import json

    from jaxlift import certify
    from jaxlift.database import LiftDB

    db = LiftDB(args.database)
    task = task_from_args(args)
    if args.k < 1:
        raise JaxliftError(f"-k must be at least 1, got {args.k}")
    indices, distances = db.nearest(task, k=args.k, converged_only=not args.all)
    cert = db.certificate
    rows = []
    for i, d in zip(indices, distances, strict=True):
        rows.append(
            {
                "lift": int(i),
                "distance": float(d),
                "status": str(db.status[i]),
                "objective": float(db.statistics["objective"][i]),
                "iterations": int(db.statistics["iterations"][i]),
                "task": db.task(int(i)).to_dict(),
                "certificate": None if cert(i) is None else cert(i)._asdict(),
            }
        )
    predicted = None
    if args.predict:
        p = db.predict(task, evaluate=True)
        predicted = {
            "neighbours": p.neighbours.tolist(),
            "distances": p.distances.tolist(),
            "inside": p.inside,
            "objective": p.objective,
            "objective_misfit": p.objective_misfit,
            "misfit": p.misfit,
            "objective_at_x": p.objective_at_x,
            "max_violation": p.max_violation,
        }
    if args.json:
        print(
            json.dumps(
                {"query": task.to_dict(), "nearest": rows} | ({"prediction": predicted} if predicted else {})
            )
        )
        return 0
    print(
        f"{db.path}: {len(db)} lifts; nearest to box {task.box_mass:g} kg, "
        f"{task.box_start} -> {task.box_goal} m, T {task.duration:g} s:"
    )
    for r in rows:
        t = r["task"]
        print(
            f"  lift {r['lift']:6d}  distance {r['distance']:.4g}  {r['status']:10s} "
            f"objective {r['objective']:.5g}  box {t['box_mass']:g} kg "
            f"{tuple(t['box_start'])} -> {tuple(t['box_goal'])}  T {t['duration']:g} s"
        )
        if r["certificate"] is not None:
            print(f"    {certify.summary_line(cert(r['lift']))}")
    if predicted:
        p = predicted
        where = "" if p["inside"] else " (the task is outside their span)"
        print(
            f"prediction from lifts {p['neighbours']}{where}: "
            f"objective {p['objective']:.5g} ± {p['objective_misfit']:.2g} (misfit of the fit), "
            f"{p['objective_at_x']:.5g} at the predicted x; variables' misfit {p['misfit']:.2g}, "
            f"max constraint violation {p['max_violation']:.2g} (scaled): a start for `solve --warm-start`"
        )
    return 0


def cmd_info(args) -> int:
    """Describe a database: size, grid, converged fraction, model and versions."""
    import collections
    import json

    from jaxlift.database import LiftDB

    db = LiftDB(args.database)
    info = db.summary()
    counts = collections.Counter(info["status_counts"])
    grid = info["grid"]
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"{info['path']}: {info['n_lifts']} lifts, {info['size_bytes'] / 1e6:.2f} MB")
    if info["segment_directory"] is not None:
        print(
            f"  files: {Path(info['path']).name} and its {info['segment_files']} segment files in "
            f"{info['segment_directory']}/ (copy or move both)"
        )
    if info["grid_size"] is not None:
        print(f"  grid: {info['grid_size']} lifts planned, {info['n_lifts']} stored")
        for name, values in (grid or {}).get("axes", {}).items():
            print(f"    {name}: {values}")
        for name, value in (grid or {}).get("task", {}).items():
            print(f"    {name} = {value} (fixed)")
    status = ", ".join(f"{n} {s}" for s, n in counts.most_common())
    share = 100 * info["converged_fraction"]
    print(f"  converged: {info['converged']}/{info['n_lifts']} ({share:.0f} %); {status}")
    worst = info["certificate_worst"]
    if worst is None:
        print("  between time points: no certificates (no solved lift, or a file written before them)")
    else:
        from jaxlift.certify import Certificate, summary_line

        print(f"  worst of the solved lifts {summary_line(Certificate(**worst))}")
    c = info["problem_config"]
    print(f"  problem: n_ctrl={c['n_ctrl']}, n_time={c['n_time']}; solver {info['solver']}")
    print(f"  models: {', '.join(info['chains'].values())}; gravity {info['gravity']} m/s²")
    print(
        f"  schema {info['schema_version']}, written by jaxlift {info['jaxlift_version']} "
        f"on {info['created']}"
    )
    return 0
