"""The reproduction report: the seed paper's qualitative claims (its §5) checked on a solved lift,
and a Markdown page beside the paper's numbers.

Each claim is decided by a stated, numeric criterion (:func:`paper_claims`), so a reader can
disagree with the criterion but not with the verdict.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from jaxlift.certify import summary_line
from jaxlift.dynamics import GRAVITY
from jaxlift.problem import LiftProblem, make_params
from jaxlift.task import paper_task

PAPER = {"n_variables": 224, "n_constraints": 894, "solve_time_s": 141.0, "solver": "SNOPT"}
HUMAN_ARM_JOINTS = (
    "shoulder_abduction",
    "shoulder_flexion",
    "shoulder_internal_rotation",
    "elbow_flexion",
    "forearm_pronation",
    "wrist_ulnar_deviation",
    "wrist_flexion",
)


@dataclasses.dataclass(frozen=True)
class Claim:
    """One claim of the paper: what it says, the criterion, our numbers, and the verdict."""

    claim: str
    criterion: str
    ours: str
    holds: bool


def _opposite_and_alike(fh: np.ndarray, fr: np.ndarray, floor: float = 5.0) -> tuple[float, str]:
    """Share of time points (where either force exceeds ``floor`` N) at which the two forces
    have opposite signs and sizes within a factor 2; with a description."""
    active = np.maximum(np.abs(fh), np.abs(fr)) > floor
    if not active.any():
        return 1.0, "both below 5 N throughout"
    ratio = np.minimum(np.abs(fh), np.abs(fr)) / np.maximum(np.abs(fh), np.abs(fr))
    good = (np.sign(fh) != np.sign(fr)) & (ratio >= 0.5)
    return float(good[active].mean()), f"{100 * good[active].mean():.0f} % of {active.sum()} time points"


def paper_claims(lift) -> list[Claim]:
    """The paper's §5 claims on ``lift`` (a :class:`~jaxlift.lift.LiftResult`)."""
    params = make_params(lift.task)
    claims = []
    for c, axis in ((0, "x (fore-aft)"), (1, "y (sideways)")):
        share, text = _opposite_and_alike(lift.human_wrench[:, c], lift.robot_wrench[:, c])
        peak_h, peak_r = np.abs(lift.human_wrench[:, c]).max(), np.abs(lift.robot_wrench[:, c]).max()
        claims.append(
            Claim(
                claim=f"the two agents' lateral grasp forces along {axis} are opposite and alike in size",
                criterion="at ≥ 80 % of the time points where either exceeds 5 N: opposite signs, sizes within 2×",
                ours=f"{text}; peaks human {peak_h:.1f} N, robot {peak_r:.1f} N",
                holds=share >= 0.8,
            )
        )
    weight = lift.task.box_mass * abs(GRAVITY[2])
    vertical = lift.human_wrench[:, 2] + lift.robot_wrench[:, 2]
    error = np.abs(vertical[[0, -1]] - weight).max() / weight
    claims.append(
        Claim(
            claim="at the static start and end the vertical grasp forces carry the box's weight",
            criterion="|F_z,human + F_z,robot − m·g| ≤ 0.1 % of m·g at t = 0 and t = T",
            ours=f"{vertical[0]:.2f} / {vertical[-1]:.2f} N vs m·g = {weight:.2f} N "
            f"(human {lift.human_wrench[0, 2]:.1f} N, robot {lift.robot_wrench[0, 2]:.1f} N at t = 0)",
            holds=bool(error <= 1e-3),
        )
    )
    arm = params.robot.actuated
    robot_names = params.robot.joint_names[arm]
    robot_peaks = np.abs(lift.robot_tau[:, arm]).max(axis=0)
    order = [robot_names[i] for i in np.argsort(-robot_peaks)]
    claims.append(
        Claim(
            claim="the robot's peak torques are largest at its joints 2 and 4 (right_j1, right_j3)",
            criterion="the two largest peak |τ| among right_j0..right_j6 are right_j1 and right_j3",
            ours=", ".join(f"{n} {robot_peaks[robot_names.index(n)]:.1f}" for n in order[:4])
            + " N·m (largest first)",
            holds=set(order[:2]) == {"right_j1", "right_j3"},
        )
    )
    human_names = list(params.human.joint_names)
    peaks = {n: float(np.abs(lift.human_tau[:, human_names.index(n)]).max()) for n in HUMAN_ARM_JOINTS}
    ranked = sorted(peaks, key=peaks.get, reverse=True)
    trunk = {n: float(np.abs(lift.human_tau[:, human_names.index(n)]).max()) for n in human_names[3:6]}
    claims.append(
        Claim(
            claim="the human's shoulder-flexion peak torque is the largest among the arm's joints",
            criterion="argmax of peak |τ| over the 7 shoulder, elbow, forearm and wrist joints",
            ours=", ".join(f"{n} {peaks[n]:.1f}" for n in ranked[:3])
            + f" N·m; shoulder_flexion {peaks['shoulder_flexion']:.1f} (rank {ranked.index('shoulder_flexion') + 1}); "
            + "trunk: "
            + ", ".join(f"{n} {v:.1f}" for n, v in trunk.items()),
            holds=ranked[0] == "shoulder_flexion",
        )
    )
    return claims


