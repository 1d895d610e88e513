"""Continuation over a grid: which lifts a build solves cold, and which start from a solved
neighbour.

A grid (:class:`~jaxlift.grid.TaskGrid`, the last axis varying fastest) is cut into *waves*.
Wave 0, the *seeds*, are solved cold (from the initial guess, under the build's multi-start): the
grid points whose index along every axis is a multiple of one stride ``s`` or that axis's last
index, so that the grid's corners are seeds too (a grid's extremes are where a cold solve found
an optimum no warm start from a neighbour reached: docs/design.md, "Continuation"), ``s`` the
smallest stride that leaves at most ``seeds`` of them (:func:`seed_stride`; a build's default
``seeds``: :func:`seed_budget`).  Where the corners alone are more than ``seeds``, the seeds are
the multiples of ``s`` alone.  A point ``w`` grid steps (along its farthest axis) from the
nearest seed is in wave ``w`` and starts from its *parent*: the point one step nearer the seed
along each axis on which it is ``w`` steps away, which is in wave ``w − 1``.  Each wave is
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
    from (:data:`COLD` for a seed).  stride: the seeds' stride along every axis.  corners: whether
    each axis's last index is a seed coordinate too.
    """

    wave: np.ndarray
    parent: np.ndarray
    stride: int
    corners: bool = False

    def waves(self, todo=None) -> list[np.ndarray]:
        """The grid indices of each wave in order (only those in ``todo`` where given), empty
        waves left out."""
        todo = np.arange(len(self.wave)) if todo is None else np.asarray(todo, dtype=np.int64)
        return [todo[self.wave[todo] == w] for w in np.unique(self.wave[todo])]


def seed_coordinates(n: int, stride: int, corners: bool) -> np.ndarray:
    """The seeds' indices along an axis of ``n`` points: the multiples of ``stride``, and the last
    index where ``corners``."""
    multiples = np.arange(0, n, stride)
    return np.union1d(multiples, [n - 1]) if corners else multiples


def seed_stride(shape: tuple[int, ...], seeds: int, corners: bool = False) -> int:
    """The smallest stride s ≥ 1 with at most ``seeds`` grid points whose index along every axis
    is a seed coordinate (:func:`seed_coordinates`; at least one point: the first, or without
    ``corners`` none fits) — or 0 when none fits (only with ``corners``: more corners than
    ``seeds``)."""
    budget = max(int(seeds), 1)
    for stride in range(1, max(shape, default=1) + 1):
        if math.prod(len(seed_coordinates(n, stride, corners)) for n in shape) <= budget:
            return stride
    return 0


def seed_budget(shape: tuple[int, ...], batch: int, seeds: int | None = None) -> int:
    """The most seeds a build of a grid of ``shape`` in batches of ``batch`` plans: ``seeds``
    where given, else one batch but at most a quarter of the grid (a build mostly from solved
    neighbours; at least one)."""
    if seeds is not None:
        return int(seeds)
    return max(1, min(int(batch), math.prod(shape) // 4))


def build_plan(shape: tuple[int, ...], batch: int, seeds: int | None = None) -> Plan:
    """The :class:`Plan` a continuation build of a grid of ``shape`` in batches of ``batch``
    follows: :func:`plan` with :func:`seed_budget`'s seeds (``seeds`` where given)."""
    return plan(shape, seed_budget(shape, batch, seeds))


def plan(shape: tuple[int, ...], seeds: int) -> Plan:
    """The :class:`Plan` of a grid of ``shape`` with at most ``seeds`` seeds (the corners among
    them where they fit)."""
    shape = tuple(int(n) for n in shape)
    stride = seed_stride(shape, seeds, corners=True)
    corners = stride > 0
    stride = stride if corners else seed_stride(shape, seeds)
    coords = np.stack(np.unravel_index(np.arange(math.prod(shape)), shape), axis=1)
    # the nearest seed coordinate along each axis (ties: the lower)
    nearest = np.empty_like(coords)
    for axis, n in enumerate(shape):
        seeds_here = seed_coordinates(n, stride, corners)
        nearest[:, axis] = seeds_here[np.argmin(np.abs(coords[:, axis, None] - seeds_here[None, :]), axis=1)]
    steps = np.abs(coords - nearest)
    wave = steps.max(axis=1)
    toward = coords - np.sign(coords - nearest) * (steps == wave[:, None])
    parent = np.where(wave > 0, np.ravel_multi_index(tuple(toward.T), shape), COLD)
    return Plan(wave=wave.astype(np.int64), parent=parent.astype(np.int64), stride=stride, corners=corners)
