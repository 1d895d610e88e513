"""The tiny grid that the build tests share, the `jaxlift` command as a subprocess, and the
killed-then-resumed in-process build of that grid (the `built` fixture of conftest.py), which the
cluster tests compare their databases with."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py

from jaxlift.database import LiftDB

TINY = """
[axes]
box_mass = [6.0, 12.0]
box_goal_z = [0.6, 0.7]
"""
CACHE = Path(os.environ.get("JAXLIFT_TEST_CACHE", Path(__file__).resolve().parents[1] / ".jax_cache"))


def jaxlift(*args, env=None, **kwargs):
    """The `jaxlift` command as a subprocess, with the CLI's own pools of one thread (the tests'
    are two: conftest), as a user runs it and as a Dask worker does: the pools' sizes move the
    last bits of the iterates, and with them a lift's iteration count in the default configuration."""
    env = os.environ | {"JAXLIFT_CACHE_DIR": str(CACHE), "JAXLIFT_CPU_THREADS": "1"} | (env or {})
    return subprocess.Popen([sys.executable, "-m", "jaxlift.cli", *args], env=env, text=True, **kwargs)


def run(*args, env=None):
    proc = jaxlift(*args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out, err = proc.communicate(timeout=900)
    return proc.returncode, out, err


def stored_rows(path):
    try:
        with h5py.File(path, "r") as f:
            return int(f.attrs["n_lifts"])
    except (OSError, KeyError):
        return 0


def killed_and_resumed_build(root: Path):
    """Start a build of TINY's 4 lifts in batches of 2 — a continuation build: the first lift
    from the initial guess (one seed: at most 2 on a stride of the 2 × 2 grid leaves 1), then the
    other 3 from it — SIGKILL it once the seed is stored, then run the same command again: (grid
    file, database, the database before the resume, (exit code, stdout, stderr) of the
    resume)."""
    grid, out = root / "tiny.toml", root / "db" / "lifts.h5"
    grid.write_text(TINY)
    command = ("build-db", "--grid", str(grid), "--out", str(out), "--batch", "2", "--quiet")
    proc = jaxlift(*command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 900
    while stored_rows(out) < 1 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert stored_rows(out) == 1, "the build should have been killed after its first wave"
    before = LiftDB(out)
    code, stdout, stderr = run(*command)
    return grid, out, before, (code, stdout, stderr)
