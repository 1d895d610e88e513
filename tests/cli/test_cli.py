"""The command line: --help, --version, the models command and its errors."""

import argparse
import json
import os
import re
import subprocess
import sys

import pytest

import jaxlift
from jaxlift.cli import main
from jaxlift.errors import JaxliftError
from jaxlift.lift import solve_tasks
from jaxlift.runtime import XLA_CPU_FLAGS, start_cpu_backend
from jaxlift.solvers import alm
from jaxlift.task import paper_task


def run(*args):
    return subprocess.run([sys.executable, "-m", "jaxlift.cli", *args], capture_output=True, text=True)


def test_version_and_help(capsys):
    for flag in ("--version", "--help"):
        with pytest.raises(SystemExit) as exit:
            main([flag])
        assert exit.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"jaxlift {jaxlift.__version__}\n") and "models" in out


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    out = run("models", "--out", str(tmp_path / "figs"), "--mass", "-5")
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "human mass" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "figs").exists()


def test_build_db_polish_passes_are_checked_before_anything_is_built(tmp_path, capsys):
    """``--polish-passes`` (which implies ``--polish``): not a positive count, or with IPOPT, is
    a one-line error, exit 2, before the build starts: no database written."""
    out_db = tmp_path / "lifts.h5"
    for args, says in (
        (["--polish-passes", "0"], "--polish-passes must be a positive integer, got 0"),
        (["--polish-passes", "2", "--solver", "ipopt"], "--polish re-solves with the batched solver's"),
    ):
        assert main(["build-db", "--out", str(out_db), *args]) == 2, args
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and says in err, err
    assert not out_db.exists()


def test_models_draws_every_model(tmp_path, capsys):
    assert main(["models", "--out", str(tmp_path)]) == 0
    for name in ("human_arm", "human_joint_directions", "sawyer", "box", "scene"):
        for suffix in (".png", ".pdf"):
            assert (tmp_path / f"{name}{suffix}").stat().st_size > 5000
    out = capsys.readouterr().out
    assert "right_j6" in out and "shoulder_flexion" in out


def test_solver_ipopt_without_cyipopt_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    """Every command that takes ``--solver ipopt`` says in one line that the extra is missing —
    before it solves or writes anything — when cyipopt cannot be imported."""
    monkeypatch.setitem(sys.modules, "cyipopt", None)  # `import cyipopt` raises ImportError
    out_db = tmp_path / "lifts.h5"
    for args in (
        ["paper", "--solver", "ipopt", "--out", str(tmp_path / "paper")],
        ["solve", "--paper", "--solver", "ipopt"],
        ["build-db", "--solver", "ipopt", "--out", str(out_db)],
    ):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and "needs cyipopt" in err, err
    assert not out_db.exists() and not (tmp_path / "paper").exists()


def test_the_multi_start_is_the_batched_solvers_default_and_single_start_one_flag_away():
    """``--single-start`` maps to :data:`SINGLE_START`, no flag to the configuration's default
    (None: :func:`default_multi_start` — :data:`ROBOT_MULTI_START` where the objective holds the
    robot's torques, else :data:`MULTI_START`; the batched solver; IPOPT runs once); from Python
    an unknown rule, a bad count of perturbations or postures, or a multi-start with IPOPT is a
    JaxliftError before anything is compiled or solved."""
    from jaxlift.cli.common import restarts
    from jaxlift.lift import MULTI_START, ROBOT_MULTI_START, SINGLE_START, MultiStart, default_multi_start
    from jaxlift.objectives import objective
    from jaxlift.problem import ProblemConfig

    def options(solver="alm", single_start=False):
        return restarts(argparse.Namespace(restarts=0, solver=solver, single_start=single_start))

    assert options() == {"restarts": 0, "multi_start": None} and MULTI_START != SINGLE_START
    assert default_multi_start(ProblemConfig()) == ROBOT_MULTI_START  # the default objective: human_robot
    assert default_multi_start(objective("strength").applied_to(ProblemConfig())) == MULTI_START
    assert default_multi_start(objective("paper").applied_to(ProblemConfig())) == MULTI_START
    assert ROBOT_MULTI_START.postures > 0 and MULTI_START.postures == 0
    assert options(single_start=True) == {"restarts": 0, "multi_start": SINGLE_START}
    assert options("ipopt") == {} and options("ipopt", True) == {}
    task = paper_task()
    for multi_start, solver, says in (
        (MultiStart(("newton",)), "alm", f"barrier rules must be among {alm.BARRIER_RULES}, got 'newton'"),
        (MultiStart((), -1), "alm", "perturbations must be a non-negative integer, got -1"),
        (MultiStart((), 1.5), "alm", "perturbations must be a non-negative integer, got 1.5"),
        (MultiStart(("loqo",), 0), "ipopt", "a multi-start is for the batched solver"),
        (MultiStart((), 1), "ipopt", "a multi-start is for the batched solver"),
        (MultiStart((), 0, -2), "alm", "postures must be a non-negative integer, got -2"),
        (MultiStart((), 0, 1), "ipopt", "a multi-start is for the batched solver"),
    ):
        with pytest.raises(JaxliftError, match=re.escape(says)):
            solve_tasks([task], solver=solver, multi_start=multi_start)


