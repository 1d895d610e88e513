"""Chains as data: fields, anthropometry, inertials, files and validation."""

import json

import jax
import numpy as np
import pytest

from jaxlift import JaxliftError, models
from jaxlift.models import chain_to_dict, load_chain, make_chain, save_chain

FIELDS = ["theta0", "d", "a", "alpha", "mass", "q_lower", "q_upper", "tau_max", "tau_min", "qd_max"]


@pytest.mark.parametrize("name, n", [("human_arm", 13), ("sawyer", 10), ("box", 6)])
def test_every_chain_exposes_its_fields(chains, name, n):
    chain = chains[name]
    assert chain.n == n and len(chain.joint_names) == n and len(chain.joint_types) == n
    for field in FIELDS:
        assert np.shape(getattr(chain, field)) == (n,)
    assert chain.com.shape == (n, 3) and chain.inertia.shape == (n, 3, 3) and chain.base.shape == (4, 4)
    leaves, treedef = jax.tree_util.tree_flatten(chain)
    back = jax.tree_util.tree_unflatten(treedef, leaves)
    assert back.joint_names == chain.joint_names and np.array_equal(back.inertia, chain.inertia)
    assert len(leaves) == 13
    with pytest.raises(ValueError, match="read-only"):
        chain.mass[0] = 1.0  # immutable


def test_sawyer_joints_limits_and_masses(chains):
    s = chains["sawyer"]
    assert s.joint_names[3:] == tuple(f"right_j{i}" for i in range(7))
    assert list(s.tau_max[3:]) == [80, 80, 40, 40, 9, 9, 9]
    assert s.q_lower[4] == pytest.approx(-3.8095) and s.q_upper[4] == pytest.approx(2.2736)
    assert s.mass[3] == pytest.approx(5.3213 + 1.5795)  # head on right_l0
    assert s.mass[4:].sum() == pytest.approx(4.505 + 1.745 + 2.5097 + 1.1136 + 1.5625 + 0.3292)
    assert s.joint_types[:3] == ("prismatic",) * 3


def test_human_anthropometry_scales_with_height_mass_and_sex():
    male = models.human_arm(1.75, 75.0, "male")
    tall = models.human_arm(1.90, 75.0, "male")
    heavy = models.human_arm(1.75, 90.0, "male")
    female = models.human_arm(1.75, 75.0, "female")
    fractions = 0.4346 + 0.0694 + 0.0271 + 0.0162 + 0.0061
    assert male.mass.sum() == pytest.approx(fractions * 75.0)
    assert heavy.mass.sum() == pytest.approx(fractions * 90.0)
    i = male.index("shoulder_internal_rotation")
    assert -male.d[i] == pytest.approx(0.1618 * 1.75) and -tall.d[i] == pytest.approx(0.1618 * 1.90)
    assert -female.d[i] == pytest.approx(0.1586 * 1.75)
    upper_arm = male.index("shoulder_internal_rotation")
    assert np.linalg.norm(male.com[upper_arm]) == pytest.approx((1 - 0.5772) * 0.1618 * 1.75)
    # strengths: elbow scales with body mass; females at 0.6
    e = male.index("elbow_flexion")
    assert male.tau_max[e] == pytest.approx(0.78 * 75) and heavy.tau_max[e] == pytest.approx(0.78 * 90)
    f = male.index("shoulder_flexion")
    assert male.tau_max[f] == pytest.approx(89.9) and female.tau_max[f] == pytest.approx(0.6 * 89.9)
    assert np.rad2deg(male.q_upper[e]) == pytest.approx(150) and male.q_lower[e] == 0


def test_human_segment_inertia_uses_de_leva_radii():
    human = models.human_arm(1.75, 75.0)
    k = human.index("shoulder_internal_rotation")
    length, m = 0.1618 * 1.75, 0.0271 * 75
    principal = np.sort(np.linalg.eigvalsh(human.inertia[k]))
    expected = np.sort(m * (np.array([0.285, 0.269, 0.158]) * length) ** 2)
    assert principal == pytest.approx(expected)


def test_box_inertia_is_a_solid_cuboid():
    b = models.box(8.0, size=(0.5, 0.3, 0.2))
    from jaxlift.kinematics import forward_kinematics

    R = np.asarray(forward_kinematics(b, np.zeros(6)))[-1, :3, :3]
    world = R @ b.inertia[-1] @ R.T
    w, d, h = 0.5, 0.3, 0.2  # along y, x, z
    assert np.diag(world) == pytest.approx(8.0 / 12 * np.array([w**2 + h**2, d**2 + h**2, d**2 + w**2]))
    assert b.mass.sum() == 8.0


