"""The database's storage: segment files joined by HDF5 virtual datasets in a small main file —
an append writes one segment file and the main file whatever the database's size, a writer
SIGKILLed at any moment leaves a database that opens, is consistent and takes the next append,
a reader keeps its snapshot, a copied database reads (h5py and the HDF5 C library's own calls),
a main file without its segments is a one-line error, a single-file database of schema 4 reads
and converts.  Made-up rows, no solve."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from fake_lifts import fake_result, synthetic_database, synthetic_rows

from jaxlift import database
from jaxlift.cli import main
from jaxlift.database import (
    LiftDB,
    append_lifts,
    append_rows,
    segment_directory,
    temporary_files,
    write_lifts,
)
from jaxlift.errors import JaxliftError
from jaxlift.task import paper_task

TESTS = str(Path(__file__).resolve().parents[1])


def rows_of(n: int, first: int, seed: int = 0) -> dict:
    rows, _ = synthetic_rows(n, np.random.default_rng(seed), first)
    return {key: np.ascontiguousarray(value) for key, value in rows.items()}


def files(path: Path) -> dict[str, int]:
    """The database's files, name → inode (a rewritten file has a new one)."""
    found = {path.name: path.stat().st_ino}
    directory = segment_directory(path)
    if directory.is_dir():
        found |= {p.name: p.stat().st_ino for p in directory.iterdir()}
    return found


def c_library_read(path: Path, name: str) -> np.ndarray:
    """Dataset ``name`` of the file ``path``, as float64, read through the HDF5 C library's API
    (H5Fopen, H5Dopen2, H5Dread: the calls any HDF5 reader makes) — h5py's bundled library,
    called with ctypes."""
    import ctypes
    import ctypes.util

    found = sorted((Path(h5py.__file__).parent.parent / "h5py.libs").glob("libhdf5-*.so*"))
    lib = ctypes.CDLL(str(found[0]) if found else ctypes.util.find_library("hdf5"))
    hid = ctypes.c_int64
    for function, args in (("H5Fopen", [ctypes.c_char_p, ctypes.c_uint, hid]),
                           ("H5Dopen2", [hid, ctypes.c_char_p, hid]), ("H5Dget_space", [hid])):
        getattr(lib, function).restype, getattr(lib, function).argtypes = hid, args
    lib.H5Dread.argtypes = [hid, hid, hid, hid, hid, ctypes.c_void_p]
    for function in ("H5Sget_simple_extent_ndims", "H5Dclose", "H5Sclose", "H5Fclose"):
        getattr(lib, function).argtypes = [hid]
    lib.H5open()
    default, all_, read_only = 0, 0, 0  # H5P_DEFAULT, H5S_ALL, H5F_ACC_RDONLY
    f = lib.H5Fopen(str(path).encode(), read_only, default)
    dataset = lib.H5Dopen2(f, name.encode(), default)
    space = lib.H5Dget_space(dataset)
    dims = (ctypes.c_uint64 * 8)()
    lib.H5Sget_simple_extent_dims.argtypes = [hid, ctypes.c_void_p, ctypes.c_void_p]
    rank = lib.H5Sget_simple_extent_ndims(space)
    lib.H5Sget_simple_extent_dims(space, dims, None)
    out = np.empty(tuple(dims[:rank]), np.float64)
    native_double = hid.in_dll(lib, "H5T_NATIVE_DOUBLE_g")
    status = lib.H5Dread(dataset, native_double, all_, all_, default, out.ctypes.data)
    for close, handle in ((lib.H5Sclose, space), (lib.H5Dclose, dataset), (lib.H5Fclose, f)):
        close(handle)
    assert min(f, dataset, space) > 0 and status >= 0, (f, dataset, space, status)
    return out


def check_consistent(path: Path) -> int:
    """The database opens; every dataset has its row count; grid indices 0, 1, ..., n - 1."""
    db = LiftDB(path)
    n = len(db)
    assert db.grid_index.tolist() == list(range(n))
    with h5py.File(path) as f:
        assert f.attrs["n_lifts"] == n
        shapes = database._shapes(f)
        assert len(shapes) == 96 and all(shape[0] == n for _, shape in shapes)
        assert not np.isnan(f["objective"][:]).any()  # no missing segment read as fill values
    return n


