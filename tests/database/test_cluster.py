"""`build-db` on a Dask cluster (jaxlift.cluster): on a local cluster of 2 worker processes on
loopback the database equals, lift for lift, the in-process build of the same tiny grid (the
session fixture `built`); a worker killed mid-chunk costs no lift and makes no duplicate; the
driver's shared loop (jaxlift.build.run_build) drops chunks solved twice and reports lost ones;
bad cluster input is a one-line error; the in-process path never imports Dask."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from distributed import Client
from fake_lifts import fake_result
from tiny_build import CACHE, TINY, run

from jaxlift.build import ChunkTiming, SolvedChunk, run_build
from jaxlift.cluster import WorkerSetup, build_database_on_cluster, local_cluster
from jaxlift.database import LiftDB, temporary_files
from jaxlift.errors import JaxliftError
from jaxlift.grid import grid_from_dict, load_grid

pytestmark = pytest.mark.slow  # solves lifts or compiles the solver: not in the quick run


@pytest.fixture(scope="module")
def client():
    """`build-db --workers 2`'s cluster: 2 worker processes, one thread each, on loopback; shared by
    the tests of this module (the first build warms both workers: trace, and the compile from the
    persistent cache)."""
    with local_cluster(2) as cluster, Client(cluster) as client:
        yield client


def assert_same_lifts(db: LiftDB, reference: LiftDB) -> None:
    """Every grid point once in each, with the same status, iterations, variables and torques."""
    rows, ref_rows = np.argsort(db.grid_index), np.argsort(reference.grid_index)
    assert db.grid_index[rows].tolist() == reference.grid_index[ref_rows].tolist() == [0, 1, 2, 3]
    assert db.status[rows].tolist() == reference.status[ref_rows].tolist()
    assert np.array_equal(db.statistics["iterations"][rows], reference.statistics["iterations"][ref_rows])
    for key in ("grid_fingerprint", "solver", "solver_settings", "problem_config"):
        assert db.attrs[key] == reference.attrs[key]
    for row, ref_row in zip(rows, ref_rows, strict=True):
        lift, expected = db.lift(row), reference.lift(ref_row)
        assert lift.task == expected.task
        np.testing.assert_allclose(lift.x, expected.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(lift.human_tau, expected.human_tau, rtol=1e-8, atol=1e-8)
        assert lift.objective == pytest.approx(expected.objective, rel=1e-10)


def test_cluster_build_equals_the_in_process_build(built, client, tmp_path):
    grid_file, reference, _, _ = built
    out = tmp_path / "db" / "lifts.h5"
    report = build_database_on_cluster(
        load_grid(grid_file), out, client=client, batch=2, progress=False, cache_dir=CACHE, pin=False
    )  # unpinned; its workers have pools of one thread, as the reference build (tiny_build)
    assert (report.n_grid, report.n_stored_before, report.n_solved, report.n_lifts) == (4, 0, 4, 4)
    assert report.n_duplicates_dropped == 0 and report.n_converged == 4
    # a continuation build: the seed's chunk, then the other three lifts in two chunks, solved by
    # the two worker processes, not here — from the seed, as in process
    assert len(report.chunks) == 3 and report.n_warm == 3
    assert {c.worker for c in report.chunks} == set(client.scheduler_info()["workers"])
    assert all(0 < c.solve_s <= c.latency_s for c in report.chunks)
    assert_same_lifts(LiftDB(out), LiftDB(reference))
    assert temporary_files(out) == [] and not out.with_name(out.name + ".lock").exists()


def test_pinned_workers_run_every_thread_on_a_core_of_their_own():
    with local_cluster(2) as cluster, Client(cluster) as client:  # as build-db --workers 2
        client.register_plugin(WorkerSetup(str(CACHE), pin=True))
        check_pinned(client)


def check_pinned(client):
    cores = sorted(os.sched_getaffinity(0))
    seen = []
    for address, pid in client.run(os.getpid).items():
        tids = client.run(os.listdir, f"/proc/{pid}/task", workers=[address])[address]
        masks = {
            frozenset(client.run(os.sched_getaffinity, int(t), workers=[address])[address]) for t in tids
        }
        names = [
            client.run(Path(f"/proc/{pid}/task/{t}/comm").read_text, workers=[address])[address].strip()
            for t in tids
        ]
        assert len(masks) == 1, masks  # every thread of the worker on the same core(s)
        (mask,) = masks
        assert len(mask) == 1 and mask <= set(cores)
        assert names.count("tf_XLAEigen") == 1  # XLA's pool: one thread, the worker's one core
        seen.append(mask)
    assert len(set(seen)) == min(2, len(cores))  # the two workers on different cores


def test_a_worker_killed_mid_chunk_costs_no_lift(built, client, tmp_path):
    grid_file, reference, _, _ = built
    out = tmp_path / "lifts.h5"
    outcome = {}

    def build():
        try:
            outcome["report"] = build_database_on_cluster(
                load_grid(grid_file), out, client=client, batch=2, progress=False, cache_dir=CACHE
            )
        except BaseException as err:  # reported by the assertion below
            outcome["error"] = err

    thread = threading.Thread(target=build, daemon=True)
    thread.start()
    victim, deadline = None, time.monotonic() + 300
    while victim is None and thread.is_alive() and time.monotonic() < deadline:
        running = client.run(lambda dask_worker: sorted(str(ts.key) for ts in dask_worker.state.executing))
        victim = next(((address, keys[0]) for address, keys in sorted(running.items()) if keys), None)
        time.sleep(0.05)
    assert victim is not None, f"no chunk was seen running: {outcome}"
    address, key = victim
    pid = client.run(os.getpid, workers=[address])[address]
    os.kill(pid, signal.SIGKILL)
    thread.join(600)
    assert not thread.is_alive() and "error" not in outcome, outcome
    report = outcome["report"]
    # the killed worker's chunk was solved again, by another worker process
    again = [c for c in report.chunks if c.key == key]
    assert len(again) == 1 and again[0].worker != address
    assert report.n_solved == 4 and report.n_duplicates_dropped == 0
    db = LiftDB(out)
    assert len(db) == 4 and len(set(db.grid_index.tolist())) == 4
    assert_same_lifts(db, LiftDB(reference))


def fake_chunk(tasks, indices, seed):
    results = [fake_result(tasks[i], seed + int(i)) for i in indices]
    now = time.time()
    return SolvedChunk(
        indices, results, ChunkTiming(f"fake-{indices[0]}", tuple(indices), "fake", now, now, now)
    )


def test_the_driver_drops_a_chunk_solved_twice_and_reports_a_lost_one(tmp_path):
    """run_build, the loop of both the in-process and the cluster builds, with made-up lifts."""
    grid = grid_from_dict(tomllib.loads(TINY))

    def twice(tasks, chunks):  # the first chunk comes back a second time, with other numbers
        for number, indices in enumerate([*chunks, chunks[0]]):
            yield fake_chunk(tasks, indices, seed=100 * number + 1)

    out = tmp_path / "twice.h5"
    report = run_build(grid, out, twice, batch=2, progress=False)
    assert report.n_solved == 4 and report.n_duplicates_dropped == 2 and len(report.chunks) == 3
    db = LiftDB(out)
    assert sorted(db.grid_index.tolist()) == [0, 1, 2, 3]
    first = fake_result(grid.tasks()[0], 1)  # the first copy of lift 0 is the one kept
    assert np.array_equal(db.lift(int(np.flatnonzero(db.grid_index == 0)[0])).x, first.x)

    def lossy(tasks, chunks):  # the second chunk never comes back
        yield fake_chunk(tasks, chunks[0], seed=1)

    out = tmp_path / "lossy.h5"
    with pytest.raises(JaxliftError, match=r"2 lifts never came back \(\[2, 3\]\)"):
        run_build(grid, out, lossy, batch=2, progress=False)
    assert sorted(LiftDB(out).grid_index.tolist()) == [0, 1]
    assert not out.with_name(out.name + ".lock").exists()


def test_bad_cluster_input_is_one_line_and_writes_nothing(tmp_path):
    grid = tmp_path / "tiny.toml"
    grid.write_text(TINY)
    with socket.socket() as s:  # a loopback port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "db" / "lifts.h5"
    build = ("build-db", "--grid", str(grid), "--out", str(out), "--quiet")
    code, _, stderr = run(*build, "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "2")
    assert code == 2 and stderr.count("\n") == 1, stderr
    assert f"cannot reach the Dask scheduler 'tcp://127.0.0.1:{port}'" in stderr
    assert not out.parent.exists()
    code, _, stderr = run(*build, "--workers", "0")
    assert code == 2 and stderr.count("\n") == 1 and "--workers must be a positive integer, got 0" in stderr
    assert not out.parent.exists()
    # without distributed installed: one line, nothing written; the in-process path never imports it
    script = (
        "import sys; sys.modules['distributed'] = None; from jaxlift.cli import main; "
        "sys.exit(main(sys.argv[1:]))"
    )
    env = os.environ | {"JAXLIFT_CACHE_DIR": str(CACHE)}
    proc = subprocess.run(
        [sys.executable, "-c", script, *build, "--workers", "2"], env=env, capture_output=True, text=True
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "pip install 'jaxlift[dask]'" in proc.stderr and not out.parent.exists()
    script = (
        "import sys, jaxlift.build, jaxlift.cli; jaxlift.cli.build_parser(); "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'dask', 'distributed'}))"
    )
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stderr
