"""The NLP's constraint families, each declared once: name, kind, rows per time point, scaling and
meaning, and the function of one time point's physics that gives its rows.

A :class:`Family` is evaluated at every time point on a :class:`PointValues` (the quantities the
constraints are made of at that instant); the rows of a time point are its families' rows in
declaration order, and the NLP's rows are the time points' in time order (less the rows of a
family that does not hold at the ends, ``at_ends=False``, at t = 0 and T).  From the declarations
:class:`PointLayout` finds each family's offset, the counts and a label per row; so adding a family
is one :class:`Family` in the tuple a :class:`~jaxlift.problem.LiftProblem` is built with.

A family's value must be affine in the point's quantities that depend on ``x`` (the torques, the
tips, the grasp points, the robot wrench and the box's q, q̇): the NLP's derivatives
(:meth:`~jaxlift.problem.LiftProblem.linearize`) take the outputs' Jacobian w.r.t. them as
constant.  The joint speed rows are not per time point (they bound the B-splines' derivative
control points, :meth:`~jaxlift.problem.LiftProblem.speed`) and follow the per-point rows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.errors import JaxliftError
from jaxlift.models.chain import Agent

EQ = "eq"
INEQ = "ineq"  # feasible when <= 0


class Agents(NamedTuple):
    """The :class:`~jaxlift.models.chain.Agent` descriptions of a lift's three chains."""

    human: Agent
    robot: Agent
    box: Agent


class PointValues(NamedTuple):
    """What a family's rows are made of at one time point (world frame, SI units).

    tau_h: (n_actuated_h,) the human's actuated torques, N·m; hand: (3,) its tip, m;
    tau_r: (n_actuated_r,) the robot's; flange: (3,) its tip, m; points: (2, 3) the box's human
    and robot grasp points, m; w_r: (6,) the robot's wrench on the box (force N, couple N·m);
    qb, qbd: (6,) the box's pose and its rate; params: the task's
    :class:`~jaxlift.problem.LiftParams`; config: the :class:`~jaxlift.problem.ProblemConfig`.
    """

    tau_h: jax.Array
    hand: jax.Array
    tau_r: jax.Array
    flange: jax.Array
    points: jax.Array
    w_r: jax.Array
    qb: jax.Array
    qbd: jax.Array
    params: Any
    config: Any


class Family(NamedTuple):
    """One constraint family, declared once.

    name: unique among a problem's families (labels are ``t{k}/{name}[{row}]``).
    kind: ``"eq"`` (rows = 0) or ``"ineq"`` (rows ≤ 0).
    rows: rows per time point: an int, or a function of the :class:`Agents` (e.g. two per
        actuated joint).
    value: ``value(p: PointValues) -> (rows,)``, affine in the point's x-dependent quantities.
    scale: the unit the rows are measured in, after scaling (words).
    meaning: what the rows hold (words).
    at_ends: whether the rows are kept at t = 0 and T (False: rows that the static ends make
        identically zero, which would be active with a zero gradient).
    row_names: optional ``row_names(agents) -> rows`` names (default: the row's index).
    """

    name: str
    kind: str
    rows: int | Callable[[Agents], int]
    value: Callable[[PointValues], jax.Array]
    scale: str
    meaning: str
    at_ends: bool = True
    row_names: Callable[[Agents], Sequence[str]] | None = None

    def count(self, agents: Agents) -> int:
        """Rows per time point for ``agents``."""
        return int(self.rows(agents) if callable(self.rows) else self.rows)

    def names(self, agents: Agents) -> list[str]:
        """A name per row."""
        n = self.count(agents)
        names = list(self.row_names(agents)) if self.row_names is not None else [str(i) for i in range(n)]
        if len(names) != n:
            raise JaxliftError(f"constraint family {self.name!r} names {len(names)} rows of {n}")
        return names


