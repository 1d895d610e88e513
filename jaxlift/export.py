"""Trajectories of a solved lift as CSV: the agents' joints, for a joint-trajectory controller,
and the box's pose with both grasp wrenches.

The B-spline profiles are sampled at a fixed rate from t = 0 to t = T (the last row at T), the
same ``time_s`` column in every file.  Joint files: per joint, position, velocity and
acceleration.  Box file (:func:`write_box_csv`): the box's pose, its rates, and the wrench each
agent applies on it (the human's piecewise linear between the NLP's time points, the robot's the
one that balances the box at every sample, :func:`jaxlift.certify.grasp_wrenches_at`).  Units
are in the column names (rad, rad/s, rad/s² for revolute joints; m, m/s, m/s² for translations;
N and N·m, ``Nm``, for wrenches).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from jaxlift.certify import motion_at
from jaxlift.errors import JaxliftError
from jaxlift.problem import LiftProblem, make_params

UNITS = ("rad", "rad_per_s", "rad_per_s2")
PRISMATIC_UNITS = ("m", "m_per_s", "m_per_s2")
WRENCH_COLUMNS = ("fx_N", "fy_N", "fz_N", "nx_Nm", "ny_Nm", "nz_Nm")


def sample_times(duration: float, rate_hz: float) -> np.ndarray:
    """0, 1/rate, 2/rate, ... up to and including ``duration`` (s)."""
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise JaxliftError(f"the sampling rate must be a positive number of Hz, got {rate_hz!r}")
    n = int(math.floor(duration * rate_hz + 1e-9))
    times = np.arange(n + 1) / rate_hz
    return times if math.isclose(times[-1], duration, abs_tol=1e-9) else np.append(times, duration)


def joint_trajectory(lift, who: str, rate_hz: float):
    """``(times (k,), names, q, q̇, q̈ (k, n_joints))`` of ``who`` ("robot": ``right_j0``…``right_j6``;
    "human": the ten physical joints and the hip's x, y, z translation)."""
    params = make_params(lift.task)
    times = sample_times(lift.task.duration, rate_hz)
    human, robot, _ = LiftProblem(lift.config).sample(lift.x, params, times)
    if who == "robot":
        chain, (q, qd, qdd), part = params.robot, robot, params.robot.actuated
    elif who == "human":
        chain, (q, qd, qdd), part = params.human, human, slice(0, params.human.n)
    else:
        raise JaxliftError(f"who must be 'robot' or 'human', got {who!r}")
    names = list(chain.joint_names[part])
    return times, names, q[:, part], qd[:, part], qdd[:, part], chain, part


def limit_violations(chain, part, q, qd) -> list[str]:
    """The joint and velocity limits (of ``chain``'s joints ``part``) that ``q``, ``q̇`` break."""
    problems = []
    names = chain.joint_names[part]
    for j, name in enumerate(names):
        i = list(chain.joint_names).index(name)
        lo, hi, vmax = chain.q_lower[i], chain.q_upper[i], chain.qd_max[i]
        if q[:, j].min() < lo - 1e-9 or q[:, j].max() > hi + 1e-9:
            problems.append(
                f"{name} position {q[:, j].min():.4g}..{q[:, j].max():.4g} outside [{lo:.4g}, {hi:.4g}]"
            )
        if np.isfinite(vmax) and np.abs(qd[:, j]).max() > vmax + 1e-9:
            problems.append(f"{name} speed {np.abs(qd[:, j]).max():.4g} above its limit {vmax:.4g}")
    return problems


def write_trajectory_csv(lift, path: str | Path, who: str, rate_hz: float) -> list[str]:
    """Write ``who``'s joint trajectory of ``lift`` to ``path`` (CSV, header row with names and
    units); returns the limits it breaks (empty when none)."""
    times, names, q, qd, qdd, chain, part = joint_trajectory(lift, who, rate_hz)
    prismatic = [chain.joint_types[list(chain.joint_names).index(n)] == "prismatic" for n in names]
    header = ["time_s"]
    for k, kind in enumerate(("position", "velocity", "acceleration")):
        for name, is_prismatic in zip(names, prismatic, strict=True):
            header.append(f"{name}_{kind}_{PRISMATIC_UNITS[k] if is_prismatic else UNITS[k]}")
    _write_csv(path, header, np.column_stack([times, q, qd, qdd]))
    return limit_violations(chain, part, q, qd)


def box_trajectory(lift, rate_hz: float):
    """``(times (k,), names, q, q̇, q̈ (k, 6), human wrench, robot wrench (k, 6))`` of ``lift``'s
    box at ``rate_hz``: the box chain's DOFs ``box_x``…``box_yaw`` (centre in m, intrinsic x-y-z
    angles in rad, as the database's ``box_q``) and the wrenches (force N, couple N·m, world
    frame) the human and the robot apply on the box."""
    params = make_params(lift.task)
    times = sample_times(lift.task.duration, rate_hz)
    motion = motion_at(lift, times, params)
    q, qd, qdd = motion.box
    return times, list(params.box.joint_names), q, qd, qdd, motion.human_wrench, motion.physics.robot_wrench


def write_box_csv(lift, path: str | Path, rate_hz: float) -> None:
    """Write ``lift``'s box pose, its rates and both grasp wrenches to ``path`` (CSV on the time
    column of :func:`write_trajectory_csv`): ``time_s``, ``box_x_m``…``box_yaw_rad``, their
    ``_velocity_`` and ``_acceleration_`` columns (rates of the coordinates: for the angles, of
    the Euler angles, not the angular velocity), then ``human_fx_N``…``human_nz_Nm`` and
    ``robot_fx_N``…``robot_nz_Nm``."""
    times, names, q, qd, qdd, human, robot = box_trajectory(lift, rate_hz)
    prismatic = [kind == "prismatic" for kind in make_params(lift.task).box.joint_types]
    header = ["time_s"]
    for k, kind in enumerate(("", "_velocity", "_acceleration")):
        for name, is_prismatic in zip(names, prismatic, strict=True):
            header.append(f"{name}{kind}_{PRISMATIC_UNITS[k] if is_prismatic else UNITS[k]}")
    header += [f"{who}_{column}" for who in ("human", "robot") for column in WRENCH_COLUMNS]
    _write_csv(path, header, np.column_stack([times, q, qd, qdd, human, robot]))


def _write_csv(path: str | Path, header: list[str], rows: np.ndarray) -> None:
    """``header`` and ``rows`` (k, len(header)) to ``path``, through a temporary file beside it
    moved into place once written."""
    if rows.ndim != 2 or rows.shape[1] != len(header):
        raise JaxliftError(f"{len(header)} columns named, rows of shape {rows.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in rows:
            writer.writerow([f"{v:.10g}" for v in row])
    tmp.replace(path)
