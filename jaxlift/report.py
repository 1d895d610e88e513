"""The reproduction report: the seed paper's qualitative claims (its §5) checked on a solved lift,
and a Markdown page beside the paper's numbers.

Each claim is decided by a stated, numeric criterion (:func:`paper_claims`), so a reader can
disagree with the criterion but not with the verdict.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from jaxlift.certify import limit_ratios, summary_line
from jaxlift.dynamics import GRAVITY
from jaxlift.errors import JaxliftError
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
    claims += _trend_claims(lift, params)
    return claims


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson's r of two profiles over the time points (0 where either is constant)."""
    a, b = a - a.mean(), b - b.mean()
    norm = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / norm) if norm > 0 else 0.0


TREND_R = 0.7
"""Profiles "have similar trends" where Pearson's r between them is at least this."""
STILL_DEG = 1.0
"""A robot joint that moves less than this over the lift (deg) has no trend to compare."""


def _trend_claims(lift, params) -> list[Claim]:
    """The paper's claims on the shape of the motion: the box's start and end not symmetric, the
    human's shoulder- and elbow-flexion angles alike in trend, and every robot joint's too."""
    task = lift.task
    offset = np.hypot(*(np.asarray(task.box_goal)[:2] - np.asarray(task.box_start)[:2]))
    claims = [
        Claim(
            claim="the box's start and end are not symmetric (the given goal)",
            criterion="the goal is not the start raised straight up: horizontal offset ≥ 1 cm",
            ours=f"horizontal offset {100 * offset:.1f} cm, rise {100 * (task.box_goal[2] - task.box_start[2]):.1f} cm",
            holds=bool(offset >= 0.01),
        )
    ]
    names = list(params.human.joint_names)
    shoulder = lift.human_q[:, names.index("shoulder_flexion")]
    elbow = lift.human_q[:, names.index("elbow_flexion")]
    r = _correlation(shoulder, elbow)
    claims.append(
        Claim(
            claim="the human's shoulder- and elbow-flexion angles have similar trends",
            criterion=f"Pearson's r of the two angle profiles ≥ {TREND_R:g} (our joint conventions)",
            ours=f"r = {r:.2f}; shoulder {np.rad2deg(shoulder[0]):.0f}° → {np.rad2deg(shoulder[-1]):.0f}°, "
            f"elbow {np.rad2deg(elbow[0]):.0f}° → {np.rad2deg(elbow[-1]):.0f}°",
            holds=r >= TREND_R,
        )
    )
    arm = params.robot.actuated
    robot_names = params.robot.joint_names[arm]
    height = lift.box_q[:, 2]
    moving = np.ptp(lift.robot_q[:, arm], axis=0) >= np.deg2rad(STILL_DEG)
    rs = np.array([_correlation(q, height) for q in lift.robot_q[:, arm].T])
    alike = np.abs(rs) >= TREND_R
    odd = [f"{n} (r = {v:.2f})" for n, v, ok, m in zip(robot_names, rs, alike, moving, strict=True) if m and not ok]
    claims.append(
        Claim(
            claim="all the robot's joint angles have similar trends",
            criterion=f"every arm joint that moves ≥ {STILL_DEG:g}° follows the box's height: |r| ≥ {TREND_R:g}",
            ours=f"{int((alike & moving).sum())} of {int(moving.sum())} moving joints"
            + (f"; not: {', '.join(odd)}" if odd else ""),
            holds=not odd,
        )
    )
    return claims


@dataclasses.dataclass(frozen=True)
class Biomechanics:
    """What a biomechanist checks first on a lift.

    human_share: the human's vertical grasp force over the box's weight, at each time point
    (n_time,): 1 the human carries it all, below 0 it pushes the box down.  human_strength:
    the largest |τ| / strength of each physical human joint over the time points, by name.
    at_torque_limit, at_speed_limit: the joints (``agent/joint``) whose |τ| reaches
    :data:`AT_LIMIT` of the bound the NLP holds at the time points (the limit less the torque
    margin), or whose |q̇| reaches :data:`AT_LIMIT` of its speed limit."""

    human_share: np.ndarray
    human_strength: dict
    at_torque_limit: list
    at_speed_limit: list

    @property
    def pushes_down(self) -> bool:
        """The human pushes the box down at some time point."""
        return bool(self.human_share.min() < 0)

    @property
    def plausible(self) -> bool:
        """A lift a biomechanist believes: the human lifts (never pushes down), within its
        strength, and neither agent sits at a torque limit."""
        return not self.pushes_down and max(self.human_strength.values()) <= 1.0 and not self.at_torque_limit


def human_effort(lift) -> float:
    """∫ Σ τ² dt over the human's actuated joints by the trapezoidal rule on the lift's time
    points, N²·m²·s: the paper's objective, whichever objective the lift minimised."""
    params = make_params(lift.task)
    integrand = (lift.human_tau[:, params.human.actuated] ** 2).sum(axis=1)
    return float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(lift.time)))