class PointLayout:
    """The rows of one time point and of the whole NLP, from a tuple of :class:`Family`.

    offsets[kind][name]: slice of family ``name`` among a time point's ``kind`` rows;
    n_per_time[kind]: a time point's ``kind`` rows; rows[kind]: (m,) indices of the NLP's rows
    among all time points' (time-major, every family's rows at every point), those of the
    families that do not hold at the ends left out at t = 0 and T.
    """

    def __init__(self, families: Sequence[Family], agents: Agents, n_time: int):
        names = [f.name for f in families]
        if len(set(names)) != len(names):
            raise JaxliftError(f"constraint family names repeat: {', '.join(names)}")
        self.families = tuple(families)
        self.agents = agents
        self.n_time = n_time
        self.offsets: dict[str, dict[str, slice]] = {EQ: {}, INEQ: {}}
        self.n_per_time = {EQ: 0, INEQ: 0}
        for f in self.families:
            if f.kind not in (EQ, INEQ):
                raise JaxliftError(f"constraint family {f.name!r} has kind {f.kind!r}, not 'eq' or 'ineq'")
            start = self.n_per_time[f.kind]
            self.n_per_time[f.kind] = start + f.count(agents)
            self.offsets[f.kind][f.name] = slice(start, self.n_per_time[f.kind])
        self.rows = {}
        for kind in (EQ, INEQ):
            dropped = [
                t * self.n_per_time[kind] + i
                for f in self.families
                if f.kind == kind and not f.at_ends
                for t in (0, n_time - 1)
                for i in range(self.offsets[kind][f.name].start, self.offsets[kind][f.name].stop)
            ]
            self.rows[kind] = np.setdiff1d(np.arange(self.n_per_time[kind] * n_time), dropped)

    def of(self, kind: str) -> tuple[Family, ...]:
        """The families of ``kind``, in declaration order."""
        return tuple(f for f in self.families if f.kind == kind)

    def evaluate(self, kind: str, p: PointValues) -> jax.Array:
        """A time point's ``kind`` rows: its families' values, concatenated."""
        return jnp.concatenate([f.value(p) for f in self.of(kind)])

    def labels(self, kind: str) -> list[str]:
        """A label per NLP row of ``kind``: ``t{k}/{family}[{row name}]``."""
        per_time = [(f.name, name) for f in self.of(kind) for name in f.names(self.agents)]
        every = [f"t{t}/{family}[{name}]" for t in range(self.n_time) for family, name in per_time]
        return [every[i] for i in self.rows[kind]]

    def table(self) -> list[dict]:
        """One entry per family: name, kind, rows per time point, rows in the NLP, scale, meaning."""
        out = []
        for f in self.families:
            n = f.count(self.agents)
            total = n * (self.n_time if f.at_ends else self.n_time - 2)
            out.append(
                dict(name=f.name, kind=f.kind, per_time=n, rows=total, scale=f.scale, meaning=f.meaning)
            )
        return out


def _joint_names(who: str, signs: tuple[str, ...] = ("",)):
    def names(agents: Agents):
        agent = getattr(agents, who)
        joints = agent.joint_names[agent.actuated]
        return [f"{j}{s}" for s in signs for j in joints]

    return names


def _human_torque(p: PointValues):
    human, cfg = p.params.human, p.config
    upper = human.tau_max[human.actuated]
    lower = human.tau_min[human.actuated]
    return jnp.concatenate(
        [
            (p.tau_h - upper) / jnp.abs(upper) + cfg.torque_margin,
            (lower - p.tau_h) / jnp.abs(lower) + cfg.torque_margin,
        ]
    )


def _robot_torque(p: PointValues):
    robot, cfg = p.params.robot, p.config
    limit = robot.tau_max[robot.actuated]
    return jnp.concatenate(
        [(p.tau_r - limit) / limit + cfg.torque_margin, (-limit - p.tau_r) / limit + cfg.torque_margin]
    )


def _robot_couple(p: PointValues):
    couple = p.w_r[3:] / p.config.robot_couple_limit
    return jnp.concatenate([couple - 1.0, -couple - 1.0])


def _box_progress(p: PointValues):
    params = p.params
    path = params.box_goal - params.box_start
    length = jnp.linalg.norm(path)
    direction = path / jnp.maximum(length, 1e-9)
    speed_scale = jnp.maximum(length, 1e-3) / params.duration
    return (-(p.qbd[:3] @ direction) / speed_scale)[None]


def _box_front(p: PointValues):
    params = p.params
    return ((params.feet[0] + p.config.toe_clearance) - (p.qb[0] - 0.5 * params.box_depth))[None]


_XYZ = ["x", "y", "z"]

FAMILIES: tuple[Family, ...] = (
    Family(
        "hand_grasp", EQ, 3, lambda p: p.hand - p.points[0], "m",
        "the hand (the human's tip) on the box's human grasp point (constraint vi)",
        row_names=lambda a: _XYZ,
    ),
    Family(
        "flange_grasp", EQ, 3, lambda p: p.flange - p.points[1], "m",
        "the flange (the robot's tip) on the box's robot grasp point (constraint vi)",
        row_names=lambda a: _XYZ,
    ),
    Family(
        "human_torque", INEQ, lambda a: 2 * a.human.n_actuated, _human_torque, "per torque limit",
        "τ ≤ (1 − margin) tau_max, then tau_min (1 − margin) ≤ τ, per actuated human joint (ii)",
        row_names=_joint_names("human", ("+", "-")),
    ),
    Family(
        "robot_torque", INEQ, lambda a: 2 * a.robot.n_actuated, _robot_torque, "per torque limit",
        "|τ| ≤ (1 − margin) tau_max per actuated robot joint, upper rows then lower (ii)",
        row_names=_joint_names("robot", ("+", "-")),
    ),
    Family(
        "robot_couple", INEQ, 6, _robot_couple, "per robot_couple_limit",
        "each component of the robot's grasp couple within ±robot_couple_limit, upper rows then lower",
        row_names=lambda a: [f"{c}{s}" for s in "+-" for c in _XYZ],
    ),
    Family(
        "box_progress", INEQ, 1, _box_progress, "per |goal − start| / T",
        "the box centre never moves backwards along start → goal (iv); left out at t = 0 and T, where "
        "q̇ = 0 makes it identically 0 (always active, zero gradient)",
        at_ends=False,
    ),
    Family(
        "box_front", INEQ, 1, _box_front, "m",
        "the box's near face toe_clearance in front of the feet (v)",
    ),
)
"""The lifting NLP's per-time-point constraints, in row order (:mod:`jaxlift.problem`'s docstring
says what each stands for in the paper)."""
