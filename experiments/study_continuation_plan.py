"""A continuation build and its polish against a cold build of the same grid, lift by lift.

    jaxlift build-db --cold --grid GRID --out /tmp/cold.h5          # or bench_continuation.py's
    python experiments/study_continuation_plan.py --large-shape 7 5 --cold /tmp/cold.h5 \\
        --out experiments/results/continuation_polish_passes.json

Builds the grid (``--large-shape``: bench_continuation.py's large grid; else ``--grid``) by
continuation (the default plan: :func:`jaxlift.continuation.build_plan`; ``--seeds`` to
override), then polishes it
(:func:`jaxlift.build.polish_database`, every pass), and prints per grid point the objective over
the cold database's (``--cold``, built beforehand from the same grid: its build time is not
measured here), after the build and after the polish (``--no-polish``: none): min / median /
max, how many above 1.001, and the map of ratios over the grid; and after each polish pass
(``per_pass``: its seconds, solves and the ratios then — what a polish of fewer passes gives,
from one run).  A one-lift build of the grid's
first task comes first, untimed: the certificate's and the evaluation's programs compile there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_continuation import large_grid, objectives, per_pass, polish_by_pass, ratios  # noqa: E402


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--cold", required=True, help="a cold build of the same grid")
    parser.add_argument("--grid", help="a grid file (default: the large grid of --large-shape)")
    parser.add_argument("--large-shape", type=int, nargs=2, default=(7, 5), metavar=("MASSES", "HEIGHTS"))
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--seeds", type=int)
    parser.add_argument("--passes", type=int, help="polish passes at most (default: the grid's diameter)")
    parser.add_argument("--no-polish", action="store_true")
    parser.add_argument("--out", default="experiments/results/continuation_polish_passes.json")
    args = parser.parse_args()

    import jax

    from jaxlift.build import build_database
    from jaxlift.database import LiftDB
    from jaxlift.grid import grid_from_dict, load_grid
    from jaxlift.lift import SINGLE_START, compile_tasks
    from jaxlift.runtime import ensure

    ensure()
    grid = load_grid(args.grid) if args.grid else grid_from_dict(large_grid(*args.large_shape), "large grid")
    cold = objectives(LiftDB(args.cold))
    if len(cold) != len(grid):
        raise SystemExit(f"{args.cold} has {len(cold)} lifts, the grid {len(grid)}")
    compile_tasks(grid.tasks()[: args.batch], grid.config)
    work = Path(tempfile.mkdtemp(prefix="continuation_plan_"))
    # a warm-up build of one lift, one start: the certificate's and the evaluation's programs
    # compiled before the timed build (as in bench_continuation.py, where cold builds come first)
    first = dataclasses.replace(grid, axes=tuple((name, values[:1]) for name, values in grid.axes))
    build_database(
        first, work / "warm_up.h5", batch=1, continuation=False, progress=False, multi_start=SINGLE_START
    )
    out = work / "cont.h5"
    t0 = time.perf_counter()
    report = build_database(grid, out, batch=args.batch, seeds=args.seeds, progress=False)
    build_s = time.perf_counter() - t0
    waves = report.plan
    built = objectives(LiftDB(out))
    polished, after_pass = None, []
    if not args.no_polish:
        polished, after_pass = polish_by_pass(grid, out, batch=args.batch, passes=args.passes, progress=False)
    db = LiftDB(out)
    final = objectives(db)
    passes = per_pass(polished, after_pass, cold, build_s) if polished else []
    record = {
        "command": "python experiments/study_continuation_plan.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {jax.local_device_count()} CPU devices",
        "shape": list(grid.shape),
        "seeds": int((waves.wave == 0).sum()),
        "stride": waves.stride,
        "corners": waves.corners,
        "waves": int(waves.wave.max()),
        "build_s": build_s,
        "build_iterations": report.iterations,
        "n_refined_cold": report.n_fallback,
        "polish_s": polished.elapsed_s if polished else None,
        "polish_passes": list(polished.passes) if polished else None,
        "polish_improved": polished.n_improved if polished else None,
        "per_pass": passes,
        "certified": int(db.converged.sum()),
        "build_over_cold": ratios(built, cold),
        "polished_over_cold": ratios(final, cold),
        "cold_objectives": cold.tolist(),
        "built_objectives": built.tolist(),
        "polished_objectives": final.tolist(),
    }
    Path(args.out).write_text(json.dumps(record, indent=1))
    np.set_printoptions(precision=4, suppress=True, linewidth=150)
    print({k: v for k, v in record.items() if not k.endswith("objectives")})
    print("polished / cold over the grid:\n", (final / cold).reshape(grid.shape))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
