"""The reproduction report's claims and biomechanics checks, each decided by its criterion on lifts
built to pass or fail it; the report sets objectives side by side from those numbers."""

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fake_lifts import fake_result

from jaxlift.database import read_lift
from jaxlift.dynamics import GRAVITY
from jaxlift.objectives import OBJECTIVES
from jaxlift.problem import make_params
from jaxlift.report import (
    AT_LIMIT,
    biomechanics,
    human_effort,
    paper_claims,
    rewrite_report,
    verdict,
    write_report,
)
from jaxlift.task import paper_task

TASK = paper_task()
PARAMS = make_params(TASK)
HUMAN = list(PARAMS.human.joint_names)


def lift_with(**arrays):
    """A fake lift of the paper's task (5 time points) with some arrays replaced; torques small."""
    lift = fake_result(TASK, seed=1)
    calm = {"human_tau": 0.01 * lift.human_tau, "robot_tau": 0.01 * lift.robot_tau}
    calm |= {"human_qd": 0 * lift.human_qd, "robot_qd": 0 * lift.robot_qd}
    return dataclasses.replace(lift, **(calm | arrays))


def claim(lift, words):
    return next(c for c in paper_claims(lift) if words in c.claim)


def test_trend_claims_follow_their_criteria():
    t = np.linspace(0.0, 1.0, 5)
    lift = fake_result(TASK, seed=1)
    q = lift.human_q.copy()
    q[:, HUMAN.index("shoulder_flexion")] = t
    q[:, HUMAN.index("elbow_flexion")] = 2 * t + 0.05 * np.sin(7 * t)
    assert claim(dataclasses.replace(lift, human_q=q), "elbow-flexion").holds
    q[:, HUMAN.index("elbow_flexion")] = -t
    assert not claim(dataclasses.replace(lift, human_q=q), "elbow-flexion").holds
    box = lift.box_q.copy()
    box[:, 2] = 0.2 + 0.5 * t**2
    robot = np.zeros_like(lift.robot_q)
    robot[:, 3:] = np.outer(t**2, np.linspace(-1, 1, 7) + 0.1)  # each joint along the box's height
    assert claim(dataclasses.replace(lift, box_q=box, robot_q=robot), "robot's joint angles").holds
    robot[:, 5] = np.sin(6 * t)  # one joint of its own
    c = claim(dataclasses.replace(lift, box_q=box, robot_q=robot), "robot's joint angles")
    assert not c.holds and "right_j2" in c.ours
    robot[:, 5] = 0.001  # still: no trend to compare
    assert claim(dataclasses.replace(lift, box_q=box, robot_q=robot), "robot's joint angles").holds
    assert claim(lift, "not symmetric").holds  # the paper's goal is 7.5 cm from above the start
    straight = TASK.replace(box_goal=(*TASK.box_start[:2], TASK.box_goal[2]))
    assert not claim(dataclasses.replace(lift, task=straight), "not symmetric").holds


def test_biomechanics_checks():
    weight = TASK.box_mass * abs(GRAVITY[2])
    wrench = np.zeros((5, 6))
    wrench[:, 2] = weight * np.array([0.5, 0.4, 0.3, 0.4, 0.5])
    lift = lift_with(human_wrench=wrench)
    bio = biomechanics(lift)
    assert np.allclose(bio.human_share, [0.5, 0.4, 0.3, 0.4, 0.5]) and not bio.pushes_down
    assert bio.plausible and bio.at_torque_limit == [] and bio.at_speed_limit == []
    wrench[2, 2] = -0.1 * weight
    assert biomechanics(lift_with(human_wrench=wrench)).pushes_down
    assert not biomechanics(lift_with(human_wrench=wrench)).plausible
    # a robot joint at the bound the NLP holds (the limit less the margin) and a human one past its strength
    tau_r = np.zeros_like(lift.robot_tau)
    j1 = list(PARAMS.robot.joint_names).index("right_j1")
    tau_r[3, j1] = -(1 - lift.config.torque_margin) * PARAMS.robot.tau_max[j1]
    tau_h = np.zeros_like(lift.human_tau)
    e = HUMAN.index("elbow_flexion")
    tau_h[1, e] = 1.2 * PARAMS.human.tau_max[e]
    qd = np.zeros_like(lift.robot_qd)
    qd[2, j1] = AT_LIMIT * PARAMS.robot.qd_max[j1]
    wrench[2, 2] = 0.3 * weight
    bio = biomechanics(lift_with(human_wrench=wrench, robot_tau=tau_r, human_tau=tau_h, robot_qd=qd))
    assert bio.at_torque_limit == ["human/elbow_flexion", "robot/right_j1"]
    assert bio.at_speed_limit == ["robot/right_j1"]
    assert bio.human_strength["elbow_flexion"] == pytest.approx(1.2) and not bio.plausible


