"""Batches of instances over the JAX devices: the one place that compiles, schedules and interrupts
a batched solve of :mod:`jaxlift.solvers.alm`.

:func:`solve_batch` (and the ``run`` of :func:`compiled_batch_for`) compiles
:func:`jaxlift.solvers.alm.solve` for *one* instance, once per problem shape and device — not
per batch size — and hands a batch's instances to the devices as they free, one host thread per
device.  So a batch costs the sum of its instances' iterations over the device count (not the
batch size times the slowest one's), an instance's result does not depend on the batch, the
device or the device count (in one process: XLA sizes its CPU thread pool to at least the device
count, and the pool's size moves last bits; :func:`jaxlift.runtime.start_cpu_backend`), and no
LAPACK call sees more than one instance's matrices.  Why not ``vmap`` in lockstep sharded over
the devices: :mod:`jaxlift.solvers.alm`'s module docstring.  Ctrl-C stops the devices from
starting new instances (:func:`_run_instances`).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.solvers.alm import Duals, Settings, cold_duals, dual_sizes, solve
from jaxlift.solvers.nlp import NLP, Solution


def instance_of(args, i: int):
    """Instance ``i`` of batched ``args`` (a pytree of arrays with a leading batch axis), as
    NumPy arrays."""
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[i], args)


def _signature(args) -> tuple:
    """What the compiled program of one instance like ``args`` depends on: the pytree's structure
    and its leaves' shapes and dtypes."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    return tree, tuple((np.shape(a), np.result_type(a).str) for a in leaves)


_EXECUTABLES: dict = {}
"""Compiled single-instance programs, keyed by (nlp, settings, signature, device)."""


def _compile(nlp: NLP, settings: Settings, one_instance, devices) -> tuple[list, bool]:
    """Compile :func:`solve` of one instance like ``one_instance`` (``(x0, params, lo, hi,
    duals)``, unbatched) for each of ``devices`` not compiled for yet (into ``_EXECUTABLES``), the
    compiles at the same time (one thread each; XLA's compiler releases the GIL); returns the
    programs' keys, one per device, and whether any was compiled."""
    from concurrent.futures import ThreadPoolExecutor

    def program(x0, params, lo, hi, duals):
        return solve(nlp, x0, params, lo, hi, settings, duals)

    signature = _signature(one_instance)
    keys = [(nlp, settings, signature, d) for d in devices]
    missing = [(k, d) for k, d in zip(keys, devices, strict=True) if k not in _EXECUTABLES]
    if missing:
        jitted = jax.jit(program)
        lowered = [jitted.lower(*jax.device_put(one_instance, d)) for _, d in missing]
        with ThreadPoolExecutor(len(lowered)) as pool:
            compiled = list(pool.map(lambda low: low.compile(), lowered))
        _EXECUTABLES.update(zip((k for k, _ in missing), compiled, strict=True))
    return keys, bool(missing)


def _executables(nlp: NLP, settings: Settings, one_instance, devices) -> list:
    """The compiled programs of :func:`_compile` for each of ``devices`` (compiled now where
    missing)."""
    keys, _ = _compile(nlp, settings, one_instance, devices)
    return [_EXECUTABLES[k] for k in keys]


def _float_dtype(x0: np.ndarray):
    """The dtype of the solve: ``x0``'s if floating, else float64."""
    return x0.dtype if np.issubdtype(x0.dtype, np.floating) else np.float64


def _batch_args(x0, params, lo, hi, duals: Duals | None, sizes: tuple[int, int]):
    """``(x0, params, lo, hi, duals)`` as NumPy arrays with a leading batch axis; ``duals`` cold
    (:func:`cold_duals` of ``sizes`` = :func:`dual_sizes`) where not given."""
    x0 = np.asarray(x0)
    dtype = _float_dtype(x0)
    if duals is None:
        duals = cold_duals(*sizes, batch=(x0.shape[0],), dtype=dtype)
    else:
        barrier = np.asarray(duals.barrier, dtype)
        duals = Duals(
            *(np.asarray(a, dtype) for a in duals[:3]),
            barrier,
            np.broadcast_to(np.asarray(duals.adaptive, bool), barrier.shape).copy(),
        )
    return (*jax.tree_util.tree_map(np.asarray, (x0, params, lo, hi)), duals)


