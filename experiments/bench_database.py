"""Database benchmarks: nearest-lift queries on a large synthetic database, and the cost of a
crash-safe append as the file grows.

    python experiments/bench_database.py --rows 100000 --out experiments/results/database.json

Synthetic rows: one lift's arrays (made-up numbers, the shapes of the 6-control-point / 5-time-
point configuration) repeated, with task parameters drawn uniformly over a box of masses, start
and goal positions, durations and human sizes; the query times do not depend on the numbers.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fake_lifts import fake_result  # noqa: E402

from jaxlift.database import LiftDB, _metadata, append_lifts, lift_rows, write_rows  # noqa: E402
from jaxlift.task import paper_task  # noqa: E402

RANGES = {
    "box_mass": (5.0, 15.0),
    "duration": (0.8, 1.6),
    "human_height": (1.55, 1.90),
    "human_mass": (55.0, 95.0),
}
VECTOR_RANGES = {
    "box_start": ((0.45, -0.3, 0.15), (0.55, -0.15, 0.3)),
    "box_goal": ((0.4, -0.3, 0.55), (0.5, -0.15, 0.85)),
}


def random_task_columns(rng, n: int) -> dict[str, np.ndarray]:
    columns = {f"task/{k}": rng.uniform(*r, size=n) for k, r in RANGES.items()}
    for k, (lo, hi) in VECTOR_RANGES.items():
        columns[f"task/{k}"] = rng.uniform(lo, hi, size=(n, 3))
    return columns


def synthetic_rows(n: int, rng) -> tuple[dict[str, np.ndarray], dict]:
    result = fake_result(paper_task(), seed=1)
    one = lift_rows([result])
    rows = {key: np.repeat(value, n, axis=0) for key, value in one.items()}
    rows["grid_index"] = np.arange(n, dtype=np.int64)
    rows |= random_task_columns(rng, n)
    return rows, _metadata([result], config=result.config, solver="alm", settings={})


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rows", type=int, default=100_000)
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--append-sizes", default="100,1000,10000,100000")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    record: dict = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.node()} {platform.processor() or platform.machine()}",
        "command": " ".join(sys.argv),
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.h5"
        rows, attrs = synthetic_rows(args.rows, rng)
        t0 = time.perf_counter()
        write_rows(path, rows, attrs)
        record["write_s"] = time.perf_counter() - t0
        record["file_mb"] = path.stat().st_size / 1e6
        del rows
        t0 = time.perf_counter()
        db = LiftDB(path)
        record["open_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        db.nearest(paper_task())  # builds the KD-tree
        record["first_query_incl_tree_s"] = time.perf_counter() - t0
        queries = random_task_columns(rng, args.queries)
        tasks = [
            paper_task().replace(
                **{k.split("/")[1]: (tuple(v[i]) if v.ndim == 2 else float(v[i])) for k, v in queries.items()}
            )
            for i in range(args.queries)
        ]
        per_query = []
        for t in tasks:
            t0 = time.perf_counter()
            db.nearest(t, k=1)
            per_query.append(time.perf_counter() - t0)
        record["rows"] = len(db)
        record["query_median_ms"] = 1e3 * float(np.median(per_query))
        record["query_p95_ms"] = 1e3 * float(np.percentile(per_query, 95))
        t0 = time.perf_counter()
        db.nearest(tasks, k=5)
        record["batch_query_per_task_ms_k5"] = 1e3 * (time.perf_counter() - t0) / len(tasks)
        t0 = time.perf_counter()
        db.lift(len(db) // 2)
        record["read_one_lift_s"] = time.perf_counter() - t0

        appends = {}
        for n in [int(v) for v in args.append_sizes.split(",")]:
            small = Path(tmp) / f"db{n}.h5"
            rows, attrs = synthetic_rows(n, rng)
            write_rows(small, rows, attrs)
            batch = [fake_result(paper_task(), seed=i) for i in range(8)]

            def append(small=small, batch=batch, start=[n]):  # noqa: B006
                append_lifts(small, batch, range(start[0], start[0] + 8))
                start[0] += 8

            appends[n] = {"append_8_median_s": median_time(append, 3), "file_mb": small.stat().st_size / 1e6}
        record["append"] = appends
    print(json.dumps(record, indent=2))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
