"""HDF5 databases of solved lifts: one row per lift (the layout is public:
the README's table, docs/design.md "Lift databases").

Storage (schema 5).  A database is its main file ``lifts.h5`` — the attributes and, at every
documented dataset path, an HDF5 virtual dataset — and the segment files it joins, in the
directory ``lifts.h5.segments/``: ordinary HDF5 files of at most :data:`SEGMENT_ROWS` rows each,
never changed once written.  A database written at once with no more rows than that is one file
holding its datasets itself (as schema 4 was); its first append makes that file its first segment.

Writing: :func:`write_lifts` creates a database, :func:`append_lifts` adds rows.  Every file is
written beside its place, flushed to disk and moved there (``os.replace``); an append writes one
new segment file (its rows, with the last segments that are not full and no larger — a binary
counter, so fewer than ``2 * SEGMENT_ROWS`` rows and amortised O(log) rewrites of a row) and then
the main file, whose replacement is the commit.  A process killed at any moment (SIGKILL
included) leaves the previous main file and the segments it names, plus files that
:func:`temporary_files` lists; a reader that opened the main file reads that version: segment
files that a newer main file no longer names stay :data:`RETAIN_S` seconds.  The full segments
are joined by an index file (``idx-….h5``, virtual datasets over them, written anew when one more
is full), so the main file maps the index and the segments that are not full: an append's cost
does not grow with the rows stored.

Reading: :class:`LiftDB` (task parameters as arrays, a stored lift as a
:class:`~jaxlift.lift.LiftResult`, nearest stored lifts to a task).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxlift import __version__
from jaxlift.certify import FIELDS as CERTIFICATE_FIELDS
from jaxlift.certify import UNCERTIFIED, Certificate
from jaxlift.dynamics import GRAVITY
from jaxlift.errors import JaxliftError
from jaxlift.problem import ProblemConfig, make_params, problem_for
from jaxlift.task import LiftTask

SCHEMA_VERSION = 5
READABLE_SCHEMAS = (2, 3, 4, 5)  # 2: no duals/*; 2, 3: no splines/*, certificate/*; 5: segment files
APPENDABLE_SCHEMAS = (4, 5)  # a schema 4 file has schema 5's datasets, in one file
SEGMENT_ROWS = 65536  # the most rows of one segment file
SEGMENTS_SUFFIX = ".segments"  # lifts.h5 → lifts.h5.segments/
RETAIN_S = 60.0  # seconds the segment files of a replaced main file stay after its replacement
COPY_ROWS = 4096  # rows per read when a segment file is rewritten
COPY_CACHE_BYTES = 16 << 20
_MAIN_ONLY = ("n_lifts", "segments", "retired", "segment_directory", "index")
TRAJECTORIES = (
    "time",
    "human_q",
    "human_qd",
    "human_qdd",
    "robot_q",
    "robot_qd",
    "robot_qdd",
    "box_q",
    "box_qd",
    "box_qdd",
    "human_tau",
    "robot_tau",
    "box_residual",
    "human_wrench",
    "robot_wrench",
    "hand_error",
    "flange_error",
)
SCALARS = ("objective", "objective_physical", "max_violation", "iterations", "solve_time_s", "compile_time_s")
CHAINS = ("human", "robot", "box")
CHAIN_FIELDS = (
    "theta0",
    "d",
    "a",
    "alpha",
    "mass",
    "com",
    "inertia",
    "q_lower",
    "q_upper",
    "tau_min",
    "tau_max",
    "qd_max",
    "base",
)
TASK_FIELDS = tuple(f.name for f in dataclasses.fields(LiftTask))
CHUNK_ROWS = 64  # the fewest rows of a chunk
CHUNK_BYTES = 64 << 10  # a chunk's uncompressed size, about
SPLINE_DEGREE = 3  # splines/*: clamped cubic B-splines (jaxlift.bspline)
_STRING = {"status": "S32", "human_sex": "S16"}
_DUALS = {"eq_multipliers": "eq", "ineq_multipliers": "ineq", "penalty": "penalty"}  # duals/*


# --------------------------------------------------------------------------------------------
# Rows: the arrays of a batch of lifts, keyed by their dataset path
# --------------------------------------------------------------------------------------------


def lift_rows(results, grid_index: Sequence[int] | None = None) -> dict[str, np.ndarray]:
    """The dataset rows of ``results`` (:class:`~jaxlift.lift.LiftResult`), path → (n, ...) array.

    grid_index: each lift's number in its grid (default 0, 1, ...).
    """
    n = len(results)
    rows: dict[str, np.ndarray] = {}
    rows["grid_index"] = np.asarray(range(n) if grid_index is None else grid_index, dtype=np.int64)
    if rows["grid_index"].shape != (n,):
        raise JaxliftError(f"grid_index must have {n} entries")
    for name in TASK_FIELDS:
        values = [getattr(r.task, name) for r in results]
        rows[f"task/{name}"] = (
            np.array([v.encode() for v in values], dtype=_STRING[name])
            if name in _STRING
            else np.asarray(values, dtype=np.float64)
        )
    rows["status"] = np.array([r.status.encode() for r in results], dtype=_STRING["status"])
    for name in SCALARS:
        dtype = np.int64 if name == "iterations" else np.float64
        rows[name] = np.array([getattr(r, name) for r in results], dtype=dtype)
    rows["x"] = np.stack([np.asarray(r.x, dtype=np.float64) for r in results])
    for name in CERTIFICATE_FIELDS:
        dtype = np.int64 if name == "samples" else np.float64
        rows[f"certificate/{name}"] = np.array(
            [getattr(r.certificate, name) if r.certificate is not None else -1 for r in results], dtype=dtype
        )
    rows |= _dual_rows(results)
    for name in TRAJECTORIES:
        rows[f"trajectories/{name}"] = np.stack([np.asarray(getattr(r, name)) for r in results])
    params = [make_params(r.task) for r in results]
    rows |= _spline_rows(results, params)
    for chain in CHAINS:
        for field in CHAIN_FIELDS:
            rows[f"model/{chain}/{field}"] = np.stack(
                [np.asarray(getattr(getattr(p, chain), field), dtype=np.float64) for p in params]
            )
    return rows


def _dual_rows(results) -> dict[str, np.ndarray]:
    """``duals/{eq, ineq, penalty}``: each lift's final multipliers and penalty (NaN where the
    solver gave none, e.g. IPOPT), sized by its configuration's problem."""
    from jaxlift.lift import warm_start

    _, duals = warm_start(results, penalty_max=np.inf)
    rows = {"duals/eq": duals.lam, "duals/ineq": duals.z, "duals/penalty": duals.penalty}
    missing = duals.barrier <= 0.0
    for key in rows:
        rows[key][missing] = np.nan
    return rows


