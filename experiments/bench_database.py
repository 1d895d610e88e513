"""Database benchmarks, side by side in one run: appends (8 lifts, and a batch of 64) and
nearest-lift queries at 10⁴, 10⁵ and 10⁶ stored rows, in today's layout (segment files joined by
HDF5 virtual datasets) and in the old one (one file, copied whole by each append) up to 10⁵.

    python experiments/bench_database.py --out experiments/results/database.json

Synthetic rows (tests/fake_lifts.py): one lift's arrays (made-up numbers, the shapes of the
6-control-point / 5-time-point configuration) repeated, with task parameters drawn uniformly over
a box of masses, start and goal positions, durations and human sizes; the query times do not
depend on the numbers.  The 10⁶-row database is built as `fake_lifts.synthetic_database` lays
it out (its full segments copies of the first with their own grid indices and tasks).  An
append's figures: median and largest time over ``--appends`` appends in a row (the largest is the
one that rewrites the most segments), the rows and bytes it wrote (segment file and main file) on
average, and the main file's size after them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fake_lifts import random_task_columns, synthetic_database, synthetic_rows  # noqa: E402

from jaxlift import database  # noqa: E402
from jaxlift.database import LiftDB, append_rows  # noqa: E402


def build_append(path, rows):
    """An append as a build does it: it knows the stored grid indices (no duplicate check)."""
    return append_rows(path, rows, check_duplicates=False)
from jaxlift.task import paper_task  # noqa: E402

# ---- the old layout: one file, each append a copy of it (jaxlift before schema 5) -----------


def old_write(path: Path, rows: dict, attrs: dict) -> None:
    """One file of resizable datasets chunked by 64 rows, as schema 4 wrote it.  A dataset whose
    rows are all one row (a broadcast view: every synthetic array but the grid indices and
    tasks) is written chunk by chunk as the same compressed bytes, which takes seconds at 10⁶
    rows instead of minutes of gzip."""
    n = len(rows["grid_index"])
    with h5py.File(path, "w") as f, h5py.File(path.with_name("scratch.h5"), "w") as scratch:
        for key, value in attrs.items():
            f.attrs[key] = value
        for key, data in rows.items():
            options = {"chunks": (64, *data.shape[1:]), "compression": "gzip", "compression_opts": 4}
            options |= {"shuffle": True, "dtype": data.dtype}
            dataset = f.create_dataset(key, shape=data.shape, maxshape=(None, *data.shape[1:]), **options)
            if data.strides[0] == 0 and n >= 64:  # one row repeated
                one = scratch.create_dataset(key, data=np.ascontiguousarray(data[:64]), **options)
                _, raw = one.id.read_direct_chunk((0,) * data.ndim)
                for first in range(0, n, 64):
                    dataset.id.write_direct_chunk((first, *(0,) * (data.ndim - 1)), raw)
                continue
            for first in range(0, n, 4096):
                dataset[first : first + 4096] = data[first : first + 4096]
        f.attrs["n_lifts"] = n
        f.attrs["schema_version"] = 4
    path.with_name("scratch.h5").unlink()


def old_append(path: Path, rows: dict) -> None:
    """Schema 4's append: copy the file, add the rows to the copy, flush it, move it into place."""
    tmp = path.with_name(f".{path.name}.old.tmp")
    shutil.copyfile(path, tmp)
    with h5py.File(tmp, "a") as f:
        n_old = int(f.attrs["n_lifts"])
        for key, data in rows.items():
            f[key].resize(n_old + len(data), axis=0)
            f[key][n_old:] = data
        f.attrs["n_lifts"] = n_old + len(rows["grid_index"])
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ---- measurements ---------------------------------------------------------------------------


def files_bytes(path: Path) -> dict[str, int]:
    """Every file of the database ``path`` (main file, segment files), name → bytes."""
    found = {path.name: path.stat().st_size}
    directory = database.segment_directory(path)
    if directory.is_dir():
        found |= {f"{directory.name}/{p.name}": p.stat().st_size for p in directory.iterdir()}
    return found


