"""A solved lift between its time points: the continuous motion, evaluated densely, and its
certificate.

The NLP constrains a lift at its ``n_time`` points only.  Between them the joint profiles are
the B-splines themselves (:meth:`jaxlift.problem.LiftProblem.sample`), and the grasp wrenches
follow the model's own definition (:func:`grasp_wrenches_at`): the **human's** — an unknown at
the time points only — is **piecewise linear in time** between them (``numpy.interp``, MATLAB's
``interp1``), and the **robot's** is, at every instant as at the time points, the one that
balances the box's Newton-Euler equations against the human's
(:meth:`~jaxlift.problem.LiftProblem.physics`).  The box CSV export and the certificate both use
it, so a replay of the exported scene balances the box at every sample.

:func:`certify` evaluates a lift at ``SAMPLES_PER_INTERVAL`` instants per interval between time
points (the time points among them) and keeps the worst of each check (:class:`Certificate`):
hand and flange against their grasp points, joint limits, joint speeds, torque limits, and the
box's Newton-Euler residual under those wrenches by the box chain's recursive dynamics (a
consistency check: the closed form that balances the box and the chain's dynamics are two
implementations of the same equations, so it is rounding unless one of them is wrong).  A lift
passes when every worst value is within :class:`Tolerances`; a lift that converged but does not
pass is stored as ``"uncertified"``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.dynamics import GRAVITY
from jaxlift.problem import LiftProblem, make_params, problem_for

SAMPLES_PER_INTERVAL = 20
"""Dense instants per interval between two NLP time points: ``20 (n_time − 1) + 1`` in all
(201 for the paper's 11 points), more than 10× the time points for any ``n_time``."""

UNCERTIFIED = "uncertified"


class Tolerances(NamedTuple):
    """What a certified lift may reach, worst over the dense instants.

    grasp_m: hand and flange within 2 mm of their grasp points (a grasp the robot's gripper and
        the human's hand hold without slipping).
    joint: past a joint limit by at most 1e-6 rad (or m): the limits are bounds on the control
        points, so they hold exactly; this is rounding.
    speed_ratio: |q̇| / qd_max at most 1 + 1e-6 (the speed rows bound the whole profile too).
    torque_ratio: τ / its limit (each sign's) at most 1 + 1e-3: the NLP holds the torque limits at
        its time points, and between them a lift may not pass them by more than 0.1 %.
    box_force: the box's unbalanced force at most 1 % of its weight, N per N.
    box_moment: its unbalanced moment at most 1 % of its weight times its largest dimension,
        N·m per N·m.
    """

    grasp_m: float = 2e-3
    joint: float = 1e-6
    speed_ratio: float = 1.0 + 1e-6
    torque_ratio: float = 1.0 + 1e-3
    box_force: float = 0.01
    box_moment: float = 0.01


DEFAULT_TOLERANCES = Tolerances()


class Certificate(NamedTuple):
    """The worst of each check over a lift's dense instants (floats; one lift).

    samples: the number of instants.  hand_drift_m, flange_drift_m: largest distance of the hand
    and the flange from their grasp points, m.  human_joint_excess, robot_joint_excess: largest
    excursion past a joint limit (rad or m; 0 within).  human_speed_ratio, robot_speed_ratio:
    largest |q̇| / qd_max (0 where no joint has a limit).  human_torque_ratio, robot_torque_ratio:
    largest τ / tau_max or τ / tau_min (whichever has τ's sign) over the physical / arm joints.
    box_force_residual_n, box_moment_residual_nm: largest unbalanced force (N) and moment (N·m)
    of the box's Newton-Euler equations under the grasp wrenches, by its chain's recursive
    dynamics.  box_weight_n:
    m·g, N, and box_size_m: its largest dimension, m (the references of the box tolerances).
    """

    samples: int
    hand_drift_m: float
    flange_drift_m: float
    human_joint_excess: float
    robot_joint_excess: float
    human_speed_ratio: float
    robot_speed_ratio: float
    human_torque_ratio: float
    robot_torque_ratio: float
    box_force_residual_n: float
    box_moment_residual_nm: float
    box_weight_n: float
    box_size_m: float


FIELDS = Certificate._fields


def human_wrench_at(lift, times) -> np.ndarray:
    """(k, 6): the human's wrench on the box (force N, couple N·m; world frame) of a
    :class:`~jaxlift.lift.LiftResult` at ``times`` (k,) s in [0, T], linear between its time
    points."""
    times = np.asarray(times, dtype=float)
    knots = np.asarray(lift.time, dtype=float)
    wrench = np.asarray(lift.human_wrench, dtype=float)
    return np.stack([np.interp(times, knots, wrench[:, j]) for j in range(wrench.shape[1])], axis=1)


class Motion(NamedTuple):
    """A lift's continuous motion at ``times`` (k,) s: each chain's ``(q, q̇, q̈)`` (k, n)
    (:meth:`~jaxlift.problem.LiftProblem.sample`), the human's wrench (k, 6) and the
    :class:`~jaxlift.problem.Physics` (leaves with a leading k axis; NumPy)."""

    times: np.ndarray
    human: tuple
    robot: tuple
    box: tuple
    human_wrench: np.ndarray
    physics: object


def motion_at(lift, times, params=None) -> Motion:
    """The :class:`Motion` of a :class:`~jaxlift.lift.LiftResult` at ``times`` (s in [0, T]);
    ``params``: its task's :class:`~jaxlift.problem.LiftParams`, if at hand."""
    problem = problem_for(lift.config)
    params = make_params(lift.task) if params is None else params
    times = np.asarray(times, dtype=float)
    human, robot, box = problem.sample(lift.x, params, times)
    w_h = human_wrench_at(lift, times)
    u = np.concatenate([*human, *robot, *box, w_h], axis=1)
    physics = jax.tree_util.tree_map(np.asarray, _dense_physics()(jnp.asarray(u), params))
    return Motion(times, human, robot, box, w_h, physics)


def grasp_wrenches_at(lift, times) -> tuple[np.ndarray, np.ndarray]:
    """``(human (k, 6), robot (k, 6))``: the wrenches (force N, couple N·m; world frame, on the
    box) of a :class:`~jaxlift.lift.LiftResult` at ``times`` (k,) s in [0, T]: the human's
    linear between the time points, the robot's the one that balances the box (module
    docstring)."""
    motion = motion_at(lift, times)
    return motion.human_wrench, motion.physics.robot_wrench


def dense_times(duration: float, n_time: int) -> np.ndarray:
    """The certificate's instants (s): ``SAMPLES_PER_INTERVAL`` per interval, the ends included."""
    return np.linspace(0.0, float(duration), SAMPLES_PER_INTERVAL * (n_time - 1) + 1)


@functools.cache
def _dense_physics():
    """:meth:`LiftProblem.physics` over instants (vmapped), jitted once per shape."""
    return jax.jit(jax.vmap(LiftProblem.physics, in_axes=(0, None)))


def limit_ratios(value, lower, upper):
    """Each value over its limit of that sign (limits: lower < 0 < upper): 1 at the limit."""
    return np.maximum(value / upper, value / lower)


def _ratio(value, lower, upper):
    """Largest of :func:`limit_ratios`, over the columns."""
    return float(np.max(limit_ratios(value, lower, upper), initial=0.0))


def _excess(q, lower, upper):
    return float(np.max(np.maximum(q - upper, lower - q), initial=0.0).clip(min=0.0))


def certify(lift) -> Certificate:
    """The :class:`Certificate` of a :class:`~jaxlift.lift.LiftResult` (its ``x``, ``task``,
    ``config`` and the wrenches at its time points)."""
    params = make_params(lift.task)
    times = dense_times(lift.task.duration, lift.config.n_time)
    _, human, robot, _, _, physics = motion_at(lift, times, params)
    points = physics.grasp_points
    h, r = params.human, params.robot
    hf, ha, rf, ra = h.free, h.actuated, r.free, r.actuated
    weight = float(np.asarray(params.box.mass)[-1]) * float(np.linalg.norm(GRAVITY))

    def speed_ratio(qd, limit):
        return float(np.max(np.abs(qd) / np.asarray(limit), initial=0.0))

    return Certificate(
        samples=int(times.size),
        hand_drift_m=float(np.linalg.norm(physics.hand - points[:, 0], axis=1).max()),
        flange_drift_m=float(np.linalg.norm(physics.flange - points[:, 1], axis=1).max()),
        human_joint_excess=_excess(human[0][:, hf], h.q_lower[hf], h.q_upper[hf]),
        robot_joint_excess=_excess(robot[0][:, rf], r.q_lower[rf], r.q_upper[rf]),
        human_speed_ratio=speed_ratio(human[1][:, hf], h.qd_max[hf]),
        robot_speed_ratio=speed_ratio(robot[1][:, rf], r.qd_max[rf]),
        human_torque_ratio=_ratio(physics.human_tau[:, ha], h.tau_min[ha], h.tau_max[ha]),
        robot_torque_ratio=_ratio(physics.robot_tau[:, ra], r.tau_min[ra], r.tau_max[ra]),
        box_force_residual_n=float(np.abs(physics.box_residual[:, :3]).max()),
        box_moment_residual_nm=float(np.abs(physics.box_residual[:, 3:]).max()),
        box_weight_n=weight,
        box_size_m=float(max(lift.task.box_size)),
    )


def failures(certificate: Certificate, tolerances: Tolerances = DEFAULT_TOLERANCES) -> list[str]:
    """What ``certificate`` breaks, one phrase each (empty: the lift is certified)."""
    c, t = certificate, tolerances
    checks = [
        ("hand", c.hand_drift_m * 1e3, "mm from its grasp point", t.grasp_m * 1e3),
        ("flange", c.flange_drift_m * 1e3, "mm from its grasp point", t.grasp_m * 1e3),
        ("human joint", c.human_joint_excess, "past its limit", t.joint),
        ("robot joint", c.robot_joint_excess, "past its limit", t.joint),
        ("human speed", c.human_speed_ratio, "× its limit", t.speed_ratio),
        ("robot speed", c.robot_speed_ratio, "× its limit", t.speed_ratio),
        ("human torque", c.human_torque_ratio, "× its limit", t.torque_ratio),
        ("robot torque", c.robot_torque_ratio, "× its limit", t.torque_ratio),
        ("box force", c.box_force_residual_n, "N", t.box_force * c.box_weight_n),
        ("box moment", c.box_moment_residual_nm, "N·m", t.box_moment * c.box_weight_n * c.box_size_m),
    ]
    return [f"{name} {value:.3g} {unit} (allowed {allowed:.3g})" for name, value, unit, allowed in checks
            if not value <= allowed]


def certified_status(
    status: str, certificate: Certificate, tolerances: Tolerances = DEFAULT_TOLERANCES
) -> str:
    """``status``, or :data:`UNCERTIFIED` for a converged lift that fails its certificate."""
    return UNCERTIFIED if status == "converged" and failures(certificate, tolerances) else status


def summary_line(certificate: Certificate) -> str:
    """One line of the worst values, for the CLI."""
    c = certificate
    return (
        f"between time points ({c.samples} instants): hand {c.hand_drift_m * 1e3:.2f} mm, "
        f"flange {c.flange_drift_m * 1e3:.2f} mm from the grasp; speed ≤ {c.human_speed_ratio:.2f} (human) / "
        f"{c.robot_speed_ratio:.2f} (robot) × limit; torque ≤ {c.human_torque_ratio:.2f} / "
        f"{c.robot_torque_ratio:.2f} × limit; box residual {c.box_force_residual_n:.2g} N, "
        f"{c.box_moment_residual_nm:.2g} N·m"
    )