def test_an_append_writes_one_segment_and_the_main_file_whatever_the_size(tmp_path, monkeypatch):
    """With segments of 64 rows (SEGMENT_ROWS), 200 rows and appends of 8: each append writes
    the main file and one new segment file — two when its rows fill one, a full one and the
    rest — of fewer than 2 x 64 rows, never rewriting a full one; in all a row is written at most
    log2(64 / 8) + 2 = 5 times; the database holds its full segments and at most 4 others; the
    main file maps the full ones through one index file (rewritten when one more is full), so its
    size does not grow with the rows."""
    monkeypatch.setattr(database, "SEGMENT_ROWS", 64)
    monkeypatch.setattr(database, "RETAIN_S", 0.0)  # replaced segments go at the next commit
    path = tmp_path / "lifts.h5"
    synthetic_database(path, 200)
    written = 0
    for k in range(20):
        before = files(path)
        full_before = {name for name, count in LiftDB(path).segments if count == 64}
        n = append_rows(path, rows_of(8, 200 + 8 * k, seed=k))
        after = files(path)
        new = sorted(name for name, inode in after.items() if before.get(name) != inode)
        segments = [name for name in new if name.startswith("seg-")]
        assert path.name in new and 1 <= len(segments) <= 2, k  # the main file, segment file(s)
        table = LiftDB(path).segments
        assert [name for name, _ in table[-len(segments) :]] == segments  # the newest, at the end
        rows = [count for _, count in table[-len(segments) :]]
        assert sum(rows) < 2 * 64 and (len(rows) == 1 or rows[0] == 64)
        full = {name for name, count in table if count == 64}
        assert full_before <= full  # full segments stay as they are
        indexes = [name for name in new if name.startswith("idx-")]
        assert new == sorted([path.name, *segments, *indexes])  # nothing else
        assert len(indexes) == (full != full_before)  # a new index file when more are full
        written += sum(rows)
        assert len(table) - len(full) <= 4 and n == 200 + 8 * (k + 1)
        # its 96 datasets' mappings: the index file, the segments that are not full
        assert path.stat().st_size <= 60_000 + 12_000 * (len(table) - len(full) + 1)
    assert written <= 20 * 8 * 5
    assert check_consistent(path) == 360


def test_a_reader_keeps_its_snapshot_and_replaced_segments_go_later(tmp_path, monkeypatch):
    path = tmp_path / "lifts.h5"
    synthetic_database(path, 8)
    append_rows(path, rows_of(8, 8, seed=1))  # [8] + 8 → one segment of 16
    old = h5py.File(path)  # a reader of the 16-row version, its datasets not read yet
    append_rows(path, rows_of(16, 16, seed=2))  # rewrites that segment together with the new rows
    assert len(LiftDB(path).segments) == 1 and len(LiftDB(path)) == 32
    # the replaced segment is kept (RETAIN_S): the old version reads in full
    assert old["grid_index"][:].tolist() == list(range(16)) and not np.isnan(old["objective"][:]).any()
    old.close()
    with h5py.File(path) as f:
        replaced = {name for name, _ in json.loads(f.attrs["retired"])}
    assert len(replaced) == 1
    assert replaced <= {p.name for p in segment_directory(path).iterdir()}
    assert temporary_files(path) == []  # a replaced segment is no killed writer's leftover
    monkeypatch.setattr(database, "RETAIN_S", 0.0)
    append_rows(path, rows_of(8, 32, seed=3))  # deletes it
    assert not replaced & {p.name for p in segment_directory(path).iterdir()}
    assert check_consistent(path) == 40


