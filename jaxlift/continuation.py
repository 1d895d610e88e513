"""Continuation over a grid: which lifts a build solves cold, and which start from a solved
neighbour.

A grid (:class:`~jaxlift.grid.TaskGrid`, the last axis varying fastest) is cut into *waves*.
Wave 0, the *seeds*, are the grid points whose index along every axis is a multiple of one
stride ``s`` — the smallest stride that leaves at most ``seeds`` of them (default: one batch) —
and are solved cold, from the initial guess.  A point ``w`` grid steps (along its farthest axis)
from the nearest seed is in wave ``w`` and starts from its *parent*: the point one step nearer
the seed along each axis on which it is ``w`` steps away, which is in wave ``w − 1``.  Each wave is
solved in batches after the one before it is stored, so the batches of a wave stay parallel.

The plan is a function of the grid's shape and ``seeds`` alone, and a lift's start a function of
its parent's stored lift alone: the same grid gives the same starts, and so the same lifts,
whatever the number of devices, workers or chunks, and after a resume (the solver runs each
instance by itself: :mod:`jaxlift.solvers.batch`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

COLD = -1  # the parent of a seed


class Plan(NamedTuple):
    """A continuation plan over a grid of ``len(wave)`` points (grid indices).

    wave (n,): the wave of each grid point (0: a seed).  parent (n,): the grid index it starts
    from (:data:`COLD` for a seed).  stride: the seeds' stride along every axis.
    """

    wave: np.ndarray
    parent: np.ndarray
    stride: int

    def waves(self, todo=None) -> list[np.ndarray]:
        """The grid indices of each wave in order (only those in ``todo`` where given), empty
        waves left out."""
        todo = np.arange(len(self.wave)) if todo is None else np.asarray(todo, dtype=np.int64)
        return [todo[self.wave[todo] == w] for w in np.unique(self.wave[todo])]


def seed_stride(shape: tuple[int, ...], seeds: int) -> int:
    """The smallest stride s ≥ 1 with at most ``seeds`` grid points on multiples of s along every
    axis (at least one: the first point)."""
    stride = 1
    while math.prod(-(-n // stride) for n in shape) > max(int(seeds), 1):
        stride += 1
    return stride


def plan(shape: tuple[int, ...], seeds: int) -> Plan:
    """The :class:`Plan` of a grid of ``shape`` with at most ``seeds`` seeds."""
    shape = tuple(int(n) for n in shape)
    stride = seed_stride(shape, seeds)
    coords = np.stack(np.unravel_index(np.arange(math.prod(shape)), shape), axis=1)
    # the nearest seed coordinate along each axis (multiples of the stride within the axis)
    last_seed = (np.asarray(shape) - 1) // stride * stride
    lower = coords // stride * stride
    upper = np.minimum(lower + stride, last_seed)
    nearest = np.where(coords - lower <= upper - coords, lower, upper)
    steps = np.abs(coords - nearest)
    wave = steps.max(axis=1)
    toward = coords - np.sign(coords - nearest) * (steps == wave[:, None])
    parent = np.where(wave > 0, np.ravel_multi_index(tuple(toward.T), shape), COLD)
    return Plan(wave=wave.astype(np.int64), parent=parent.astype(np.int64), stride=stride)