AT_LIMIT = 0.99
"""A joint is "at its limit" where it reaches this fraction of it."""


def biomechanics(lift) -> Biomechanics:
    """:class:`Biomechanics` of ``lift`` (a :class:`~jaxlift.lift.LiftResult`)."""
    params = make_params(lift.task)
    weight = lift.task.box_mass * abs(GRAVITY[2])
    keep = 1.0 - lift.config.torque_margin
    torque, speed = [], []
    strength = {}
    agents = (("human", params.human, lift.human_tau, lift.human_qd), ("robot", params.robot, lift.robot_tau, lift.robot_qd))
    for agent, chain, tau, qd in agents:
        joints = np.arange(len(chain.joint_names))[chain.actuated]
        ratio = limit_ratios(tau[:, joints], chain.tau_min[joints], chain.tau_max[joints])
        speed_ratio = np.abs(qd[:, joints]) / chain.qd_max[joints]
        for k, j in enumerate(joints):
            name = chain.joint_names[j]
            if agent == "human":
                strength[name] = float(ratio[:, k].max())
            if ratio[:, k].max() >= AT_LIMIT * keep:
                torque.append(f"{agent}/{name}")
            if np.isfinite(chain.qd_max[j]) and speed_ratio[:, k].max() >= AT_LIMIT:
                speed.append(f"{agent}/{name}")
    return Biomechanics(lift.human_wrench[:, 2] / weight, strength, torque, speed)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def _row(*cells) -> str:
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def verdict(lifts: dict) -> list[str]:
    """Sentences, computed from ``lifts`` (objective name → lift of the paper's task), on which
    objective gives a plausible lift (:attr:`Biomechanics.plausible`) and which of the paper's
    claims each reproduces."""
    return _verdict_lines({n: paper_claims(lift) for n, lift in lifts.items()},
                          {n: biomechanics(lift) for n, lift in lifts.items()})


def _verdict_lines(claims_of: dict, bio_of: dict) -> list[str]:
    """:func:`verdict` from each objective's claims and :class:`Biomechanics`, computed once."""
    lines = []
    for name, claims in claims_of.items():
        bio = bio_of[name]
        held = [c for c in claims if c.holds]
        reasons = []
        if bio.pushes_down:
            reasons.append(f"the human pushes the box down (its share of the weight reaches {bio.human_share.min():.2f})")
        if max(bio.human_strength.values()) > 1.0:
            worst = max(bio.human_strength, key=bio.human_strength.get)
            reasons.append(f"{worst} exceeds its strength ({bio.human_strength[worst]:.0%})")
        if bio.at_torque_limit:
            reasons.append("at its torque limit: " + ", ".join(bio.at_torque_limit))
        lines.append(
            f"* `{name}`: {'a plausible lift' if bio.plausible else 'not plausible — ' + '; '.join(reasons)}; "
            f"{len(held)} of {len(claims)} of the paper's claims hold"
            + (f" (not: {'; '.join(c.claim for c in claims if not c.holds)})" if len(held) < len(claims) else "")
            + "."
        )
    return lines


