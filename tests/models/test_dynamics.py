"""Inverse dynamics against Euler-Lagrange, Pinocchio, the URDF reference torques and Newton-Euler."""

import json
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_state, random_wrench
from hypothesis import given, settings
from hypothesis import strategies as st
from lagrange import euler_lagrange

from jaxlift.dynamics import (
    GRAVITY,
    Wrench,
    inverse_dynamics,
    inverse_dynamics_with_frames,
    pseudo_inertia,
    velocity_hessian,
    weighted_inverse_dynamics,
)
from jaxlift.kinematics import forward_kinematics
from jaxlift.models.pinocchio import rnea, to_pinocchio

CHAINS = ["human_arm", "sawyer", "box"]
REFERENCE = json.loads((Path(__file__).parents[1] / "data" / "sawyer_reference_torques.json").read_text())


@partial(jax.jit, static_argnames=())
def _ours(chain, q, qd, qdd, f, m, p, g):
    return inverse_dynamics(chain, q, qd, qdd, gravity=g, wrench=Wrench(f, m, p))


@jax.jit
def _lagrange(chain, q, qd, qdd, f, m, p, g):
    return euler_lagrange(chain, q, qd, qdd, g, f, m, p)


@pytest.mark.parametrize("name", CHAINS)
@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_matches_euler_lagrange(chains, name, seed):
    chain = chains[name]
    rng = np.random.default_rng(seed)
    q, qd, qdd = random_state(chain, rng)
    f, m, p = random_wrench(rng)
    g = np.array(GRAVITY) + rng.normal(size=3)  # any gravity vector, not only the default
    ours = np.asarray(_ours(chain, q, qd, qdd, f, m, p, g))
    reference = np.asarray(_lagrange(chain, q, qd, qdd, f, m, p, g))
    assert np.linalg.norm(ours - reference) <= 1e-8 * np.linalg.norm(reference)


@pytest.mark.parametrize("name", CHAINS)
def test_matches_pinocchio_rnea(chains, name):
    chain = chains[name]
    model = to_pinocchio(chain)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(20):
        q, qd, qdd = random_state(chain, rng)
        f, m, p = random_wrench(rng)
        ours = np.asarray(_ours(chain, q, qd, qdd, f, m, p, np.array(GRAVITY)))
        theirs = rnea(model, q, qd, qdd, f, m, p)
        worst = max(worst, np.abs(ours - theirs).max())
        assert np.abs(theirs).max() > 1.0  # a state that exercises the dynamics
    assert worst <= 1e-9


def test_pinocchio_model_has_prismatic_joints(chains):
    model = to_pinocchio(chains["box"])
    assert [model.joints[i].shortname() for i in range(1, 7)] == ["JointModelPZ"] * 3 + ["JointModelRZ"] * 3


@pytest.mark.parametrize("case", range(len(REFERENCE["cases"])))
def test_sawyer_reproduces_urdf_reference_torques(chains, case):
    chain = chains["sawyer"]
    data = REFERENCE["cases"][case]
    q = np.concatenate([np.zeros(3), data["q"]])
    qd = np.concatenate([np.zeros(3), data["qd"]])
    qdd = np.concatenate([np.zeros(3), data["qdd"]])
    arm_base = np.asarray(forward_kinematics(chain, q))[3]
    # the flange pushes on the environment with f (arm-base frame): the environment pushes back with -f
    f_world = -arm_base[:3, :3] @ np.asarray(data["flange_force_on_environment"])
    tau = np.asarray(_ours(chain, q, qd, qdd, f_world, np.zeros(3), np.zeros(3), np.array(GRAVITY)))
    assert np.abs(tau[3:] - data["tau_with_force"]).max() <= 1e-6
    tau_free = np.asarray(inverse_dynamics(chain, q, qd, qdd))
    assert np.abs(tau_free[3:] - data["tau_free"]).max() <= 1e-6