@pytest.mark.slow
def test_xla_cpu_flags_only_before_jax_starts_and_never_over_a_users_flag():
    script = (
        "import json, os, jax; from jaxlift.runtime import xla_cpu_flags as s; "
        "first = s(); flags = os.environ.get('XLA_FLAGS'); jax.devices(); "
        "print(json.dumps([first, flags, s(), os.environ.get('XLA_FLAGS')]))"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}

    def started_with(xla_flags=None):
        extra = {} if xla_flags is None else {"XLA_FLAGS": xla_flags}
        out = subprocess.run([sys.executable, "-c", script], env=env | extra, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-2000:]
        return json.loads(out.stdout)

    ours = [f"--{name}={value}" for name, value in XLA_CPU_FLAGS.items()]
    assert started_with() == [True, " ".join(ours), False, " ".join(ours)]
    # a user's value of one flag stays, the others are added; all named: nothing changes
    users = "--xla_cpu_multi_thread_eigen=true"
    expected = " ".join([users, *(f for f in ours if "eigen" not in f)])
    assert started_with(users) == [True, expected, False, expected]
    every = "--xla_cpu_multi_thread_eigen=true --xla_cpu_experimental_ynn_fusion_type= " + (
        "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=0"
    )
    assert started_with(every) == [False, every, False, every]


POOL_SCRIPT = """
import collections, os, sys
import jaxlift.cluster  # what a Dask worker has imported before its setup runs
from jaxlift.runtime import start_cpu_backend
cores = os.sched_getaffinity(0)
started = start_cpu_backend(int(sys.argv[1])) if sys.argv[1] != '-' else False
import jax.numpy as jnp, numpy as np
x = np.random.default_rng(0).normal(size=(300, 300))
jnp.linalg.cholesky(jnp.asarray(x @ x.T + 300 * np.eye(300))).block_until_ready()
tids = os.listdir('/proc/self/task')
names = collections.Counter(open(f'/proc/self/task/{t}/comm').read().strip() for t in tids)
same = all(os.sched_getaffinity(int(t)) == cores for t in tids)
print(started, names['tf_XLAEigen'], len(cores), same, start_cpu_backend(1))
"""


@pytest.mark.slow
def test_start_cpu_backend_sizes_the_pools_and_gives_the_cores_back(monkeypatch):
    def pool(threads):
        out = subprocess.run([sys.executable, "-c", POOL_SCRIPT, threads], capture_output=True, text=True)
        started, eigen, cores, same, again = out.stdout.split()
        return started, int(eigen), int(cores), same, again

    started, eigen, cores, same, again = pool("1")
    assert (started, eigen, same, again) == ("True", 1, "True", "False")  # again: the backend runs
    started, eigen, _, same, _ = pool("-")
    assert (started, eigen, same) == ("False", cores, "True")  # XLA's default: one per core
    if cores > 1:
        assert pool("2")[:2] == ("True", 2)
    # bad sizes are refused before anything else (so here too, where the backend runs already)
    with pytest.raises(JaxliftError, match="^threads must be a positive integer, got 0$"):
        start_cpu_backend(0)
    monkeypatch.setenv("JAXLIFT_CPU_THREADS", "0")
    with pytest.raises(JaxliftError, match="^JAXLIFT_CPU_THREADS must be a positive integer, got '0'$"):
        start_cpu_backend()


def test_the_library_never_imports_the_cli():
    """Every module of the library imports without the CLI (the runtime set-up lives in
    jaxlift.runtime): data flows one way, and there is no import cycle through jaxlift.cli."""
    import pkgutil

    import jaxlift

    every = [m.name for m in pkgutil.walk_packages(jaxlift.__path__, "jaxlift.")]
    modules = [m for m in every if m.split(".")[1] not in ("cli", "__main__")]
    assert "jaxlift.cli.solve" in every and "jaxlift.lift" in modules
    script = f"import sys\nfor m in {modules!r}: __import__(m)\nprint('jaxlift.cli' in sys.modules)"
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "False"