def write_report(lifts, path: str | Path, figures: list[Path] | None = None, default: str | None = None) -> Path:
    """A Markdown reproduction report at ``path`` of ``lifts``: objective name → the lift of one
    task (the paper's, normally) under it, set side by side (a single lift: one column);
    ``default`` names the objective whose figures are shown."""
    from jaxlift.objectives import OBJECTIVES, objective_of

    if not isinstance(lifts, dict):
        lifts = {objective_of(lifts.config) or "lift": lifts}
    path = Path(path)
    names = list(lifts)
    first = lifts[names[0]]
    problem = LiftProblem(first.config)
    counts = problem.counts()
    task = first.task
    claims = {n: paper_claims(lift) for n, lift in lifts.items()}
    bio = {n: biomechanics(lift) for n, lift in lifts.items()}
    heads = [f"`{n}`" for n in names]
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
        "Objectives (`jaxlift.objectives`; `--objective` chooses one):",
        "",
        *(f"* `{n}`: {OBJECTIVES[n].meaning}" + (" — the default" if n == default else "") for n in names if n in OBJECTIVES),
        "",
        "## Problem and solve, beside the paper",
        "",
        _row("", "paper", *heads),
        "|---" * (2 + len(names)) + "|",
        _row("design variables", PAPER["n_variables"], *(counts["n_variables"] for _ in names)),
        _row(
            "constraints",
            PAPER["n_constraints"],
            *(f"{counts['n_constraints']} ({counts['n_equality']} equalities, {counts['n_speed']} linear speed rows)"
              for _ in names),
        ),
        _row("control points / time points", "8 / ?", *(f"{lifts[n].config.n_ctrl} / {lifts[n].config.n_time}" for n in names)),
        _row("solver", PAPER["solver"], *(lifts[n].solver for n in names)),
        _row(
            "status",
            "optimal",
            *(f"{lifts[n].status} ({lifts[n].iterations} iterations, max violation {lifts[n].max_violation:.1e})"
              for n in names),
        ),
        _row(
            "solve time",
            f"{PAPER['solve_time_s']:g} s",
            *(f"{lifts[n].solve_time_s:.1f} s (+ {lifts[n].compile_time_s:.1f} s compile)" for n in names),
        ),
        _row(
            "objective",
            "—",
            *(f"{lifts[n].objective:.6g} (scaled)" for n in names),
        ),
        _row(
            "the human's effort ∫ Σ τ² dt (the paper's objective)",
            "—",
            *(f"{human_effort(lifts[n]):.1f} N²·m²·s" for n in names),
        ),
        "",
        "Our counts differ from the paper's because the formulations differ where the paper leaves",
        'room (`docs/design.md`, "The lifting task and NLP", says how).  Our constraints, family by family',
        "(`jaxlift.constraints.FAMILIES` and the speed rows):",
        "",
        "| family | kind | rows per time point | rows | scaled to | holds |",
        "|---|---|---|---|---|---|",
        *(
            _row(f["name"], f["kind"], f["per_time"] or "—", f["rows"], f["scale"], f["meaning"])
            for f in problem.constraint_table()
        ),
        "",
        *(
            f"`{n}`: the continuous motion, {summary_line(lifts[n].certificate)} (status {lifts[n].status})."
            if lifts[n].certificate is not None
            else f"`{n}`: no certificate of the motion between the time points (a lift stored before them)."
            for n in names
        ),
        "",
        "## The paper's qualitative results (§5)",
        "",
        _row("claim", "criterion", *heads),
        "|---" * (2 + len(names)) + "|",
    ]
    for k, claim in enumerate(claims[names[0]]):
        lines.append(
            _row(
                claim.claim,
                claim.criterion,
                *(("yes" if claims[n][k].holds else "**no**") + f": {claims[n][k].ours}" for n in names),
            )
        )
    lines += [
        "",
        "## What a biomechanist checks first",
        "",
        "The human's share of the box's weight is its vertical grasp force over m·g (below 0: it pushes",
        f"the box down); efforts are peak |τ| over each joint's strength; a joint is at a limit where it reaches "
        f"{AT_LIMIT:.0%} of it.",
        "",
        _row("", *heads),
        "|---" * (1 + len(names)) + "|",
        _row("human's share of the weight at t = 0 / T", *(f"{b.human_share[0]:.2f} / {b.human_share[-1]:.2f}" for b in bio.values())),
        _row("lowest / highest share", *(f"{b.human_share.min():.2f} / {b.human_share.max():.2f}" for b in bio.values())),
        _row("pushes the box down", *("**yes**" if b.pushes_down else "no" for b in bio.values())),
        _row(
            "largest efforts (of strength)",
            *(", ".join(f"{j} {v:.0%}" for j, v in sorted(b.human_strength.items(), key=lambda kv: -kv[1])[:3])
              for b in bio.values()),
        ),
        _row("at a torque limit", *(", ".join(b.at_torque_limit) or "none" for b in bio.values())),
        _row("at a speed limit", *(", ".join(b.at_speed_limit) or "none" for b in bio.values())),
        _row("plausible", *("yes" if b.plausible else "**no**" for b in bio.values())),
        "",
        "## Verdict",
        "",
        *_verdict_lines(claims, bio),
    ]
    if figures:
        lines += ["", f"## Figures{f' (`{default}`)' if default else ''}", ""]
        for f in figures:
            if f.suffix in (".png", ".gif"):
                lines.append(f"![{f.stem}]({f.name})")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def lift_file(directory: str | Path, objective: str) -> Path:
    """Where ``jaxlift paper`` stores the lift of one objective in ``directory``."""
    return Path(directory) / f"paper_lift_{objective}.h5"


def rewrite_report(directory: str | Path) -> Path:
    """Write ``directory/report.md`` again from what ``jaxlift paper --out directory`` stored there
    (its lifts, :func:`lift_file`, and figures), solving nothing: the report the current code makes
    of those lifts."""
    from jaxlift.database import read_lift
    from jaxlift.objectives import DEFAULT_OBJECTIVE, OBJECTIVES

    directory = Path(directory)
    lifts = {n: read_lift(lift_file(directory, n)) for n in OBJECTIVES if lift_file(directory, n).exists()}
    if not lifts:
        raise JaxliftError(f"{directory} holds no lift of `jaxlift paper` (paper_lift_<objective>.h5)")
    figures = sorted(directory.glob("fig*.png")) + sorted(directory.glob("lift.gif"))
    shown = DEFAULT_OBJECTIVE if DEFAULT_OBJECTIVE in lifts else next(iter(lifts))
    return write_report(lifts, directory / "report.md", figures, default=shown)

