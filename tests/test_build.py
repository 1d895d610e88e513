"""`jaxlift build-db` end to end on a tiny grid: a build killed by SIGKILL part-way resumes to the
full set with no duplicate and no recomputation; the database answers queries; `info`; grids and
databases that do not fit are refused."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from jaxlift.database import LiftDB, temporary_files
from jaxlift.grid import load_grid

TINY = """
[problem]
n_ctrl = 6
n_time = 5

[axes]
box_mass = [6.0, 12.0]
box_goal_z = [0.6, 0.7]
"""
CACHE = Path(os.environ.get("JAXLIFT_TEST_CACHE", Path(__file__).resolve().parents[1] / ".jax_cache"))


def jaxlift(*args, **kwargs):
    env = os.environ | {"JAXLIFT_CACHE_DIR": str(CACHE)}
    return subprocess.Popen([sys.executable, "-m", "jaxlift.cli", *args], env=env, text=True, **kwargs)


def run(*args):
    proc = jaxlift(*args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out, err = proc.communicate(timeout=900)
    return proc.returncode, out, err


def stored_rows(path):
    try:
        with h5py.File(path, "r") as f:
            return int(f.attrs["n_lifts"])
    except (OSError, KeyError):
        return 0


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Start a build of 4 lifts in batches of 2, SIGKILL it once the first batch is stored, then
    run the same command again."""
    root = tmp_path_factory.mktemp("build")
    grid, out = root / "tiny.toml", root / "db" / "lifts.h5"
    grid.write_text(TINY)
    command = ("build-db", "--grid", str(grid), "--out", str(out), "--batch", "2", "--quiet")
    proc = jaxlift(*command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 900
    while stored_rows(out) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert stored_rows(out) == 2, "the build should have been killed after its first batch"
    before = LiftDB(out)
    code, stdout, stderr = run(*command)
    return grid, out, before, (code, stdout, stderr)


def test_killed_build_resumes_to_the_full_set(built):
    grid, out, before, (code, stdout, stderr) = built
    assert code == 0, stderr
    assert "2 were stored already, 2 solved" in stdout
    db = LiftDB(out)
    assert len(db) == 4 and sorted(db.grid_index.tolist()) == [0, 1, 2, 3]
    assert db.converged.all()
    tasks = load_grid(grid).tasks()
    for row, i in enumerate(db.grid_index):
        assert db.task(row) == tasks[i]
    # the lifts stored before the kill were kept, not solved again
    for name in ("solve_time_s", "objective", "iterations"):
        assert np.array_equal(db.statistics[name][:2], before.statistics[name])
    assert temporary_files(out) == [] and not out.with_name(out.name + ".lock").exists()
    # every stored lift is a real solution
    for row in range(len(db)):
        lift = db.lift(row)
        assert lift.max_violation <= 1e-6 and np.abs(lift.box_residual).max() <= 1e-6
    # run once more: nothing to do
    code, stdout, _ = run("build-db", "--grid", str(grid), "--out", str(out), "--quiet")
    assert code == 0 and "4 were stored already, 0 solved" in stdout and len(LiftDB(out)) == 4


def test_query_and_info(built):
    grid, out, _, _ = built
    db = LiftDB(out)
    task = db.task(3)
    code, stdout, stderr = run(
        "query",
        str(out),
        "--mass",
        str(task.box_mass),
        "--goal",
        ",".join(map(str, task.box_goal)),
        "-k",
        "2",
        "--json",
    )
    assert code == 0, stderr
    answer = json.loads(stdout)
    assert answer["nearest"][0]["lift"] == 3 and answer["nearest"][0]["distance"] == pytest.approx(0.0)
    assert answer["nearest"][1]["distance"] > 0 and answer["nearest"][0]["status"] == "converged"
    code, stdout, _ = run("info", str(out), "--json")
    info = json.loads(stdout)
    assert code == 0 and info["n_lifts"] == 4 and info["grid_size"] == 4 and info["converged_fraction"] == 1.0
    assert info["problem_config"]["n_time"] == 5 and info["grid"]["axes"]["box_mass"] == [6.0, 12.0]
    code, stdout, _ = run("info", str(out))
    assert code == 0 and "4 lifts" in stdout and "converged: 4/4" in stdout


def test_a_different_grid_is_refused_and_the_file_kept(built, tmp_path):
    _, out, _, _ = built
    other = tmp_path / "other.toml"
    other.write_text(TINY.replace("[6.0, 12.0]", "[6.0, 13.0]"))
    content = out.read_bytes()
    code, _, stderr = run("build-db", "--grid", str(other), "--out", str(out), "--quiet")
    assert code == 2 and stderr.count("\n") == 1 and "from a different grid" in stderr
    assert out.read_bytes() == content
    bad = tmp_path / "bad.toml"
    bad.write_text("[axes]\nbox_mass = [5.0, -2.0]\n")
    code, _, stderr = run("build-db", "--grid", str(bad), "--out", str(tmp_path / "new.h5"))
    assert code == 2 and "box_mass must be positive" in stderr and not (tmp_path / "new.h5").exists()