def test_box_generalized_forces_are_its_newton_euler_residual(chains):
    box = chains["box"]
    rng = np.random.default_rng(3)
    size = np.array([0.3, 0.4, 0.2])

    def omega(q, qd):
        frames, dframes = jax.jvp(lambda x: forward_kinematics(box, x), (q,), (qd,))
        W = dframes[-1, :3, :3] @ frames[-1, :3, :3].T
        return jnp.array([W[2, 1], W[0, 2], W[1, 0]])

    @jax.jit
    def ours_and_kinematics(q, qd, qdd, wrench):
        """τ, the frames, ω and ω̇ (ω̇ by differentiating ω along the motion)."""
        tau = inverse_dynamics(box, q, qd, qdd, wrench=wrench)
        w, w_dot = jax.jvp(omega, (q, qd), (qd, qdd))
        return tau, forward_kinematics(box, q), w, w_dot

    for _ in range(10):
        q, qd, qdd = random_state(box, rng)
        # two grasp forces at points on the box and two couples
        forces = 60 * rng.normal(size=(2, 3))
        moments = 3 * rng.normal(size=(2, 3))
        points = (rng.uniform(-0.5, 0.5, size=(2, 3))) * size
        wrench = Wrench(forces, moments, points)
        tau, frames, w, w_dot = map(np.asarray, ours_and_kinematics(q, qd, qdd, wrench))
        R, centre = frames[-1, :3, :3], frames[-1, :3, 3]
        m, inertia = box.mass[-1], R @ box.inertia[-1] @ R.T
        points_world = points @ R.T + centre
        force_residual = m * (qdd[:3] - np.array(GRAVITY)) - forces.sum(0)
        moment_residual = (inertia @ w_dot + np.cross(w, inertia @ w)
                           - moments.sum(0) - np.cross(points_world - centre, forces).sum(0))
        axes = frames[3:6, :3, 2]  # the rotation joints' axes in the world
        expected = np.concatenate([force_residual, axes @ moment_residual])
        assert np.abs(tau - expected).max() <= 1e-9
        # the map is invertible away from gimbal lock: zero generalized forces <=> equilibrium
        assert abs(np.linalg.det(axes)) > 1e-3


def test_static_box_held_by_balanced_grasps_needs_no_generalized_force(chains):
    box = chains["box"]
    q = np.array([0.6, 0.1, 0.8, 0.1, -0.2, 0.3])
    half = 0.15
    frame = np.asarray(forward_kinematics(box, q))[-1]
    # two vertical forces, symmetric about the centre along the box's own axis
    axis = frame[:3, :3] @ np.array([0.0, 0.0, 1.0])
    points = np.array([[0, 0, -half], [0, 0, half]])
    weight = box.mass[-1] * 9.81
    forces = np.array([[0, 0, weight / 2], [0, 0, weight / 2]])
    tau = np.asarray(inverse_dynamics(box, q, np.zeros(6), np.zeros(6),
                                      wrench=Wrench(forces, np.zeros((2, 3)), points)))
    assert np.abs(tau).max() <= 1e-10
    assert np.linalg.norm(axis) == pytest.approx(1.0)
    unbalanced = np.asarray(inverse_dynamics(box, q, np.zeros(6), np.zeros(6),
                                             wrench=Wrench(forces * [[1], [0]], np.zeros((2, 3)), points)))
    assert unbalanced[2] == pytest.approx(weight / 2)


@pytest.mark.parametrize("name", CHAINS)
def test_vmap_over_states_equals_one_by_one(chains, name):
    chain = chains[name]
    rng = np.random.default_rng(11)
    states = [random_state(chain, rng) for _ in range(5)]
    q, qd, qdd = (np.stack(x) for x in zip(*states, strict=True))
    batched = jax.jit(jax.vmap(lambda a, b, c: inverse_dynamics(chain, a, b, c)))(q, qd, qdd)
    single = np.stack([np.asarray(inverse_dynamics(chain, *s)) for s in states])
    assert np.abs(np.asarray(batched) - single).max() <= 1e-10


def test_vmap_over_human_sizes(chains):
    from jaxlift.models import human_arm

    humans = [human_arm(h, m, s) for h, m, s in [(1.6, 55, "female"), (1.75, 75, "male"), (1.9, 95, "male")]]
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *humans)
    rng = np.random.default_rng(5)
    q, qd, qdd = random_state(humans[0], rng)
    one = jax.jit(lambda c: inverse_dynamics(c, q, qd, qdd))
    batched = jax.jit(jax.vmap(one))(stacked)
    for k, human in enumerate(humans):
        assert np.abs(np.asarray(batched[k]) - np.asarray(one(human))).max() <= 1e-10
    assert not np.allclose(batched[0], batched[2])


def test_pseudo_inertia_of_a_point_mass():
    J = np.asarray(pseudo_inertia(np.array(2.0), np.array([0.1, -0.2, 0.3]), np.zeros((3, 3))))
    r = np.array([0.1, -0.2, 0.3, 1.0])
    assert np.allclose(J, 2.0 * np.outer(r, r), atol=1e-15)


def test_wrench_is_linear_and_acts_on_the_chain(chains):
    chain = chains["sawyer"]
    q = np.concatenate([np.zeros(3), [0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161]])
    zero = np.zeros(chain.n)
    free = np.asarray(inverse_dynamics(chain, q, zero, zero))
    up = Wrench(np.array([0.0, 0.0, 49.05]), np.zeros(3), np.zeros(3))
    lifted = np.asarray(inverse_dynamics(chain, q, zero, zero, wrench=up))
    # pushing up on the flange helps carry the arm: the vertical global joint needs 49.05 N less
    assert lifted[2] == pytest.approx(free[2] - 49.05)
    assert free[2] == pytest.approx(float(np.sum(chain.mass)) * 9.81)


