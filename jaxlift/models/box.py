"""The floating box of seed Table 2: 3 prismatic + 3 revolute virtual joints.

Joints ``box_x``, ``box_y``, ``box_z`` translate the box centre along world x, y, z (m);
``box_roll``, ``box_pitch``, ``box_yaw`` then turn it about its x, y and z axes (intrinsic
x-y-z Euler angles, rad).  At zero the box centre is at the world origin and its edges are
aligned with the world axes.  All its mass sits on the last link: a uniform solid cuboid.

The box is unactuated: its six generalized forces are the residuals of its Newton-Euler
equations and a feasible lift makes them zero (its torque limits are therefore unbounded here).
"""

from __future__ import annotations

import jax
import numpy as np

from jaxlift.arrays import as_float, is_traced, namespace, with_entry
from jaxlift.errors import JaxliftError
from jaxlift.models._template import read_json
from jaxlift.models.chain import Chain, chain_from_dict
from jaxlift.models.placement import PAPER_TO_WORLD

DEFAULT_SIZE = (0.40, 0.30, 0.20)
"""Default box extents (m): width along world y (side to side for the human), depth along world x
(from the human toward the robot), height along world z."""


def box(mass: float = 10.0, size=DEFAULT_SIZE) -> Chain:
    """The 6-DOF box of ``mass`` (kg) and ``size`` = (width, depth, height) (m, see
    :data:`DEFAULT_SIZE`): inertia of a uniform solid cuboid about its centre.  ``mass`` and
    ``size`` may be JAX tracers (:mod:`jaxlift.arrays`)."""
    xp = namespace(mass, size)
    mass = as_float(mass)
    if not is_traced(mass) and not (np.isfinite(mass) and mass > 0):
        raise JaxliftError(f"box mass must be a positive number of kg, got {mass}")
    size = xp.asarray(size, dtype=float)
    if size.shape != (3,) or not (is_traced(size) or (np.isfinite(size).all() and (size > 0).all())):
        raise JaxliftError(f"box size must be three positive lengths (m), got {size.tolist()}")
    skeleton = chain_from_dict(read_json("box.json"), source="box.json").replace(base=PAPER_TO_WORLD)
    width, depth, height = size
    extent_world = xp.stack([depth, width, height])  # along world x, y, z
    inertia_world = mass / 12.0 * xp.diag(xp.stack([
        extent_world[1] ** 2 + extent_world[2] ** 2,
        extent_world[0] ** 2 + extent_world[2] ** 2,
        extent_world[0] ** 2 + extent_world[1] ** 2,
    ]))
    from jaxlift.kinematics import forward_kinematics_compiled as forward_kinematics

    with jax.ensure_compile_time_eval():  # the skeleton is constant, also inside a trace
        R = np.asarray(forward_kinematics(skeleton, np.zeros(skeleton.n)))[-1, :3, :3]
    n = skeleton.n
    masses = with_entry(np.zeros(n), -1, mass)
    inertia = with_entry(np.zeros((n, 3, 3)), -1, R.T @ inertia_world @ R)
    return skeleton.replace(mass=masses, com=np.zeros((n, 3)), inertia=inertia)

