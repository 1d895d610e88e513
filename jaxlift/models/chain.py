"""A serial chain as data: standard DH rows, joint types, inertials, limits and base placement.

Convention (DESIGN §2): the transform from frame ``i-1`` to frame ``i`` is
``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with ``theta_i = q_i + theta0_i`` for a revolute
joint and ``d_i = q_i + d0_i`` for a prismatic one (the ``d`` row holds ``d0``).  Link ``i`` is the
body fixed to frame ``i``; its mass, centre of mass and inertia about the centre of mass are
expressed in frame ``i``.  Frame 0 is placed in the world by the 4x4 ``base``.

A :class:`Chain` is an immutable JAX pytree: the numbers are leaves (so chains can be batched with
``vmap``, e.g. one human size per task) and the name, joint names and joint types are static.
Units: metres, radians, kilograms, kg·m², N·m (revolute) or N (prismatic), rad/s or m/s.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxlift.arrays import is_traced, namespace
from jaxlift.errors import JaxliftError

REVOLUTE = "revolute"
PRISMATIC = "prismatic"
JOINT_TYPES = (REVOLUTE, PRISMATIC)
FIXED = "fixed"
PASSIVE = "passive"
ACTUATED = "actuated"
JOINT_ROLES = (FIXED, PASSIVE, ACTUATED)
"""What a joint is to a lift: ``fixed`` (held where the task puts it, e.g. a pedestal's or the
feet's placement), ``passive`` (moved by the design variables, no torque of its own to account
for, e.g. the hip's height or the box's pose) or ``actuated`` (moved, and its torque enters the
objective and the torque limits: the human's physical joints, the robot's arm)."""

_ARRAY_FIELDS = (
    "theta0", "d", "a", "alpha", "mass", "com", "inertia",
    "q_lower", "q_upper", "tau_min", "tau_max", "qd_max", "base",
)


@dataclasses.dataclass(frozen=True)
class Chain:
    """An immutable serial chain with ``n`` joints.

    Attributes (shapes with ``n`` joints):
        name: a label, e.g. ``"sawyer"``.
        joint_names: ``n`` unique names.
        joint_types: ``n`` of ``"revolute"`` / ``"prismatic"``.
        joint_roles: ``n`` of ``"fixed"`` / ``"passive"`` / ``"actuated"`` (:data:`JOINT_ROLES`);
            the moved joints (:attr:`free`) and among them the actuated ones (:attr:`actuated`)
            are each one contiguous run of joints.
        theta0, d, a, alpha: (n,) DH rows (rad, m, m, rad); ``theta0`` / ``d`` are the offsets
            added to ``q`` for revolute / prismatic joints.
        mass: (n,) link masses, kg.
        com: (n, 3) centre of mass of link ``i`` in frame ``i``, m.
        inertia: (n, 3, 3) inertia tensor of link ``i`` about its centre of mass, in frame ``i``,
            kg·m² (``I_xy = -∫ x y dm``, the URDF convention).
        q_lower, q_upper: (n,) joint limits (rad or m).
        tau_min, tau_max: (n,) generalized-force limits, ``tau_min <= tau <= tau_max``
            (N·m or N; ``inf`` for an unlimited virtual joint).
        qd_max: (n,) joint speed limits (rad/s or m/s; ``inf`` when unknown).
        base: (4, 4) placement of frame 0 in the world.
    """

    name: str
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    theta0: Any
    d: Any
    a: Any
    alpha: Any
    mass: Any
    com: Any
    inertia: Any
    q_lower: Any
    q_upper: Any
    tau_min: Any
    tau_max: Any
    qd_max: Any
    base: Any
    joint_roles: tuple[str, ...]

    @property
    def n(self) -> int:
        """Number of joints (degrees of freedom)."""
        return len(self.joint_names)

    @property
    def is_prismatic(self) -> np.ndarray:
        """(n,) bool, True where the joint is prismatic (static: it fixes the compiled program)."""
        return np.array([t == PRISMATIC for t in self.joint_types], dtype=bool)

    @property
    def agent(self) -> Agent:
        """The chain's static description: name, joint names and roles."""
        return Agent(self.name, self.joint_names, self.joint_roles)

    @property
    def free(self) -> slice:
        """The joints the design variables move (:attr:`Agent.free`), as a slice."""
        return self.agent.free

    @property
    def actuated(self) -> slice:
        """The joints whose torques count (:attr:`Agent.actuated`), as a slice."""
        return self.agent.actuated

    def index(self, joint_name: str) -> int:
        """Position of ``joint_name`` in the chain."""
        try:
            return self.joint_names.index(joint_name)
        except ValueError:
            raise JaxliftError(
                f"chain {self.name!r} has no joint {joint_name!r}; joints: {', '.join(self.joint_names)}"
            ) from None

    def replace(self, **changes) -> Chain:
        """A copy with some fields changed, validated again (numbers must be concrete)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        fields.update(changes)
        return make_chain(**fields)


jax.tree_util.register_dataclass(
    Chain, data_fields=list(_ARRAY_FIELDS), meta_fields=["name", "joint_names", "joint_types", "joint_roles"]
)


@dataclasses.dataclass(frozen=True)
class Agent:
    """What the layout of a lift's NLP needs of a chain, without its numbers: its name and its
    joints' names and roles (:data:`JOINT_ROLES`).  Hashable: a
    :class:`~jaxlift.problem.LiftProblem` is built from one per chain.

    Attributes:
        name: the chain's name.
        joint_names, joint_roles: one per joint, in chain order.
    """

    name: str
    joint_names: tuple[str, ...]
    joint_roles: tuple[str, ...]

    def __post_init__(self):
        _check_roles(self.name, self.joint_names, self.joint_roles)

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @property
    def free(self) -> slice:
        """The joints the design variables move (every role but ``fixed``)."""
        return _run(self.joint_roles, (PASSIVE, ACTUATED))

    @property
    def actuated(self) -> slice:
        """The joints whose torques count (role ``actuated``)."""
        return _run(self.joint_roles, (ACTUATED,))

    @property
    def n_free(self) -> int:
        """Number of moved joints."""
        return self.free.stop - self.free.start

    @property
    def n_actuated(self) -> int:
        """Number of actuated joints."""
        return self.actuated.stop - self.actuated.start


def agent_from_dict(data: dict, *, source: str = "chain") -> Agent:
    """The :class:`Agent` of a chain file's dict (:func:`chain_to_dict`'s format, or a template's
    with the same ``joints`` entries): names and roles only, no numbers are read."""
    if not isinstance(data, dict) or not isinstance(data.get("joints"), list):
        raise JaxliftError(f"{source}: expected an object with a 'joints' list")
    try:
        names = tuple(str(j["name"]) for j in data["joints"])
    except (KeyError, TypeError):
        raise JaxliftError(f"{source}: every joint needs a name") from None
    roles = tuple(str(j.get("role", ACTUATED)) for j in data["joints"])
    return Agent(str(data.get("name", source)), names, roles)


def _run(roles: tuple[str, ...], wanted: tuple[str, ...]) -> slice:
    """The joints whose role is among ``wanted``, as one slice (validated by :func:`make_chain`)."""
    where = [i for i, r in enumerate(roles) if r in wanted]
    return slice(where[0], where[-1] + 1) if where else slice(0, 0)


def _array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a read-only float64 array of ``shape`` (a JAX array where it holds tracers:
    then only its shape is checked)."""
    if is_traced(value):
        arr = jnp.asarray(value, dtype=jnp.float64)
        if arr.shape != shape:
            raise JaxliftError(f"chain field {name!r} has shape {arr.shape}, expected {shape}")
        return arr
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxliftError(f"chain field {name!r} is not numeric: {value!r}") from None
    if arr.shape != shape:
        raise JaxliftError(f"chain field {name!r} has shape {arr.shape}, expected {shape}")
    if np.isnan(arr).any():
        raise JaxliftError(f"chain field {name!r} contains NaN")
    arr.setflags(write=False)
    return arr


