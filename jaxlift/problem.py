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
from jaxlift.dynamics import (
    GRAVITY,
    Wrench,
    inverse_dynamics_with_frames,
    velocity_hessian,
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
HUMAN_PHYSICAL = slice(3, 13)
ROBOT_ARM = slice(3, 10)
PAPER_COUNTS = {"n_variables": 224, "n_constraints": 894}
PROGRESS_ROW = 40  # the box's progress row among a time point's inequalities (_outputs)
HUMAN_FREE = slice(2, 13)  # the human DOFs the variables move: global_z and the 10 physical joints
_N_HUMAN, _N_ROBOT, _N_BOX = 11, 7, 6  # DOFs the variables move (the robot's: ROBOT_ARM)
_N_AGENT = _N_HUMAN + _N_ROBOT
_W_SCALE = np.array([FORCE_SCALE] * 3 + [MOMENT_SCALE] * 3)


def _jacobian(f, *args, rows: slice = slice(None)):
    """``f(*args)`` (a vector) and its Jacobians w.r.t. each of ``args``, by reverse mode (each
    block of :meth:`LiftProblem.pointwise` has fewer outputs than inputs); only the rows
    ``rows`` are computed, the others are zero."""
    y, pullback = jax.vjp(f, *args)
    n = y.shape[0]
    start, stop, _ = rows.indices(n)
    Js = jax.vmap(pullback)(jnp.eye(n, dtype=y.dtype)[start:stop])
    return y, tuple(jnp.pad(J, [(start, n - stop)] + [(0, 0)] * (J.ndim - 1)) for J in Js)


def _block_hessian(f, P, w, K=None):
    """Hessian of a block's scalar ``f(P, w)`` w.r.t. (P (3, n): q, q̇, q̈; w (6,): a wrench), as
    ``(H_PP (3, n, 3, n), H_Pw (3, n, 6), H_ww (6, 6))``, for ``f`` of the form of a weighted
    inverse dynamics: ``f = ½ q̇ᵀ K(q) q̇ + l(q) q̇ + h(q, q̈, w)`` with ``h`` linear in (q̈, w)
    jointly (τ = M(q) q̈ + c(q, q̇) + g(q) + J(q)ᵀ w, c quadratic in q̇; tips and grasp points
    depend on q alone).  So the second derivatives vanish among (q̈, w) and between q̇ and (q̈, w);
    the rows of q come from Hessian-vector products along them (forward over reverse, one batch),
    and ``K = ∂²f/∂q̇²`` (n, n) is taken as given (the agents':
    :func:`~jaxlift.dynamics.velocity_hessian`) or else from n more products along q̇."""
    m = P.shape[1]
    n_P = P.size
    n = n_P + w.shape[0]

    def scalar(v):
        return f(v[:n_P].reshape(P.shape), v[n_P:])

    v = jnp.concatenate([P.ravel(), w])
    eye = jnp.eye(n, dtype=v.dtype)
    directions = m if K is not None else 2 * m
    hvp = jax.vmap(lambda e: jax.jvp(jax.grad(scalar), (v,), (e,))[1])(eye[:directions])  # H[q (, q̇), :]
    rows = hvp[:m]  # H[q, :] (m, n)
    if K is None:
        K = hvp[m:, m : 2 * m]
    zero = jnp.zeros((m, m), v.dtype)
    H_q = rows[:, :n_P].reshape(m, 3, m)
    H_PP = jnp.stack(  # (d, a, e, b): the rows of q̇ and q̈ are the transposed columns of q's, and K
        [H_q, jnp.stack([H_q[:, 1].T, K, zero], axis=1), jnp.stack([H_q[:, 2].T, zero, zero], axis=1)]
    )
    H_Pw = jnp.stack([rows[:, n_P:], jnp.zeros((m, n - n_P), v.dtype), jnp.zeros((m, n - n_P), v.dtype)])
    return H_PP, H_Pw, jnp.zeros((n - n_P, n - n_P), v.dtype)


def _pad_agent(X, who: str, axes):
    """Zero-pad the agent axes ``axes`` of ``X`` from the human's 11 or the robot's 7 DOFs to
    all 18 agent DOFs (human first)."""
    before, after = (0, _N_ROBOT) if who == "human" else (_N_HUMAN, 0)
    widths = [(before, after) if i in axes else (0, 0) for i in range(X.ndim)]
    return jnp.pad(X, widths)


# d(Y rows q_b, q̇_b) / d(box inputs (3, 6)): selections
_E_QB = np.zeros((2 * _N_BOX, 3, _N_BOX))
_E_QB[np.arange(6), 0, np.arange(6)] = 1.0
_E_QB[6 + np.arange(6), 1, np.arange(6)] = 1.0


class PointJacobians(NamedTuple):
    """What :meth:`LiftProblem.linearize_with_jacobians` finds at each time point and
    :meth:`LiftProblem.lagrangian_hessian` can reuse at the same ``x`` (leading axis: time
    points).  Y: (n_time, 47) the blocks' values; J_A (n_time, 47, 3, 18), J_B (n_time, 47, 3, 6),
    J_w (n_time, 47, 6): their Jacobians w.r.t. the reduced inputs; Jr_wr (n_time, 10, 6): the
    robot block's w.r.t. its wrench w_r."""

    Y: jax.Array
    J_A: jax.Array
    J_B: jax.Array
    J_w: jax.Array
    Jr_wr: jax.Array


class _PointHessian(NamedTuple):
    """Blocks of a per-time-point Hessian w.r.t. the reduced inputs (A: the agents' q, q̇, q̈
    (3, 18), B: the box's (3, 6), w: the human wrench (6,))."""

    AA: jax.Array  # (3, 18, 3, 18)
    AB: jax.Array  # (3, 18, 3, 6)
    Aw: jax.Array  # (3, 18, 6)
    BB: jax.Array  # (3, 6, 3, 6)
    Bw: jax.Array  # (3, 6, 6)
    ww: jax.Array  # (6, 6)


@dataclasses.dataclass(frozen=True)
class ProblemConfig:
    """Static settings of the NLP (one compiled solver per distinct config).

    The defaults are chosen so that a solved lift holds between its time points too (its
    :class:`~jaxlift.certify.Certificate`): 9 control points, 13 time points, speed limits and
    a 10 % torque margin.  The paper's own NLP is ``ProblemConfig(n_ctrl=8, n_time=11,
    speed_limits=False, torque_margin=0.0)``.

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
    normalize_torques: divide each τ by its torque limit in the objective (default False: the
        paper's raw N·m).
    robot_weight: weight of the robot's summed squared torques in the objective (default 0).
    human_couple_limit, robot_couple_limit: bound on each component of a grasp couple, N·m.
    box_tilt: bound on the box's roll, pitch and yaw, rad (default 10°).
    toe_clearance: how far the box's near face stays in front of the feet, m.
    """

    n_ctrl: int = 9
    n_time: int = 13
    agents_static_acceleration: bool = False
    speed_limits: bool = True
    torque_margin: float = 0.1
    normalize_torques: bool = False
    robot_weight: float = 0.0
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
    """What :meth:`LiftProblem.pointwise` returns for one time point."""

    residuals: jax.Array  # (17,) scaled objective residuals (human 10, robot 7)
    physical_residuals: jax.Array  # (17,) the same in N·m·√s (or normalised units)
    eq: jax.Array  # (6,) hand − grasp point, flange − grasp point, m
    ineq: jax.Array  # (42,) feasible when <= 0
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
    objective_physical: jax.Array  # () N²·m²·s (or normalised units)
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
    """The :class:`LiftProblem` of ``config``, built once (its B-spline bases) and shared by the
    solvers, the certificates, the exports and the database."""
    return LiftProblem(config)


def stack_params(params: list[LiftParams]) -> LiftParams:
    """Stack per-task params along a new leading axis (tasks must share chain structures)."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params)


class LiftProblem:
    """The NLP for a :class:`ProblemConfig`: pure functions of ``(x, params)``.

    Layout of ``x``: ``[human (11·n_free), robot (7·n_free), box (6·(n_free_box−2)),
    wrench (n_time·6)]``.
    """

    def __init__(self, config: ProblemConfig = ProblemConfig()):
        self.config = config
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
        self.sizes = {"human": 11 * nf, "robot": 7 * nf, "box": 6 * (nb - 2), "wrench": config.n_time * 6}
        self.n_variables = sum(self.sizes.values())
        offsets = np.cumsum([0] + list(self.sizes.values()))
        self.slices = {k: slice(int(offsets[i]), int(offsets[i + 1])) for i, k in enumerate(self.sizes)}
        nt = config.n_time
        self.n_eq = 6 * nt
        self.n_ineq_per_time = 20 + 14 + 6 + 2
        # the box's progress row (index 40 of a time point) is identically 0 at t = 0 and T (q̇ = 0
        # there): a constraint that is always active with a zero gradient.  Left in, its slack
        # goes to 0 and its multiplier to ~1e11, which skews the solver's scaled KKT test (it
        # passed points with ‖∇L‖ ~ 0.1, since it divides by the mean multiplier); so the NLP
        # leaves those two rows out.
        dropped = [PROGRESS_ROW, (nt - 1) * self.n_ineq_per_time + PROGRESS_ROW]
        self.ineq_rows = np.setdiff1d(np.arange(self.n_ineq_per_time * nt), dropped)
        self.n_point_ineq = int(self.ineq_rows.size)
        # joint speeds: q̇ = (D P)·N₂(s) / T with D P the derivative's control points; the rows of
        # D S that static ends leave identically zero are dropped
        D = derivative_map(config.n_ctrl) @ S
        self.speed_map = D[np.abs(D).sum(axis=1) > 1e-12]  # (n_speed_points, n_free)
        self.n_speed = 2 * _N_AGENT * self.speed_map.shape[0] if config.speed_limits else 0
        self.n_ineq = self.n_point_ineq + self.n_speed

    # ---------------------------------------------------------------- variables <-> profiles
    def unpack(self, x, params: LiftParams):
        """Free profile parameters (n_dof, n_free) of each chain and the human wrench (n_time, 6)."""
        nf = self.n_free
        zh = x[self.slices["human"]].reshape(11, nf)
        zr = x[self.slices["robot"]].reshape(7, nf)
        zb_inner = x[self.slices["box"]].reshape(6, self.n_free_box - 2)
        w = x[self.slices["wrench"]].reshape(self.config.n_time, 6)
        start = jnp.concatenate([params.box_start, jnp.zeros(3)])
        goal = jnp.concatenate([params.box_goal, jnp.zeros(3)])
        zb = jnp.concatenate([start[:, None], zb_inner, goal[:, None]], axis=1)
        zh_full = jnp.concatenate([jnp.zeros((2, nf)), zh], axis=0)
        zr_full = jnp.concatenate([jnp.zeros((3, nf)), zr], axis=0)
        wrench = jnp.concatenate([w[:, :3] * FORCE_SCALE, w[:, 3:] * MOMENT_SCALE], axis=1)
        return zh_full, zr_full, zb, wrench

    def pack(self, zh_full, zr_full, zb, wrench):
        """Inverse of :meth:`unpack` (the box's end columns are dropped)."""
        w = jnp.concatenate([wrench[:, :3] / FORCE_SCALE, wrench[:, 3:] / MOMENT_SCALE], axis=1)
        return jnp.concatenate([zh_full[2:].ravel(), zr_full[3:].ravel(), zb[:, 1:-1].ravel(), w.ravel()])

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
        h_lo = np.repeat(np.asarray(params.human.q_lower)[2:], nf)
        h_hi = np.repeat(np.asarray(params.human.q_upper)[2:], nf)
        r_lo = np.repeat(np.asarray(params.robot.q_lower)[3:], nf)
        r_hi = np.repeat(np.asarray(params.robot.q_upper)[3:], nf)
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
            [1.0 / params.human.qd_max[HUMAN_FREE], 1.0 / params.robot.qd_max[ROBOT_ARM]]
        ) / T
        M = jnp.asarray(self.speed_map)
        blocks = jnp.kron(jnp.diag(inverse), M)  # (18 · n_speed_points, 18 · n_free)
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
        """``(residuals, physical_residuals, eq, ineq)`` at one time point from the physics: all
        affine in the human's and robot's physical torques, the tips, the grasp points, the robot
        wrench and the box's q, q̇ (:meth:`linearize` relies on it)."""
        cfg = self.config
        human, robot = params.human, params.robot
        T = params.duration

        # objective residuals (scaled by the reference value of the module docstring)
        h_limit = jnp.maximum(jnp.abs(human.tau_min), jnp.abs(human.tau_max))[HUMAN_PHYSICAL]
        r_limit = robot.tau_max[ROBOT_ARM]
        h_scale = h_limit if cfg.normalize_torques else jnp.ones_like(h_limit)
        r_scale = r_limit if cfg.normalize_torques else jnp.ones_like(r_limit)
        reference = T * (
            jnp.sum((0.5 * h_limit / h_scale) ** 2)
            + cfg.robot_weight * jnp.sum((0.5 * r_limit / r_scale) ** 2)
        )
        physical = sqrt_weight * jnp.concatenate(
            [tau_hp / h_scale, jnp.sqrt(cfg.robot_weight) * tau_rp / r_scale]
        )

        # equalities: hand and flange on their grasp points (m)
        eq = jnp.concatenate([hand - points[0], flange - points[1]])

        # inequalities (<= 0)
        h_upper = human.tau_max[HUMAN_PHYSICAL]
        h_lower = human.tau_min[HUMAN_PHYSICAL]
        couple = w_r[3:] / cfg.robot_couple_limit
        path = params.box_goal - params.box_start
        length = jnp.linalg.norm(path)
        direction = path / jnp.maximum(length, 1e-9)
        speed_scale = jnp.maximum(length, 1e-3) / T
        progress = -(qbd[:3] @ direction) / speed_scale
        front = (params.feet[0] + cfg.toe_clearance) - (qb[0] - 0.5 * params.box_depth)
        ineq = jnp.concatenate(
            [
                (tau_hp - h_upper) / jnp.abs(h_upper) + cfg.torque_margin,
                (h_lower - tau_hp) / jnp.abs(h_lower) + cfg.torque_margin,
                (tau_rp - r_limit) / r_limit + cfg.torque_margin,
                (-r_limit - tau_rp) / r_limit + cfg.torque_margin,
                couple - 1.0,
                -couple - 1.0,
                progress[None],
                front[None],
            ]
        )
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
            tau_h[HUMAN_PHYSICAL], hand, tau_r[ROBOT_ARM], flange, points, w_r, qb, qbd, sqrt_weight, params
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
            eq=pts.eq.ravel(),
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

    # ---------------------------------------------------------------- derivatives
    # The chain rule of linearize / lagrangian_hessian.  Per time point, the *reduced inputs* are
    # A (3, 18): q, q̇, q̈ (rows) of the agents' DOFs that x moves (the human's 11, then the
    # robot's 7 arm joints), B (3, 6): the box's, and w (6,): the human wrench.  pointwise splits
    # into three blocks, each differentiated only w.r.t. its own inputs:
    #
    #   human (A_h (3, 11), w)   -> y_h = (τ_h physical (10), hand (3))
    #   box   (B, w)             -> y_b = (grasp points (6), robot wrench w_r (6))
    #   robot (A_r (3, 7), w_r)  -> y_r = (τ_r arm (7), flange (3))
    #
    # and the outputs (residuals, eq, ineq) are affine in Y = (y_h, y_r, y_b, q_b, q̇_b) (47,).
    # The Lagrangian's Hessian is then the exact Gauss-Newton part plus Σ ȳᵢ ∇² Yᵢ (ȳ = ∂L/∂Y),
    # block by block.  Each block is rigid-body dynamics: τ = M(q) q̈ + c(q, q̇) + g(q) + Jᵀ(q) w
    # with c quadratic in q̇, the tips and grasp points depend on q alone, w_r = G_r(q)⁻¹ (τ_box −
    # G_h(q) w) — so only q and q̇ need Hessian-vector products, and the rest vanishes
    # (_block_hessian).  The agents' ȳ · τ is evaluated by weighted_inverse_dynamics
    # (one recursion, no torques), and its q̇ block ∂²/∂q̇² in closed form (velocity_hessian), so
    # their products run along q only.  x maps to A and B through the B-spline bases, to w by a
    # scale.

    def _bases(self, params: LiftParams):
        """(n_time, 3, n_free) basis of the agents' and (n_time, 3, n_free_box − 2) of the box's
        interior parameters: ∂(q, q̇, q̈)[t] / ∂z."""
        T = params.duration
        agent = jnp.stack([B / T**d for d, B in enumerate(self.agent_basis)], 1)
        box = jnp.stack([B[:, 1:-1] / T**d for d, B in enumerate(self.box_basis)], 1)
        return agent, box

    def _blocks(self, u, params: LiftParams):
        """The three blocks of :meth:`pointwise` at inputs ``u`` as functions of their reduced
        inputs (the fixed DOFs are taken from ``u``), and those inputs."""
        qh, qhd, qhdd, qr, qrd, qrdd, qb, qbd, qbdd, w = self._split_inputs(u, params)
        Uh, Ur = jnp.stack([qh, qhd, qhdd]), jnp.stack([qr, qrd, qrdd])

        def human(Ah, w):
            tau, hand = self._agent(params.human, *Uh.at[:, HUMAN_FREE].set(Ah), w)
            return jnp.concatenate([tau[HUMAN_PHYSICAL], hand])

        def robot(Ar, w_r):
            tau, flange = self._agent(params.robot, *Ur.at[:, ROBOT_ARM].set(Ar), w_r)
            return jnp.concatenate([tau[ROBOT_ARM], flange])

        def box(B, w):
            points, w_r = self._box(params, *B, w)
            return jnp.concatenate([points.ravel(), w_r])

        return (human, Uh[:, HUMAN_FREE]), (robot, Ur[:, ROBOT_ARM]), (box, jnp.stack([qb, qbd, qbdd])), w

    def _agent_powers(self, u, params: LiftParams):
        """For the human and the robot, ``(power, velocity_hessian)``: ``power(A, wrench, y) = y ·
        human(A_h, w)`` (or ``robot(A_r, w_r)``) of :meth:`_blocks`, by :meth:`_agent_power`, and
        ``velocity_hessian(y)`` its ``∂²/∂q̇²`` over the block's DOFs (it depends on q alone, which
        is ``u``'s: :func:`~jaxlift.dynamics.velocity_hessian`)."""
        qh, qhd, qhdd, qr, qrd, qrdd, *_ = self._split_inputs(u, params)
        Uh, Ur = jnp.stack([qh, qhd, qhdd]), jnp.stack([qr, qrd, qrdd])

        def agent(chain, U, free, physical):
            def tau_weights(y):
                return jnp.zeros(chain.n, y.dtype).at[physical].set(y[:-3])

            def power(A, wrench, y):
                return self._agent_power(chain, *U.at[:, free].set(A), wrench, tau_weights(y), y[-3:])

            frames = forward_kinematics(chain, U[0])

            def velocity(y):
                return velocity_hessian(chain, frames, tau_weights(y))[free, free]

            return power, velocity

        return (
            agent(params.human, Uh, HUMAN_FREE, HUMAN_PHYSICAL),
            agent(params.robot, Ur, ROBOT_ARM, ROBOT_ARM),
        )

    def _flat_outputs(self, Y, sqrt_weight, params: LiftParams):
        """``(residuals, eq, ineq)`` from the block values ``Y`` (47,) of :meth:`_point_jacobians`."""
        tau_hp, hand, tau_rp, flange, points, w_r, qb, qbd = jnp.split(Y, np.cumsum([10, 3, 7, 3, 6, 6, 6]))
        residuals, _, eq, ineq = self._outputs(
            tau_hp, hand, tau_rp, flange, points.reshape(2, 3), w_r, qb, qbd, sqrt_weight, params
        )
        return residuals, eq, ineq

    def _point_jacobians(self, u, params: LiftParams, residual_rows_only: bool = False) -> PointJacobians:
        """:class:`PointJacobians` at one time point (no time axis).  ``residual_rows_only``: only
        the rows the residuals and ``w_r`` depend on (the torques, ``w_r``) are computed, the others
        are zero (what :meth:`_point_hessian` needs)."""
        (human, Ah), (robot, Ar), (box, B), w = self._blocks(u, params)
        only = residual_rows_only
        yh, (Jh_A, Jh_w) = _jacobian(human, Ah, w, rows=slice(0, 10) if only else slice(None))
        yb, (Jb_B, Jb_w) = _jacobian(box, B, w, rows=slice(6, 12) if only else slice(None))
        yr, (Jr_A, Jr_wr) = _jacobian(robot, Ar, yb[6:], rows=slice(0, 7) if only else slice(None))
        Jwr_B, Jwr_w = Jb_B[6:], Jb_w[6:]  # ∂w_r / ∂(B, w)
        zeros = jnp.zeros
        J_A = jnp.concatenate(
            [_pad_agent(Jh_A, "human", (2,)), _pad_agent(Jr_A, "robot", (2,)), zeros((24, 3, _N_AGENT))]
        )
        J_B = jnp.concatenate([zeros((13, 3, _N_BOX)), jnp.einsum("rc,cda->rda", Jr_wr, Jwr_B), Jb_B, _E_QB])
        J_w = jnp.concatenate([Jh_w, Jr_wr @ Jwr_w, Jb_w, zeros((12, 6))])
        Y = jnp.concatenate([yh, yr, yb, B[0], B[1]])
        return PointJacobians(Y, J_A, J_B, J_w, Jr_wr)

    def _point_linearize(self, u, sqrt_weight, params: LiftParams):
        """``(r, c, g)`` at one time point, for each its Jacobian blocks (m, 3, 18), (m, 3, 6),
        (m, 6) w.r.t. the reduced inputs, and the :class:`PointJacobians` they came from."""
        point = self._point_jacobians(u, params)
        values = self._flat_outputs(point.Y, sqrt_weight, params)
        L = jax.jacfwd(self._flat_outputs)(point.Y, sqrt_weight, params)  # constant: the outputs are affine
        blocks = tuple(
            (
                jnp.einsum("my,yda->mda", Lk, point.J_A),
                jnp.einsum("my,yda->mda", Lk, point.J_B),
                Lk @ point.J_w,
            )
            for Lk in L
        )
        return values, blocks, point

    def _point_hessian(
        self,
        u,
        sqrt_weight,
        sigma,
        lam_eq,
        lam_in,
        params: LiftParams,
        point: PointJacobians | None = None,
        ineq_weight=None,
    ) -> _PointHessian:
        """Hessian of σ Σ r² + λ_eqᵀ c + λ_inᵀ g at one time point w.r.t. the reduced inputs:
        Gauss-Newton 2σ J_rᵀ J_r (exact: r is linear in Y, c and g are affine) plus Σ ȳᵢ ∇² Yᵢ
        with ȳ = ∂L/∂Y, block by block (the robot's through w_r by the chain rule).  ``point``:
        the :class:`PointJacobians` at ``u`` if known (default: computed, the rows it needs).
        ``ineq_weight``: (n_ineq_per_time,) d, to add J_gᵀ diag(d) J_g (None: nothing)."""
        if point is None:
            point = self._point_jacobians(u, params, residual_rows_only=True)
        Y, J_A, J_B, J_w, Jr_wr = point
        (_, Ah), (_, Ar), (box, B), w = self._blocks(u, params)
        (human_power, human_velocity), (robot_power, robot_velocity) = self._agent_powers(u, params)

        def lagrangian(Y):
            r, c, g = self._flat_outputs(Y, sqrt_weight, params)
            return sigma * jnp.sum(r**2) + lam_eq @ c + lam_in @ g

        ybar = jax.grad(lagrangian)(Y)
        # the Gauss-Newton part Σ cᵢ ∇yᵢ ∇yᵢᵀ over the rows y of the residuals (c = 2σ) and, if
        # weighted, of the inequalities (c = d)
        L_r, _, L_g = jax.jacfwd(self._flat_outputs)(Y, sqrt_weight, params)
        c = jnp.full(L_r.shape[0], 2.0 * sigma, Y.dtype)
        if ineq_weight is not None:
            L_r, c = jnp.concatenate([L_r, L_g]), jnp.concatenate([c, ineq_weight])
        R_A, R_B = jnp.einsum("my,yda->mda", L_r, J_A), jnp.einsum("my,yda->mda", L_r, J_B)
        R_w = L_r @ J_w
        cR_A, cR_B = c[:, None, None] * R_A, c[:, None, None] * R_B
        gn = _PointHessian(
            AA=jnp.einsum("mda,meb->daeb", cR_A, R_A),
            AB=jnp.einsum("mda,meb->daeb", cR_A, R_B),
            Aw=jnp.einsum("mda,mc->dac", cR_A, R_w),
            BB=jnp.einsum("mda,meb->daeb", cR_B, R_B),
            Bw=jnp.einsum("mda,mc->dac", cR_B, R_w),
            ww=(c[:, None] * R_w).T @ R_w,
        )

        yh_bar, yr_bar, yb_bar = ybar[:13], ybar[13:23], ybar[23:35]
        g_wr = yb_bar[6:] + Jr_wr.T @ yr_bar  # total ∂L/∂w_r: directly (the couples) and via the robot
        w_r = Y[29:35]
        K_h, K_r = human_velocity(yh_bar), robot_velocity(yr_bar)
        hPP, hPw, hww = _block_hessian(lambda A, w: human_power(A, w, yh_bar), Ah, w, K_h)
        rPP, rPw, rww = _block_hessian(lambda A, w: robot_power(A, w, yr_bar), Ar, w_r, K_r)
        yb_total = jnp.concatenate([yb_bar[:6], g_wr])
        bPP, bPw, bww = _block_hessian(lambda B, w: yb_total @ box(B, w), B, w)

        # the robot's second-order part through w_r(B, w): [I, 0; 0, ∂w_r/∂(B, w)]ᵀ H_r [..]
        Jwr_B, Jwr_w = J_B[29:35], J_w[29:35]
        rwB = jnp.einsum("dac,ceb->daeb", rPw, Jwr_B)
        return _PointHessian(
            AA=gn.AA + _pad_agent(hPP, "human", (1, 3)) + _pad_agent(rPP, "robot", (1, 3)),
            AB=gn.AB + _pad_agent(rwB, "robot", (1,)),
            Aw=gn.Aw + _pad_agent(hPw, "human", (1,)) + _pad_agent(rPw @ Jwr_w, "robot", (1,)),
            BB=gn.BB + bPP + jnp.einsum("cda,cf,feb->daeb", Jwr_B, rww, Jwr_B),
            Bw=gn.Bw + bPw + jnp.einsum("cda,cf,fg->dag", Jwr_B, rww, Jwr_w),
            ww=gn.ww + hww + bww + Jwr_w.T @ rww @ Jwr_w,
        )

    def linearize(self, x, params: LiftParams):
        """Residuals, equalities, inequalities and their Jacobians at ``x``, by the chain rule:
        per time point, the Jacobians of the three blocks of :meth:`pointwise` (reverse mode,
        each w.r.t. its own inputs only), through the affine outputs, times the constant B-spline
        bases of :meth:`lift`.  Returns ``(r, c, g, J_r, J_c, J_g)`` in the layout of
        :meth:`evaluate`."""
        return self.linearize_with_jacobians(x, params)[0]

    def linearize_with_jacobians(self, x, params: LiftParams):
        """``(linearize(x, params), point_jacobians)``: the per-time-point
        :class:`PointJacobians` besides, which :meth:`lagrangian_hessian` at the same ``x`` takes
        instead of computing them again."""
        U = self.lift(x, params)
        sw = self._sqrt_weights(params)
        values, jacobians, points = jax.vmap(lambda u, s: self._point_linearize(u, s, params))(U, sw)
        Ba, Bb = self._bases(params)
        nt = self.config.n_time
        eye = jnp.eye(nt, dtype=U.dtype)

        def chain(J_A, J_B, J_w):
            m = J_A.shape[1]
            return jnp.concatenate(
                [
                    jnp.einsum("tmda,tdk->tmak", J_A, Ba).reshape(nt, m, -1),
                    jnp.einsum("tmda,tdk->tmak", J_B, Bb).reshape(nt, m, -1),
                    jnp.einsum("tmc,ts->tmsc", J_w * _W_SCALE, eye).reshape(nt, m, -1),
                ],
                axis=2,
            ).reshape(nt * m, -1)

        (r, c, g), (J_r, J_c, J_g) = (v.ravel() for v in values), (chain(*J) for J in jacobians)
        rows = self.ineq_rows
        g_speed, J_speed = self._speed_linear(x, params)
        g, J_g = jnp.concatenate([g[rows], g_speed]), jnp.concatenate([J_g[rows], J_speed])
        return (r, c, g, J_r, J_c, J_g), points

    def lagrangian_hessian(
        self, x, sigma, lam_eq, lam_in, params: LiftParams, point_jacobians=None, ineq_weights=None
    ):
        """∇²ₓ [σ f + λ_eqᵀ c_eq + λ_inᵀ c_in] (n_x, n_x) by the same chain rule (``lift`` is
        linear, so only the per-time-point Hessians of :meth:`pointwise` enter).
        ``point_jacobians``: :meth:`linearize_with_jacobians`'s at this ``x``, if at hand (the
        same Hessian, ~20 % cheaper).  ``ineq_weights``: (n_ineq,) d ≥ 0, to add J_inᵀ diag(d)
        J_in — an interior-point Newton matrix's barrier term — per time point, before the chain
        rule (cheaper than the dense product)."""
        U = self.lift(x, params)
        nt = self.config.n_time

        def per_point(v):
            v = v[: self.n_point_ineq]  # the speed rows are linear: no second derivative
            return jnp.zeros(nt * self.n_ineq_per_time, v.dtype).at[self.ineq_rows].set(v).reshape(nt, -1)

        weights = None if ineq_weights is None else per_point(ineq_weights)
        H = jax.vmap(
            lambda u, s, a, b, point, d: self._point_hessian(u, s, sigma, a, b, params, point, d)
        )(U, self._sqrt_weights(params), lam_eq.reshape(nt, -1), per_point(lam_in), point_jacobians, weights)
        Ba, Bb = self._bases(params)
        na, nb = Ba.shape[2] * _N_AGENT, Bb.shape[2] * _N_BOX

        def two(B1, X, B2, n1, n2):
            return jnp.einsum("tdk,tdaeb,tel->akbl", B1, X, B2).reshape(n1, n2)

        def with_w(B1, X, n1):
            return jnp.einsum("tdk,tdac->aktc", B1, X * _W_SCALE).reshape(n1, nt * 6)

        AA, AB, BB = two(Ba, H.AA, Ba, na, na), two(Ba, H.AB, Bb, na, nb), two(Bb, H.BB, Bb, nb, nb)
        Aw, Bw = with_w(Ba, H.Aw, na), with_w(Bb, H.Bw, nb)
        ww = jnp.einsum("tcd,ts->tcsd", H.ww * np.outer(_W_SCALE, _W_SCALE), jnp.eye(nt, dtype=U.dtype))
        ww = ww.reshape(nt * 6, nt * 6)
        H = jnp.block([[AA, AB, Aw], [AB.T, BB, Bw], [Aw.T, Bw.T, ww]])
        if ineq_weights is not None and self.n_speed:
            # the ± rows of a control point share its row of K: Jᵀ D J = Kᵀ diag(d⁺ + d⁻) K
            K = self._speed_jacobian(params)
            d_plus, d_minus = jnp.split(ineq_weights[self.n_point_ineq :], 2)
            H = H + K.T @ ((d_plus + d_minus)[:, None] * K)
        return H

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
        lifting posture / the Sawyer's neutral pose), interpolated linearly in between; the box
        on the straight line from start to goal; the human carrying half the box's weight."""
        nf = self.n_free
        box = params.box
        R0 = forward_kinematics(box, jnp.zeros(box.n))[-1, :3, :3]

        def grasp_point(centre, local):
            return centre + R0 @ local

        human, robot = params.human, params.robot
        h_nominal = (
            jnp.zeros(human.n).at[jnp.array([4, 7, 9])].set(jnp.deg2rad(jnp.array([20.0, 30.0, 30.0])))
        )
        r_nominal = jnp.concatenate([jnp.zeros(3), jnp.array([0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161])])
        h_free = jnp.arange(human.n) >= 2
        r_free = jnp.arange(robot.n) >= 3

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

        return NLP(
            objective=lambda x, p: self.evaluate(x, p).objective,
            eq=lambda x, p: self.evaluate(x, p).eq,
            ineq=lambda x, p: self.evaluate(x, p).ineq,
            residuals=lambda x, p: self.evaluate(x, p).residuals,
            combined=combined,
            linearize=self.linearize,
            lagrangian_hessian=self.lagrangian_hessian,
            linearize_with_parts=self.linearize_with_jacobians,
            newton_matrix=lambda x, sigma, lam_eq, lam_in, d, p, parts: self.lagrangian_hessian(
                x, sigma, lam_eq, lam_in, p, parts, ineq_weights=d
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
