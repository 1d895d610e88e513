"""Forward kinematics and Jacobians; the Sawyer flange; the human's anatomical axes."""

import jax
import numpy as np
import pytest
from conftest import random_state

from jaxlift.kinematics import (
    angular_jacobian,
    forward_kinematics,
    joint_transforms,
    point_jacobian,
    point_position,
)
from jaxlift.models.sawyer import neutral_configuration

CHAINS = ["human_arm", "sawyer", "box"]


@pytest.mark.parametrize("name", CHAINS)
def test_frames_are_rigid_and_start_at_the_base(chains, name):
    chain = chains[name]
    q, _, _ = random_state(chain, np.random.default_rng(0))
    frames = np.asarray(forward_kinematics(chain, q))
    assert frames.shape == (chain.n + 1, 4, 4)
    assert np.allclose(frames[0], chain.base)
    R = frames[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    T = np.asarray(joint_transforms(chain, q))
    assert np.allclose(frames[1:], np.einsum("nij,njk->nik", frames[:-1], T), atol=1e-12)


@pytest.mark.parametrize("name", CHAINS)
def test_jacobians_match_autodiff(chains, name):
    chain = chains[name]
    rng = np.random.default_rng(1)
    q, qd, _ = random_state(chain, rng)
    point = rng.normal(size=3) * 0.1
    for link in (-1, chain.n // 2):
        J = np.asarray(point_jacobian(chain, q, point, link))
        J_ad = np.asarray(jax.jacfwd(lambda x, link=link: point_position(chain, x, point, link))(q))
        assert np.allclose(J, J_ad, atol=1e-12)
        # angular velocity from Rdot R^T
        frames, dframes = jax.jvp(lambda x, link=link: forward_kinematics(chain, x)[link], (q,), (qd,))
        W = np.asarray(dframes[:3, :3] @ frames[:3, :3].T)
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.allclose(np.asarray(angular_jacobian(chain, q, link)) @ qd, omega, atol=1e-12)


def test_sawyer_flange_at_neutral(chains):
    chain = chains["sawyer"]
    frames = np.asarray(forward_kinematics(chain, neutral_configuration()))
    arm_base, flange = frames[3], frames[-1]
    in_base = np.linalg.solve(arm_base, flange)[:3, 3]
    assert np.abs(in_base - [0.4496, 0.1603, 0.2158]).max() < 5e-5
    assert np.abs(in_base - [0.44959777805062, 0.16030000000093295, 0.21575405354517307]).max() < 1e-9


def test_sawyer_stands_on_its_pedestal_facing_the_human(chains):
    chain = chains["sawyer"]
    arm_base = np.asarray(forward_kinematics(chain, np.zeros(chain.n)))[3]
    assert np.allclose(arm_base[:3, 3], [1.3, 0.0, 0.9])
    assert np.allclose(arm_base[:3, 0], [-1.0, 0.0, 0.0], atol=1e-12)  # URDF x points at the human
    assert np.allclose(arm_base[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)


def _hand(human, **degrees):
    q = np.zeros(human.n)
    for name, value in degrees.items():
        q[human.index(name)] = np.deg2rad(value)
    frames = np.asarray(forward_kinematics(human, q))
    return frames[-1, :3, 3], frames


def test_human_zero_posture_is_upright_with_the_arm_hanging(chains):
    human = chains["human_arm"]
    hand, frames = _hand(human)
    hip = frames[human.index("global_z") + 1, :3, 3]
    shoulder = frames[human.index("trunk_rotation") + 1, :3, 3]
    assert hip == pytest.approx([0, 0, 0.530 * 1.75])
    assert shoulder[0] == pytest.approx(0) and shoulder[1] < -0.1  # right shoulder: to the right
    assert shoulder[2] == pytest.approx(hip[2] + 0.2961 * 1.75)
    arm = (0.1618 + 0.1545 + 0.0495) * 1.75
    assert hand == pytest.approx(shoulder - [0, 0, arm])


def test_human_positive_angles_have_their_anatomical_names(chains):
    human = chains["human_arm"]
    hand0, frames0 = _hand(human)
    shoulder0 = frames0[human.index("trunk_rotation") + 1, :3, 3]
    # shoulder flexion raises the arm forward, abduction sideways (to the right for a right arm)
    hand, _ = _hand(human, shoulder_flexion=90)
    assert hand[0] > 0.5 and abs(hand[2] - shoulder0[2]) < 1e-9
    hand, _ = _hand(human, shoulder_abduction=90)
    assert hand[1] < shoulder0[1] - 0.5 and abs(hand[2] - shoulder0[2]) < 1e-9
    # elbow flexion brings the hand forward and up
    hand, _ = _hand(human, elbow_flexion=90)
    assert hand[0] > 0.2 and hand[2] > hand0[2] + 0.2
    # internal rotation with the elbow bent swings the forearm toward the belly (left)
    bent, _ = _hand(human, elbow_flexion=90)
    hand, _ = _hand(human, elbow_flexion=90, shoulder_internal_rotation=45)
    assert hand[1] > bent[1] + 0.1
    # trunk flexion bends forward; lateral bending to the right; rotation turns to the left
    _, frames = _hand(human, trunk_flexion=30)
    assert frames[human.index("trunk_rotation") + 1, 0, 3] > 0.2
    _, frames = _hand(human, trunk_lateral_bending=20)
    assert frames[human.index("trunk_rotation") + 1, 1, 3] < shoulder0[1] - 0.1
    hand, _ = _hand(human, elbow_flexion=90, trunk_rotation=30)
    assert hand[1] > bent[1] + 0.1
    # palm: faces the midline (+y) at zero; pronation with the elbow bent turns it down
    R0 = frames0[-1, :3, :3]
    palm = R0.T @ np.array([0.0, 1.0, 0.0])
    _, frames = _hand(human, elbow_flexion=90, forearm_pronation=90)
    assert frames[-1, :3, :3] @ palm == pytest.approx([0, 0, -1], abs=1e-9)
    # wrist flexion moves the hand toward the palm, ulnar deviation toward the little finger (back)
    hand, _ = _hand(human, wrist_flexion=30)
    assert hand[1] > hand0[1] + 0.02
    hand, _ = _hand(human, wrist_ulnar_deviation=30)
    assert hand[0] < hand0[0] - 0.02


def test_box_joints_translate_and_turn_about_world_axes(chains):
    box = chains["box"]
    q = np.array([0.3, -0.2, 0.9, 0.0, 0.0, 0.0])
    frames = np.asarray(forward_kinematics(box, q))
    assert frames[-1, :3, 3] == pytest.approx(q[:3])
    axes = frames[3:6, :3, 2]
    assert np.allclose(axes, np.eye(3), atol=1e-12)  # roll, pitch, yaw axes at zero rotation