NOTEBOOK_SCRIPT = """
import collections, json, os, sys, warnings
import jax, numpy as np
import jaxlift  # as a notebook would
from jaxlift import ProblemConfig, paper_task, runtime
from jaxlift.sensitivity import evaluate_quantities
if sys.argv[1] == "user-first":
    jax.numpy.zeros(3).block_until_ready()  # the user's own JAX work starts the backend
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    x = np.zeros(int(sys.argv[2]))
    values, _ = evaluate_quantities(ProblemConfig(n_ctrl=6, n_time=5), paper_task(), x)
    again = runtime.ensure()
tids = os.listdir("/proc/self/task")
names = collections.Counter(open(f"/proc/self/task/{t}/comm").read().strip() for t in tids)
print(json.dumps({
    "cache": jax.config.jax_compilation_cache_dir, "xla_flags": os.environ.get("XLA_FLAGS"),
    "pool": runtime.pool_threads(), "eigen": names["tf_XLAEigen"], "cores": len(os.sched_getaffinity(0)),
    "devices": jax.local_device_count(), "x64": values.dtype == np.float64, "again": again,
    "notes": [str(w.message) for w in caught if issubclass(w.category, runtime.RuntimeSetupWarning)],
}))
"""


@pytest.mark.slow
def test_a_library_entry_point_sets_the_process_up_as_the_cli():
    """A notebook that imports jaxlift and calls a library entry point (here the sensitivities'
    evaluate_quantities: a small program) gets the CLI's set-up from it, once: the compile cache,
    XLA's CPU flags, pools of one thread.  Where the user ran JAX first it keeps the cache, leaves
    the backend as it is and says so once."""
    from conftest import CACHE

    from jaxlift.problem import LiftProblem, ProblemConfig

    n = LiftProblem(ProblemConfig(n_ctrl=6, n_time=5)).counts()["n_variables"]
    ours_only = ("XLA_FLAGS", "JAXLIFT_CPU_THREADS", "JAXLIFT_DEVICES")  # the tests' own settings
    env = {k: v for k, v in os.environ.items() if k not in ours_only}
    env["JAXLIFT_CACHE_DIR"] = str(CACHE)

    def notebook(mode):
        out = subprocess.run(
            [sys.executable, "-c", NOTEBOOK_SCRIPT, mode, str(n)], env=env, capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr[-2000:]
        return json.loads(out.stdout)

    ours = " ".join(f"--{name}={value}" for name, value in XLA_CPU_FLAGS.items())
    fresh = notebook("notebook")
    assert fresh["cache"] == str(CACHE) and fresh["xla_flags"] == ours
    # a device per core (every core by default), each XLA pool a thread per device at least
    assert fresh["devices"] == fresh["cores"] and fresh["pool"] == fresh["eigen"] == fresh["cores"]
    assert fresh["x64"] and fresh["again"] is False and fresh["notes"] == []
    late = notebook("user-first")
    assert late["cache"] == str(CACHE) and late["xla_flags"] is None
    assert late["pool"] is None and late["eigen"] == late["cores"]  # XLA's default: one per core
    assert late["x64"] and len(late["notes"]) == 1 and "JAX's backend started before" in late["notes"][0]


@pytest.mark.slow
def test_ensure_devices_and_a_users_own_cache(tmp_path):
    """ensure(devices=N) (the CLI's --devices) starts the backend with N CPU devices; a later
    call asking for another count is a one-line JaxliftError; a cache directory the user named
    stays."""
    script = (
        "import sys, jax, jaxlift; from jaxlift import runtime\n"
        "jax.config.update('jax_compilation_cache_dir', sys.argv[1])\n"
        "print(runtime.ensure(devices=2), jax.local_device_count(), jax.config.jax_compilation_cache_dir)\n"
        "try:\n    runtime.ensure(devices=3)\nexcept jaxlift.JaxliftError as err:\n    print(err)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    argv = [sys.executable, "-c", script, str(tmp_path)]
    out = subprocess.run(argv, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    first, error = out.stdout.splitlines()
    assert first == f"True 2 {tmp_path}"
    assert error == (
        "JAX's backend has started with 2 device(s) already: 3 must be asked for before anything runs on JAX"
    )


def test_every_core_is_a_device_unless_told(monkeypatch):
    """jaxlift's default CPU device count: one per core this process may use, or
    $JAXLIFT_DEVICES; a bad value is one line."""
    from jaxlift.runtime import default_devices

    monkeypatch.delenv("JAXLIFT_DEVICES")
    assert default_devices() == len(os.sched_getaffinity(0))
    monkeypatch.setenv("JAXLIFT_DEVICES", "3")
    assert default_devices() == 3
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("JAXLIFT_DEVICES", bad)
        with pytest.raises(JaxliftError, match=f"^JAXLIFT_DEVICES must be a positive integer, got '{bad}'$"):
            default_devices()