def write_report(lift, path: str | Path, figures: list[Path] | None = None) -> Path:
    """A Markdown reproduction report of ``lift`` (the paper's task, normally) at ``path``."""
    path = Path(path)
    problem = LiftProblem(lift.config)
    counts = problem.counts()
    claims = paper_claims(lift)
    task = lift.task
    lines = [
        "# Reproduction of Arefeen & Xiang (IDETC 2021), the collaborative lift of Table 4",
        "",
        "Written by `jaxlift paper`. Task, in world coordinates (x from the human toward the robot, y left,",
        "z up, floor z = 0; the mapping from Table 4 is `jaxlift.task.paper_task`'s docstring):",
        "",
        f"* box {task.box_mass:g} kg, {task.box_size[0]:g} × {task.box_size[1]:g} × {task.box_size[2]:g} m "
        f"(width y × depth x × height z), centre {task.box_start} → {task.box_goal} m in T = {task.duration:g} s;",
        f"* human {task.human_height:g} m, {task.human_mass:g} kg, {task.human_sex}, feet at {task.human_position};",
        f"* Sawyer `right_arm_base_link` above {task.robot_position} at {task.robot_base_height:g} m.",
        "" if task == paper_task() else "\n**Note: this is not the paper's task.**\n",
        "## Problem and solve, beside the paper",
        "",
        "| | paper | jaxlift |",
        "|---|---|---|",
        f"| design variables | {PAPER['n_variables']} | {counts['n_variables']} |",
        f"| constraints | {PAPER['n_constraints']} | {counts['n_constraints']} "
        f"({counts['n_equality']} equalities, {counts['n_speed']} linear speed rows) |",
        f"| control points / time points | 8 / ? | {lift.config.n_ctrl} / {lift.config.n_time} |",
        f"| solver | {PAPER['solver']} | {lift.solver} |",
        f"| status | optimal | {lift.status} ({lift.iterations} iterations, max violation {lift.max_violation:.1e}) |",
        f"| solve time | {PAPER['solve_time_s']:g} s | {lift.solve_time_s:.1f} s (+ {lift.compile_time_s:.1f} s compile) |",
        f"| objective | — | {lift.objective:.6g} (scaled); ∫Στ² dt = {lift.objective_physical:.1f} N²·m²·s |",
        "",
        "Our counts differ from the paper's because the formulations differ where the paper leaves",
        'room (`docs/design.md`, "The lifting task and NLP", says how).  Our constraints, family by family',
        "(`jaxlift.constraints.FAMILIES` and the speed rows):",
        "",
        "| family | kind | rows per time point | rows | scaled to | holds |",
        "|---|---|---|---|---|---|",
        *(
            "| " + " | ".join(
                str(cell).replace("|", "\\|")
                for cell in (f["name"], f["kind"], f["per_time"] or "—", f["rows"], f["scale"], f["meaning"])
            ) + " |"
            for f in problem.constraint_table()
        ),
        "",
        f"The continuous motion, {summary_line(lift.certificate)} (status {lift.status})."
        if lift.certificate is not None
        else "The continuous motion between the time points: no certificate (a lift stored before them).",
        "",
        "## The paper's qualitative results (§5)",
        "",
        "| claim | criterion | ours | holds |",
        "|---|---|---|---|",
    ]
    for c in claims:
        cells = (c.claim, c.criterion, c.ours, "yes" if c.holds else "**no**")
        lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    lines += (
        []
        if all(c.holds for c in claims)
        else [
            "",
            "Where a claim does not hold: our objective counts only the human's torques, so the optimum",
            "lets the robot take nearly all of the box's weight and the human's trunk joints (and the",
            "free hip height) carry what remains — the paper's model and weights are not given fully",
            "enough to say whether it differs from ours there or in the local solution found.",
        ]
    )
    if figures:
        lines += ["", "## Figures", ""]
        for f in figures:
            if f.suffix in (".png", ".gif"):
                lines.append(f"![{f.stem}]({f.name})")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path
