"""Pictures of chains (matplotlib, 3D, world frame: x forward, y left, z up)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxlift.kinematics import forward_kinematics_compiled as forward_kinematics
from jaxlift.models.chain import Chain


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_chain(ax, chain: Chain, q, *, color="C0", label=None, axis_length=0.12, label_joints=False,
               palm=None, alpha=1.0, axes=True):
    """Draw ``chain`` at ``q`` on a 3D axes: links as lines between frame origins, each link's
    CoM as a dot (area ∝ mass) and each revolute joint's positive axis as an arrow (a positive
    angle turns counter-clockwise seen from the arrow's tip).  ``palm`` (3,), a direction in the
    last frame, is drawn as a red arrow at the tip (the human's palm normal)."""
    frames = np.asarray(forward_kinematics(chain, np.asarray(q, float)))
    origins = frames[:, :3, 3]
    ax.plot(*origins.T, "-", color=color, lw=2.5, label=label, solid_capstyle="round", alpha=alpha)
    if palm is not None:
        ax.quiver(*origins[-1], *(0.1 * frames[-1, :3, :3] @ np.asarray(palm)), color="r", lw=1.5,
                  arrow_length_ratio=0.3, alpha=alpha)
    for i in range(chain.n):
        if chain.joint_types[i] != "revolute" or not axes:
            continue
        o, z = frames[i, :3, 3], frames[i, :3, 2]
        ax.quiver(*o, *(axis_length * z), color="k", lw=1, arrow_length_ratio=0.3)
        if label_joints:
            tip = o + 1.15 * axis_length * z
            ax.text(*tip, f"{i + 1}", fontsize=7)
    mass = np.asarray(chain.mass)
    com_world = np.einsum("nij,nj->ni", frames[1:, :3, :3], np.asarray(chain.com)) + frames[1:, :3, 3]
    heavy = mass > 0
    if heavy.any() and axes:
        ax.scatter(*com_world[heavy].T, s=8 + 6 * mass[heavy], color=color, alpha=0.5,
                   edgecolors="k", linewidths=0.5)
    ax.scatter(*origins[-1], marker="*", s=60, color=color, edgecolors="k", linewidths=0.5, alpha=alpha)


def _box_corners(chain: Chain, q, size) -> np.ndarray:
    """World corners (8, 3) of a box chain at ``q`` with (width, depth, height) ``size``."""
    width, depth, height = size
    frame = np.asarray(forward_kinematics(chain, np.asarray(q, float)))[-1]
    # box axes in the world at zero rotation are the world axes; undo the last DH frame's turn
    zero = np.asarray(forward_kinematics(chain, np.zeros(chain.n)))[-1, :3, :3]
    R = frame[:3, :3] @ zero.T
    half = 0.5 * np.array([depth, width, height])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return (signs * half) @ R.T + frame[:3, 3]


def draw_box(ax, chain: Chain, q, size, *, color="C2"):
    """Draw the box's edges at ``q``."""
    corners = _box_corners(chain, q, size)
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1:
                ax.plot(*corners[[i, j]].T, color=color, lw=1.2)


def _equal_axes(ax, points):
    points = np.asarray(points)
    centre = 0.5 * (points.min(0) + points.max(0))
    radius = 0.55 * max((points.max(0) - points.min(0)).max(), 0.3)
    ax.set_xlim(centre[0] - radius, centre[0] + radius)
    ax.set_ylim(centre[1] - radius, centre[1] + radius)
    ax.set_zlim(max(0.0, centre[2] - radius) if points[:, 2].min() >= 0 else centre[2] - radius,
                centre[2] + radius)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_zlabel("z up (m)")


def model_figure(path: str | Path, panels) -> list[Path]:
    """Save a figure of chains at postures, one panel per entry, as PNG and PDF.

    ``panels`` is a list of ``(title, [(chain, q, color, box_size_or_None), ...], view)``
    with ``view = (elevation, azimuth)`` in degrees.
    """
    plt = _matplotlib()
    cols = min(len(panels), 2)
    rows = int(np.ceil(len(panels) / cols))
    fig = plt.figure(figsize=(6.0 * cols, 5.2 * rows))
    for k, (title, items, view) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        points = []
        for chain, q, color, size in items:
            if size is None:
                draw_chain(ax, chain, q, color=color, label=chain.name, label_joints=len(items) == 1)
                points.append(np.asarray(forward_kinematics(chain, np.asarray(q, float)))[:, :3, 3])
            else:
                draw_box(ax, chain, q, size, color=color)
                points.append(_box_corners(chain, q, size))
        _equal_axes(ax, np.concatenate(points))
        ax.view_init(*view)
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for suffix in (".png", ".pdf"):
        target = path.with_suffix(suffix)
        fig.savefig(target, dpi=110)
        out.append(target)
    plt.close(fig)
    return out


def palm_normal(chain: Chain) -> np.ndarray:
    """The human's palm normal in its last frame: world +y (the body's midline) at zero posture."""
    R0 = np.asarray(forward_kinematics(chain, np.zeros(chain.n)))[-1, :3, :3]
    base = np.asarray(chain.base)[:3, :3]
    return R0.T @ base @ np.array([0.0, 0.0, 1.0])


def joint_directions_figure(path: str | Path, chain: Chain, moves, *, degrees=45.0) -> list[Path]:
    """One panel per joint: the chain at a start posture (grey) and with that joint turned by
    ``+degrees`` (blue), palm normal in red.  ``moves`` = ``[(joint name, start q, (elev, azim))]``."""
    plt = _matplotlib()
    cols = 5
    rows = int(np.ceil(len(moves) / cols))
    fig = plt.figure(figsize=(3.2 * cols, 3.4 * rows))
    palm = palm_normal(chain)
    for k, (name, q0, view) in enumerate(moves):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        q1 = np.array(q0, float)
        q1[chain.index(name)] += np.deg2rad(degrees)
        draw_chain(ax, chain, q0, color="0.6", palm=palm, alpha=0.8, axes=False)
        draw_chain(ax, chain, q1, color="C0", palm=palm, axes=False)
        frames = np.asarray(forward_kinematics(chain, q0))
        i = chain.index(name)
        ax.quiver(*frames[i, :3, 3], *(0.15 * frames[i, :3, 2]), color="k", lw=1.5, arrow_length_ratio=0.3)
        pts = np.concatenate([frames[3:, :3, 3], np.asarray(forward_kinematics(chain, q1))[3:, :3, 3]])
        _equal_axes(ax, pts)
        ax.set_zlim(pts[:, 2].min() - 0.05, pts[:, 2].max() + 0.05)
        ax.view_init(*view)
        ax.set_title(f"{name.replace('_', ' ')} +{degrees:.0f}°", fontsize=9)
        ax.tick_params(labelsize=5)
        for setter in (ax.set_xlabel, ax.set_ylabel, ax.set_zlabel):
            setter("")
    fig.suptitle("Positive joint directions of the human arm (grey: start, blue: +45°, red: palm normal,"
                 " black: joint axis; x forward, y left, z up)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for suffix in (".png", ".pdf"):
        fig.savefig(path.with_suffix(suffix), dpi=100)
        out.append(path.with_suffix(suffix))
    plt.close(fig)
    return out


SAMPLE_HUMAN_POSTURE_DEG = {
    "trunk_flexion": 25,
    "trunk_rotation": 10,
    "shoulder_abduction": 20,
    "shoulder_flexion": 60,
    "shoulder_internal_rotation": 20,
    "elbow_flexion": 70,
    "forearm_pronation": 40,
    "wrist_flexion": 15,
}
"""A lifting-like posture for pictures, degrees (joints not named stay at zero)."""


def human_sample_posture(chain: Chain) -> np.ndarray:
    """:data:`SAMPLE_HUMAN_POSTURE_DEG` as the human chain's q (chain.n,), rad."""
    q = np.zeros(chain.n)
    for name, degrees in SAMPLE_HUMAN_POSTURE_DEG.items():
        q[chain.index(name)] = np.deg2rad(degrees)
    return q


def model_pictures(out: str | Path, human: Chain, robot: Chain, box: Chain) -> list[Path]:
    """The pictures of ``jaxlift models`` in the directory ``out``: the human arm at zero and at
    :func:`human_sample_posture`, its positive joint directions, the Sawyer at zero and neutral,
    the box (its default size) at zero and moved, and the three in the world; PNG and PDF each.
    Returns the files written."""
    from jaxlift.models.box import DEFAULT_SIZE
    from jaxlift.models.sawyer import neutral_configuration

    q_box = np.array([0.65, 0.0, 0.9, 0.2, -0.3, 0.5])  # m, rad
    human_q = human_sample_posture(human)
    out = Path(out)
    files = []
    files += model_figure(
        out / "human_arm",
        [
            (
                "human arm, zero posture (arrows: positive axes of joints 4-13)",
                [(human, np.zeros(human.n), "C0", None)],
                (15, -35),
            ),
            ("human arm, sample posture", [(human, human_q, "C0", None)], (15, -35)),
        ],
    )
    elbow_bent = np.zeros(human.n)
    elbow_bent[human.index("elbow_flexion")] = np.pi / 2
    front, side, top = (10, -20), (5, -90), (60, -30)
    moves = [
        ("trunk_lateral_bending", np.zeros(human.n), (5, 0)),
        ("trunk_flexion", np.zeros(human.n), side),
        ("trunk_rotation", elbow_bent, top),
        ("shoulder_abduction", np.zeros(human.n), (5, 0)),
        ("shoulder_flexion", np.zeros(human.n), side),
        ("shoulder_internal_rotation", elbow_bent, top),
        ("elbow_flexion", np.zeros(human.n), side),
        ("forearm_pronation", elbow_bent, front),
        ("wrist_ulnar_deviation", np.zeros(human.n), side),
        ("wrist_flexion", np.zeros(human.n), (5, 0)),
    ]
    files += joint_directions_figure(out / "human_joint_directions", human, moves)
    files += model_figure(
        out / "sawyer",
        [
            ("Sawyer, all joints at zero", [(robot, np.zeros(robot.n), "C1", None)], (20, 60)),
            ("Sawyer, neutral pose", [(robot, neutral_configuration(), "C1", None)], (20, 60)),
        ],
    )
    files += model_figure(
        out / "box",
        [
            ("box at zero", [(box, np.zeros(box.n), "C2", DEFAULT_SIZE)], (25, -60)),
            ("box moved and turned", [(box, q_box, "C2", DEFAULT_SIZE)], (25, -60)),
        ],
    )
    files += model_figure(
        out / "scene",
        [
            (
                "human, Sawyer and box in the world",
                [
                    (human, human_q, "C0", None),
                    (robot, neutral_configuration(), "C1", None),
                    (box, np.array([0.65, 0.0, 0.75, 0, 0, 0]), "C2", DEFAULT_SIZE),
                ],
                (20, -70),
            ),
        ],
    )
    return files