def test_the_report_sets_objectives_side_by_side(tmp_path):
    weight = TASK.box_mass * abs(GRAVITY[2])
    up, down = np.zeros((5, 6)), np.zeros((5, 6))
    up[:, 2], down[:, 2] = 0.4 * weight, -0.2 * weight
    lifts = {"paper": lift_with(human_wrench=down), "strength": lift_with(human_wrench=up)}
    text = write_report(lifts, tmp_path / "report.md", default="strength").read_text()
    assert "| claim | criterion | `paper` | `strength` |" in text
    assert "| human's share of the weight at t = 0 / T | -0.20 / -0.20 | 0.40 / 0.40 |" in text
    assert "| pushes the box down | **yes** | no |" in text
    lines = verdict(lifts)
    pushes = "* `paper`: not plausible — the human pushes the box down (its share of the weight reaches -0.2"
    assert lines[0].startswith(pushes)
    assert lines[1].startswith("* `strength`: a plausible lift;") and all(line in text for line in lines)
    n_claims = len(paper_claims(lifts["paper"]))
    held = sum(c.holds for c in paper_claims(lifts["strength"]))
    assert f"{held} of {n_claims} of the paper's claims hold" in lines[1]


def test_human_effort_is_the_papers_objective_of_the_lift():
    """On a paper-objective lift, human_effort is what the NLP computes as its physical objective."""
    lift = fake_result(TASK, seed=3)
    tau = lift.human_tau[:, PARAMS.human.actuated]
    h = lift.time[1] - lift.time[0]
    w = np.full(len(lift.time), h)
    w[[0, -1]] = h / 2
    assert human_effort(lift) == pytest.approx(float(w @ (tau**2).sum(1)), rel=1e-12)


PAPER_DIR = Path(__file__).resolve().parents[2] / "docs" / "paper"


def test_the_committed_report_is_what_the_code_makes_of_its_lifts(tmp_path):
    """docs/paper/report.md is, byte for byte, the report the current code writes from the lifts
    stored beside it (`jaxlift paper --out docs/paper` regenerates both; README, "Five minutes
    from the shell")."""
    for f in PAPER_DIR.iterdir():
        if f.suffix == ".h5":
            shutil.copy(f, tmp_path / f.name)
        elif f.suffix in (".png", ".gif"):
            (tmp_path / f.name).touch()  # the report names the figures only
    assert sorted(p.name for p in tmp_path.glob("*.h5")) == [f"paper_lift_{n}.h5" for n in sorted(OBJECTIVES)]
    assert rewrite_report(tmp_path).read_text() == (PAPER_DIR / "report.md").read_text()


@pytest.mark.slow
def test_the_committed_lifts_are_what_jaxlift_paper_solves(tmp_path):
    """`jaxlift paper --out DIR`, run as a user runs it (the CLI's own runtime: not the tests' pools
    of two threads, in which the human_robot lift settles in another local optimum, 12 % higher),
    solves the paper's task to the lifts committed in docs/paper under each objective: status,
    objective to 1e-6, every claim's and check's verdict — the committed report does not drift from
    the code's figures."""
    ours = ("XLA_FLAGS", "JAXLIFT_CPU_THREADS", "JAXLIFT_DEVICES")
    env = {k: v for k, v in os.environ.items() if k not in ours}
    run = subprocess.run([sys.executable, "-m", "jaxlift", "paper", "--out", str(tmp_path)], env=env,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    for name in OBJECTIVES:
        stored = read_lift(PAPER_DIR / f"paper_lift_{name}.h5")
        lift = read_lift(tmp_path / f"paper_lift_{name}.h5")
        assert lift.status == stored.status and lift.config == stored.config, name
        assert lift.objective == pytest.approx(stored.objective, rel=1e-6), name
        assert [c.holds for c in paper_claims(lift)] == [c.holds for c in paper_claims(stored)], name
        assert biomechanics(lift).plausible == biomechanics(stored).plausible, name