def make_chain(
    *,
    name: str,
    joint_names: Sequence[str],
    joint_types: Sequence[str],
    theta0, d, a, alpha,
    mass, com, inertia,
    q_lower, q_upper,
    tau_max,
    tau_min=None,
    qd_max=None,
    base=None,
    joint_roles: Sequence[str] | None = None,
) -> Chain:
    """Build a validated :class:`Chain` (see its attributes for units and frames).

    ``tau_min`` defaults to ``-tau_max``, ``qd_max`` to ``inf``, ``base`` to the identity and
    ``joint_roles`` to every joint ``actuated``.
    Raises :class:`~jaxlift.errors.JaxliftError` on any inconsistency: wrong shapes, NaN, negative
    mass, a non-physical inertia, ``q_lower > q_upper``, an empty torque range, or a base that is
    not a rigid transform.  Fields that hold JAX tracers (a chain as a function of task parameters,
    :mod:`jaxlift.arrays`) become JAX arrays and only their shapes are checked.
    """
    joint_names = tuple(str(s) for s in joint_names)
    joint_types = tuple(str(s) for s in joint_types)
    n = len(joint_names)
    if n == 0:
        raise JaxliftError(f"chain {name!r} has no joints")
    if len(set(joint_names)) != n:
        raise JaxliftError(f"chain {name!r} has duplicate joint names")
    if len(joint_types) != n:
        raise JaxliftError(f"chain {name!r}: {len(joint_types)} joint types for {n} joints")
    for jn, jt in zip(joint_names, joint_types, strict=True):
        if jt not in JOINT_TYPES:
            raise JaxliftError(f"joint {jn!r} has type {jt!r}; expected one of {JOINT_TYPES}")
    joint_roles = (ACTUATED,) * n if joint_roles is None else tuple(str(s) for s in joint_roles)
    _check_roles(name, joint_names, joint_roles)
    vec = {k: _array(k, v, (n,)) for k, v in dict(theta0=theta0, d=d, a=a, alpha=alpha).items()}
    mass = _array("mass", mass, (n,))
    com = _array("com", com, (n, 3))
    inertia = _array("inertia", inertia, (n, 3, 3))
    q_lower = _array("q_lower", q_lower, (n,))
    q_upper = _array("q_upper", q_upper, (n,))
    tau_max = _array("tau_max", tau_max, (n,))
    tau_min = -tau_max if tau_min is None else _array("tau_min", tau_min, (n,))
    qd_max = np.full(n, np.inf) if qd_max is None else _array("qd_max", qd_max, (n,))
    base = np.eye(4) if base is None else _array("base", base, (4, 4))
    fields = (*vec.values(), mass, com, inertia, q_lower, q_upper, tau_max, tau_min, qd_max, base)
    if not is_traced(fields):
        _check_values(name, joint_names, vec, mass, com, inertia, q_lower, q_upper, tau_min, tau_max, qd_max)
        _check_transform("base", base)
        for arr in (tau_min, qd_max, base):
            arr.setflags(write=False)
    return Chain(
        name=str(name), joint_names=joint_names, joint_types=joint_types, **vec,
        mass=mass, com=com, inertia=inertia, q_lower=q_lower, q_upper=q_upper,
        tau_min=tau_min, tau_max=tau_max, qd_max=qd_max, base=base, joint_roles=joint_roles,
    )


