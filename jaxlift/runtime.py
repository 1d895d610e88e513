"""The JAX / XLA runtime jaxlift runs on: float64, XLA's CPU flags, the CPU backend's thread
pools and CPU device count, and the persistent compilation cache.

:func:`ensure` sets the process up, once: the library's entry points call it on first need
(:func:`jaxlift.lift.solve_tasks` and :func:`~jaxlift.lift.compile_tasks`, the database build,
the sensitivities), and so do the CLI, the Dask workers and the tests, so that a solve from a
notebook runs as fast, and to the same bits, as ``jaxlift solve``.  What it does:

* the persistent compilation cache (:func:`enable_compilation_cache`), always — unless the
  process already names a cache directory of its own (``jax_compilation_cache_dir``);
* where JAX's backend has not started yet: the CPU device count (``devices``; default
  :func:`default_devices`, one per core this process may use, so that a batch uses every core
  unless told otherwise), XLA's CPU flags
  (:func:`xla_cpu_flags`) and thread pools of one thread (:func:`start_cpu_backend`;
  ``$JAXLIFT_CPU_THREADS`` for more), each of which only acts before the backend starts.
  :func:`jaxlift.sensitivity.optimal_x` with IPOPT needs pools of 2 or more threads: as the
  first need it asks for 2; after a solve started pools of one, it refuses in one line;
* where it has (the user ran JAX before jaxlift's first solve): it leaves the backend as it is
  and says so once (a :class:`RuntimeSetupWarning`): solves work, but slower than the CLI's and
  not to its last bits.  To have the set-up there, call :func:`ensure` before touching JAX.

Float64: ``jax_enable_x64`` is process-global and must be on before jaxlift creates its first
array (the dynamics are checked to 1e-9; a float32 array made earlier would stay float32), so
``import jaxlift`` turns it on (:func:`use_float64`, the one place that does) rather than the
first solve; :func:`ensure` turns it on again, for a process that switched it off meanwhile.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

from jaxlift.errors import JaxliftError

CACHE_DIR = Path(os.environ.get("JAXLIFT_CACHE_DIR", Path.home() / ".cache" / "jaxlift" / "jax"))
"""Persistent XLA compilation cache of :func:`ensure` (override with ``JAXLIFT_CACHE_DIR``)."""


def use_float64() -> None:
    """Turn on float64 in JAX (``jax_enable_x64``, process-global); ``import jaxlift`` calls it."""
    import jax

    jax.config.update("jax_enable_x64", True)


def enable_compilation_cache(directory: Path = CACHE_DIR, min_compile_time_s: float = 0.5) -> None:
    """Turn on JAX's persistent compilation cache in ``directory``, for programs that take at
    least ``min_compile_time_s`` to compile (default 0.5 s; the tests keep 0.2 s ones too).

    XLA's extra (GPU) caches stay off: JAX would put their paths, inside ``directory``, into the
    compile options that the cache key hashes, so that two processes naming the cache by different
    paths (Dask workers on other machines, a copied cache) would never share an entry.
    """
    import jax

    directory.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_time_s)
    jax.config.update("jax_persistent_cache_enable_xla_caches", "none")


XLA_CPU_FLAGS = {
    "xla_cpu_multi_thread_eigen": "false",
    "xla_cpu_experimental_ynn_fusion_type": "",
    "xla_backend_extra_options": "xla_cpu_small_while_loop_byte_threshold=1000000000",
}
"""What :func:`xla_cpu_flags` adds to ``XLA_FLAGS``, flag name → value."""


def xla_cpu_flags() -> bool:
    """Add :data:`XLA_CPU_FLAGS` to ``XLA_FLAGS``, each one that ``XLA_FLAGS`` does not already
    name, before JAX starts its CPU backend (it reads them then: this acts only before that);
    returns whether it added any.  The lifting NLP's kernels are small (matrices ~800 × 200 at
    most, 4 × 4 and 6 × 6 in the dynamics' link scans), so what costs is their number, not their
    arithmetic (~7000 thunks per solver iteration on the default configuration):

    * ``xla_cpu_multi_thread_eigen=false``: each matrix product on one thread; spread over
      XLA's pool they cost more than they gain (the paper's task and 7 variants 1.2× faster on
      one device: synchronising threads costs more than a product this small).
    * ``xla_cpu_experimental_ynn_fusion_type=`` (none) and ``xla_backend_extra_options=
      xla_cpu_small_while_loop_byte_threshold=1000000000``: small matrix products stay XLA's
      own instead of library (YNNPACK) calls, and every loop made of such operations (the link
      scans, whatever their bytes) is compiled into one kernel instead of a thunk per operation
      per step (jaxlib 0.10's default threshold is 1 kB): ~1600 thunks per iteration, the solve
      1.14-1.4× faster (noisy VM), the same lifts to the last digits that matter: what costs is
      the thunks' dispatch, not their arithmetic.  Neither flag alone changes the count much."""
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    missing = [f"--{name}={value}" for name, value in XLA_CPU_FLAGS.items() if name not in flags]
    if missing:
        os.environ["XLA_FLAGS"] = " ".join([flags, *missing]).strip()
    return bool(missing)


def run_all_threads_on(cores) -> None:
    """Restrict every thread of this process (and so the threads they start later) to ``cores``."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
        except OSError:  # a thread that ended meanwhile
            pass


CPU_THREADS_VARIABLE = "JAXLIFT_CPU_THREADS"
DEVICES_VARIABLE = "JAXLIFT_DEVICES"
_pool_threads: int | None = None


def default_devices() -> int:
    """The CPU devices :func:`ensure` starts JAX with when not told: ``$JAXLIFT_DEVICES``, else
    one per core this process may use (``os.sched_getaffinity``; ``os.cpu_count()`` where that is
    missing).  A batch's lifts are shared among the devices, one lift per device at a time, so
    this uses every core; each lift is solved alone on whichever device, to the same bits.  A
    Dask worker pinned to one core (``build-db --workers N``) counts that one core."""
    asked = _positive_variable(DEVICES_VARIABLE)
    if asked is not None:
        return asked
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def pool_threads() -> int | None:
    """The size of XLA's CPU thread pool when :func:`start_cpu_backend` started the backend in
    this process: its ``threads`` or the device count, the larger (None: it did not start it)."""
    return _pool_threads


def _positive_variable(name: str) -> int | None:
    """The positive integer the environment variable ``name`` holds (None: unset); a one-line
    :class:`JaxliftError` for anything else."""
    text = os.environ.get(name)
    if text is None:
        return None
    if not text.strip().isdigit() or int(text) < 1:
        raise JaxliftError(f"{name} must be a positive integer, got {text!r}")
    return int(text)


def configured_threads() -> int:
    """The thread pools' size that ``$JAXLIFT_CPU_THREADS`` asks for (default 1)."""
    return _positive_variable(CPU_THREADS_VARIABLE) or 1


def start_cpu_backend(threads: int | None = None) -> bool:
    """Start JAX's CPU backend with thread pools of ``threads`` threads (at most the cores this
    process may use; default ``$JAXLIFT_CPU_THREADS``, else 1), then let every thread run on all
    of those cores again.

    XLA's intra-op thread pool and OpenBLAS (jaxlib's LAPACK, loaded from SciPy at the first
    factorisation) size themselves by the cores the starting thread may run on, and nothing else
    sets them.  So every thread of this process is restricted to ``threads`` of its cores while
    the backend starts and LAPACK loads, and given its cores back afterwards; the pools keep
    their size.  Why: the lifting NLP's kernels are too small to split — the default
    configuration's paper task and 7 variants solve 1.2-1.8× faster with pools of one thread than
    with a thread per core on this 2-core VM;
    more processes are the way to use more cores (``build-db --workers``) — and the pools' sizes
    move the last bits of LAPACK's and XLA's results, and with them the iterates: with pools of
    one thread a lift solves to the same bits whether the process may use one core or two
    (measured).  XLA gives its pool at least one thread per CPU device (``--devices N``).

    Acts only where ``os.sched_setaffinity`` exists (Linux), before the backend has started, and
    before this process has loaded SciPy's LAPACK (else OpenBLAS's pool is already sized);
    returns whether it did.  One catch: a JAX computation inside a host callback of an XLA program
    (:func:`jaxlift.sensitivity.optimal_x` with IPOPT) deadlocks with a pool of one thread."""
    global _pool_threads
    from jax._src import xla_bridge

    if threads is None:
        threads = configured_threads()
    if threads < 1:
        raise JaxliftError(f"threads must be a positive integer, got {threads}")
    if (
        not hasattr(os, "sched_setaffinity")
        or xla_bridge.backends_are_initialized()
        or "scipy.linalg" in sys.modules
    ):
        return False
    cores = os.sched_getaffinity(0)
    few = set(sorted(cores)[:threads])
    run_all_threads_on(few)
    try:
        import jax
        import scipy.linalg.cython_lapack  # noqa: F401  (what jaxlib's LAPACK kernels call)

        jax.devices()
    finally:
        run_all_threads_on(cores)
    _pool_threads = max(len(few), len(jax.devices()))  # XLA's pool: a thread per device at least
    return True


class RuntimeSetupWarning(UserWarning):
    """:func:`ensure` found JAX's backend started already and left it as it was."""


_ensured = False


def ensure(
    *,
    devices: int | None = None,
    threads: int | None = None,
    min_threads: int = 1,
    cache_dir: Path | None = None,
    min_compile_time_s: float = 0.5,
) -> bool:
    """Set this process up for jaxlift (module docstring), the first time it is called; later
    calls only check ``devices``.  Returns whether this call started JAX's backend with
    jaxlift's flags and pools.

    devices: CPU devices to start the backend with (``jax_num_cpu_devices``; default
    :func:`default_devices`);
    a backend already started with another count is a :class:`JaxliftError`.  threads: the
    pools' threads (default ``$JAXLIFT_CPU_THREADS``, else 1), at least ``min_threads``.
    cache_dir: the compilation cache (default: the process's own if it names one, else
    :data:`CACHE_DIR`), keeping programs that take ``min_compile_time_s`` (s) to compile."""
    global _ensured
    import jax
    from jax._src import xla_bridge

    if devices is not None and (isinstance(devices, bool) or devices < 1):
        raise JaxliftError(f"devices must be a positive integer, got {devices}")
    started = xla_bridge.backends_are_initialized()
    if started and devices is not None and devices != jax.local_device_count():
        raise JaxliftError(
            f"JAX's backend has started with {jax.local_device_count()} device(s) already: "
            f"{devices} must be asked for before anything runs on JAX"
        )
    if _ensured:
        return False
    threads = max(configured_threads() if threads is None else threads, min_threads)
    use_float64()
    if cache_dir is not None or jax.config.jax_compilation_cache_dir is None:
        enable_compilation_cache(CACHE_DIR if cache_dir is None else Path(cache_dir), min_compile_time_s)
    _ensured = True
    if started and _pool_threads is not None:
        return False  # started by start_cpu_backend, as the experiments do: set up already
    if not started:
        jax.config.update("jax_num_cpu_devices", default_devices() if devices is None else devices)
        xla_cpu_flags()
        if start_cpu_backend(threads):
            return True
        if not hasattr(os, "sched_setaffinity"):
            return False  # the pools cannot be sized here (not Linux); XLA's flags are set
    first = "JAX's backend" if started else "SciPy's LAPACK"
    warnings.warn(
        f"{first} started before jaxlift set the process up: "
        + ("XLA's CPU flags and " if started else "")
        + "the thread pools are the defaults here (solves run slower than the CLI's and differ in their "
        "last bits); call jaxlift.runtime.ensure() before anything else runs on JAX or SciPy to have them",
        RuntimeSetupWarning,
        stacklevel=3,
    )
    return False