def test_chain_file_round_trip(tmp_path, chains):
    for chain in chains.values():
        path = tmp_path / f"{chain.name}.json"
        save_chain(chain, path)
        back = load_chain(path)
        assert back.joint_names == chain.joint_names and back.joint_types == chain.joint_types
        for field in FIELDS + ["com", "inertia", "base"]:
            assert np.array_equal(getattr(back, field), getattr(chain, field)), field


def test_user_chain_file_with_only_the_dh_rows(tmp_path):
    path = tmp_path / "two_link.json"
    path.write_text(json.dumps({"name": "two_link", "joints": [
        {"name": "j1", "type": "revolute", "theta0": 0, "d": 0, "a": 1.0, "alpha": 0, "mass": 1.0,
         "com": [-0.5, 0, 0]},
        {"name": "j2", "type": "revolute", "theta0": 0, "d": 0, "a": 1.0, "alpha": 0, "mass": 1.0,
         "com": [-0.5, 0, 0]},
    ]}))
    chain = load_chain(path)
    from jaxlift.dynamics import inverse_dynamics

    # horizontal two-link arm in a vertical plane (gravity along -y): static torques m g l
    tau = np.asarray(inverse_dynamics(chain, np.zeros(2), np.zeros(2), np.zeros(2), gravity=(0, -9.81, 0)))
    assert tau == pytest.approx([9.81 * (0.5 + 1.5), 9.81 * 0.5])
    assert np.isinf(chain.tau_max).all() and np.isinf(chain.q_upper).all()


def _valid(**changes):
    fields = dict(name="c", joint_names=["a"], joint_types=["revolute"], theta0=[0.0], d=[0.0], a=[0.1],
                  alpha=[0.0], mass=[1.0], com=[[0, 0, 0]], inertia=[np.eye(3) * 0.01], q_lower=[-1.0],
                  q_upper=[1.0], tau_max=[5.0])
    fields.update(changes)
    return make_chain(**fields)


@pytest.mark.parametrize("changes, message", [
    (dict(mass=[-1.0]), "negative mass"),
    (dict(mass=[np.nan]), "NaN"),
    (dict(q_lower=[2.0]), "lower limit"),
    (dict(inertia=[np.diag([1.0, 0.1, 0.1])]), "triangle"),
    (dict(inertia=[np.diag([-1.0, 1.0, 1.0])]), "positive semi-definite"),
    (dict(inertia=[[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]]), "symmetric"),
    (dict(joint_types=["ball"]), "type"),
    (dict(d=[0.0, 1.0]), "shape"),
    (dict(tau_max=[-1.0]), "torque range"),
    (dict(base=np.diag([1.0, 2.0, 1.0, 1.0])), "rigid"),
    (dict(joint_names=[]), "no joints"),
])
def test_bad_chains_are_refused_with_a_reason(changes, message):
    _valid()  # the unchanged chain is fine
    with pytest.raises(JaxliftError, match=message):
        _valid(**changes)


@pytest.mark.parametrize("call, message", [
    (lambda: models.human_arm(height=-1.75), "height"),
    (lambda: models.human_arm(mass=float("nan")), "mass"),
    (lambda: models.human_arm(sex="x"), "sex"),
    (lambda: models.box(mass=-2.0), "box mass"),
    (lambda: models.box(size=(0.3, 0, 0.2)), "size"),
    (lambda: models.sawyer(pedestal_height=float("nan")), "pedestal"),
    (lambda: models.sawyer(position=(1.0, 2.0)), "position"),
])
def test_bad_model_parameters_are_refused(call, message):
    with pytest.raises(JaxliftError, match=message):
        call()


def test_malformed_chain_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(JaxliftError, match="not valid JSON"):
        load_chain(bad)
    with pytest.raises(JaxliftError, match="does not exist"):
        load_chain(tmp_path / "missing.json")
    bad.write_text(json.dumps({"joints": [{"name": "a", "type": "revolute"}]}))
    with pytest.raises(JaxliftError, match="lacks theta0"):
        load_chain(bad)
    assert chain_to_dict(_valid())["joints"][0]["tau_max"] == 5.0
