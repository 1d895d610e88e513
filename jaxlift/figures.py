"""The seed paper's figures for a solved lift, and an animation of it.

``lift_figures(lift, out)`` writes, as PNG and PDF:

* ``fig3_snapshots``: the human arm, the robot and the box at several instants (3D), the human's
  feet and the robot's base marked;
* ``fig4_human_angles`` / ``fig5_human_torques``: human joint angles (deg) and torques (N·m), by
  default shoulder flexion, shoulder abduction and elbow flexion (the paper's), limits dashed;
* ``fig6_robot_angles`` / ``fig7_robot_torques``: ``right_j0`` … ``right_j6``, limits dashed;
* ``fig8_grasp_forces``: each agent's grasp force on the box, x / y / z, with the box weight;

and ``lift.gif``, the lift animated.  Angles are drawn from the B-spline at 100 instants;
torques and forces at the NLP's own time points (markers), where the dynamics are enforced.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxlift.dynamics import GRAVITY
from jaxlift.plots import _box_corners, _equal_axes, _matplotlib, draw_box, draw_chain
from jaxlift.problem import LiftProblem, make_params

PAPER_HUMAN_JOINTS = ("shoulder_flexion", "shoulder_abduction", "elbow_flexion")
"""The human joints of the paper's Figs. 4-5."""
DENSE = 100


def _save(fig, path: Path) -> list[Path]:
    path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for suffix in (".png", ".pdf"):
        target = path.with_suffix(suffix)
        fig.savefig(target, dpi=110)
        out.append(target)
    return out


def _dense(lift):
    """(times (DENSE,), human, robot, box profiles) sampled from the lift's B-splines."""
    params = make_params(lift.task)
    times = np.linspace(0.0, lift.task.duration, DENSE)
    return times, params, *LiftProblem(lift.config).sample(lift.x, params, times)


def _grid(plt, n: int, title: str):
    cols = min(n, 4 if n > 6 else 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 2.9 * rows), squeeze=False, sharex=True)
    for ax in axes.ravel()[n:]:
        ax.remove()
    fig.suptitle(title, fontsize=11)
    return fig, axes.ravel()[:n]


def joint_figures(lift, who: str, names=None):
    """Figs. 4-5 (``who="human"``, default the paper's three joints) or 6-7 (``"robot"``,
    ``right_j0``…``right_j6``): joint angles and torques over time; returns the two figures."""
    plt = _matplotlib()
    times, params, human, robot, _ = _dense(lift)
    chain = params.human if who == "human" else params.robot
    dense_q = (human if who == "human" else robot)[0]
    tau = lift.human_tau if who == "human" else lift.robot_tau
    if names is None:
        names = PAPER_HUMAN_JOINTS if who == "human" else chain.joint_names[chain.actuated]
    elif names == "all":
        names = chain.joint_names[chain.actuated]
    names = list(names)
    idx = [chain.joint_names.index(n) for n in names]
    fig, axes = _grid(
        plt, len(idx), f"{who} joint angles, {lift.task.box_mass:g} kg box, T = {lift.task.duration:g} s"
    )
    for ax, i in zip(axes, idx, strict=True):
        ax.plot(times, np.rad2deg(dense_q[:, i]), color="C0", label="angle")
        ax.plot(lift.time, np.rad2deg(lift_q(lift, who)[:, i]), "o", ms=3, color="C0")
        for limit in (chain.q_lower[i], chain.q_upper[i]):
            if np.isfinite(limit) and abs(np.rad2deg(limit) - np.rad2deg(dense_q[:, i]).mean()) < 120:
                ax.axhline(np.rad2deg(limit), ls="--", color="0.5", lw=0.8, label="joint limit")
        ax.set_title(names[idx.index(i)].replace("_", " "), fontsize=9)
        ax.set_ylabel("angle (deg)")
        ax.set_xlabel("time (s)")
    _dedupe_legend(axes[0])
    fig.tight_layout()
    angles = fig
    fig, axes = _grid(
        plt, len(idx), f"{who} joint torques, {lift.task.box_mass:g} kg box, T = {lift.task.duration:g} s"
    )
    for ax, i in zip(axes, idx, strict=True):
        ax.plot(lift.time, tau[:, i], "o-", ms=3, color="C3", label="torque")
        for limit in (chain.tau_min[i], chain.tau_max[i]):
            if np.isfinite(limit):
                ax.axhline(limit, ls="--", color="0.5", lw=0.8, label="torque limit")
        ax.set_title(names[idx.index(i)].replace("_", " "), fontsize=9)
        ax.set_ylabel("torque (N·m)")
        ax.set_xlabel("time (s)")
    _dedupe_legend(axes[0])
    fig.tight_layout()
    return angles, fig


def lift_q(lift, who: str) -> np.ndarray:
    """The stored joint angles (n_time, n) of ``who``."""
    return lift.human_q if who == "human" else lift.robot_q


def _dedupe_legend(ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), fontsize=7, loc="best")


def _scene(ax, params, task, hq, rq, bq, *, alpha=1.0, label=True):
    draw_chain(
        ax, params.human, hq, color="C0", label="human arm" if label else None, alpha=alpha, axes=False
    )
    draw_chain(ax, params.robot, rq, color="C1", label="Sawyer" if label else None, alpha=alpha, axes=False)
    draw_box(ax, params.box, bq, task.box_size, color="C2")
    points = [
        np.asarray(task.human_position)[None],
        np.asarray(task.robot_position)[None],
        _box_corners(params.box, bq, task.box_size),
    ]
    return points