def _splines(result, params) -> dict[str, np.ndarray]:
    """``{human,robot,box}_control_points`` (n_dof, n_ctrl), rad or m, and ``knots`` (n_ctrl + 4,),
    s: the clamped cubic B-splines (:data:`SPLINE_DEGREE`) of ``result``'s joint profiles."""
    problem = problem_for(result.config)
    points = problem.control_points(np.asarray(result.x, dtype=np.float64), params)
    splines = {f"{chain}_control_points": p for chain, p in zip(CHAINS, points, strict=True)}
    return splines | {"knots": problem.knots(result.task.duration)}


def _spline_rows(results, params) -> dict[str, np.ndarray]:
    """``splines/*`` (:func:`_splines`) of ``results`` with their ``params``."""
    each = [_splines(r, p) for r, p in zip(results, params, strict=True)]
    return {f"splines/{key}": np.stack([s[key] for s in each]) for key in each[0]}


def _searched_columns(standard: np.ndarray, varying: np.ndarray) -> np.ndarray:
    """The columns of ``standard`` (rows, features) the nearest-lift tree searches: those of the
    parameters that vary among the stored lifts, or one zero column when none does (one lift)."""
    return standard[:, varying] if varying.any() else np.zeros((len(standard), 1))


def _chain_attrs(task: LiftTask) -> dict[str, dict]:
    params = make_params(task)
    return {
        chain: {
            "name": getattr(params, chain).name,
            "joint_names": list(getattr(params, chain).joint_names),
            "joint_types": list(getattr(params, chain).joint_types),
        }
        for chain in CHAINS
    }


def _metadata(
    results, *, config: ProblemConfig, solver: str, settings: dict | None, grid=None
) -> dict[str, object]:
    """The file attributes of a database of ``results``."""
    meta: dict[str, object] = {
        "format": "jaxlift lift database",
        "schema_version": SCHEMA_VERSION,
        "jaxlift_version": __version__,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "solver": solver,
        "solver_settings": json.dumps(settings or {}),
        "problem_config": json.dumps(dataclasses.asdict(config)),
        "gravity": np.asarray(GRAVITY, dtype=np.float64),
        "task_fields": json.dumps(list(TASK_FIELDS)),
        "chains": json.dumps(_chain_attrs(results[0].task)),
        "units": "SI: m, rad, s, kg, N, N·m; see the README's database table",
        "spline_degree": SPLINE_DEGREE,
    }
    if grid is not None:
        meta |= {"grid": grid.spec, "grid_fingerprint": grid.fingerprint, "grid_size": len(grid)}
    return meta


# --------------------------------------------------------------------------------------------
# Writing: segment files and the main file, each written beside its place, flushed and moved
# there (os.replace); the main file's replacement is an append's commit
# --------------------------------------------------------------------------------------------


def segment_directory(path: str | Path) -> Path:
    """The directory that holds the segment files of the database ``path`` (``lifts.h5`` →
    ``lifts.h5.segments``; a database stored as a single file has none)."""
    path = Path(path)
    return path.with_name(path.name + SEGMENTS_SUFFIX)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path) -> None:
    with open(path, "rb+") as f:
        os.fsync(f.fileno())


def _segment_table(attrs) -> list[tuple[str, int]] | None:
    """The ``segments`` attribute of a main file, [(file name, rows), ...] in row order; None for a
    database stored in one file."""
    value = attrs.get("segments")
    return None if value is None else [(str(name), int(rows)) for name, rows in json.loads(value)]


def _retired(attrs) -> list[tuple[str, float]]:
    """The ``retired`` attribute: [(file name, UNIX time it was replaced), ...]."""
    return [(str(name), float(t)) for name, t in json.loads(attrs.get("retired", "[]"))]


def _index(attrs) -> tuple[str | None, int]:
    """The ``index`` attribute: (the index file joining the first k segments, k); (None, 0)."""
    name, k = json.loads(attrs.get("index", "[null, 0]"))
    return name, int(k)


def _directory_of(path: Path, attrs) -> Path:
    """The segment directory a main file's virtual datasets point into."""
    name = attrs.get("segment_directory")
    return segment_directory(path) if name is None else path.with_name(str(name))


