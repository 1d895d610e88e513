"""The lifting NLP of the seed paper (§3), for one task; batch it with ``vmap``.

**Design variables** ``x`` (scaled, flat), per task:

* human: the free profile parameters (:func:`jaxlift.bspline.static_map`) of ``global_z`` (the hip
  may sink, a squat, within its bounds) and the 10 physical joints; ``global_x`` / ``global_y``
  are fixed at 0 — the feet stay where the task puts them (constraint iii);
* robot: the 7 arm joints (the pedestal is fixed, constraint iii);
* box: the interior profile parameters of its 6 DOFs — its first and last control points are the
  task's start and goal poses, level (constraint viii);
* the human's grasp wrench on the box at every time point: force (scaled by 100 N) and couple
  (scaled by 10 N·m), world frame.

**Interpretations the paper leaves open** (written down once, here):

* Grasps: the hand (DH frame 13) holds the middle of the box's near bottom edge, the flange (frame
  10) the middle of the far bottom edge (:attr:`LiftTask.human_grasp`).  Each grasp transmits a
  force and a bounded couple (two point forces cannot balance a moment about the line that
  joins them); the equal and opposite wrench acts on the hand / flange.
* Box EOM (vii): the box's 6 generalized forces are linear in the grasp wrenches and, away from
  gimbal lock, the robot's wrench determines them one to one, so the robot's wrench is *solved*
  from the box's Newton-Euler equations at every time point: they hold exactly, not as a penalty
  (in closed form, :meth:`LiftProblem._box`; the chain's recursive dynamics check it: the
  ``box_residual`` of :meth:`LiftProblem.evaluate`).
* Static start and end (ix): ``q̇ = q̈ = 0`` at both ends for every DOF (built into the profiles);
  so the box is in equilibrium at t = 0 and T and the vertical grasp forces carry its weight.
* Box "forward" (iv) and range of motion (v): the box centre never moves backwards along the
  start→goal direction (at the interior time points: at t = 0 and T it is at rest by (ix)); its
  near face stays ``toe_clearance`` in front of the human's feet; its roll, pitch and yaw stay
  within ``box_tilt`` (bounds on its control points).
* Joint limits (i): bounds on the control points (the convex-hull property makes them hold at
  every instant).  Joint speeds (not in the paper; a robot must respect its URDF velocity
  limits): the derivative of a cubic B-spline is a quadratic one whose control points are
  differences of the profile's, so bounds on those hold at every instant too
  (:meth:`LiftProblem.speed`, ``ProblemConfig.speed_limits``).  Torque limits (ii):
  ``tau_min ≤ τ ≤ tau_max`` for the human's 10 physical joints and the robot's 7 at every time
  point.
* Objective (eq. 1): ``∫ Σ τ_i² dt`` over the human's 10 physical joints (not the global DOFs: the
  legs are not modelled), trapezoidal rule; optionally each τ divided by its torque limit, and the
  robot's torques added with a weight.

All constraint functions are scaled: positions in m, torques divided by their limit, couples by
their bound, the box's speed along its path by ``|goal − start| / T``.

**Where things are declared.**  Which joints the variables move and which are actuated is each
joint's ``role`` in the chains' data files (:data:`AGENTS`); the per-time-point constraints are
the families of :data:`jaxlift.constraints.FAMILIES` (rows, offsets and labels follow from them:
:attr:`LiftProblem.layout`, :meth:`LiftProblem.constraint_labels`); the Jacobians and Hessians
are :mod:`jaxlift.derivatives`'.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift import models
from jaxlift.arrays import namespace
from jaxlift.bspline import basis, basis_at, clamped_knots, derivative_map, static_map
from jaxlift.constraints import EQ, FAMILIES, INEQ, Agents, Family, PointLayout, PointValues
from jaxlift.derivatives import Derivatives
from jaxlift.dynamics import (
    GRAVITY,
    Wrench,
    inverse_dynamics_with_frames,
    weighted_inverse_dynamics,
)
from jaxlift.errors import JaxliftError
from jaxlift.kinematics import (
    forward_kinematics,
    forward_kinematics_compiled,
    geometric_jacobian,
    joint_transforms,
)
from jaxlift.models.chain import Chain
from jaxlift.task import LiftTask, grasp_points

FORCE_SCALE = 100.0
MOMENT_SCALE = 10.0
PAPER_COUNTS = {"n_variables": 224, "n_constraints": 894}
AGENTS = Agents(models.HUMAN_ARM, models.SAWYER, models.BOX)
"""The chains of a lift, from their data files: which joints the variables move, which are actuated."""
PROGRESS_ROW = PointLayout(FAMILIES, AGENTS, 3).offsets[INEQ]["box_progress"].start
"""The box's progress row among a time point's inequalities (:data:`jaxlift.constraints.FAMILIES`)."""
_W_SCALE = np.array([FORCE_SCALE] * 3 + [MOMENT_SCALE] * 3)


def _mask(free: slice, n: int):
    """(n,) bool: True on the joints of ``free``."""
    return (jnp.arange(n) >= free.start) & (jnp.arange(n) < free.stop)


def _pad_rows(z, free: slice, n: int):
    """(n, k) rows of a chain's joints from ``z`` (n_free, k) of its moved ones, zero elsewhere."""
    parts = [jnp.zeros((free.start, z.shape[1]))] if free.start else []
    parts.append(z)
    if free.stop < n:
        parts.append(jnp.zeros((n - free.stop, z.shape[1])))
    return jnp.concatenate(parts, axis=0) if len(parts) > 1 else z