def test_a_copied_database_reads_and_the_main_file_alone_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(database, "SEGMENT_ROWS", 16)  # two full segments, joined by an index file
    path = tmp_path / "db" / "lifts.h5"
    synthetic_database(path, 24)
    append_rows(path, rows_of(8, 24, seed=1))
    assert [count for _, count in LiftDB(path).segments] == [16, 16]
    with h5py.File(path) as f:
        assert json.loads(f.attrs["index"])[1] == 2
    copy = tmp_path / "elsewhere" / "lifts.h5"
    shutil.copytree(path.parent, copy.parent)
    original = LiftDB(copy).task_columns["box_mass"]
    # another database where the first was, with segment files of the same names
    shutil.rmtree(path.parent)
    synthetic_database(path, 24, seed=5)
    append_rows(path, rows_of(8, 24, seed=6))
    assert sorted(os.listdir(segment_directory(path))) == sorted(os.listdir(segment_directory(copy)))
    monkeypatch.chdir(path.parent)  # HDF5 resolves the copy's segment names from its own directory
    db = LiftDB(copy)
    assert len(db) == 32 and np.array_equal(db.task_columns["box_mass"], original)
    assert not np.array_equal(LiftDB(path).task_columns["box_mass"], original)
    with h5py.File(copy) as f:
        assert f["trajectories/human_tau"].shape == (32, 5, 13)
        assert np.array_equal(f["task/box_mass"][:], original)
        tau = f["trajectories/human_tau"][:]
    # the HDF5 C library's own calls (what MATLAB's H5F / H5D functions and h5read make), not h5py's
    assert np.array_equal(c_library_read(copy, "task/box_mass"), original)
    assert np.array_equal(c_library_read(copy, "trajectories/human_tau"), tau)
    assert db.lift(30).task == db.task(30)
    # the main file alone (`cp lifts.h5`)
    alone = tmp_path / "alone" / "lifts.h5"
    alone.parent.mkdir()
    shutil.copy(copy, alone)
    for call in (lambda: LiftDB(alone), lambda: append_rows(alone, rows_of(8, 32))):
        with pytest.raises(JaxliftError) as err:
            call()
        message = str(err.value)
        assert "\n" not in message and "lifts.h5.segments/, which is missing" in message
        assert "a database is lifts.h5 together with lifts.h5.segments/" in message
    assert main(["info", str(alone)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "lifts.h5.segments/, which is missing" in err
    # one segment file missing
    first = LiftDB(copy).segments[0][0]
    (segment_directory(copy) / first).unlink()
    with pytest.raises(JaxliftError, match=f"segment file .*{first} is missing") as err:
        LiftDB(copy)
    assert "\n" not in str(err.value)


def test_info_names_the_files(tmp_path, capsys):
    path = tmp_path / "lifts.h5"
    synthetic_database(path, 16)
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "files:" not in out  # one file
    append_rows(path, rows_of(8, 16))
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["segment_files"] == 2 and info["segment_directory"] == str(segment_directory(path))
    sizes = sum(p.stat().st_size for p in segment_directory(path).iterdir()) + path.stat().st_size
    assert info["size_bytes"] == sizes
    assert main(["info", str(path)]) == 0
    assert "files: lifts.h5 and its 2 segment files in" in capsys.readouterr().out


def test_a_schema_4_file_reads_and_its_first_append_makes_it_the_first_segment(tmp_path):
    tasks = [paper_task().replace(box_mass=5.0 + i) for i in range(12)]
    path = tmp_path / "old.h5"
    write_lifts(path, [fake_result(t, seed=i) for i, t in enumerate(tasks[:10])], grid_index=range(10))
    with h5py.File(path, "a") as f:  # schema 4 wrote the same datasets in one file
        f.attrs["schema_version"] = 4
    inode = path.stat().st_ino
    old = LiftDB(path)
    assert old.schema_version == 4 and len(old) == 10 and old.segments is None
    assert np.array_equal(old.lift(3).x, fake_result(tasks[3], seed=3).x)
    assert append_lifts(path, [fake_result(t, seed=10 + i) for i, t in enumerate(tasks[10:])], [10, 11]) == 12
    db = LiftDB(path)
    assert db.schema_version == 5 and [count for _, count in db.segments] == [10, 2]
    assert (segment_directory(path) / db.segments[0][0]).stat().st_ino == inode  # kept, not copied
    assert np.array_equal(db.lift(3).x, old.lift(3).x) and db.task(11) == tasks[11]
    assert check_consistent(path) == 12


def test_a_big_write_is_segments_and_bad_rows_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(database, "SEGMENT_ROWS", 64)
    path = tmp_path / "lifts.h5"
    synthetic_database(path, 8)
    assert not segment_directory(path).exists()
    database.write_rows(path, *synthetic_rows(150, np.random.default_rng(0)))
    assert [count for _, count in LiftDB(path).segments] == [64, 64, 22] and check_consistent(path) == 150
    database.write_rows(path, *synthetic_rows(8, np.random.default_rng(0)))  # replaces it whole
    assert not segment_directory(path).exists() and check_consistent(path) == 8
    bad = rows_of(8, 8)
    bad["x"] = bad["x"][:, :3]
    with pytest.raises(JaxliftError, match=r"x has rows of shape \(\d+,\), not \(3,\)"):
        append_rows(path, bad)
    with pytest.raises(JaxliftError, match=r"grid points \[7\] are already stored"):
        append_rows(path, rows_of(1, 7))
    assert check_consistent(path) == 8


APPENDER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    import h5py
    import numpy as np
    from fake_lifts import random_task_columns
    from jaxlift import database
    database.SEGMENT_ROWS = {segment_rows}
    with h5py.File({path!r}) as f:
        n = int(f.attrs["n_lifts"])
    rows = dict(np.load({template!r}))
    rng = np.random.default_rng(n)
    print("ready", flush=True)
    while True:
        rows["grid_index"] = np.arange(n, n + 8)
        rows |= random_task_columns(rng, 8)
        n = database.append_rows({path!r}, rows)
    """
)


def kill_appends(path: Path, rng, kills: int, segment_rows: int, longest_s: float) -> None:
    """SIGKILL a process appending 8 rows at a time to ``path``, ``kills`` times at random
    moments; after each kill the database opens and is consistent, the killed writer's leftovers
    (:func:`temporary_files`, what a build deletes under its lock) go without taking any of its
    rows, and the next writer appends."""
    grew = 0
    for attempt in range(kills):
        n_before = check_consistent(path)
        template = path.with_name("rows.npz")
        np.savez(template, **rows_of(8, 0))
        arguments = {"tests": TESTS, "path": str(path), "template": str(template)}
        script = APPENDER.format(segment_rows=segment_rows, **arguments)
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.1, longest_s))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        n = check_consistent(path)
        assert n >= n_before and n % 8 == n_before % 8  # whole appends only
        grew += n > n_before
        for stale in temporary_files(path):
            stale.unlink()
        assert check_consistent(path) == n, attempt
    assert grew  # the writers did append before they were killed
    assert append_rows(path, rows_of(8, n)) == n + 8 and check_consistent(path) == n + 8


def test_a_writer_killed_during_appends_leaves_a_consistent_database(tmp_path):
    """Segments of 64 rows, a database of 500 rows, three kills."""
    path = tmp_path / "lifts.h5"
    synthetic_database(path, 500)
    kill_appends(path, np.random.default_rng(0), kills=3, segment_rows=64, longest_s=1.5)


@pytest.mark.slow
def test_a_writer_killed_during_appends_to_a_million_rows_leaves_a_consistent_database(tmp_path):
    """The same at 2^20 rows (16 full segments of the real SEGMENT_ROWS, 65536, then appends),
    five kills."""
    path = tmp_path / "lifts.h5"
    synthetic_database(path, 16 * database.SEGMENT_ROWS)
    kill_appends(path, np.random.default_rng(1), kills=5, segment_rows=database.SEGMENT_ROWS, longest_s=4.0)
    assert len(LiftDB(path)) > 10**6


def test_appends_to_a_file_larger_than_a_segment_keep_every_row(tmp_path, monkeypatch):
    """A database stored in one file of more rows than a segment holds (schema 4 of any size, or
    one written before SEGMENT_ROWS fell) becomes its first segment; once two segments are full
    the main file maps them through an index, which must hold all their rows (it held 2 × 64 of
    the 500 + 64 and the database read as 128 rows)."""
    path = tmp_path / "lifts.h5"
    synthetic_database(path, 500)
    monkeypatch.setattr(database, "SEGMENT_ROWS", 64)
    for k in range(9):
        append_rows(path, rows_of(8, 500 + 8 * k))
    db = LiftDB(path)
    assert db.attrs["index"] != json.dumps([None, 0])  # the full segments are mapped by an index
    assert check_consistent(path) == 572