def _check_roles(name, joint_names, joint_roles) -> None:
    """Each role known; the moved joints one contiguous run, the actuated ones one run within it."""
    if len(joint_roles) != len(joint_names):
        raise JaxliftError(f"chain {name!r}: {len(joint_roles)} joint roles for {len(joint_names)} joints")
    for jn, role in zip(joint_names, joint_roles, strict=True):
        if role not in JOINT_ROLES:
            raise JaxliftError(f"joint {jn!r} has role {role!r}; expected one of {JOINT_ROLES}")
    for wanted in ((PASSIVE, ACTUATED), (ACTUATED,)):
        run = _run(joint_roles, wanted)
        if any(r not in wanted for r in joint_roles[run]):
            raise JaxliftError(f"chain {name!r}: the {'/'.join(wanted)} joints are not one contiguous run")


def _check_values(name, joint_names, vec, mass, com, inertia, q_lower, q_upper, tau_min, tau_max, qd_max):
    """The checks of :func:`make_chain` that need concrete numbers."""
    for k, v in vec.items():
        if not np.isfinite(v).all():
            raise JaxliftError(f"chain field {k!r} must be finite")
    if not (np.isfinite(mass).all() and np.isfinite(com).all() and np.isfinite(inertia).all()):
        raise JaxliftError(f"chain {name!r}: mass, com and inertia must be finite")
    for i, jn in enumerate(joint_names):
        if mass[i] < 0:
            raise JaxliftError(f"link {jn!r} has negative mass {mass[i]} kg")
        _check_inertia(jn, inertia[i])
    for i, jn in enumerate(joint_names):
        if not q_lower[i] <= q_upper[i]:
            raise JaxliftError(f"joint {jn!r}: lower limit {q_lower[i]} > upper limit {q_upper[i]}")
        if not tau_min[i] < tau_max[i]:
            raise JaxliftError(f"joint {jn!r}: torque range [{tau_min[i]}, {tau_max[i]}] is empty")
        if not qd_max[i] > 0:
            raise JaxliftError(f"joint {jn!r}: speed limit must be positive, got {qd_max[i]}")