def test_chunked_batch_equals_vmap(chains):
    from jaxlift.dynamics import inverse_dynamics_batch

    chain = chains["sawyer"]
    rng = np.random.default_rng(12)
    states = [random_state(chain, rng) for _ in range(37)]  # not a multiple of the chunk size
    q, qd, qdd = (np.stack(x) for x in zip(*states, strict=True))
    wrench = Wrench(rng.normal(size=(37, 3)), rng.normal(size=(37, 3)), rng.normal(size=(37, 3)))
    chunked = inverse_dynamics_batch(chain, q, qd, qdd, wrench=wrench, chunk_size=8)
    one = jax.vmap(lambda a, b, c, w: inverse_dynamics(chain, a, b, c, wrench=w))
    vmapped = jax.jit(one)(q, qd, qdd, wrench)
    assert np.abs(np.asarray(chunked) - np.asarray(vmapped)).max() <= 1e-10
    assert chunked.shape == (37, chain.n)


@pytest.mark.parametrize("name", CHAINS)
def test_weighted_inverse_dynamics_and_frames(chains, name):
    """weights · τ in one forward recursion equals weights · inverse_dynamics, with one wrench or
    two, and both return the frames of forward_kinematics; so do their Hessians w.r.t. the state
    for fixed weights."""
    chain = chains[name]
    rng = np.random.default_rng(11)
    g = np.array(GRAVITY) + rng.normal(size=3)
    two = [random_wrench(rng) for _ in range(2)]
    wrenches = [None, Wrench(*two[0]), Wrench(*(np.stack(parts) for parts in zip(*two, strict=True)))]

    @jax.jit
    def three_ways(q, qd, qdd, y, wrench):
        return (
            inverse_dynamics_with_frames(chain, q, qd, qdd, gravity=g, wrench=wrench),
            weighted_inverse_dynamics(chain, q, qd, qdd, y, gravity=g, wrench=wrench),
            inverse_dynamics(chain, q, qd, qdd, gravity=g, wrench=wrench),
        )

    for wrench in wrenches:
        q, qd, qdd = random_state(chain, rng)
        y = rng.normal(size=chain.n)
        (tau, frames), (power, frames_w), plain = three_ways(q, qd, qdd, y, wrench)
        assert np.allclose(tau, plain, rtol=0, atol=1e-12)
        assert float(power) == pytest.approx(float(y @ np.asarray(tau)), rel=1e-12, abs=1e-10)
        reference = np.asarray(forward_kinematics(chain, q))
        assert np.allclose(frames, reference, atol=1e-14) and np.allclose(frames_w, reference, atol=1e-14)

    def state(v):
        return v[: chain.n], v[chain.n : 2 * chain.n], v[2 * chain.n :]

    v = np.concatenate(random_state(chain, rng))
    wrench = Wrench(*two[0])
    ours = jax.jit(jax.hessian(lambda v: weighted_inverse_dynamics(chain, *state(v), y, wrench=wrench)[0]))(v)
    reference = jax.jit(jax.hessian(lambda v: y @ inverse_dynamics(chain, *state(v), wrench=wrench)))(v)
    assert np.allclose(ours, reference, rtol=0, atol=1e-10 * (1 + np.abs(reference).max()))


@pytest.mark.parametrize("name", CHAINS)
def test_velocity_hessian_is_the_autodiff_hessian_in_the_velocities(chains, name):
    """velocity_hessian (closed form in world twists) equals ∂²(y · τ)/∂q̇² by autodiff of the
    two-scan inverse dynamics, with gravity and a wrench (neither enters), at random states."""
    chain = chains[name]
    rng = np.random.default_rng(5)
    reference_of = jax.jit(
        jax.hessian(lambda qd, q, qdd, y, w: y @ inverse_dynamics(chain, q, qd, qdd, wrench=w))
    )
    for _ in range(3):
        q, qd, qdd = random_state(chain, rng)
        y = rng.normal(size=chain.n)
        wrench = Wrench(*random_wrench(rng))
        reference = np.asarray(reference_of(qd, q, qdd, y, wrench))
        ours = np.asarray(velocity_hessian(chain, forward_kinematics(chain, q), y))
        assert np.abs(reference).max() > 1e-3  # not trivially zero
        assert np.allclose(ours, reference, rtol=0, atol=1e-12 * (1 + np.abs(reference).max()))