def temporary_files(path: str | Path) -> list[Path]:
    """Files a killed writer of ``path`` may have left: temporary files beside it and in its
    segment directory, and segment files that its main file does not refer to (written, then
    killed before the commit; or replaced, then killed before they were deleted).  Only a
    process that holds the database's lock may delete them (a live writer's next segment is
    among them until it commits)."""
    import h5py

    path = Path(path)
    found = list(path.parent.glob(f".{path.name}.*.tmp"))
    directory = segment_directory(path)
    referenced: set[str] | None = set()
    if path.exists():
        try:
            with h5py.File(path, "r") as f:
                attrs = dict(f.attrs)
            directory = _directory_of(path, attrs)
            referenced = {name for name, _ in _retired(attrs)}
            if "segments" in attrs:
                referenced |= set(_file_names(attrs))
        except (OSError, KeyError, ValueError, TypeError):
            referenced = None  # unreadable: leave its segments alone
    if directory.is_dir():
        found += directory.glob(".*.tmp")
        if referenced is not None:
            found += [p for p in directory.glob("[si][ed][gx]-*.h5") if p.name not in referenced]
    return sorted(found)


def _replace_atomically(path: Path, fill, prefix: str | None = None) -> None:
    """Write a new version of ``path``: ``fill(tmp)`` writes into a temporary file beside it
    (named ``PREFIX*.tmp``, default ``.NAME.*.tmp``: what :func:`temporary_files` finds), which
    is flushed and moved into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{path.name}." if prefix is None else prefix
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        fill(tmp)
        _fsync_file(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _layout(rows: dict[str, np.ndarray]) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Each dataset's dtype and row shape."""
    return {key: (data.dtype, data.shape[1:]) for key, data in rows.items()}


def _shapes(f) -> list[tuple[str, tuple[int, ...]]]:
    """Every dataset of the open HDF5 file ``f``: (path, shape)."""
    import h5py

    found = []
    f.visititems(lambda name, obj: found.append((name, obj.shape)) if isinstance(obj, h5py.Dataset) else None)
    return found