def _check_inertia(link: str, inertia: np.ndarray) -> None:
    if not np.allclose(inertia, inertia.T, rtol=0, atol=1e-12):
        raise JaxliftError(f"link {link!r}: inertia tensor is not symmetric")
    eig = np.linalg.eigvalsh(inertia)
    tol = 1e-12 * max(1.0, eig.max())
    if eig.min() < -tol:
        raise JaxliftError(f"link {link!r}: inertia tensor is not positive semi-definite")
    s = eig.sum()
    if (2 * eig.max() > s + tol) and eig.max() > tol:
        raise JaxliftError(f"link {link!r}: principal moments violate the triangle inequality")


def _check_transform(name: str, T: np.ndarray) -> None:
    R = T[:3, :3]
    if not np.isfinite(T).all():
        raise JaxliftError(f"{name} must be finite")
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
            and np.allclose(T[3], [0, 0, 0, 1])):
        raise JaxliftError(f"{name} is not a rigid transform (rotation + translation)")


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------

def chain_to_dict(chain: Chain) -> dict:
    """A JSON-ready dict: one entry per joint (the format :func:`load_chain` reads)."""
    def num(x):
        return None if not np.isfinite(x) else float(x)

    joints = []
    for i, jn in enumerate(chain.joint_names):
        joints.append({
            "name": jn,
            "type": chain.joint_types[i],
            "role": chain.joint_roles[i],
            "theta0": float(chain.theta0[i]), "d": float(chain.d[i]),
            "a": float(chain.a[i]), "alpha": float(chain.alpha[i]),
            "q_lower": num(chain.q_lower[i]), "q_upper": num(chain.q_upper[i]),
            "tau_min": num(chain.tau_min[i]), "tau_max": num(chain.tau_max[i]),
            "qd_max": num(chain.qd_max[i]),
            "mass": float(chain.mass[i]),
            "com": [float(c) for c in chain.com[i]],
            "inertia": [[float(c) for c in row] for row in chain.inertia[i]],
        })
    return {
        "format": "jaxlift-chain/1",
        "name": chain.name,
        "convention": "standard DH: T_i = Rz(theta0 + q) Tz(d [+ q if prismatic]) Tx(a) Rx(alpha); "
                      "SI units; com and inertia (about the com) in the link's DH frame; "
                      "null limits mean unlimited; role: fixed (held where the task puts it), passive "
                      "(moved by the NLP, torque not counted) or actuated",
        "base": [[float(c) for c in row] for row in np.asarray(chain.base)],
        "joints": joints,
    }