@dataclasses.dataclass(frozen=True)
class ProblemConfig:
    """Static settings of the NLP (one compiled solver per distinct config).

    The defaults are chosen so that a solved lift holds between its time points too (its
    :class:`~jaxlift.certify.Certificate`): 9 control points, 13 time points, speed limits and
    a 10 % torque margin; the objective ``human_robot`` (``jaxlift.objectives``: the human's and the
    robot's torques over their limits), the one under which the paper's task gives a lift a
    biomechanist believes (``docs/paper/report.md``).  The paper's own NLP is
    ``ProblemConfig(n_ctrl=8, n_time=11, speed_limits=False, torque_margin=0.0,
    normalize_torques=False, robot_weight=0.0)``.

    n_ctrl: B-spline control points per DOF (default 9; the paper's 8 with 11 time points left
        the hand up to 4 mm from its grasp point between time points on the paper's task).
    agents_static_acceleration: also q̈ = 0 at both ends for the human and the robot (the box
        always has q̇ = q̈ = 0 there).  Default False: the agents start and end at rest (q̇ = 0)
        with one more free control point at each end, because with q̈ = 0 too the first and last
        samples pin the single free control point near each end and the flange equalities are
        over-determined there (measured: the violation stalls at ~1e-4 m).
    n_time: time points for dynamics, constraints and the trapezoidal rule.  Default 13
        (h = T/12, a sample every 0.1 s of the paper's lift; the B-spline's knots, at every
        sixth of T, are among them): with 9 control points the hand and flange equalities (3
        per agent per time point) against the agents' 7 free parameters per joint leave a
        feasible problem; more points need more control points (the paper's 8 with 11 points
        are feasible too: 6 free parameters per joint against 3 equalities per point).
    speed_limits: keep every agent joint within its speed limit ``qd_max`` (the robot's: the
        URDF's velocity limits; the human's: the model data) on the whole continuous profile, by
        bounds on the B-spline derivative's control points (:meth:`LiftProblem.speed`).  Default
        True; False leaves speeds free (as the paper, and databases written before these rows).
    torque_margin: the fraction of each torque limit the time points keep free, so that the torque
        stays within its limit between them too (the NLP holds τ at its time points only, and
        with the paper's objective the robot sits at its limits there: the torque passed them by
        4-7 % between points, at 11, 13 and 15 points alike).  Default 0.1: ``|τ| ≤ 0.9 ·
        limit`` at the time points.  0 holds the limits themselves (the paper's constraint ii).
    normalize_torques: divide each τ by its torque limit in the objective (default True, the
        ``human_robot`` objective's; False: the paper's raw N·m).
    robot_weight: weight of the robot's summed squared torques in the objective (default 1, the
        ``human_robot`` objective's; 0: the human's alone, as the paper).
    human_couple_limit, robot_couple_limit: bound on each component of a grasp couple, N·m.
    box_tilt: bound on the box's roll, pitch and yaw, rad (default 10°).
    toe_clearance: how far the box's near face stays in front of the feet, m.
    """

    n_ctrl: int = 9
    n_time: int = 13
    agents_static_acceleration: bool = False
    speed_limits: bool = True
    torque_margin: float = 0.1
    normalize_torques: bool = True
    robot_weight: float = 1.0
    human_couple_limit: float = 5.0
    robot_couple_limit: float = 10.0
    box_tilt: float = float(np.deg2rad(10.0))
    toe_clearance: float = 0.05

    def __post_init__(self):
        for name in ("n_ctrl", "n_time"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool):
                raise JaxliftError(f"{name} must be an integer, got {value!r}")
        if self.n_ctrl < 6:
            raise JaxliftError(f"n_ctrl must be at least 6 (static ends of the box), got {self.n_ctrl}")
        if self.n_time < 3:
            raise JaxliftError(f"n_time must be at least 3, got {self.n_time}")
        for name in ("agents_static_acceleration", "speed_limits", "normalize_torques"):
            if not isinstance(getattr(self, name), bool):
                raise JaxliftError(f"{name} must be true or false, got {getattr(self, name)!r}")
        margin = self.torque_margin
        if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 <= margin < 1.0:
            raise JaxliftError(f"torque_margin must be a number in [0, 1), got {self.torque_margin!r}")
        for name in ("robot_weight", "human_couple_limit", "robot_couple_limit", "box_tilt", "toe_clearance"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not np.isfinite(value):
                raise JaxliftError(f"{name} must be a finite number, got {value!r}")
            if value < 0 or (value == 0 and name != "robot_weight" and name != "toe_clearance"):
                raise JaxliftError(f"{name} must be positive, got {value}")


class LiftParams(NamedTuple):
    """The numbers of one task, as arrays (a pytree: stack them to batch tasks)."""

    human: Chain
    robot: Chain
    box: Chain
    box_start: jax.Array  # (3,) m
    box_goal: jax.Array  # (3,) m
    duration: jax.Array  # () s
    human_grasp: jax.Array  # (3,) in the box's last DH frame
    robot_grasp: jax.Array  # (3,)
    feet: jax.Array  # (3,) human floor position
    box_depth: jax.Array  # () m


class Profiles(NamedTuple):
    """Sampled trajectories at the ``n_time`` points: q, q̇, q̈ (n_time, n) per chain."""

    human: tuple
    robot: tuple
    box: tuple
    time: jax.Array


class Point(NamedTuple):
    """What :meth:`LiftProblem.pointwise` returns for one time point (sizes at the default chains
    and constraint families)."""

    residuals: jax.Array  # (17,) scaled objective residuals (human 10, robot 7: the actuated joints)
    physical_residuals: jax.Array  # (17,) the same in N·m·√s (or normalised units)
    eq: jax.Array  # (6,) the equality families' rows: hand − grasp point, flange − grasp point, m
    ineq: jax.Array  # (42,) the inequality families' rows, feasible when <= 0
    human_tau: jax.Array  # (13,)
    robot_tau: jax.Array  # (10,)
    box_residual: jax.Array  # (6,)
    robot_wrench: jax.Array  # (6,)


class Physics(NamedTuple):
    """What :meth:`LiftProblem.physics` finds at one instant (world frame, SI units)."""

    human_tau: jax.Array  # (13,) N·m (N for the hip's translations)
    hand: jax.Array  # (3,) the hand's position (DH frame 13), m
    robot_tau: jax.Array  # (10,)
    flange: jax.Array  # (3,) the flange's position (DH frame 10), m
    grasp_points: jax.Array  # (2, 3) the box's human and robot grasp points, m
    robot_wrench: jax.Array  # (6,) force N, couple N·m: the robot's on the box
    box_residual: jax.Array  # (6,) the box's generalized forces left unbalanced, N and N·m


class Evaluation(NamedTuple):
    """Everything the objective and constraints are made of, at one ``x``."""

    objective: jax.Array  # () scaled: sum(residuals²)
    residuals: jax.Array  # (n_time·k,) objective = sum of their squares
    objective_physical: jax.Array  # () unscaled: N²·m²·s, or s when normalised (objectives.physical_formula)
    eq: jax.Array  # (m_eq,)
    ineq: jax.Array  # (m_in,)  feasible when <= 0
    profiles: Profiles
    human_tau: jax.Array  # (n_time, 13)
    robot_tau: jax.Array  # (n_time, 10)
    box_residual: jax.Array  # (n_time, 6)
    human_wrench: jax.Array  # (n_time, 6) force, couple the hand applies on the box (world)
    robot_wrench: jax.Array  # (n_time, 6)


def make_params(task: LiftTask, overrides: dict | None = None) -> LiftParams:
    """The arrays of ``task``: its three chains, poses and grasp points.

    overrides: task fields (name → value) that replace ``task``'s, e.g. JAX tracers of the
    continuous ones: the params as a traceable function of task parameters, by the same code
    (:mod:`jaxlift.arrays`; :func:`jaxlift.sensitivity.params_of`).  The values are not
    validated — ``task`` is.
    """
    v = task.to_dict() if not overrides else {**task.to_dict(), **overrides}
    xp = namespace(v)
    human = models.human_arm(
        v["human_height"], v["human_mass"], v["human_sex"], position=v["human_position"], yaw=0.0
    )
    robot = models.sawyer(position=v["robot_position"], yaw=np.pi, pedestal_height=v["robot_base_height"])
    box = models.box(v["box_mass"], v["box_size"])
    # grasp points in the box's last DH frame: at zero rotation that frame is turned w.r.t. the world
    with jax.ensure_compile_time_eval():  # concrete for a concrete box, also inside a trace
        R0 = xp.asarray(forward_kinematics_compiled(box, np.zeros(box.n)))[-1, :3, :3]
    human_grasp, robot_grasp = grasp_points(xp.asarray(v["box_size"], dtype=float))
    return LiftParams(
        human=human,
        robot=robot,
        box=box,
        box_start=xp.asarray(v["box_start"], dtype=float),
        box_goal=xp.asarray(v["box_goal"], dtype=float),
        duration=xp.asarray(v["duration"], dtype=float),
        human_grasp=R0.T @ human_grasp,
        robot_grasp=R0.T @ robot_grasp,
        feet=xp.asarray(v["human_position"], dtype=float),
        box_depth=xp.asarray(v["box_size"][1], dtype=float),
    )


@functools.lru_cache
def problem_for(config: ProblemConfig) -> LiftProblem:
    """The :class:`LiftProblem` of ``config`` (the default chains and constraint families), built
    once (its B-spline bases) and shared by the solvers, the certificates, the exports and the
    database."""
    return LiftProblem(config)


def stack_params(params: list[LiftParams]) -> LiftParams:
    """Stack per-task params along a new leading axis (tasks must share chain structures)."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params)


class LiftProblem(Derivatives):
    """The NLP for a :class:`ProblemConfig`: pure functions of ``(x, params)``.

    Layout of ``x`` (:attr:`variables`: name → shape, in order; :attr:`slices`): ``[human
    (n_moved_h, n_free), robot (n_moved_r, n_free), box (6, n_free_box − 2), wrench (n_time, 6)]``,
    each block row-major; at the defaults 11 and 7 moved DOFs (the chains' ``free`` joints).

    agents: the chains' :class:`~jaxlift.models.chain.Agent` descriptions (default
        :data:`AGENTS`, from the model data); the params' chains must have the same joints and
        roles.  The box must be :func:`jaxlift.models.box`'s (six DOFs, closed-form dynamics).
    families: the per-time-point constraint families (default
        :data:`jaxlift.constraints.FAMILIES`); offsets, counts and labels follow from them
        (:attr:`layout`).
    """

    def __init__(
        self,
        config: ProblemConfig = ProblemConfig(),
        agents: Agents = AGENTS,
        families: tuple[Family, ...] = FAMILIES,
    ):
        if agents.box.n_free != 6 or agents.box.n != 6:
            box = agents.box
            raise JaxliftError(f"the box must have six DOFs, all moved; got {box.n_free} of {box.n}")
        self.config = config
        self.agents = agents
        self.wrench_scale = _W_SCALE  # x's wrench entries → N, N·m
        self.human, self.robot, self.box = agents
        b = basis(config.n_ctrl, config.n_time)
        S = static_map(config.n_ctrl, zero_acceleration=config.agents_static_acceleration)
        S_box = static_map(config.n_ctrl)
        self.static, self.static_box = S, S_box  # control points = S z of the free parameters z
        self.n_free = S.shape[1]
        self.n_free_box = S_box.shape[1]
        self.agent_basis = tuple(jnp.asarray(m @ S) for m in (b.B0, b.B1, b.B2))
        self.box_basis = tuple(jnp.asarray(m @ S_box) for m in (b.B0, b.B1, b.B2))
        self.weights = jnp.asarray(b.weights)
        self.s = b.s
        nf, nb = self.n_free, self.n_free_box
        self.n_moved = (self.human.n_free, self.robot.n_free, self.box.n_free)  # DOFs x moves
        self.n_agent = self.human.n_free + self.robot.n_free
        self.variables = {
            "human": (self.human.n_free, nf),
            "robot": (self.robot.n_free, nf),
            "box": (self.box.n_free, nb - 2),
            "wrench": (config.n_time, 6),
        }
        self.sizes = {k: int(np.prod(shape)) for k, shape in self.variables.items()}
        self.n_variables = sum(self.sizes.values())
        offsets = np.cumsum([0] + list(self.sizes.values()))
        self.slices = {k: slice(int(offsets[i]), int(offsets[i + 1])) for i, k in enumerate(self.sizes)}
        nt = config.n_time
        # a family that the static ends make identically 0 (the box's progress: q̇ = 0) is left
        # out at t = 0 and T: always active with a zero gradient, its slack goes to 0 and its
        # multiplier to ~1e11, which skews the solver's scaled KKT test (it passed points with
        # ‖∇L‖ ~ 0.1, since it divides by the mean multiplier)
        self.layout = PointLayout(families, agents, nt)
        self.n_eq_per_time = self.layout.n_per_time[EQ]
        self.n_eq = int(self.layout.rows[EQ].size)
        self.eq_rows = None if self.n_eq == self.n_eq_per_time * nt else self.layout.rows[EQ]
        self.n_ineq_per_time = self.layout.n_per_time[INEQ]
        self.ineq_rows = self.layout.rows[INEQ]
        self.n_point_ineq = int(self.ineq_rows.size)
        # the block values Y of a time point (the derivatives' chain rule): name → slice
        n_h, n_r = self.human.n_actuated, self.robot.n_actuated
        cuts = np.cumsum([0, n_h, 3, n_r, 3, 6, 6, 6, 6])
        self.y_slices = {
            k: slice(int(cuts[i]), int(cuts[i + 1]))
            for i, k in enumerate(("tau_h", "hand", "tau_r", "flange", "points", "w_r", "qb", "qbd"))
        }
        self.n_y = int(cuts[-1])
        # joint speeds: q̇ = (D P)·N₂(s) / T with D P the derivative's control points; the rows of
        # D S that static ends leave identically zero are dropped
        D = derivative_map(config.n_ctrl) @ S
        self.speed_map = D[np.abs(D).sum(axis=1) > 1e-12]  # (n_speed_points, n_free)
        self.n_speed = 2 * self.n_agent * self.speed_map.shape[0] if config.speed_limits else 0
        self.n_ineq = self.n_point_ineq + self.n_speed

    def _check_params(self, params: LiftParams) -> None:
        """Raise unless the params' chains have this problem's joints and roles."""
        for who in ("human", "robot", "box"):
            chain, agent = getattr(params, who), getattr(self.agents, who)
            if (chain.joint_names, chain.joint_roles) != (agent.joint_names, agent.joint_roles):
                raise JaxliftError(f"params.{who} ({chain.name!r}) is not the problem's {agent.name!r}")

    def constraint_labels(self) -> tuple[list[str], list[str]]:
        """A label per row of ``(eq, ineq)`` in the NLP's order: ``t{k}/{family}[{row}]`` for the
        per-time-point families, then ``joint_speed±[{joint}/{k}]`` for the speed rows (control
        point k of the joint's velocity profile)."""
        eq, ineq = self.layout.labels(EQ), self.layout.labels(INEQ)
        if self.config.speed_limits:
            joints = [*self.human.joint_names[self.human.free], *self.robot.joint_names[self.robot.free]]
            k = self.speed_map.shape[0]
            ineq += [f"joint_speed{s}[{j}/{i}]" for s in "+-" for j in joints for i in range(k)]
        return eq, ineq

    def constraint_table(self) -> list[dict]:
        """One entry per constraint family, speed rows included: name, kind, rows per time point,
        rows in the NLP, scale, meaning (the declarations of :data:`jaxlift.constraints.FAMILIES`)."""
        table = self.layout.table()
        if self.config.speed_limits:
            table.append(dict(
                name="joint_speed", kind=INEQ, per_time=0, rows=self.n_speed, scale="per qd_max",
                meaning="|q̇| ≤ qd_max on the whole profile: the velocity's B-spline control points, ± rows",
            ))
        return table

    # ---------------------------------------------------------------- variables <-> profiles
    def unpack(self, x, params: LiftParams):
        """Free profile parameters (n_dof, n_free) of each chain and the human wrench (n_time, 6)."""
        zh, zr, zb_inner, w = (x[self.slices[k]].reshape(shape) for k, shape in self.variables.items())
        start = jnp.concatenate([params.box_start, jnp.zeros(3)])
        goal = jnp.concatenate([params.box_goal, jnp.zeros(3)])
        zb = jnp.concatenate([start[:, None], zb_inner, goal[:, None]], axis=1)
        zh_full = _pad_rows(zh, self.human.free, self.human.n)
        zr_full = _pad_rows(zr, self.robot.free, self.robot.n)
        wrench = jnp.concatenate([w[:, :3] * FORCE_SCALE, w[:, 3:] * MOMENT_SCALE], axis=1)
        return zh_full, zr_full, zb, wrench

    def pack(self, zh_full, zr_full, zb, wrench):
        """Inverse of :meth:`unpack` (the box's end columns are dropped)."""
        w = jnp.concatenate([wrench[:, :3] / FORCE_SCALE, wrench[:, 3:] / MOMENT_SCALE], axis=1)
        zh, zr = zh_full[self.human.free], zr_full[self.robot.free]
        return jnp.concatenate([zh.ravel(), zr.ravel(), zb[:, 1:-1].ravel(), w.ravel()])

    def profile(self, z, duration, box: bool = False):
        """(q, q̇, q̈), each (n_time, n_dof), from free parameters ``z`` (n_dof, n_free) of an
        agent (or of the box, ``box=True``)."""
        B0, B1, B2 = self.box_basis if box else self.agent_basis
        return (B0 @ z.T, B1 @ z.T / duration, B2 @ z.T / duration**2)

    def sample(self, x, params: LiftParams, times):
        """The B-spline profiles of ``x`` at any ``times`` (k,) in [0, T], s: ``((q, q̇, q̈) of
        the human (k, 13), of the robot (k, 10), of the box (k, 6))`` in rad, m and their rates
        (NumPy; for pictures and exported trajectories — the NLP samples its own ``n_time``)."""
        T = float(params.duration)
        B = basis_at(self.config.n_ctrl, np.clip(np.asarray(times, dtype=float) / T, 0.0, 1.0))
        S = static_map(self.config.n_ctrl, zero_acceleration=self.config.agents_static_acceleration)
        S_box = static_map(self.config.n_ctrl)
        zh, zr, zb, _ = (np.asarray(a) for a in self.unpack(jnp.asarray(x), params))
        out = []
        for z, M in ((zh, S), (zr, S), (zb, S_box)):
            B0, B1, B2 = (b @ M for b in B)
            out.append((B0 @ z.T, B1 @ z.T / T, B2 @ z.T / T**2))
        return tuple(out)

    def control_points(self, x, params: LiftParams):
        """The B-spline control points of ``x``: ``(human (13, n_ctrl), robot (10, n_ctrl), box (6,
        n_ctrl))`` in rad or m, every DOF of each chain (the fixed ones included).  With
        :meth:`knots` they define each joint profile on [0, T] (a clamped cubic B-spline,
        :mod:`jaxlift.bspline`): what a reader needs to evaluate the motion anywhere (NumPy)."""
        zh, zr, zb, _ = (np.asarray(a) for a in self.unpack(jnp.asarray(x), params))
        return zh @ self.static.T, zr @ self.static.T, zb @ self.static_box.T

    def knots(self, duration) -> np.ndarray:
        """The clamped cubic knot vector (n_ctrl + 4,) of every profile, in s, for a lift of
        ``duration`` s."""
        return clamped_knots(self.config.n_ctrl) * float(duration)

    def bounds(self, params: LiftParams):
        """Lower and upper bounds (n_variables,) on ``x`` (joint limits, box tilt, couples)."""
        nf, cfg = self.n_free, self.config
        inf = 1e20
        h, r = self.human.free, self.robot.free
        h_lo = np.repeat(np.asarray(params.human.q_lower)[h], nf)
        h_hi = np.repeat(np.asarray(params.human.q_upper)[h], nf)
        r_lo = np.repeat(np.asarray(params.robot.q_lower)[r], nf)
        r_hi = np.repeat(np.asarray(params.robot.q_upper)[r], nf)
        b_lim = np.array([inf, inf, inf, cfg.box_tilt, cfg.box_tilt, cfg.box_tilt])
        b_lo = np.repeat(-b_lim, self.n_free_box - 2)
        b_hi = np.repeat(b_lim, self.n_free_box - 2)
        w_lim = np.array([10.0] * 3 + [cfg.human_couple_limit / MOMENT_SCALE] * 3)
        w_lo = np.tile(-w_lim, cfg.n_time)
        w_hi = np.tile(w_lim, cfg.n_time)
        return np.concatenate([h_lo, r_lo, b_lo, w_lo]), np.concatenate([h_hi, r_hi, b_hi, w_hi])

    def _speed_jacobian(self, params: LiftParams):
        """(n_speed / 2, n_variables): the agents' derivative control points over their speed
        limits, ``(D S z_j) / (T · qd_max_j)`` per agent DOF j that the variables move, as a
        linear map of ``x`` (a DOF without a limit, ``qd_max = inf``, has rows of zeros)."""
        T = params.duration
        inverse = jnp.concatenate(
            [1.0 / params.human.qd_max[self.human.free], 1.0 / params.robot.qd_max[self.robot.free]]
        ) / T
        M = jnp.asarray(self.speed_map)
        blocks = jnp.kron(jnp.diag(inverse), M)  # (n_agent · n_speed_points, n_agent · n_free)
        agents = self.sizes["human"] + self.sizes["robot"]
        return jnp.pad(blocks, [(0, 0), (0, self.n_variables - agents)])

    def speed(self, x, params: LiftParams):
        """The speed-limit rows (n_speed,), feasible when ≤ 0: ``±v / qd_max − 1`` for every
        control point ``v`` of each agent joint's velocity profile (rad/s or m/s), human first,
        then the robot, in the order of ``x``; positive rows first.  The convex-hull property of
        the B-spline makes ``|q̇(t)| ≤ qd_max`` hold at every ``t`` when they do."""
        return self._speed_linear(x, params)[0]

    def _speed_linear(self, x, params: LiftParams):
        """:meth:`speed` and its (constant) Jacobian (n_speed, n_variables)."""
        if not self.config.speed_limits:
            return jnp.zeros(0, x.dtype), jnp.zeros((0, self.n_variables), x.dtype)
        K = self._speed_jacobian(params)
        v = K @ x
        return jnp.concatenate([v - 1.0, -v - 1.0]), jnp.concatenate([K, -K])

    # ---------------------------------------------------------------- physics
    def lift(self, x, params: LiftParams):
        """The per-time-point inputs ``U`` (n_time, n_point_inputs) of :meth:`pointwise`: the
        human's, robot's and box's q, q̇, q̈ and the human wrench in physical units.  Linear in
        ``x`` (its Jacobian is the B-spline basis, the chain rule of :meth:`linearize`)."""
        self._check_params(params)
        zh, zr, zb, w_h = self.unpack(x, params)
        T = params.duration
        parts = [*self.profile(zh, T), *self.profile(zr, T), *self.profile(zb, T, box=True), w_h]
        return jnp.concatenate(parts, axis=1)

    @staticmethod
    def _split_inputs(u, params: LiftParams, axis: int = 0):
        """(qh, qhd, qhdd, qr, qrd, qrdd, qb, qbd, qbdd, w) from inputs laid out as :meth:`lift`."""
        nh, nr, nb = params.human.n, params.robot.n, params.box.n
        cuts = np.cumsum([nh, nh, nh, nr, nr, nr, nb, nb, nb])
        return jnp.split(u, cuts, axis=axis)

    @staticmethod
    def _box(params: LiftParams, qb, qbd, qbdd, w):
        """The box at one time point: its grasp points (2, 3) and the robot wrench (6,: force N,
        couple N·m; world frame, on the box) that balances its Newton-Euler equations against the
        human wrench ``w`` (6,) — in closed form.  The box chain (:func:`jaxlift.models.box`) is
        three prismatic joints, then three revolute ones whose axes pass through the box centre,
        all mass on the last link at that centre: with the world axes ``z_i`` the joints move
        along or about, the centre's acceleration is ``a = Σ_prismatic z_i q̈_i``, the angular
        velocity ``ω = Σ_revolute z_i q̇_i`` and ``α = Σ_revolute (z_i q̈_i + ω_<i × z_i q̇_i)``;
        the grasps must supply ``F = m (a − g)`` and, about the centre, ``N = I α + ω × I ω``.
        (The residual of the box's generalized forces by the chain's recursive dynamics is
        :meth:`_box_residual`'s, a check of this.)"""
        box = params.box
        transforms = joint_transforms(box, qb)
        frame = jnp.asarray(box.base, qb.dtype)
        frames = [frame]
        # forward_kinematics unrolled (six joints): the same bits, and the box's Hessian block
        # costs 0.73 ms instead of 0.91 with the scan (11 time points, scratch boxfk.py)
        for k in range(box.n):
            frame = frame @ transforms[k]
            frames.append(frame)
        axes = jnp.stack([F[:3, 2] for F in frames[:-1]])  # joint k moves along / about frame k-1's z
        centre, R = frames[-1][:3, 3], frames[-1][:3, :3]
        spin = axes[3:] * qbd[3:, None]  # each revolute joint's share of ω (3, 3)
        omega = jnp.sum(spin, axis=0)
        before = jnp.cumsum(spin, axis=0) - spin  # ω of the frame each revolute joint turns
        alpha = axes[3:].T @ qbdd[3:] + jnp.sum(jnp.cross(before, spin), axis=0)
        inertia = R @ box.inertia[-1] @ R.T
        force = box.mass[-1] * (axes[:3].T @ qbdd[:3] - jnp.asarray(GRAVITY, qb.dtype))
        moment = inertia @ alpha + jnp.cross(omega, inertia @ omega)
        points = jnp.stack([params.human_grasp, params.robot_grasp]) @ R.T + centre
        f_r = force - w[:3]
        n_r = moment - w[3:] - jnp.cross(points[0] - centre, w[:3]) - jnp.cross(points[1] - centre, f_r)
        return points, jnp.concatenate([f_r, n_r])

    @staticmethod
    def _box_residual(params: LiftParams, qb, qbd, qbdd, points, w, w_r):
        """The box's generalized forces (6,) by its chain's recursive dynamics less those of the
        wrenches ``w`` at ``points[0]`` and ``w_r`` at ``points[1]``: zero (to rounding) when
        :meth:`_box`'s closed-form Newton-Euler agrees with the chain."""
        box = params.box
        tau, frames = inverse_dynamics_with_frames(box, qb, qbd, qbdd)

        def generalized(point, wrench):
            Jp, Jw = geometric_jacobian(box, frames, point, -1)
            return Jp.T @ wrench[:3] + Jw.T @ wrench[3:]

        return tau - generalized(points[0], w) - generalized(points[1], w_r)

    @staticmethod
    def _agent(chain: Chain, q, qd, qdd, wrench):
        """An agent's joint torques (n,) and tip position (3,) while it applies ``wrench`` (force,
        couple; world frame) on the box; one pass of the kinematics serves both."""
        on_agent = Wrench(-wrench[:3], -wrench[3:], jnp.zeros(3))
        tau, frames = inverse_dynamics_with_frames(chain, q, qd, qdd, gravity=GRAVITY, wrench=on_agent)
        return tau, frames[-1, :3, 3]

    @staticmethod
    def _agent_power(chain: Chain, q, qd, qdd, wrench, tau_weights, tip_weights):
        """``tau_weights · τ + tip_weights · tip`` of :meth:`_agent`, by
        :func:`~jaxlift.dynamics.weighted_inverse_dynamics` (cheaper to differentiate twice)."""
        on_agent = Wrench(-wrench[:3], -wrench[3:], jnp.zeros(3))
        power, frames = weighted_inverse_dynamics(
            chain, q, qd, qdd, tau_weights, gravity=GRAVITY, wrench=on_agent
        )
        return power + tip_weights @ frames[-1, :3, 3]

    def _outputs(self, tau_hp, hand, tau_rp, flange, points, w_r, qb, qbd, sqrt_weight, params: LiftParams):
        """``(residuals, physical_residuals, eq, ineq)`` at one time point from the physics (the
        constraint rows: :attr:`layout`'s families, in order): all affine in the human's and robot's
        actuated torques, the tips, the grasp points, the robot wrench and the box's q, q̇
        (:meth:`linearize` relies on it)."""
        cfg = self.config
        human, robot = params.human, params.robot
        T = params.duration

        # objective residuals (scaled by the reference value of the module docstring)
        h_limit = jnp.maximum(jnp.abs(human.tau_min), jnp.abs(human.tau_max))[human.actuated]
        r_limit = robot.tau_max[robot.actuated]
        h_scale = h_limit if cfg.normalize_torques else jnp.ones_like(h_limit)
        r_scale = r_limit if cfg.normalize_torques else jnp.ones_like(r_limit)
        reference = T * (
            jnp.sum((0.5 * h_limit / h_scale) ** 2)
            + cfg.robot_weight * jnp.sum((0.5 * r_limit / r_scale) ** 2)
        )
        physical = sqrt_weight * jnp.concatenate(
            [tau_hp / h_scale, jnp.sqrt(cfg.robot_weight) * tau_rp / r_scale]
        )

        p = PointValues(tau_hp, hand, tau_rp, flange, points, w_r, qb, qbd, params, cfg)
        eq, ineq = self.layout.evaluate(EQ, p), self.layout.evaluate(INEQ, p)
        return physical / jnp.sqrt(reference), physical, eq, ineq

    @classmethod
    def physics(cls, u, params: LiftParams, robot_wrench=None) -> Physics:
        """The physics at one instant from its inputs ``u`` (laid out as :meth:`lift`'s rows: the
        chains' q, q̇, q̈ and the human wrench).  ``robot_wrench`` (6,): the robot's wrench on
        the box; default None: the one that balances the box's Newton-Euler equations (the
        NLP's definition, :meth:`_box`), so that ``box_residual`` vanishes to rounding."""
        qh, qhd, qhdd, qr, qrd, qrdd, qb, qbd, qbdd, w = cls._split_inputs(u, params)
        # the box: grasp points, and the robot wrench that balances its Newton-Euler equations
        points, w_r = cls._box(params, qb, qbd, qbdd, w)
        if robot_wrench is not None:
            w_r = robot_wrench
        box_residual = cls._box_residual(params, qb, qbd, qbdd, points, w, w_r)
        tau_h, hand = cls._agent(params.human, qh, qhd, qhdd, w)
        tau_r, flange = cls._agent(params.robot, qr, qrd, qrdd, w_r)
        return Physics(tau_h, hand, tau_r, flange, points, w_r, box_residual)

    def pointwise(self, u, sqrt_weight, params: LiftParams) -> Point:
        """Everything at one time point from its inputs ``u`` (:meth:`lift`); ``sqrt_weight`` is
        √(T·w_t) of the trapezoidal rule (the objective residuals carry it)."""
        qb, qbd = self._split_inputs(u, params)[6:8]
        tau_h, hand, tau_r, flange, points, w_r, box_residual = self.physics(u, params)
        residuals, physical, eq, ineq = self._outputs(
            tau_h[self.human.actuated], hand, tau_r[self.robot.actuated], flange, points, w_r, qb, qbd,
            sqrt_weight, params,
        )
        return Point(
            residuals=residuals,
            physical_residuals=physical,
            eq=eq,
            ineq=ineq,
            human_tau=tau_h,
            robot_tau=tau_r,
            box_residual=box_residual,
            robot_wrench=w_r,
        )

    def _eq_rows(self, rows):
        """The NLP's equality rows of all time points' (time-major) ``rows``."""
        return rows if self.eq_rows is None else rows[self.eq_rows]

    def _sqrt_weights(self, params: LiftParams):
        return jnp.sqrt(params.duration * self.weights)

    def evaluate(self, x, params: LiftParams) -> Evaluation:
        """Objective, constraints and the physics behind them at ``x`` for one task."""
        U = self.lift(x, params)
        pts = jax.vmap(lambda u, s: self.pointwise(u, s, params))(U, self._sqrt_weights(params))
        parts = self._split_inputs(U, params, axis=1)
        residuals = pts.residuals.ravel()
        return Evaluation(
            objective=jnp.sum(residuals**2),
            residuals=residuals,
            objective_physical=jnp.sum(pts.physical_residuals**2),
            eq=self._eq_rows(pts.eq.ravel()),
            ineq=jnp.concatenate([pts.ineq.ravel()[self.ineq_rows], self.speed(x, params)]),
            profiles=Profiles(
                tuple(parts[0:3]), tuple(parts[3:6]), tuple(parts[6:9]), params.duration * jnp.asarray(self.s)
            ),
            human_tau=pts.human_tau,
            robot_tau=pts.robot_tau,
            box_residual=pts.box_residual,
            human_wrench=parts[9],
            robot_wrench=pts.robot_wrench,
        )

    # ---------------------------------------------------------------- what solvers call
    def functions(self, params: LiftParams):
        """``(f, c_eq, c_in)`` of ``x`` alone for a solver; the variable bounds are separate
        (:meth:`bounds`)."""

        def f(x):
            return self.evaluate(x, params).objective

        def c_eq(x):
            return self.evaluate(x, params).eq

        def c_in(x):
            return self.evaluate(x, params).ineq

        return f, c_eq, c_in

    def initial_guess(self, params: LiftParams, *, ik_iterations: int = 100):
        """A default starting point: inverse kinematics of hand and flange onto the box's start
        and goal grasp points (damped least-squares steps clipped to the joint limits, from a
        lifting posture / the Sawyer's neutral pose; zero for other chains), interpolated linearly
        in between; the box on the straight line from start to goal; the human carrying half the
        box's weight."""
        nf = self.n_free
        box = params.box
        R0 = forward_kinematics(box, jnp.zeros(box.n))[-1, :3, :3]

        def grasp_point(centre, local):
            return centre + R0 @ local

        human, robot = params.human, params.robot
        h_nominal = jnp.zeros(human.n)
        if self.human == models.HUMAN_ARM:
            h_nominal = h_nominal.at[jnp.array([4, 7, 9])].set(jnp.deg2rad(jnp.array([20.0, 30.0, 30.0])))
        r_nominal = jnp.zeros(robot.n)
        if self.robot == models.SAWYER:
            r_nominal = jnp.concatenate([jnp.zeros(3), jnp.array([0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161])])
        h_free = _mask(self.human.free, human.n)
        r_free = _mask(self.robot.free, robot.n)

        def solve_ik(chain, nominal, free, target):
            lo = jnp.where(free, chain.q_lower, 0.0)
            hi = jnp.where(free, chain.q_upper, 0.0)

            def step(_, q):
                frames = forward_kinematics(chain, q)
                tip = frames[-1, :3, 3]
                J = geometric_jacobian(chain, frames, tip, -1)[0] * free
                dq = J.T @ jnp.linalg.solve(J @ J.T + 1e-4 * jnp.eye(3), target - tip)
                return jnp.clip(q + dq, lo, hi)

            return jax.lax.fori_loop(0, ik_iterations, step, jnp.clip(nominal, lo, hi))

        ends = []
        for centre in (params.box_start, params.box_goal):
            qh = solve_ik(human, h_nominal, h_free, grasp_point(centre, params.human_grasp))
            qr = solve_ik(robot, r_nominal, r_free, grasp_point(centre, params.robot_grasp))
            ends.append((qh, qr))

        def interpolate(a, b, n=nf):
            frac = jnp.linspace(0.0, 1.0, n)
            return a[:, None] * (1 - frac) + b[:, None] * frac

        zh = interpolate(ends[0][0], ends[1][0])
        zr = interpolate(ends[0][1], ends[1][1])
        start = jnp.concatenate([params.box_start, jnp.zeros(3)])
        goal = jnp.concatenate([params.box_goal, jnp.zeros(3)])
        zb = interpolate(start, goal, self.n_free_box)
        weight = box.mass[-1] * -GRAVITY[2]
        wrench = jnp.tile(jnp.array([0.0, 0.0, weight / 2, 0.0, 0.0, 0.0]), (self.config.n_time, 1))
        return self.pack(zh, zr, zb, wrench)

    def solver_functions(self):
        """The scaled NLP the solvers consume (:class:`jaxlift.solvers.nlp.NLP`): one :meth:`evaluate`
        serves the objective, its residuals and both constraint sets; :meth:`linearize` their
        Jacobians."""
        from jaxlift.solvers.nlp import NLP

        def combined(x, params):
            ev = self.evaluate(x, params)
            return ev.objective, ev.eq, ev.ineq, ev.residuals

        # Each function jitted: a solver calls them at several places of its program (the first
        # iterate, the step, the line search), and JAX traces a jitted function once per argument
        # shapes, where it would trace a plain one at every call (seconds each for the Jacobians
        # and the Hessian).  XLA inlines them when it compiles the solver's program.
        return NLP(
            objective=jax.jit(lambda x, p: self.evaluate(x, p).objective),
            eq=jax.jit(lambda x, p: self.evaluate(x, p).eq),
            ineq=jax.jit(lambda x, p: self.evaluate(x, p).ineq),
            residuals=jax.jit(lambda x, p: self.evaluate(x, p).residuals),
            combined=jax.jit(combined),
            linearize=jax.jit(self.linearize),
            lagrangian_hessian=jax.jit(self.lagrangian_hessian),
            linearize_with_parts=jax.jit(self.linearize_with_jacobians),
            newton_matrix=jax.jit(
                lambda x, sigma, lam_eq, lam_in, d, p, parts: self.lagrangian_hessian(
                    x, sigma, lam_eq, lam_in, p, parts, ineq_weights=d
                )
            ),
        )

    def counts(self) -> dict:
        """Our counts of design variables and nonlinear constraints beside the paper's."""
        return {
            "n_variables": self.n_variables,
            "n_constraints": self.n_eq + self.n_ineq,
            "n_equality": self.n_eq,
            "n_inequality": self.n_ineq,
            "n_speed": self.n_speed,
            "paper_n_variables": PAPER_COUNTS["n_variables"],
            "paper_n_constraints": PAPER_COUNTS["n_constraints"],
        }