def appends(path: Path, n: int, batch: int, count: int, rng, append) -> dict:
    """``count`` appends of ``batch`` synthetic rows each: times, and what each wrote."""
    times, written_rows, written_bytes = [], [], []
    for k in range(count):
        rows, _ = synthetic_rows(batch, rng, n + k * batch)
        rows = {key: np.ascontiguousarray(value) for key, value in rows.items()}
        inodes = {os.stat(path.parent / p).st_ino for p in files_bytes(path)}
        t0 = time.perf_counter()
        append(path, rows)
        times.append(time.perf_counter() - t0)
        after = files_bytes(path)
        new = [p for p in after if os.stat(path.parent / p).st_ino not in inodes]  # not a hard link
        written_bytes.append(sum(after[p] for p in new))
        segments = [p for p in new if p.endswith(".h5") and "/" in p]
        written_rows.append(sum(int(h5py.File(path.parent / p).attrs["n_lifts"]) for p in segments))
    return {
        "batch": batch,
        "appends": count,
        "median_s": float(np.median(times)),
        "max_s": float(np.max(times)),
        "mean_s": float(np.mean(times)),
        "rows_written_mean": float(np.mean(written_rows)) if written_rows[0] else None,
        "mb_written_mean": float(np.mean(written_bytes)) / 1e6,
        "main_file_mb": path.stat().st_size / 1e6,
        "files": len(files_bytes(path)),
    }


def queries(path: Path, rng, count: int) -> dict:
    t0 = time.perf_counter()
    db = LiftDB(path)
    record = {"open_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    db.nearest(paper_task())  # builds the KD-tree
    record["first_query_incl_tree_s"] = time.perf_counter() - t0
    columns = random_task_columns(rng, count)
    tasks = [
        paper_task().replace(
            **{k.split("/")[1]: (tuple(v[i]) if v.ndim == 2 else float(v[i])) for k, v in columns.items()}
        )
        for i in range(count)
    ]
    per_query = []
    for task in tasks:
        t0 = time.perf_counter()
        db.nearest(task, k=1)
        per_query.append(time.perf_counter() - t0)
    record["query_median_ms"] = 1e3 * float(np.median(per_query))
    record["query_p95_ms"] = 1e3 * float(np.percentile(per_query, 95))
    t0 = time.perf_counter()
    db.nearest(tasks, k=5)
    record["batch_query_per_task_ms_k5"] = 1e3 * (time.perf_counter() - t0) / len(tasks)
    t0 = time.perf_counter()
    db.lift(len(db) // 2)
    record["read_one_lift_s"] = time.perf_counter() - t0
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rows", default="10000,100000,1000000", help="database sizes")
    parser.add_argument("--old-rows", default="10000,100000,1000000", help="sizes to time the old layout at")
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--appends", type=int, default=16, help="appends of 8 lifts per size")
    parser.add_argument("--batch", type=int, default=64, help="the larger append's lifts")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    record: dict = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.node()} {platform.processor() or platform.machine()} ({os.cpu_count()} cores)",
        "command": " ".join(sys.argv),
        "segment_rows": database.SEGMENT_ROWS,
        "new": {},
        "old": {},
    }
    for n in [int(v) for v in args.rows.split(",")]:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "lifts.h5"
            t0 = time.perf_counter()
            synthetic_database(path, n)
            entry = {"rows": n, "write_s": time.perf_counter() - t0}
            entry["mb"] = sum(files_bytes(path).values()) / 1e6
            entry |= queries(path, rng, args.queries)
            entry["append_8"] = appends(path, n, 8, args.appends, rng, build_append)
            start = n + 8 * args.appends
            entry[f"append_{args.batch}"] = appends(path, start, args.batch, 4, rng, build_append)
            start += 4 * args.batch
            entry["append_8_checked"] = appends(path, start, 8, 4, rng, append_rows)  # reads grid_index
            record["new"][n] = entry
            print(json.dumps({n: entry}), flush=True)
    for n in [int(v) for v in args.old_rows.split(",") if v]:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "lifts.h5"
            rows, attrs = synthetic_rows(n, rng)
            t0 = time.perf_counter()
            old_write(path, rows, attrs)
            entry = {"rows": n, "write_s": time.perf_counter() - t0, "mb": path.stat().st_size / 1e6}
            t0 = time.perf_counter()
            LiftDB(path)
            entry["open_s"] = time.perf_counter() - t0
            entry["append_8"] = appends(path, n, 8, 3, rng, old_append)
            entry[f"append_{args.batch}"] = appends(path, n + 24, args.batch, 3, rng, old_append)
            record["old"][n] = entry
            print(json.dumps({f"old {n}": entry}), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