def _chunk_rows(shape, dtype, resizable: bool) -> int:
    """Rows per chunk: about :data:`CHUNK_BYTES` uncompressed, at least :data:`CHUNK_ROWS` (a
    column of 10⁶ numbers is 123 chunks to read; one stored lift, a chunk of each dataset)."""
    row_bytes = np.dtype(dtype).itemsize * int(np.prod(shape[1:], dtype=np.int64))
    rows = max(CHUNK_ROWS, CHUNK_BYTES // max(row_bytes, 1))
    return rows if resizable else max(1, min(rows, shape[0]))


def _create(f, key: str, data=None, *, shape=None, dtype=None, resizable: bool = False):
    shape = data.shape if data is not None else shape
    return f.create_dataset(
        key,
        data=data,
        shape=None if data is not None else shape,
        dtype=dtype,
        maxshape=(None, *shape[1:]) if resizable else None,
        chunks=(_chunk_rows(shape, dtype if data is None else data.dtype, resizable), *shape[1:]),
        compression="gzip",
        compression_opts=4,
        shuffle=True,
    )


def _next_segment_name(directory: Path, prefix: str = "seg") -> str:
    """``seg-NNNNNNNN.h5`` (or ``idx-…``), one past the highest number there: a name no main file
    has used (a file of a committed database is deleted only when newer ones exist)."""
    numbers = [int(p.stem[4:]) for p in directory.glob(f"{prefix}-*.h5") if p.stem[4:].isdigit()]
    return f"{prefix}-{max(numbers, default=-1) + 1:08d}.h5"


def _write_segments(directory: Path, parts, layout) -> list[tuple[str, int]]:
    """Write ``parts`` in order — each a dict of rows (in memory) or (file, rows) of the rows
    stored in another file — as new segment files of :data:`SEGMENT_ROWS` rows, the last one
    fewer, and return their (name, rows)."""
    import h5py

    counts = [len(p["grid_index"]) if isinstance(p, dict) else p[1] for p in parts]
    ends = np.cumsum(counts)
    written = []
    with contextlib.ExitStack() as stack:
        sources = [p if isinstance(p, dict) else stack.enter_context(h5py.File(p[0], "r")) for p in parts]
        for first in range(0, int(ends[-1]), SEGMENT_ROWS):
            last = min(int(ends[-1]), first + SEGMENT_ROWS)
            pieces = []  # (source, its first row, its last row) of rows first to last
            for source, count, end in zip(sources, counts, ends, strict=True):
                lo, hi = max(first, end - count), min(last, end)
                if lo < hi:
                    pieces.append((source, int(lo - (end - count)), int(hi - (end - count))))
            written.append(_write_segment(directory, pieces, layout))
    return written


def _read_rows(source, key: str, lo: int, hi: int, dtype, shape) -> np.ndarray:
    """Rows ``lo`` to ``hi`` of ``key`` in ``source`` (rows in memory, or an open HDF5 file: read
    through h5py's low-level calls, a tenth of a millisecond less per dataset, which adds up over
    96 datasets and a few segments per append)."""
    import h5py

    if isinstance(source, dict):
        return np.asarray(source[key][lo:hi])
    dataset = h5py.h5d.open(source.id, key.encode())
    out = np.empty((hi - lo, *shape), dtype=dtype)
    space = dataset.get_space()
    space.select_hyperslab((lo, *(0,) * len(shape)), out.shape)
    dataset.read(h5py.h5s.create_simple(out.shape), space, out)
    return out


def _write_segment(directory: Path, pieces, layout) -> tuple[str, int]:
    """Write one new segment file of ``pieces`` (source, first row, last row) in order; return
    (its name, its rows)."""
    import h5py

    directory.mkdir(parents=True, exist_ok=True)
    total = sum(hi - lo for _, lo, hi in pieces)
    name = _next_segment_name(directory)

    def fill(tmp):
        with h5py.File(tmp, "w", rdcc_nbytes=COPY_CACHE_BYTES) as out:
            out.attrs["format"] = "jaxlift lift database segment"
            out.attrs["n_lifts"] = total
            for key, (dtype, shape) in layout.items():
                if total <= COPY_ROWS:  # in one go: an append's rows, with small segments
                    data = [_read_rows(source, key, lo, hi, dtype, shape) for source, lo, hi in pieces]
                    data = data[0] if len(data) == 1 else np.concatenate(data)
                    _create(out, key, data.astype(dtype, copy=False))
                    continue
                dataset = _create(out, key, shape=(total, *shape), dtype=dtype)
                start = 0
                for source, lo, hi in pieces:
                    for first in range(lo, hi, COPY_ROWS):
                        last = min(hi, first + COPY_ROWS)
                        data = _read_rows(source, key, first, last, dtype, shape)
                        dataset[start + first - lo : start + last - lo] = data
                    start += hi - lo

    _replace_atomically(directory / name, fill, prefix=".seg-")
    return name, total


def _link_segment(path: Path, directory: Path) -> str:
    """Make the single-file database ``path`` a segment file of its directory (a hard link; a copy
    where the file system has none) and return its name: the first append to a database stored
    in one file keeps its rows where they are."""
    directory.mkdir(parents=True, exist_ok=True)
    name = _next_segment_name(directory)
    try:
        os.link(path, directory / name)
    except OSError:
        _replace_atomically(directory / name, lambda tmp: shutil.copyfile(path, tmp), prefix=".seg-")
    _fsync_dir(directory)
    return name


def _virtual_dataset(parent, leaf: str, key: str, dtype, shape, sources) -> None:
    """``leaf`` in the group ``parent``: dataset ``key`` as an HDF5 virtual dataset over
    ``sources`` in order, (file name, rows) each; the file names are relative
    (``lifts.h5.segments/seg-….h5``), which HDF5 resolves from the directory of the file that
    holds the virtual dataset, wherever it is moved."""
    import h5py

    zeros = (0,) * len(shape)
    space = h5py.h5s.create_simple((sum(rows for _, rows in sources), *shape))
    plist = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    if np.dtype(dtype).kind == "f":
        plist.set_fill_value(np.array(np.nan, dtype=dtype))  # what a missing segment reads as
    start, source_key = 0, key.encode()
    for name, rows in sources:
        space.select_hyperslab((start, *zeros), (rows, *shape))
        source = h5py.h5s.create_simple((rows, *shape))
        plist.set_virtual(space, name.encode(), source_key, source)
        start += rows
    space.select_all()
    h5py.h5d.create(parent, leaf.encode(), h5py.h5t.py_create(np.dtype(dtype)), space, dcpl=plist)


def _virtual_datasets(f, layout, sources) -> None:
    """Every dataset of ``layout`` in the open file ``f``, virtual over ``sources``."""
    groups = {"": f.id}
    for key, (dtype, shape) in layout.items():
        group, _, leaf = key.rpartition("/")
        if group not in groups:
            groups[group] = f.require_group(group).id
        _virtual_dataset(groups[group], leaf, key, dtype, shape, sources)


def _write_index(directory: Path, table, layout) -> str:
    """Write a new index file joining the segments of ``table`` (virtual datasets over them) and
    return its name: the main file maps the full segments through it, so a commit's mappings do
    not grow with the database."""
    import h5py

    name = _next_segment_name(directory, "idx")

    def fill(tmp):
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = "jaxlift lift database segment index"
            f.attrs["n_lifts"] = sum(rows for _, rows in table)
            _virtual_datasets(f, layout, table)

    _replace_atomically(directory / name, fill, prefix=".idx-")
    return name


def _commit(path: Path, attrs: dict, table, layout, directory: Path, retired=(), index=(None, 0)) -> list:
    """Replace the main file ``path`` by one of ``attrs`` and virtual datasets over ``table``'s
    segments (in ``directory``): the commit point of a write.  Its first full segments (two or
    more) are mapped through an index file (``index``, the last one, or a new one when more
    segments are full); returns ``retired`` with the index file it replaced."""
    import h5py

    retired = list(retired)
    full = next((k for k, (_, rows) in enumerate(table) if rows < SEGMENT_ROWS), len(table))
    if full < 2:
        index = (None, 0)
    elif index[1] != full:
        if index[0] is not None:
            retired.append((index[0], time.time()))
        index = (_write_index(directory, table[:full], layout), full)
    # the full segments' rows: a database once stored in one file may hold more than SEGMENT_ROWS
    first = [(index[0], sum(rows for _, rows in table[: index[1]]))] if index[0] else []
    sources = [(f"{directory.name}/{name}", rows) for name, rows in first + table[index[1] :]]

    def fill(tmp):
        with h5py.File(tmp, "w") as f:
            for key, value in attrs.items():
                f.attrs[key] = value
            f.attrs["n_lifts"] = sum(rows for _, rows in table)
            f.attrs["segment_directory"] = directory.name
            f.attrs["segments"] = json.dumps([list(entry) for entry in table])
            f.attrs["retired"] = json.dumps([list(entry) for entry in retired])
            f.attrs["index"] = json.dumps(list(index))
            _virtual_datasets(f, layout, sources)

    _replace_atomically(path, fill)
    return retired


def _remove_unreferenced(path: Path) -> None:
    """Delete the segment files the (new) main file ``path`` does not refer to, and the directory
    when it is left empty: after a write that replaced a whole database."""
    directory = segment_directory(path)
    if not directory.is_dir():
        return
    for stale in temporary_files(path):
        if stale.parent == directory:
            stale.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        directory.rmdir()


def write_rows(path: str | Path, rows: dict[str, np.ndarray], attrs: dict[str, object]) -> Path:
    """Create the database ``path`` holding ``rows`` (see :func:`lift_rows`) and ``attrs``,
    replacing any database there only once the new one is complete: one file when the rows fit
    in a segment (:data:`SEGMENT_ROWS`), else the main file and its segment directory."""
    import h5py

    path = Path(path)
    n = len(rows["grid_index"])
    for key, data in rows.items():
        if len(data) != n:
            raise JaxliftError(f"row count of {key} is {len(data)}, expected {n}")
    attrs = {**attrs, "schema_version": SCHEMA_VERSION}
    if n <= SEGMENT_ROWS:

        def fill(tmp):
            with h5py.File(tmp, "w") as f:
                for key, value in attrs.items():
                    f.attrs[key] = value
                for key, data in rows.items():
                    _create(f, key, data, resizable=True)
                f.attrs["n_lifts"] = n

        _replace_atomically(path, fill)
    else:
        directory = segment_directory(path)
        table = _write_segments(directory, [rows], _layout(rows))
        _commit(path, attrs, table, _layout(rows), directory)
    _remove_unreferenced(path)
    return path


def write_lifts(
    path: str | Path,
    results,
    *,
    grid=None,
    grid_index: Sequence[int] | None = None,
    solver_settings: dict | None = None,
) -> Path:
    """Write ``results`` (:class:`~jaxlift.lift.LiftResult` of one config and solver) as a new
    database at ``path``; ``grid`` (a :class:`~jaxlift.grid.TaskGrid`) when they belong to one."""
    if not results:
        raise JaxliftError("no lifts to write")
    attrs = _metadata(
        results, config=results[0].config, solver=results[0].solver, settings=solver_settings, grid=grid
    )
    return write_rows(path, lift_rows(results, grid_index), attrs)


def append_lifts(
    path: str | Path, results, grid_index: Sequence[int], *, check_duplicates: bool = True
) -> int:
    """Add ``results`` with their ``grid_index`` to the database ``path``; returns the new row
    count.  Refuses lifts whose grid index is already stored (check_duplicates=False: the caller
    knows they are not, as a build does — the check reads every stored grid index, 8 bytes a
    row, the one part of an append that grows with the file)."""
    return append_rows(path, lift_rows(results, grid_index), check_duplicates=check_duplicates)


def _fused(table: list[tuple[str | None, int]], n_new: int) -> int:
    """How many of ``table``'s last segments an append of ``n_new`` rows rewrites together with
    them: each one that is not full and holds no more rows than those gathered so far.  A binary
    counter: every segment but the last log2(SEGMENT_ROWS / batch) + 1 or so is full, a row is
    rewritten about that many times before its segment is, and an append rewrites fewer than
    2 SEGMENT_ROWS rows."""
    fused, run = 0, n_new
    while fused < len(table):
        rows = table[-1 - fused][1]
        if rows >= SEGMENT_ROWS or rows > run:
            break
        run += rows
        fused += 1
    return fused


def append_rows(path: str | Path, rows: dict[str, np.ndarray], *, check_duplicates: bool = True) -> int:
    """Add ``rows`` (see :func:`lift_rows`) to the database ``path``: write the new rows, with
    the last segments that :func:`_fused` picks, as one new segment file (two or more when they
    fill one: full ones, then the rest), then the new main file
    (its commit); delete the segment files that a main file replaced more than
    :data:`RETAIN_S` s ago.  A database stored in one file (a small one, or of schema 4) becomes
    its directory's first segment (a hard link).  Returns the new row count.  check_duplicates:
    as in :func:`append_lifts`."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise JaxliftError(f"database {path} does not exist")
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            version, n_old = int(attrs.get("schema_version", -1)), int(attrs["n_lifts"])
            if version in APPENDABLE_SCHEMAS:
                if "segments" in attrs:
                    _check_segments(path, attrs, n_old)
                stored = dict(_shapes(f))
                new = np.asarray(rows["grid_index"])
                duplicates = new[np.isin(new, f["grid_index"][:n_old])] if check_duplicates else new[:0]
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise JaxliftError(f"{path} is not a readable jaxlift database: {err}") from None
    if version not in APPENDABLE_SCHEMAS:
        raise JaxliftError(
            f"{path} has schema version {version}; this jaxlift appends to versions "
            f"{' and '.join(map(str, APPENDABLE_SCHEMAS))} only: build a new database"
        )
    if duplicates.size:
        raise JaxliftError(f"{path}: grid points {duplicates.tolist()} are already stored")
    n_new = len(rows["grid_index"])
    if set(stored) != set(rows):
        differ = sorted(set(stored) ^ set(rows))
        raise JaxliftError(f"{path}: its datasets are not this jaxlift's (differ: {', '.join(differ[:4])})")
    for key, data in rows.items():
        if len(data) != n_new:
            raise JaxliftError(f"row count of {key} is {len(data)}, expected {n_new}")
        if stored[key][1:] != data.shape[1:]:
            raise JaxliftError(f"{path}: {key} has rows of shape {stored[key][1:]}, not {data.shape[1:]}")
    directory = _directory_of(path, attrs)
    table: list[tuple[str | None, int]] = _segment_table(attrs) or [(None, n_old)]
    split = len(table) - _fused(table, n_new)
    kept, fused = table[:split], table[split:]
    new_table = [(name or _link_segment(path, directory), count) for name, count in kept]
    sources = [(path if name is None else directory / name, count) for name, count in fused]
    new_table += _write_segments(directory, [*sources, rows], _layout(rows))
    now = time.time()
    old = _retired(attrs)
    expired = [name for name, t in old if now - t >= RETAIN_S]
    retired = [(name, t) for name, t in old if now - t < RETAIN_S] + [(n, now) for n, _ in fused if n]
    kept_attrs = {k: v for k, v in attrs.items() if k not in _MAIN_ONLY}
    kept_attrs["schema_version"] = SCHEMA_VERSION  # a schema 4 file's rows are schema 5's
    _commit(path, kept_attrs, new_table, _layout(rows), directory, retired, _index(attrs))
    for name in expired:
        (directory / name).unlink(missing_ok=True)
    return sum(count for _, count in new_table)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


def _file_names(attrs) -> list[str]:
    """The files in its segment directory that a main file reads: its segments, its index."""
    index, _ = _index(attrs)
    return [name for name, _ in _segment_table(attrs)] + ([index] if index else [])


def _check_segments(path: Path, attrs, n: int) -> Path:
    """The segment directory of the main file ``path``, once every segment file its virtual
    datasets read is there (HDF5 would read a missing one as fill values)."""
    directory = _directory_of(path, attrs)
    copy = f"a database is {path.name} together with {directory.name}/: copy or move both"
    if not directory.is_dir():
        raise JaxliftError(f"{path}: its rows are in {directory}/, which is missing ({copy})")
    table = _segment_table(attrs)
    for name in _file_names(attrs):
        if not (directory / name).is_file():
            raise JaxliftError(f"{path}: segment file {directory / name} is missing ({copy})")
    if sum(rows for _, rows in table) != n:
        raise JaxliftError(f"{path}: its segments hold other than its {n} rows")
    return directory


def _feature_columns(task_columns: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
    """Numeric task parameters as an (n, m) matrix (vectors split into components, sex 0/1)."""
    names, columns = [], []
    for field in TASK_FIELDS:
        values = task_columns[field]
        if field == "human_sex":
            names.append(field)
            columns.append((values == b"female").astype(np.float64)[:, None])
        elif values.ndim == 2:
            names += [f"{field}_{c}" for c in "xyz"[: values.shape[1]]]
            columns.append(values)
        else:
            names.append(field)
            columns.append(values[:, None])
    return names, np.hstack(columns)


def _task_features(tasks) -> np.ndarray:
    """:func:`_feature_columns` of a list of :class:`LiftTask` (m, features)."""
    columns = {name: np.asarray([getattr(t, name) for t in tasks]) for name in TASK_FIELDS}
    columns["human_sex"] = np.array([s.encode() for s in columns["human_sex"]])
    return _feature_columns(columns)[1]


class LiftDB:
    """A lift database opened for reading: ``len(db)``, task parameters as arrays, stored lifts,
    nearest stored lifts to a task.

    The row-level columns (task parameters, status, statistics) are read once on opening; a
    stored lift's arrays are read on demand.  Opening never changes the file; a file that a build
    replaces later keeps its rows (rows are only ever appended).
    """

    def __init__(self, path: str | Path):
        import h5py

        self.path = Path(path)
        if not self.path.exists():
            raise JaxliftError(f"database {self.path} does not exist")
        try:
            with h5py.File(self.path, "r") as f:
                self._read(f)
        except JaxliftError:
            raise
        except (OSError, KeyError, ValueError, TypeError) as err:
            raise JaxliftError(f"{self.path} is not a readable jaxlift database: {err}") from None
        self._trees: dict[bool, tuple] = {}

    def _read(self, f) -> None:
        attrs = dict(f.attrs)
        if attrs.get("format") != "jaxlift lift database" and "schema_version" not in attrs:
            raise JaxliftError(f"{self.path} is not a jaxlift database (no format attribute)")
        version = int(attrs.get("schema_version", -1))
        if version not in READABLE_SCHEMAS:
            raise JaxliftError(
                f"{self.path} has schema version {version}; "
                f"this jaxlift ({__version__}) reads {', '.join(map(str, READABLE_SCHEMAS))}"
            )
        self.schema_version = version
        self.attrs = attrs
        n = int(attrs["n_lifts"])
        self.segments = _segment_table(attrs)
        self.segment_directory = None
        if self.segments is not None:
            self.segment_directory = _check_segments(self.path, attrs, n)
        self.task_columns = {name: f[f"task/{name}"][:n] for name in TASK_FIELDS}
        self.grid_index = f["grid_index"][:n]
        self.status = f["status"][:n].astype(str)
        self.statistics = {name: f[name][:n] for name in SCALARS}
        for key, column in [*self.task_columns.items(), ("status", self.status), *self.statistics.items()]:
            if len(column) != n:
                raise JaxliftError(f"{self.path}: {key} has {len(column)} rows, the file says {n}")
        # the worst of each check between time points (certificate/*); none in older files
        self.certificates = None
        if "certificate" in f:
            self.certificates = {name: f[f"certificate/{name}"][:n] for name in CERTIFICATE_FIELDS}
        # a file written before the speed-limit rows and the torque margin holds lifts solved
        # without them
        before = {"speed_limits": False, "torque_margin": 0.0}
        self.config = ProblemConfig(**{**before, **json.loads(attrs["problem_config"])})
        self.solver = str(attrs["solver"])
        self.chains = json.loads(attrs["chains"])

    def files(self) -> list[Path]:
        """The files that hold the database: the main file, its segment files and their index."""
        if self.segments is None:
            return [self.path]
        return [self.path, *(self.segment_directory / name for name in _file_names(self.attrs))]

    def __len__(self) -> int:
        return len(self.grid_index)

    @property
    def converged(self) -> np.ndarray:
        """(n,) bool: which stored lifts converged and are certified (status ``"converged"``; an
        ``"uncertified"`` lift is not; a lift of a file written before certificates is, by its
        solver's word)."""
        return self.status == "converged"

    @property
    def solver_converged(self) -> np.ndarray:
        """(n,) bool: which stored lifts the solver converged on, certified or not."""
        return np.isin(self.status, ["converged", UNCERTIFIED])

    @property
    def grid_fingerprint(self) -> str | None:
        value = self.attrs.get("grid_fingerprint")
        return None if value is None else str(value)

    def task(self, i: int) -> LiftTask:
        """The task of row ``i``."""
        values = {}
        for name, column in self.task_columns.items():
            value = column[i]
            if isinstance(value, bytes):
                value = value.decode()
            elif np.ndim(value):
                value = tuple(float(v) for v in value)
            else:
                value = float(value)
            values[name] = value
        return LiftTask(**values)

    def lift(self, i: int):
        """Row ``i`` as a :class:`~jaxlift.lift.LiftResult` (arrays in physical units)."""
        import h5py

        from jaxlift.lift import LiftResult

        if not -len(self) <= i < len(self):
            raise JaxliftError(f"{self.path} has {len(self)} lifts; there is no lift {i}")
        i = int(i) % len(self)
        with h5py.File(self.path, "r") as f:
            arrays = {name: f[f"trajectories/{name}"][i] for name in TRAJECTORIES}
            x = f["x"][i]
            if "duals" in f and np.isfinite(f["duals/penalty"][i]):
                arrays |= {
                    "eq_multipliers": f["duals/eq"][i],
                    "ineq_multipliers": f["duals/ineq"][i],
                    "penalty": float(f["duals/penalty"][i]),
                }
        return LiftResult(
            task=self.task(i),
            config=self.config,
            solver=self.solver,
            status=str(self.status[i]),
            **{name: (int if name == "iterations" else float)(self.statistics[name][i]) for name in SCALARS},
            x=x,
            **arrays,
            certificate=self.certificate(i),
        )

    SOLUTION_CACHE_ROWS = 4096
    """Rows whose :meth:`solutions` a :class:`LiftDB` keeps in memory (rows never change)."""

    def solutions(self, rows) -> dict[str, np.ndarray]:
        """What a warm start needs of ``rows`` (k,), without the trajectories: ``x`` (k, n),
        ``eq_multipliers`` (k, m_eq), ``ineq_multipliers`` (k, m_in + 2n) and ``penalty`` (k,)
        (NaN rows and penalty where a lift has no multipliers: IPOPT's, or an older schema).
        Up to :attr:`SOLUTION_CACHE_ROWS` rows read are kept (a database that small is read
        whole on first use): predictions read the file once."""
        import h5py

        rows = np.asarray(rows, dtype=np.int64)
        if rows.size and not np.all((-len(self) <= rows) & (rows < len(self))):
            raise JaxliftError(f"{self.path} has {len(self)} lifts; there are no lifts {rows.tolist()}")
        rows = rows % max(len(self), 1)
        cache = self.__dict__.setdefault("_solutions", {})
        missing = np.unique([r for r in rows.tolist() if r not in cache])
        if missing.size and len(self) <= self.SOLUTION_CACHE_ROWS:
            missing = np.arange(len(self))  # a small database at once: contiguous reads
        if missing.size:
            with h5py.File(self.path, "r") as f:
                read = {"x": f["x"][missing]}
                if "duals" in f:
                    read |= {key: f[f"duals/{name}"][missing] for key, name in _DUALS.items()}
            penalty = read.get("penalty", np.full(len(missing), np.nan))
            if len(cache) + len(missing) > self.SOLUTION_CACHE_ROWS:
                cache.clear()
            for k, r in enumerate(missing.tolist()):
                has = np.isfinite(penalty[k]) and "eq_multipliers" in read
                cache[r] = (
                    read["x"][k],
                    read["eq_multipliers"][k] if has else None,
                    read["ineq_multipliers"][k] if has else None,
                    float(penalty[k]),
                )
        entries = [cache[r] for r in rows.tolist()]
        out = {"x": np.stack([e[0] for e in entries]), "penalty": np.array([e[3] for e in entries])}
        for j, key in ((1, "eq_multipliers"), (2, "ineq_multipliers")):
            sizes = [len(e[j]) for e in entries if e[j] is not None]
            if sizes:
                out[key] = np.stack([np.full(sizes[0], np.nan) if e[j] is None else e[j] for e in entries])
        return out

    def certificate(self, i: int) -> Certificate | None:
        """Row ``i``'s :class:`~jaxlift.certify.Certificate` (None in a file of an older schema,
        or for a lift stored without one)."""
        if self.certificates is None or self.certificates["samples"][i] < 0:
            return None
        return Certificate(
            **{k: (int if k == "samples" else float)(v[i]) for k, v in self.certificates.items()}
        )

    def worst_certificate(self) -> dict | None:
        """The worst of each certificate column over the lifts that the solver converged on,
        certified or not, column name → value (None: there are none, or the file has no
        certificates)."""
        if self.certificates is None:
            return None
        stored = (self.certificates["samples"] >= 0) & self.solver_converged
        if not stored.any():
            return None
        return {
            name: (int if name == "samples" else float)(column[stored].max())
            for name, column in self.certificates.items()
        }

    def summary(self) -> dict:
        """What ``jaxlift info`` shows, as JSON-ready values: path, size (bytes, all its files), its
        segment directory and segment files (None and 0 for a database in one file), lift and status
        counts, the grid and problem configuration it was built from, solver and its settings,
        chains, gravity (m/s²), schema and jaxlift versions, creation date and
        :meth:`worst_certificate`."""
        import collections

        counts = collections.Counter(self.status.tolist())
        attrs = self.attrs
        return {
            "path": str(self.path),
            "size_bytes": sum(file.stat().st_size for file in self.files()),
            "segment_directory": None if self.segments is None else str(self.segment_directory),
            "segment_files": 0 if self.segments is None else len(self.segments),
            "n_lifts": len(self),
            "grid_size": int(attrs["grid_size"]) if "grid_size" in attrs else None,
            "converged": int(counts.get("converged", 0)),
            "converged_fraction": counts.get("converged", 0) / len(self) if len(self) else 0.0,
            "status_counts": dict(counts),
            "grid": json.loads(attrs["grid"]) if "grid" in attrs else None,
            "problem_config": json.loads(attrs["problem_config"]),
            "solver": self.solver,
            "solver_settings": json.loads(attrs["solver_settings"]),
            "chains": {k: f"{c['name']} ({len(c['joint_names'])} DOFs)" for k, c in self.chains.items()},
            "gravity": np.asarray(attrs["gravity"]).tolist(),
            "schema_version": int(attrs["schema_version"]),
            "jaxlift_version": str(attrs["jaxlift_version"]),
            "created": str(attrs.get("created", "")),
            "certificate_worst": self.worst_certificate(),
        }

    def splines(self, i: int) -> dict[str, np.ndarray]:
        """Row ``i``'s B-splines: ``human_control_points`` (13, n_ctrl), ``robot_control_points``
        (10, n_ctrl), ``box_control_points`` (6, n_ctrl) in rad or m, ``knots`` (n_ctrl + 4,) in s
        (degree :data:`SPLINE_DEGREE`); read from ``splines/*``, or computed from ``x`` in a file
        of an older schema that has none."""
        import h5py

        if not -len(self) <= i < len(self):
            raise JaxliftError(f"{self.path} has {len(self)} lifts; there is no lift {i}")
        i = int(i) % len(self)
        with h5py.File(self.path, "r") as f:
            if "splines" in f:
                return {key: f[f"splines/{key}"][i] for key in f["splines"]}
        lift = self.lift(i)
        return _splines(lift, make_params(lift.task))

    def model(self, i: int) -> dict[str, dict[str, np.ndarray]]:
        """The chains' parameters stored with row ``i``: chain → field → array."""
        import h5py

        with h5py.File(self.path, "r") as f:
            return {c: {k: f[f"model/{c}/{k}"][i] for k in CHAIN_FIELDS} for c in CHAINS}

    # ---- nearest stored lifts ----------------------------------------------------------------

    def _tree(self, converged_only: bool):
        if converged_only not in self._trees:
            from scipy.spatial import KDTree

            names, features = _feature_columns(self.task_columns)
            rows = np.flatnonzero(self.converged) if converged_only else np.arange(len(self))
            if rows.size == 0:
                raise JaxliftError(f"{self.path} holds no {'converged ' if converged_only else ''}lifts")
            mean = features.mean(axis=0)
            scale = features.std(axis=0)
            # not scale > 0: the std of a column of equal values can be ~1e-17, not 0
            varying = np.ptp(features, axis=0) > 0
            scale = np.where(varying, scale, 1.0)
            standard = (features[rows] - mean) / scale
            self._trees[converged_only] = (
                # built unbalanced and without shrinking its nodes: 4x faster to build at
                # 10⁶ rows (0.7 s against 2.7), about as fast to query
                KDTree(_searched_columns(standard, varying), balanced_tree=False, compact_nodes=False),
                rows,
                mean,
                scale,
                varying,
                standard[0, ~varying],
            )
        return self._trees[converged_only]

    def nearest(self, task, k: int = 1, *, converged_only: bool = True):
        """The ``k`` stored lifts nearest to ``task`` (a :class:`LiftTask` or a list of them).

        Distance: Euclidean over the task parameters standardised by the database's mean and
        standard deviation of each (a parameter that all rows share counts in its own units).
        Returns (indices, distances): (k,) each for one task, (m, k) for m tasks; rows are
        database rows (``db.lift(index)``).  converged_only: only converged and certified lifts
        (:attr:`converged`).
        """
        single = isinstance(task, LiftTask)
        tasks = [task] if single else list(task)
        tree, rows, mean, scale, varying, constant = self._tree(converged_only)
        k = min(int(k), len(rows))
        if k < 1:
            raise JaxliftError("k must be at least 1")
        query = (_task_features(tasks) - mean) / scale
        distances, found = tree.query(_searched_columns(query, varying), k=k)
        distances, found = np.reshape(distances, (len(tasks), k)), np.reshape(found, (len(tasks), k))
        offset = np.sum((query[:, ~varying] - constant) ** 2, axis=1, keepdims=True)
        distances = np.sqrt(distances**2 + offset)
        indices = rows[found]
        return (indices[0], distances[0]) if single else (indices, distances)

    def neighbours(self, task, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` converged lifts nearest to each of ``tasks`` (a :class:`LiftTask` or a list
        of m), where :meth:`nearest` looks: ``(indices (m, k), offsets (m, k, d), outside (m,))``
        — database rows, their standardised task parameters minus the task's over the d
        parameters that vary among the stored lifts, and the task's distance along the
        parameters they share (0 where it shares them too)."""
        tasks = [task] if isinstance(task, LiftTask) else list(task)
        tree, rows, mean, scale, varying, constant = self._tree(True)
        indices, _ = self.nearest(tasks, k=k)
        indices = np.reshape(indices, (len(tasks), -1))
        query = (_task_features(tasks) - mean) / scale
        found = np.searchsorted(rows, indices)
        offsets = np.asarray(tree.data)[found] - _searched_columns(query, varying)[:, None, :]
        outside = np.sqrt(np.sum((query[:, ~varying] - constant) ** 2, axis=1))
        return indices, offsets, outside

    def predict(self, task, **kwargs):
        """A lift for ``task`` (one or a list) interpolated from its stored neighbours, with an
        error estimate: :func:`jaxlift.prediction.predict` (its keyword arguments)."""
        from jaxlift.prediction import predict

        return predict(self, task, **kwargs)


def read_lift(path: str | Path, index: int | None = None):
    """Lift ``index`` (default: the first, or the only one) of a database or one-lift file, a
    :class:`~jaxlift.lift.LiftResult`."""
    db = LiftDB(path)
    if len(db) == 0:
        raise JaxliftError(f"{path} holds no lifts")
    return db.lift(0 if index is None else index)