def _mark_feet_and_base(ax, task):
    feet = np.asarray(task.human_position)
    base = np.asarray(task.robot_position)
    ax.scatter(*feet, marker="s", s=50, color="C0", edgecolors="k", label="human feet")
    ax.scatter(*base, marker="^", s=60, color="C1", edgecolors="k", label="robot base")
    ax.plot([feet[0], base[0]], [feet[1], base[1]], [0, 0], color="0.6", lw=0.8)


def snapshots_figure(lift, instants: int = 4):
    """Fig. 3: the scene at ``instants`` evenly spaced sample times."""
    plt = _matplotlib()
    params = make_params(lift.task)
    ks = np.unique(np.linspace(0, len(lift.time) - 1, instants).round().astype(int))
    fig = plt.figure(figsize=(4.2 * len(ks), 4.6))
    for j, k in enumerate(ks):
        ax = fig.add_subplot(1, len(ks), j + 1, projection="3d")
        points = _scene(ax, params, lift.task, lift.human_q[k], lift.robot_q[k], lift.box_q[k], label=j == 0)
        _mark_feet_and_base(ax, lift.task)
        human = np.asarray(_frames(params.human, lift.human_q[k]))
        robot = np.asarray(_frames(params.robot, lift.robot_q[k]))
        _equal_axes(ax, np.concatenate([*points, human, robot]))
        ax.set_zlim(0, None)
        ax.view_init(12, -65)
        ax.set_title(f"t = {lift.time[k]:.2f} s", fontsize=10)
        ax.tick_params(labelsize=6)
        if j == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"Lift of a {lift.task.box_mass:g} kg box (human blue, Sawyer orange, box green)", fontsize=11
    )
    fig.tight_layout()
    return fig


def _frames(chain, q):
    from jaxlift.kinematics import forward_kinematics_compiled

    return np.asarray(forward_kinematics_compiled(chain, np.asarray(q, float)))[:, :3, 3]


def forces_figure(lift):
    """Fig. 8: grasp forces of the human and the robot on the box (x, y, z), the weight marked."""
    plt = _matplotlib()
    weight = lift.task.box_mass * abs(GRAVITY[2])
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), sharex=True)
    for c, (ax, axis) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(lift.time, lift.human_wrench[:, c], "o-", ms=3, color="C0", label="human")
        ax.plot(lift.time, lift.robot_wrench[:, c], "s-", ms=3, color="C1", label="robot")
        if axis == "z":
            total = lift.human_wrench[:, 2] + lift.robot_wrench[:, 2]
            ax.plot(lift.time, total, "--", color="k", lw=1, label="sum")
            ax.axhline(weight, color="C3", lw=1, ls=":", label=f"box weight m·g = {weight:.1f} N")
        ax.axhline(0, color="0.8", lw=0.6)
        ax.set_title(f"grasp force along world {axis}", fontsize=10)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("force (N)")
        ax.legend(fontsize=7)
    fig.suptitle("Grasp forces on the box (world frame: x toward the robot, z up)", fontsize=11)
    fig.tight_layout()
    return fig


def animation(lift, path: Path, fps: int = 20) -> Path:
    """The lift as a GIF, from the B-spline profiles at ``DENSE`` instants."""
    plt = _matplotlib()
    from matplotlib.animation import FuncAnimation, PillowWriter

    times, params, human, robot, box = _dense(lift)
    fig = plt.figure(figsize=(5.5, 5))
    ax = fig.add_subplot(projection="3d")
    every = [_frames(params.human, human[0][k]) for k in (0, DENSE - 1)] + [
        _frames(params.robot, robot[0][k]) for k in (0, DENSE - 1)
    ]
    extent = np.concatenate(
        [
            *every,
            _box_corners(params.box, box[0][0], lift.task.box_size),
            _box_corners(params.box, box[0][-1], lift.task.box_size),
        ]
    )

    def draw(k):
        ax.cla()
        _scene(ax, params, lift.task, human[0][k], robot[0][k], box[0][k])
        _mark_feet_and_base(ax, lift.task)
        _equal_axes(
            ax, np.concatenate([extent, np.asarray([lift.task.human_position, lift.task.robot_position])])
        )
        ax.set_zlim(0, None)
        ax.view_init(12, -65)
        ax.set_title(f"t = {times[k]:.2f} s of {lift.task.duration:g} s", fontsize=10)
        ax.legend(fontsize=7, loc="upper left")

    anim = FuncAnimation(fig, draw, frames=range(0, DENSE, 2))
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


def lift_figures(lift, out: str | Path, *, human_joints=None, gif: bool = True) -> list[Path]:
    """Write every figure of the module docstring for ``lift`` (a :class:`~jaxlift.lift.LiftResult`)
    into the directory ``out``; ``human_joints``: names for Figs. 4-5 (default the paper's three),
    or ``"all"`` for the ten physical joints.  Returns the files written."""
    plt = _matplotlib()
    out = Path(out)
    figures = {"fig3_snapshots": snapshots_figure(lift)}
    figures["fig4_human_angles"], figures["fig5_human_torques"] = joint_figures(lift, "human", human_joints)
    figures["fig6_robot_angles"], figures["fig7_robot_torques"] = joint_figures(lift, "robot")
    figures["fig8_grasp_forces"] = forces_figure(lift)
    files = []
    for name, fig in figures.items():
        files += _save(fig, out / name)
        plt.close(fig)
    if gif:
        files.append(animation(lift, out / "lift.gif"))
    return files
