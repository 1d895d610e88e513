"""The built-in default grid's continuation build under different warm-start barriers, one
after another in one process (``lift.warm_start``'s default μ replaced for each build).

    python experiments/study_warm_barrier_build.py 1e-6 1e-8

Per build: seconds, iterations in all, and each lift's iterations and solve time.
"""

import pathlib
import sys
import tempfile
import time

import numpy as np


def main() -> None:
    from jaxlift.runtime import ensure

    ensure()
    from jaxlift import lift as L
    from jaxlift.build import build_database
    from jaxlift.database import LiftDB
    from jaxlift.grid import load_grid
    from jaxlift.lift import compile_tasks

    grid = load_grid()
    compile_tasks(grid.tasks()[:8], grid.config)
    work = pathlib.Path(tempfile.mkdtemp())
    for barrier in [float(a) for a in sys.argv[1:]]:
        L.warm_start.__defaults__ = (barrier, L.WARM_PENALTY_MAX)
        t0 = time.perf_counter()
        report = build_database(grid, work / f"b{barrier}.h5", batch=8, progress=False)
        seconds = time.perf_counter() - t0
        db = LiftDB(work / f"b{barrier}.h5")
        order = np.argsort(db.grid_index)
        print(
            f"barrier {barrier:g}: {seconds:.1f} s, iterations {report.iterations}, per lift "
            f"{db.statistics['iterations'][order].tolist()}, solve s "
            f"{np.round(db.statistics['solve_time_s'][order], 1).tolist()}",
            flush=True,
        )


if __name__ == "__main__":
    main()
