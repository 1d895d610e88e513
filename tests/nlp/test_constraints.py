"""The cost of change: a constraint family is one declaration, a robot is one data file.

A toy family (a floor under the box) added by one :class:`~jaxlift.constraints.Family` gets its
rows, offsets and labels and is evaluated and differentiated by the NLP's own code; a two-link
planar arm built from a dict alone has the dynamics of the closed-form Euler-Lagrange equations,
and the NLP builds, evaluates and differentiates with it as the robot.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from lagrange import euler_lagrange

from jaxlift.constraints import FAMILIES, INEQ, Agents, Family
from jaxlift.dynamics import GRAVITY, inverse_dynamics
from jaxlift.errors import JaxliftError
from jaxlift.kinematics import forward_kinematics
from jaxlift.models import BOX, HUMAN_ARM, SAWYER, chain_from_dict, make_chain
from jaxlift.models.chain import Agent
from jaxlift.problem import PROGRESS_ROW, LiftProblem, ProblemConfig, make_params
from jaxlift.task import paper_task

CONFIG = ProblemConfig(n_ctrl=8, n_time=6)
FLOOR = 0.3  # m, the toy family's floor under the box centre

BOX_FLOOR = Family(
    "box_floor", INEQ, 1, lambda p: (FLOOR - p.qb[2])[None], "m", "the box centre 0.3 m above the floor"
)


def test_the_default_declarations_give_the_hand_laid_rows():
    problem = LiftProblem(CONFIG)
    offsets = problem.layout.offsets[INEQ]
    assert [(k, s.start, s.stop) for k, s in offsets.items()] == [
        ("human_torque", 0, 20), ("robot_torque", 20, 34), ("robot_couple", 34, 40),
        ("box_progress", 40, 41), ("box_front", 41, 42),
    ]
    assert PROGRESS_ROW == 40 and problem.n_ineq_per_time == 42 and problem.n_eq_per_time == 6
    eq, ineq = problem.constraint_labels()
    assert (len(eq), len(ineq)) == (problem.n_eq, problem.n_ineq)
    progress = [name for name in ineq if "box_progress" in name]
    assert progress == [f"t{t}/box_progress[0]" for t in range(1, 5)]  # not at t = 0 and T
    assert ineq[:2] == ["t0/human_torque[trunk_lateral_bending+]", "t0/human_torque[trunk_flexion+]"]
    assert eq[3] == "t0/flange_grasp[x]" and ineq[-1] == "joint_speed-[right_j6/4]"
    assert sum(f["rows"] for f in problem.constraint_table()) == problem.n_eq + problem.n_ineq


@pytest.fixture(scope="module")
def floored():
    problem = LiftProblem(CONFIG, families=FAMILIES + (BOX_FLOOR,))
    params = make_params(paper_task())
    x0 = jax.jit(problem.initial_guess)(params)
    return problem, params, x0


def test_a_family_added_by_one_declaration_gets_its_rows_offsets_and_labels(floored):
    problem, _, _ = floored
    base = LiftProblem(CONFIG)
    nt = CONFIG.n_time
    assert problem.n_ineq_per_time == base.n_ineq_per_time + 1
    assert problem.layout.offsets[INEQ]["box_floor"] == slice(42, 43)
    assert problem.n_ineq == base.n_ineq + nt and problem.n_eq == base.n_eq
    assert problem.counts()["n_constraints"] == base.counts()["n_constraints"] + nt
    _, labels = problem.constraint_labels()
    floor_rows = [i for i, name in enumerate(labels) if "/box_floor[" in name]
    # one row per time point, after each point's box_front row
    assert [labels[i] for i in floor_rows] == [f"t{t}/box_floor[0]" for t in range(nt)]
    assert all(labels[i - 1].endswith("/box_front[0]") for i in floor_rows)


@pytest.mark.slow
def test_the_added_family_is_evaluated_and_differentiated_by_the_nlp(floored):
    problem, params, x0 = floored
    base = LiftProblem(CONFIG)
    rng = np.random.default_rng(3)
    x = np.asarray(x0) + 0.01 * rng.normal(size=x0.shape)
    ev = jax.jit(problem.evaluate)(x, params)
    _, labels = problem.constraint_labels()
    floor_rows = np.array([i for i, name in enumerate(labels) if "/box_floor[" in name])
    box_height = np.asarray(ev.profiles.box[0])[:, 2]
    assert np.array_equal(np.asarray(ev.ineq)[floor_rows], FLOOR - box_height)
    others = np.setdiff1d(np.arange(problem.n_ineq), floor_rows)
    assert np.array_equal(np.asarray(ev.ineq)[others], np.asarray(jax.jit(base.evaluate)(x, params).ineq))
    # its Jacobian rows by the NLP's chain rule: the box's height basis, by forward mode of evaluate
    (_, _, g, _, _, Jg), _ = jax.jit(problem.linearize_with_jacobians)(x, params)
    assert np.array_equal(np.asarray(g), np.asarray(ev.ineq))
    V = rng.normal(size=(problem.n_variables, 2))
    Jv = jax.jit(jax.vmap(lambda v: jax.jvp(lambda y: problem.evaluate(y, params).ineq, (x,), (v,))[1],
                          in_axes=1, out_axes=1))(V)
    assert np.allclose(np.asarray(Jg) @ V, Jv, atol=1e-9 * (1 + np.abs(Jv).max()))
    assert np.abs(np.asarray(Jg)[floor_rows[1:-1]]).max() > 0


# ------------------------------------------------------------------ a two-link robot from data
L1, L2, LC1, LC2, M1, M2, I1, I2 = 0.5, 0.4, 0.2, 0.15, 3.0, 2.0, 0.08, 0.05


def _two_link_data() -> dict:
    """A planar two-link arm (standard DH, a = link lengths) in the world's x-z plane, base 1 m up."""
    def link(name, length, lc, mass, izz):
        return {
            "name": name, "type": "revolute", "role": "actuated",
            "theta0": 0.0, "d": 0.0, "a": length, "alpha": 0.0,
            "q_lower": -3.0, "q_upper": 3.0, "tau_max": 60.0, "qd_max": 2.0,
            "mass": mass, "com": [lc - length, 0.0, 0.0],
            "inertia": [[0.001, 0.0, 0.0], [0.0, izz, 0.0], [0.0, 0.0, izz]],
        }

    # frame 0: x along world x, y along world z (up), z along −world y: the arm moves in x-z
    base = [[1.0, 0.0, 0.0, 1.2], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
    return {"name": "two_link", "base": base,
            "joints": [link("shoulder", L1, LC1, M1, I1), link("elbow", L2, LC2, M2, I2)]}


def _closed_form(q, qd, qdd, g=9.81):
    """The textbook two-link planar arm (angles from the horizontal, gravity −g along the plane's up)."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    m11 = M1 * LC1**2 + I1 + M2 * (L1**2 + LC2**2 + 2 * L1 * LC2 * c2) + I2
    m12 = M2 * (LC2**2 + L1 * LC2 * c2) + I2
    m22 = M2 * LC2**2 + I2
    h = M2 * L1 * LC2 * s2
    g1 = (M1 * LC1 + M2 * L1) * g * np.cos(q[0]) + M2 * LC2 * g * np.cos(q[0] + q[1])
    g2 = M2 * LC2 * g * np.cos(q[0] + q[1])
    return np.array([
        m11 * qdd[0] + m12 * qdd[1] - h * (2 * qd[0] * qd[1] + qd[1] ** 2) + g1,
        m12 * qdd[0] + m22 * qdd[1] + h * qd[0] ** 2 + g2,
    ])


@pytest.mark.slow
def test_a_two_link_chain_from_data_has_the_closed_form_dynamics():
    chain = chain_from_dict(_two_link_data(), source="two_link")
    assert chain.agent == Agent("two_link", ("shoulder", "elbow"), ("actuated", "actuated"))
    assert np.isclose(np.linalg.norm(GRAVITY), 9.81) and GRAVITY[2] < 0
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, qd, qdd = rng.uniform(-2, 2, size=(3, 2))
        tau = np.asarray(inverse_dynamics(chain, q, qd, qdd, gravity=GRAVITY))
        assert np.allclose(tau, _closed_form(q, qd, qdd, g=-GRAVITY[2]), rtol=0, atol=1e-10)
        reference = euler_lagrange(chain, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd), GRAVITY)
        assert np.allclose(tau, np.asarray(reference), rtol=0, atol=1e-10)


@pytest.mark.slow
def test_the_nlp_builds_evaluates_and_differentiates_with_a_two_link_robot_from_data():
    chain = chain_from_dict(_two_link_data(), source="two_link")
    problem = LiftProblem(CONFIG, agents=Agents(HUMAN_ARM, chain.agent, BOX))
    nf, nt = problem.n_free, CONFIG.n_time
    assert problem.variables == {"human": (11, nf), "robot": (2, nf), "box": (6, 2), "wrench": (nt, 6)}
    assert problem.n_variables == (11 + 2) * nf + 6 * 2 + 6 * nt
    assert problem.n_ineq_per_time == 20 + 4 + 6 + 2 and problem.n_y == 10 + 3 + 2 + 3 + 24
    speed_points = problem.speed_map.shape[0]
    assert problem.n_ineq == (32 * nt - 2) + 2 * 13 * speed_points
    assert problem.layout.offsets[INEQ]["box_progress"].start == 30
    _, labels = problem.constraint_labels()
    assert labels[20:24] == ["t0/robot_torque[shoulder+]", "t0/robot_torque[elbow+]",
                             "t0/robot_torque[shoulder-]", "t0/robot_torque[elbow-]"]

    params = make_params(paper_task())._replace(robot=chain)
    with pytest.raises(JaxliftError, match="params.robot"):
        LiftProblem(CONFIG).evaluate(jnp.zeros(LiftProblem(CONFIG).n_variables), params)
    rng = np.random.default_rng(5)
    x = jax.jit(problem.initial_guess)(params) + 0.01 * rng.normal(size=problem.n_variables)
    ev = jax.jit(problem.evaluate)(x, params)
    assert ev.robot_tau.shape == (nt, 2) and ev.ineq.shape == (problem.n_ineq,)
    # the robot's torque rows are its two joints' torques over their limits, less the margin
    tau = np.asarray(ev.robot_tau)
    rows = np.asarray(ev.ineq)[[labels.index(f"t1/robot_torque[{j}+]") for j in ("shoulder", "elbow")]]
    assert np.allclose(rows, (tau[1] - 60.0) / 60.0 + CONFIG.torque_margin, rtol=0, atol=1e-12)
    # the flange rows: the arm's tip (by its own forward kinematics) against the box's robot grasp point
    physics = jax.vmap(problem.physics, in_axes=(0, None))(problem.lift(x, params), params)
    tip = jax.vmap(lambda q: forward_kinematics(chain, q)[-1, :3, 3])(jnp.asarray(ev.profiles.robot[0]))
    flange_rows = np.asarray(ev.eq).reshape(nt, 6)[:, 3:]
    robot_points = np.asarray(physics.grasp_points)[:, 1]
    assert np.allclose(flange_rows, np.asarray(tip) - robot_points, rtol=0, atol=1e-12)
    (r, c, g, Jr, Jc, Jg), _ = jax.jit(problem.linearize_with_jacobians)(x, params)
    V = rng.normal(size=(problem.n_variables, 2))

    def stacked(y):
        e = problem.evaluate(y, params)
        return e.residuals, e.eq, e.ineq

    _, forward = jax.jit(jax.vmap(lambda v: jax.jvp(stacked, (x,), (v,)), in_axes=1, out_axes=1))(V)
    for J, Jv in zip((Jr, Jc, Jg), forward, strict=True):
        assert np.allclose(np.asarray(J) @ V, Jv, atol=1e-9 * (1 + np.abs(Jv).max()))


# ------------------------------------------------------------------ roles are checked data
def test_roles_come_from_the_data_files():
    assert (HUMAN_ARM.free, HUMAN_ARM.actuated) == (slice(2, 13), slice(3, 13))
    assert (SAWYER.free, SAWYER.actuated) == (slice(3, 10), slice(3, 10))
    assert (BOX.free, BOX.actuated) == (slice(0, 6), slice(0, 0))


@pytest.mark.parametrize(
    ("roles", "message"),
    [(["actuated", "fixed", "actuated"], "contiguous"), (["actuated", "spinning", "fixed"], "role"),
     (["fixed", "actuated"], "2 joint roles for 3")],
)
def test_bad_roles_are_refused(roles, message):
    n = 3
    fields = dict(name="c", joint_names=["a", "b", "c"], joint_types=["revolute"] * n, theta0=[0.0] * n,
                  d=[0.0] * n, a=[0.1] * n, alpha=[0.0] * n, mass=[1.0] * n, com=np.zeros((n, 3)),
                  inertia=np.zeros((n, 3, 3)), q_lower=[-1.0] * n, q_upper=[1.0] * n, tau_max=[5.0] * n)
    with pytest.raises(JaxliftError, match=message):
        make_chain(**fields, joint_roles=roles)