def chain_from_dict(data: dict, *, source: str = "chain") -> Chain:
    """Inverse of :func:`chain_to_dict`. Missing inertials default to a massless link."""
    if not isinstance(data, dict) or not isinstance(data.get("joints"), list):
        raise JaxliftError(f"{source}: expected an object with a 'joints' list")
    joints = data["joints"]
    required = ("name", "type", "theta0", "d", "a", "alpha")

    def inf_if_none(v, sign):
        return sign * np.inf if v is None else v

    cols: dict[str, list] = {k: [] for k in (
        "joint_names", "joint_types", "theta0", "d", "a", "alpha", "mass", "com", "inertia",
        "q_lower", "q_upper", "tau_min", "tau_max", "qd_max", "joint_roles")}
    for k, j in enumerate(joints):
        if not isinstance(j, dict):
            raise JaxliftError(f"{source}: joint {k} is not an object")
        missing = [r for r in required if r not in j]
        if missing:
            raise JaxliftError(f"{source}: joint {k} lacks {', '.join(missing)}")
        cols["joint_names"].append(j["name"])
        cols["joint_types"].append(j["type"])
        cols["joint_roles"].append(j.get("role", ACTUATED))
        for key in ("theta0", "d", "a", "alpha"):
            cols[key].append(j[key])
        cols["mass"].append(j.get("mass", 0.0))
        cols["com"].append(j.get("com", [0.0, 0.0, 0.0]))
        cols["inertia"].append(j.get("inertia", np.zeros((3, 3)).tolist()))
        cols["q_lower"].append(inf_if_none(j.get("q_lower"), -1))
        cols["q_upper"].append(inf_if_none(j.get("q_upper"), +1))
        tmax = inf_if_none(j.get("tau_max"), +1)
        cols["tau_max"].append(tmax)
        cols["tau_min"].append(-tmax if j.get("tau_min") is None and j.get("tau_max") is not None
                               else inf_if_none(j.get("tau_min"), -1))
        cols["qd_max"].append(inf_if_none(j.get("qd_max"), +1))
    return make_chain(name=data.get("name", source), base=data.get("base"), **cols)


def load_chain(path: str | Path) -> Chain:
    """Read a chain from a JSON file in the format of :func:`save_chain`."""
    from jaxlift.files import read_structured

    return chain_from_dict(read_structured(path, "chain file", "JSON"), source=str(path))


def save_chain(chain: Chain, path: str | Path) -> None:
    """Write ``chain`` as JSON (readable by :func:`load_chain`)."""
    Path(path).write_text(json.dumps(chain_to_dict(chain), indent=1) + "\n")


def combine_inertials(masses, coms, inertias):
    """Lump rigidly attached bodies (all in one frame) into one: total mass, CoM, inertia about it
    (NumPy, or JAX for traced inputs)."""
    xp = namespace(masses, coms, inertias)
    masses = xp.asarray(masses, float)
    coms = xp.asarray(coms, float)
    inertias = xp.asarray(inertias, float)
    m = masses.sum()
    c = (masses[:, None] * coms).sum(0) / m
    inertia = xp.zeros((3, 3))
    for mi, ci, Ii in zip(masses, coms, inertias, strict=True):
        r = ci - c
        inertia = inertia + (Ii + mi * (r @ r * xp.eye(3) - xp.outer(r, r)))
    return m, c, inertia