def _run_instances(executables: list, devices: list, args) -> Solution:
    """Solve every instance of ``args`` (batched, NumPy) with the compiled single-instance
    programs, one per device: one thread per device takes the next unsolved instance whenever its
    device is free.  Returns their :class:`~jaxlift.solvers.nlp.Solution` s stacked (NumPy, leaves
    (batch, ...)).

    Ctrl-C stops the devices from starting new instances and raises ``KeyboardInterrupt`` once
    the instances being solved are done.  In the main thread, under Python's own SIGINT handler,
    the handler sets the stop itself before it raises: a ``KeyboardInterrupt`` raised while the
    main thread runs a finalizer (a garbage collection) is lost, and the batch would run on."""
    import signal
    import threading
    from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

    batch = int(np.shape(args[0])[0])
    states: list = [None] * batch
    next_instance = iter(range(batch))
    lock, stop, interrupted = threading.Lock(), threading.Event(), threading.Event()

    def work(executable, device):
        try:
            while not stop.is_set():
                with lock:
                    i = next(next_instance, None)
                if i is None:
                    return
                out = executable(*jax.device_put(instance_of(args, i), device))
                states[i] = jax.tree_util.tree_map(np.asarray, out)  # waits for the device
        except BaseException:
            stop.set()  # the other devices start no new instance
            raise

    def on_interrupt(signum, frame):
        interrupted.set()
        stop.set()
        raise KeyboardInterrupt

    install = threading.current_thread() is threading.main_thread() and (
        signal.getsignal(signal.SIGINT) is signal.default_int_handler
    )
    previous = signal.signal(signal.SIGINT, on_interrupt) if install else None
    pool = ThreadPoolExecutor(len(executables))
    try:
        pending = {pool.submit(work, e, d) for e, d in zip(executables, devices, strict=True)}
        while pending:  # waits of 0.25 s at most: the main thread handles a Ctrl-C between them
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_EXCEPTION)
            for future in done:
                future.result()  # a device's error, raised here
        if interrupted.is_set():  # its KeyboardInterrupt was lost on the way (docstring)
            raise KeyboardInterrupt
    except BaseException:  # e.g. Ctrl-C: wait only for the instances being solved
        stop.set()
        raise
    finally:
        pool.shutdown(wait=True)
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return jax.tree_util.tree_map(lambda *leaves: np.stack(leaves), *states)


def _devices(devices: list, batch: int) -> list:
    """The devices a batch of ``batch`` instances uses: ``devices``, at most one per instance."""
    return devices[: max(1, min(len(devices), batch))]


class CompiledBatch:
    """The batched solve of instances of one problem shape (:func:`compiled_batch_for`): call it
    as ``run(x0, params, lo, hi, duals=None) -> Solution`` (NumPy, leaves (batch, ...)) on a batch
    of any size — x0, lo, hi (batch, n), params leaves (batch, ...), ``duals`` (:class:`Duals`,
    leaves (batch, ...)) warm-starting some or all instances, the same program either way.  It
    hands the instances to the devices as they free (one host thread per device, at most one
    device per instance), so a batch costs the sum of its instances' iterations over the device
    count, whatever their spread; each instance's result is that of :func:`solve` alone (jitted),
    whichever device ran it.  A batch larger than any before may use devices not compiled for
    yet: they are compiled on first use, or ahead of time by :meth:`compile_for`."""

    def __init__(self, nlp: NLP, settings: Settings, devices: list, sizes, one_instance):
        self._nlp, self._settings, self._every = nlp, settings, devices
        self._sizes, self._one_instance = sizes, one_instance

    def compile_for(self, batch: int) -> float:
        """Compile the programs a batch of ``batch`` instances runs (one per device it uses) that
        are not compiled yet, the compiles at the same time; returns the seconds that took (0
        when there was nothing to compile)."""
        t0 = time.perf_counter()
        used = _devices(self._every, batch)
        _, compiled = _compile(self._nlp, self._settings, self._one_instance, used)
        return time.perf_counter() - t0 if compiled else 0.0

    def __call__(self, x0, params, lo, hi, duals: Duals | None = None) -> Solution:
        args = _batch_args(x0, params, lo, hi, duals, self._sizes)
        used = _devices(self._every, int(np.shape(x0)[0]))
        executables = _executables(self._nlp, self._settings, instance_of(args, 0), used)
        return _run_instances(executables, used, args)


def compiled_batch_for(nlp: NLP, settings: Settings, x0, params, lo, hi, devices=None) -> CompiledBatch:
    """Compile (ahead of time) the solve of one instance like those of this batch — x0, lo, hi
    (batch, n), params leaves (batch, ...) — for each of ``devices`` (default all) this batch
    uses (at most one per instance), the compiles at the same time; returns the
    :class:`CompiledBatch` that solves batches of **any** size with instances like these.  One
    compile per problem shape and device: the program does not depend on the batch size."""
    every = list(devices if devices is not None else jax.local_devices())
    x0 = np.asarray(x0)
    first = instance_of(params, 0)
    sizes = dual_sizes(nlp, jnp.asarray(x0[0], _float_dtype(x0)), first)  # traced once, not per run
    one_instance = instance_of(_batch_args(x0, params, lo, hi, None, sizes), 0)
    run = CompiledBatch(nlp, settings, every, sizes, one_instance)
    run.compile_for(int(x0.shape[0]))
    return run


def solve_batch(
    nlp: NLP,
    x0,
    params,
    lo,
    hi,
    settings: Settings = Settings(),
    devices=None,
    duals: Duals | None = None,
) -> Solution:
    """Solve a batch (leading axis of ``x0``, ``params``, ``lo``, ``hi``; x0, lo, hi (batch, n))
    over ``devices`` (default: all local devices) as :class:`CompiledBatch` does,
    compiling on first use per problem shape and device.  Returns the
    :class:`~jaxlift.solvers.nlp.Solution` (NumPy, leaves (batch, ...)); each instance's is that
    of :func:`solve` alone, whatever the device count."""
    return compiled_batch_for(nlp, settings, x0, params, lo, hi, devices)(x0, params, lo, hi, duals)
