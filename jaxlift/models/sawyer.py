"""The Sawyer arm (seed Table 3 structure, URDF geometry and inertials): 3 global + 7 arm DOFs.

``jaxlift/models/data/sawyer.json`` (made by ``tools/make_sawyer_chain.py``) holds the chain: three
prismatic global joints ``global_x``, ``global_y``, ``global_z`` (the pedestal placement, held fixed
by tasks), then ``right_j0`` … ``right_j6`` with the standard DH table derived from Rethink's URDF,
so that **the arm's joint angles are the URDF joint angles** (same zero, same sign).  Frame 3 is the
URDF's ``right_arm_base_link`` and frame 10 the ``right_hand`` flange.  Link inertials are the URDF's,
with the head (``head_pan`` locked at 0) lumped onto ``right_l0`` and ``right_arm_base_link``'s
inertial on the last global link.  Limits: URDF positions, velocities and efforts
(80, 80, 40, 40, 9, 9, 9 N·m).
"""

from __future__ import annotations

import numpy as np

from jaxlift.arrays import is_traced, with_entry
from jaxlift.errors import JaxliftError
from jaxlift.models._template import read_json
from jaxlift.models.chain import Chain, chain_from_dict
from jaxlift.models.placement import placement

PEDESTAL_HEIGHT = 0.9
"""Default height (m) of ``right_arm_base_link`` above the floor on its pedestal (an assumption:
the Rethink pedestal is adjustable)."""

DEFAULT_POSITION = (1.3, 0.0, 0.0)
"""Default pedestal position (m): 1.3 m in front of a human standing at the origin."""

NEUTRAL = np.array([0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161])
"""Rethink's named neutral pose of ``right_j0`` … ``right_j6``, rad."""


def sawyer(position=DEFAULT_POSITION, yaw: float = np.pi, pedestal_height: float = PEDESTAL_HEIGHT
           ) -> Chain:
    """The 10-DOF Sawyer standing with its pedestal at ``position`` (m, on the floor), turned by
    ``yaw`` (rad; π faces −x, toward a human at the origin), with ``right_arm_base_link``
    ``pedestal_height`` (m) above the floor.  ``position`` and ``pedestal_height`` may be JAX
    tracers (:mod:`jaxlift.arrays`)."""
    concrete = not is_traced(pedestal_height)
    if concrete and not (np.isfinite(pedestal_height) and 0.0 <= pedestal_height <= 3.0):
        raise JaxliftError(f"pedestal height must be within [0, 3] m, got {pedestal_height}")
    chain = chain_from_dict(read_json("sawyer.json"), source="sawyer.json")
    d = with_entry(chain.d, chain.index("global_z"), pedestal_height)
    return chain.replace(d=d, base=placement(position, yaw))


def neutral_configuration() -> np.ndarray:
    """(10,) configuration: global joints at 0 and the arm at :data:`NEUTRAL`."""
    return np.concatenate([np.zeros(3), NEUTRAL])
