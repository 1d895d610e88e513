import os
from pathlib import Path

import numpy as np
import pytest

import jaxlift  # noqa: F401  (turns on float64)
from jaxlift import models
from jaxlift.runtime import ensure

CACHE = Path(os.environ.get("JAXLIFT_TEST_CACHE", Path(__file__).resolve().parents[1] / ".jax_cache"))
# pools of 2 threads, here and in the processes the tests start (they inherit the variable, and
# XLA_FLAGS): the CLI's are one thread, but jaxlift.sensitivity.optimal_x with IPOPT needs two
# (jaxlift.runtime.start_cpu_backend); the compile cache as the CLI's, with smaller programs kept too
os.environ["JAXLIFT_CPU_THREADS"] = "2"
# one CPU device (jaxlift's default is one per core): a program compiles once per device, and the
# tests that share a batch among devices ask for them
os.environ["JAXLIFT_DEVICES"] = "1"
assert ensure(cache_dir=CACHE, min_compile_time_s=0.2), "JAX or SciPy's LAPACK started before conftest"


# The costliest files first, in an order that gives `make test`'s two workers (--dist loadfile
# --no-loadscope-reorder: the first four files go to the workers in turn, then each takes the
# next as it starts its last) about equal shares.  In the quick run (`-m "not slow"`)
# test_continuation.py compiles the small configuration's solver (~150 s from a clean clone) on
# one worker while the other runs the dynamics and kinematics checks; test_config_file.py, which
# solves in the same configuration, comes last, when that program is in the shared compile cache
# (from a clean clone both compiled it at once: ~280 s each).  In `make test-all` one worker takes
# test_sensitivity.py and the other test_build.py and test_cluster.py (they share the `built`
# fixture, a session fixture: built once only on one worker).  Other files keep the order they
# were collected in, between these.
COSTLIEST_FIRST = [
    "test_continuation.py", "test_dynamics.py", "test_sensitivity.py", "test_build.py",
    "test_kinematics.py", "test_problem.py", "test_cluster.py", "test_solve.py",
]
LAST = ["test_config_file.py"]


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(COSTLIEST_FIRST)}
    rank |= {name: 1000 + k for k, name in enumerate(LAST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(COSTLIEST_FIRST)))


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """The tiny grid's database, built by `jaxlift build-db` killed after its first batch and run
    again (tiny_build.killed_and_resumed_build); shared by test_build.py and test_cluster.py."""
    from tiny_build import killed_and_resumed_build

    return killed_and_resumed_build(tmp_path_factory.mktemp("build"))


@pytest.fixture(scope="session")
def chains():
    """The three default chains, keyed by name."""
    return {"human_arm": models.human_arm(), "sawyer": models.sawyer(), "box": models.box()}


def random_state(chain, rng):
    """q uniformly within the limits (±1 where a limit is infinite), q̇, q̈ ~ N(0, 1)."""
    lo = np.where(np.isfinite(chain.q_lower), chain.q_lower, -1.0)
    hi = np.where(np.isfinite(chain.q_upper), chain.q_upper, 1.0)
    return rng.uniform(lo, hi), rng.normal(size=chain.n), rng.normal(size=chain.n)


def random_wrench(rng):
    """A force ~50 N, a couple ~5 N·m and a point within ~0.1 m of the last frame."""
    return 50 * rng.normal(size=3), 5 * rng.normal(size=3), 0.1 * rng.normal(size=3)
